"""Exponential-map text files of the CMU-Mocap motion-prediction benchmark, read into CHICO's
15 joints.

File format (``<action>_<n>.txt``): plain text, comma-separated, one row per frame at 120 Hz,
117 values a row: the root position (3, CMU length units), then one exponential map (axis times
angle, radians) per joint of a fixed 38-joint tree, each the joint's rotation relative to its
parent (triple 0: the root's orientation). Row 0 of every benchmark file is a reference pose
(checked on all 72 shared files: the largest change between rows 0 and 1 is 1.3-2.5 rad, 20-50
times the median change between later rows), so it is dropped like a BVH's frame 0.

Skeleton (:data:`PARENTS`, :data:`OFFSETS`): the benchmark's canonical CMU skeleton, the same for
every file (``../shared/motion/cmu-mocap-expmap/skeleton.json``). Forward kinematics with row
vectors, all frames at once (one loop over the 38 joints, none over frames)::

    R_i = rodrigues(e_i) @ R_parent(i)        (root: R_0 = rodrigues(e_0))
    p_i = offset_i @ R_parent(i) + p_parent(i)   (root: p_0 = root position)

Loading: CMU length units -> metres (0.056444, as for BVH); y up -> z up, ``(x, y, z) -> (x, -z,
y)``; positions interpolated from 120 Hz to 25 fps; placed like a BVH clip (default
``"operator"``: the mean pelvis on the operator position, the clip's mean facing turned to the
operator's, the recording's floor y = 0 on the world floor; see :mod:`hrc_env.motion.placement`).

Joint mapping (:data:`JOINT_MAP`): as the BVH loader does for CMU skeletons, CHICO's ``nose`` is
the midpoint of the head base and the head top (no nose is recorded) and its ``neck`` the
midpoint of the shoulder joints (CHICO's neck sits on the shoulder line; the benchmark's ``neck``
joint, 17, is about 4 cm above it); every other joint is the benchmark joint of the same name.

Spec: ``expmap:PATH`` (a ``.txt`` file, or a folder through :func:`hrc_env.motion.expand`) with
options ``placement=none|operator``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hrc_env.errors import MotionError
from hrc_env.motion import register_source
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.motion.bvh import CMU_UNIT, Y_UP_TO_Z_UP
from hrc_env.motion.placement import PlacementConfig, compute_placement, placed_loader
from hrc_env.motion.processing import resample
from hrc_env.skeleton import JOINT_NAMES

#: Frame rate of the benchmark files (Hz).
SOURCE_FPS = 120.0
NUM_JOINTS38 = 38
#: Values per row: root position + one exponential map per joint.
ROW_VALUES = 3 + 3 * NUM_JOINTS38
#: Parent of each of the 38 joints (-1: root), from ``skeleton.json``.
PARENTS: tuple[int, ...] = (
    -1, 0, 1, 2, 3, 4, 5, 0, 7, 8, 9, 10, 11, 0, 13, 14, 15, 16, 17, 18, 15, 20, 21, 22, 23, 24,
    25, 23, 27, 15, 29, 30, 31, 32, 33, 34, 32, 36,
)
#: ``(38, 3)`` offset of each joint from its parent in the parent's frame (CMU length units).
OFFSETS = np.array([
    [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.65674, -1.80282, 0.62477], [2.5972, -7.13576, 0.0],
    [2.49236, -6.8477, 0.0], [0.19704, -0.54136, 2.14581], [0.0, 0.0, 1.11249], [0.0, 0.0, 0.0],
    [-1.6107, -1.80282, 0.62476], [-2.59502, -7.12977, 0.0], [-2.4678, -6.78024, 0.0],
    [-0.23024, -0.63258, 2.13368], [0.0, 0.0, 1.11569], [0.0, 0.0, 0.0],
    [0.01961, 2.0545, -0.14112], [0.01021, 2.06436, -0.05921], [0.0, 0.0, 0.0],
    [0.00713, 1.56711, 0.14968], [0.03429, 1.56041, -0.10006], [0.01305, 1.6256, -0.05265],
    [0.0, 0.0, 0.0], [3.54205, 0.90436, -0.17364], [4.86513, 0.0, 0.0], [3.35554, 0.0, 0.0],
    [0.0, 0.0, 0.0], [0.66117, 0.0, 0.0], [0.53306, 0.0, 0.0], [0.0, 0.0, 0.0],
    [0.5412, 0.0, 0.5412], [0.0, 0.0, 0.0], [-3.49802, 0.75994, -0.32616],
    [-5.02649, 0.0, 0.0], [-3.36431, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.73041, 0.0, 0.0],
    [-0.58887, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.59786, 0.0, 0.59786],
])
#: CHICO joint -> benchmark joints (indices into the 38) whose positions are averaged.
JOINT_MAP: dict[str, tuple[int, ...]] = {
    "pelvis": (0,),
    "r_hip": (8,),
    "r_knee": (9,),
    "r_ankle": (10,),
    "l_hip": (2,),
    "l_knee": (3,),
    "l_ankle": (4,),
    "nose": (18, 19),       # head base, head top
    "neck": (21, 30),       # l_shoulder, r_shoulder
    "r_shoulder": (30,),
    "r_elbow": (31,),
    "r_wrist": (32,),
    "l_shoulder": (21,),
    "l_elbow": (22,),
    "l_wrist": (23,),
}
PLACEMENTS = ("none", "operator")
DEFAULT_PLACEMENT = "operator"
#: Fewest rows a file must hold after dropping the reference row (one 25 fps output frame needs
#: one row; fewer than two rows carry no motion).
MIN_ROWS = 2


@dataclass(frozen=True)
class ExpmapConfig:
    """How a benchmark file becomes a Motion."""

    fps: float = CHICO_FPS
    """Output frame rate (CHICO's)."""
    source_fps: float = SOURCE_FPS
    """Row rate of the files (the benchmark's 120 Hz)."""
    unit: float = CMU_UNIT
    """Metres per CMU length unit (0.056444)."""
    drop_first_frame: bool = True
    """Drop row 0, the benchmark files' reference pose."""
    min_frames: int = MIN_ROWS
    """Fewest rows (after the reference row) a file must have."""
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    """Where the recording goes in the workcell (mode None: ``"operator"``)."""


def _cell_error(name: str, rows: list[str]) -> MotionError:
    """The first malformed row of ``rows`` (1-based line numbers) as an error."""
    for line_no, row in enumerate(rows, start=1):
        cells = row.split(",")
        if len(cells) != ROW_VALUES:
            return MotionError(f"{name}, line {line_no}: {len(cells)} values, expected "
                               f"{ROW_VALUES} (root position + 38 exponential maps)")
        for col, cell in enumerate(cells, start=1):
            try:
                value = float(cell)
            except ValueError:
                return MotionError(f"{name}, line {line_no}, value {col}: {cell.strip()[:30]!r} "
                                   f"is not a number")
            if not np.isfinite(value):
                return MotionError(f"{name}, line {line_no}, value {col}: {cell.strip()!r} is "
                                   f"not finite")
    return MotionError(f"{name}: malformed data")


def parse_expmap(path: str | Path) -> np.ndarray:
    """``(T, 117)`` rows of a benchmark file, every row checked; raises on the first bad one.

    The whole file is parsed by numpy at once; only when that fails are the rows walked to
    name the line and value that is wrong.
    """
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MotionError(f"expmap file {name!r} does not exist") from None
    except IsADirectoryError:
        raise MotionError(f"{name} is a folder; expand it with hrc_env.motion.expand or give a "
                          f"file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionError(f"cannot read expmap file {name!r}: {exc}") from None
    rows = text.replace("\r", "").rstrip("\n").split("\n")
    if not text.strip():
        raise MotionError(f"{name}: empty file, expected rows of {ROW_VALUES} comma-separated "
                          f"values")
    if any(not r.strip() for r in rows):
        blank = next(i for i, r in enumerate(rows, start=1) if not r.strip())
        raise MotionError(f"{name}, line {blank}: empty line inside the data")
    try:
        table = np.array(",".join(rows).split(","), dtype=np.float64)
    except ValueError:
        raise _cell_error(name, rows) from None
    if table.size != len(rows) * ROW_VALUES or not np.all(np.isfinite(table)):
        raise _cell_error(name, rows)
    table = table.reshape(len(rows), ROW_VALUES)
    return table


def rodrigues(expmap: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of ``(..., 3)`` exponential maps (batched Rodrigues).

    ``R = I + sin(t) K + (1 - cos(t)) K^2`` with ``t = |e|`` and ``K`` the cross-product matrix
    of ``e / t``; the zero map gives the identity. The benchmark composes these on row vectors
    (``p' = p @ R``, see :func:`forward_kinematics`).
    """
    e = np.asarray(expmap, dtype=np.float64)
    theta = np.linalg.norm(e, axis=-1)
    safe = np.where(theta > 1e-12, theta, 1.0)
    k = e / safe[..., None]
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    cross = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1),
                      np.stack([-ky, kx, zero], -1)], -2)
    s = np.sin(theta)[..., None, None]
    c = (1.0 - np.cos(theta))[..., None, None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    return eye + s * cross + c * (cross @ cross)


def forward_kinematics(table: np.ndarray) -> np.ndarray:
    """``(T, 38, 3)`` joint positions (CMU units, y up) of ``(T, 117)`` rows, all frames at once."""
    num_frames = table.shape[0]
    local = rodrigues(table[:, 3:].reshape(num_frames, NUM_JOINTS38, 3))  # (T, 38, 3, 3)
    positions = np.zeros((num_frames, NUM_JOINTS38, 3))
    rotations = np.zeros((num_frames, NUM_JOINTS38, 3, 3))
    for j, parent in enumerate(PARENTS):
        if parent < 0:
            positions[:, j] = table[:, :3]
            rotations[:, j] = local[:, j]
        else:
            r_parent = rotations[:, parent]
            positions[:, j] = np.einsum("b,tba->ta", OFFSETS[j], r_parent) + positions[:, parent]
            rotations[:, j] = local[:, j] @ r_parent
    return positions


def to_chico_joints(joint_positions: np.ndarray) -> np.ndarray:
    """``(T, 15, 3)`` CHICO joints from the 38 benchmark joint positions, by :data:`JOINT_MAP`."""
    return np.stack([joint_positions[:, list(JOINT_MAP[j])].mean(axis=1) for j in JOINT_NAMES],
                    axis=1)


def load_expmap(path: str | Path, config: ExpmapConfig = ExpmapConfig()) -> Motion:
    """Load a benchmark file as a 25 fps Motion placed in the workcell (see module doc)."""
    table = parse_expmap(path)
    if config.drop_first_frame:
        table = table[1:]
    if table.shape[0] < config.min_frames:
        raise MotionError(f"{path}: {table.shape[0]} frames of motion"
                          f"{' after the reference row' if config.drop_first_frame else ''}, "
                          f"need at least {config.min_frames}")
    joints = to_chico_joints(forward_kinematics(table))
    pos = (joints * config.unit) @ Y_UP_TO_Z_UP.T
    pos, _ = resample(pos, None, config.source_fps, config.fps)
    valid = np.ones(pos.shape[:2], dtype=bool)
    place = compute_placement(config.placement, DEFAULT_PLACEMENT, PLACEMENTS, pos, valid,
                              source_z0=0.0)
    stem = Path(path).stem
    metadata = {
        "file": str(path),
        "dataset": "expmap",
        "source_fps": config.source_fps,
        "source_units": f"{config.unit:.6f} m",
        "dropped_first_frame": config.drop_first_frame,
        "gaps": None,
        "placement": place.as_dict(),
        "synthetic_joints": [],
        "joint_semantics": {"nose": "midpoint of head base and head top",
                            "neck": "midpoint of the shoulder joints"},
    }
    action = re.sub(r"_\d+$", "", stem)
    return Motion(place.apply(pos), valid, config.fps, f"expmap:{path}", action, None, metadata)


register_source("expmap", placed_loader("expmap", load_expmap, ExpmapConfig))
