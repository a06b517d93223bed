"""Validating motion files and summarising what is in them (``chico-hrc data inspect``).

:func:`inspect_path` loads every motion a file, folder, glob or spec names (see
:func:`hrc_env.motion.expand`) and reports, per motion: frames, duration and frame rate, the
valid fraction of each joint, the mean and spread of each bone's length (constant for a real
skeleton, so a large spread flags a bad mapping or tracking), and wrist speed percentiles
(plausible human hands stay under about 3 m/s), and how close the wrists come to the workcell's
robot base (where the placement put the operator relative to the robot). Files that fail to
load are listed with their error instead of stopping the run.

Each motion is also checked for plausibility (:func:`plausibility_problems`); a problem counts
as an error, like a file that fails to load: a bone longer than :data:`MAX_BONE_LENGTH`, a body
larger than :data:`MAX_BODY_EXTENT` or smaller than :data:`MIN_BODY_EXTENT` (wrong units), a
joint faster than :data:`MAX_SUSTAINED_SPEED` over :data:`SPEED_WINDOW_S`, or a clip shorter
than the env accepts (``EnvConfig().min_motion_frames``).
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

# Plausibility limits of a human body (metres, seconds). They sit well outside what the recorded
# data shows and far inside what a wrong unit or a broken mapping produces (mm read as m: x1000).
# Measured on the 52 clips of ../shared/motion (CMU BVH, Vicon CSV) and the procedural actions:
# longest mean bone 0.46 m (0.53 m in a single frame), body extent (median per clip)
# 0.72-1.54 m, fastest joint over 0.2 s 5.0 m/s (a stepping ankle in CMU 62_13; 7.6 m/s frame
# to frame, a Vicon tracking jump), shortest clip 118 frames.
#: Longest mean bone length: the longest CHICO bone is the thigh or the spine segment (about
#: 0.45-0.5 m for a tall adult; the data's longest is about 0.5 m).
MAX_BONE_LENGTH = 0.7
#: Largest body extent (median over frames of the largest distance between two valid joints:
#: head to ankle, or ankle to a raised wrist); a 2.1 m person reaching up spans about 2.4 m.
MAX_BODY_EXTENT = 2.5
#: Smallest body extent: even the upper body alone (head to hip, shoulder to shoulder) spans
#: more than 0.3 m; a body read in the wrong unit (m as mm) spans millimetres.
MIN_BODY_EXTENT = 0.3
#: Fastest joint speed sustained over SPEED_WINDOW_S (m/s): a fast punch or throw peaks at
#: around 10 m/s at the hand for a few tens of ms; averaged over 0.2 s it stays well below.
MAX_SUSTAINED_SPEED = 10.0
#: Window over which MAX_SUSTAINED_SPEED is measured (s): a one-frame tracking jump that
#: returns does not count, a body that really moves that fast does.
SPEED_WINDOW_S = 0.2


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
    body_extent: float | None = None
    """Median over frames of the largest distance between two valid joints (m)."""
    max_sustained_speed: float | None = None
    """Fastest joint displacement over SPEED_WINDOW_S, divided by it (m/s)."""
    problems: tuple[str, ...] = ()
    """Why the motion is implausible or unusable in the env (empty when it is fine)."""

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
    def implausible(self) -> tuple[MotionReport, ...]:
        """The loaded motions with plausibility problems."""
        return tuple(r for r in self.reports if r.problems)

    @property
    def error_count(self) -> int:
        """Files that failed to load plus motions with problems."""
        return len(self.errors) + len(self.implausible)

    @property
    def ok(self) -> bool:
        return self.error_count == 0

    @property
    def total_duration(self) -> float:
        return float(sum(r.duration for r in self.reports))

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "ok": self.ok,
            "motions": len(self.reports),
            "total_duration": self.total_duration,
            "error_count": self.error_count,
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


def sustained_speeds(motion: Motion, window_s: float = SPEED_WINDOW_S) -> np.ndarray:
    """Speeds (m/s) of every joint over ``window_s`` (displacement between frames ``t`` and
    ``t + k``, both valid, divided by ``k / fps``), flattened; empty for shorter clips."""
    k = max(1, int(round(window_s * motion.fps)))
    if motion.num_frames <= k:
        return np.zeros(0)
    pos, valid = motion.positions, motion.valid
    speed = np.linalg.norm(pos[k:] - pos[:-k], axis=-1) * (motion.fps / k)
    return speed[valid[k:] & valid[:-k]]


def body_extents(motion: Motion) -> np.ndarray:
    """``(T,)`` largest distance between two valid joints in each frame (m; 0 with fewer than
    two valid joints)."""
    pos = motion.positions
    gaps = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)  # (T, J, J)
    both = motion.valid[:, :, None] & motion.valid[:, None, :]
    return np.where(both, gaps, 0.0).max(axis=(1, 2))


def env_min_frames() -> tuple[int, float]:
    """The shortest motion the env with default settings accepts: (frames, at fps)."""
    from hrc_env.config import EnvConfig

    cfg = EnvConfig()
    return cfg.min_motion_frames, 1.0 / cfg.frame_dt


def plausibility_problems(motion: Motion, bones: tuple[BoneStats, ...], extent: float | None,
                          speed: float | None) -> tuple[str, ...]:
    """Reasons a motion is not a plausible human body, or too short for the env."""
    problems = []
    long = [b for b in bones if b.mean is not None and b.mean > MAX_BONE_LENGTH]
    if long:
        worst = max(long, key=lambda b: b.mean)
        problems.append(f"{len(long)} bones longer than {MAX_BONE_LENGTH} m (longest "
                        f"{worst.name} {worst.mean:.4g} m): coordinates not in metres?")
    if extent is not None and not MIN_BODY_EXTENT <= extent <= MAX_BODY_EXTENT:
        problems.append(f"body extent {extent:.4g} m outside {MIN_BODY_EXTENT}-"
                        f"{MAX_BODY_EXTENT} m: coordinates not in metres?")
    if speed is not None and speed > MAX_SUSTAINED_SPEED:
        problems.append(f"a joint moves at {speed:.4g} m/s over {SPEED_WINDOW_S} s (limit "
                        f"{MAX_SUSTAINED_SPEED} m/s): wrong frame rate or tracking jumps?")
    need, env_fps = env_min_frames()
    frames = motion.resampled(env_fps).num_frames
    if frames < need:
        problems.append(f"{frames} frames at {env_fps:g} fps; the env needs at least {need}")
    return tuple(problems)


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
    bones = _bone_stats(motion)
    extents = body_extents(motion)[motion.valid.sum(axis=1) >= 2]
    extent = float(np.median(extents)) if extents.size else None
    sustained = sustained_speeds(motion)
    fastest = float(sustained.max()) if sustained.size else None
    return MotionReport(
        spec=motion.source,
        frames=motion.num_frames,
        duration=motion.duration,
        fps=float(motion.fps),
        source_fps=meta.get("source_fps"),
        joint_coverage={n: float(c) for n, c in zip(JOINT_NAMES, coverage, strict=True)},
        bones=bones,
        wrist_speed=wrist,
        wrist_to_robot_base=wrist_reach(motion, workcell),
        synthetic_joints=tuple(meta.get("synthetic_joints", ())),
        long_gaps=len(gaps.get("long_gaps", ())),
        has_robot=motion.robot_points is not None,
        load_seconds=load_seconds,
        body_extent=extent,
        max_sustained_speed=fastest,
        problems=plausibility_problems(motion, bones, extent, fastest),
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
