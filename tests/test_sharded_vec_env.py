"""ShardedVecEnv: BatchedVecEnvs in worker processes give the episodes of one BatchedVecEnv."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest

import hrc_env
from agents.vec_env import BatchedVecEnv, ShardedVecEnv
from agents.wrappers import CostPenalty
from hrc_env.errors import ConfigError

N = 3


def _env(i: int):
    env = gym.make(hrc_env.ENV_ID, safety="forecast", forecaster="const_velocity",
                   max_episode_steps=15, disable_env_checker=True)
    return CostPenalty(env, cost_weight=0.5)


def _fns():
    return [functools.partial(_env, i) for i in range(N)]


def test_same_episodes_as_one_batched_vec_env():
    ref, sharded = BatchedVecEnv(_fns()), ShardedVecEnv(_fns(), workers=2)
    try:
        assert sharded.num_envs == N and sharded.observation_space == ref.observation_space
        ref.seed(7)
        sharded.seed(7)
        assert np.array_equal(ref.reset(), sharded.reset())
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(35):  # across autoresets (15-step episodes)
            actions = rng.uniform(-0.3, 1.0, (N, 1)).astype(np.float32)
            a, b = ref.step(actions), sharded.step(actions)
            for x, y in zip(a[:3], b[:3]):
                assert np.array_equal(x, y)
            for ia, ib in zip(a[3], b[3]):
                assert ia.keys() == ib.keys()
                assert ia["safety_mode"] == ib["safety_mode"] and ia["cost"] == ib["cost"]
                if "terminal_observation" in ia:
                    assert np.array_equal(ia["terminal_observation"], ib["terminal_observation"])
            ends += int(a[2].sum())
        assert ends >= N
        # methods and attributes reach the right envs, in the order asked
        assert sharded.env_method("set_cost_weight", 2.0, indices=[2, 0]) == [None, None]
        assert sharded.get_attr("cost_weight") == [2.0, 0.5, 2.0]
        sharded.set_attr("cost_weight", 1.5, indices=1)
        assert sharded.get_attr("cost_weight", indices=[1]) == [1.5]
        assert sharded.env_is_wrapped(CostPenalty) == [True] * N
    finally:
        ref.close()
        sharded.close()


def test_bad_arguments_and_a_failing_call_are_reported():
    with pytest.raises(ConfigError, match="workers"):
        ShardedVecEnv(_fns(), workers=0)
    venv = ShardedVecEnv(_fns()[:2], workers=5)  # capped at one env per worker
    try:
        assert len(venv._slices) == 2
        with pytest.raises(RuntimeError, match="worker 1 .*no_such_method"):
            venv.env_method("no_such_method", indices=[1])
        venv.reset()  # the worker survives a failed call
    finally:
        venv.close()
