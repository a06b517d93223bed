"""The ruckig planner: limits hold through slowdowns, stops and resumes; preview = execution."""

from __future__ import annotations

import numpy as np
import pytest

from hrc_env.errors import ConfigError, PlannerError
from hrc_env.planner import Mode, Planner, PlannerConfig

CFG = PlannerConfig()
DT = CFG.control_period
V_NOM = CFG.nominal_velocity
RANGE = np.asarray(CFG.joint_range)


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0.6 * RANGE[:, 0], 0.6 * RANGE[:, 1])


def _run(planner: Planner, seconds: float, step: int = 20) -> np.ndarray:
    """Execute and return positions (n, 7), with the reference velocities and accelerations."""
    refs = [planner.advance(step) for _ in range(int(round(seconds / (step * DT))))]
    return (np.concatenate([r.q for r in refs]), np.concatenate([r.qd for r in refs]),
            np.concatenate([r.qdd for r in refs]))


def _check_limits(q: np.ndarray, acc: np.ndarray, jerk: np.ndarray, q_prev: np.ndarray) -> None:
    """Finite differences of the executed q at the control period stay within the limits."""
    q = np.vstack([q_prev, q])
    v = np.diff(q, axis=0) / DT
    a = np.diff(q, 2, axis=0) / DT**2
    j = np.diff(q, 3, axis=0) / DT**3
    assert np.all(np.abs(v) <= V_NOM * (1 + 1e-6) + 1e-9), np.abs(v).max(0) / V_NOM
    assert np.all(np.abs(a) <= acc * (1 + 1e-6) + 1e-6), np.abs(a).max(0) / acc
    assert np.all(np.abs(j) <= jerk * (1 + 1e-4) + 1e-3), np.abs(j).max(0) / jerk


def _random_episode(seed: int, protective: bool, seconds: float = 40.0):
    """Random goals, speed changes (incl. 0), resumes and optionally protective stops."""
    rng = np.random.default_rng(seed)
    planner = Planner(q0=_random_q(rng))
    start = planner.q
    goal = start
    for _ in range(40):  # a random walk of goals: many goal ends and dwells in the episode
        goal = np.clip(goal + rng.uniform(-0.4, 0.4, 7), 0.6 * RANGE[:, 0], 0.6 * RANGE[:, 1])
        planner.push_goal(goal, dwell=float(rng.choice([0.0, 0.1, 0.37])))
    qs = []
    for k in range(int(seconds / 0.04)):
        r = rng.random()
        if r < 0.05:
            planner.set_speed_scale(float(rng.choice([0.0, 0.0, rng.random(), 1.0])))
        elif protective and r < 0.07:
            planner.protective_stop(float(rng.choice([0.0, 0.3, 1.0])))
        qs.append(planner.advance(int(rng.integers(1, 30))).q)
    # Three copies of the start pose: the robot was at rest there before the first sample.
    return planner, np.vstack(qs), np.repeat(start[None], 3, axis=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_sequence_respects_nominal_limits(seed):
    planner, q, prev = _random_episode(seed, protective=False)
    _check_limits(q, np.asarray(CFG.max_acceleration), np.asarray(CFG.max_jerk), prev)
    assert planner.status.errors == 0
    assert planner.goals_completed >= 5  # it made progress through stops and resumes


@pytest.mark.parametrize("seed", [2, 3])
def test_random_sequence_with_protective_stops_respects_stop_limits(seed):
    planner, q, prev = _random_episode(seed, protective=True)
    _check_limits(q, np.asarray(CFG.stop_acceleration), np.asarray(CFG.stop_jerk), prev)
    assert planner.status.errors == 0


def test_reference_derivatives_match_positions():
    rng = np.random.default_rng(5)
    planner = Planner(q0=_random_q(rng))
    for _ in range(3):
        planner.push_goal(_random_q(rng), dwell=0.2)
    q, qd, qdd = _run(planner, 4.0)
    central_v = (q[2:] - q[:-2]) / (2 * DT)
    assert np.abs(central_v - qd[1:-1]).max() < 1e-3
    central_a = (q[2:] - 2 * q[1:-1] + q[:-2]) / DT**2
    assert np.abs(central_a - qdd[1:-1]).max() < 0.05 * np.max(CFG.max_acceleration)


def _cruise(planner: Planner) -> None:
    """Start a long move and run until every joint's acceleration has settled (cruise)."""
    q0 = np.zeros(7)
    planner.reset(q0)
    planner.push_goal(RANGE[:, 1] * 0.9)
    planner.advance(1000)  # 2 s: past the acceleration phase, far from the goal
    assert np.allclose(planner.qdd, 0.0) and np.any(np.abs(planner.qd) > 0.5 * V_NOM)


def _min_stop_time(v0: np.ndarray, acc: np.ndarray, jerk: np.ndarray) -> np.ndarray:
    """Jerk-limited minimum time to rest from speed v0 at zero acceleration, per joint."""
    v0 = np.abs(v0)
    reaches_acc = v0 > acc**2 / jerk
    return np.where(reaches_acc, v0 / acc + acc / jerk, 2 * np.sqrt(v0 / jerk))


@pytest.mark.parametrize("protective, stop_limits", [(True, "nominal"), (False, "nominal"),
                                                     (False, "protective")])
def test_stop_takes_the_jerk_limited_minimum_time(protective, stop_limits):
    """A protective stop brakes with the stop limits; a commanded stop (speed 0) with the
    nominal ones, or with the stop limits under ``PlannerConfig(stop_limits="protective")``."""
    planner = Planner(PlannerConfig(stop_limits=stop_limits))
    _cruise(planner)
    v0 = planner.qd
    hard = protective or stop_limits == "protective"
    acc, jerk = ((CFG.stop_acceleration, CFG.stop_jerk) if hard
                 else (CFG.max_acceleration, CFG.max_jerk))
    expected = _min_stop_time(v0, np.asarray(acc), np.asarray(jerk))
    q_prev = planner.q
    if protective:
        planner.protective_stop(hold_s=5.0)
    else:
        planner.set_speed_scale(0.0)
    q, qd, _ = _run(planner, 3.0, step=1)
    moving = np.flatnonzero(np.any(np.abs(qd) > 1e-9, axis=1))
    t_stop = (moving[-1] + 1) * DT
    assert t_stop == pytest.approx(expected.max(), abs=2 * DT)
    assert planner.is_stopped and np.allclose(planner.qd, 0.0)
    assert planner.mode is (Mode.PROTECTIVE_STOP if protective else Mode.STOPPED)
    _check_limits(q, np.asarray(acc), np.asarray(jerk), q_prev)


def test_stop_limits_must_be_a_known_name():
    with pytest.raises(ConfigError, match="stop_limits"):
        PlannerConfig(stop_limits="emergency")


def test_lowered_speed_scale_brakes_into_the_new_limit():
    planner = Planner()
    _cruise(planner)
    planner.set_speed_scale(0.3)
    _run(planner, 1.0)
    _, qd, _ = _run(planner, 0.5)
    assert np.all(np.abs(qd) <= 0.3 * V_NOM * (1 + 1e-6))
    assert np.any(np.abs(qd) > 0.25 * V_NOM)  # and keeps going at the new limit


def test_speed_zero_holds_still_and_resumes_to_the_goal():
    planner = Planner()
    goal = np.array([0.5, -0.4, 0.3, -1.0, 0.2, 0.6, -0.5])
    planner.push_goal(goal, label="g")
    planner.advance(300)
    planner.set_speed_scale(0.0)
    _run(planner, 1.5)  # brake
    q_held, qd_held, _ = _run(planner, 2.0)
    assert np.ptp(q_held, axis=0).max() == 0.0 and np.all(qd_held == 0.0)
    assert planner.is_stopped and planner.goals_completed == 0
    planner.set_speed_scale(1.0)
    _run(planner, 4.0)
    assert planner.goals_completed == 1 and np.allclose(planner.q, goal, atol=1e-9)
    assert planner.mode is Mode.IDLE


def test_protective_stop_ignores_speed_commands_until_the_hold_has_passed():
    planner = Planner()
    _cruise(planner)
    planner.protective_stop(hold_s=1.0)
    planner.set_speed_scale(0.5)  # ignored while the stop holds
    _, qd, _ = _run(planner, 3.0, step=1)
    moving = np.any(np.abs(qd) > 1e-9, axis=1)
    standstill = np.flatnonzero(~moving)[0]
    restart = standstill + np.flatnonzero(moving[standstill:])[0]
    assert (restart - standstill) * DT == pytest.approx(1.0, abs=2 * DT)
    assert planner.mode is Mode.MOVING and planner.speed_scale == 0.5


def test_protective_stop_during_a_dwell_delays_the_next_goal():
    planner = Planner()
    a, b = np.full(7, 0.2), np.full(7, -0.2)
    planner.push_goal(a, dwell=0.5)
    planner.push_goal(b)
    while not planner.arrived:
        planner.advance(1)
    planner.protective_stop(hold_s=1.0)
    assert planner.status.protective_hold_left == 1.0
    _run(planner, 1.4)  # 1 s hold, then the remaining 0.4 s of the dwell
    assert planner.goals_completed == 0 and np.allclose(planner.q, a)
    _run(planner, 0.2)
    assert planner.goals_completed == 1


def _multi_goal_planner() -> Planner:
    planner = Planner(q0=np.zeros(7))
    rng = np.random.default_rng(7)
    for _ in range(4):
        planner.push_goal(rng.uniform(-0.3, 0.3, 7), dwell=0.13)
    return planner


@pytest.mark.parametrize("scenario", ["nominal", "slow", "protective", "stopping"])
def test_preview_matches_the_executed_trajectory(scenario):
    planner = _multi_goal_planner()
    planner.advance(137)
    if scenario == "slow":
        planner.set_speed_scale(0.42)
    elif scenario == "protective":
        planner.protective_stop(0.6)
    elif scenario == "stopping":
        planner.set_speed_scale(0.0)
    times = 0.04 * np.arange(1, 101)  # 4 s: across goal ends, dwells and the stop's hold
    preview = planner.preview(times)
    q, _, _ = _run(planner, 4.0)
    executed = q[np.rint(times / DT).astype(int) - 1]
    assert np.abs(preview - executed).max() < 1e-9
    assert np.ptp(executed, axis=0).max() > (0.0 if scenario == "stopping" else 0.1)



@pytest.mark.parametrize("kind", ["goal", "stop", "pstop"])
def test_compiled_sampling_gives_ruckigs_numbers(kind):
    # The planner samples trajectories it has seen before with a compiled copy of
    # Trajectory.at_time: it must give exactly ruckig's numbers, brake pre-trajectories,
    # unsynchronised joints (pstop), times on phase boundaries and past a joint's own
    # profile included.
    from hrc_env.planner import _sample_pva

    planner, rng = Planner(), np.random.default_rng(3)
    braked = 0
    for _ in range(30):
        q = rng.uniform(-1.0, 1.0, 7)
        qd = rng.uniform(-1.5, 1.5, 7) * np.asarray(planner.config.max_velocity)
        qdd = rng.uniform(-0.5, 0.5, 7) * np.asarray(planner.config.max_acceleration)
        target = tuple(rng.uniform(-1.0, 1.0, 7)) if kind == "goal" else None
        traj = planner._solve(kind, (tuple(q), tuple(qd), tuple(qdd)), target, scale=0.5)
        assert traj.pieces() is None  # first use: ruckig's own at_time
        table = traj.pieces()
        braked += table[:, 0].max() > 0
        phase_ends = table[:, 2:9].ravel() + table[:, :1].repeat(7, axis=1).ravel()
        times = np.r_[rng.uniform(0.0, traj.duration, 40), 0.0, table[:, 1], phase_ends]
        times = np.sort(times[times < traj.duration])  # the samplers stop at the end
        got = np.empty((len(times), 3, 7))
        _sample_pva(table, times, got)
        assert np.array_equal(got, np.array([traj.at_time(t) for t in times]))
    if kind == "goal":  # over-limit start velocities: brake pre-trajectories exercised
        assert braked > 0


def test_preview_continues_into_following_goals_and_leaves_the_state_alone():
    planner = _multi_goal_planner()
    state = (planner.q.copy(), planner.status)
    first = planner.active_goal
    ends_at = planner.duration(np.zeros(7), first.q)
    preview = planner.preview([ends_at + first.dwell / 2, ends_at + first.dwell + 0.3])
    assert np.allclose(preview[0], first.q)  # dwelling at the first goal
    assert not np.allclose(preview[1], first.q)  # already on the way to the second
    assert np.array_equal(planner.q, state[0]) and planner.status == state[1]


def test_preview_of_a_hypothetical_stop_ends_at_rest():
    planner = Planner()
    _cruise(planner)
    times = np.linspace(0.0, 2.0, 51)
    stop = planner.preview(times, speed_scale=0.0)
    assert np.allclose(stop[-1], stop[-2]) and not np.allclose(stop[0], stop[5])
    assert planner.mode is Mode.MOVING  # unchanged


def test_duration_matches_execution():
    planner = Planner()
    goal = np.array([0.3, 0.2, -0.1, -0.5, 0.0, 0.4, 0.0])
    expected = planner.duration(np.zeros(7), goal, speed_scale=0.6)
    planner.set_speed_scale(0.6)
    planner.push_goal(goal)
    steps = 0
    while planner.goals_completed == 0:
        planner.advance(1)
        steps += 1
    assert steps * DT == pytest.approx(expected, abs=DT)


def test_replans_only_when_the_command_changes():
    planner = Planner()
    planner.push_goal(np.full(7, 0.4))
    replans = planner.status.replans
    for s in (0.8, 0.8001, 0.8049, 0.8):  # same effective scale (rounded to 0.01)
        planner.set_speed_scale(s)
        planner.advance(5)
    assert planner.status.replans == replans + 1


# ----------------------------------------------------------------- ruckig errors -> safe stop
def test_ruckig_error_while_moving_falls_back_to_a_safe_stop():
    # Velocity limits of 1e-5 of nominal: ruckig's trajectory is too long (ErrorTrajectoryDuration).
    planner = Planner(PlannerConfig(min_speed_scale=1e-6, speed_quantum=0.0))
    planner.push_goal(np.full(7, 1.0))
    before = planner.advance(500).q[-3:]
    planner.set_speed_scale(1e-5)  # must not raise
    status = planner.status
    assert status.mode is Mode.FAULT and status.errors == 1 and "ruckig" in status.last_error
    q, qd, _ = _run(planner, 2.0, step=1)
    _check_limits(q, np.asarray(CFG.stop_acceleration), np.asarray(CFG.stop_jerk), before)
    assert np.allclose(qd[-1], 0.0) and planner.is_stopped
    assert planner.preview(0.04 * np.arange(1, 26)).shape == (25, 7)
    planner.set_speed_scale(1.0)  # a new command: the planner retries and recovers
    _run(planner, 5.0)
    assert planner.goals_completed == 1 and planner.mode is Mode.IDLE


def test_ruckig_error_in_the_fallback_holds_position():
    planner = Planner()
    # A measured speed far beyond the limits: ruckig fails on the stop and on the fallback stop.
    planner.reset(np.zeros(7), qd=np.full(7, 1e6))
    status = planner.status
    assert status.mode is Mode.FAULT and status.errors == 2 and "holding" in status.last_error
    ref = planner.advance(20)
    assert np.all(ref.q == 0.0) and np.all(ref.qd == 0.0) and np.all(ref.qdd == 0.0)
    planner.push_goal(np.full(7, 0.5))  # a new command from rest plans normally
    _run(planner, 4.0)
    assert planner.goals_completed == 1


# ----------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs",
    [
        {"control_period": 0.0},
        {"velocity_fraction": 1.5},
        {"velocity_fraction": float("nan")},
        {"max_acceleration": (1.0,) * 6},
        {"max_jerk": (-1.0,) * 7},
        {"max_velocity": (0.0,) * 7},
        {"stop_acceleration": (0.1,) * 7},  # below the nominal acceleration
        {"protective_hold": -1.0},
        {"min_speed_scale": 0.0},
        {"joint_range": ((1.0, -1.0),) * 7},
    ],
)
def test_bad_config_is_rejected(kwargs):
    with pytest.raises(ConfigError, match="PlannerConfig"):
        PlannerConfig(**kwargs)


def test_bad_commands_are_rejected_with_clear_errors():
    planner = Planner()
    with pytest.raises(ConfigError, match="shape"):
        planner.push_goal(np.zeros(6))
    with pytest.raises(ConfigError, match="finite"):
        planner.push_goal([np.nan] + [0.0] * 6)
    with pytest.raises(ConfigError, match="joint 2 .* outside its range"):
        planner.push_goal([0.0, 2.5, 0, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match="dwell"):
        planner.push_goal(np.zeros(7), dwell=-1.0)
    for bad in (1.5, -0.1, float("nan")):
        with pytest.raises(ConfigError, match=r"\[0, 1\]"):
            planner.set_speed_scale(bad)
    with pytest.raises(ConfigError, match="non-decreasing"):
        planner.preview([0.5, 0.1])
    with pytest.raises(ConfigError, match="n_substeps"):
        planner.advance(0)
    with pytest.raises(ConfigError, match="hold_s"):
        planner.protective_stop(float("inf"))
    with pytest.raises(ConfigError, match="PlannerConfig"):
        Planner(config={"control_period": 0.002})
    with pytest.raises(ConfigError, match="speed scale"):
        planner.duration(np.zeros(7), np.ones(7), speed_scale=0.0)


def test_duration_raises_planner_error_when_ruckig_fails():
    planner = Planner(PlannerConfig(min_speed_scale=1e-6, speed_quantum=0.0))
    with pytest.raises(PlannerError, match="ruckig"):
        planner.duration(np.zeros(7), np.ones(7), speed_scale=1e-5)
