"""The env's safety layer for each ``safety=`` mode, behind one small interface.

Each layer has ``reset()``; ``speed_cap(env, requested) -> float``, called once per step before
the robot moves with the agent's requested speed (the env executes ``min(requested, cap)``);
``info() -> dict``; and the last forecast and detection (None when not forecasting). ``env`` is
read through its named queries only: ``operator_past()``, ``operator_future()``,
``operator_now()``, ``plan_preview()``, ``robot_state()``, ``robot_dynamics()``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError
from hrc_env.safety.detector import DetectorConfig, ForecastCollisionDetector
from hrc_env.safety.pfl import PFLConfig, pfl_speed_cap
from hrc_env.safety.shield import ForecastShield, Shield, ShieldConfig
from hrc_env.safety.ssm import SSMConfig, SSMMonitor


class NoSafety:
    """``safety="none"``: the agent's speed command is executed as is."""

    last_forecast = None
    last_detection = None

    def reset(self) -> None:
        pass

    def speed_cap(self, env, requested: float) -> float:
        return 1.0

    def info(self) -> dict[str, Any]:
        return {"safety_mode": "nominal", "safety_interventions": 0, "forecast_alarm": False,
                "time_to_collision_s": math.inf}


def full_speed_velocities(env, lookahead: float, frame_dt: float):
    """The robot's joints now and its joint velocities at speed scale 1 over the next
    ``lookahead`` s (at least one frame): finite differences of ``env.plan_preview(1.0)``."""
    q, _ = env.robot_state()
    frames = max(1, int(round(lookahead / frame_dt)))
    plan = np.concatenate((q[None], env.plan_preview(1.0)[:frames]))
    return q, np.diff(plan, axis=0) / frame_dt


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

    def __init__(self, monitor: SSMMonitor, shield: Shield, frame_dt: float) -> None:
        self.monitor, self.shield, self.dt = monitor, shield, frame_dt
        self.hold = CapHold(shield.config.hold_time, frame_dt)
        self.last_verdict = None

    def reset(self) -> None:
        self.shield.reset()
        self.hold.reset()
        self.last_verdict = None

    def speed_cap(self, env, requested: float) -> float:
        if self.monitor.config.speed_selection:
            q, qd = full_speed_velocities(env, self.lookahead, self.dt)
            self.last_verdict = self.monitor.select_speed(env.operator_now(), q, qd)
            return self.hold.update(self.last_verdict.scale)
        q, qd = env.robot_state()
        self.last_verdict = self.monitor.assess(env.operator_now(), q, qd)
        return self.shield.from_ssm(self.last_verdict, self.dt).speed_cap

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
    hold time before the cap rises again."""

    def __init__(self, config: PFLConfig, robot, frame_dt: float, hold_time: float,
                 workcell) -> None:
        self.config, self.robot, self.dt, self.workcell = config, robot, frame_dt, workcell
        self.hold = CapHold(hold_time, frame_dt)
        self.last_cap = None

    def reset(self) -> None:
        self.hold.reset()
        self.last_cap = None

    def speed_cap(self, env, requested: float) -> float:
        q, qd = full_speed_velocities(env, self.config.lookahead, self.dt)
        self.last_cap = pfl_speed_cap(q, qd, env.operator_now(), self.robot,
                                      env.robot_dynamics(), self.config, self.workcell)
        return self.hold.update(self.last_cap.cap)

    def info(self) -> dict[str, Any]:
        info = super().info()
        info.update(safety_mode=self.hold.mode, safety_interventions=self.hold.interventions)
        if self.last_cap is not None:
            info.update(pfl_speed_cap=self.last_cap.cap, pfl_region=self.last_cap.region)
        return info


class OracleForecaster:
    """The true future as a "forecast": the upper bound of what forecasting can do.

    The layer hands it the true future before each step (:meth:`set_future`); before that it
    repeats the last observed frame (as zero velocity would).
    """

    def __init__(self) -> None:
        self._future: np.ndarray | None = None
        self.horizon = 25

    def set_future(self, future: np.ndarray) -> None:
        self._future = np.asarray(future, dtype=np.float64)

    def predict(self, past: np.ndarray) -> np.ndarray:
        past = np.asarray(past, dtype=np.float64)
        if self._future is None:
            return np.repeat(past[:, -1:], self.horizon, axis=1)
        return np.broadcast_to(self._future, (past.shape[0],) + self._future.shape).copy()


class ForecastSafety(NoSafety):
    """``safety="forecast"``: forecast -> detector against the robot's plan -> shield."""

    def __init__(self, forecaster, detector: ForecastCollisionDetector, shield: Shield,
                 frame_dt: float) -> None:
        self.oracle = forecaster if isinstance(forecaster, OracleForecaster) else None
        self.pipeline = ForecastShield(forecaster, detector, shield)
        self.dt = frame_dt

    def reset(self) -> None:
        self.pipeline.reset()

    @property
    def last_forecast(self):
        return self.pipeline.last_forecast

    @property
    def last_detection(self):
        return self.pipeline.last_detection

    def speed_cap(self, env, requested: float) -> float:
        # The plan checked is the one the agent asks for (not the shield's current slowdown or
        # stop), so a stopped robot resumes exactly when its requested motion is clear.
        if self.oracle is not None:
            self.oracle.set_future(env.operator_future())
        plan = env.plan_preview(requested)
        command = self.pipeline.step(env.operator_past(), plan_q=plan, dt=self.dt)
        return command.speed_cap

    def info(self) -> dict[str, Any]:
        det = self.pipeline.last_detection
        shield = self.pipeline.shield
        return {
            "safety_mode": shield.mode,
            "safety_interventions": shield.stats.interventions,
            "forecast_alarm": bool(det is not None and det.alarm),
            "time_to_collision_s": float(det.time_to_collision) if det is not None else math.inf,
            "forecast_min_separation_m": float(det.min_separation) if det is not None else math.inf,
        }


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


def make_safety_layer(cfg, robot):
    """Build the layer for an :class:`~hrc_env.config.EnvConfig`."""
    shield = Shield(cfg.shield if cfg.shield is not None else ShieldConfig(step_time=cfg.frame_dt))
    if cfg.safety == "none":
        return NoSafety()
    if cfg.safety == "ssm":
        monitor = SSMMonitor(cfg.ssm if cfg.ssm is not None else SSMConfig(), robot=robot,
                             planner_config=cfg.planner)
        return SSMSafety(monitor, shield, cfg.frame_dt)
    if cfg.safety == "pfl":
        return PFLSafety(cfg.pfl if cfg.pfl is not None else PFLConfig(), robot, cfg.frame_dt,
                         shield.config.hold_time, cfg.workcell)
    det_cfg = cfg.detector if cfg.detector is not None else DetectorConfig(
        horizon=cfg.horizon, dt=cfg.frame_dt)
    # The "chico" geometry preset (8 cm capsules, the paper's model) builds its own robot.
    detector = ForecastCollisionDetector(
        det_cfg, robot=robot if det_cfg.geometry == "robot" else None, workcell=cfg.workcell)
    return ForecastSafety(make_forecaster(cfg.forecaster, cfg.horizon), detector, shield,
                          cfg.frame_dt)
