"""A Stable-Baselines3 ``VecEnv`` that steps CHICO-HRC envs in one batch (:mod:`hrc_env.vector`).

:class:`BatchedVecEnv` is SB3's ``DummyVecEnv`` (same reset, seeding, autoreset with
``terminal_observation``, ``get_attr``/``env_method``), whose ``step_wait`` first runs
:func:`hrc_env.vector.step_batch` on all its envs: one batched shield check, separation and
forecast call for all of them. Each env's wrapper chain (Monitor, the cost wrapper, the
procedural split, the time limit) then steps as usual and receives its core's result, so
training logs, costs and episodes are those of N single envs.
"""

from __future__ import annotations

from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from hrc_env.vector import check_num_envs, step_batch


class BatchedVecEnv(DummyVecEnv):
    """``DummyVecEnv`` of CHICO-HRC envs built from one config, stepped as one batch.

    Args:
        env_fns: callables each returning a wrapped ``CHICO-HRC-v0`` env (all with the same
            env keywords; the wrappers must not change actions).
    """

    def __init__(self, env_fns) -> None:
        check_num_envs(len(env_fns))
        super().__init__(env_fns)

    def step_wait(self) -> VecEnvStepReturn:
        step_batch(self.envs, [self.actions[i] for i in range(self.num_envs)])
        return super().step_wait()


__all__ = ["BatchedVecEnv"]
