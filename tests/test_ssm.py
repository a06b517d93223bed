"""ISO/TS 15066 speed and separation monitoring: hand-computed S_p, monotonicity, decisions."""

from __future__ import annotations

import numpy as np
import pytest

from hrc_env.errors import ConfigError
from hrc_env.geometry import min_capsule_distance
from hrc_env.planner import Planner, PlannerConfig
from hrc_env.robot import Iiwa14
from hrc_env.safety.ssm import SSMConfig, SSMMonitor, approach_speed, stopping_time
from hrc_env.skeleton import LIMB_RADII, limb_segments


@pytest.fixture(scope="module")
def monitor() -> SSMMonitor:
    return SSMMonitor()


def test_protective_distance_by_hand(monitor):
    # v_r 0.5 m/s, T_s 0.3 s: S_r = 0.05, S_s = 0.5 * 0.5 * 0.3 = 0.075, Z_d + Z_r = 0.0251.
    # With 2.0 m/s: 2.0 * 0.4 + 0.1501 = 0.9501 > 0.5, so 1.6 m/s: 0.64 + 0.1501.
    terms = monitor.terms(robot_speed=0.5, stop_time=0.3)
    assert terms.human_speed == 1.6
    assert terms.human == pytest.approx(0.64)
    assert terms.robot_reaction == pytest.approx(0.05)
    assert terms.robot_stopping == pytest.approx(0.075)
    assert terms.total == pytest.approx(0.7901)
    # Robot at rest: 2.0 * 0.1 + 0.0251 = 0.2251 stays within 0.5 m, so 2.0 m/s applies.
    rest = monitor.terms(0.0, 0.0)
    assert rest.human_speed == 2.0 and rest.total == pytest.approx(0.2251)
    # ISO 13855's switch: 2.0 * 0.24 + 0.0251 > 0.5 and 1.6 * 0.24 + 0.0251 < 0.5 -> 0.5 m.
    assert monitor.terms(0.0, 0.13).total == pytest.approx(0.4851)
    assert monitor.terms(0.0, 0.14).total == pytest.approx(0.5)
    # An explicit stopping distance replaces v_r T_s / 2.
    assert monitor.terms(0.5, 0.3, stop_distance=0.2).robot_stopping == 0.2


def test_protective_distance_is_monotonic_in_speeds_and_times(monitor):
    speeds = np.linspace(0.0, 2.0, 41)
    times = np.linspace(0.0, 1.0, 41)
    table = np.array([[monitor.terms(v, t).total for t in times] for v in speeds])
    assert np.all(np.diff(table, axis=0) >= -1e-12)
    assert np.all(np.diff(table, axis=1) >= -1e-12)
    slower = SSMMonitor(SSMConfig(human_speed_near=1.0, human_speed_far=0.8))
    assert slower.terms(0.5, 0.3).total < monitor.terms(0.5, 0.3).total


def test_decisions_and_slow_margin(monitor):
    s_p = monitor.terms(0.5, 0.3).total
    assert monitor.check(s_p - 0.01, 0.5, 0.3).mode == "stop"
    assert monitor.check(s_p + 0.1, 0.5, 0.3).mode == "slow"
    assert monitor.check(s_p + 0.25, 0.5, 0.3).mode == "nominal"
    tight = SSMMonitor(SSMConfig(slow_margin=0.0))
    assert tight.check(s_p + 0.1, 0.5, 0.3).mode == "nominal"
    verdict = monitor.check(s_p - 0.01, 0.5, 0.3)
    assert verdict.slow_distance == pytest.approx(s_p + 0.2)
    assert "S_p" in verdict.reason


def test_stopping_time_closed_form_and_against_ruckig():
    # v >= A^2/J: v/A + A/J; else 2 sqrt(v/J); the slowest joint sets the time.
    assert stopping_time([1.0, 0.1], [2.0, 2.0], [20.0, 20.0]) == pytest.approx(0.6)
    assert stopping_time([0.1], [2.0], [20.0]) == pytest.approx(2 * np.sqrt(0.1 / 20))
    assert stopping_time(np.zeros(7), np.ones(7), np.ones(7)) == 0.0

    # The planner's own speed-0 stop from cruise takes as long as the closed form says.
    cfg = PlannerConfig()
    planner = Planner(cfg, q0=np.zeros(7))
    planner.push_goal([1.2, 0.8, -1.0, -1.5, 1.0, 1.2, -1.0])
    for _ in range(200):
        planner.advance(20)
        if np.all(np.abs(planner.qdd) < 1e-6) and np.any(np.abs(planner.qd) > 0.1):
            break
    assert np.all(np.abs(planner.qdd) < 1e-6), "planner never cruised"
    times = np.arange(1, 500) * cfg.control_period
    q = planner.preview(times, speed_scale=0.0)
    moving = np.flatnonzero(np.any(np.abs(np.diff(q, axis=0)) > 1e-12, axis=1))
    measured = times[moving[-1] + 1]
    expected = stopping_time(planner.qd, cfg.max_acceleration, cfg.max_jerk)
    assert measured == pytest.approx(expected, abs=2 * cfg.control_period)


def test_approach_speed_projects_onto_the_operator(t_pose):
    op = t_pose
    point = np.array([[1.2, 0.0, 1.4]])                      # beyond the right wrist, on its axis
    assert approach_speed(point, np.array([[-0.5, 0.0, 0.0]]), op) == pytest.approx(0.5)
    assert approach_speed(point, np.array([[0.5, 0.0, 0.0]]), op) == 0.0
    assert approach_speed(point, np.array([[0.0, 0.0, 0.3]]), op) == pytest.approx(0.0, abs=1e-12)
    diagonal = np.array([[-0.3, 0.4, 0.0]])
    assert approach_speed(point, diagonal, op) == pytest.approx(0.3)


def test_assess_from_robot_state(monitor, t_pose):
    robot = Iiwa14()
    q = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0])
    op = t_pose + robot.flange_pose(q)[:3, 3] - t_pose[11] + np.array([0.0, -0.4, 0.0])
    at_rest = monitor.assess(op, q, np.zeros(7))
    expected = min_capsule_distance(limb_segments(op), LIMB_RADII, robot.link_capsules(q),
                                    robot.capsule_radii).distance
    assert at_rest.separation == pytest.approx(float(expected))
    assert at_rest.robot_speed == 0.0 and at_rest.stop_time == 0.0
    assert at_rest.protective_distance == pytest.approx(0.2251)
    moving = monitor.assess(op, q, np.full(7, 0.5))
    assert moving.stop_time > 0 and moving.protective_distance > at_rest.protective_distance
    far = monitor.assess(op + np.array([0.0, -3.0, 0.0]), q, np.full(7, 0.5))
    assert far.mode == "nominal"


def test_bad_input_is_rejected(monitor):
    with pytest.raises(ConfigError, match="'nominal', 'protective'"):
        SSMConfig(stop_limits="fast")
    with pytest.raises(ConfigError, match="reaction_time"):
        SSMConfig(reaction_time=-0.1)
    with pytest.raises(ConfigError, match="robot_speed"):
        monitor.terms(float("nan"), 0.1)
    with pytest.raises(ConfigError, match="separation"):
        monitor.check(float("inf"), 0.1, 0.1)
    with pytest.raises(ConfigError, match=r"\(15, 3\)"):
        monitor.assess(np.zeros((14, 3)), np.zeros(7), np.zeros(7))
