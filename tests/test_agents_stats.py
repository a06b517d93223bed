"""Bootstrap confidence intervals, the Pareto front and the Lagrange multiplier update."""

from __future__ import annotations

import numpy as np
import pytest

from agents.lagrange import LagrangeConfig, LagrangeState, adam_step
from agents.stats import bootstrap_ci, pareto_front
from hrc_env.errors import ConfigError


def test_bootstrap_constant_sample_has_zero_width():
    est = bootstrap_ci([3.0, 3.0, 3.0])
    assert (est.mean, est.low, est.high, est.n) == (3.0, 3.0, 3.0, 3)


def test_bootstrap_interval_brackets_mean_and_shrinks_with_n():
    rng = np.random.default_rng(1)
    small = bootstrap_ci(rng.normal(10.0, 2.0, 10))
    large = bootstrap_ci(rng.normal(10.0, 2.0, 1000))
    assert small.low < small.mean < small.high
    assert large.high - large.low < (small.high - small.low) / 3
    # 95% CI of the mean of N(10, 2) with n=1000: half-width ~ 1.96 * 2 / sqrt(1000) = 0.124
    assert large.high - large.low == pytest.approx(2 * 0.124, rel=0.2)
    assert large.low < 10.0 < large.high


def test_bootstrap_is_seeded():
    x = [1.0, 5.0, 2.0, 8.0]
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3)


@pytest.mark.parametrize("bad", [[], [1.0, float("nan")], [float("inf")]])
def test_bootstrap_rejects_bad_samples(bad):
    with pytest.raises(ConfigError):
        bootstrap_ci(bad)


def test_pareto_front_hand_case():
    # (throughput, collisions/h): B dominates D (more throughput, fewer collisions);
    # A, B, C trade off; E ties C on throughput with more collisions.
    t = [1.0, 2.0, 3.0, 1.5, 3.0]
    c = [0.0, 1.0, 5.0, 2.0, 6.0]
    assert pareto_front(t, c).tolist() == [True, True, True, False, False]


def test_pareto_front_equal_points_both_kept():
    assert pareto_front([1.0, 1.0], [2.0, 2.0]).tolist() == [True, True]


def test_pareto_front_length_mismatch():
    with pytest.raises(ConfigError, match="differ in length"):
        pareto_front([1.0], [1.0, 2.0])


def test_lagrange_multiplier_rises_over_limit_and_falls_to_zero_under():
    cfg = LagrangeConfig(cost_limit=25.0, init=0.001, lr=0.035)
    state = LagrangeState(cfg.init)
    for _ in range(10):
        adam_step(state, cfg, 100.0)
    # Adam moves about lr per step regardless of the gradient's size
    assert state.multiplier == pytest.approx(0.001 + 10 * 0.035, rel=1e-3)
    values = [adam_step(state, cfg, 0.0) for _ in range(200)]
    assert min(values) == 0.0 and values[-1] == 0.0  # clamped at 0, never negative
    assert all(b <= a for a, b in zip(values[20:], values[21:]))


def test_lagrange_config_validation():
    with pytest.raises(ConfigError, match="lr"):
        LagrangeConfig(lr=float("nan"))
    with pytest.raises(ConfigError):
        adam_step(LagrangeState(0.0), LagrangeConfig(), float("inf"))
