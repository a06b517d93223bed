"""Env steps/s of N CHICO-HRC envs in one ``BatchedVecEnv`` under fresh random speed commands in
[-1, 1] every step (the regime of PPO's first rollouts: the shield intervenes often).

    python scripts/bench_batched_random.py [--num-envs 8] [--steps 200]
"""

from __future__ import annotations

import argparse
import functools
import time

import gymnasium as gym
import numpy as np

import hrc_env
from agents.vec_env import BatchedVecEnv


def _env(i: int):
    return gym.make(hrc_env.ENV_ID, safety="forecast", disable_env_checker=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    n = args.num_envs
    venv = BatchedVecEnv([functools.partial(_env, i) for i in range(n)])
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):  # warm-up: kernel compilation, ONNX allocations
        venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
    start = time.perf_counter()
    for _ in range(args.steps):
        venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
    print(f"{n * args.steps / (time.perf_counter() - start):.0f} env steps/s")
    venv.close()


if __name__ == "__main__":
    main()
