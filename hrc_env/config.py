"""Typed configuration of the CHICO-HRC-v0 environment.

``gym.make("CHICO-HRC-v0", **kwargs)`` maps keyword arguments onto :class:`EnvConfig` fields
(see :meth:`EnvConfig.from_kwargs`); the nested configs of the scene, planner, task and safety
layer are passed as their own dataclasses or as dicts of their fields. Every field is checked at
construction (:func:`check_fields`): a wrong type, a non-finite float or an unknown key is a
:class:`~hrc_env.errors.ConfigError` naming the field and the value, never a ``TypeError`` at
the first step.
"""

from __future__ import annotations

import importlib
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from forecaster import ForecasterError, registry
from forecaster.registry import is_checkpoint_path  # noqa: F401 - re-exported for callers
from hrc_env.errors import ConfigError, choices
from hrc_env.motion import Motion
from hrc_env.workcell import Workcell

SAFETY_MODES = ("none", "ssm", "pfl", "forecast")
#: ``EnvConfig.action_mode`` values: the speed command spans reverse to full speed, or (the
#: mapping before backing off existed) stop to full speed.
ACTION_MODES = ("reverse", "forward")
#: The ``forecaster=`` names (``forecaster.registry.NAMES``).
FORECASTERS = registry.NAMES


def check_forecaster_name(name: str) -> None:
    """A forecaster string is one of FORECASTERS or a checkpoint path; raise ConfigError
    otherwise."""
    try:
        registry.check(name)
    except ForecasterError as exc:
        raise ConfigError(str(exc)) from None


#: The embedded default operator: all seven CHICO actions, procedurally generated, one drawn
#: per reset with a fresh seed from the env's RNG.
DEFAULT_MOTIONS: tuple[str, ...] = (
    "procedural:hammer", "procedural:lift", "procedural:place-hp", "procedural:place-lp",
    "procedural:polish", "procedural:span_heavy", "procedural:span_light",
)


# ---------------------------------------------------------------------- field checks
def _is_real(value: Any) -> bool:
    """A real number that is not a bool (``True`` is an int in Python, never a weight here)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _check_value(kind: str, value: Any, where: str) -> None:
    """Check ``value`` against an annotation string of a config field (``float``, ``int``,
    ``bool``, ``str``, ``X | None``, ``tuple[float, ...]``, ``tuple[float, float]``, ...);
    annotations outside that grammar are not checked."""
    kind = kind.replace(" ", "")
    if kind.endswith("|None"):
        if value is None:
            return
        kind = kind[: -len("|None")]
    if kind == "float":
        if not _is_real(value) or not np.isfinite(float(value)):
            raise ConfigError(f"{where} must be a finite real number, got {value!r}")
    elif kind == "int":
        if not _is_int(value):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
    elif kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"{where} must be True or False, got {value!r}")
    elif kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
    elif (match := re.fullmatch(r"tuple\[(.*)\]", kind)) is not None:
        items = _split_top(match.group(1))
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
            raise ConfigError(f"{where} must be a sequence, got {value!r}")
        if len(items) == 2 and items[1] == "...":
            items = [items[0]] * len(value)
        elif len(value) != len(items):
            raise ConfigError(f"{where} must have {len(items)} entries, got {value!r}")
        for k, (item, entry) in enumerate(zip(items, value, strict=True)):
            _check_value(item, entry, f"{where}[{k}]")


def _split_top(args: str) -> list[str]:
    """Split ``"a,tuple[b,c],..."`` at the commas outside brackets."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(args):
        depth += {"[": 1, "]": -1}.get(ch, 0)
        if ch == "," and depth == 0:
            parts.append(args[start:i])
            start = i + 1
    parts.append(args[start:])
    return parts


def check_fields(config: Any) -> None:
    """Raise :class:`ConfigError` naming the field and value when a dataclass field of
    ``config`` does not match its annotation: floats must be finite real numbers (ints are
    fine, bools and strings are not), ints integers (numpy ints too; ``10.5`` and ``True`` are
    not), bools bools, strings strings, tuples of those element by element."""
    owner = type(config).__name__
    for f in fields(config):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        _check_value(kind, getattr(config, f.name), f"{owner}.{f.name}")


def _tuples(value: Any) -> Any:
    """Lists (as JSON gives them) -> tuples, recursively, for the tuple fields of a frozen
    config."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def field_words(items, option: str) -> dict | None:
    """``FIELD=VALUE`` words of a command-line option -> a dict (values that parse as numbers
    become floats); None for no words. A word without ``=`` is a ConfigError naming
    ``option``."""
    if not items:
        return None
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{option} wants FIELD=VALUE, got {item!r}")
        try:
            out[key] = float(value)
        except ValueError:
            out[key] = value
    return out


def as_config(cls: type, value: Any, where: str) -> Any:
    """``value`` as a ``cls`` dataclass: an instance is kept, a dict builds one (unknown keys
    are a clear error), anything else is refused. The fields are then checked
    (:func:`check_fields`)."""
    if isinstance(value, Mapping):
        names = {f.name for f in fields(cls)}
        unknown = set(value) - names
        if unknown:
            raise ConfigError(f"{where}: unknown {cls.__name__} field(s) "
                              f"{choices(map(str, unknown))}; valid: {choices(names)}")
        kinds = {f.name: str(f.type) for f in fields(cls)}
        kwargs = {k: _tuples(v) if kinds[k].startswith("tuple") else v for k, v in value.items()}
        for k, v in kwargs.items():  # before the class's own checks, which assume the types
            _check_value(kinds[k], v, f"{where}.{k}")
        try:
            value = cls(**kwargs)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"{where}: {cls.__name__}({value!r}) failed: {exc}") from None
    if not isinstance(value, cls):
        raise ConfigError(f"{where} must be a {cls.__name__} or a dict of its fields, got "
                          f"{type(value).__name__} {value!r}")
    check_fields(value)
    return value


#: The nested configs of :class:`EnvConfig`: field -> (module, class), imported only when set.
NESTED_CONFIGS: dict[str, tuple[str, str]] = {
    "scene": ("hrc_env.scene", "SceneConfig"),
    "task": ("hrc_env.task", "TaskConfig"),
    "planner": ("hrc_env.planner", "PlannerConfig"),
    "detector": ("hrc_env.safety.detector", "DetectorConfig"),
    "shield": ("hrc_env.safety.shield", "ShieldConfig"),
    "ssm": ("hrc_env.safety.ssm", "SSMConfig"),
    "pfl": ("hrc_env.safety.pfl", "PFLConfig"),
    "contact": ("hrc_env.contact", "ContactConfig"),
    "operator": ("hrc_env.operator", "OperatorConfig"),
    "sensor": ("hrc_env.sensor", "SensorConfig"),
}


def nested_config_class(name: str) -> type:
    """The dataclass of :class:`EnvConfig` field ``name`` (a key of :data:`NESTED_CONFIGS`)."""
    module, cls_name = NESTED_CONFIGS[name]
    return getattr(importlib.import_module(module), cls_name)


@dataclass
class RewardConfig:
    """Reward and cost terms. The reward is ``progress - time_penalty - cost_weight * cost``."""

    reward_per_cycle: float = 1.0
    """Reward for one completed pick-and-place cycle, paid out as the cycle's phase advances."""
    time_penalty: float = 0.001
    """Subtracted every step, so idling is never free."""
    cost_weight: float = 0.0
    """Weight of ``info["cost"]`` in the reward: the knob that trades safety for throughput.
    0 keeps the reward pure task progress (safe-RL convention: cost kept apart in info)."""
    near_contact_distance: float = 0.10
    """Separation (m) below which a step counts as a near contact."""
    near_contact_cost: float = 0.1
    """Cost of a near-contact step; a contact step costs 1."""
    cost_moving_only: bool = False
    """Charge contact and near-contact steps only while the robot moves (ISO/TS 15066 permits
    contact with a stopped robot; the operator walking into the parked arm is then free, which
    keeps a learner's cost to what its speed choices can change). ``cost_contact`` and
    ``cost_near`` in ``info`` stay the raw indicators."""
    no_clear_plan_cost: float = 0.0
    """Cost of a step on which the verified shield found no clear plan (``info
    ["safety_clearance_m"] < 0``: even braking now meets the inflated forecast). It is a warning
    that a strike may come too late to brake for, and far more frequent than a moving collision
    (37 such steps in 8 validation episodes at full speed, against one moving collision in 40
    episodes; docs/results/ppo.md), so a learner might be taught to slow before it. 0: off.
    In ``info["cost_no_clear"]`` as the raw indicator; other safety layers never set it."""

    def __post_init__(self) -> None:
        check_fields(self)  # finite real weights: a NaN would make every reward NaN
        for name in ("near_contact_distance", "near_contact_cost", "no_clear_plan_cost"):
            if getattr(self, name) < 0:
                raise ConfigError(f"RewardConfig.{name} must be >= 0, got {getattr(self, name)!r}")


@dataclass
class EnvConfig:
    """Everything that defines an episode of CHICO-HRC-v0. Units: metres, seconds."""

    motion: Any = DEFAULT_MOTIONS
    """Operator motion: a spec string, a :class:`Motion`, or a sequence of them (one is drawn
    per reset with the env's seed). ``"procedural:ACTION"`` without a seed gets a fresh seed
    from the env's RNG at every reset."""
    safety: str = "none"
    """Safety layer: ``"none"``, ``"ssm"`` (ISO/TS 15066 separation monitoring), ``"pfl"``
    (ISO/TS 15066 power and force limiting) or ``"forecast"`` (forecast collision detector;
    adds the forecast to the observation)."""
    forecaster: Any = "sesgcn"
    """Forecaster for ``safety="forecast"``: one of FORECASTERS, a checkpoint path (``*.pt``) or
    an object with ``predict``."""
    action_mode: str = "reverse"
    """How the action ``a`` in [-1, 1] maps to the speed command. ``"reverse"``: the command
    is ``a`` itself: 1 full speed, 0 a jerk-limited stop, ``a < 0`` backs the robot off along
    its own executed path at ``|a|`` of the nominal speed (yielding). ``"forward"``: speed
    scale ``(a + 1) / 2`` in [0, 1], no backing off (the mapping of policies trained before
    the reverse command; their folders load with it)."""
    frame_dt: float = 0.04
    """One env step = one operator frame at CHICO's 25 fps. The one source of the step time:
    forecast frames, the detector, the shield and the planner's preview all use it."""
    substeps: int | None = None
    """Physics substeps per env step; None: ``frame_dt`` over the scene's timestep (0.04 s /
    2 ms = 20, i.e. 500 Hz). When given, the physics timestep and the planner's control period
    become ``frame_dt / substeps`` (a scene or planner config that says otherwise is an
    error), so the robot always runs on operator time."""
    history: int = 10
    """Observed operator frames in the observation (0.4 s)."""
    horizon: int = 25
    """Forecast frames (1 s)."""
    protective_stop_s: float = 1.0
    """After a contact the robot halts this long before resuming (CHICO: 1 s)."""
    workcell: Workcell = field(default_factory=Workcell)
    """The cell's geometry (a :class:`Workcell` or a dict of its fields)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward and cost terms (a :class:`RewardConfig` or a dict of its fields)."""
    scene: Any = None
    """:class:`hrc_env.scene.SceneConfig` (or a dict of its fields), None for its defaults.
    The same holds for the nested configs below."""
    task: Any = None
    """:class:`hrc_env.task.TaskConfig` or None for its defaults."""
    planner: Any = None
    """:class:`hrc_env.planner.PlannerConfig` or None for its defaults. Its ``stop_limits``,
    when None, is resolved here: ``"protective"`` under the verified forecast shield, else
    ``"nominal"``."""
    detector: Any = None
    """:class:`hrc_env.safety.detector.DetectorConfig` or None for its defaults."""
    shield: Any = None
    """:class:`hrc_env.safety.shield.ShieldConfig` or None for its defaults."""
    ssm: Any = None
    """:class:`hrc_env.safety.ssm.SSMConfig` or None for its defaults."""
    pfl: Any = None
    """:class:`hrc_env.safety.pfl.PFLConfig` or None for its defaults."""
    contact: Any = None
    """:class:`hrc_env.contact.ContactConfig` (how contact onsets are judged) or None."""
    operator: Any = None
    """:class:`hrc_env.operator.OperatorConfig` (how the operator's clip plays: reactive or
    scripted turn-taking) or None for its defaults."""
    sensor: Any = None
    """:class:`hrc_env.sensor.SensorConfig` (latency, noise, lost frames and joint offsets of
    what the robot sees of the operator) or None for an exact sensor."""

    def __post_init__(self) -> None:
        """Check every field's type, finiteness and range; dicts for ``workcell``, ``reward``
        and the nested configs are turned into their dataclasses."""
        check_fields(self)
        for name in ("substeps", "history", "horizon"):  # numpy ints -> int
            if getattr(self, name) is not None:
                setattr(self, name, int(getattr(self, name)))
        for name in ("frame_dt", "protective_stop_s"):
            setattr(self, name, float(getattr(self, name)))
        self.workcell = as_config(Workcell, self.workcell, "EnvConfig.workcell")
        self.reward = as_config(RewardConfig, self.reward, "EnvConfig.reward")
        for name in NESTED_CONFIGS:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, as_config(nested_config_class(name), value,
                                              f"EnvConfig.{name}"))
        if self.safety not in SAFETY_MODES:
            raise ConfigError(
                f"unknown safety mode {self.safety!r}; valid: {choices(SAFETY_MODES)}"
            )
        if self.action_mode not in ACTION_MODES:
            raise ConfigError(f"unknown action_mode {self.action_mode!r}; valid: "
                              f"{choices(ACTION_MODES)}")
        if isinstance(self.forecaster, str):
            check_forecaster_name(self.forecaster)
        if not isinstance(self.forecaster, str) and not hasattr(self.forecaster, "predict"):
            raise ConfigError("forecaster must be a name or an object with a predict(past) method")
        if self.frame_dt <= 0:
            raise ConfigError(f"frame_dt must be a positive number, got {self.frame_dt!r}")
        self._resolve_time()
        self._resolve_brake()
        if self.protective_stop_s < 0:
            raise ConfigError(f"protective_stop_s must be >= 0, got {self.protective_stop_s!r}")
        if self.history < 2 or self.horizon < 1:
            raise ConfigError(f"history must be >= 2 and horizon >= 1 frames, got history="
                              f"{self.history}, horizon={self.horizon}")
        self.motion = _as_motion_list(self.motion)

    def _resolve_time(self) -> None:
        """Tie physics timestep, planner period and substeps to ``frame_dt`` (see substeps)."""
        from dataclasses import replace

        from hrc_env.planner import PlannerConfig
        from hrc_env.scene import SceneConfig

        if self.substeps is None:
            timestep = (self.scene or SceneConfig()).timestep
            ratio = self.frame_dt / timestep
            if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
                raise ConfigError(f"frame_dt ({self.frame_dt} s) must be a whole number of "
                                  f"physics timesteps ({timestep} s)")
            self.substeps = int(round(ratio))
        if isinstance(self.substeps, bool) or not (
                isinstance(self.substeps, (int, np.integer)) and self.substeps >= 1):
            raise ConfigError(f"substeps must be a positive integer, got {self.substeps!r}")
        self.substeps = int(self.substeps)
        physics_dt = self.frame_dt / self.substeps
        if physics_dt > 0.002 + 1e-12:
            raise ConfigError(f"physics must run at >= 500 Hz: frame_dt / substeps = "
                              f"{physics_dt:.4f} s; raise substeps")
        for name, cls, attr in (("scene", SceneConfig, "timestep"),
                                ("planner", PlannerConfig, "control_period")):
            given = getattr(self, name)
            if given is None:
                setattr(self, name, replace(cls(), **{attr: physics_dt}))
            elif abs(getattr(given, attr) - physics_dt) > 1e-12:
                raise ConfigError(
                    f"{cls.__name__}.{attr} = {getattr(given, attr)} s does not match frame_dt / "
                    f"substeps = {self.frame_dt} / {self.substeps} = {physics_dt} s: the robot "
                    "would not run on operator time")

    def _resolve_brake(self) -> None:
        """The planner's commanded-stop limits when left to the env (``stop_limits=None``): the
        verified forecast shield brakes at the protective-stop limits (``docs/results/
        brake.md``), everything else at the nominal ones."""
        from dataclasses import replace

        if self.planner.stop_limits is not None:
            return
        verified = self.safety == "forecast" and (self.shield is None
                                                  or self.shield.kind == "verified")
        self.planner = replace(self.planner, stop_limits="protective" if verified else "nominal")

    @property
    def min_motion_frames(self) -> int:
        """Frames (at the env's rate) a motion needs: the history and one step; the env refuses
        shorter motions and ``chico-hrc data inspect`` flags them."""
        return self.history + 1

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> "EnvConfig":
        """Build from ``gym.make`` keyword arguments; unknown names are a clear error."""
        names = {f.name for f in fields(cls)}
        unknown = set(kwargs) - names
        if unknown:
            raise ConfigError(
                f"unknown CHICO-HRC-v0 argument(s) {choices(unknown)}; valid: {choices(names)}"
            )
        return cls(**kwargs)


def _as_motion_list(motion: Any) -> tuple:
    if isinstance(motion, (str, Motion)):
        return (motion,)
    if isinstance(motion, Sequence) and len(motion) > 0:
        for m in motion:
            if not isinstance(m, (str, Motion)):
                raise ConfigError(
                    f"motion entries must be spec strings or Motion, got {type(m).__name__}"
                )
        return tuple(motion)
    raise ConfigError(f"motion must be a spec string, a Motion or a non-empty list, got {motion!r}")
