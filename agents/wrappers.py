"""Gymnasium wrappers the agents add around CHICO-HRC-v0: cost shaping and episode safety totals.

:class:`CostPenalty` subtracts ``cost_weight * info["cost"]`` from the reward. On an env made with
``RewardConfig(cost_weight=0)`` this gives exactly the reward of ``RewardConfig(cost_weight=w)``
(tested), but the weight can change during training (the PPO-Lagrangian multiplier, through
``VecEnv.env_method("set_cost_weight", w)``) and can be set from an rl-baselines3-zoo YAML file,
which cannot build the env's dataclass configs. It also keeps running episode totals in ``info``
so that SB3's ``Monitor(info_keywords=...)`` can log them at the episode's end.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from agents.metrics import EpisodeTotals
from hrc_env.errors import ConfigError, choices

#: Per-episode totals this wrapper adds to every step's ``info`` (for ``Monitor(info_keywords)``),
#: next to the env's own cumulative keys.
EPISODE_KEYS = ("episode_cost", "episode_min_separation_m")
#: Info keys logged per episode by training (Monitor CSV and TensorBoard).
MONITOR_KEYWORDS = EPISODE_KEYS + (
    "collisions", "moving_collisions", "cycles_completed", "time_stopped_s", "safety_interventions",
)


class CostPenalty(gym.Wrapper):
    """Reward minus ``cost_weight * info["cost"]``; adds the episode's cost and min separation."""

    def __init__(self, env: gym.Env, cost_weight: float = 0.0) -> None:
        super().__init__(env)
        self.set_cost_weight(cost_weight)
        self._totals = EpisodeTotals()

    def set_cost_weight(self, cost_weight: float) -> None:
        """Change the weight from the next step on (must be finite and >= 0)."""
        w = float(cost_weight)
        if not (math.isfinite(w) and w >= 0.0):
            raise ConfigError(f"cost_weight must be a finite number >= 0, got {cost_weight!r}")
        self.cost_weight = w

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._totals.reset(info)
        return obs, self._add_totals(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._totals.add(info)
        reward = float(reward) - self.cost_weight * float(info["cost"])
        return obs, reward, terminated, truncated, self._add_totals(info)

    def _add_totals(self, info: dict) -> dict:
        info = dict(info)
        info["episode_cost"] = self._totals.cost
        info["episode_min_separation_m"] = self._totals.min_separation_m
        info["cost_weight"] = self.cost_weight
        return info


#: Procedural operator seeds by split, ``[low, high)``: training, validation during training
#: (EvalCallback) and the held-out test episodes of the curves never share an operator.
SEED_SPLITS: dict[str, tuple[int, int]] = {
    "train": (0, 1_000_000_000),
    "validation": (1_000_000_000, 1_500_000_000),
    "test": (1_500_000_000, 2**31 - 1),
}


def procedural_actions() -> tuple[str, ...]:
    """The CHICO actions of the env's default procedural operators."""
    from hrc_env.config import DEFAULT_MOTIONS

    return tuple(m.split(":", 1)[1] for m in DEFAULT_MOTIONS)


def split_motion(split: str, index: int, actions: tuple[str, ...] | None = None) -> str:
    """The ``index``-th procedural operator spec of ``split`` (deterministic)."""
    low, high = _split_range(split)
    actions = actions or procedural_actions()
    rng = np.random.default_rng([index, low])
    return f"procedural:{actions[int(rng.integers(len(actions)))]}:{int(rng.integers(low, high))}"


def _split_range(split: str) -> tuple[int, int]:
    if split not in SEED_SPLITS:
        raise ConfigError(f"unknown seed split {split!r}; valid: {choices(SEED_SPLITS)}")
    return SEED_SPLITS[split]


class ProceduralSplit(gym.Wrapper):
    """Draws each episode's procedural operator (action and seed) from one seed split.

    The env would draw the generator seed from its own RNG, which overlaps between training and
    evaluation; this wrapper picks ``procedural:ACTION:SEED`` with SEED inside the split's range
    and passes it as the reset's ``motion`` option. Seeded by the reset seed, like the env.
    """

    def __init__(self, env: gym.Env, split: str = "train", actions=None) -> None:
        super().__init__(env)
        self.split_range = _split_range(split)
        self.actions = tuple(actions) if actions else procedural_actions()
        if not self.actions:
            raise ConfigError("ProceduralSplit needs at least one action")
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([seed, self.split_range[0]])
        options = dict(options or {})
        if options.get("motion") is None:
            action = self.actions[int(self._rng.integers(len(self.actions)))]
            options["motion"] = f"procedural:{action}:{int(self._rng.integers(*self.split_range))}"
        return self.env.reset(seed=seed, options=options)
