"""Which joints were hidden when a moving collision began, under the default shield with the
operator's joints hidden 30 % of the time (the episodes of ``run.sh``'s ``occl30_final_val``).

For every onset of a moving collision: the touching limb, whether one of its two end joints
was hidden in the newest observed frame, and for how many frames. Prints one line per onset,
then the counts.

usage: python docs/results/sensor/lost/occlusion_causes.py [--split validation] [--episodes 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.curves import CurveConfig, _env_for, tasks
from hrc_env.skeleton import LIMB_JOINTS, LIMB_NAMES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="validation")
    ap.add_argument("--episodes", type=int, default=40)
    args = ap.parse_args()
    cfg = CurveConfig(out="/tmp/unused", split=args.split, episodes=args.episodes,
                      controllers=("forecast_yield:alpha=0.07",), sensor=(("occlusion", 0.3),),
                      progress=False)
    hidden_limb = onsets = 0
    for task in tasks(cfg):
        controller, env = _env_for(task.point, task.seconds, task.turn_taking, task.sensor)
        obs, info = env.reset(seed=task.seed, options={"motion": task.motion})
        core, done, before = env.unwrapped, False, info["moving_collisions"]
        while not done:
            flags = core.sensor.delivered(core.config.history)  # what the decision saw
            obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
            done = terminated or truncated
            if info["moving_collisions"] > before:
                before = info["moving_collisions"]
                limb = info["closest_limb"]
                joints = LIMB_JOINTS[LIMB_NAMES.index(limb)]
                age = [int(np.argmax(flags[::-1, j])) if not flags[-1, j] else 0 for j in joints]
                onsets += 1
                hidden_limb += max(age) > 0
                print(f"{task.motion:28s} frame {info['frame']:5d}  {limb:16s} hidden for {age} "
                      f"frames; {int((~flags[-1]).sum())} of 15 joints hidden now")
    print(f"{onsets} moving-collision onsets; the touching limb had a hidden end joint in "
          f"{hidden_limb}")


if __name__ == "__main__":
    main()
