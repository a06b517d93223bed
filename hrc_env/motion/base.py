"""The one type every operator-motion source produces: :class:`Motion`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hrc_env.errors import MotionError
from hrc_env.skeleton import JOINT_NAMES, NUM_JOINTS

#: Frame rate of CHICO and of every Motion after loading (frames per second).
CHICO_FPS = 25.0


@dataclass(frozen=True)
class Motion:
    """A recorded or generated operator, as 15 CHICO joints over time.

    Attributes:
        positions: ``(T, 15, 3)`` float64 joint positions in metres, world frame (z up). Joints
            that the source does not record hold filled-in values (see ``valid``), never NaN.
        valid: ``(T, 15)`` bool, True where the position was measured (or generated) rather than
            filled in; metrics and training losses ignore invalid entries.
        fps: frames per second (25 for every loader's output; the env resamples a motion at
            another rate to its own, see :meth:`resampled`).
        source: the spec string it was loaded from, e.g. ``"procedural:hammer:0"``.
        action: the task the operator performs, if known (CHICO action stem or clip label).
        robot_points: ``(T, 9, 3)`` metres, CHICO's recorded robot chain base -> flange, if any.
        metadata: free-form provenance (file, subject, placement transform, gap report...).

    ``positions``, ``valid`` and ``robot_points`` are read-only views (the arrays passed in stay
    writable for their owner): the env and forecasters can share them without copying, and
    nothing downstream can edit a motion in place.
    """

    positions: np.ndarray
    valid: np.ndarray
    fps: float = CHICO_FPS
    source: str = ""
    action: str = ""
    robot_points: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (NUM_JOINTS, 3):
            raise MotionError(
                f"Motion positions must have shape (T, {NUM_JOINTS}, 3), got {pos.shape}"
                f" (source {self.source!r})"
            )
        valid = np.asarray(self.valid, dtype=bool)
        if valid.shape != pos.shape[:2]:
            raise MotionError(
                f"Motion valid mask must have shape {pos.shape[:2]}, got {valid.shape}"
            )
        if not np.all(np.isfinite(pos)):
            bad = np.argwhere(~np.isfinite(pos))[0]
            raise MotionError(
                f"Motion {self.source!r} has a non-finite position at frame {bad[0]}, "
                f"joint {JOINT_NAMES[bad[1]]} (fill gaps before building a Motion)"
            )
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise MotionError(f"Motion fps must be a positive number, got {self.fps!r}")
        if pos.shape[0] < 1:
            raise MotionError(f"Motion {self.source!r} has no frames")
        if self.robot_points is not None:
            rp = np.asarray(self.robot_points, dtype=np.float64)
            if rp.shape != (pos.shape[0], 9, 3):
                raise MotionError(
                    f"robot_points must have shape ({pos.shape[0]}, 9, 3), got {rp.shape}"
                )
            object.__setattr__(self, "robot_points", read_only(rp))
        object.__setattr__(self, "positions", read_only(pos))
        object.__setattr__(self, "valid", read_only(valid))

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Unpickled and deep-copied arrays come back writable; keep them read-only.
        for name, value in state.items():
            if isinstance(value, np.ndarray) and name in ("positions", "valid", "robot_points"):
                value = read_only(value)
            object.__setattr__(self, name, value)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.num_frames / self.fps

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        """Frames ``start:stop`` as a new Motion (same source and metadata; the times of a
        procedural clip's ``turns`` and ``impatient_reaches`` shifted to the slice's start,
        those outside it dropped)."""
        sl = slice(start, stop)
        rp = None if self.robot_points is None else self.robot_points[sl]
        meta = dict(self.metadata)
        first, last, _ = sl.indices(self.num_frames)
        t0, t1 = first / self.fps, last / self.fps
        for key in ("turns", "impatient_reaches"):
            if meta.get(key):
                meta[key] = [[t - t0, *rest] for t, *rest in meta[key] if t0 <= t < t1]
        return Motion(self.positions[sl], self.valid[sl], self.fps, self.source, self.action,
                      rp, meta)

    def resampled(self, fps: float) -> "Motion":
        """This motion at ``fps`` frames per second (itself when already there): positions and
        robot points linearly interpolated at ``t = k / fps`` over the motion's span, a frame
        valid where both source frames it lies between are (see
        :func:`hrc_env.motion.processing.resample`). ``metadata["resampled_from_fps"]`` keeps
        the original rate."""
        from hrc_env.motion.processing import resample

        fps = float(fps)
        if abs(self.fps - fps) <= 1e-9 * fps:
            return self
        positions, valid = resample(self.positions, self.valid, self.fps, fps)
        rp = None
        if self.robot_points is not None:
            rp, _ = resample(self.robot_points, None, self.fps, fps)
        meta = dict(self.metadata)
        meta.setdefault("resampled_from_fps", float(self.fps))
        return Motion(positions, valid, fps, self.source, self.action, rp, meta)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> "Motion":
        """Rigidly moved copy: ``p' = R p + t`` for joints and robot points."""
        r = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        rp = None if self.robot_points is None else self.robot_points @ r.T + t
        return Motion(self.positions @ r.T + t, self.valid, self.fps, self.source, self.action,
                      rp, dict(self.metadata))


def read_only(array) -> np.ndarray:
    """A non-writable view of ``array`` (the caller's array keeps its own flags)."""
    view = np.asarray(array).view()
    view.setflags(write=False)
    return view
