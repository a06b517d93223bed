"""Turning raw recorded joint tracks into clean 25 fps motions.

Three steps that recorded sources share, each a pure numpy function over ``(T, J, 3)`` arrays:

* :func:`fill_gaps` closes occlusion gaps (NaN runs) per joint: gaps up to a few samples are
  linearly interpolated and stay valid; longer ones (and gaps touching either end of the
  recording) are filled too, so positions are never NaN, but marked invalid and reported.
* :func:`resample` linearly interpolates positions at ``t = k / fps`` (CHICO's 25 fps).
* :func:`synthesize_legs` fills in hips, knees and ankles for upper-body-only recordings from the
  pelvis and the shoulder line (the fill-in documented with the Vicon data), flagged invalid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hrc_env.errors import MotionError
from hrc_env.skeleton import JOINT_INDEX, JOINT_NAMES

#: Tolerance (in source samples) below which a resampling time counts as exactly on a sample.
_ON_SAMPLE = 1e-6

#: Joints the leg fill-in writes, in CHICO order.
LEG_JOINTS: tuple[str, ...] = ("r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle")


# ---------------------------------------------------------------------------------------------
# Gaps
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gap:
    """One run of missing samples of one joint, in source rows ``start:stop``."""

    joint: str
    start: int
    stop: int
    interpolated: bool
    """True if it was short enough to interpolate (the filled samples stay valid)."""

    @property
    def rows(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class GapReport:
    """Every occlusion gap of a recording and how it was treated."""

    fps: float
    """Sample rate the rows refer to (the source's, before resampling)."""
    max_interpolated_rows: int
    """Longest gap that was interpolated; longer ones are filled but marked invalid."""
    gaps: tuple[Gap, ...] = ()

    @property
    def long_gaps(self) -> tuple[Gap, ...]:
        return tuple(g for g in self.gaps if not g.interpolated)

    @property
    def longest(self) -> int:
        """Length in rows of the longest gap (0 when there is none)."""
        return max((g.rows for g in self.gaps), default=0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary for ``Motion.metadata``."""
        return {
            "fps": self.fps,
            "max_interpolated_rows": self.max_interpolated_rows,
            "num_gaps": len(self.gaps),
            "interpolated_rows": int(sum(g.rows for g in self.gaps if g.interpolated)),
            "longest_rows": self.longest,
            "long_gaps": [
                {"joint": g.joint, "start": g.start, "stop": g.stop, "rows": g.rows,
                 "seconds": g.rows / self.fps}
                for g in self.long_gaps
            ],
        }


def _runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of True in each column of a ``(T, J)`` mask: ``(joint, start, stop)`` arrays."""
    t, j = missing.shape
    padded = np.zeros((j, t + 2), dtype=np.int8)
    padded[:, 1:-1] = missing.T
    step = np.diff(padded, axis=1)
    joint_a, starts = np.nonzero(step == 1)
    _, stops = np.nonzero(step == -1)  # row-major order keeps starts and stops paired
    return joint_a, starts, stops


def fill_gaps(
    positions: np.ndarray,
    max_interpolated_rows: int,
    fps: float,
    joint_names: tuple[str, ...] = JOINT_NAMES,
    track: np.ndarray | None = None,
    margin_rows: int = 0,
) -> tuple[np.ndarray, np.ndarray, GapReport]:
    """Fill NaN runs of each joint; interpolate the short ones, mark the others invalid.

    Args:
        positions: ``(T, J, 3)``; a joint is missing in a row where any coordinate is NaN.
        max_interpolated_rows: gaps of at most this many rows with a measurement on both sides
            are linearly interpolated and stay valid. Longer gaps are interpolated as well (so
            nothing is NaN) and gaps at either end hold the nearest measurement; both are
            marked invalid and listed as long gaps.
        fps: sample rate of the rows (for the report).
        joint_names: names of the ``J`` joints (for the report).
        track: ``(J,)`` bool, the joints to treat; others are left as they are (e.g. legs a
            source never records) and come back invalid. Default: every joint.
        margin_rows: measured rows within this many rows of a long gap are marked invalid too
            (a tracker's last samples before it loses an object, and first after, jump).

    Returns:
        ``(filled positions, valid (T, J), GapReport)``.

    Raises:
        MotionError: a tracked joint has no measurement at all.
    """
    pos = np.array(positions, dtype=np.float64, copy=True)
    num_rows, num_joints = pos.shape[:2]
    track = np.ones(num_joints, dtype=bool) if track is None else np.asarray(track, dtype=bool)
    missing = np.any(~np.isfinite(pos), axis=-1) & track
    never = track & missing.all(axis=0)
    if never.any():
        names = [joint_names[j] for j in np.flatnonzero(never)]
        raise MotionError(f"joints {names} have no measurement in any of the {num_rows} rows")

    rows = np.arange(num_rows)[:, None]
    # Index of the last measured row at or before each row, and the first at or after it.
    prev = np.maximum.accumulate(np.where(missing, -1, rows), axis=0)
    after = np.where(missing, num_rows, rows)
    nxt = np.minimum.accumulate(after[::-1], axis=0)[::-1]
    has_prev, has_next = prev >= 0, nxt < num_rows
    lo = np.where(has_prev, prev, nxt).clip(0, num_rows - 1)
    hi = np.where(has_next, nxt, prev).clip(0, num_rows - 1)
    span = np.maximum(hi - lo, 1)
    w = np.where(hi > lo, (rows - lo) / span, 0.0)[..., None]
    cols = np.arange(num_joints)[None, :]
    interp = (1.0 - w) * pos[lo, cols] + w * pos[hi, cols]
    pos = np.where(missing[..., None], interp, pos)

    gap_len = nxt - prev - 1
    short = missing & has_prev & has_next & (gap_len <= max_interpolated_rows)
    long = missing & ~short
    if margin_rows > 0 and long.any():
        # Dilate the long-gap rows by margin_rows along time with a running count.
        count = np.concatenate([np.zeros((1, num_joints)), np.cumsum(long, axis=0)])
        lo_row = np.clip(np.arange(num_rows) - margin_rows, 0, num_rows)
        hi_row = np.clip(np.arange(num_rows) + margin_rows + 1, 0, num_rows)
        long = (count[hi_row] - count[lo_row]) > 0
    valid = ~long & track

    joint_idx, starts, stops = _runs(missing)
    gaps = tuple(
        Gap(joint_names[j], int(a), int(b), bool(short[a, j]))
        for j, a, b in zip(joint_idx, starts, stops, strict=True)
    )
    return pos, valid, GapReport(float(fps), int(max_interpolated_rows), gaps)


# ---------------------------------------------------------------------------------------------
# Resampling
# ---------------------------------------------------------------------------------------------
def resample(
    values: np.ndarray, valid: np.ndarray | None, source_fps: float, target_fps: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Linearly interpolate a ``(T, ...)`` track at ``t = k / target_fps``.

    The output covers the recording's span, ``floor((T - 1) * target / source) + 1`` frames. An
    output frame is valid where the source samples it interpolates between are both valid (or
    the one it falls on exactly, e.g. every 4th row for 100 -> 25 fps).
    """
    values = np.asarray(values, dtype=np.float64)
    if not (np.isfinite(source_fps) and source_fps > 0 and np.isfinite(target_fps)
            and target_fps > 0):
        raise MotionError(f"frame rates must be positive, got {source_fps} -> {target_fps}")
    num_rows = values.shape[0]
    if num_rows < 1:
        raise MotionError("cannot resample a recording with no frames")
    ratio = source_fps / target_fps
    num_out = int(np.floor((num_rows - 1) / ratio + _ON_SAMPLE)) + 1
    s = np.arange(num_out) * ratio
    i0 = np.floor(s + _ON_SAMPLE).astype(np.intp).clip(0, num_rows - 1)
    w = s - i0
    w[np.abs(w) < _ON_SAMPLE] = 0.0
    i1 = np.minimum(i0 + 1, num_rows - 1)
    shape = (num_out,) + (1,) * (values.ndim - 1)
    out = (1.0 - w).reshape(shape) * values[i0] + w.reshape(shape) * values[i1]
    if valid is None:
        return out, None
    valid = np.asarray(valid, dtype=bool)
    on_sample = (w == 0.0).reshape((num_out,) + (1,) * (valid.ndim - 1))
    out_valid = valid[i0] & (valid[i1] | on_sample)
    return out, out_valid


# ---------------------------------------------------------------------------------------------
# Synthetic legs
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SyntheticLegs:
    """Leg fill-in for upper-body recordings: vertical legs under a pelvis point.

    With ``lat`` the horizontal unit vector from the right to the left shoulder:
    hip = pelvis -/+ ``half_hip_width`` * lat - ``hip_drop`` * z, knee = hip - ``thigh`` * z,
    ankle = knee - ``shank`` * z (the fill-in documented with the Vicon data, in metres).
    The joints are a stand-in so that positions are never NaN; they are always marked invalid.
    """

    half_hip_width: float = 0.090
    """Lateral distance of each hip joint from the pelvis point (m)."""
    hip_drop: float = 0.080
    """Height of the pelvis point above the hip joints (m)."""
    thigh: float = 0.420
    """Hip to knee (m), before any fitting to the floor."""
    shank: float = 0.400
    """Knee to ankle (m), before any fitting to the floor."""
    fit_to_floor: bool = True
    """Scale thigh and shank (one factor per recording) so that the median ankle height equals
    ``ankle_height``, when the floor (z = 0) is known, i.e. after placement in the workcell."""
    ankle_height: float = 0.075
    """Height of the ankle joint above the floor when standing (m; CMU: 61-73 mm at its lowest)."""
    scale_range: tuple[float, float] = (0.8, 1.35)
    """Bounds on the fitted leg scale; a pelvis track outside them is left floating/sinking."""
    lateral_min: float = 1e-6
    """Below this horizontal shoulder separation (m) the previous lateral direction is kept."""


@dataclass(frozen=True)
class LegFill:
    """What :func:`synthesize_legs` did."""

    joints: tuple[str, ...]
    scale: float
    """Factor applied to thigh and shank (1 without fitting)."""
    fitted: bool

    def as_dict(self) -> dict[str, Any]:
        return {"joints": list(self.joints), "leg_scale": self.scale,
                "fitted_to_floor": self.fitted}


def _lateral_axis(positions: np.ndarray, min_norm: float) -> np.ndarray:
    """``(T, 3)`` horizontal unit vectors from the right to the left shoulder."""
    lat = positions[:, JOINT_INDEX["l_shoulder"]] - positions[:, JOINT_INDEX["r_shoulder"]]
    lat[:, 2] = 0.0
    norm = np.linalg.norm(lat, axis=-1)
    ok = norm > min_norm
    if not ok.any():
        raise MotionError("cannot place synthetic legs: the shoulders never separate horizontally")
    # Rows with coincident shoulders take the lateral axis of the nearest earlier good row.
    idx = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
    idx[idx < 0] = np.flatnonzero(ok)[0]
    return lat[idx] / norm[idx, None]


def synthesize_legs(
    positions: np.ndarray, legs: SyntheticLegs = SyntheticLegs(), floor_known: bool = False
) -> tuple[np.ndarray, LegFill]:
    """Write synthetic hips, knees and ankles into a copy of ``(T, 15, 3)`` positions (m, z up).

    ``floor_known`` says the world floor is at z = 0, which enables ``legs.fit_to_floor``.
    """
    pos = np.array(positions, dtype=np.float64, copy=True)
    up = np.array([0.0, 0.0, 1.0])
    lat = _lateral_axis(pos, legs.lateral_min)
    pelvis = pos[:, JOINT_INDEX["pelvis"]]
    scale, fitted = 1.0, False
    if legs.fit_to_floor and floor_known:
        hip_height = float(np.median(pelvis[:, 2])) - legs.hip_drop
        scale = (hip_height - legs.ankle_height) / (legs.thigh + legs.shank)
        scale = float(np.clip(scale, *legs.scale_range))
        fitted = True
    thigh, shank = scale * legs.thigh, scale * legs.shank
    for side, sign in (("r", -1.0), ("l", 1.0)):
        hip = pelvis + sign * legs.half_hip_width * lat - legs.hip_drop * up
        pos[:, JOINT_INDEX[f"{side}_hip"]] = hip
        pos[:, JOINT_INDEX[f"{side}_knee"]] = hip - thigh * up
        pos[:, JOINT_INDEX[f"{side}_ankle"]] = hip - (thigh + shank) * up
    return pos, LegFill(LEG_JOINTS, scale, fitted)

