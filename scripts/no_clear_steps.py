"""How often the verified shield finds no clear plan, against how often the robot is struck while
moving: the figures of "A cost on steps with no clear plan" in docs/results/ppo.md.

    python scripts/no_clear_steps.py [EPISODES] [--split validation] [--brake nominal]

Plays EPISODES procedural operators of the split (reset seed i for operator i, 60 s) at a
full-speed request inside the constant-velocity shield with clearance margins at alpha 0.05 (the
shield of agents/hyperparams/ppo.yml, with its nominal brake unless ``--brake protective``),
and counts the steps with ``info["cost_no_clear"]``, the
episodes with any, and the moving collisions.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import hrc_env
from agents.wrappers import ProceduralSplit
from hrc_env.planner import STOP_LIMITS, PlannerConfig
from hrc_env.safety.shield import ShieldConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes", type=int, nargs="?", default=8)
    parser.add_argument("--split", default="validation")
    parser.add_argument("--brake", choices=STOP_LIMITS, default="nominal")
    args = parser.parse_args()
    torch.set_num_threads(1)
    shield = ShieldConfig(forecaster="const_velocity", margins="clearance", alpha=0.05)
    env = ProceduralSplit(gym.make(hrc_env.ENV_ID, safety="forecast", shield=shield,
                                   planner=PlannerConfig(stop_limits=args.brake),
                                   max_episode_steps=1500, disable_env_checker=True),
                          split=args.split)
    steps = no_clear = episodes_with = moving = 0
    for i in range(args.episodes):
        env.reset(seed=i)
        done, mine = False, 0
        while not done:
            _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
            done = terminated or truncated
            steps += 1
            mine += int(info["cost_no_clear"])
        no_clear += mine
        episodes_with += mine > 0
        moving += info["moving_collisions"]
    print(f"{args.episodes} {args.split} episodes, {args.brake} brake, {steps} steps: {no_clear} steps with no clear "
          f"plan (in {episodes_with} episodes), {moving} moving collisions")


if __name__ == "__main__":
    main()
