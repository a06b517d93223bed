"""The scripted pick-and-place: IK waypoints, cycle timing at different speeds, phases, preview."""

from __future__ import annotations

import numpy as np
import pytest

from hrc_env.errors import ConfigError
from hrc_env.planner import Mode
from hrc_env.robot import JOINT_RANGE
from hrc_env.task import PickPlaceTask, RobotProgram, TaskConfig
from hrc_env.workcell import DEFAULT_WORKCELL

SUBSTEPS = 20
STEP = 0.04  # env step: 20 substeps of 2 ms


@pytest.fixture(scope="module")
def program() -> RobotProgram:
    return RobotProgram()


def _run_until(program: RobotProgram, speed: float, seconds: float) -> list:
    """Advance at ``speed`` for ``seconds``; return (time, cycles, phase) after each step."""
    log = []
    for _ in range(int(round(seconds / STEP))):
        program.advance(speed, SUBSTEPS)
        log.append((program.time, program.cycles_completed, program.phase, program.cycle_progress))
    return log


def test_waypoints_put_the_tool_at_the_locations_pointing_down(program):
    task, robot = program.task, program.task.robot
    top = DEFAULT_WORKCELL.table_top
    cfg = task.config
    expected = {
        "supply": (*cfg.supply_position, top + cfg.grasp_height),
        "above_supply": (*cfg.supply_position, top + cfg.approach_height),
        "bay": (*DEFAULT_WORKCELL.bay_position, top + cfg.grasp_height),
        "above_bay": (*DEFAULT_WORKCELL.bay_position, top + cfg.approach_height),
    }
    for name, position in expected.items():
        q = task.waypoints[name].q
        pose = robot.flange_pose(q)
        assert np.linalg.norm(pose[:3, 3] - position) < 1e-3, name
        assert pose[:3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.999, name  # tool axis down
        assert np.all(q >= JOINT_RANGE[:, 0]) and np.all(q <= JOINT_RANGE[:, 1]), name


def test_full_speed_cycle_time_and_cycle_count(program):
    program.reset()
    cycle = program.cycle_time
    assert 6.0 <= cycle <= 12.0
    log = _run_until(program, 1.0, 2.5 * cycle)
    times = np.array([entry[0] for entry in log])
    cycles = np.array([entry[1] for entry in log])
    first_done = times[np.argmax(cycles >= 1)]
    assert first_done == pytest.approx(cycle, abs=STEP + 1e-9)
    assert cycles[-1] == 2
    # Cycles are counted when the robot is back above the supply point, each exactly once.
    assert set(np.diff(cycles)) <= {0, 1}


def test_phases_follow_the_cycle_in_order_and_progress_is_monotone(program):
    program.reset()
    log = _run_until(program, 1.0, 1.1 * program.cycle_time)
    names = [entry[2].name for entry in log]
    order = [n for i, n in enumerate(names) if i == 0 or n != names[i - 1]]
    assert order == ["pick", "lift", "transfer", "place", "retreat", "return", "pick"]
    progress = np.array([entry[3] for entry in log])
    assert np.all(np.diff(progress) >= 0.0)
    assert progress[-1] == pytest.approx(1.1, abs=0.03)
    fractions = np.array([entry[2].progress for entry in log])
    assert 0.0 <= fractions.min() and fractions.max() <= 1.0


def test_half_speed_is_slower(program):
    program.reset()
    log = _run_until(program, 0.5, 1.1 * program.cycle_time)
    assert log[-1][1] == 0  # not yet one cycle at half speed
    log += _run_until(program, 0.5, 1.3 * program.cycle_time)
    cycles = np.array([entry[1] for entry in log])
    t_half = log[int(np.argmax(cycles >= 1))][0]
    # Motion at half the velocity limit; dwells unchanged.
    assert 1.3 * program.cycle_time < t_half < 2.0 * program.cycle_time


def test_speed_zero_stands_still(program):
    program.reset()
    q0 = program.q
    _run_until(program, 0.0, 2.0)
    assert np.array_equal(program.q, q0) and np.all(program.qd == 0.0)
    assert program.is_stopped and program.cycles_completed == 0
    assert program.cycle_progress == 0.0


def test_stop_mid_segment_and_resume(program):
    program.reset()
    _run_until(program, 1.0, 0.5)
    _run_until(program, 0.0, 1.0)
    q_stop = program.q
    _run_until(program, 0.0, 0.5)
    assert np.array_equal(program.q, q_stop) and program.is_stopped
    _run_until(program, 1.0, program.cycle_time)
    assert not program.is_stopped and program.cycles_completed == 1


def test_preview_continues_across_segment_ends(program):
    program.reset()
    # Run into the grasp dwell at the supply point; the preview must show the lift after it.
    while not (program.phase.name == "pick" and program.planner.arrived):
        program.advance(1.0, SUBSTEPS)
    times = STEP * np.arange(1, 26)  # the detector's 25 times, 0.04..1.0 s
    plan = program.preview(times)
    lift_q = program.task.waypoints["above_supply"].q
    assert np.allclose(plan[0], program.task.waypoints["supply"].q)
    assert np.abs(plan[-1] - plan[0]).max() > 1e-3  # moving again within the second
    assert np.abs(plan[-1] - lift_q).max() < np.abs(plan[0] - lift_q).max()
    executed = []
    for _ in times:
        executed.append(program.advance(1.0, SUBSTEPS).q[-1])
    assert np.abs(np.array(executed) - plan).max() < 1e-9


def test_protective_stop_through_the_program(program):
    program.reset()
    _run_until(program, 1.0, 1.0)
    program.protective_stop(1.0)
    assert program.in_protective_stop
    _run_until(program, 1.0, 0.6)  # speed commands are ignored while it holds
    assert program.is_stopped and 0.0 < program.protective_stop_remaining < 1.0
    _run_until(program, 1.0, 1.0)
    assert not program.in_protective_stop
    assert program.status.mode in (Mode.MOVING, Mode.DWELLING)  # back on its cycle
    assert program.planner_status == "ok"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"supply_position": (0.6, 0.0)}, "on the bench"),
        ({"supply_position": (np.nan, 0.0)}, "on the bench"),
        ({"approach_height": 0.02, "grasp_height": 0.05}, "approach_height"),
        ({"grasp_dwell": -1.0}, "grasp_dwell"),
        ({"ik_seed": (0.0,) * 6}, "ik_seed"),
    ],
)
def test_bad_task_config_is_rejected(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        PickPlaceTask(TaskConfig(**kwargs))


def test_unreachable_location_names_the_waypoint():
    # The bench corner next to the robot base: too close for the arm with the tool pointing down.
    with pytest.raises(ConfigError, match="waypoint 'above_supply'"):
        PickPlaceTask(TaskConfig(supply_position=(0.40, 0.05)))
