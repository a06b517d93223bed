"""Training and evaluation windows: 10 observed + 25 future frames cut from whole clips.

A window never crosses clips and never touches a frame where a joint the clip records is
missing (``valid`` False, e.g. a long occlusion); joints a clip never records (Vicon legs) stay
in the window but are masked out of losses and metrics. Clips are split into training and
validation *by clip*, never by window, so validation measures transfer to unseen recordings.

Motion comes from ``hrc_env.motion`` (imported lazily: the model code does not need it).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.layout import CHICO_LAYOUT, PoseLayout, body_frame, to_body

#: Recorded clips in ../shared/motion held out for validation (FACTS.md), as path suffixes.
RECORDED_VALIDATION = (
    "CollaborativeHammering/4.csv", "ObjectInspection/6.csv", "PickPlaceCloseHuman/0.csv",
    "PickPlaceCloseHuman/7.csv", "RobotHumanHandover/0.csv", "HumanRobotHandover/advanced_0.csv",
    "62_02.bvh", "62_13.bvh",
)
#: CMU-Mocap benchmark files (``expmap:``, ``<action>_<n>.txt``), split by clip number ``n``:
#: ``n % 5 == 2`` validation, ``n % 10 == 4`` test, the rest training. Walking (numbers 1-5 and
#: 13-52) lands in every split: validation 2, 17, 22, ..., 52 (9 clips), test 4, 14, 24, 34, 44.
EXPMAP_VALIDATION_MOD = (5, 2)
EXPMAP_TEST_MOD = (10, 4)
_EXPMAP_NUMBER = re.compile(r"_(\d+)\.txt$")
#: CHICO's official split by subject (FACTS.md); test subjects are never trained on.
CHICO_VALIDATION_SUBJECTS = ("S00", "S04")
CHICO_TEST_SUBJECTS = ("S02", "S03", "S18", "S19")
_CHICO_SUBJECT = re.compile(r"(?:^|[/\\])(S\d\d)(?:[/\\]|$)")


@dataclass(frozen=True)
class ClipInfo:
    """Where a clip came from: its spec, source kind (spec prefix) and action label."""

    spec: str
    source: str
    action: str

    @property
    def label(self) -> str:
        """Source row of the clip in reports: the source kind, except that benchmark (expmap)
        clips are reported as ``expmap/walking`` and ``expmap/other`` (the other actions)."""
        if self.source != "expmap":
            return self.source
        return "expmap/walking" if self.action.startswith("walking") else "expmap/other"

    @property
    def name(self) -> str:
        """Short clip label for tables: the spec without its source prefix and folders above
        the last two path parts."""
        arg = self.spec.partition(":")[2] or self.spec
        parts = re.split(r"[/\\]", arg)
        return "/".join(parts[-2:])


@dataclass(frozen=True)
class Windows:
    """Windows of several clips, in the world frame.

    Attributes:
        past: ``(N, T_in, V, 3)`` observed poses (m).
        future: ``(N, T_out, V, 3)`` poses to forecast (m).
        mask: ``(N, T_out, V)`` bool, True where the future joint was recorded.
        clip: ``(N,)`` index into ``clips``.
        clips: the clips the windows were cut from.
    """

    past: np.ndarray
    future: np.ndarray
    mask: np.ndarray
    clip: np.ndarray
    clips: tuple[ClipInfo, ...]

    def __len__(self) -> int:
        return int(self.past.shape[0])

    def select(self, index: np.ndarray) -> "Windows":
        return Windows(self.past[index], self.future[index], self.mask[index], self.clip[index],
                       self.clips)

    def body_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(past, future, mask)`` in each window's body frame, float32, for training."""
        origin, rot = body_frame(self.past, _layout_of(self))
        return (to_body(self.past, origin, rot).astype(np.float32),
                to_body(self.future, origin, rot).astype(np.float32), self.mask)


def _layout_of(w: Windows) -> PoseLayout:
    return PoseLayout(input_frames=w.past.shape[1], output_frames=w.future.shape[1],
                      num_joints=w.past.shape[2])


def clip_windows(positions: np.ndarray, valid: np.ndarray, layout: PoseLayout = CHICO_LAYOUT,
                 stride: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut one clip into windows (vectorised).

    Args:
        positions: ``(T, V, 3)`` joint positions (m).
        valid: ``(T, V)`` recorded flags.
        layout: window sizes.
        stride: frames between window starts.

    Returns:
        ``past (n, T_in, V, 3)``, ``future (n, T_out, V, 3)``, ``mask (n, T_out, V)``.
    """
    if stride < 1:
        raise ForecasterError(f"window stride must be >= 1, got {stride}")
    length = layout.input_frames + layout.output_frames
    v = layout.num_joints
    n_frames = positions.shape[0]
    empty = (np.zeros((0, layout.input_frames, v, 3)), np.zeros((0, layout.output_frames, v, 3)),
             np.zeros((0, layout.output_frames, v), bool))
    if n_frames < length:
        return empty
    recorded = valid.any(axis=0)  # joints this clip records at all
    bad = (~valid & recorded).any(axis=1).astype(np.int64)  # a recorded joint is missing
    bad_before = np.concatenate([[0], np.cumsum(bad)])
    starts = np.arange(0, n_frames - length + 1, stride)
    starts = starts[bad_before[starts + length] == bad_before[starts]]
    if starts.size == 0:
        return empty
    offsets = starts[:, None] + np.arange(length)[None, :]  # (n, L)
    seq = positions[offsets]  # (n, L, V, 3)
    seq_valid = valid[offsets]
    t_in = layout.input_frames
    return seq[:, :t_in], seq[:, t_in:], seq_valid[:, t_in:]


def make_windows(motions: Sequence, layout: PoseLayout = CHICO_LAYOUT,
                 stride: int | Mapping[str, int] = 1) -> Windows:
    """Windows of every motion (objects with ``positions``, ``valid``, ``source``, ``action``).

    ``stride`` is one stride for all, or a mapping from source kind (spec prefix, e.g.
    ``"procedural"``) to stride with ``"default"`` for the rest (1 if absent).
    """
    pasts, futures, masks, clips, index = [], [], [], [], []
    for i, m in enumerate(motions):
        spec = str(m.source)
        source = spec.partition(":")[0] if ":" in spec else "unknown"
        step = stride if isinstance(stride, int) else stride.get(source, stride.get("default", 1))
        positions = np.asarray(m.positions, dtype=np.float64)
        if positions.shape[1:] != (layout.num_joints, 3):
            raise ForecasterError(f"motion {m.source!r} has poses of shape {positions.shape[1:]},"
                                  f" expected ({layout.num_joints}, 3)")
        fps = float(getattr(m, "fps", layout.fps))
        if abs(fps - layout.fps) > 1e-6:
            raise ForecasterError(f"motion {m.source!r} is at {fps} fps; the forecaster "
                                  f"expects {layout.fps} fps")
        p, f, k = clip_windows(positions, np.asarray(m.valid, dtype=bool), layout, step)
        pasts.append(p)
        futures.append(f)
        masks.append(k)
        index.append(np.full(len(p), i, dtype=np.int64))
        clips.append(ClipInfo(spec, source, str(getattr(m, "action", "") or "")))
    if not motions:
        raise ForecasterError("no motion clips given")
    return Windows(np.concatenate(pasts), np.concatenate(futures), np.concatenate(masks),
                   np.concatenate(index), tuple(clips))


# -- loading and splitting clips -------------------------------------------------------------

def expand_specs(specs: Iterable[str]) -> list[str]:
    """Expand folder specs (``hrc_env.motion.expand``) into one spec per clip, keeping order."""
    from hrc_env import motion

    out: list[str] = []
    expand = getattr(motion, "expand", None)
    for spec in specs:
        out.extend(expand(spec) if expand is not None else [spec])
    return out


def load_motions(specs: Iterable[str]) -> list:
    """Load every clip of ``specs`` (folders expanded) with ``hrc_env.motion.load``."""
    from hrc_env import motion

    return [motion.load(s) for s in expand_specs(specs)]


def split_role(spec: str) -> str:
    """``"train"``, ``"val"`` or ``"test"`` for a clip spec under the default split: CHICO's
    official subjects, the recorded validation clips of FACTS.md, the benchmark files by number
    (:data:`EXPMAP_VALIDATION_MOD`); everything else trains."""
    source, _, arg = spec.partition(":")
    norm = arg.replace("\\", "/")
    if source == "expmap":
        number = _EXPMAP_NUMBER.search(norm.partition("?")[0])
        if number:
            n = int(number.group(1))
            if n % EXPMAP_VALIDATION_MOD[0] == EXPMAP_VALIDATION_MOD[1]:
                return "val"
            if n % EXPMAP_TEST_MOD[0] == EXPMAP_TEST_MOD[1]:
                return "test"
        return "train"
    if source == "chico":
        match = _CHICO_SUBJECT.search(norm)
        if match and match.group(1) in CHICO_TEST_SUBJECTS:
            return "test"
        if match and match.group(1) in CHICO_VALIDATION_SUBJECTS:
            return "val"
        return "train"
    if any(norm.endswith(s) for s in RECORDED_VALIDATION):
        return "val"
    return "train"


def split_specs(specs: Sequence[str]) -> dict[str, list[str]]:
    """Group clip specs by :func:`split_role`."""
    groups: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for s in specs:
        groups[split_role(s)].append(s)
    return groups
