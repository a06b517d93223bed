"""Statistics for evaluation curves: bootstrap confidence intervals and the Pareto front.

Both are small pure-numpy functions so that the curve runner, the plot and the tests share one
definition (a percentile bootstrap, as human-robot-gym reports its evaluation episodes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.errors import ConfigError

#: Bootstrap resamples per confidence interval: enough for stable 2.5/97.5 percentiles.
DEFAULT_RESAMPLES = 2000
#: Two-sided confidence level of the reported intervals.
DEFAULT_CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    """Mean of a sample with its percentile-bootstrap confidence interval."""

    mean: float
    low: float
    high: float
    n: int


def bootstrap_ci(values, confidence: float = DEFAULT_CONFIDENCE,
                 resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> Estimate:
    """Mean of ``values`` and its percentile-bootstrap CI (all resamples drawn in one array).

    A single value gives a zero-width interval; NaN or an empty sample is a :class:`ConfigError`.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ConfigError("bootstrap_ci needs at least one value")
    if not np.all(np.isfinite(x)):
        raise ConfigError(f"bootstrap_ci got non-finite values: {x[~np.isfinite(x)][:5]}")
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence!r}")
    if resamples < 1:
        raise ConfigError(f"resamples must be >= 1, got {resamples!r}")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return Estimate(float(x.mean()), float(min(low, x.mean())), float(max(high, x.mean())), x.size)


def pareto_front(throughput, collisions) -> np.ndarray:
    """Boolean mask of the points no other point dominates.

    A point dominates another when its throughput is at least as high *and* its collision rate
    at least as low, and it is strictly better in one of the two. Vectorised over all pairs.
    """
    t = np.asarray(throughput, dtype=np.float64).ravel()
    c = np.asarray(collisions, dtype=np.float64).ravel()
    if t.shape != c.shape:
        raise ConfigError(f"throughput and collisions differ in length: {t.size} vs {c.size}")
    no_worse = (t[:, None] >= t[None, :]) & (c[:, None] <= c[None, :])
    better = (t[:, None] > t[None, :]) | (c[:, None] < c[None, :])
    dominated = np.any(no_worse & better, axis=0)  # column j dominated by some row i
    return ~dominated
