"""Validating motion files and summarising what is in them (``chico-hrc data inspect``).

:func:`inspect_path` loads every motion a file, folder, glob or spec names (see
:func:`hrc_env.motion.expand`) and reports, per motion: frames, duration and frame rate, the
valid fraction of each joint, the mean and spread of each bone's length (constant for a real
skeleton, so a large spread flags a bad mapping or tracking), and wrist speed percentiles
(plausible human hands stay under about 3 m/s), and how close the wrists come to the workcell's
robot base (where the placement put the operator relative to the robot). Files that fail to
load are listed with their error instead of stopping the run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hrc_env.errors import HRCError
from hrc_env.motion import expand, load
from hrc_env.motion.base import Motion
from hrc_env.skeleton import EDGES, JOINT_INDEX, JOINT_NAMES
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

#: Joints whose speed is summarised.
WRIST_JOINTS: tuple[str, ...] = ("r_wrist", "l_wrist")
SPEED_PERCENTILES = (50.0, 99.0)
REACH_PERCENTILES = (5.0, 50.0)


@dataclass(frozen=True)
class BoneStats:
    """Length of one bone over the frames where both its joints are valid (metres)."""

    name: str
    mean: float | None
    std: float | None
    frames: int


@dataclass(frozen=True)
class SpeedStats:
    """Speed of a set of joints between consecutive valid frames (m/s)."""

    p50: float
    p99: float
    max: float
    samples: int


@dataclass(frozen=True)
class ReachStats:
    """Distance of the valid wrists to the workcell's robot base over the clip (metres)."""

    min: float
    p5: float
    p50: float


@dataclass(frozen=True)
class MotionReport:
    """Summary of one loaded motion."""

    spec: str
    frames: int
    duration: float
    fps: float
    source_fps: float | None
    joint_coverage: dict[str, float]
    """Valid fraction of each joint."""
    bones: tuple[BoneStats, ...]
    wrist_speed: SpeedStats | None
    """None when no wrist is valid in two consecutive frames."""
    wrist_to_robot_base: ReachStats | None
    """None when no wrist is valid (meaningful for placed motions, not ``placement=none``)."""
    synthetic_joints: tuple[str, ...]
    long_gaps: int
    has_robot: bool
    load_seconds: float | None

    @property
    def max_bone_relative_std(self) -> float | None:
        """Largest std / mean over the bones that have valid frames."""
        rel = [b.std / b.mean for b in self.bones if b.mean]
        return max(rel) if rel else None

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["max_bone_relative_std"] = self.max_bone_relative_std
        return out


@dataclass(frozen=True)
class InspectResult:
    """Reports for every motion a path names, and the ones that failed to load."""

    path: str
    reports: tuple[MotionReport, ...]
    errors: tuple[tuple[str, str], ...]
    """(spec, error message) of each motion that failed to load."""

    @property
    def ok(self) -> bool:
        return not self.errors

    @property
    def total_duration(self) -> float:
        return float(sum(r.duration for r in self.reports))

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "ok": self.ok,
            "motions": len(self.reports),
            "total_duration": self.total_duration,
            "reports": [r.as_dict() for r in self.reports],
            "errors": [{"spec": s, "error": e} for s, e in self.errors],
        }


def _bone_stats(motion: Motion) -> tuple[BoneStats, ...]:
    edges = np.array(EDGES, dtype=np.intp)
    lengths = np.linalg.norm(
        motion.positions[:, edges[:, 0]] - motion.positions[:, edges[:, 1]], axis=-1
    )
    ok = motion.valid[:, edges[:, 0]] & motion.valid[:, edges[:, 1]]
    count = ok.sum(axis=0)
    safe = np.maximum(count, 1)
    mean = np.where(ok, lengths, 0.0).sum(axis=0) / safe
    var = np.where(ok, (lengths - mean) ** 2, 0.0).sum(axis=0) / safe
    return tuple(
        BoneStats(f"{JOINT_NAMES[a]}-{JOINT_NAMES[b]}",
                  float(mean[k]) if count[k] else None,
                  float(np.sqrt(var[k])) if count[k] else None, int(count[k]))
        for k, (a, b) in enumerate(EDGES)
    )


def joint_speeds(motion: Motion, joints: tuple[str, ...] = WRIST_JOINTS) -> np.ndarray:
    """Speeds (m/s) of ``joints`` between consecutive frames where both are valid, flattened."""
    idx = [JOINT_INDEX[j] for j in joints]
    pos = motion.positions[:, idx]
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=-1) * motion.fps
    ok = motion.valid[1:, idx] & motion.valid[:-1, idx]
    return speed[ok]


def wrist_reach(motion: Motion, workcell: Workcell = DEFAULT_WORKCELL) -> ReachStats | None:
    """How close the valid wrists come to ``workcell.robot_base``."""
    idx = [JOINT_INDEX[j] for j in WRIST_JOINTS]
    dist = np.linalg.norm(motion.positions[:, idx] - np.asarray(workcell.robot_base), axis=-1)
    dist = dist[motion.valid[:, idx]]
    if not dist.size:
        return None
    p5, p50 = np.percentile(dist, REACH_PERCENTILES)
    return ReachStats(float(dist.min()), float(p5), float(p50))


def inspect_motion(motion: Motion, load_seconds: float | None = None,
                   workcell: Workcell = DEFAULT_WORKCELL) -> MotionReport:
    """Summarise one motion (see the module docstring)."""
    speeds = joint_speeds(motion)
    wrist = None
    if speeds.size:
        p50, p99 = np.percentile(speeds, SPEED_PERCENTILES)
        wrist = SpeedStats(float(p50), float(p99), float(speeds.max()), int(speeds.size))
    meta = motion.metadata
    gaps = meta.get("gaps") or {}
    coverage = motion.valid.mean(axis=0)
    return MotionReport(
        spec=motion.source,
        frames=motion.num_frames,
        duration=motion.duration,
        fps=float(motion.fps),
        source_fps=meta.get("source_fps"),
        joint_coverage={n: float(c) for n, c in zip(JOINT_NAMES, coverage, strict=True)},
        bones=_bone_stats(motion),
        wrist_speed=wrist,
        wrist_to_robot_base=wrist_reach(motion, workcell),
        synthetic_joints=tuple(meta.get("synthetic_joints", ())),
        long_gaps=len(gaps.get("long_gaps", ())),
        has_robot=motion.robot_points is not None,
        load_seconds=load_seconds,
    )


def inspect_path(path: str) -> InspectResult:
    """Load and summarise every motion ``path`` names (a file, folder, glob or spec).

    Raises:
        MotionError: ``path`` names nothing (failures of single files are collected instead).
    """
    reports: list[MotionReport] = []
    errors: list[tuple[str, str]] = []
    for spec in expand(path):
        start = time.perf_counter()
        try:
            motion = load(spec)
        except HRCError as exc:
            errors.append((spec, str(exc)))
            continue
        reports.append(inspect_motion(motion, time.perf_counter() - start))
    return InspectResult(path, tuple(reports), tuple(errors))
