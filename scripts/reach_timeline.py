"""What did the shield do between a bay pick's decision and the contact it ended in?

    python scripts/reach_timeline.py CONTROLLER_SPEC [EPISODES] [--split validation]
        [--picks impatient|patient]

Replays the first EPISODES procedural operators of the split (the episodes of ``chico-hrc eval
curves``) and, for every impatient bay pick (``Motion.metadata["impatient_reaches"]``; with
``--picks patient`` every pick that waited its turn, ``"turns"``), prints
the hand's lead (decision to arrival, s), whether the robot's tool was in the bay at the
decision, when the shield first backed off (s after the decision), and the first contact in the
pick's window (s after the decision, the touching limb and robot capsule), with the shield's
modes from the decision on, one letter per step (n nominal, s slow, x stop, r retreat).
"""

from __future__ import annotations

import numpy as np
from contact_causes import AFTER_ARRIVAL
from replay import replay, replay_parser

LETTER = {"nominal": "n", "slow": "s", "stop": "x", "retreat": "r"}


def main() -> None:
    parser = replay_parser(__doc__, "forecast_yield:margins=clearance,alpha=0.07")
    parser.add_argument("--picks", default="impatient", choices=["impatient", "patient"])
    args = parser.parse_args()
    key = "impatient_reaches" if args.picks == "impatient" else "turns"
    rows, open_ = [], {}
    for k, step, env, info in replay(args):
        core = env.unwrapped
        if step == 0:
            rows.extend(open_.values())  # picks still open when the last episode ended
            reaches = [list(r[:2]) + [None] for r in core.motion.metadata.get(key, ())]
            open_ = {}  # index -> record, while the pick's window is open
            events = info["collisions"]
            continue
        t = info["frame"] / core.motion.fps
        for i, (start, lead, rec) in enumerate(reaches):
            if rec is None and start <= t:
                in_bay = core.robot_in_bay(0.0, 0.0)
                reaches[i][2] = rec = {"episode": k, "lead": lead, "in_bay": in_bay,
                                       "modes": "", "retreat": None, "contact": None}
                open_[i] = rec
        for i in list(open_):
            start, lead, rec = reaches[i]
            if t > start + lead + AFTER_ARRIVAL:
                rows.append(open_.pop(i))
                continue
            mode = info.get("safety_mode", "nominal")
            rec["modes"] += LETTER.get(mode, "?")
            if mode == "retreat" and rec["retreat"] is None:
                rec["retreat"] = t - start
            if info["collisions"] > events and rec["contact"] is None:
                rec["contact"] = (t - start, info["closest_limb"], info["closest_link"])
        events = info["collisions"]
    rows.extend(open_.values())
    touched = [r for r in rows if r["contact"]]
    print(f"{args.controller}: {len(rows)} {args.picks} picks, {len(touched)} ended in contact")
    for r in rows:
        c = r["contact"]
        contact = f"{c[0]:.2f}s {c[1]}-{c[2]}" if c else "-"
        back = f"{r['retreat']:.2f}" if r["retreat"] is not None else "-"
        print(f"ep {r['episode']:3d} lead {r['lead']:.2f} in_bay {int(r['in_bay'])} "
              f"retreat {back:>5} contact {contact:28s} {r['modes']}")
    for flag in (True, False):
        sel = [r for r in rows if r["in_bay"] == flag]
        n = sum(1 for r in sel if r["contact"])
        print(f"robot in bay at decision={flag}: {len(sel)} picks, {n} contacts")
    print(f"lead s: median {np.median([r['lead'] for r in rows]) if rows else np.nan:.2f}")


if __name__ == "__main__":
    main()
