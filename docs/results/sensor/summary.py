"""Per setting of run.sh: cycles, moving collisions and contacts over the 40 episodes.
usage: python docs/results/sensor/summary.py runs/sensor/*/episodes.csv"""
import csv
import sys
from collections import defaultdict

for path in sys.argv[1:]:
    sums = defaultdict(lambda: defaultdict(float))
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            s = sums[row["point"]]
            for k in ("cycles", "moving_collisions", "collisions", "duration_s"):
                s[k] += float(row[k])
            s["episodes"] += 1
    for point, s in sums.items():
        cpm = s["cycles"] / (s["duration_s"] / 60)
        print(f"{path.split('/')[-2]:8s} {point:16s} episodes {int(s['episodes'])}  cycles "
              f"{int(s['cycles'])} ({cpm:.2f}/min)  moving collisions "
              f"{int(s['moving_collisions'])}  contacts {int(s['collisions'])}")
