"""The shield: turns a forecast detection or an SSM verdict into a speed cap for the robot.

Each env step the shield asks for one of three modes: ``"nominal"`` (cap 1), ``"slow"`` (a
lowered velocity limit that the planner brakes into, jerk-limited) or ``"stop"`` (cap 0: a
jerk-limited stop). A forecast alarm chooses by its time to collision: stop when the collision is
closer than ``stop_ttc``, slow when it is within ``slow_ttc``. A stricter mode applies at once;
a milder one only after the requests have been milder for ``hold_time`` without a break, so the
robot does not stutter on a flickering forecast. The env executes
``min(agent speed, speed_cap)`` (:func:`effective_speed`): the shield can only slow the robot.

:func:`checked_forecast` guards the hot path against a broken forecaster (wrong shape, NaN):
it turns the failure into a stop command instead of an exception; :class:`ForecastShield`
checks the forecaster once at construction (raising :class:`~hrc_env.errors.ForecastError`) and
then runs forecast -> detector -> shield every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.errors import ConfigError, ForecastError, MotionError, choices
from hrc_env.safety.detector import (
    Detection,
    ForecastCollisionDetector,
    validate_forecast,
    validate_forecast_batch,
)
from hrc_env.safety.ssm import SSMVerdict
from hrc_env.skeleton import NUM_JOINTS

#: Shield modes, least to most restrictive ("retreat": backing off, failsafe shield only).
MODES = ("nominal", "slow", "stop")
SAFETY_MODES = MODES + ("retreat",)
#: Shield kinds: the failsafe shield verified every step (default), or the paper's fixed
#: detector threshold with time-to-collision rules and hysteresis.
SHIELD_KINDS = ("verified", "threshold")
#: How the verified shield's forecast margins reach its check (``ShieldConfig.margins``).
MARGIN_KINDS = ("fixed", "adaptive", "clearance")
LOST_FRAMES = ("restore", "hold")
#: How the verified shield judges a forecast contact with a moving robot: ``"none"`` (every
#: such contact is unsafe: contact-free), ``"pfl"`` (one whose predicted energy stays under the
#: body region's ISO/TS 15066 limit is allowed).
CONTACT_MODES = ("none", "pfl")
_RANK = {m: i for i, m in enumerate(MODES)}

#: Frames of operator history a forecaster observes (the paper's 400 ms).
OBSERVED_FRAMES = 10


@dataclass(frozen=True)
class ShieldConfig:
    """When and how hard the shield intervenes (SI units).

    ``kind="verified"`` (default) is the minimal-intervention failsafe shield of
    :mod:`hrc_env.safety.failsafe` (fields ``alpha`` .. ``retreat_speed``; the path it backs
    off along is the robot program's, ``TaskConfig.path_memory``);
    ``kind="threshold"`` is the paper's detector-threshold shield (fields ``slow_cap`` ..
    ``hold_time``, with the detector's ``threshold``)."""

    kind: str = "verified"
    """``"verified"`` or ``"threshold"`` (see the class docstring)."""
    alpha: float = 0.07
    """Verified: miscoverage of the calibrated forecast margins (the true clearance to the
    robot, or with ``margins="fixed"`` the radius that covers the whole true pose, with
    probability 1 - alpha per look-ahead frame); the knob of its curve. Must be one of the
    levels in the forecaster's calibration file. 0.07 with clearance margins is what validation
    chose for issue 10's target (docs/results/selection.md, reactive.md); ``margins="fixed",
    alpha=0.1`` is the conservative end (no moving collision in 720 operators)."""
    parked_alpha: float = 0.5
    """Verified: miscoverage of the margins for the look-ahead frames after a candidate plan
    has come to rest (>= alpha; 0.5: the median error). ISO/TS 15066 permits contact with a
    stopped robot, so these frames need not be covered at 1 - alpha; a stop that the likely
    forecast reaches still makes the shield back off."""
    settle_s: float = 0.4
    """Verified: seconds after a slowed or requested plan has come to rest during which its
    resting robot must also be clear (at ``parked_alpha``): the robot does not drive to where
    it would be touched as soon as it stops, before a back-off could get it away (0: only
    the moving frames count)."""
    clearance: float = 0.02
    """Verified: separation kept beyond the inflated limbs, m (covers the 40 ms between checked
    frames, at most 1 cm of robot motion at nominal speed, and servo error)."""
    speed_fractions: tuple[float, ...] = (0.75, 0.5, 0.25)
    """Verified: slowed candidates, as fractions of the requested speed, tried when the request
    itself is not clear."""
    retreat_distances: tuple[float, ...] = (0.05, 0.1, 0.2, 0.35, 0.5)
    """Verified: back-off candidates, rad of executed path back (largest joint)."""
    retreat_speed: float = 1.0
    """Verified: speed scale of a back-off (fraction of the nominal velocity limits)."""
    contact: str = "none"
    """Verified: ``"none"`` (default): a moving plan must keep every inflated limb clear (the
    contact-free shield); ``"pfl"``: a moving-frame forecast contact counts as clear when the
    energy it would transfer stays under ``pfl_fraction`` of the touched body region's ISO/TS
    15066 limit (quasi-static where the limb could be clamped; see
    :mod:`hrc_env.safety.failsafe`)."""
    pfl_fraction: float = 1.0
    """Verified, ``contact="pfl"``: share of the region's permissible energy, in (0, 1]."""
    calibration: str | None = None
    """Verified: calibration JSON of the forecast margins; None: the forecaster's shipped file
    (a documented default margin, with a warning, when it has none)."""
    forecaster: str | None = None
    """The shield's own forecaster (a ``forecaster.registry`` name or a checkpoint path); None:
    the env's ``forecaster``. With one, the observation keeps the env's forecast (e.g. SeS-GCN
    for a policy) while the shield decides on this one, with this one's calibration; e.g.
    ``"const_velocity"`` with ``margins="clearance"`` (docs/results/clearance.md). Names joined
    by ``+`` (``"sesgcn+const_velocity"``) make the verified shield check every one of those
    forecasts, each with its own calibration (:class:`hrc_env.safety.layer.UnionForecaster`)."""
    latency_s: float = 0.0
    """Age of the operator frames the forecast starts from (s; the cell's sensor latency, as
    measured), rounded up to whole frames like :class:`hrc_env.sensor.SensorConfig`. The
    forecast, and with the verified shield its margins, are then read that many frames further
    ahead, so that frame k of both is the operator k frames from *now*, not from the sensor's
    newest frame; the last frames hold the horizon's end. The oracle's future starts now and
    is not shifted. 0: the frames are current."""
    lost_frames: str = "restore"
    """What the forecast makes of frames and joints the sensor lost (it repeats their last
    delivered positions, and says so: :meth:`hrc_env.sensor.Sensor.delivered`):
    ``"restore"`` (default) interpolates a gap between delivered positions, moves a joint
    still hidden with its parent joint and, when the newest frames were lost, forecasts from
    the newest delivered one and reads forecast and margins that many frames further ahead,
    as for a latency
    (:func:`hrc_env.sensor.restore_lost`); ``"hold"`` forecasts from the repeated positions as
    they are. Nothing changes while everything is delivered."""
    margins: str = "clearance"
    """Verified: ``"clearance"`` (default: every limb inflated by the quantile of how much
    closer than forecast the operator truly comes to the robot, :mod:`forecaster.clearance`;
    needs ``clearance_m`` in the file, ``calibrate --clearance``; every shipped file has it),
    ``"fixed"`` (the calibration's unconditional whole-pose radii, the same every step) or
    ``"adaptive"`` (locally weighted: quantile x the observed scale of this step, small while
    the operator is still; needs a calibration file with a ``scale``, ``chico-hrc forecaster
    calibrate --scale speed``)."""
    slow_cap: float = 0.3
    """Speed cap while slowing, as a fraction of the nominal velocity limits."""
    stop_ttc: float = 0.5
    """Forecast collisions this close (s) or closer stop the robot. The planner's jerk-limited
    stop from the nominal speed takes about 0.35 s; one 40 ms step more to react."""
    slow_ttc: float = 1.0
    """Forecast collisions within this time (s) but beyond ``stop_ttc`` slow the robot (1 s:
    every alarm of the paper's horizon at least slows)."""
    hold_time: float = 0.4
    """Seconds the requests must stay milder before the shield relaxes (resumes)."""
    step_time: float = 0.04
    """Default seconds between updates: one env step (one CHICO frame)."""

    def __post_init__(self) -> None:
        if self.kind not in SHIELD_KINDS:
            raise ConfigError(f"unknown shield kind {self.kind!r}; valid: {choices(SHIELD_KINDS)}")
        self._check_verified()
        if self.forecaster is not None and not (isinstance(self.forecaster, str)
                                                and self.forecaster):
            raise ConfigError(f"ShieldConfig.forecaster must be a forecaster name or checkpoint "
                              f"path (or None: the env's), got {self.forecaster!r}")
        if self.lost_frames not in LOST_FRAMES:
            raise ConfigError(f"ShieldConfig.lost_frames must be one of {choices(LOST_FRAMES)}, "
                              f"got {self.lost_frames!r}")
        if self.margins not in MARGIN_KINDS:
            raise ConfigError(f"ShieldConfig.margins must be one of {choices(MARGIN_KINDS)}, got "
                              f"{self.margins!r}")
        if not (np.isfinite(self.slow_cap) and 0.0 <= self.slow_cap <= 1.0):
            raise ConfigError(f"ShieldConfig.slow_cap must be in [0, 1], got {self.slow_cap!r}")
        for name in ("stop_ttc", "slow_ttc", "hold_time"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"ShieldConfig.{name} must be a finite number >= 0 s, "
                                  f"got {value!r}")
        if self.slow_ttc < self.stop_ttc:
            raise ConfigError(f"ShieldConfig.slow_ttc ({self.slow_ttc}) must be >= stop_ttc "
                              f"({self.stop_ttc})")
        if isinstance(self.latency_s, bool) or not (
                isinstance(self.latency_s, (int, float)) and np.isfinite(self.latency_s)
                and 0.0 <= self.latency_s <= 1.0):
            raise ConfigError(f"ShieldConfig.latency_s must be in [0, 1] s, got "
                              f"{self.latency_s!r}")
        if not (np.isfinite(self.step_time) and self.step_time > 0):
            raise ConfigError(f"ShieldConfig.step_time must be > 0 s, got {self.step_time!r}")

    def _check_verified(self) -> None:
        """The verified shield's fields (kind "verified")."""
        if not (isinstance(self.alpha, (int, float)) and 0.0 < self.alpha < 1.0):
            raise ConfigError(f"ShieldConfig.alpha must be in (0, 1), got {self.alpha!r}")
        if not (isinstance(self.parked_alpha, (int, float))
                and self.alpha <= self.parked_alpha < 1.0):
            raise ConfigError(f"ShieldConfig.parked_alpha must be in [alpha, 1), got "
                              f"{self.parked_alpha!r} (alpha {self.alpha!r})")
        if not (isinstance(self.clearance, (int, float)) and np.isfinite(self.clearance)
                and self.clearance >= 0):
            raise ConfigError(f"ShieldConfig.clearance must be a finite distance >= 0 m, got "
                              f"{self.clearance!r}")
        for name in ("speed_fractions", "retreat_distances"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.ndim != 1 or not np.all(np.isfinite(values)) or np.any(values <= 0) or \
                    (name == "speed_fractions" and np.any(values >= 1)):
                raise ConfigError(f"ShieldConfig.{name} must be a list of positive numbers"
                                  f"{' below 1' if name == 'speed_fractions' else ''}, got "
                                  f"{getattr(self, name)!r}")
            order = np.sort(values)[::-1] if name == "speed_fractions" else np.sort(values)
            object.__setattr__(self, name, tuple(float(v) for v in order))
        if self.contact not in CONTACT_MODES:
            raise ConfigError(f"unknown ShieldConfig.contact {self.contact!r}; valid: "
                              f"{choices(CONTACT_MODES)}")
        if not (isinstance(self.pfl_fraction, (int, float)) and np.isfinite(self.pfl_fraction)
                and 0.0 < self.pfl_fraction <= 1.0):
            raise ConfigError(f"ShieldConfig.pfl_fraction must be in (0, 1], got "
                              f"{self.pfl_fraction!r}")
        if not (isinstance(self.settle_s, (int, float)) and 0.0 <= self.settle_s <= 10.0):
            raise ConfigError(f"ShieldConfig.settle_s must be in [0, 10] s, got "
                              f"{self.settle_s!r}")
        if not (isinstance(self.retreat_speed, (int, float)) and 0.0 < self.retreat_speed <= 1.0):
            raise ConfigError(f"ShieldConfig.retreat_speed must be in (0, 1], got "
                              f"{self.retreat_speed!r}")


@dataclass(frozen=True)
class SafetyCommand:
    """What the safety layer tells the robot program this step.

    Attributes:
        speed_cap: upper bound on the speed scale, in [0, 1] (the back-off speed for
            ``"retreat"``).
        mode: ``"nominal"``, ``"slow"``, ``"stop"`` or ``"retreat"``.
        reason: why (empty when nominal and nothing is pending).
        retreat_q: ``(7,)`` configuration to back off to (``"retreat"`` only).
        clearance: verified clearance of the chosen plan, m (inf when not verified).
        margin: the largest calibrated limb margin at the horizon's end, m (0 when unused).
    """

    speed_cap: float
    mode: str
    reason: str = ""
    retreat_q: np.ndarray | None = None
    clearance: float = float("inf")
    margin: float = 0.0


NOMINAL = SafetyCommand(1.0, "nominal", "")


@dataclass(frozen=True)
class ShieldStats:
    """Counters since the last reset: interventions (departures from nominal), stops (entries
    into stop), and seconds spent stopped and slowed."""

    interventions: int
    stops: int
    time_stopped: float
    time_slowed: float


def effective_speed(agent_speed: float, command: SafetyCommand) -> float:
    """The speed scale to execute: the agent's, never above the shield's cap."""
    return float(min(agent_speed, command.speed_cap))


class Shield:
    """Hysteresis between requested and executed safety modes (see the module docstring)."""

    def __init__(self, config: ShieldConfig | None = None) -> None:
        self.config = config or ShieldConfig()
        self.reset()

    def reset(self) -> None:
        """Back to nominal with zeroed counters."""
        self._mode = "nominal"
        self._reason = ""
        self._clear_for = 0.0
        self._pending = "nominal"  # strictest request since the requests became milder
        self._interventions = 0
        self._stops = 0
        self._time_stopped = 0.0
        self._time_slowed = 0.0

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def stats(self) -> ShieldStats:
        return ShieldStats(self._interventions, self._stops, self._time_stopped,
                           self._time_slowed)

    def cap(self, mode: str) -> float:
        """Speed cap of a mode."""
        return {"nominal": 1.0, "slow": self.config.slow_cap, "stop": 0.0}[mode]

    def request(self, mode: str, reason: str = "", dt: float | None = None) -> SafetyCommand:
        """Advance one step of ``dt`` s (default ``config.step_time``) with a requested mode."""
        if mode not in _RANK:
            raise ConfigError(f"unknown shield mode {mode!r}; valid: {choices(MODES)}")
        dt = self.config.step_time if dt is None else float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigError(f"shield step dt must be > 0 s, got {dt!r}")
        if _RANK[mode] >= _RANK[self._mode]:
            self._enter(mode, reason)
            self._clear_for, self._pending = 0.0, "nominal"
        else:
            self._clear_for += dt
            if _RANK[mode] > _RANK[self._pending]:
                self._pending = mode
            if self._clear_for >= self.config.hold_time - 1e-9:
                self._enter(self._pending, reason if self._pending == mode else self._reason)
                self._clear_for, self._pending = 0.0, "nominal"
        if self._mode == "stop":
            self._time_stopped += dt
        elif self._mode == "slow":
            self._time_slowed += dt
        reason = self._reason if self._mode != "nominal" else ""
        if self._mode != "nominal" and _RANK[mode] < _RANK[self._mode]:
            reason = f"holding {self._mode} ({self._clear_for:.2f} s clear): {reason}"
        return SafetyCommand(self.cap(self._mode), self._mode, reason)

    def _enter(self, mode: str, reason: str) -> None:
        if mode != self._mode:
            if self._mode == "nominal":
                self._interventions += 1
            if mode == "stop":
                self._stops += 1
        self._mode, self._reason = mode, reason

    def mode_for(self, detection: Detection) -> str:
        """The mode a forecast asks for, chosen by its time to collision."""
        if not detection.alarm:
            return "nominal"
        ttc = detection.time_to_collision
        if ttc <= self.config.stop_ttc + 1e-9:
            return "stop"
        return "slow" if ttc <= self.config.slow_ttc + 1e-9 else "nominal"

    def from_detection(self, detection: Detection, dt: float | None = None) -> SafetyCommand:
        """One step driven by the forecast collision detector."""
        reason = ""
        if detection.alarm:
            gap = detection.per_frame[detection.frame]
            reason = (f"forecast: {detection.limb} within {gap:.3f} m of {detection.link} in "
                      f"{detection.time_to_collision:.2f} s")
        return self.request(self.mode_for(detection), reason, dt)

    def from_ssm(self, verdict: SSMVerdict, dt: float | None = None) -> SafetyCommand:
        """One step driven by speed and separation monitoring."""
        return self.request(verdict.mode, verdict.reason if verdict.mode != "nominal" else "", dt)

    def fault(self, reason: str, dt: float | None = None) -> SafetyCommand:
        """One step with a failed input (e.g. a broken forecast): stop."""
        return self.request("stop", f"fault: {reason}", dt)


@dataclass(frozen=True)
class CheckedForecast:
    """Result of :func:`checked_forecast`: the validated forecast, or why it was rejected."""

    forecast: np.ndarray | None
    reason: str = ""
    stale: int = 0
    """Frames the forecast was read ahead, for a history whose newest frames were lost."""

    @property
    def ok(self) -> bool:
        return self.forecast is not None

    @property
    def command(self) -> SafetyCommand | None:
        """A stop command when the forecast was rejected, else None."""
        return None if self.ok else SafetyCommand(0.0, "stop", f"fault: {self.reason}")


def checked_forecast(forecast, horizon: int = 25, bodies: int = 1,
                     stale: int = 0) -> CheckedForecast:
    """Validate a forecaster's output for one operator: ``(horizon, 15, 3)`` (or a batch of one,
    ``(1, horizon, 15, 3)``), finite; ``(horizon, 15 bodies, 3)`` for a
    :class:`~hrc_env.safety.layer.UnionForecaster`. Never raises on bad values: the env stops
    instead."""
    try:
        arr = np.asarray(forecast, dtype=np.float64)
    except (TypeError, ValueError) as err:
        return CheckedForecast(None, f"forecast is not a numeric array ({err})")
    if arr.ndim == 4 and arr.shape[0] == 1:
        arr = arr[0]
    try:
        return CheckedForecast(validate_forecast(arr, horizon, NUM_JOINTS * bodies),
                               stale=int(stale))
    except ForecastError as err:
        return CheckedForecast(None, str(err))


def _probe_history() -> np.ndarray:
    """A plausible ``(1, 10, 15, 3)`` operator history (standing at a bench, right hand moving)
    for checking a forecaster once at construction."""
    pose = np.array([
        [0.00, 0.00, 1.00], [-0.09, 0.00, 0.92], [-0.09, 0.00, 0.50], [-0.09, 0.00, 0.10],
        [0.09, 0.00, 0.92], [0.09, 0.00, 0.50], [0.09, 0.00, 0.10], [0.00, 0.10, 1.62],
        [0.00, 0.00, 1.45], [-0.18, 0.00, 1.42], [-0.22, 0.15, 1.20], [-0.20, 0.35, 1.10],
        [0.18, 0.00, 1.42], [0.22, 0.15, 1.20], [0.20, 0.35, 1.10],
    ])
    history = np.repeat(pose[None], OBSERVED_FRAMES, axis=0)
    history[:, 11, 1] += 0.01 * np.arange(OBSERVED_FRAMES)  # 0.25 m/s reach with the right hand
    history.setflags(write=False)  # forecasters get read-only input, as in the env
    return history[None]


class ForecastShield:
    """Forecast -> detector -> shield, for one operator, once per env step.

    The forecaster is probed once here: a wrong output shape or non-finite values raise
    :class:`~hrc_env.errors.ForecastError` before any episode runs. At run time a bad forecast
    becomes a stop (and the reason), never an exception.

    Args:
        forecaster: object with ``predict(past (B, 10, 15, 3)) -> (B, H, 15, 3)``; ``past`` is
            a read-only copy.
        detector: the collision detector (its config sets H).
        shield: the hysteresis; default :class:`Shield` with default config.
    """

    def __init__(self, forecaster, detector: ForecastCollisionDetector,
                 shield: Shield | None = None) -> None:
        if not callable(getattr(forecaster, "predict", None)):
            raise ForecastError(f"forecaster {type(forecaster).__name__} has no predict(past) "
                                "method")
        self.forecaster = forecaster
        self.detector = detector
        self.shield = shield or Shield()
        horizon = detector.config.horizon
        probe = _probe_history()
        try:
            out = np.asarray(forecaster.predict(probe), dtype=np.float64)
        except ForecastError:
            raise
        except Exception as err:  # noqa: BLE001 - any failure of a foreign model is reported
            raise ForecastError(f"forecaster {type(forecaster).__name__} failed on a probe "
                                f"history of shape {probe.shape}: {err}") from err
        validate_forecast_batch(out, 1, horizon, f"{type(forecaster).__name__} (probe history)")
        self.last_forecast: np.ndarray | None = None
        self.last_detection: Detection | None = None

    def reset(self) -> None:
        self.shield.reset()
        self.last_forecast = None
        self.last_detection = None

    def step(self, history: np.ndarray, plan_q: np.ndarray | None = None,
             capsules: np.ndarray | None = None, dt: float | None = None) -> SafetyCommand:
        """Forecast from the last 10 frames of ``history`` ``(T >= 10, 15, 3)`` m and check the
        forecast against the plan ``plan_q`` ``(H, 7)`` or robot ``capsules`` ``(H, K, 2, 3)``
        (the detector's robot radii). A bad forecast stops the robot."""
        past = np.asarray(history, dtype=np.float64)
        if past.ndim != 3 or past.shape[1:] != (NUM_JOINTS, 3):
            raise MotionError(f"operator history must have shape (T, {NUM_JOINTS}, 3), got "
                              f"{past.shape}")
        if past.shape[0] < OBSERVED_FRAMES:
            raise MotionError(f"operator history has {past.shape[0]} frames; the forecaster "
                              f"observes {OBSERVED_FRAMES}")
        if (plan_q is None) == (capsules is None):
            raise ConfigError("pass exactly one of plan_q and capsules")
        # A read-only copy: a model that edits its input cannot shift the stored motion.
        window = past[None, -OBSERVED_FRAMES:].copy()
        window.setflags(write=False)
        try:
            raw = self.forecaster.predict(window)
        except Exception as err:  # noqa: BLE001 - a failing model must stop the robot
            raw, failure = None, f"forecaster raised {type(err).__name__}: {err}"
        checked = (checked_forecast(raw, self.detector.config.horizon) if raw is not None
                   else CheckedForecast(None, failure))
        if not checked.ok:
            self.last_forecast, self.last_detection = None, None
            return self.shield.fault(checked.reason, dt)
        self.last_forecast = checked.forecast
        if plan_q is not None:
            det = self.detector.detect(checked.forecast, plan_q)
        else:
            det = self.detector.detect_capsules(checked.forecast, capsules)
        self.last_detection = det
        return self.shield.from_detection(det, dt)
