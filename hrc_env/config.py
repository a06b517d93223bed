"""Typed configuration of the CHICO-HRC-v0 environment.

``gym.make("CHICO-HRC-v0", **kwargs)`` maps keyword arguments onto :class:`EnvConfig` fields
(see :meth:`EnvConfig.from_kwargs`); the nested configs of the scene, planner, task and safety
layer are passed as their own dataclasses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError, choices
from hrc_env.motion import Motion
from hrc_env.workcell import Workcell

SAFETY_MODES = ("none", "ssm", "forecast")
FORECASTERS = ("sesgcn", "sts", "zero_velocity", "const_velocity", "oracle")


def is_checkpoint_path(name: str) -> bool:
    """Whether a ``forecaster=`` string names a checkpoint file (``*.pt``, from ``chico-hrc
    forecaster train``) rather than one of FORECASTERS."""
    return name.endswith(".pt")


def check_forecaster_name(name: str) -> None:
    """A forecaster string is one of FORECASTERS or a checkpoint path; raise ConfigError
    otherwise."""
    if name not in FORECASTERS and not is_checkpoint_path(name):
        raise ConfigError(f"unknown forecaster {name!r}; valid: {choices(FORECASTERS)} or a "
                          "checkpoint path ending in .pt")


#: The embedded default operator: all seven CHICO actions, procedurally generated, one drawn
#: per reset with a fresh seed from the env's RNG.
DEFAULT_MOTIONS: tuple[str, ...] = (
    "procedural:hammer", "procedural:lift", "procedural:place-hp", "procedural:place-lp",
    "procedural:polish", "procedural:span_heavy", "procedural:span_light",
)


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


@dataclass
class EnvConfig:
    """Everything that defines an episode of CHICO-HRC-v0. Units: metres, seconds."""

    motion: Any = DEFAULT_MOTIONS
    """Operator motion: a spec string, a :class:`Motion`, or a sequence of them (one is drawn
    per reset with the env's seed). ``"procedural:ACTION"`` without a seed gets a fresh seed
    from the env's RNG at every reset."""
    safety: str = "none"
    """Safety layer: ``"none"``, ``"ssm"`` (ISO/TS 15066 separation monitoring) or
    ``"forecast"`` (forecast collision detector; adds the forecast to the observation)."""
    forecaster: Any = "sesgcn"
    """Forecaster for ``safety="forecast"``: one of FORECASTERS, a checkpoint path (``*.pt``) or
    an object with ``predict``."""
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
    reward: RewardConfig = field(default_factory=RewardConfig)
    scene: Any = None
    """:class:`hrc_env.scene.SceneConfig` or None for its defaults."""
    task: Any = None
    """:class:`hrc_env.task.TaskConfig` or None for its defaults."""
    planner: Any = None
    """:class:`hrc_env.planner.PlannerConfig` or None for its defaults."""
    detector: Any = None
    """:class:`hrc_env.safety.detector.DetectorConfig` or None for its defaults."""
    shield: Any = None
    """:class:`hrc_env.safety.shield.ShieldConfig` or None for its defaults."""
    ssm: Any = None
    """:class:`hrc_env.safety.ssm.SSMConfig` or None for its defaults."""

    def __post_init__(self) -> None:
        if self.safety not in SAFETY_MODES:
            raise ConfigError(
                f"unknown safety mode {self.safety!r}; valid: {choices(SAFETY_MODES)}"
            )
        if isinstance(self.forecaster, str):
            check_forecaster_name(self.forecaster)
        if not isinstance(self.forecaster, str) and not hasattr(self.forecaster, "predict"):
            raise ConfigError("forecaster must be a name or an object with a predict(past) method")
        if not (np.isfinite(self.frame_dt) and self.frame_dt > 0):
            raise ConfigError(f"frame_dt must be a positive number, got {self.frame_dt!r}")
        self._resolve_time()
        if not (np.isfinite(self.protective_stop_s) and self.protective_stop_s >= 0):
            raise ConfigError(f"protective_stop_s must be >= 0, got {self.protective_stop_s!r}")
        if self.history < 2 or self.horizon < 1:
            raise ConfigError("history must be >= 2 and horizon >= 1 frames")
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
