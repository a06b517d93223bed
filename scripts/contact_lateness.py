"""Are the contacts with a shielded robot the operator's turn-taking meeting a late robot?

    python scripts/contact_lateness.py CONTROLLER_SPEC [EPISODES] [--split validation]
        [--turn-taking scripted]

Procedural clips pace their bay picks to the robot's *nominal* cycle
(``ProceduralConfig.robot_cycle`` and ``robot_bay_busy``, ``take_turn`` in
``hrc_env/motion/procedural/script.py``): they wait while a full-speed robot would be at the
bay. Scripted operators stop there; reactive ones (the default, :mod:`hrc_env.operator`) also
wait for the real robot. Replays the first EPISODES operators of the split (as ``chico-hrc eval curves`` does) and,
at every contact onset, compares where the robot's nominal cycle is (from the elapsed time) with
where the robot is (from ``info["cycle_progress"]``). Prints how many onsets come while the
nominal robot has left the bay but the real one is still there ("late in the bay"), and the
robot's median delay behind its nominal cycle at the onsets.
"""

from __future__ import annotations

import numpy as np
from replay import replay, replay_parser

from hrc_env.motion.procedural.config import ProceduralConfig


def main() -> None:
    args = replay_parser(__doc__, "full_speed").parse_args()
    cfg = ProceduralConfig()
    period, (busy0, busy1) = cfg.robot_cycle, cfg.robot_bay_busy
    onsets, late_in_bay, delays = 0, 0, []
    for _, step, env, info in replay(args):
        if step > 0 and info["collisions"] > events:
            onsets += 1
            elapsed = step * env.unwrapped.config.frame_dt
            progress = float(info["cycle_progress"])
            nominal = elapsed % period
            actual = (progress % 1.0) * period
            delays.append(elapsed - progress * period)
            late_in_bay += int(busy0 <= actual <= busy1 and not busy0 <= nominal <= busy1)
        events = info["collisions"]
    share = late_in_bay / onsets if onsets else float("nan")
    delay = np.median(delays) if delays else 0.0
    print(f"{args.controller}: {onsets} contact onsets in {args.episodes} episodes; "
          f"{late_in_bay} ({share:.0%}) with the robot in the bay after its nominal cycle had "
          f"left it; median delay behind the nominal cycle {delay:.1f} s")


if __name__ == "__main__":
    main()
