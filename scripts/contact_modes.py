"""What was the shield doing when the operator touched the robot? Prints the figures of the
"contacts with the parked arm" section of docs/results/clearance.md.

    python scripts/contact_modes.py CONTROLLER_SPEC [EPISODES] [--split validation] [--moving]

Replays the first EPISODES procedural operators of the split (the episodes of ``chico-hrc eval
curves``: operator i reset with seed i, 60 s) under the controller and, at every contact onset
(a new collision event), counts the shield's ``safety_mode``, the modes of the five steps
before it, and the touching limb and robot capsule. With ``--moving``, only the moving
collisions (``info["moving_collisions"]``), with the robot's fastest joint and the closing
speed at each, and how many steps before it the shield had found no clear candidate
(``safety_clearance_m`` < 0).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from replay import replay, replay_parser


def main() -> None:
    parser = replay_parser(__doc__, "forecast_yield:margins=fixed,alpha=0.1")
    parser.add_argument("--moving", action="store_true",
                        help="only the collisions with a moving robot part, in detail")
    args = parser.parse_args()
    counter = "moving_collisions" if args.moving else "collisions"
    modes, before, pairs = Counter(), Counter(), Counter()
    for k, step, env, info in replay(args):
        if step == 0:  # a new episode
            recent = [info.get("safety_mode", "")]
            unclear = 0  # consecutive steps whose chosen plan was not clear
            events = info[counter]
            continue
        if info[counter] > events:
            modes[info["safety_mode"]] += 1
            before[tuple(recent[-5:])] += 1
            pairs[(info["closest_limb"], info["closest_link"])] += 1
            if args.moving:
                qd = float(np.max(np.abs(env.unwrapped.scene.robot_qd)))
                print(f"operator {k}, step {step}: fastest joint {qd:.3f} rad/s, "
                      f"{info['contact_region']} closing at {info['contact_speed_mps']:.2f} "
                      f"m/s, no clear plan for {unclear} steps before")
        events = info[counter]
        recent.append(info["safety_mode"])
        unclear = unclear + 1 if info.get("safety_clearance_m", 1.0) < 0.0 else 0
    print(f"{sum(modes.values())} {'moving collisions' if args.moving else 'contact onsets'} "
          f"in {args.episodes} episodes")
    print("shield mode at the onset:", dict(modes))
    print("modes of the 5 steps before (most common):", before.most_common(6))
    print("touching limb and robot capsule (most common):", pairs.most_common(8))


if __name__ == "__main__":
    main()
