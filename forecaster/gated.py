"""A forecaster that chooses its net by how the observed frames jitter (``"dctmlp_gated"``).

A net trained on exact motion capture amplifies sensor noise: through a camera-like sensor
(2 cm noise) the shipped DCT-MLP forecasts no better than holding the last pose. A net trained on
noisy views (``forecaster train --sensor-spread``) holds up there, but loses accuracy on exact
frames. The history itself says which case it is in: the median size of its joints' second
differences (:func:`observed_jitter`) is a few millimetres for people recorded by motion capture
and about 3.8 x the noise std for a noisy sensor (white noise of std s per axis gives second
differences of std s sqrt(6) per axis). :class:`SensorGated` forecasts each window with the exact
net below a jitter threshold and with the noisy-view net above it, so on exact frames it is the
exact net, bit for bit.

Lost frames alone (a repeated frame) barely change the jitter; they are not detected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.layout import check_past


def observed_jitter(past: np.ndarray) -> np.ndarray:
    """``(B,)`` median, over the inner frames and joints of each ``(B, T, V, 3)`` history, of the
    length of the second difference ``x[t+1] - 2 x[t] + x[t-1]`` (m). Needs T >= 3."""
    past = np.asarray(past, dtype=np.float64)
    if past.ndim != 4 or past.shape[1] < 3:
        raise ForecasterError(f"observed_jitter needs (B, T >= 3, V, 3) poses, got {past.shape}")
    second = past[:, 2:] - 2.0 * past[:, 1:-1] + past[:, :-2]
    squared = (second * second).sum(axis=-1).reshape(past.shape[0], -1)
    # the median of the lengths, from a partial sort of their squares (half the time of
    # np.median on a 10-frame history, which sits on the env's per-step path)
    k = squared.shape[1] // 2
    if squared.shape[1] % 2:
        return np.sqrt(np.partition(squared, k, axis=1)[:, k])
    middle = np.sqrt(np.partition(squared, (k - 1, k), axis=1)[:, k - 1:k + 1])
    return middle.mean(axis=1)


@dataclass(frozen=True)
class GateConfig:
    """The switch between the two nets."""

    threshold_m: float = 0.048
    """Histories whose :func:`observed_jitter` exceeds this go to the noisy-view net. Chosen on
    the validation clips seen through exact and noisy sensors
    (``docs/results/sensor/gate_select.py``). About 1.3 cm of noise per axis reaches it: below,
    the exact net is the better one; exact recordings of people at work stay below it in all
    but a few fast windows."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.threshold_m) and self.threshold_m > 0):
            raise ForecasterError(f"threshold_m must be a positive length (m), "
                                  f"got {self.threshold_m}")


class SensorGated:
    """``exact`` for steady histories, ``noisy`` for jittery ones (see the module docstring).

    Both take ``(B, T, 15, 3)`` world-frame histories and return ``(B, 25, 15, 3)``; the batch
    is split by :func:`observed_jitter` and each part goes to its net once.
    ``last_noisy_fraction`` is the share of the last batch that went to ``noisy``.
    """

    def __init__(self, exact, noisy, config: GateConfig = GateConfig(),
                 name: str = "dctmlp_gated") -> None:
        if exact.layout != noisy.layout:
            raise ForecasterError(f"the two nets of {name} forecast different layouts: "
                                  f"{exact.layout} and {noisy.layout}")
        self.exact, self.noisy, self.config, self.name = exact, noisy, config, name
        self.layout = exact.layout
        self.last_noisy_fraction = 0.0

    def predict(self, past) -> np.ndarray:
        past = check_past(past, self.layout)
        jittery = observed_jitter(past) > self.config.threshold_m
        count = int(np.count_nonzero(jittery))
        self.last_noisy_fraction = count / jittery.size
        if count == 0:
            return np.asarray(self.exact.predict(past))
        if count == jittery.size:
            return np.asarray(self.noisy.predict(past))
        steady = np.asarray(self.exact.predict(past[~jittery]))
        out = np.empty((past.shape[0],) + steady.shape[1:], dtype=steady.dtype)
        out[~jittery] = steady
        out[jittery] = self.noisy.predict(past[jittery])
        return out
