"""Would a shield that checks two forecasts at once (SeS-GCN and DCT-MLP, each with its own
clearance radius) beat either alone? Prints the offline figures of docs/results/clearance.md.

    python scripts/clearance_union.py [--data SPEC ...] [--frames 3 5 8 10]

Both forecasters score the same full-speed rollouts (``forecaster.clearance.rollout_scores``:
the rollouts are seeded, so the windows line up). For each look-ahead frame and target miss
rate, on frames forecast within 0.5 m by either model, each single model gets the radius that
misses that rate (true clearance below forecast minus radius), and the union
``min(d_a - k r_a, d_b - k r_b)`` gets the smallest common scale ``k`` that misses no more.
Printed per model: the radius, the mean effective clearance (forecast minus radius; larger
lets the robot run more) and the share of frames clear by more than the shield's 2 cm.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from forecaster import clearance
from forecaster.calibration import data_role, expand_data
from forecaster.registry import resolve

DATA = ["../shared/motion/human-robot-animations", "../shared/motion/cmu-mocap-subject62",
        "operators:validation:40"]


def _radius(score: np.ndarray, miss: float) -> float:
    s = np.sort(score)
    return float(s[int(np.ceil(len(s) * (1.0 - miss))) - 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", nargs="+", default=DATA)
    parser.add_argument("--models", nargs=2, default=["sesgcn", "dctmlp"])
    parser.add_argument("--frames", nargs="+", type=int, default=[3, 5, 8, 10])
    parser.add_argument("--miss", nargs="+", type=float, default=[0.02, 0.01, 0.005])
    args = parser.parse_args()
    torch.set_num_threads(1)
    specs = [s for s in expand_data(args.data) if data_role(s) != "train"]
    a, b = (clearance.rollout_scores(resolve(m), specs) for m in args.models)
    true = a.true
    near = np.minimum(a.forecast, b.forecast) < clearance.DEFAULT_NEAR_M
    print(f"{len(specs)} clips, {len(a)} windows; models {args.models[0]} (a), "
          f"{args.models[1]} (b)")
    for frame in args.frames:
        k = frame - 1
        m = near[:, k]
        da, db, dt = a.forecast[m, k], b.forecast[m, k], true[m, k]
        print(f"frame {frame} ({frame * 40} ms), {int(m.sum())} near frames")
        for miss in args.miss:
            ra, rb = _radius(da - dt, miss), _radius(db - dt, miss)
            ea, eb = da - ra, db - rb
            scale, eu = None, None
            for s in np.linspace(0.3, 1.2, 91):
                union = np.minimum(da - s * ra, db - s * rb)
                if np.mean(dt < union) <= miss:
                    scale, eu = s, union
                    break
            row = (f"  miss {miss:g}: a r {ra:.3f} e {ea.mean():.3f} clear {np.mean(ea > 0.02):.3f}"
                   f" | b r {rb:.3f} e {eb.mean():.3f} clear {np.mean(eb > 0.02):.3f}")
            if eu is not None:
                row += f" | union k {scale:.2f} e {eu.mean():.3f} clear {np.mean(eu > 0.02):.3f}"
            print(row)


if __name__ == "__main__":
    main()
