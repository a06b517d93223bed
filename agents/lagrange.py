"""PPO-Lagrangian multiplier: settings, state and its Adam update (no SB3 needed).

The multiplier lambda weighs the safety cost in the reward. After each rollout, with ``J_c`` the
mean cost of the episodes that ended in it, one Adam step on the loss ``-lambda (J_c - limit)``
raises lambda while the cost is over the limit and lowers it (never below 0) under it, as
OmniSafe's PPOLag does; the defaults are OmniSafe's.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from hrc_env.errors import ConfigError

_ADAM_BETAS = (0.9, 0.999)  # torch.optim.Adam defaults, as OmniSafe's lambda optimiser uses
_ADAM_EPS = 1e-8


@dataclass(frozen=True)
class LagrangeConfig:
    """PPO-Lagrangian multiplier settings (defaults: OmniSafe's PPOLag)."""

    cost_limit: float = 25.0
    """Target episode cost: the multiplier grows while the mean episode cost exceeds it."""
    init: float = 0.001
    """Initial multiplier (the cost weight of the first rollout)."""
    lr: float = 0.035
    """Adam learning rate of the multiplier."""
    upper_bound: float = math.inf
    """Cap on the multiplier."""

    def __post_init__(self) -> None:
        for name in ("cost_limit", "init", "lr"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"Lagrangian {name} must be a finite number >= 0, got {value!r}")
        if not self.upper_bound >= self.init:
            raise ConfigError(f"Lagrangian upper_bound ({self.upper_bound}) must be >= init "
                              f"({self.init})")


@dataclass
class LagrangeState:
    """The multiplier and its Adam moments (saved beside a run for ``--resume``)."""

    multiplier: float
    m: float = 0.0
    v: float = 0.0
    t: int = 0


def adam_step(state: LagrangeState, config: LagrangeConfig, mean_episode_cost: float) -> float:
    """Update ``state`` in place by one Adam step; returns the new multiplier."""
    if not math.isfinite(mean_episode_cost):
        raise ConfigError(f"mean episode cost must be finite, got {mean_episode_cost!r}")
    b1, b2 = _ADAM_BETAS
    grad = -(mean_episode_cost - config.cost_limit)  # d/d lambda of -lambda (J_c - limit)
    state.t += 1
    state.m = b1 * state.m + (1 - b1) * grad
    state.v = b2 * state.v + (1 - b2) * grad * grad
    m_hat, v_hat = state.m / (1 - b1**state.t), state.v / (1 - b2**state.t)
    step = config.lr * m_hat / (math.sqrt(v_hat) + _ADAM_EPS)
    state.multiplier = float(min(max(state.multiplier - step, 0.0), config.upper_bound))
    return state.multiplier


def save_lagrange_state(path: Path, state: LagrangeState) -> None:
    path.write_text(json.dumps(asdict(state)) + "\n")


def load_lagrange_state(path: Path) -> LagrangeState | None:
    """The multiplier state saved beside a run, or None if there is none."""
    if not path.is_file():
        return None
    try:
        return LagrangeState(**json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError) as exc:
        raise ConfigError(f"{path}: malformed Lagrange multiplier state ({exc})") from exc
