"""Throughput on the recorded clips that full speed never touches (issue 10's last target):
completed cycles and cycle progress per controller, each as a ratio to full speed's.

    python scripts/untouched_clips.py runs/rec/episodes.csv

Reads an ``episodes.csv`` of ``chico-hrc eval curves --episodes 0 --motion CLIPS...`` that has
a ``full_speed`` point. A clip is untouched when full speed has no collision on it. The clips
last 10-25 s, about a cycle each, so completed cycles move in steps of a whole cycle; cycle
progress (``progress_cycles``: completed cycles plus the unfinished one's fraction) does not.
Prints a Markdown table; the moving-collision and contact columns count every clip.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict

from agents.controllers import parse_spec


def label(point: str) -> str:
    """A short name for a controller spec: forecaster, margins and alpha of a shield."""
    name, fields = parse_spec(point)
    if not fields:
        return name
    return f"{fields.get('forecaster')}, {fields.get('margins')}, alpha {fields.get('alpha')}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes", help="episodes.csv with a full_speed point")
    args = parser.parse_args()
    with open(args.episodes, newline="") as fh:
        rows = list(csv.DictReader(fh))
    full = {r["motion"]: r for r in rows if r["point"] == "full_speed"}
    if not full:
        raise SystemExit(f"{args.episodes} has no full_speed episodes")
    untouched = {m for m, r in full.items() if int(r["collisions"]) == 0}
    seconds = sum(float(full[m]["duration_s"]) for m in untouched)
    print(f"{len(full)} clips; full speed touches no operator in {len(untouched)} "
          f"({seconds:.0f} s)\n")
    base_cycles = sum(int(full[m]["cycles"]) for m in untouched)
    base_progress = sum(float(full[m]["progress_cycles"]) for m in untouched)
    by_point = defaultdict(list)
    for row in rows:
        by_point[row["point"]].append(row)
    print("| controller | cycles, untouched clips (x full) | cycle progress, untouched clips "
          "(x full) | moving collisions, all clips | contacts, all clips |")
    print("|---|---|---|---|---|")
    for point, members in by_point.items():
        mine = [r for r in members if r["motion"] in untouched]
        cycles = sum(int(r["cycles"]) for r in mine)
        progress = sum(float(r["progress_cycles"]) for r in mine)
        moving = sum(int(r["moving_collisions"]) for r in members)
        contacts = sum(int(r["collisions"]) for r in members)
        print(f"| {label(point)} | {cycles} ({cycles / base_cycles:.2f}) | {progress:.1f} "
              f"({progress / base_progress:.3f}) | {moving} | {contacts} |")


if __name__ == "__main__":
    main()
