"""The env's safety layer for each ``safety=`` mode, behind one small one-way interface.

Each step the env hands the layer a frozen :class:`SafetyInput` (operator past, robot state, the
agent's request, and the true future only for a layer that declares ``needs_future``), and the
layer returns a :class:`~hrc_env.safety.shield.SafetyCommand` (mode, speed, back-off target,
reason) that the robot program executes. ``observe(input)`` runs after physics: a forecasting
layer forecasts there, once per step, and that one forecast serves the observation and the next
decision. A layer reads the robot program only through its planner branch API (what-if copies),
never through the env.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError, ForecastError
from hrc_env.safety.detector import DetectorConfig, ForecastCollisionDetector
from hrc_env.safety.failsafe import run_checks
from hrc_env.safety.pfl import PFLConfig, pfl_speed_cap
from hrc_env.safety.shield import (
    NOMINAL,
    CheckedForecast,
    ForecastShield,
    SafetyCommand,
    Shield,
    ShieldConfig,
    checked_forecast,
)
from hrc_env.safety.ssm import SSMConfig, SSMMonitor
from hrc_env.sensor import ahead, read_ahead
from hrc_env.skeleton import NUM_JOINTS


@dataclass(frozen=True)
class SafetyInput:
    """What a safety layer sees of one step (arrays read-only, world frame, SI units).

    Attributes:
        operator_past: ``(history, 15, 3)`` operator frames up to now, oldest first, m.
        robot_q, robot_qd: ``(7,)`` measured joint positions (rad) and velocities (rad/s).
        requested: the agent's speed command in [-1, 1] (negative: back off along the
            executed path at that fraction of the nominal speed; None after physics, in
            ``observe``). A layer's ``speed_cap`` bounds the speed either way.
        operator_future: ``(horizon, 15, 3)`` true future frames, only for layers with
            ``needs_future`` (the oracle), else None.
        operator_delivered: ``(history, 15)`` bool, False where the sensor lost the frame or
            the joint was hidden, and its last delivered position repeats
            (:meth:`hrc_env.sensor.Sensor.delivered`); None: everything was delivered.
    """

    operator_past: np.ndarray
    robot_q: np.ndarray
    robot_qd: np.ndarray
    requested: float | None = None
    operator_future: np.ndarray | None = None
    operator_delivered: np.ndarray | None = None

    @property
    def operator_now(self) -> np.ndarray:
        """``(15, 3)`` the operator's current frame."""
        return self.operator_past[-1]


class NoSafety:
    """``safety="none"``: the agent's speed command is executed as is."""

    last_forecast = None
    last_detection = None
    needs_future = False

    def reset(self, inp: SafetyInput) -> None:
        pass

    def observe(self, inp: SafetyInput) -> None:
        pass

    def decide(self, inp: SafetyInput) -> SafetyCommand:
        return NOMINAL

    def info(self) -> dict[str, Any]:
        return {"safety_mode": "nominal", "safety_interventions": 0, "forecast_alarm": False,
                "time_to_collision_s": math.inf}


def full_speed_velocities(q: np.ndarray, program, lookahead: float, frame_dt: float):
    """The robot's joint velocities at speed scale 1 over the next ``lookahead`` s (at least
    one frame) from joints ``q``: finite differences of the program's full-speed plan."""
    frames = max(1, int(round(lookahead / frame_dt)))
    plan = np.concatenate((q[None], program.preview(frame_dt * np.arange(1, frames + 1), 1.0)))
    return np.diff(plan, axis=0) / frame_dt


class CapHold:
    """A continuous speed cap with the shield's hysteresis: a lower cap applies at once, a
    higher one only after it has held for ``hold_time`` (the executed cap is the minimum of the
    last ``hold_time`` s of requests); counts interventions (departures from cap 1)."""

    def __init__(self, hold_time: float, frame_dt: float) -> None:
        self._window: deque = deque(maxlen=max(1, int(round(hold_time / frame_dt)) + 1))
        self.reset()

    def reset(self) -> None:
        self._window.clear()
        self.cap = 1.0
        self.interventions = 0

    def update(self, cap: float) -> float:
        self._window.append(float(cap))
        new = min(self._window)
        if new < 1.0 <= self.cap:
            self.interventions += 1
        self.cap = new
        return new

    @property
    def mode(self) -> str:
        return "nominal" if self.cap >= 1.0 else "stop" if self.cap <= 0.0 else "slow"


class SSMSafety(NoSafety):
    """``safety="ssm"``: ISO/TS 15066 speed and separation monitoring on the measured pose.

    With ``SSMConfig.speed_selection`` (default) the cap is the largest speed scale whose S_p
    fits the separation, for the full-speed plan's next ``lookahead`` s; else the stop / slow /
    nominal verdict through the shield.
    """

    lookahead = 0.5  # s of the full-speed plan the selection is sized for (as PFLConfig's)

    def __init__(self, monitor: SSMMonitor, shield: Shield, frame_dt: float, program) -> None:
        self.monitor, self.shield, self.dt, self.program = monitor, shield, frame_dt, program
        self.hold = CapHold(shield.config.hold_time, frame_dt)
        self.last_verdict = None

    def reset(self, inp: SafetyInput) -> None:
        self.shield.reset()
        self.hold.reset()
        self.last_verdict = None

    def decide(self, inp: SafetyInput) -> SafetyCommand:
        if self.monitor.config.speed_selection:
            qd = full_speed_velocities(inp.robot_q, self.program, self.lookahead, self.dt)
            self.last_verdict = self.monitor.select_speed(inp.operator_now, inp.robot_q, qd)
            cap = self.hold.update(self.last_verdict.scale)
            return SafetyCommand(cap, self.hold.mode, "ssm" if cap < 1.0 else "")
        self.last_verdict = self.monitor.assess(inp.operator_now, inp.robot_q, inp.robot_qd)
        return self.shield.from_ssm(self.last_verdict, self.dt)

    def info(self) -> dict[str, Any]:
        info = super().info()
        if self.monitor.config.speed_selection:
            info.update(safety_mode=self.hold.mode, safety_interventions=self.hold.interventions)
        else:
            info.update(safety_mode=self.shield.mode,
                        safety_interventions=self.shield.stats.interventions)
        if self.last_verdict is not None:
            info["ssm_protective_distance_m"] = float(self.last_verdict.protective_distance)
        return info


class PFLSafety(NoSafety):
    """``safety="pfl"``: ISO/TS 15066 power and force limiting: the speed cap of
    :func:`hrc_env.safety.pfl.pfl_speed_cap` for the nearest body region, with the shield's
    hold time before the cap rises again. ``dynamics`` returns the robot's
    :class:`hrc_env.contact.RobotDynamics` (built once, on first use)."""

    def __init__(self, config: PFLConfig, robot, frame_dt: float, hold_time: float,
                 workcell, program, dynamics) -> None:
        self.config, self.robot, self.dt, self.workcell = config, robot, frame_dt, workcell
        self.program, self.dynamics = program, dynamics
        self.hold = CapHold(hold_time, frame_dt)
        self.last_cap = None

    def reset(self, inp: SafetyInput) -> None:
        self.hold.reset()
        self.last_cap = None

    def decide(self, inp: SafetyInput) -> SafetyCommand:
        qd = full_speed_velocities(inp.robot_q, self.program, self.config.lookahead, self.dt)
        self.last_cap = pfl_speed_cap(inp.robot_q, qd, inp.operator_now, self.robot,
                                      self.dynamics(), self.config, self.workcell)
        cap = self.hold.update(self.last_cap.cap)
        return SafetyCommand(cap, self.hold.mode, "pfl" if cap < 1.0 else "")

    def info(self) -> dict[str, Any]:
        info = super().info()
        info.update(safety_mode=self.hold.mode, safety_interventions=self.hold.interventions)
        if self.last_cap is not None:
            info.update(pfl_speed_cap=self.last_cap.cap, pfl_region=self.last_cap.region)
        return info


class OracleForecaster:
    """The true future as a "forecast": the upper bound of what forecasting can do.

    It declares ``needs_future``: the safety layer passes the true future frames with the
    history (``predict(past, future)``); without them it repeats the last observed frame (as
    zero velocity would).
    """

    needs_future = True

    def __init__(self, horizon: int = 25) -> None:
        self.horizon = horizon

    def predict(self, past: np.ndarray, future: np.ndarray | None = None) -> np.ndarray:
        past = np.asarray(past, dtype=np.float64)
        if future is None:
            return np.repeat(past[:, -1:], self.horizon, axis=1)
        future = np.asarray(future, dtype=np.float64)
        return np.broadcast_to(future, (past.shape[0],) + future.shape).copy()


#: Joins the members of a shield forecaster spec that checks several forecasts at once.
UNION_SEPARATOR = "+"


def union_members(spec) -> tuple:
    """The forecaster specs of a shield forecaster spec: ``"sesgcn+const_velocity"`` gives
    ``("sesgcn", "const_velocity")``; a single name, a path that exists or an object: itself
    alone. An empty member (``"sesgcn+"``) is refused by name."""
    if not isinstance(spec, str) or UNION_SEPARATOR not in spec or Path(spec).exists():
        return (spec,)
    members = tuple(part.strip() for part in spec.split(UNION_SEPARATOR))
    if not all(members):
        raise ConfigError(f"shield forecaster {spec!r} has an empty member; join forecaster "
                          f"names with {UNION_SEPARATOR!r}, e.g. 'sesgcn+const_velocity'")
    return members


class UnionForecaster:
    """Several forecasts of one operator side by side, for the verified shield.

    ``predict(past)`` returns the members' forecasts joined along the joint axis,
    ``(B, H, 15 m, 3)`` for ``m`` members. The shield checks every candidate plan against all
    ``m`` forecast bodies, each limb inflated by its own model's calibrated margin, so a plan is
    clear only when every member's forecast leaves it clear: a learnt forecast that misses a
    fast approach is backed up by a constant-velocity one that extrapolates it
    (``ShieldConfig(forecaster="sesgcn+const_velocity")``, docs/results/clearance.md).
    """

    def __init__(self, members, names) -> None:
        self.members, self.names = tuple(members), tuple(names)
        self.bodies = len(self.members)
        self.needs_future = any(bool(getattr(m, "needs_future", False)) for m in self.members)

    def predict(self, past: np.ndarray, future: np.ndarray | None = None) -> np.ndarray:
        outs = [np.asarray(m.predict(past, future) if getattr(m, "needs_future", False)
                           else m.predict(past), dtype=np.float64) for m in self.members]
        shapes = {o.shape[:2] + o.shape[3:] for o in outs}
        if len(shapes) != 1 or any(o.ndim != 4 or o.shape[2] != NUM_JOINTS for o in outs):
            raise ForecastError(f"the forecasts of {'+'.join(self.names)} do not line up: "
                                f"shapes {[o.shape for o in outs]}")
        return np.concatenate(outs, axis=2)


class LatencyAligned:
    """A forecaster read ``lag`` frames further ahead (``ShieldConfig.latency_s``): from a
    history that ends ``lag`` frames ago, its frame ``k + lag`` is the operator ``k`` frames
    from now. The last ``lag`` frames repeat the horizon's end."""

    def __init__(self, model, lag: int, horizon: int) -> None:
        self.model, self.lag = model, int(lag)
        self.index = ahead(horizon, lag)
        self.bodies = getattr(model, "bodies", 1)

    def __getattr__(self, name: str):  # layout, name, ...: those of the model
        if name == "model" or name.startswith("__"):  # not set yet (unpickling); copy hooks
            raise AttributeError(name)
        return getattr(self.model, name)

    def predict(self, past: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.predict(past))[:, self.index]


class ForecastSafety(NoSafety):
    """``safety="forecast"``: forecast once per step, then the verified (failsafe) shield or
    the paper's threshold shield decides the next step's command.

    Args:
        forecaster: object with ``predict(past (B, history, 15, 3)) -> (B, H, 15, 3)``.
        detector: the forecast collision detector (the observation's time to collision and
            minimum forecast separation, and the threshold shield's alarms).
        shield: the threshold shield's hysteresis.
        program: the robot program, read through its branch API (plans, what-if branches).
        failsafe: the verified shield (None for ``ShieldConfig(kind="threshold")``).
        margin_model: per-step limb margins ``(past, forecast) -> (2, H, 17)`` at alpha and
            parked alpha (:class:`forecaster.calibration.AdaptiveMargins`, for
            ``ShieldConfig(margins="adaptive")``, or :class:`GatedMargins`, whose None on a
            step means the fixed ones); None: the failsafe's fixed margins.
        shield_forecaster: the shield's own forecaster (``ShieldConfig.forecaster``); None:
            the shield decides on ``forecaster``'s forecast, the observation's.
        restore_lost: put the sensor's lost frames and hidden joints back before forecasting
            (``ShieldConfig.lost_frames="restore"``, :func:`hrc_env.sensor.restore_lost`):
            gaps interpolated, joints still hidden carried by their parents, a stale
            history's forecast and margins read ahead.
    """

    def __init__(self, forecaster, detector: ForecastCollisionDetector, shield: Shield,
                 program, failsafe=None, margin_model=None, shield_forecaster=None,
                 restore_lost: bool = True) -> None:
        self.restore_lost = bool(restore_lost)
        self.pipeline = ForecastShield(forecaster, detector, shield)
        self.forecaster = forecaster
        self.shield_forecaster = shield_forecaster
        self.needs_future = any(bool(getattr(f, "needs_future", False))
                                for f in (forecaster, shield_forecaster))
        self.program = program
        self.failsafe = failsafe
        self.margin_model = margin_model
        self.times = detector.config.times
        self._checked: CheckedForecast | None = None
        self._history: np.ndarray | None = None  # the history forecast from (lost frames back)
        self._command = NOMINAL

    def reset(self, inp: SafetyInput) -> None:
        self.pipeline.reset()
        self._command = NOMINAL
        if self.failsafe is not None:
            self.failsafe.reset()

    @property
    def last_forecast(self):
        return self.pipeline.last_forecast

    @property
    def last_detection(self):
        return self.pipeline.last_detection

    def observe(self, inp: SafetyInput) -> None:
        """Forecast from the history ending now, and check it against the plan being executed
        (the observation's forecast entries); the next :meth:`decide` uses the same forecast."""
        observe_batch([self], [inp])

    def _predict(self, inp: SafetyInput, model=None, stale: int = 0) -> CheckedForecast:
        """This layer's forecast of ``inp`` by ``model`` (default: the observation's
        forecaster), read ``stale`` frames ahead (a history whose newest frames were lost),
        checked (a failing model gives a fault)."""
        model = self.forecaster if model is None else model
        try:
            if getattr(model, "needs_future", False):
                raw = model.predict(inp.operator_past[None], inp.operator_future)
            else:
                raw = model.predict(inp.operator_past[None])
                if stale:
                    raw = read_ahead(raw, np.array([stale]))
            return checked_forecast(raw, self.pipeline.detector.config.horizon,
                                    getattr(model, "bodies", 1), stale=stale)
        except Exception as err:  # noqa: BLE001 - a failing model must stop the robot
            return CheckedForecast(None, f"forecaster raised {type(err).__name__}: {err}")

    def decide(self, inp: SafetyInput) -> SafetyCommand:
        return run_checks(self.decide_steps(inp))

    def decide_steps(self, inp: SafetyInput):
        """:meth:`decide` as a generator of the verified shield's geometry checks (see
        :meth:`hrc_env.safety.failsafe.FailsafeShield.decide_steps`); returns the command."""
        checked = self._checked
        shield = self.pipeline.shield
        if checked is None or not checked.ok:
            reason = "no forecast yet" if checked is None else checked.reason
            self._command = shield.fault(reason)
            return self._command
        if self.failsafe is not None:
            past = inp.operator_past if self._history is None else self._history
            margins = None if self.margin_model is None else \
                self.margin_model(past, checked.forecast)
            if checked.stale:  # the forecast was read ahead: its margins too
                margins = self.failsafe.margins_ahead(checked.stale, margins)
            self._command = yield from self.failsafe.decide_steps(
                checked.forecast, inp.requested, self.program, margins, inp.operator_now)
            return self._command
        # Threshold shield: the plan checked is the one the agent asks for (not the shield's
        # current slowdown or stop), so a stopped robot resumes exactly when its requested
        # motion is clear.
        det = self.pipeline.detector.detect(
            checked.forecast, self.program.preview(self.times, max(inp.requested, 0.0)))
        self._command = shield.from_detection(det)
        return self._command

    def info(self) -> dict[str, Any]:
        det = self.pipeline.last_detection
        cmd = self._command
        extra = {}
        if self.failsafe is not None:
            mode, interventions = self.failsafe.mode, self.failsafe.interventions
            if self.failsafe.pfl:
                extra["safety_pfl_passes"] = self.failsafe.pfl_passes
        else:
            mode = self.pipeline.shield.mode
            interventions = self.pipeline.shield.stats.interventions
        return {
            "safety_mode": mode,
            "safety_interventions": interventions,
            "safety_speed": float(cmd.speed_cap),
            "safety_clearance_m": float(cmd.clearance),
            "safety_margin_m": float(cmd.margin),
            "forecast_alarm": bool(det is not None and det.alarm),
            "time_to_collision_s": float(det.time_to_collision) if det is not None else math.inf,
            "forecast_min_separation_m": float(det.min_separation) if det is not None else math.inf,
            **extra,
        }


def observe_batch(layers, inputs) -> None:
    """:meth:`ForecastSafety.observe` of several layers (the envs of a vector env, built from
    one config) with one forecaster call for all their histories and one detector call.

    The first layer's forecaster and detector serve all (they are the same model and geometry
    in every env). If the batched call fails, each layer forecasts alone, so a failure stops
    only the envs whose forecast fails, as in single envs. The oracle, which needs each env's
    true future, forecasts per layer. Layers with a shield forecaster of their own
    (``ShieldConfig.forecaster``) forecast twice, the same way: the observation's forecast and
    detection come from the env's forecaster, the next decision uses the shield's.
    """
    first = layers[0]
    inputs, stale = _restored(layers, inputs)
    checked = _forecast_batch(layers, inputs, first.forecaster, stale)
    if first.shield_forecaster is None:
        decided = checked
    else:
        decided = _forecast_batch(layers, inputs, first.shield_forecaster, stale)
    ok = [i for i, c in enumerate(checked) if c.ok]
    detections = first.pipeline.detector.detect_many(
        [checked[i].forecast for i in ok],
        [layers[i].program.preview(layers[i].times) for i in ok]) if ok else []
    found = dict(zip(ok, detections))
    for i, (layer, check) in enumerate(zip(layers, checked)):
        layer._checked = decided[i]
        layer._history = inputs[i].operator_past
        pipeline = layer.pipeline
        if not check.ok:
            pipeline.last_forecast, pipeline.last_detection = None, None
            continue
        pipeline.last_forecast, pipeline.last_detection = check.forecast, found[i]


def _restored(layers, inputs) -> tuple[list, np.ndarray]:
    """``inputs`` with the sensor's lost frames and hidden joints put back
    (:func:`hrc_env.sensor.restore_lost`) for layers with ``restore_lost``, and each history's
    staleness in frames (0: its newest frame was delivered). Inputs with everything delivered
    are passed on as they are."""
    stale = np.zeros(len(inputs), dtype=int)
    lost = [i for i, (layer, inp) in enumerate(zip(layers, inputs)) if layer.restore_lost
            and inp.operator_delivered is not None and not inp.operator_delivered.all()]
    if not lost:
        return inputs, stale
    from dataclasses import replace

    from hrc_env.sensor import restore_lost

    past, k = restore_lost(np.stack([inputs[i].operator_past for i in lost]),
                           np.stack([inputs[i].operator_delivered for i in lost]))
    past.setflags(write=False)
    inputs = list(inputs)
    for j, i in enumerate(lost):
        inputs[i] = replace(inputs[i], operator_past=past[j])
    stale[lost] = k
    return inputs, stale


def _forecast_batch(layers, inputs, model, stale: np.ndarray) -> list[CheckedForecast]:
    """Each layer's checked forecast by ``model``, read ``stale`` frames ahead: one call for
    all histories (when there are several and the model needs no true future), else, or if
    that call fails, one per layer."""
    horizon = layers[0].pipeline.detector.config.horizon
    if not getattr(model, "needs_future", False) and len(layers) > 1:
        try:
            past = np.stack([inp.operator_past for inp in inputs])
            past.setflags(write=False)  # as in a single env: no forecaster edits its input
            raw = np.asarray(model.predict(past))
            if raw.shape[:1] == (len(layers),):
                if stale.any():
                    raw = read_ahead(raw, stale)
                bodies = getattr(model, "bodies", 1)
                return [checked_forecast(raw[i:i + 1], horizon, bodies, stale=int(stale[i]))
                        for i in range(len(layers))]
        except Exception:  # noqa: BLE001 - retried per layer below, where it is reported
            pass
    return [layer._predict(inp, model, int(k)) for layer, inp, k in zip(layers, inputs, stale)]


def make_forecaster(name_or_model, horizon: int = 25):
    """The forecaster for ``forecaster=``: :func:`forecaster.registry.resolve` (a registered
    name, a checkpoint path or an object with predict), its errors raised as ConfigError."""
    from forecaster import ForecasterError, registry

    try:
        return registry.resolve(name_or_model, horizon)
    except ForecasterError as exc:
        checkpoint = registry.is_checkpoint_path(name_or_model)
        raise ConfigError(f"forecaster {name_or_model!r}: {exc}" if checkpoint else str(exc)) \
            from None


def shield_margins(shield_cfg: ShieldConfig, forecaster_spec, horizon: int,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(horizon, 17)`` limb margins (m) of the verified shield at ``alpha`` and at
    ``parked_alpha``: from ``shield_cfg.calibration`` or the forecaster's shipped calibration;
    zero for the oracle (its forecast is the truth); otherwise the documented default margin
    (for both), with a warning."""
    from forecaster import calibration as cal

    alphas = (shield_cfg.alpha, shield_cfg.parked_alpha)
    where = shield_cfg.calibration
    if where is not None:
        found = cal.load(where, horizon=horizon, dt=dt)
    elif forecaster_spec == "oracle":
        zero = np.zeros((horizon, len(cal.limb_joint_dependence())))
        return zero, zero
    else:
        found = cal.calibration_for(forecaster_spec, horizon=horizon, dt=dt) \
            if isinstance(forecaster_spec, str) else None
        where = cal.calibration_path(forecaster_spec) if found is not None else None
    if found is not None:
        if shield_cfg.margins != "clearance":
            return tuple(found.limb_margins(a) for a in alphas)
        if found.clearance_m is None:
            raise ConfigError(f"ShieldConfig(margins='clearance') needs clearance radii, but "
                              f"{str(where)!r} has none (field 'clearance_m' missing); "
                              "recalibrate with `chico-hrc forecaster calibrate --clearance` or "
                              "use margins='fixed'")
        return tuple(found.clearance_margins(a) for a in alphas)
    name = forecaster_spec if isinstance(forecaster_spec, str) else type(forecaster_spec).__name__
    warnings.warn(f"forecaster {name!r} has no calibration file: the verified shield uses the "
                  f"default margin ({cal.DEFAULT_MARGIN_OFFSET_M} m, growing to "
                  f"{cal.DEFAULT_MARGIN_M} m at {cal.DEFAULT_MARGIN_AT_S} s of look-ahead); run "
                  "`chico-hrc forecaster calibrate` and pass ShieldConfig(calibration=...)",
                  stacklevel=3)
    default = cal.default_limb_margins(horizon, dt)
    return default, default


def shield_margin_model(shield_cfg: ShieldConfig, forecaster_spec, horizon: int, dt: float):
    """The per-step margin model of ``ShieldConfig(margins="adaptive")``
    (:class:`forecaster.calibration.AdaptiveMargins` at ``alpha`` and ``parked_alpha``), or
    None: for ``margins="fixed"``, for the oracle (zero margins) and for a forecaster without
    any calibration file (the default margin of :func:`shield_margins`, with its warning).
    A calibration without an observed scale is refused (ConfigError naming the file)."""
    from forecaster import calibration as cal

    if shield_cfg.margins != "adaptive" or (shield_cfg.calibration is None
                                            and forecaster_spec == "oracle"):
        return None
    if shield_cfg.calibration is not None:
        found, where = cal.load(shield_cfg.calibration, horizon=horizon, dt=dt), \
            shield_cfg.calibration
    elif isinstance(forecaster_spec, str):
        found = cal.calibration_for(forecaster_spec, horizon=horizon, dt=dt)
        where = cal.calibration_path(forecaster_spec)
    else:
        found = None
    if found is None:
        return None
    if found.scale is None:
        raise ConfigError(f"ShieldConfig(margins='adaptive') needs a calibration with an "
                          f"observed scale, but {str(where)!r} has unconditional radii only "
                          "(field 'scale' missing); recalibrate with `chico-hrc forecaster "
                          "calibrate --scale speed` or use margins='fixed'")
    return found.margin_model((shield_cfg.alpha, shield_cfg.parked_alpha))


class GatedMargins:
    """Per-step margins for a gated forecaster (``forecaster="dctmlp_gated"``), in the place
    of :class:`forecaster.calibration.AdaptiveMargins`: None (the shield's fixed margins,
    those of the net for steady histories) while the history is steady, and the noisy-view
    net's ``(2, H, 17)`` margins, calibrated through a noisy sensor, on a step whose history
    the gate sends to that net. The rule is the forecaster's (:func:`forecaster.gated.
    observed_jitter` above the threshold), so margins and forecast come from the same net."""

    def __init__(self, noisy: np.ndarray, threshold_m: float) -> None:
        self.noisy, self.threshold_m = noisy, float(threshold_m)

    def __call__(self, past: np.ndarray, forecast: np.ndarray) -> np.ndarray | None:
        from forecaster.gated import observed_jitter

        return self.noisy if observed_jitter(past[None])[0] > self.threshold_m else None


def gated_margin_model(shield_cfg: ShieldConfig, forecaster_spec, horizon: int, dt: float,
                       lag: int = 0) -> GatedMargins | None:
    """:class:`GatedMargins` for a gated registry name with the margins of its shipped files
    (the noisy-view net's file beside its weights, ``X.calibration.json``); None for any other
    forecaster, for an explicit ``ShieldConfig.calibration`` (it serves both nets, e.g. one
    calibrated through the cell's sensor) and for ``margins="adaptive"``. A missing noisy-view
    file is refused (ConfigError naming it): without it the exact net's margins would serve
    forecasts made from noisy frames."""
    from forecaster import calibration as cal
    from forecaster import registry
    from forecaster.gated import GateConfig

    if (not isinstance(forecaster_spec, str) or forecaster_spec not in registry.GATED
            or shield_cfg.calibration is not None or shield_cfg.margins == "adaptive"):
        return None
    weights = str(registry.weights_path(forecaster_spec))
    where = cal.calibration_path(weights)
    if not where.is_file():
        raise ConfigError(f"forecaster {forecaster_spec!r}: no calibration of its noisy-view "
                          f"net at {str(where)!r}; calibrate it with `chico-hrc forecaster "
                          f"calibrate --checkpoint {weights} --sensor ...` or pass "
                          "ShieldConfig(calibration=...)")
    pair = shield_margins(shield_cfg, weights, horizon, dt)
    noisy = np.stack([m[ahead(horizon, lag)] for m in pair])
    return GatedMargins(noisy, GateConfig().threshold_m)


def resolved_shield_config(cfg) -> ShieldConfig:
    """The shield an env with :class:`~hrc_env.config.EnvConfig` ``cfg`` runs: ``cfg.shield``,
    or the default one at the env's frame time."""
    return cfg.shield if cfg.shield is not None else ShieldConfig(step_time=cfg.frame_dt)


def make_safety_layer(cfg, robot, program, dynamics=None):
    """Build the layer for an :class:`~hrc_env.config.EnvConfig` (``program``: the env's
    :class:`~hrc_env.task.RobotProgram`; ``dynamics``: a callable returning the robot's
    :class:`~hrc_env.contact.RobotDynamics`, for ``safety="pfl"``)."""
    shield_cfg = resolved_shield_config(cfg)
    shield = Shield(shield_cfg)
    if cfg.safety == "none":
        return NoSafety()
    if cfg.safety == "ssm":
        monitor = SSMMonitor(cfg.ssm if cfg.ssm is not None else SSMConfig(), robot=robot,
                             planner_config=cfg.planner)
        return SSMSafety(monitor, shield, cfg.frame_dt, program)
    if cfg.safety == "pfl":
        if dynamics is None:
            raise ConfigError("safety='pfl' needs the robot's dynamics (the env passes them)")
        return PFLSafety(cfg.pfl if cfg.pfl is not None else PFLConfig(), robot, cfg.frame_dt,
                         shield.config.hold_time, cfg.workcell, program, dynamics)
    det_cfg = cfg.detector if cfg.detector is not None else DetectorConfig(
        horizon=cfg.horizon, dt=cfg.frame_dt)
    # The "chico" geometry preset (8 cm capsules, the paper's model) builds its own robot.
    detector = ForecastCollisionDetector(
        det_cfg, robot=robot if det_cfg.geometry == "robot" else None, workcell=cfg.workcell)
    from hrc_env.sensor import lag_frames

    lag = lag_frames(shield_cfg.latency_s, cfg.frame_dt)
    forecaster = _aligned(_layer_forecaster(cfg.forecaster, cfg), lag, cfg.horizon)
    # The forecaster the shield decides on, and whose calibration gives its margins.
    shield_spec = cfg.forecaster if shield_cfg.forecaster is None else shield_cfg.forecaster
    members = union_members(shield_spec)
    if len(members) > 1:
        _check_union(shield_cfg, shield_spec)
        own = UnionForecaster([_aligned(_layer_forecaster(m, cfg), lag, cfg.horizon)
                               for m in members], members)
    else:
        own = None if shield_cfg.forecaster is None else _aligned(
            _layer_forecaster(shield_spec, cfg), lag, cfg.horizon)
    if lag and shield_cfg.margins == "adaptive":
        raise ConfigError("ShieldConfig(latency_s > 0) reads fixed or clearance margins further "
                          "ahead; margins='adaptive' scales them per step and is not shifted")
    failsafe = model = None
    if shield_cfg.kind == "verified":
        from hrc_env.safety.failsafe import FailsafeShield

        # One (moving, parked) margin pair per forecast body, side by side, read as far ahead
        # as the forecasts (the oracle's margins are zero).
        per_body = [tuple(m[ahead(cfg.horizon, lag)] for m in shield_margins(
            shield_cfg, name, cfg.horizon, cfg.frame_dt)) for name in members]
        margins, parked = (np.concatenate([p[k] for p in per_body], axis=1) for k in (0, 1))
        failsafe = FailsafeShield(shield_cfg, robot, det_cfg.times, margins, parked,
                                  workcell=cfg.workcell)
        model = shield_margin_model(shield_cfg, shield_spec, cfg.horizon, cfg.frame_dt)
        if model is None:
            model = gated_margin_model(shield_cfg, shield_spec, cfg.horizon, cfg.frame_dt, lag)
    return ForecastSafety(forecaster, detector, shield, program, failsafe, model, own,
                          restore_lost=shield_cfg.lost_frames == "restore")


def _aligned(model, lag: int, horizon: int):
    """``model`` read ``lag`` frames ahead (:class:`LatencyAligned`); unchanged for ``lag`` 0
    and for the oracle, whose future starts now."""
    if lag == 0 or getattr(model, "needs_future", False):
        return model
    return LatencyAligned(model, lag, horizon)


def _check_union(shield_cfg: ShieldConfig, spec: str) -> None:
    """A union of forecasts is checked by the verified shield alone, with one margin file per
    member: refuse the settings that cannot carry several bodies, by name."""
    refused = (
        (shield_cfg.kind != "verified", "the threshold shield detects on one forecast"),
        (shield_cfg.contact == "pfl", "contact='pfl' rates the contacts of one forecast body"),
        (shield_cfg.margins == "adaptive", "margins='adaptive' scales one forecast's margins"),
        (shield_cfg.calibration is not None, "each member has its own calibration file"),
    )
    for applies, why in refused:
        if applies:
            raise ConfigError(f"shield forecaster {spec!r} (several forecasts at once) does not "
                              f"work here: {why}; use the verified shield with margins 'fixed' "
                              "or 'clearance', contact 'none' and no calibration path")


def _layer_forecaster(spec, cfg):
    """:func:`make_forecaster` of ``spec``, refused when a trained model's frames do not match
    the env's history and horizon."""
    forecaster = make_forecaster(spec, cfg.horizon)
    layout = getattr(forecaster, "layout", None)  # the frames a trained forecaster was made for
    if layout is not None and (layout.input_frames, layout.output_frames) != (cfg.history,
                                                                               cfg.horizon):
        raise ConfigError(
            f"the forecaster {spec!r} observes {layout.input_frames} frames and forecasts "
            f"{layout.output_frames}, but the env has history={cfg.history} and "
            f"horizon={cfg.horizon}; pass matching history/horizon")
    return forecaster
