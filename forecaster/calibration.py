"""Split-conformal forecast margins: how far the true pose can be from the forecast.

A forecaster's error is measured on held-out windows (validation clips and validation-split
procedural operators, never the test split). For each window, look-ahead frame ``k`` and joint
group ``g``, the *score* is the largest Euclidean error (m) over the group's recorded joints, so
one radius covers the whole group at once. For a miscoverage level ``alpha`` the radius is the
conformal quantile of the ``n`` scores: the ``ceil((n + 1) (1 - alpha))``-th smallest. If a new
window is exchangeable with the calibration windows, its score at that frame is at most the
radius with probability at least ``1 - alpha`` (split conformal prediction; Vovk et al. 2005,
Lei et al. 2018). Windows of one clip overlap and are not independent, and a recording unlike
the calibration clips is not exchangeable with them: ``chico-hrc eval coverage`` measures how
close the guarantee holds per source.

The safety shield inflates each forecast limb capsule by :meth:`Calibration.limb_margins`; a
forecaster without a calibration file gets :func:`default_margins` (and the shield warns).

**Locally weighted (normalised) margins** (``Calibration.scale``, file version 2): the score is
the error divided by a scale ``sigma(x)`` computed from what is observed (:class:`Scale`: the
operator's recent joint speeds, or the forecast's own displacement, plus a floor speed, times
the look-ahead), and the radius at run time is the conformal quantile of those scores times
``sigma(x)`` (:meth:`Calibration.adaptive_margins`). The per-frame guarantee is the same (sigma
is a fixed function of the window's observed part), but the radius is small when the operator
is still and large when they move.
**Clearance radii** (``Calibration.clearance_m``, file version 3, :mod:`forecaster.clearance`):
the quantiles of how much closer than forecast the operator truly comes to the robot, per
look-ahead frame; ``ShieldConfig(margins="clearance")`` inflates every limb by them.
Files are JSON (``save`` / ``load``), never pickles.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forecaster.errors import ForecasterError

#: Miscoverage levels a calibration stores by default (sorted ascending).
DEFAULT_ALPHAS: tuple[float, ...] = (0.01, 0.02, 0.05, 0.07, 0.1, 0.2, 0.3, 0.5)
#: The level the calibration API and CLI report when not told one (cover the true pose 90 % of
#: the time; the verified shield's own default is ``ShieldConfig.alpha``).
DEFAULT_ALPHA = 0.1
NUM_JOINTS = 15
#: Wrists and elbows (the joints that move fastest and reach the robot) and the rest.
ARMS = (10, 11, 13, 14)
BODY = tuple(j for j in range(NUM_JOINTS) if j not in ARMS)
#: Named joint groupings. The shipped files use "all": covering the whole body at once with
#: "arms_body" raises the arms' radii (the limbs nearest the robot) by about 20 % to cut the
#: body's by about 30 % (validation data, docs/calibration.md).
GROUPINGS: dict[str, dict[str, tuple[int, ...]]] = {
    "all": {"all": tuple(range(NUM_JOINTS))},
    "arms_body": {"arms": ARMS, "body": BODY},
}
DEFAULT_GROUPING = "all"
#: Window strides per source for calibration from specs: recorded clips every frame (as the
#: forecaster's validation), procedural operators every 5th frame (60 s clips give ~290 each).
DEFAULT_STRIDE: dict[str, int] = {"default": 1, "procedural": 5}
#: ``operators:SPLIT:N[:START]`` in a data list: procedural operators START..START+N-1 of an
#: ``agents.wrappers.SEED_SPLITS`` split (the operators ``chico-hrc eval curves --split`` plays).
OPERATORS_PREFIX = "operators"

#: Default margin for a forecaster without calibration (m), the same for every joint: it grows
#: linearly from DEFAULT_MARGIN_OFFSET_M at zero look-ahead to DEFAULT_MARGIN_M at
#: DEFAULT_MARGIN_AT_S (0.15 m + 0.5 m/s x look-ahead: 0.17 m at 40 ms, 0.35 m at 0.4 s, 0.65 m
#: at 1 s). At that slope, 0.15 m is the smallest offset that bounds the zero-velocity
#: forecaster's calibrated radius at alpha = 0.1 at every frame (validation data of the shipped
#: files: 0.34 m at 0.4 s, 0.58 m at 1 s): a forecaster no better than holding the last pose is
#: still covered about 90 % of the time, a better one conservatively.
DEFAULT_MARGIN_M = 0.65
DEFAULT_MARGIN_AT_S = 1.0
DEFAULT_MARGIN_OFFSET_M = 0.15

#: Shipped calibration file names in ``assets/`` per forecaster name.
SHIPPED_FILES: dict[str, str] = {
    "sesgcn": "sesgcn_student.calibration.json",
    "sts": "sts_gcn.calibration.json",
    "dctmlp": "dctmlp.calibration.json",
    "dctmlp_gated": "dctmlp_gated.calibration.json",
    "zero_velocity": "zero_velocity.calibration.json",
    "const_velocity": "const_velocity.calibration.json",
}
SUFFIX = ".calibration.json"
FORMAT = "chico-hrc.calibration"
VERSION = 3
#: Oldest file version read (version 1: unconditional radii only, no scale).
MIN_VERSION = 1
_ALPHA_TOL = 1e-9
_MIN_SCALE_M = 1e-6  # floor of a group's scale in joint_radii (a group that never errs)


class CalibrationError(ForecasterError):
    """A calibration file or request is invalid (names the file and field)."""


#: Kinds of observed scale (``Scale.kind``) and how joints are pooled (``Scale.reduce``).
SCALE_KINDS = ("speed", "displacement")
SCALE_REDUCE = ("joint", "max", "mean")


@dataclass(frozen=True)
class Scale:
    """The observed scale ``sigma(x)`` of locally weighted split conformal margins.

    ``sigma[k, j] = (s_j + floor_mps) * t_k`` (m) for look-ahead ``t_k = (k + 1) dt``, where
    ``s_j`` (m/s) is, for ``kind="speed"``, joint j's speed over the last ``frames`` observed
    frames, or for ``kind="displacement"``, the forecast's displacement of joint j from the last
    observed frame divided by ``t_k``. ``reduce`` pools ``s`` over the body: ``"joint"`` keeps
    each joint's own, ``"max"`` / ``"mean"`` give every joint the body's largest / mean (the
    validation data showed whole-body activity predicts the error better than a joint's own
    speed: a still joint starts moving with the body). ``floor_mps`` keeps the radius of a still
    operator above zero (they can start to move).
    """

    kind: str = "speed"
    reduce: str = "max"
    floor_mps: float = 0.2
    frames: int = 3

    def __post_init__(self) -> None:
        self.check("<Scale>")

    def check(self, where: str) -> None:
        def bad(name: str, why: str) -> CalibrationError:
            return CalibrationError(f"calibration {where}: field 'scale.{name}' {why}")

        if self.kind not in SCALE_KINDS:
            raise bad("kind", f"is {self.kind!r}; valid: {', '.join(SCALE_KINDS)}")
        if self.reduce not in SCALE_REDUCE:
            raise bad("reduce", f"is {self.reduce!r}; valid: {', '.join(SCALE_REDUCE)}")
        if not (isinstance(self.floor_mps, (int, float)) and not isinstance(self.floor_mps, bool)
                and math.isfinite(self.floor_mps) and self.floor_mps > 0):
            raise bad("floor_mps", f"must be a number > 0 m/s, got {self.floor_mps!r}")
        if not _is_int(self.frames, 1):
            raise bad("frames", f"must be an integer >= 1, got {self.frames!r}")

    def to_json(self) -> dict:
        return {"kind": self.kind, "reduce": self.reduce, "floor_mps": float(self.floor_mps),
                "frames": int(self.frames)}

    def sigma(self, past: np.ndarray, pred: np.ndarray, dt: float) -> np.ndarray:
        """``(..., T, 15)`` scale (m) from ``past`` ``(..., P, 15, 3)`` and the forecast
        ``pred`` ``(..., T, 15, 3)`` (vectorised over leading axes)."""
        past = np.asarray(past, dtype=np.float64)
        pred = np.asarray(pred, dtype=np.float64)
        horizon = pred.shape[-3]
        t = dt * np.arange(1, horizon + 1)
        if self.kind == "speed":
            m = min(self.frames, past.shape[-3] - 1)
            if m < 1:
                raise CalibrationError("a speed scale needs at least 2 observed frames")
            d = past[..., -1, :, :] - past[..., -1 - m, :, :]
            s = np.sqrt(np.einsum("...i,...i->...", d, d))[..., None, :] / (m * dt)  # (..,1,15)
        else:
            d = pred - past[..., -1:, :, :]
            s = np.sqrt(np.einsum("...i,...i->...", d, d)) / t[:, None]  # (..., T, 15)
        if self.reduce == "max":
            s = s.max(axis=-1, keepdims=True)
        elif self.reduce == "mean":
            s = s.mean(axis=-1, keepdims=True)
        shape = np.broadcast_shapes(s.shape[:-2], pred.shape[:-3]) + (horizon, NUM_JOINTS)
        return np.broadcast_to((s + self.floor_mps) * t[:, None], shape)


def _scale_from_json(value, where: str) -> Scale:
    if not isinstance(value, dict):
        raise CalibrationError(f"calibration {where}: field 'scale' must be an object "
                               "{kind, reduce, floor_mps, frames}, got "
                               f"{type(value).__name__}")
    unknown = sorted(set(value) - {"kind", "reduce", "floor_mps", "frames"})
    if unknown:
        raise CalibrationError(f"calibration {where}: field 'scale' has unknown keys {unknown}")
    missing = [k for k in ("kind", "reduce", "floor_mps", "frames") if k not in value]
    if missing:
        raise CalibrationError(f"calibration {where}: field 'scale' misses {missing}")
    scale = object.__new__(Scale)  # validate with the file's name, not "<Scale>"
    for k in ("kind", "reduce", "floor_mps", "frames"):
        object.__setattr__(scale, k, value[k])
    scale.check(where)
    return scale


# -- the calibration ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Calibration:
    """Per-frame, per-joint-group forecast error radii at several miscoverage levels.

    Attributes:
        alphas: miscoverage levels, sorted ascending, each in (0, 1).
        horizon: forecast frames covered (25).
        dt: seconds between forecast frames (0.04).
        groups: group name -> joint indices; every one of the 15 joints in exactly one group.
        radii_m: ``(len(alphas), len(groups), horizon)`` radii in metres (finite, >= 0), groups
            in the order of ``groups``.
        n_windows: calibration windows.
        sources: clip specs the windows were cut from.
        forecaster: forecaster name or checkpoint file name.
        checkpoint_sha256: SHA-256 of the checkpoint file calibrated ("" for the baselines);
            :func:`calibration_for` refuses a file whose checkpoint has changed since.
        scale: the observed scale of locally weighted margins (None: unconditional only).
        scale_quantiles: ``(len(alphas), len(groups), horizon)`` conformal quantiles of the
            normalised scores (error / sigma, dimensionless) when ``scale`` is set, else None.
        clearance_m: ``(len(alphas), horizon)`` clearance radii (m, :mod:`forecaster.clearance`:
            how much closer than forecast the operator truly comes to the robot), or None.
        clearance_near_m: forecast distance under which windows scored for ``clearance_m``.
        clearance_sensor: the :class:`hrc_env.sensor.SensorConfig` fields the clearance
            rollouts saw the operator through (``calibrate --sensor``), None: an exact sensor.
    """

    alphas: tuple[float, ...]
    horizon: int
    dt: float
    groups: dict[str, tuple[int, ...]]
    radii_m: np.ndarray
    n_windows: int
    sources: tuple[str, ...] = ()
    forecaster: str = ""
    checkpoint_sha256: str = ""
    scale: Scale | None = None
    scale_quantiles: np.ndarray | None = None
    clearance_m: np.ndarray | None = None
    clearance_near_m: float | None = None
    clearance_sensor: dict[str, float] | None = None
    _joint_group: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "alphas", tuple(float(a) for a in self.alphas))
        object.__setattr__(self, "groups", {str(k): tuple(int(j) for j in v)
                                            for k, v in self.groups.items()})
        radii = np.array(self.radii_m, dtype=np.float64)
        radii.setflags(write=False)
        object.__setattr__(self, "radii_m", radii)
        object.__setattr__(self, "sources", tuple(str(s) for s in self.sources))
        if self.scale_quantiles is not None:
            q = np.array(self.scale_quantiles, dtype=np.float64)
            q.setflags(write=False)
            object.__setattr__(self, "scale_quantiles", q)
        if self.clearance_m is not None:
            c = np.array(self.clearance_m, dtype=np.float64)
            c.setflags(write=False)
            object.__setattr__(self, "clearance_m", c)
        _check(self, "<Calibration>")
        object.__setattr__(self, "_joint_group", _joint_group(self.groups))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        return (self.alphas, self.horizon, self.dt, self.groups, self.n_windows, self.sources,
                self.forecaster, self.checkpoint_sha256) == (
                    other.alphas, other.horizon, other.dt, other.groups, other.n_windows,
                    other.sources, other.forecaster, other.checkpoint_sha256) \
            and np.array_equal(self.radii_m, other.radii_m) and self.scale == other.scale \
            and (self.scale_quantiles is None) == (other.scale_quantiles is None) \
            and (self.scale_quantiles is None
                 or np.array_equal(self.scale_quantiles, other.scale_quantiles)) \
            and self.clearance_near_m == other.clearance_near_m \
            and self.clearance_sensor == other.clearance_sensor \
            and (self.clearance_m is None) == (other.clearance_m is None) \
            and (self.clearance_m is None or np.array_equal(self.clearance_m, other.clearance_m))

    __hash__ = None  # type: ignore[assignment]  # holds a dict and an array

    # -- margins -------------------------------------------------------------------------------
    def alpha_index(self, alpha: float) -> int:
        """Index of ``alpha`` in :attr:`alphas` (within 1e-9), else CalibrationError."""
        for i, a in enumerate(self.alphas):
            if abs(a - float(alpha)) <= _ALPHA_TOL:
                return i
        raise CalibrationError(f"alpha {alpha!r} is not calibrated (forecaster "
                               f"{self.forecaster!r}); valid: {', '.join(map(str, self.alphas))}"
                               " (recalibrate with `chico-hrc forecaster calibrate --alpha ...`)")

    def margins(self, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
        """``(horizon, 15)`` radius (m) of each joint (its group's) per forecast frame."""
        return self.radii_m[self.alpha_index(alpha)][self._joint_group].T.copy()

    def limb_margins(self, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
        """``(horizon, 17)`` margin of each limb capsule (``hrc_env.skeleton.LIMB_NAMES``)."""
        return joint_to_limb_margins(self.margins(alpha))

    def clearance_margins(self, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
        """``(horizon, 17)`` margins of ``ShieldConfig(margins="clearance")``: the clearance
        radius of each frame for every limb; CalibrationError when the file has none."""
        if self.clearance_m is None:
            raise CalibrationError(f"calibration of {self.forecaster!r} has no clearance radii "
                                   "(field 'clearance_m'); recalibrate with `chico-hrc "
                                   "forecaster calibrate --clearance`")
        from hrc_env.skeleton import NUM_LIMBS

        row = self.clearance_m[self.alpha_index(alpha)]
        return np.repeat(row[:, None], NUM_LIMBS, axis=1)

    def joint_quantiles(self, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
        """``(horizon, 15)`` normalised-score quantile of each joint (its group's) per frame;
        CalibrationError when the calibration has no scale."""
        if self.scale is None or self.scale_quantiles is None:
            raise CalibrationError(f"calibration of {self.forecaster!r} has no observed scale "
                                   "(unconditional radii only); recalibrate with `chico-hrc "
                                   "forecaster calibrate --scale speed`")
        return self.scale_quantiles[self.alpha_index(alpha)][self._joint_group].T.copy()

    def adaptive_margins(self, alpha: float, past: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """``(..., horizon, 15)`` radius (m) of each joint for observed ``past`` ``(..., P, 15,
        3)`` and forecast ``pred`` ``(..., horizon, 15, 3)``: quantile x sigma(x)."""
        q = self.joint_quantiles(alpha)
        return q * self.scale.sigma(past, pred, self.dt)

    def margin_model(self, alphas: Sequence[float]) -> "AdaptiveMargins":
        """The per-step limb margins of this calibration at each of ``alphas`` (for the
        shield's hot path)."""
        return AdaptiveMargins(self, alphas)

    def group_radius(self, group: str, alpha: float, seconds: float) -> float:
        """Radius (m) of ``group`` at ``alpha`` for the frame ``seconds`` ahead (nearest)."""
        k = int(round(seconds / self.dt)) - 1
        if not 0 <= k < self.horizon:
            raise CalibrationError(f"{seconds} s is outside the horizon of {self.horizon} "
                                   f"frames x {self.dt} s")
        names = list(self.groups)
        if group not in names:
            raise CalibrationError(f"unknown group {group!r}; valid: {', '.join(names)}")
        return float(self.radii_m[self.alpha_index(alpha), names.index(group), k])

    # -- files ---------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION, "forecaster": self.forecaster,
            "checkpoint_sha256": self.checkpoint_sha256,
            "alphas": list(self.alphas), "horizon": self.horizon, "dt": self.dt,
            "groups": [{"name": k, "joints": list(v)} for k, v in self.groups.items()],
            # rounded up to the micrometre, so a stored radius never shrinks below its score
            "radii_m": (np.ceil(self.radii_m * 1e6 - 1e-6) / 1e6).tolist(),
            "n_windows": self.n_windows, "sources": list(self.sources),
        } | ({} if self.scale is None else {
            "scale": self.scale.to_json(),
            "scale_quantiles": (np.ceil(self.scale_quantiles * 1e6 - 1e-6) / 1e6).tolist(),
        }) | ({} if self.clearance_m is None else {
            "clearance_near_m": self.clearance_near_m,
            "clearance_m": (np.ceil(self.clearance_m * 1e6 - 1e-6) / 1e6 + 0.0).tolist(),
        }) | ({} if self.clearance_sensor is None else {
            "clearance_sensor": dict(self.clearance_sensor)})

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write JSON atomically (temp file + ``os.replace``); an existing file is kept unless
        ``overwrite``."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise CalibrationError(f"{str(path)!r} exists; pass overwrite=True (--overwrite) to "
                                   "replace it")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        try:
            os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; a calibration is shareable
            with os.fdopen(fd, "w") as f:
                f.write(_dumps(self.to_json()))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path, horizon: int | None = None,
             dt: float | None = None) -> "Calibration":
        """Read and validate a file; ``horizon`` / ``dt``: what the caller's forecaster uses."""
        return load(path, horizon=horizon, dt=dt)


def _dumps(data: dict) -> str:
    """JSON with one line per field and per (alpha, group) row of radii, for reading diffs."""
    lines = []
    for key, value in data.items():
        if key in ("radii_m", "scale_quantiles"):
            rows = ",\n".join("  [" + ",\n   ".join(json.dumps(r) for r in a) + "]" for a in value)
            lines.append(f'"{key}": [\n{rows}\n ]')
        elif key in ("sources", "clearance_m"):
            lines.append(f'"{key}": [\n' + ",\n".join("  " + json.dumps(v) for v in value)
                         + "\n ]")
        else:
            lines.append(f"{json.dumps(key)}: {json.dumps(value)}")
    return "{\n " + ",\n ".join(lines) + "\n}\n"


def _joint_group(groups: Mapping[str, tuple[int, ...]]) -> np.ndarray:
    out = np.empty(NUM_JOINTS, dtype=np.intp)
    for g, joints in enumerate(groups.values()):
        out[list(joints)] = g
    return out


def _check(cal: Calibration, where: str) -> None:
    """Raise CalibrationError naming ``where`` and the field for any invalid value."""

    def bad(fieldname: str, why: str) -> CalibrationError:
        return CalibrationError(f"calibration {where}: field {fieldname!r} {why}")

    _check_scalars(cal, bad)
    _check_groups(cal.groups, bad)
    shape = (len(cal.alphas), len(cal.groups), cal.horizon)

    def check_table(fieldname: str, table: np.ndarray, what: str, unit: str,
                    expect: tuple = shape, axes: str = "alphas, groups, horizon") -> None:
        if table.shape != expect:
            raise bad(fieldname, f"has shape {table.shape}, expected ({axes}) = {expect}")
        if not np.isfinite(table).all():
            raise bad(fieldname, f"has NaN or infinite {what}")
        if (table < 0).any():
            raise bad(fieldname, f"has negative {what} (min {table.min():.4g}{unit})")

    check_table("radii_m", cal.radii_m, "radii", " m")
    if (cal.scale is None) != (cal.scale_quantiles is None):
        raise bad("scale_quantiles" if cal.scale is not None else "scale",
                  "is missing ('scale' and 'scale_quantiles' come together)")
    if cal.scale is not None:
        if not isinstance(cal.scale, Scale):
            raise bad("scale", f"must be a Scale, got {type(cal.scale).__name__}")
        check_table("scale_quantiles", cal.scale_quantiles, "values", "")
    if (cal.clearance_m is None) != (cal.clearance_near_m is None):
        raise bad("clearance_near_m" if cal.clearance_m is not None else "clearance_m",
                  "is missing ('clearance_m' and 'clearance_near_m' come together)")
    if cal.clearance_m is not None:
        near = cal.clearance_near_m
        if not (isinstance(near, (int, float)) and not isinstance(near, bool)
                and math.isfinite(near) and near > 0):
            raise bad("clearance_near_m", f"must be a distance > 0 m, got {near!r}")
        check_table("clearance_m", cal.clearance_m, "radii", " m",
                    (len(cal.alphas), cal.horizon), "alphas, horizon")
    if cal.clearance_sensor is not None:
        if cal.clearance_m is None:
            raise bad("clearance_sensor", "needs 'clearance_m' (it says what those rollouts saw)")
        _check_sensor(cal.clearance_sensor, bad)


def _check_sensor(sensor, bad) -> None:
    """``clearance_sensor`` must be an object of :class:`hrc_env.sensor.SensorConfig` fields."""
    from hrc_env.config import as_config
    from hrc_env.errors import ConfigError
    from hrc_env.sensor import SensorConfig

    try:
        as_config(SensorConfig, sensor, "clearance_sensor")
    except ConfigError as exc:
        raise bad("clearance_sensor", f"is not a sensor's fields: {exc}") from None


def _is_int(value, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _check_scalars(cal: Calibration, bad) -> None:
    alphas = cal.alphas
    if not alphas:
        raise bad("alphas", "is empty")
    if not all(math.isfinite(a) and 0.0 < a < 1.0 for a in alphas):
        raise bad("alphas", f"must all be in (0, 1), got {list(alphas)}")
    if list(alphas) != sorted(set(alphas)):
        raise bad("alphas", f"must be sorted ascending without repeats, got {list(alphas)}")
    if not _is_int(cal.horizon, 1):
        raise bad("horizon", f"must be an integer >= 1, got {cal.horizon!r}")
    if not (isinstance(cal.dt, (int, float)) and math.isfinite(cal.dt) and cal.dt > 0):
        raise bad("dt", f"must be a number > 0, got {cal.dt!r}")
    if not _is_int(cal.n_windows, 1):
        raise bad("n_windows", f"must be an integer >= 1, got {cal.n_windows!r}")
    if cal.checkpoint_sha256 and not _is_sha256(cal.checkpoint_sha256):
        raise bad("checkpoint_sha256", f"must be 64 hex digits or empty, got "
                                       f"{cal.checkpoint_sha256!r}")


def _check_groups(groups: Mapping[str, tuple[int, ...]], bad) -> None:
    if not groups:
        raise bad("groups", "is empty")
    seen: dict[int, str] = {}
    for name, joints in groups.items():
        if not joints:
            raise bad("groups", f"group {name!r} has no joints")
        for j in joints:
            if not 0 <= j < NUM_JOINTS:
                raise bad("groups", f"group {name!r} has unknown joint index {j} (valid: 0-"
                                    f"{NUM_JOINTS - 1})")
            if j in seen:
                raise bad("groups", f"joint {j} is in both {seen[j]!r} and {name!r}")
            seen[j] = name
    missing = sorted(set(range(NUM_JOINTS)) - set(seen))
    if missing:
        raise bad("groups", f"joints {missing} are in no group (every joint needs a radius)")


def _require(data: dict, key: str, where: str, kind, kind_name: str):
    if key not in data:
        raise CalibrationError(f"calibration {where}: missing field {key!r}")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise CalibrationError(f"calibration {where}: field {key!r} must be {kind_name}, got "
                               f"{type(value).__name__}")
    return value


def load(path: str | Path, horizon: int | None = None, dt: float | None = None) -> Calibration:
    """Read a calibration JSON file and validate every field.

    Args:
        path: the file.
        horizon: expected forecast frames (the forecaster's); None skips the check.
        dt: expected frame time in seconds; None skips the check.

    Raises:
        CalibrationError: naming the file and the field, for a missing file, malformed JSON,
            a missing or mistyped field, a wrong horizon or dt, radii that are negative, NaN,
            infinite or of the wrong shape, unknown joint indices, alphas outside (0, 1).
    """
    path = Path(path)
    where = repr(str(path))
    data = _read_object(path, where)
    alphas = _require(data, "alphas", where, list, "a list of numbers")
    if not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in alphas):
        raise CalibrationError(f"calibration {where}: field 'alphas' must be a list of numbers")
    file_horizon = _require(data, "horizon", where, int, "an integer")
    file_dt = _require(data, "dt", where, (int, float), "a number")
    groups = _parse_groups(_require(data, "groups", where, list, "a list of {name, joints}"),
                           where)
    radii_raw = _require(data, "radii_m", where, list, "a nested list of numbers")
    try:
        radii = np.array(radii_raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"calibration {where}: field 'radii_m' must be a nested list of "
                               "numbers of shape (alphas, groups, horizon)") from None
    n_windows = _require(data, "n_windows", where, int, "an integer")
    sources = data.get("sources", [])
    if not isinstance(sources, list) or not all(isinstance(s, str) for s in sources):
        raise CalibrationError(f"calibration {where}: field 'sources' must be a list of strings")
    name, sha = data.get("forecaster", ""), data.get("checkpoint_sha256", "")
    for key, value in (("forecaster", name), ("checkpoint_sha256", sha)):
        if not isinstance(value, str):
            raise CalibrationError(f"calibration {where}: field {key!r} must be a string")
    if horizon is not None and file_horizon != horizon:
        raise CalibrationError(f"calibration {where}: field 'horizon' is {file_horizon}, but the "
                               f"forecaster forecasts {horizon} frames; recalibrate it")
    if dt is not None and abs(float(file_dt) - float(dt)) > 1e-9:
        raise CalibrationError(f"calibration {where}: field 'dt' is {file_dt} s, expected {dt} s")
    scale, quantiles = _parse_scale(data, where)
    clearance, near = _parse_clearance(data, where)
    try:
        return Calibration(tuple(alphas), file_horizon, float(file_dt), groups, radii, n_windows,
                           tuple(sources), name, sha, scale, quantiles, clearance, near,
                           data.get("clearance_sensor"))
    except CalibrationError as exc:  # name the file instead of "<Calibration>"
        raise CalibrationError(str(exc).replace("<Calibration>", where, 1)) from None


def _parse_scale(data: dict, where: str) -> tuple[Scale | None, np.ndarray | None]:
    """The ``scale`` and ``scale_quantiles`` fields of a file (both None when absent)."""
    if "scale" not in data and "scale_quantiles" not in data:
        return None, None
    if data.get("version", VERSION) < 2:
        raise CalibrationError(f"calibration {where}: field 'scale' needs version >= 2, the "
                               f"file says version {data.get('version')!r}")
    if "scale" not in data:
        raise CalibrationError(f"calibration {where}: missing field 'scale' (it comes with "
                               "'scale_quantiles')")
    scale = _scale_from_json(data["scale"], where)
    raw = _require(data, "scale_quantiles", where, list, "a nested list of numbers")
    try:
        return scale, np.array(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"calibration {where}: field 'scale_quantiles' must be a nested "
                               "list of numbers of shape (alphas, groups, horizon)") from None


def _parse_clearance(data: dict, where: str) -> tuple[np.ndarray | None, float | None]:
    """The ``clearance_m`` and ``clearance_near_m`` fields of a file (both None when absent;
    checked by the Calibration)."""
    if "clearance_m" not in data and "clearance_near_m" not in data:
        return None, None
    if data.get("version", VERSION) < 3:
        raise CalibrationError(f"calibration {where}: field 'clearance_m' needs version >= 3, "
                               f"the file says version {data.get('version')!r}")
    raw = _require(data, "clearance_m", where, list, "a nested list of numbers")
    near = _require(data, "clearance_near_m", where, (int, float), "a number")
    try:
        return np.array(raw, dtype=np.float64), float(near)
    except (TypeError, ValueError):
        raise CalibrationError(f"calibration {where}: field 'clearance_m' must be a nested list "
                               "of numbers of shape (alphas, horizon)") from None


def _read_object(path: Path, where: str) -> dict:
    """The top-level JSON object of a calibration file (format and version checked)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CalibrationError(f"calibration {where}: no such file") from None
    except OSError as exc:
        raise CalibrationError(f"calibration {where}: cannot read ({exc})") from None
    try:
        data = json.loads(text, parse_constant=lambda c: float(c))  # NaN/Infinity -> checked
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"calibration {where}: malformed JSON ({exc})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"calibration {where}: expected a JSON object at the top level")
    if data.get("format", FORMAT) != FORMAT:
        raise CalibrationError(f"calibration {where}: field 'format' is {data['format']!r}, "
                               f"expected {FORMAT!r}")
    version = data.get("version", VERSION)
    if not _is_int(version, MIN_VERSION) or version > VERSION:
        raise CalibrationError(f"calibration {where}: field 'version' is {version!r}; this "
                               f"chico-hrc reads versions {MIN_VERSION}-{VERSION} (upgrade it)")
    return data


def _parse_groups(items: list, where: str) -> dict[str, tuple[int, ...]]:
    groups: dict[str, tuple[int, ...]] = {}
    for item in items:
        if (not isinstance(item, dict) or not isinstance(item.get("name"), str)
                or not isinstance(item.get("joints"), list)
                or not all(_is_int(j, -(2**62)) for j in item["joints"])):
            raise CalibrationError(f"calibration {where}: field 'groups' must hold "
                                   f"{{\"name\": str, \"joints\": [int, ...]}}, got {item!r}")
        if item["name"] in groups:
            raise CalibrationError(f"calibration {where}: field 'groups' repeats "
                                   f"{item['name']!r}")
        groups[item["name"]] = tuple(item["joints"])
    return groups


# -- limbs and defaults ------------------------------------------------------------------------

def limb_joint_dependence() -> np.ndarray:
    """``(17, 15)`` bool: which joints each limb capsule's end points are built from.

    Every end point is a convex combination of joints (``hrc_env.skeleton.limb_segments``; the
    head centre blends nose and neck), so its error is at most the largest error of those
    joints, and so is the error of every point on the capsule axis.
    """
    from hrc_env.skeleton import LIMB_AXIS_MAP, NUM_LIMBS

    start = LIMB_AXIS_MAP[:NUM_LIMBS]
    end = start + LIMB_AXIS_MAP[NUM_LIMBS:]
    return (np.abs(start) > 1e-12) | (np.abs(end) > 1e-12)


def joint_to_limb_margins(joint_margins: np.ndarray) -> np.ndarray:
    """``(..., 17)`` limb margins from ``(..., 15)`` joint margins: each limb takes the largest
    margin of the joints its capsule is built from."""
    joint_margins = np.asarray(joint_margins, dtype=np.float64)
    dep = limb_joint_dependence()
    return np.where(dep, joint_margins[..., None, :], -np.inf).max(axis=-1)


def default_margins(horizon: int = 25, dt: float = 0.04) -> np.ndarray:
    """``(horizon, 15)`` margins (m) for a forecaster without calibration, the same for every
    joint: linear in look-ahead from DEFAULT_MARGIN_OFFSET_M (0 s) to DEFAULT_MARGIN_M
    (DEFAULT_MARGIN_AT_S); see DEFAULT_MARGIN_M."""
    if horizon < 1 or not dt > 0:
        raise CalibrationError(f"default_margins needs horizon >= 1 and dt > 0, got {horizon}, "
                               f"{dt}")
    t = dt * np.arange(1, horizon + 1)
    rate = (DEFAULT_MARGIN_M - DEFAULT_MARGIN_OFFSET_M) / DEFAULT_MARGIN_AT_S
    radius = DEFAULT_MARGIN_OFFSET_M + rate * t
    return np.repeat(radius[:, None], NUM_JOINTS, axis=1)


def default_limb_margins(horizon: int = 25, dt: float = 0.04) -> np.ndarray:
    """``(horizon, 17)`` limb margins of :func:`default_margins`."""
    return joint_to_limb_margins(default_margins(horizon, dt))


class AdaptiveMargins:
    """Per-step limb margins of a scaled calibration, at several alphas at once.

    Built once (the quantiles per joint and the limb-joint dependence are precomputed); each
    call is a few small vectorised numpy operations, for the shield's hot path (one call per
    env step).
    """

    def __init__(self, cal: "Calibration", alphas: Sequence[float]) -> None:
        self.calibration = cal
        self.scale = cal.scale
        self.dt = cal.dt
        self.horizon = cal.horizon
        self._t = cal.dt * np.arange(1, cal.horizon + 1)
        self._q = np.stack([cal.joint_quantiles(a) for a in alphas])  # (A, T, 15)
        dep = limb_joint_dependence()  # (17, 15)
        # each limb's joints as a padded index list (repeating its first joint), for a max
        width = int(dep.sum(axis=1).max())
        self._dep_idx = np.array([np.resize(np.flatnonzero(row), width) for row in dep])
        # pooled scales give every joint the same sigma: the limb margin is sigma times the
        # largest quantile of its joints, precomputed with the look-ahead (A, T, 17)
        self._q_limb_t = self._q[..., self._dep_idx].max(axis=-1) * self._t[None, :, None]

    def joint(self, past: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """``(A, T, 15)`` joint radii (m) for one window: ``past`` ``(P, 15, 3)``, ``pred``
        ``(T, 15, 3)``."""
        return self._q * self.scale.sigma(past, pred, self.dt)[None]

    def __call__(self, past: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """``(A, T, 17)`` limb margins (m), each limb the largest of its joints' radii (the
        same as ``joint_to_limb_margins(self.joint(past, pred))``, computed in fewer steps)."""
        scale = self.scale
        if scale.reduce == "joint":
            joint = self.joint(past, pred)
            return joint[..., self._dep_idx].max(axis=-1)
        if scale.kind == "speed":
            m = min(scale.frames, past.shape[-3] - 1)
            d = past[-1] - past[-1 - m]
            s = np.sqrt((d * d).sum(axis=-1)) / (m * self.dt)  # (15,)
            s = s.max() if scale.reduce == "max" else s.mean()
            return (s + scale.floor_mps) * self._q_limb_t
        d = pred - past[-1]
        s = np.sqrt((d * d).sum(axis=-1)) / self._t[:, None]  # (T, 15)
        s = s.max(axis=1) if scale.reduce == "max" else s.mean(axis=1)
        return (s + scale.floor_mps)[None, :, None] * self._q_limb_t


# -- finding shipped files ---------------------------------------------------------------------

def _assets_dir() -> Path:
    try:
        from hrc_env.assets import path

        return path("x").parent
    except ModuleNotFoundError:  # forecaster used without hrc_env: look beside the repository
        return Path(__file__).resolve().parents[1] / "assets"


def calibration_path(name_or_path: str | Path) -> Path | None:
    """Where the calibration of a forecaster would be: the shipped file for a name in
    SHIPPED_FILES, ``X.calibration.json`` beside a checkpoint ``X.pt``; None for other names
    (e.g. ``"oracle"``)."""
    text = str(name_or_path)
    if text in SHIPPED_FILES:
        shipped = _assets_dir() / SHIPPED_FILES[text]
        beside = Path(__file__).resolve().parents[1] / "assets" / SHIPPED_FILES[text]
        # a source checkout run with PYTHONPATH may see another install's assets package
        return beside if not shipped.is_file() and beside.is_file() else shipped
    if text.endswith(".pt"):
        p = Path(text)
        return p.with_name(p.name[:-3] + SUFFIX)
    return None


def calibration_for(name_or_path: str | Path, horizon: int | None = None,
                    dt: float | None = None) -> Calibration | None:
    """The calibration of a forecaster name or checkpoint path, None when it has none.

    A file that exists but is invalid raises CalibrationError (never ignored silently).
    """
    p = calibration_path(name_or_path)
    if p is None or not p.is_file():
        return None
    cal = load(p, horizon=horizon, dt=dt)
    ckpt = checkpoint_file(name_or_path)
    if cal.checkpoint_sha256 and ckpt is not None and ckpt.is_file():
        actual = file_sha256(ckpt)
        if actual != cal.checkpoint_sha256:
            raise CalibrationError(
                f"calibration {str(p)!r}: field 'checkpoint_sha256' is "
                f"{cal.checkpoint_sha256[:12]}..., but {str(ckpt)!r} is {actual[:12]}...: the "
                "checkpoint changed after calibration; recalibrate it (`chico-hrc forecaster "
                "calibrate --checkpoint ... --overwrite`)")
    return cal


def checkpoint_file(name_or_path: str | Path) -> Path | None:
    """The weights file of a forecaster: the path of a checkpoint, the shipped file of a learnt
    name of ``forecaster.registry``; None for the baselines and the oracle."""
    from forecaster import registry

    text = str(name_or_path)
    return Path(text) if text.endswith(".pt") else registry.weights_path(text)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _is_sha256(text: str) -> bool:
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)


# -- computing a calibration -------------------------------------------------------------------

def conformal_rank(n: int, alpha: float) -> int:
    """The order statistic (1-based) of the split-conformal quantile: ``ceil((n+1)(1-alpha))``.

    With a small tolerance so that e.g. n = 9, alpha = 0.1 gives exactly 9 despite rounding.
    """
    return int(math.ceil((n + 1) * (1.0 - alpha) - 1e-9))


def conformal_radii(scores: np.ndarray, alphas: Sequence[float],
                    valid: np.ndarray | None = None) -> np.ndarray:
    """Conformal quantiles of ``scores`` along axis 0.

    Args:
        scores: ``(n, ...)`` non-negative scores (one row per window).
        alphas: miscoverage levels.
        valid: optional ``(n, ...)`` bool; a column's ``n`` counts only its valid rows.

    Returns:
        ``(len(alphas), ...)``: for each alpha and column, the ``ceil((n+1)(1-alpha))``-th
        smallest valid score.

    Raises:
        CalibrationError: when that rank exceeds ``n`` (the radius would be infinite).
    """
    scores = np.asarray(scores, dtype=np.float64)
    if valid is None:
        valid = np.ones(scores.shape, dtype=bool)
    data = np.where(valid, scores, np.inf)
    ordered = np.sort(data, axis=0)
    counts = valid.sum(axis=0)
    out = np.empty((len(alphas),) + scores.shape[1:])
    for i, alpha in enumerate(alphas):
        if not 0.0 < alpha < 1.0:
            raise CalibrationError(f"alpha must be in (0, 1), got {alpha!r}")
        rank = np.vectorize(lambda n, a=alpha: conformal_rank(int(n), a))(counts)
        if (rank > counts).any():
            n_min = int(counts.min())
            need = int(math.ceil(1.0 / alpha - 1.0))
            raise CalibrationError(
                f"too few calibration windows for alpha = {alpha}: {n_min} windows give an "
                f"infinite radius (need at least {need}); add more --data or raise alpha")
        idx = np.maximum(rank - 1, 0)
        out[i] = np.take_along_axis(ordered, idx[None], axis=0)[0]
    return out


def joint_radii(scores: np.ndarray, valid: np.ndarray, alphas: Sequence[float]) -> np.ndarray:
    """Radii ``(A, G, T)`` that cover every group of a window at once with probability 1 - alpha.

    Each group's score is divided by a scale, its own conformal radius at the same alpha (the
    shape of the radii across groups); a window's score at a frame is the largest scaled score
    over its recorded groups, and the radius of group g is its scale times the conformal
    quantile of those window scores. With one group this is exactly :func:`conformal_radii`.
    With several, the scales are estimated on the same windows, which moves the finite-sample
    guarantee by O(1/n); per-group radii alone would cover the whole body less often (about
    1 - G alpha in the worst case).

    Args:
        scores: ``(n, G, T)`` group scores (m); valid: ``(n, G, T)`` bool.
    """
    scores = np.asarray(scores, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if scores.shape[1] == 1:
        return conformal_radii(scores, alphas, valid)
    scale = np.maximum(conformal_radii(scores, alphas, valid), _MIN_SCALE_M)  # (A, G, T)
    out = np.empty_like(scale)
    any_valid = valid.any(axis=1)  # (n, T)
    for a, alpha in enumerate(alphas):
        ratio = np.where(valid, scores / scale[a][None], 0.0).max(axis=1)  # (n, T)
        q = conformal_radii(ratio, [alpha], any_valid)[0]  # (T,)
        out[a] = scale[a] * q[None]
    return out


def group_scores(pred: np.ndarray, true: np.ndarray, mask: np.ndarray,
                 groups: Mapping[str, Sequence[int]],
                 sigma: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per window, frame and group: the largest joint error (m) over the group's valid joints
    (divided joint by joint by ``sigma`` first when given: the normalised score).

    Args:
        pred, true: ``(N, T, 15, 3)`` forecast and true future.
        mask: ``(N, T, 15)`` True where the true joint was recorded.
        groups: group name -> joint indices.
        sigma: optional ``(N, T, 15)`` scale (m, > 0) of locally weighted scores.

    Returns:
        ``scores (N, G, T)`` and ``valid (N, G, T)`` (False where the group has no recorded
        joint, e.g. legs in Vicon clips).
    """
    err = np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(true, np.float64), axis=-1)
    if sigma is not None:
        err = err / sigma
    err = np.where(mask, err, -np.inf)
    scores, valid = [], []
    for joints in groups.values():
        s = err[:, :, list(joints)].max(axis=2)
        valid.append(np.isfinite(s))
        scores.append(np.where(np.isfinite(s), s, 0.0))
    return np.stack(scores, axis=1), np.stack(valid, axis=1)


def predict_batched(model, past: np.ndarray, chunk: int = 1024,
                    progress: bool = False, desc: str = "forecast") -> np.ndarray:
    """``model.predict`` over ``past`` in batches of ``chunk`` windows (optional tqdm bar)."""
    starts = range(0, len(past), chunk)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc=desc, unit="batch", leave=False)
    out = [np.asarray(model.predict(past[i:i + chunk]), dtype=np.float64) for i in starts]
    if not out:
        raise CalibrationError("no windows to forecast (clips shorter than 35 frames give none)")
    return np.concatenate(out)


def expand_data(specs: Sequence[str]) -> list[str]:
    """Clip specs of a data list: folders expanded (``hrc_env.motion.expand``) and
    ``operators:SPLIT:N[:START]`` turned into the procedural operators of that seed split."""
    from forecaster.data import expand_specs

    out: list[str] = []
    for spec in specs:
        if spec.startswith(OPERATORS_PREFIX + ":"):
            out.extend(split_operators(spec))
        else:
            out.extend(expand_specs([spec]))
    return out


def split_operators(spec: str) -> list[str]:
    """``operators:SPLIT:N[:START]`` -> N procedural operator specs of the seed split."""
    parts = spec.split(":")
    try:
        if len(parts) not in (3, 4):
            raise ValueError
        split, n = parts[1], int(parts[2])
        start = int(parts[3]) if len(parts) == 4 else 0
        if n < 1 or start < 0:
            raise ValueError
    except ValueError:
        raise CalibrationError(f"bad data spec {spec!r}: expected operators:SPLIT:N[:START] with "
                               "N >= 1, e.g. operators:validation:40") from None
    from agents.wrappers import split_motion
    from hrc_env.errors import ConfigError

    try:
        return [split_motion(split, start + i) for i in range(n)]
    except ConfigError as exc:
        raise CalibrationError(f"bad data spec {spec!r}: {exc}") from None


def data_role(spec: str) -> str:
    """``"train"``, ``"val"`` or ``"test"`` of a clip spec: recorded clips by
    ``forecaster.data.split_role``, procedural operators by their seed's split
    (``agents.wrappers.SEED_SPLITS``)."""
    from forecaster.data import split_role

    source, _, arg = spec.partition(":")
    if source == "procedural":
        seed_text = arg.rpartition(":")[2]
        if not seed_text.isdigit():
            return "train"
        from agents.wrappers import SEED_SPLITS

        seed = int(seed_text)
        for name, role in (("validation", "val"), ("test", "test")):
            low, high = SEED_SPLITS[name]
            if low <= seed < high:
                return role
        return "train"
    return split_role(spec)


def load_windows(specs: Sequence[str], stride: int | Mapping[str, int] | None = None,
                 progress: bool = False):
    """Windows (``forecaster.data.Windows``) of already expanded clip specs."""
    from forecaster.data import make_windows
    from hrc_env import motion

    items = specs
    if progress:
        from tqdm.auto import tqdm

        items = tqdm(specs, desc="clips", unit="clip", leave=False)
    motions = [motion.load(s) for s in items]
    return make_windows(motions, stride=DEFAULT_STRIDE if stride is None else stride)


def check_roles(specs: Sequence[str], allow_train: bool = False) -> None:
    """Refuse test-split clips (and training clips unless ``allow_train``) for calibration."""
    roles = {s: data_role(s) for s in specs}
    test = [s for s, r in roles.items() if r == "test"]
    if test:
        raise CalibrationError(f"{len(test)} test-split clip(s) in the calibration data (e.g. "
                               f"{test[0]!r}); calibrate on validation data only")
    train = [s for s, r in roles.items() if r == "train"]
    if train and not allow_train:
        raise CalibrationError(
            f"{len(train)} training-split clip(s) in the calibration data (e.g. {train[0]!r}): "
            "the forecaster has seen them, so their errors understate its error; use validation "
            "clips and operators:validation:N, or pass --allow-train (allow_train=True)")


def calibrate(model, windows_or_specs, alphas: Sequence[float] = DEFAULT_ALPHAS,
              groups: Mapping[str, Sequence[int]] | str = DEFAULT_GROUPING, *,
              forecaster_name: str = "", stride: int | Mapping[str, int] | None = None,
              chunk: int = 1024, allow_train: bool = False, progress: bool = False,
              dt: float = 0.04, joint: bool = True,
              checkpoint_sha256: str = "", scale: Scale | None = None) -> Calibration:
    """Split-conformal radii of ``model``'s forecast error.

    Args:
        model: anything with ``predict((B, 10, 15, 3)) -> (B, T, 15, 3)``, run in batches.
        windows_or_specs: a ``forecaster.data.Windows``, or data specs (expanded by
            :func:`expand_data`; test-split clips refused, training clips unless
            ``allow_train``).
        alphas: miscoverage levels (sorted on the way in).
        groups: group name -> joints, or a key of GROUPINGS.
        forecaster_name: stored in the result.
        stride: window strides for specs (default DEFAULT_STRIDE).
        chunk: windows per ``predict`` call.
        allow_train: accept training-split clips in specs.
        progress: tqdm bars for loading and forecasting.
        dt: frame time of the windows (s).
        checkpoint_sha256: stored, see :attr:`Calibration.checkpoint_sha256`.
        joint: radii that cover all groups of a window at once (:func:`joint_radii`, the
            default: the shield needs the whole body inside its margins); False: each group's
            own conformal radius (:func:`conformal_radii`), which covers each group alone.
        scale: also calibrate locally weighted margins with this observed scale (the
            quantiles of error / sigma(x), same grouping and joint rule); None: unconditional
            radii only.
    """
    from forecaster.data import Windows

    if isinstance(groups, str):
        if groups not in GROUPINGS:
            raise CalibrationError(f"unknown grouping {groups!r}; valid: "
                                   f"{', '.join(GROUPINGS)}")
        groups = GROUPINGS[groups]
    alphas = tuple(sorted(float(a) for a in alphas))
    if isinstance(windows_or_specs, Windows):
        windows = windows_or_specs
    else:
        specs = expand_data(list(windows_or_specs))
        if not specs:
            raise CalibrationError("no calibration clips given")
        check_roles(specs, allow_train)
        windows = load_windows(specs, stride, progress)
    if len(windows) == 0:
        raise CalibrationError("no calibration windows (clips shorter than 35 frames give none)")
    pred = predict_batched(model, windows.past, chunk, progress)
    if pred.shape != windows.future.shape:
        raise CalibrationError(f"forecaster {forecaster_name!r} returned {pred.shape}, expected "
                               f"{windows.future.shape}")
    bad = ~np.isfinite(pred).all(axis=(1, 2, 3))
    if bad.any():
        raise CalibrationError(f"forecaster {forecaster_name!r} returned NaN or infinite poses "
                               f"for {int(bad.sum())} of {len(pred)} windows")
    scores, valid = group_scores(pred, windows.future, windows.mask, groups)
    for g, name in enumerate(groups):
        if not valid[:, g].any():
            raise CalibrationError(f"group {name!r} has no recorded joint in any calibration "
                                   "window (e.g. legs in Vicon clips); choose other groups")
    radii = (joint_radii(scores, valid, alphas) if joint
             else conformal_radii(scores, alphas, valid))  # (A, G, T)
    quantiles = None
    if scale is not None:
        quantiles = scaled_radii(scale, windows, pred, groups, alphas, joint, dt)
    return Calibration(alphas, int(windows.future.shape[1]), float(dt),
                       {k: tuple(v) for k, v in groups.items()}, radii, len(windows),
                       tuple(c.spec for c in windows.clips), forecaster_name,
                       checkpoint_sha256, scale, quantiles)


def scaled_radii(scale: Scale, windows, pred: np.ndarray, groups: Mapping[str, Sequence[int]],
                 alphas: Sequence[float], joint: bool = True, dt: float = 0.04) -> np.ndarray:
    """``(A, G, T)`` conformal quantiles of the normalised scores (error / sigma(x)) of
    ``windows`` forecast as ``pred``."""
    sigma = scale.sigma(windows.past, pred, dt)
    nscores, valid = group_scores(pred, windows.future, windows.mask, groups, sigma)
    return (joint_radii(nscores, valid, alphas) if joint
            else conformal_radii(nscores, alphas, valid))


# -- coverage ----------------------------------------------------------------------------------

def coverage(cal: Calibration, model, windows, chunk: int = 1024, progress: bool = False,
             pred: np.ndarray | None = None) -> dict:
    """Empirical coverage of ``cal`` on ``windows``, per source (and "ALL") and frame.

    A window is covered at frame ``k`` when every group's score is within its radius (the whole
    body inside the inflated capsules); per-group coverage is reported too.

    Returns:
        JSON-ready dict: ``{"forecaster", "horizon", "dt", "alphas", "groups", "sources": {source:
        {"windows", "clips", "per_alpha": {alpha: {"target", "covered" (T,),
        "covered_all_frames", "covered_group": {group: (T,)}}}}}}``; "covered_all_frames" is the
        fraction of windows covered at every frame at once (the radii do not promise that).
    """
    if windows.future.shape[1] != cal.horizon:
        raise CalibrationError(f"windows forecast {windows.future.shape[1]} frames, the "
                               f"calibration covers {cal.horizon}")
    if pred is None:
        pred = predict_batched(model, windows.past, chunk, progress)
    if cal.scale is None:
        scores, valid = group_scores(pred, windows.future, windows.mask, cal.groups)  # (N,G,T)
        inside = (scores[None] <= cal.radii_m[:, None] + 1e-12) | ~valid[None]  # (A, N, G, T)
        size = np.broadcast_to(cal.radii_m.max(axis=1)[:, None], (len(cal.alphas), len(pred),
                                                                   cal.horizon))
    else:
        sigma = cal.scale.sigma(windows.past, pred, cal.dt)  # (N, T, 15)
        scores, valid = group_scores(pred, windows.future, windows.mask, cal.groups, sigma)
        inside = (scores[None] <= cal.scale_quantiles[:, None] + 1e-12) | ~valid[None]
        size = np.stack([cal.adaptive_margins(a, windows.past, pred).max(axis=-1)
                         for a in cal.alphas])  # (A, N, T): whole-body radius per window
    report = _coverage_report(cal, inside, valid, windows, np.ones(len(windows), bool), size)
    report["scale"] = None if cal.scale is None else cal.scale.to_json()
    return report


def leave_one_clip_out(model, windows, alphas: Sequence[float] = DEFAULT_ALPHAS,
                       groups: Mapping[str, Sequence[int]] | str = DEFAULT_GROUPING,
                       held_out: Sequence[str] = ("vicon", "bvh"), joint: bool = True,
                       chunk: int = 1024, progress: bool = False, forecaster_name: str = "",
                       dt: float = 0.04, scale: Scale | None = None) -> dict:
    """Coverage on each clip of the ``held_out`` sources when it is left out of calibration.

    For recorded clips there is no test split (the forecaster trained on every other clip), so
    this is their honest estimate: for each such clip, calibrate on all other windows, measure
    the coverage on that clip; results pool the held-out clips per source, as :func:`coverage`.
    With ``scale`` the normalised scores are calibrated (locally weighted margins).
    """
    if isinstance(groups, str):
        groups = GROUPINGS[groups]
    alphas = tuple(sorted(float(a) for a in alphas))
    pred = predict_batched(model, windows.past, chunk, progress)
    sigma = None if scale is None else scale.sigma(windows.past, pred, dt)
    scores, valid = group_scores(pred, windows.future, windows.mask, groups, sigma)
    inside = np.ones((len(alphas),) + scores.shape, dtype=bool)
    tested = np.zeros(len(windows), bool)
    for c, clip in enumerate(windows.clips):
        sel = windows.clip == c
        if clip.source not in held_out or not sel.any():
            continue
        rest = ~sel
        radii = (joint_radii(scores[rest], valid[rest], alphas) if joint
                 else conformal_radii(scores[rest], alphas, valid[rest]))
        inside[:, sel] = (scores[sel][None] <= radii[:, None] + 1e-12) | ~valid[sel][None]
        tested |= sel
    if not tested.any():
        raise CalibrationError(f"no clip of the sources {list(held_out)} to leave out")
    cal = Calibration(alphas, scores.shape[2], dt, {k: tuple(v) for k, v in groups.items()},
                      np.zeros((len(alphas), len(groups), scores.shape[2])), len(windows),
                      (), forecaster_name)
    report = _coverage_report(cal, inside, valid, windows, tested)
    report["method"] = "leave-one-clip-out"
    report["scale"] = None if scale is None else scale.to_json()
    return report


def _coverage_report(cal: Calibration, inside: np.ndarray, valid: np.ndarray, windows,
                     tested: np.ndarray, size: np.ndarray | None = None) -> dict:
    source_of = np.array([c.source for c in windows.clips])[windows.clip]
    out_sources: dict[str, dict] = {}
    names = list(cal.groups)
    for source in sorted(set(source_of[tested].tolist())) + ["ALL"]:
        sel = tested & (True if source == "ALL" else source_of == source)
        clips = {windows.clips[i].spec for i in np.unique(windows.clip[sel])}
        per_alpha = {}
        for a, alpha in enumerate(cal.alphas):
            ins = inside[a, sel]  # (n, G, T)
            per_group = {}
            for g, name in enumerate(names):
                v = valid[sel, g]
                with np.errstate(invalid="ignore", divide="ignore"):
                    frac = (ins[:, g] & v).sum(0) / v.sum(0)
                per_group[name] = [None if not np.isfinite(x) else round(float(x), 5)
                                   for x in frac]
            per_alpha[_alpha_key(alpha)] = {
                "target": round(1.0 - alpha, 6),
                "covered": [round(float(x), 5) for x in ins.all(axis=1).mean(0)],
                "covered_all_frames": round(float(ins.all(axis=(1, 2)).mean()), 5),
                "covered_group": per_group,
            }
            if size is not None:  # whole-body radius (m) per frame: mean and median
                per_alpha[_alpha_key(alpha)]["radius_mean_m"] = [
                    round(float(x), 5) for x in size[a, sel].mean(0)]
                per_alpha[_alpha_key(alpha)]["radius_median_m"] = [
                    round(float(x), 5) for x in np.median(size[a, sel], axis=0)]
        out_sources[source] = {"windows": int(sel.sum()), "clips": len(clips),
                               "per_alpha": per_alpha}
    return {"forecaster": cal.forecaster, "horizon": cal.horizon, "dt": cal.dt,
            "alphas": list(cal.alphas), "groups": names, "sources": out_sources}


def _alpha_key(alpha: float) -> str:
    return f"{alpha:g}"


def format_coverage(report: dict, alphas: Sequence[float] | None = None,
                    seconds: Sequence[float] = (0.4, 1.0)) -> str:
    """Table: per source and alpha, whole-body coverage at ``seconds`` against 1 - alpha."""
    dt = report["dt"]
    cols = [int(round(s / dt)) - 1 for s in seconds]
    alphas = report["alphas"] if alphas is None else list(alphas)
    head = f"{'source':<14}{'windows':>8}{'alpha':>7}{'target':>8}" + "".join(
        f"{f'{s * 1000:.0f} ms':>9}" for s in seconds) + f"{'min':>9}{'all 25':>9}"
    sized = any("radius_mean_m" in c for r in report["sources"].values()
                for c in r["per_alpha"].values())
    if sized:
        head += "".join(f"{f'r {s * 1000:.0f}ms':>10}" for s in seconds)
    scale = report.get("scale")
    kind = "unconditional radii" if not scale else (
        f"adaptive radii, scale {scale['kind']}/{scale['reduce']}, floor {scale['floor_mps']} "
        f"m/s, {scale['frames']} frames")
    lines = [f"coverage of {report['forecaster']!r} ({kind}): whole body at one frame (min: the "
             "worst frame; all 25: at every frame of the window at once; r: mean whole-body "
             "radius, m)", head]
    for source, row in report["sources"].items():
        for alpha in alphas:
            cell = row["per_alpha"].get(_alpha_key(alpha))
            if cell is None:
                continue
            cov = cell["covered"]
            lines.append(f"{source:<14}{row['windows']:>8}{alpha:>7g}{cell['target']:>8.3f}"
                         + "".join(f"{cov[k]:>9.3f}" for k in cols) + f"{min(cov):>9.3f}"
                         + f"{cell['covered_all_frames']:>9.3f}"
                         + ("".join(f"{cell['radius_mean_m'][k]:>10.3f}" for k in cols)
                            if "radius_mean_m" in cell else ""))
    return "\n".join(lines)


# -- forecasters by name -----------------------------------------------------------------------

def resolve_forecaster(name_or_path: str) -> tuple[object, str]:
    """``(model, label)`` for a forecaster name of ``forecaster.registry`` that has no oracle
    (a learnt name loads its shipped weights from ``assets/``; the label is their file name)
    or a checkpoint path (``*.pt``)."""
    import forecaster
    from forecaster import registry
    from forecaster.errors import choices

    text = str(name_or_path)
    if text.endswith(".pt"):
        return forecaster.load(text), Path(text).name
    info = registry.REGISTRY.get(text)
    if info is None or info.kind == "oracle":
        raise CalibrationError(f"unknown forecaster {text!r}; valid: "
                               f"{choices(registry.MAKEABLE)} or a checkpoint path ending in .pt")
    if info.kind == "baseline":
        return forecaster.make(text), text
    if info.kind == "gated":
        return registry.resolve(text), text
    weights = registry.weights_path(text)
    if not weights.is_file():
        raise CalibrationError(f"no shipped {text} weights at {str(weights)!r}")
    return forecaster.load(weights), weights.name
