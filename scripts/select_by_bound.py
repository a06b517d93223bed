"""Choose a controller point by a confidence bound on its moving collisions.

Reads one or more ``episodes.csv`` files of ``chico-hrc eval curves`` (the same episodes for
every point), and prints per point: episodes, cycles, moving collisions, the one-sided upper
confidence bound of the moving-collision count (Poisson), whether that bound is at most
``--ratio`` times the baseline point's count on the same episodes, and all contacts (collision
events, the stopped robot included) as a share of the baseline's. The chosen point is the one
with the most cycles among those that qualify (``docs/results/selection.md``).

    python scripts/select_by_bound.py runs/sel/val120/episodes.csv
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict

from scipy.stats import chi2


def poisson_upper(k: int, confidence: float = 0.95) -> float:
    """The one-sided upper confidence bound of a Poisson mean after ``k`` events (exact:
    chi2.ppf(confidence, 2 k + 2) / 2)."""
    return float(chi2.ppf(confidence, 2 * k + 2) / 2.0)


def _seed_range(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    """``"FIRST:LAST"`` -> (FIRST, LAST); every seed when empty."""
    if not text:
        return -1, 1 << 62
    first, sep, last = text.partition(":")
    if not (sep and first.isdigit() and last.isdigit() and int(first) <= int(last)):
        parser.error(f"--seeds must be FIRST:LAST with 0 <= FIRST <= LAST, got {text!r}")
    return int(first), int(last)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    parser.add_argument("episodes", nargs="+", help="episodes.csv files")
    parser.add_argument("--baseline", default="full_speed", help="point of the baseline")
    parser.add_argument("--ratio", type=float, default=0.02,
                        help="allowed moving collisions as a share of the baseline's")
    parser.add_argument("--confidence", type=float, default=0.95)
    parser.add_argument("--seeds", default="", help="FIRST:LAST (inclusive) seed range only")
    args = parser.parse_args()
    if not 0.0 < args.ratio <= 1.0:
        parser.error(f"--ratio must be in (0, 1], got {args.ratio}")
    if not 0.0 < args.confidence < 1.0:
        parser.error(f"--confidence must be in (0, 1), got {args.confidence}")
    lo, hi = _seed_range(parser, args.seeds)
    # An episode is its operator (motion spec) and reset seed: files of several splits may
    # share seeds but never an operator.
    rows: dict[str, dict[tuple[int, str], dict]] = defaultdict(dict)
    for path in args.episodes:
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                if lo <= int(r["seed"]) <= hi:
                    rows[r["point"]][int(r["seed"]), r["motion"]] = r
    if args.baseline not in rows:
        raise SystemExit(f"no episodes of the baseline point {args.baseline!r}")
    seeds = set(rows[args.baseline])
    base = sum(int(r["moving_collisions"]) for r in rows[args.baseline].values())
    base_contacts = sum(int(r["collisions"]) for r in rows[args.baseline].values())
    allowed = args.ratio * base
    print(f"{len(seeds)} episodes; {args.baseline}: {base} moving collisions, allowance "
          f"{args.ratio} x = {allowed:.2f}")
    print("| point | episodes | cycles | progress | moving collisions | upper bound | qualifies "
          "| contacts (x baseline) |")
    print("|---|---|---|---|---|---|---|---|")
    best = None
    for point, by_seed in rows.items():
        if set(by_seed) != seeds:
            print(f"| {point} | {len(by_seed)} (not the baseline's episodes: skipped) |")
            continue
        cycles = sum(int(r["cycles"]) for r in by_seed.values())
        progress = sum(float(r["progress_cycles"]) for r in by_seed.values())
        k = sum(int(r["moving_collisions"]) for r in by_seed.values())
        ub = poisson_upper(k, args.confidence)
        ok = point != args.baseline and ub <= allowed
        contacts = sum(int(r["collisions"]) for r in by_seed.values())
        share = contacts / base_contacts if base_contacts else float("nan")
        print(f"| {point} | {len(by_seed)} | {cycles} | {progress:.1f} | {k} | {ub:.2f} | "
              f"{'yes' if ok else 'no'} | {contacts} ({share:.2f}) |")
        if ok and (best is None or cycles > best[1]):
            best = (point, cycles)
    print("chosen:", best[0] if best else "none qualifies")


if __name__ == "__main__":
    main()
