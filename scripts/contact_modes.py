"""What was the shield doing when the operator touched the robot? Prints the figures of the
"contacts with the parked arm" section of docs/results/clearance.md.

    python scripts/contact_modes.py CONTROLLER_SPEC [EPISODES] [--split validation]

Replays the first EPISODES procedural operators of the split (the episodes of ``chico-hrc eval
curves``: operator i reset with seed i, 60 s) under the controller and, at every contact onset
(a new collision event), counts the shield's ``safety_mode``, the modes of the five steps
before it, and the touching limb and robot capsule.
"""

from __future__ import annotations

import argparse
from collections import Counter

import gymnasium as gym
import torch

from agents.controllers import from_spec
from agents.curves import episode_steps
from agents.wrappers import split_motion
from hrc_env import ENV_ID


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("controller", help="controller spec, e.g. forecast_yield:alpha=0.1")
    parser.add_argument("episodes", type=int, nargs="?", default=10)
    parser.add_argument("--split", default="validation", choices=["validation", "test"])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    controller = from_spec(args.controller)
    kwargs = controller.env_kwargs()
    env = gym.make(ENV_ID, max_episode_steps=episode_steps(args.seconds, kwargs), **kwargs)
    modes, before, pairs = Counter(), Counter(), Counter()
    for k in range(args.episodes):
        obs, info = env.reset(seed=k, options={"motion": split_motion(args.split, k)})
        recent = [info.get("safety_mode", "")]
        events = info["collisions"]
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
            done = terminated or truncated
            if info["collisions"] > events:
                modes[info["safety_mode"]] += 1
                before[tuple(recent[-5:])] += 1
                pairs[(info["closest_limb"], info["closest_link"])] += 1
            events = info["collisions"]
            recent.append(info["safety_mode"])
    print(f"{sum(modes.values())} contact onsets in {args.episodes} episodes")
    print("shield mode at the onset:", dict(modes))
    print("modes of the 5 steps before (most common):", before.most_common(6))
    print("touching limb and robot capsule (most common):", pairs.most_common(8))


if __name__ == "__main__":
    main()
