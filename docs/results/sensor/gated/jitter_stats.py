"""Percentiles of two noise statistics of the observed frames, per source and sensor.

`observed_jitter` (the gate's: median length of the joints' second differences) and the
residual of a per-joint cubic fit over the 10 frames (tried, not kept), on the validation clips
of ../shared/motion and the procedural operator of seed 7, windows every 5 frames, each sensor
drawn with seed 0. Prints "1st / median / 99th percentile" in mm.

usage: python docs/results/sensor/gated/jitter_stats.py > docs/results/sensor/gated/jitter_stats.txt
"""

import numpy as np

from forecaster.augment import corrupt_windows
from forecaster.data import expand_specs, load_motions, make_windows, split_role
from forecaster.gated import observed_jitter

ACTIONS = "hammer lift place-hp place-lp polish span_heavy span_light".split()
SENSORS = {"exact": {}, "noise 2.5 mm": {"noise_m": 0.0025}, "noise 5 mm": {"noise_m": 0.005},
           "noise 1 cm": {"noise_m": 0.01}, "noise 2 cm": {"noise_m": 0.02},
           "10 % lost": {"dropout": 0.1}}


def cubic_residual(past: np.ndarray) -> np.ndarray:
    """Median over joints and frames of the length of the residual of a cubic fit in time."""
    t = np.linspace(-1.0, 1.0, past.shape[1])
    basis = np.stack([t ** k for k in range(4)], axis=1)
    residual = np.eye(len(t)) - basis @ np.linalg.pinv(basis)
    r = np.einsum("st,btvk->bsvk", residual, past)
    return np.median(np.linalg.norm(r, axis=-1).reshape(len(past), -1), axis=1)


specs = [s for s in expand_specs(["../shared/motion"]) if split_role(s) == "val"]
windows = make_windows(load_motions(specs + [f"procedural:{a}:7" for a in ACTIONS]), stride=5)
source = np.array([windows.clips[c].label for c in windows.clip])
for sensor, fields in SENSORS.items():
    past = corrupt_windows(windows.past, np.random.default_rng(0), **fields) if fields \
        else windows.past
    for stat in (observed_jitter, cubic_residual):
        value = stat(past) * 1000.0
        cells = [f"{s}: " + " / ".join(f"{np.quantile(value[source == s], q):.1f}"
                                       for q in (0.01, 0.5, 0.99)) for s in sorted(set(source))]
        print(f"{sensor:12s} {stat.__name__:15s} " + "; ".join(cells))
