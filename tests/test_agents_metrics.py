"""Episode metrics come from one function; the curves and the cost wrapper report its numbers."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents.metrics import EpisodeTotals, episode_metrics, per_hour
from agents.wrappers import CostPenalty

torch.set_num_threads(1)
MOTION = "procedural:span_heavy:2"  # the hand meets the moving tool at once


def test_rates_from_counters():
    info = {"cycles_completed": 3, "collisions": 5, "moving_collisions": 2,
            "time_stopped_s": 4.5, "safety_interventions": 7}
    m = episode_metrics(info, 90.0)
    assert m["throughput_cpm"] == pytest.approx(2.0)
    assert m["collisions_per_hour"] == pytest.approx(200.0)
    assert m["moving_collisions_per_hour"] == pytest.approx(80.0)
    assert m["stopped_contacts"] == 3 and m["time_stopped_s"] == 4.5
    assert m["safety_interventions"] == 7 and "episode_cost" not in m
    assert m["progress_cycles"] == 3.0  # no cycle_progress in the info: the completed cycles
    part = episode_metrics({**info, "cycle_progress": 3.75}, 90.0)
    assert part["progress_cycles"] == 3.75 and part["progress_cpm"] == pytest.approx(2.5)
    assert part["throughput_cpm"] == pytest.approx(2.0)
    empty = episode_metrics({}, 0.0)
    assert empty["throughput_cpm"] == 0.0 and empty["collisions_per_hour"] == 0.0
    assert per_hour(1, 1800.0) == pytest.approx(2.0)


def test_curves_and_wrapper_match_a_hand_computed_episode():
    """The numbers the curves and the cost wrapper report equal the formulas they used before
    the metrics were shared, on a real episode with a moving collision."""
    from agents.curves import EpisodeTask, run_episode

    result = run_episode(EpisodeTask("full_speed", "full_speed", MOTION, 0, 2.0))

    env = CostPenalty(gym.make("CHICO-HRC-v0", motion=MOTION, max_episode_steps=50,
                               disable_env_checker=True), cost_weight=0.5)
    obs, info = env.reset(seed=0, options={"motion": MOTION})
    min_sep, cost, steps, done = info["min_separation_m"], 0.0, 0, False
    assert info["episode_cost"] == 0.0 and info["episode_min_separation_m"] == min_sep
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.ones(1, np.float32))
        steps += 1
        min_sep = min(min_sep, info["min_separation_m"])
        cost += info["cost"]
        assert reward == pytest.approx(info["reward_progress"] + info["reward_time"]
                                       - 0.5 * info["cost"])
        done = terminated or truncated
    env.close()
    duration = steps * 0.04
    assert info["episode_cost"] == pytest.approx(cost)
    assert info["episode_min_separation_m"] == min_sep

    assert result.steps == steps == 50 and info["moving_collisions"] >= 1
    assert result.duration_s == pytest.approx(duration)
    assert result.cycles == info["cycles_completed"]
    assert result.throughput_cpm == pytest.approx(info["cycles_completed"] / (duration / 60.0))
    # 2 s is a fraction of a cycle: only the progress measure sees the work done
    assert result.cycles == 0 and 0.0 < result.progress_cycles == info["cycle_progress"] < 1.0
    assert result.progress_cpm == pytest.approx(info["cycle_progress"] / (duration / 60.0))
    assert result.collisions == info["collisions"]
    assert result.collisions_per_hour == pytest.approx(info["collisions"] / (duration / 3600))
    assert result.moving_collisions == info["moving_collisions"]
    assert result.moving_collisions_per_hour == pytest.approx(
        info["moving_collisions"] / (duration / 3600))
    assert result.min_separation_m == pytest.approx(min_sep)
    assert result.episode_cost == pytest.approx(cost) and cost > 0
    assert result.time_stopped_s == pytest.approx(info["time_stopped_s"])
    assert result.safety_interventions == 0


def test_totals_start_at_the_reset_separation():
    totals = EpisodeTotals()
    totals.reset({"min_separation_m": 0.3})
    totals.add({"cost": 0.1, "min_separation_m": 0.5})
    totals.add({"cost": 1.0, "min_separation_m": 0.0})
    assert totals.steps == 2 and totals.cost == pytest.approx(1.1)
    assert totals.min_separation_m == 0.0
    totals.reset({})
    assert totals.cost == 0.0 and math.isinf(totals.min_separation_m)
    m = episode_metrics({"cycles_completed": 1}, 60.0, totals)
    assert m["episode_cost"] == 0.0 and math.isinf(m["min_separation_m"])
