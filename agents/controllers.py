"""Controllers for CHICO-HRC-v0: one interface, one safety-vs-throughput knob each.

Every controller has ``act(obs, info) -> action`` (the env's speed command in [-1, 1]) and
``env_kwargs()``, the ``gym.make`` keyword arguments of the env it is meant to drive (its safety
layer and that layer's settings), so a runner can build the right env for it. Controllers are
frozen dataclasses whose fields are their parameters, hence picklable and rebuilt from a spec
string in worker processes::

    make_controller("forecast_yield", threshold=0.13, slowdown=0.3)
    from_spec("fixed_speed:0.5")             # positional, in the order of the fields
    from_spec("ssm:human_speed=1.0")         # or by name
    from_spec("ppo:runs/ppo_w1")             # a policy folder written by `chico-hrc train ppo`

Each class's ``SWEEP`` lists the parameter values a curve sweeps by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from hrc_env.errors import ConfigError, choices

#: Action that commands the cycle's full nominal speed (speed scale 1).
FULL_SPEED_ACTION = np.array([1.0], dtype=np.float32)


def speed_to_action(speed: float, action_mode: str = "reverse") -> np.ndarray:
    """The action for a speed command in [-1, 1] (negative: back off) under the env's
    ``action_mode``: the command itself, or ``2 speed - 1`` for ``"forward"`` (speed in [0, 1])."""
    if action_mode == "forward":
        return np.array([2.0 * speed - 1.0], dtype=np.float32)
    return np.array([speed], dtype=np.float32)


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not (np.isfinite(value) and low <= value <= high):
        raise ConfigError(f"{name} must be a number in [{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class Controller:
    """Base: a controller's fields are its parameters; subclasses set ``name`` and ``SWEEP``."""

    name: ClassVar[str] = ""
    SWEEP: ClassVar[tuple[dict[str, Any], ...]] = ({},)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        raise NotImplementedError

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` kwargs of the env this controller drives (picklable)."""
        return {"safety": "none"}

    def check_env(self, env) -> None:
        """Raise a :class:`ConfigError` if ``env`` is not one this controller can drive (the
        scripted controllers speak the default ``action_mode="reverse"``)."""
        mode = getattr(getattr(env.unwrapped, "config", None), "action_mode", "reverse")
        if mode != "reverse":
            raise ConfigError(f"controller {self.name!r} drives action_mode='reverse' envs, "
                              f"got action_mode={mode!r}")

    def params(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.init}

    @property
    def curve(self) -> str:
        """Name of the curve this controller's point belongs to (default: its name)."""
        return self.name

    @property
    def spec(self) -> str:
        """Spec string that :func:`from_spec` turns back into this controller."""
        values = ",".join(f"{k}={v}" for k, v in self.params().items())
        return self.name + (f":{values}" if values else "")


@dataclass(frozen=True)
class FullSpeed(Controller):
    """Runs the cycle at full nominal speed with no safety layer: the throughput bound."""

    name: ClassVar[str] = "full_speed"

    def act(self, obs, info):
        return FULL_SPEED_ACTION.copy()


@dataclass(frozen=True)
class FixedSpeed(Controller):
    """A constant reduced speed, no safety layer: slower means fewer and milder contacts."""

    speed: float = 0.5
    """Speed scale in [0, 1] of the nominal velocity limits."""
    name: ClassVar[str] = "fixed_speed"
    SWEEP: ClassVar = tuple({"speed": s} for s in (0.2, 0.4, 0.6, 0.8))

    def __post_init__(self) -> None:
        _check_range("fixed_speed speed", self.speed, 0.0, 1.0)

    def act(self, obs, info):
        return speed_to_action(self.speed)


@dataclass(frozen=True)
class SSM(Controller):
    """Full speed command under the env's ISO/TS 15066 speed and separation monitoring: the
    robot runs at the largest speed whose protective separation distance S_p fits."""

    margin: float = 0.0
    """Clearance (m) kept beyond S_p at the selected speed (``SSMConfig.clearance``; 0: the
    standard's S_p)."""
    human_speed: float = 2.0
    """Assumed operator approach speed, m/s (``SSMConfig.with_human_speed``: 2.0 is ISO 13855's
    2.0 / 1.6 m/s; lower values depart from the standard)."""
    name: ClassVar[str] = "ssm"
    SWEEP: ClassVar = tuple({"human_speed": h} for h in (2.0, 1.0, 0.5, 0.25))

    def __post_init__(self) -> None:
        _check_range("ssm margin", self.margin, 0.0, 5.0)
        _check_range("ssm human_speed", self.human_speed, 0.0, 5.0)

    def act(self, obs, info):
        return FULL_SPEED_ACTION.copy()

    def env_kwargs(self):
        from hrc_env.safety.ssm import SSMConfig

        return {"safety": "ssm",
                "ssm": SSMConfig.with_human_speed(self.human_speed, clearance=self.margin)}


@dataclass(frozen=True)
class PFL(Controller):
    """Full speed command under the env's ISO/TS 15066 power and force limiting: the robot's
    speed is capped so a contact with the nearest body region stays under ``fraction`` of its
    permissible energy."""

    fraction: float = 1.0
    """Share of the region's permissible energy, in (0, 1] (``PFLConfig.fraction``)."""
    name: ClassVar[str] = "pfl"
    SWEEP: ClassVar = tuple({"fraction": f} for f in (1.0, 0.03, 0.01, 0.003))

    def __post_init__(self) -> None:
        _check_range("pfl fraction", self.fraction, 1e-6, 1.0)

    def act(self, obs, info):
        return FULL_SPEED_ACTION.copy()

    def env_kwargs(self):
        from hrc_env.safety.pfl import PFLConfig

        return {"safety": "pfl", "pfl": PFLConfig(fraction=self.fraction)}


@dataclass(frozen=True)
class ForecastYield(Controller):
    """Full speed command under the forecast shield: the verified failsafe shield (default) or
    the paper's pipeline (``shield=threshold``: detector threshold, slow/stop on alarms)."""

    threshold: float = 0.13
    """Threshold shield: detector threshold (m): forecast separation below which an alarm is
    raised (paper 13 cm)."""
    slowdown: float = 0.3
    """Threshold shield: speed-scale cap in [0, 1] while slowing for a forecast collision
    (``ShieldConfig.slow_cap``; a collision closer than ``stop_ttc`` still stops)."""
    forecaster: str = "sesgcn"
    """Forecaster the env runs (a ``forecaster.registry`` name, or a checkpoint path)."""
    margin_rate: float = 0.0
    """Threshold shield: detector margin per second of look-ahead, m/s
    (``DetectorConfig.margin_rate``; 0: the paper's fixed threshold)."""
    shield: str = "verified"
    """``verified`` (minimal intervention, calibrated margins, backing off) or ``threshold``
    (the paper's fixed detector threshold; ``ShieldConfig.kind``)."""
    alpha: float = 0.07
    """Verified: miscoverage of the calibrated forecast margins (``ShieldConfig.alpha``)."""
    parked_alpha: float = 0.5
    """Verified: miscoverage of the margins on frames after a plan has come to rest, >= alpha
    (``ShieldConfig.parked_alpha``)."""
    clearance: float = 0.02
    """Verified: separation kept beyond the inflated limbs, m (``ShieldConfig.clearance``)."""
    settle_s: float = 0.4
    """Verified: seconds of rest after a go or slow plan stops that must be clear too
    (``ShieldConfig.settle_s``)."""
    margins: str = "clearance"
    """Verified: ``clearance`` (radii of the forecast clearance error), ``fixed``
    (unconditional whole-pose radii) or ``adaptive`` (locally weighted, from the observed
    motion each step; ``ShieldConfig.margins``)."""
    calibration: str = ""
    """Verified: calibration JSON of the margins ("": the forecaster's shipped file;
    ``ShieldConfig.calibration``)."""
    contact: str = "none"
    """Verified: ``none`` (contact-free) or ``pfl`` (a forecast contact under the body region's
    ISO/TS 15066 energy limit does not force a stop; ``ShieldConfig.contact``)."""
    pfl_fraction: float = 1.0
    """Verified, ``contact=pfl``: share of the permissible energy
    (``ShieldConfig.pfl_fraction``)."""
    shield_forecaster: str = ""
    """The shield's own forecaster ("": ``forecaster``; ``ShieldConfig.forecaster``; names
    joined by ``+``, e.g. ``sesgcn+const_velocity``, check all those forecasts at once). This
    controller ignores the observation, so its episodes are those of
    ``forecaster=<shield_forecaster>``; the option matters for policies that observe one
    forecaster and are shielded by another."""
    brake: str = ""
    """Limits of the robot's commanded stops, the shield's fallback brake among them:
    ``nominal`` or ``protective`` (the protective-stop limits; ``PlannerConfig.stop_limits``);
    "": the env's choice (protective under the verified shield, nominal under the threshold
    shield). The rows measured before 2026-12-24 used ``nominal``."""
    latency_s: float = 0.0
    """Sensor latency the shield compensates, s: forecast and margins read that much further
    ahead (``ShieldConfig.latency_s``; pair it with the env's ``--sensor latency_s``)."""
    lost_frames: str = "restore"
    """What the shield makes of frames the sensor lost: ``restore`` (interpolate gaps, read a
    stale history's forecast and margins ahead) or ``hold`` (forecast from the repeated frames;
    ``ShieldConfig.lost_frames``)."""
    name: ClassVar[str] = "forecast_yield"
    SWEEP: ClassVar = tuple({"alpha": a} for a in (0.3, 0.1, 0.07, 0.02)) + tuple(
        {"shield": "threshold", "threshold": t, "slowdown": 0.3} for t in (0.05, 0.13, 0.25))

    def __post_init__(self) -> None:
        from hrc_env.config import check_forecaster_name
        from hrc_env.safety.shield import SHIELD_KINDS

        if self.shield not in SHIELD_KINDS:
            raise ConfigError(f"forecast_yield shield must be one of {choices(SHIELD_KINDS)}, "
                              f"got {self.shield!r}")
        from hrc_env.safety.shield import MARGIN_KINDS

        if self.margins not in MARGIN_KINDS:
            raise ConfigError(f"forecast_yield margins must be one of {choices(MARGIN_KINDS)}, "
                              f"got {self.margins!r}")
        from hrc_env.safety.shield import LOST_FRAMES

        if self.lost_frames not in LOST_FRAMES:
            raise ConfigError(f"forecast_yield lost_frames must be one of "
                              f"{choices(LOST_FRAMES)}, got {self.lost_frames!r}")
        _check_range("forecast_yield alpha", self.alpha, 1e-6, 1.0 - 1e-6)
        _check_range("forecast_yield parked_alpha", self.parked_alpha, self.alpha, 1.0 - 1e-6)
        _check_range("forecast_yield clearance", self.clearance, 0.0, 1.0)
        _check_range("forecast_yield settle_s", self.settle_s, 0.0, 10.0)
        _check_range("forecast_yield threshold", self.threshold, 1e-3, 5.0)
        _check_range("forecast_yield slowdown", self.slowdown, 0.0, 1.0)
        _check_range("forecast_yield margin_rate", self.margin_rate, 0.0, 1.0)
        _check_range("forecast_yield pfl_fraction", self.pfl_fraction, 1e-6, 1.0)
        _check_range("forecast_yield latency_s", self.latency_s, 0.0, 1.0)
        from hrc_env.safety.shield import CONTACT_MODES

        if self.contact not in CONTACT_MODES:
            raise ConfigError(f"forecast_yield contact must be one of {choices(CONTACT_MODES)}, "
                              f"got {self.contact!r}")
        if self.contact != "none" and self.shield != "verified":
            raise ConfigError("forecast_yield contact=pfl needs the verified shield "
                              f"(shield=verified), got shield={self.shield!r}")
        from hrc_env.planner import STOP_LIMITS

        if self.brake and self.brake not in STOP_LIMITS:
            raise ConfigError(f"forecast_yield brake must be one of {choices(STOP_LIMITS)}, "
                              f"got {self.brake!r}")
        check_forecaster_name(self.forecaster)
        if self.shield_forecaster:
            from hrc_env.safety.layer import union_members

            for member in union_members(self.shield_forecaster):
                check_forecaster_name(member)

    @property
    def curve(self) -> str:
        """The curve of this point: ``forecast_yield``, or ``forecast_yield+pfl`` for the
        shield that allows contacts under the PFL limits."""
        return self.name + ("+pfl" if self.contact == "pfl" else "")

    def act(self, obs, info):
        return FULL_SPEED_ACTION.copy()

    def env_kwargs(self):
        from hrc_env.safety.detector import DetectorConfig
        from hrc_env.safety.shield import ShieldConfig

        from hrc_env.planner import PlannerConfig

        kwargs = {"planner": PlannerConfig(stop_limits=self.brake)} if self.brake else {}
        return {**kwargs, "safety": "forecast", "forecaster": self.forecaster,
                "detector": DetectorConfig(threshold=self.threshold, margin_rate=self.margin_rate),
                "shield": ShieldConfig(kind=self.shield, alpha=self.alpha,
                                       parked_alpha=self.parked_alpha, clearance=self.clearance,
                                       settle_s=self.settle_s, slow_cap=self.slowdown,
                                       margins=self.margins, calibration=self.calibration or None,
                                       contact=self.contact, pfl_fraction=self.pfl_fraction,
                                       forecaster=self.shield_forecaster or None,
                                       latency_s=self.latency_s,
                                       lost_frames=self.lost_frames)}


@dataclass(frozen=True)
class PPOController(Controller):
    """A trained PPO policy (folder from ``chico-hrc train ppo``), loaded on first use."""

    path: str = ""
    """Policy folder holding model.zip, spaces.npz, vecnormalize.npz and policy.json."""
    name: ClassVar[str] = "ppo"
    _policy: list = field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.path:
            raise ConfigError("the ppo controller needs a policy folder: 'ppo:DIR'")

    @property
    def policy(self):
        if not self._policy:
            from agents.policy import load_policy

            self._policy.append(load_policy(self.path))
        return self._policy[0]

    def act(self, obs, info):
        return self.policy.act(obs, info)

    def env_kwargs(self):
        return self.policy.env_kwargs()

    def check_env(self, env) -> None:
        self.policy.check_env(env)


#: Controller name -> class.
CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (FullSpeed, FixedSpeed, SSM, PFL, ForecastYield, PPOController)
}
#: The controllers whose parameter sweep needs no trained model.
SCRIPTED = ("full_speed", "fixed_speed", "ssm", "pfl", "forecast_yield")


def controller_class(name: str) -> type[Controller]:
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; valid: {choices(CONTROLLERS)}")
    return CONTROLLERS[name]


def _param_fields(cls: type[Controller]):
    return [f for f in fields(cls) if f.init]


def make_controller(name: str, **params: Any) -> Controller:
    """Build a controller by name; unknown names or parameters are a :class:`ConfigError`."""
    cls = controller_class(name)
    valid = {f.name: f for f in _param_fields(cls)}
    unknown = set(params) - set(valid)
    if unknown:
        raise ConfigError(f"controller {name!r} has no parameter(s) {choices(unknown)}; valid: "
                          f"{choices(valid) if valid else 'none'}")
    typed = {k: _coerce(name, valid[k], v) for k, v in params.items()}
    return cls(**typed)


def _coerce(controller: str, f, value: Any) -> Any:
    kind = type(f.default)
    if kind is str or isinstance(value, kind):
        return value if kind is not float else float(value)
    try:
        return kind(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"controller {controller!r} parameter {f.name!r} must be a "
                          f"{kind.__name__}, got {value!r}") from exc


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split ``"name:v1,v2"`` or ``"name:key=v,key=v"`` into the name and its parameters.

    ``ppo:DIR`` takes everything after the colon as the folder, so paths may hold commas.
    """
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"a controller spec must be a non-empty string, got {spec!r}")
    name, _, rest = spec.partition(":")
    cls = controller_class(name)
    if not rest:
        return name, {}
    if cls is PPOController:
        return name, {"path": rest[5:] if rest.startswith("path=") else rest}
    names = [f.name for f in _param_fields(cls)]
    params: dict[str, str] = {}
    for i, item in enumerate(rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            if i >= len(names):
                raise ConfigError(f"too many values in controller spec {spec!r}; {name!r} takes "
                                  f"{choices(names) if names else 'none'}")
            key, value = names[i], item
        params[key.strip()] = value.strip()
    return name, params


def from_spec(spec: str) -> Controller:
    """Controller from a spec string (see the module docstring)."""
    name, params = parse_spec(spec)
    return make_controller(name, **params)


def sweep(name: str) -> list[Controller]:
    """The default parameter sweep of controller ``name`` (one controller per point)."""
    cls = controller_class(name)
    if cls is PPOController:
        raise ConfigError("the ppo controller has no default sweep: give policy folders")
    return [make_controller(name, **point) for point in cls.SWEEP]
