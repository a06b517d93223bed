"""Are the contacts with a shielded robot the operator's turn-taking meeting a late robot?

    python scripts/contact_lateness.py CONTROLLER_SPEC [EPISODES] [--split validation]

The procedural operators pace their bay picks to the robot's *nominal* cycle
(``ProceduralConfig.robot_cycle`` and ``robot_bay_busy``, ``take_turn`` in
``hrc_env/motion/procedural/script.py``): they wait while a full-speed robot would be at the
bay. Replays the first EPISODES operators of the split (as ``chico-hrc eval curves`` does) and,
at every contact onset, compares where the robot's nominal cycle is (from the elapsed time) with
where the robot is (from ``info["cycle_progress"]``). Prints how many onsets come while the
nominal robot has left the bay but the real one is still there ("late in the bay"), and the
robot's median delay behind its nominal cycle at the onsets.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from agents.controllers import from_spec
from agents.curves import episode_steps
from agents.wrappers import split_motion
from hrc_env import ENV_ID
from hrc_env.motion.procedural.config import ProceduralConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("controller", help="controller spec, e.g. full_speed")
    parser.add_argument("episodes", type=int, nargs="?", default=10)
    parser.add_argument("--split", default="validation", choices=["validation", "test"])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = ProceduralConfig()
    period, (busy0, busy1) = cfg.robot_cycle, cfg.robot_bay_busy
    controller = from_spec(args.controller)
    kwargs = controller.env_kwargs()
    env = gym.make(ENV_ID, max_episode_steps=episode_steps(args.seconds, kwargs), **kwargs)
    dt = env.unwrapped.config.frame_dt
    onsets, late_in_bay, delays = 0, 0, []
    for k in range(args.episodes):
        obs, info = env.reset(seed=k, options={"motion": split_motion(args.split, k)})
        events, step, done = info["collisions"], 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
            step += 1
            done = terminated or truncated
            if info["collisions"] > events:
                onsets += 1
                nominal = (step * dt) % period
                actual = (float(info["cycle_progress"]) % 1.0) * period
                delays.append(step * dt - float(info["cycle_progress"]) * period)
                nominal_in_bay = busy0 <= nominal <= busy1
                actual_in_bay = busy0 <= actual <= busy1
                late_in_bay += int(actual_in_bay and not nominal_in_bay)
            events = info["collisions"]
    share = late_in_bay / onsets if onsets else float("nan")
    print(f"{args.controller}: {onsets} contact onsets in {args.episodes} episodes; "
          f"{late_in_bay} ({share:.0%}) with the robot in the bay after its nominal cycle had "
          f"left it; median delay behind the nominal cycle {np.median(delays) if delays else 0:.1f} s")


if __name__ == "__main__":
    main()
