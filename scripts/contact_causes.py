"""Which operator behaviour does each contact come from?

    python scripts/contact_causes.py CONTROLLER_SPEC [EPISODES] [--split validation]
        [--turn-taking reactive]

Replays the first EPISODES procedural operators of the split (the episodes of ``chico-hrc eval
curves``) and sorts every contact onset (a new collision event) by its first matching cause:

- ``base``: the touched robot capsule is the fixed base;
- ``impatient reach``: within an impatient bay pick (``Motion.metadata["impatient_reaches"]``:
  the pick does not wait for the robot), from its decision to 2 s after the hand's arrival;
- ``patient reach``: the same window after a recorded turn (a pick that waited its turn);
- ``other``: the rest (actions without bay picks, delivery moves, waits).

Prints the counts per cause and per action.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from replay import replay, replay_parser

#: Seconds after the hand's arrival (decision + lead) that still count as the same reach:
#: grasp dwell, lift and the first part of the carry.
AFTER_ARRIVAL = 2.0


def _within(windows, t: float) -> bool:
    """Whether clip time ``t`` lies in any ``[start, start + lead + AFTER_ARRIVAL]``."""
    return any(start <= t <= start + lead + AFTER_ARRIVAL for start, lead, *_ in windows)


def main() -> None:
    args = replay_parser(__doc__, "forecast_yield:margins=clearance,alpha=0.07").parse_args()
    causes, by_action = Counter(), Counter()
    for _, step, env, info in replay(args):
        if step == 0:
            events = 0
        elif info["collisions"] > events:
            core = env.unwrapped
            meta, t = core.motion.metadata, info["frame"] / core.motion.fps
            if info["closest_link"] == "base":
                cause = "base"
            elif _within(meta.get("impatient_reaches", ()), t):
                cause = "impatient reach"
            elif _within(meta.get("turns", ()), t):
                cause = "patient reach"
            else:
                cause = "other"
            causes[cause] += 1
            by_action[core.motion.action, cause] += 1
        events = info["collisions"]
    total = sum(causes.values())
    print(f"{args.controller} ({args.turn_taking} operators): {total} contact onsets in "
          f"{args.episodes} episodes")
    for cause in ("base", "impatient reach", "patient reach", "other"):
        share = causes[cause] / total if total else np.nan
        print(f"  {cause}: {causes[cause]} ({share:.0%})")
    print("  by action:", dict(sorted(by_action.items())))


if __name__ == "__main__":
    main()
