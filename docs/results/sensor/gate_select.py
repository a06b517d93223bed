"""Choose the jitter threshold of ``forecaster="dctmlp_gated"`` on the validation clips.

Each validation window is seen through several sensors (exact, white noise of 2.5-20 mm, lost
frames, the camera); both nets forecast every window once, and each candidate threshold routes
each window to one of the two forecasts by its observed jitter. The score of a threshold is the
1 s MPJPE averaged over sources (each source one vote) and then over the sensors; the lowest
wins. Prints the table and the choice.

usage: python docs/results/sensor/gate_select.py [--split val] [--stride 5] [--data ...]
       [--also SPEC ...]   (clips used whatever their split, e.g. procedural operators never
                            trained on: procedural:hammer:7 ...)
"""

from __future__ import annotations

import argparse

import numpy as np

import forecaster
from forecaster.augment import corrupt_windows
from forecaster.data import expand_specs, load_motions, make_windows, split_role
from forecaster.gated import observed_jitter

SENSORS = {
    "exact": {},
    "noise 2.5 mm": {"noise_m": 0.0025},
    "noise 5 mm": {"noise_m": 0.005},
    "noise 7.5 mm": {"noise_m": 0.0075},
    "noise 1 cm": {"noise_m": 0.01},
    "noise 2 cm": {"noise_m": 0.02},
    "10 % lost": {"dropout": 0.1},
    "camera": {"noise_m": 0.02, "dropout": 0.05, "offset_m": 0.03},
}
CANDIDATES_MM = (16, 24, 32, 40, 48, 56, 64)


def per_window_error(model, windows, past) -> np.ndarray:
    """``(N,)`` MPJPE at 1 s (mm) of each window, over its recorded joints."""
    pred = np.concatenate([np.asarray(model.predict(past[i:i + 2048]))
                           for i in range(0, len(past), 2048)])
    err = np.linalg.norm(pred[:, -1] - windows.future[:, -1], axis=-1) * 1000.0
    mask = windows.mask[:, -1]
    return (err * mask).sum(axis=1) / np.maximum(mask.sum(axis=1), 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", default=["../shared/motion"])
    ap.add_argument("--split", default="val")
    ap.add_argument("--also", nargs="*", default=[])
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--exact", default="assets/dctmlp.pt")
    ap.add_argument("--noisy", default="assets/dctmlp_gated_noisy.pt")
    args = ap.parse_args()
    specs = [s for s in expand_specs(args.data) if split_role(s) == args.split]
    specs += expand_specs(args.also)
    windows = make_windows(load_motions(specs), stride=args.stride)
    source = np.array([windows.clips[c].label for c in windows.clip])
    names = sorted(set(source))
    exact, noisy = forecaster.load(args.exact), forecaster.load(args.noisy)
    thresholds = [np.inf] + [mm / 1000.0 for mm in CANDIDATES_MM] + [0.0]
    labels = ["exact net"] + [f"{mm} mm" for mm in CANDIDATES_MM] + ["noisy net"]
    scores = np.zeros((len(SENSORS), len(thresholds)))
    routed = np.zeros_like(scores)
    for i, (sensor, fields) in enumerate(SENSORS.items()):
        past = (corrupt_windows(windows.past, np.random.default_rng(0), **fields)
                .astype(np.float64) if fields else windows.past)
        e_exact = per_window_error(exact, windows, past)
        e_noisy = per_window_error(noisy, windows, past)
        jitter = observed_jitter(past)
        for k, t in enumerate(thresholds):
            err = np.where(jitter > t, e_noisy, e_exact)
            scores[i, k] = np.mean([err[source == s].mean() for s in names])
            routed[i, k] = np.mean(jitter > t)
    print(f"validation windows: {len(windows)} ({', '.join(names)}), stride {args.stride}")
    print("1 s MPJPE (mm, mean over sources) [share of windows sent to the noisy net]")
    print(f"{'sensor':14s}" + "".join(f"{lab:>16s}" for lab in labels))
    for i, sensor in enumerate(SENSORS):
        print(f"{sensor:14s}" + "".join(f"{scores[i, k]:9.1f} [{routed[i, k]:4.2f}]"
                                        for k in range(len(thresholds))))
    mean = scores.mean(axis=0)
    print(f"{'mean':14s}" + "".join(f"{m:16.1f}" for m in mean))
    inner = slice(1, len(thresholds) - 1)
    best = 1 + int(np.argmin(mean[inner]))
    print(f"chosen threshold: {labels[best]} (mean {mean[best]:.1f} mm; exact net alone "
          f"{mean[0]:.1f}, noisy net alone {mean[-1]:.1f})")


if __name__ == "__main__":
    main()
