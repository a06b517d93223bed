"""Cycles, moving collisions and contacts per run and point of docs/results/sensor/noisy.sh.
usage: python docs/results/sensor/noisy_summary.py runs/noisy/*_{exact,camera}/episodes.csv"""
import csv
import re
import sys
from collections import defaultdict

for path in sys.argv[1:]:
    sums = defaultdict(lambda: defaultdict(float))
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            s = sums[row["point"]]
            for k in ("cycles", "moving_collisions", "collisions"):
                s[k] += float(row[k])
            s["episodes"] += 1
    for point, s in sums.items():
        alpha = re.search(r"[:,]alpha=([0-9.]+)", point).group(1)
        forecaster = re.search(r"forecaster=([^,]+)", point).group(1)
        print(f"{path.split('/')[-2]:14s} {forecaster:28s} alpha {alpha:5s} episodes "
              f"{int(s['episodes'])}  cycles {int(s['cycles'])}  moving collisions "
              f"{int(s['moving_collisions'])}  contacts {int(s['collisions'])}")
