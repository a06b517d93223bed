"""Env steps per second of the 8 training envs alone (the shipped PPO config, full-speed
actions, no policy), stepped by one ``BatchedVecEnv`` or by a 2-worker ``ShardedVecEnv``.

    python docs/results/vector_env/step_training_envs.py batched|sharded

20 warm-up steps, then 300 timed steps of all 8 envs; prints one line.
"""

import functools
import sys
import time

import numpy as np

from agents.ppo import TrainConfig, _env_setup, load_hyperparams, make_env
from agents.vec_env import BatchedVecEnv, ShardedVecEnv


def main(kind: str, steps: int = 300) -> None:
    env_kwargs, wrappers = _env_setup(TrainConfig(out="runs/probe"), load_hyperparams())
    thunks = [functools.partial(make_env, env_kwargs, wrappers, None) for _ in range(8)]
    venv = BatchedVecEnv(thunks) if kind == "batched" else ShardedVecEnv(thunks, workers=2)
    venv.reset()
    action = np.ones((8, 1), np.float32)
    for _ in range(20):
        venv.step(action)
    t = time.perf_counter()
    for _ in range(steps):
        venv.step(action)
    print(kind, f"env steps/s {8 * steps / (time.perf_counter() - t):.0f}")
    venv.close()


if __name__ == "__main__":
    main(sys.argv[1])
