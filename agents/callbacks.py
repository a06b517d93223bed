"""SB3 callbacks for CHICO-HRC-v0 training: episode safety metrics, speed, update threads,
PPO-Lagrangian.

Metrics go through SB3's logger under namespaced keys (``safety/...``, ``time/...``), so they
land in TensorBoard and the run's ``progress.csv`` like SB3's own.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from agents.lagrange import LagrangeConfig, LagrangeState, adam_step, save_lagrange_state
from agents.metrics import episode_metrics


class UpdateThreads(BaseCallback):
    """Torch threads ``update`` during each PPO update and ``collect`` during rollout
    collection: while the policy is trained the envs wait, so their cores are free for the
    update's matrix products (``TrainConfig.update_threads``)."""

    def __init__(self, collect: int, update: int) -> None:
        super().__init__()
        self.collect, self.update = collect, update

    def _on_rollout_start(self) -> None:
        torch.set_num_threads(self.collect)

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.update)

    def _on_training_end(self) -> None:
        torch.set_num_threads(self.collect)

    def _on_step(self) -> bool:
        return True


class EpisodeMetricsCallback(BaseCallback):
    """Logs the Monitor's per-episode safety keys and the env-step rate of rollout collection.

    ``time/collect_steps_per_s`` counts env steps per second of rollout collection only (the
    env, forecaster and policy forward passes), while SB3's ``time/fps`` includes the updates.
    """

    def __init__(self, keys: tuple[str, ...], frame_dt: float) -> None:
        super().__init__()
        self.keys = keys
        self.frame_dt = frame_dt
        self.collect_seconds = 0.0
        self.collect_steps = 0
        self._t0 = 0.0
        self._n0 = 0

    def _on_rollout_start(self) -> None:
        self._t0, self._n0 = time.perf_counter(), self.num_timesteps

    def _on_rollout_end(self) -> None:
        dt = time.perf_counter() - self._t0
        self.collect_seconds += dt
        self.collect_steps += self.num_timesteps - self._n0
        if dt > 0:
            self.logger.record("time/collect_steps_per_s", (self.num_timesteps - self._n0) / dt)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            episode = info.get("episode")
            if episode is None:
                continue
            for key in self.keys:
                if key in episode:
                    self.logger.record_mean(f"safety/{key}", float(episode[key]))
            duration = episode["l"] * self.frame_dt
            if duration <= 0:
                continue
            metrics = episode_metrics(episode, duration)
            if "cycles_completed" in episode:
                self.logger.record_mean("safety/cycles_per_min", metrics["throughput_cpm"])
            for key in ("collisions", "moving_collisions"):
                if key in episode:
                    self.logger.record_mean(f"safety/{key}_per_hour", metrics[f"{key}_per_hour"])
        return True


class LagrangianCallback(BaseCallback):
    """Adapts the cost weight of every training env from the episode costs (PPO-Lagrangian).

    After each rollout the mean cost of the episodes that ended in it drives one step of
    :func:`agents.lagrange.adam_step`; the multiplier becomes the weight of
    :class:`agents.wrappers.CostPenalty` in every env (``env_method("set_cost_weight")``).
    Unlike OmniSafe, which mixes separate reward and cost advantages, the penalty is folded into
    the reward, so plain SB3 PPO optimises ``r - lambda * c``.
    """

    def __init__(self, config: LagrangeConfig, state_path: Path | None = None,
                 state: LagrangeState | None = None) -> None:
        super().__init__()
        self.config = config
        self.state = state or LagrangeState(multiplier=config.init)
        self.state_path = state_path
        self._costs: list[float] = []

    def _on_training_start(self) -> None:
        self.training_env.env_method("set_cost_weight", self.state.multiplier)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if "episode" in info and "episode_cost" in info["episode"]:
                self._costs.append(float(info["episode"]["episode_cost"]))
        return True

    def _on_rollout_end(self) -> None:
        if self._costs:
            self.update(float(np.mean(self._costs)))
            self._costs.clear()
            self.training_env.env_method("set_cost_weight", self.state.multiplier)
        self.logger.record("safety/lagrange_multiplier", self.state.multiplier)

    def update(self, mean_episode_cost: float) -> float:
        """One multiplier step given the mean episode cost; returns the new value."""
        adam_step(self.state, self.config, mean_episode_cost)
        if self.state_path is not None:
            save_lagrange_state(self.state_path, self.state)
        return self.state.multiplier
