"""A training-free alternative to the noisy-view net, probed and not built: forecast a jittery
history from its least-squares polynomial fit (per joint and axis over the 10 observed
frames), routed by the gate's jitter statistic like ``dctmlp_gated``. Validation clips and
procedural operators never trained on (seed 7), seen through the sensors of gate_select.py
plus 4 cm of noise; 1 s MPJPE (mm), mean over sources, per sensor, polynomial degree and
threshold ("never": the net on the frames as delivered, "always": every window smoothed).

usage: python docs/results/sensor/gated/smooth_probe.py CHECKPOINT
       (assets/sesgcn_student.pt, assets/dctmlp.pt, assets/dctmlp_gated_noisy.pt)
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

import forecaster
from forecaster.augment import corrupt_windows
from forecaster.data import expand_specs, load_motions, make_windows, split_role
from forecaster.gated import observed_jitter

_spec = importlib.util.spec_from_file_location(
    "gate_select", Path(__file__).resolve().parents[1] / "gate_select.py")
gate_select = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gate_select)
ACTIONS = ("hammer", "lift", "place-hp", "place-lp", "polish", "span_heavy", "span_light")
THRESHOLDS = {"never": np.inf, "32 mm": 0.032, "48 mm": 0.048, "64 mm": 0.064, "always": 0.0}


def poly_smooth(past: np.ndarray, degree: int) -> np.ndarray:
    """``(N, T, V, 3)`` histories replaced by their least-squares polynomial fit in time."""
    x = np.linspace(-1.0, 1.0, past.shape[1])
    v = np.vander(x, degree + 1)
    return np.einsum("ij,bjvc->bivc", v @ np.linalg.pinv(v), past)


def main() -> None:
    model = forecaster.load(sys.argv[1])
    specs = [s for s in expand_specs(["../shared/motion"]) if split_role(s) == "val"]
    specs += expand_specs([f"procedural:{a}:7" for a in ACTIONS])
    windows = make_windows(load_motions(specs), stride=5)
    source = np.array([windows.clips[c].label for c in windows.clip])
    names = sorted(set(source))
    sensors = {**gate_select.SENSORS, "noise 4 cm": {"noise_m": 0.04}}
    print(f"{sys.argv[1]}: {len(windows)} windows; columns: {', '.join(THRESHOLDS)}")
    totals: dict[int, list] = {}
    for name, fields in sensors.items():
        past = corrupt_windows(windows.past, np.random.default_rng(0), **fields).astype(
            np.float64) if fields else windows.past
        raw = gate_select.per_window_error(model, windows, past)
        jitter = observed_jitter(past)
        for degree in (1, 2, 3):
            fit = gate_select.per_window_error(model, windows, poly_smooth(past, degree))
            row = []
            for t in THRESHOLDS.values():
                err = np.where(jitter > t, fit, raw)
                row.append(np.mean([err[source == s].mean() for s in names]))
            totals.setdefault(degree, []).append(row)
            print(f"{name:14s} degree {degree} " + " ".join(f"{x:7.1f}" for x in row))
    for degree, rows in totals.items():
        print(f"{'mean':14s} degree {degree} " + " ".join(f"{x:7.1f}" for x in np.mean(rows, 0)))


if __name__ == "__main__":
    main()
