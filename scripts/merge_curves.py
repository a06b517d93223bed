"""Put the points of several ``curves.csv`` files (the same episodes, run at different times)
on one plot: writes OUT/curves.csv with the Pareto front recomputed over all of them, and
OUT/curves_<y>.png for every safety axis they share.

    python scripts/merge_curves.py OUT A/curves.csv B/curves.csv ... \
        [--label "SUBSTRING=curve name" ...] [--drop SUBSTRING ...]

``--label`` renames the curve of every point whose spec contains SUBSTRING (which may hold
"="; NAME may not) in the files after the first (the first file keeps its curve names); points
of the later files that match no label keep theirs; ``--drop`` leaves out their points whose
spec contains SUBSTRING. Columns are those of the first file.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from agents.curves import CURVES_FILE, Y_METRICS, _pareto_key, plot_curves
from agents.stats import pareto_front


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("curves", nargs="+", help="curves.csv files; the first sets the columns")
    parser.add_argument("--label", action="append", default=[], metavar="SUBSTRING=NAME")
    parser.add_argument("--drop", action="append", default=[], metavar="SUBSTRING")
    args = parser.parse_args()
    labels = [item.rsplit("=", 1) for item in args.label]  # the spec part may hold "="
    if any(len(pair) != 2 for pair in labels):
        raise SystemExit("--label takes SUBSTRING=NAME")
    rows, names = [], None
    for i, path in enumerate(args.curves):
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            names = names or reader.fieldnames
            for row in reader:
                if i and (row["point"] == "full_speed"  # the first file's stands for all
                          or any(sub in row["point"] for sub in args.drop)):
                    continue
                if i:
                    row["curve"] = next((name for sub, name in labels if sub in row["point"]),
                                        row["curve"])
                rows.append({k: row.get(k, "") for k in names})
    for y in Y_METRICS:
        if y in names:
            front = pareto_front([float(r["throughput_cpm"]) for r in rows],
                                 [float(r[y]) for r in rows])
            for row, on in zip(rows, front):
                row[_pareto_key(y)] = str(bool(on))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / CURVES_FILE, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        writer.writerows(rows)
    for y in Y_METRICS:
        if y in names:
            print(plot_curves(out, y))


if __name__ == "__main__":
    main()
