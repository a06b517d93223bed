"""BVH motion capture files with CMU-style skeletons (e.g. the cgspeed conversion of the CMU
Graphics Lab database), read into CHICO's 15 joints.

Forward kinematics is the standard BVH rule, computed for all frames at once (one loop over the
~31 joints, none over frames): ``p_child = p_parent + R_parent @ OFFSET`` and
``R_child = R_parent @ R_local``, with ``R_local`` the product of the joint's rotation channels
in their listed order (intrinsic, degrees; CMU: Z, Y, X). Joints with position channels move by
``OFFSET + channels``.

Loading: frame 0 (a reference T/zero pose in CMU files) is dropped; CMU length units -> metres
(:data:`CMU_UNIT`); y up -> z up, ``(x, y, z) -> (x, -z, y)``; positions are interpolated from
120 Hz to 25 fps; the mean pelvis is placed at the workcell's operator position facing the bench
with the BVH floor (y = 0) on the world floor (default placement ``"operator"``).

Joint mapping (:data:`JOINT_MAP`): the BVH joint's origin, except the neck, taken at the middle
of the shoulder joints (CHICO's neck sits on the shoulder line; CMU's ``Neck`` is about 7 cm
lower), and the head, taken midway between ``Head`` (skull base) and its end site (crown) since
there is no nose.

Spec: ``bvh:PATH.bvh`` with options ``placement=none|operator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hrc_env.errors import MotionError, choices
from hrc_env.motion import register_source, regular_file
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.motion.placement import PlacementConfig, compute_placement, placed_loader
from hrc_env.motion.processing import resample
from hrc_env.skeleton import JOINT_NAMES

#: Metres per CMU ASF length unit: (1 / 0.45) inch (CMU mocap FAQ).
CMU_UNIT = 2.54 / 100 / 0.45
#: BVH y-up to world z-up: (x, y, z) -> (x, -z, y), a proper rotation about x.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
END_SITE_SUFFIX = "_End"

#: CHICO joint -> BVH joints whose origins are averaged (CMU / cgspeed names).
JOINT_MAP: dict[str, tuple[str, ...]] = {
    "pelvis": ("Hips",),
    "r_hip": ("RightUpLeg",),
    "r_knee": ("RightLeg",),
    "r_ankle": ("RightFoot",),
    "l_hip": ("LeftUpLeg",),
    "l_knee": ("LeftLeg",),
    "l_ankle": ("LeftFoot",),
    "nose": ("Head", "Head" + END_SITE_SUFFIX),
    "neck": ("RightArm", "LeftArm"),
    "r_shoulder": ("RightArm",),
    "r_elbow": ("RightForeArm",),
    "r_wrist": ("RightHand",),
    "l_shoulder": ("LeftArm",),
    "l_elbow": ("LeftForeArm",),
    "l_wrist": ("LeftHand",),
}
#: Relative tolerance within which a frame rate counts as a whole number of frames per second.
FPS_SNAP = 1e-4
PLACEMENTS = ("none", "operator")
DEFAULT_PLACEMENT = "operator"
_ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass(frozen=True)
class BvhConfig:
    """How a BVH file becomes a Motion."""

    fps: float = CHICO_FPS
    """Output frame rate (CHICO's)."""
    unit: float = CMU_UNIT
    """Metres per BVH length unit (CMU: 0.056444)."""
    drop_first_frame: bool = True
    """Drop frame 0, the reference pose of CMU files."""
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    """Where the recording goes in the workcell (mode None: ``"operator"``)."""


@dataclass(frozen=True)
class BvhSkeleton:
    """The HIERARCHY section: joints in file order (parents before children)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    """Index of each joint's parent, -1 for the root."""
    offsets: np.ndarray
    """(J, 3) offset from the parent, file units."""
    channels: tuple[tuple[str, ...], ...]
    """Channel names of each joint (end sites: none)."""

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)


@dataclass(frozen=True)
class BvhClip:
    """A parsed BVH file: skeleton, frame time and the channel values (T, C)."""

    skeleton: BvhSkeleton
    frame_time: float
    motion: np.ndarray


class _HierarchyReader:
    """Reads the HIERARCHY tokens, one keyword at a time, into a :class:`BvhSkeleton`."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[tuple[str, ...]] = []
        self.open: list[int] = []          # joints whose braces are open, innermost last
        self.pending: int | None = None    # a joint declared but not yet opened

    def _add(self, name: str) -> None:
        self.names.append(name)
        self.parents.append(self.open[-1] if self.open else -1)
        self.offsets.append([0.0, 0.0, 0.0])
        self.channels.append(())
        self.pending = len(self.names) - 1

    def _set_channels(self, chans: tuple[str, ...]) -> None:
        known = set(_ROTATION_CHANNELS) | set(_POSITION_CHANNELS)
        if set(chans) - known:
            raise MotionError(f"{self.source}: unknown channels {sorted(set(chans) - known)} of "
                              f"joint {self.names[self.open[-1]]!r}; valid: {choices(known)}")
        self.channels[self.open[-1]] = chans

    def read(self, tokens: list[str], i: int) -> int:
        """Consume the keyword at ``tokens[i]`` and its arguments; return the next index."""
        tok = tokens[i]
        if tok == "ROOT" and self.names:
            raise MotionError(f"{self.source}: more than one ROOT")
        if tok in ("ROOT", "JOINT"):
            self._add(tokens[i + 1])
            return i + 2
        if tok == "End":  # "End Site"
            self._add(self.names[self.open[-1]] + END_SITE_SUFFIX)
            return i + 2
        if tok == "{" and self.pending is not None:
            self.open.append(self.pending)
            self.pending = None
            return i + 1
        if tok == "}":
            self.open.pop()
            return i + 1
        if tok == "OFFSET":
            self.offsets[self.open[-1]] = [float(v) for v in tokens[i + 1: i + 4]]
            return i + 4
        if tok == "CHANNELS":
            n = int(tokens[i + 1])
            self._set_channels(tuple(tokens[i + 2: i + 2 + n]))
            return i + 2 + n
        raise MotionError(f"{self.source}: unexpected token {tok!r} in HIERARCHY")

    def skeleton(self) -> BvhSkeleton:
        if self.open or not self.names:
            raise MotionError(f"{self.source}: unbalanced braces or no joints in HIERARCHY")
        return BvhSkeleton(tuple(self.names), tuple(self.parents),
                           np.array(self.offsets, dtype=np.float64), tuple(self.channels))


def _parse_hierarchy(tokens: list[str], source: str) -> BvhSkeleton:
    """The skeleton from the whitespace-split text before ``MOTION``."""
    if not tokens or tokens[0] != "HIERARCHY":
        raise MotionError(f"{source}: a BVH file starts with HIERARCHY")
    reader = _HierarchyReader(source)
    i = 1
    try:
        while i < len(tokens):
            i = reader.read(tokens, i)
    except (IndexError, ValueError) as exc:
        raise MotionError(f"{source}: truncated or malformed HIERARCHY ({exc})") from None
    return reader.skeleton()


def parse_bvh(path: str | Path) -> BvhClip:
    """Read a BVH file (hierarchy + motion block) with numpy; checks counts and values."""
    name = str(path)
    try:
        text = regular_file(path, "BVH file").read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise MotionError(f"BVH file {name!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionError(f"cannot read BVH file {name!r}: {exc}") from None
    head, sep, motion_block = text.partition("MOTION")
    if not sep:
        raise MotionError(f"{name}: no MOTION section")
    skeleton = _parse_hierarchy(head.split(), name)
    lines = motion_block.strip().split("\n", 2)
    try:
        if not lines[0].strip().startswith("Frames:"):
            raise ValueError("expected 'Frames: N'")
        num_frames = int(lines[0].split(":")[1])
        if not lines[1].strip().startswith("Frame Time:"):
            raise ValueError("expected 'Frame Time: DT'")
        frame_time = float(lines[1].split(":")[1])
        values = np.array(lines[2].split(), dtype=np.float64) if len(lines) > 2 else np.empty(0)
    except (IndexError, ValueError) as exc:
        raise MotionError(f"{name}: malformed MOTION header or values ({exc})") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionError(f"{name}: Frame Time must be positive, got {frame_time}")
    expected = num_frames * skeleton.num_channels
    if num_frames < 1 or values.size != expected:
        raise MotionError(f"{name}: {values.size} motion values, expected {num_frames} frames x "
                          f"{skeleton.num_channels} channels = {expected} (truncated file?)")
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise MotionError(f"{name}: non-finite value in frame {bad // skeleton.num_channels}")
    return BvhClip(skeleton, frame_time, values.reshape(num_frames, skeleton.num_channels))


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations by ``degrees`` about the x, y or z axis."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    r = np.zeros(a.shape + (3, 3))
    r[:, 3 - i - j, 3 - i - j] = 1.0
    r[:, i, i] = c
    r[:, j, j] = c
    r[:, i, j] = -s
    r[:, j, i] = s
    return r


def forward_kinematics(clip: BvhClip) -> np.ndarray:
    """``(T, J, 3)`` joint positions in file units and axes, vectorised over frames.

    Each joint's local rotation is the product of its rotation channels in file order
    (intrinsic), e.g. ``Rz(z) @ Ry(y) @ Rx(x)`` for CMU's ``Zrotation Yrotation Xrotation``.
    """
    skel = clip.skeleton
    num_frames = clip.motion.shape[0]
    positions = np.zeros((num_frames, len(skel.names), 3))
    rotations = np.zeros((len(skel.names), num_frames, 3, 3))
    column = 0
    for j, chans in enumerate(skel.channels):
        cols = clip.motion[:, column: column + len(chans)]
        column += len(chans)
        local = np.broadcast_to(np.eye(3), (num_frames, 3, 3))
        translation = np.broadcast_to(skel.offsets[j], (num_frames, 3)).copy()
        for k, c in enumerate(chans):
            if c in _ROTATION_CHANNELS:
                local = local @ _axis_rotation(_ROTATION_CHANNELS[c], cols[:, k])
            else:
                translation[:, _POSITION_CHANNELS[c]] += cols[:, k]
        parent = skel.parents[j]
        if parent < 0:
            positions[:, j] = translation
            rotations[j] = local
        else:
            r_parent = rotations[parent]
            positions[:, j] = positions[:, parent] + np.einsum("tab,tb->ta", r_parent, translation)
            rotations[j] = r_parent @ local
    return positions


def to_chico_joints(joint_positions: np.ndarray, names: tuple[str, ...], source: str) -> np.ndarray:
    """``(T, 15, 3)`` CHICO joints from BVH joint positions, by :data:`JOINT_MAP`."""
    index = {n: i for i, n in enumerate(names)}
    needed = sorted({b for group in JOINT_MAP.values() for b in group} - set(index))
    if needed:
        raise MotionError(f"{source}: BVH joints {needed} are missing; CHICO's joints are read "
                          f"from {choices({b for g in JOINT_MAP.values() for b in g})}; "
                          f"the file has {choices(names)}")
    return np.stack([joint_positions[:, [index[b] for b in JOINT_MAP[j]]].mean(axis=1)
                     for j in JOINT_NAMES], axis=1)


def frame_rate(frame_time: float) -> float:
    """Frames per second of a ``Frame Time``, snapped to a whole number within
    :data:`FPS_SNAP` (writers print ``.0083333`` for 120 Hz)."""
    fps = 1.0 / frame_time
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= FPS_SNAP * fps else fps


def load_bvh(path: str | Path, config: BvhConfig = BvhConfig()) -> Motion:
    """Load a CMU-style BVH as a 25 fps Motion placed in the workcell (see module doc)."""
    clip = parse_bvh(path)
    if config.drop_first_frame:
        if clip.motion.shape[0] < 2:
            raise MotionError(f"{path}: only a reference frame, no motion")
        clip = replace(clip, motion=clip.motion[1:])
    joints = to_chico_joints(forward_kinematics(clip), clip.skeleton.names, str(path))
    pos = (joints * config.unit) @ Y_UP_TO_Z_UP.T
    source_fps = frame_rate(clip.frame_time)
    pos, _ = resample(pos, None, source_fps, config.fps)
    valid = np.ones(pos.shape[:2], dtype=bool)
    place = compute_placement(config.placement, DEFAULT_PLACEMENT, PLACEMENTS, pos, valid,
                              source_z0=0.0)
    metadata = {
        "file": str(path),
        "dataset": "bvh",
        "source_fps": source_fps,
        "source_units": f"{config.unit:.6f} m",
        "dropped_first_frame": config.drop_first_frame,
        "gaps": None,
        "placement": place.as_dict(),
        "synthetic_joints": [],
        "joint_semantics": {"nose": "midpoint of Head (skull base) and its end site (crown)",
                            "neck": "midpoint of the shoulder joints"},
    }
    return Motion(place.apply(pos), valid, config.fps, f"bvh:{path}", Path(path).stem, None,
                  metadata)


register_source("bvh", placed_loader("bvh", load_bvh, BvhConfig))
