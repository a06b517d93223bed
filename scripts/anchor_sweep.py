"""Velocity-anchor sweep on validation clips: per source, MPJPE of SeS-GCN blended towards
constant velocity with weight exp(-t / tau), for several tau (docs/results/anchor.md).

    python scripts/anchor_sweep.py [--checkpoint C] [--tau 0 0.05 0.1 ...] [--stride 3]

Prints, per source and tau: MPJPE mm averaged over the 25 frames, at 40 / 120 / 400 / 1000 ms,
and the 95th percentile of the worst joint's error over the first 10 frames (0.4 s). Recorded
validation clips of ../shared/motion (forecaster.data's split) and 20 validation operators.
"""

from __future__ import annotations

import argparse

import numpy as np

from forecaster.baselines import ConstantVelocity
from forecaster.calibration import split_operators
from forecaster.data import expand_specs, load_motions, make_windows, split_specs
from forecaster.layout import CHICO_LAYOUT, velocity_anchor
from forecaster.registry import resolve

ROOTS = ["../shared/motion/human-robot-animations", "../shared/motion/cmu-mocap-subject62",
         "../shared/motion/cmu-mocap-expmap"]


def groups() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for spec in split_specs(expand_specs(ROOTS))["val"]:
        name = spec.partition(":")[0]
        if name == "expmap":
            name += "/walking" if "walk" in spec.lower() else "/other"
        out.setdefault(name, []).append(spec)
    out["procedural"] = split_operators("operators:validation:20")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="sesgcn")
    ap.add_argument("--tau", type=float, nargs="+", default=[0, 0.05, 0.1, 0.15, 0.2, 0.3])
    ap.add_argument("--stride", type=int, default=3)
    args = ap.parse_args()
    model, cv = resolve(args.checkpoint), ConstantVelocity()
    cols = [0, 2, 9, 24]
    print("source          tau   mean    40ms  120ms  400ms 1000ms  p95(0-0.4 s)")
    for name, specs in groups().items():
        w = make_windows(load_motions(specs), stride=args.stride)
        pred, lin = np.asarray(model.predict(w.past)), np.asarray(cv.predict(w.past))
        for tau in args.tau:
            keep = velocity_anchor(CHICO_LAYOUT, tau)[0][None, :, None, None]
            err = np.linalg.norm(keep * pred + (1 - keep) * lin - w.future, axis=-1)
            per = 1000 * (err * w.mask).sum((0, 2)) / w.mask.sum((0, 2))
            tail = 1000 * np.percentile(err.max(-1)[:, :10], 95, axis=0).mean()
            print(f"{name:14s} {tau:4.2f} {per.mean():6.1f} "
                  + " ".join(f"{per[c]:6.1f}" for c in cols) + f"  {tail:6.0f}")


if __name__ == "__main__":
    main()
