"""The verified (failsafe) shield and the seams it stands on: contracts that a mutation breaks.

Each contract test here failed on a mutation that left the rest of the suite green: checking
the current plan instead of the requested one, observing the last frame instead of the
forecast, a constant time-to-collision observation, and ``substeps`` running the robot off
operator time.
"""

from __future__ import annotations

import numpy as np
import pytest

import hrc_env  # noqa: F401  (registers the env)
from hrc_env.config import EnvConfig
from hrc_env.env import ChicoHRCEnv
from hrc_env.errors import ConfigError
from hrc_env.motion import Motion, load
from hrc_env.planner import PlannerConfig
from hrc_env.robot import Iiwa14
from hrc_env.safety.failsafe import FailsafeShield, PathMemory
from hrc_env.safety.layer import SafetyInput
from hrc_env.safety.shield import ShieldConfig
from hrc_env.skeleton import NUM_JOINTS, NUM_LIMBS
from hrc_env.task import RobotProgram
from hrc_env.workcell import DEFAULT_WORKCELL

TIMES = 0.04 * np.arange(1, 26)
FULL = np.ones(1, np.float32)
STOP = np.zeros(1, np.float32)  # action_mode="reverse": 0 is the jerk-limited stop


def pose_at(point: np.ndarray) -> np.ndarray:
    """``(15, 3)`` a standing operator pose whose right wrist is at ``point``."""
    base = load("procedural:hammer:0").positions[0]
    return base + (np.asarray(point) - base[11])


def shield_and_program(**cfg):
    robot = Iiwa14(DEFAULT_WORKCELL.robot_base_transform())
    program = RobotProgram(robot=robot)
    config = ShieldConfig(**cfg)
    margins = np.zeros((len(TIMES), NUM_LIMBS))
    return FailsafeShield(config, robot, TIMES, margins), program, robot


def tool_point(robot, q) -> np.ndarray:
    return robot.flange_pose(q)[:3, 3]


# ---------------------------------------------------------------------------------- contracts
def cluster(point) -> np.ndarray:
    """``(25, 15, 3)`` a forecast of every joint at ``point``: limb capsules become spheres."""
    return np.broadcast_to(np.asarray(point, dtype=float), (25, NUM_JOINTS, 3)).copy()


def test_the_verified_shield_checks_the_requested_plan():
    """Its nominal verdict is the clearance of "the request for one step, then brake", not of
    the plan in force (here: slowed to 0.25)."""
    shield, program, robot = shield_and_program()
    program.advance(1.0, 20 * 50)
    program.advance(0.25, 20 * 25)
    tip = tool_point(robot, program.q)
    ahead = tool_point(robot, program.preview([0.5], 1.0)[0])
    forecast = cluster(tip + 0.8 * (ahead - tip) / np.linalg.norm(ahead - tip))
    command = shield.decide(forecast, 1.0, program)
    requested = shield.check(forecast, shield._go_then_brake(program, 1.0)[None]).clearance[0]
    current = shield.check(forecast, program.preview(TIMES)[None]).clearance[0]
    assert command.mode == "nominal" and command.speed_cap == 1.0
    assert command.clearance == requested and requested != current


def test_the_threshold_shield_checks_the_requested_plan():
    """The resume contract: the plan checked is the agent's request, not the shield's current
    slowdown or stop, so a stopped robot resumes exactly when its requested motion is clear."""
    env = ChicoHRCEnv(motion="procedural:place-lp:101", safety="forecast",
                      forecaster="oracle", shield=ShieldConfig(kind="threshold"))
    env.reset(seed=0)
    checked = []
    preview = env.program.preview

    def spy(times, speed_scale=None):
        checked.append(speed_scale)
        return preview(times, speed_scale)

    env.program.preview = spy
    for k in range(300):
        action = np.array([0.2 if k % 2 else 1.0], np.float32)
        checked.clear()
        *_, info = env.step(action)
        assert checked[0] == pytest.approx(action[0])  # the decision: the request
        assert checked[1] is None  # the observation: the plan in force
    assert env.safety.pipeline.shield.stats.interventions >= 1


def oracle_env(motion, **kwargs):
    return ChicoHRCEnv(motion=motion, safety="forecast", forecaster="oracle", **kwargs)


def test_forecast_observation_is_the_next_frames_not_the_last_one():
    motion = load("procedural:place-lp:101")
    env = oracle_env(motion, operator={"turn_taking": "scripted"})  # one frame per step
    env.reset(seed=0)
    rot, origin = env._base[:3, :3], env._base[:3, 3]
    sl = env.observation_structure["forecast"]
    for _ in range(30):
        obs, *_ = env.step(FULL)
    t = env.operator.frame
    observed = obs[sl].reshape(25, NUM_JOINTS, 3)
    truth = (motion.positions[t + 1:t + 26] - origin) @ rot
    np.testing.assert_allclose(observed, truth, atol=1e-5)
    assert not np.allclose(observed[0], (motion.positions[t] - origin) @ rot, atol=1e-3)


def test_time_to_collision_observation_follows_the_forecast():
    env = oracle_env("procedural:place-lp:101", shield=ShieldConfig(kind="threshold"))
    env.reset(seed=0)
    sl = env.observation_structure["time_to_collision"]
    seen = []
    for _ in range(400):
        obs, *_, info = env.step(FULL)
        ttc = float(obs[sl][0])
        if info["forecast_alarm"]:
            assert ttc == pytest.approx(info["time_to_collision_s"], abs=1e-6)
            seen.append(ttc)
        else:
            assert ttc == -1.0
    assert len(seen) > 5 and 0.0 < min(seen) < 1.0


@pytest.mark.parametrize("substeps", [20, 40])
def test_the_robot_runs_on_operator_time_at_any_substeps(substeps):
    env = ChicoHRCEnv(motion="procedural:span_light:1", substeps=substeps)
    env.reset(seed=0)
    for _ in range(25):
        env.step(FULL)
    assert env.program.time == pytest.approx(25 * 0.04)
    assert env.scene.data.time == pytest.approx(25 * 0.04)
    assert env.scene.model.opt.timestep == pytest.approx(0.04 / substeps)


def test_inconsistent_time_settings_fail_at_construction():
    with pytest.raises(ConfigError, match="control_period"):
        EnvConfig(substeps=40, planner=PlannerConfig(control_period=0.002))
    with pytest.raises(ConfigError, match="whole number of physics timesteps"):
        EnvConfig(frame_dt=0.041)
    with pytest.raises(ConfigError, match="observes 10 frames"):
        ChicoHRCEnv(safety="forecast", forecaster="zero_velocity", history=8)


def test_forecasters_get_a_read_only_copy_of_the_history():
    class Meddler:
        def predict(self, past):
            assert not past.flags.writeable
            return np.repeat(np.array(past)[:, -1:], 25, axis=1)

    motion = load("procedural:span_light:1")
    before = motion.positions.copy()
    env = ChicoHRCEnv(motion=motion, safety="forecast", forecaster=Meddler(),
                      shield=ShieldConfig(kind="threshold"))
    env.reset(seed=0)
    for _ in range(5):
        env.step(FULL)
    np.testing.assert_array_equal(env.motion.positions, before)


# ---------------------------------------------------------------------------- the shield
def test_layer_interface_is_one_way():
    inp = SafetyInput(np.zeros((10, NUM_JOINTS, 3)), np.zeros(7), np.zeros(7), 1.0)
    assert inp.operator_now.shape == (NUM_JOINTS, 3)
    with pytest.raises(AttributeError):
        inp.requested = 0.5  # frozen


def test_check_is_one_batched_call_and_matches_single_checks():
    shield, program, robot = shield_and_program()
    program.advance(1.0, 20 * 10)
    forecast = np.repeat(pose_at(tool_point(robot, program.q) + [0, -0.4, 0])[None], 25, 0)
    plans = np.stack([shield._go_then_brake(program, s) for s in (1.0, 0.5, 0.0)])
    batched = shield.check(forecast, plans).clearance
    single = [shield.check(forecast, p[None]).clearance[0] for p in plans]
    np.testing.assert_allclose(batched, single, atol=1e-12)
    assert batched[2] >= batched[0] - 1e-9  # braking now never ends closer than going on


def test_go_then_brake_runs_one_step_at_the_speed_then_stops():
    shield, program, _ = shield_and_program()
    program.advance(1.0, 20 * 25)
    plan = shield._go_then_brake(program, 0.5)
    np.testing.assert_allclose(plan[0], program.branch().command(0.5).sample([0.04])[0])
    assert np.allclose(plan[-1], plan[-2], atol=1e-9)  # at rest by the end of the horizon


def test_path_memory_targets_lie_back_along_the_path():
    mem = PathMemory(100)
    mem.reset(np.zeros(7))
    for k in range(1, 11):
        mem.record(np.full(7, 0.01 * k))
    targets, index = mem.targets((0.025, 0.05, 5.0))
    np.testing.assert_allclose(targets[:, 0], [0.07, 0.05, 0.0])
    mem.truncate(int(index[0]))
    assert len(mem) == 8


def episode(motion, steps, **kwargs):
    env = ChicoHRCEnv(motion=motion, **kwargs)
    env.reset(seed=0)
    refs, modes, infos = [], [], []
    advance = env.program.advance

    def recording(speed, n):
        ref = advance(speed, n)
        refs.append(ref)
        return ref

    env.program.advance = recording
    for _ in range(steps):
        *_, info = env.step(FULL)
        modes.append(info["safety_mode"])
        infos.append(info)
    return env, refs, modes, infos


def assert_within_limits(env, refs) -> None:
    """Differentiate the executed references: velocity, acceleration and jerk within limits."""
    cfg = env.program.planner.config
    q = np.concatenate([r.q for r in refs])
    dt = cfg.control_period
    qd, qdd = np.diff(q, axis=0) / dt, np.diff(q, n=2, axis=0) / dt ** 2
    jerk = np.diff(q, n=3, axis=0) / dt ** 3
    assert np.all(np.abs(qd) <= cfg.nominal_velocity * 1.001 + 1e-6)
    assert np.all(np.abs(qdd) <= np.asarray(cfg.stop_acceleration) * 1.01 + 1e-3)
    assert np.all(np.abs(jerk) <= np.asarray(cfg.stop_jerk) * 1.05 + 1.0)


@pytest.mark.parametrize("stop_limits", ["nominal", "protective"])
def test_verified_shield_keeps_the_planner_limits_through_slowdowns_and_stops(stop_limits):
    """Also when its fallback brake (and so every stop it commands) uses the stop limits."""
    env, refs, modes, infos = episode("procedural:place-lp:101", 500, safety="forecast",
                                      forecaster="oracle",
                                      planner=PlannerConfig(stop_limits=stop_limits),
                                      operator={"turn_taking": "scripted"})  # it meets the robot
    # (with the harder brake the shield can wait longer, and here it never needs to slow)
    assert {"slow", "stop"} <= set(modes) if stop_limits == "nominal" else "stop" in modes
    assert_within_limits(env, refs)
    # It only slows or backs off relative to the request, and reports its decision.
    for info in infos:
        assert info["speed_scale"] <= info["speed_command"] + 1e-12
        assert info["safety_mode"] in ("nominal", "slow", "stop", "retreat")
        if info["safety_mode"] == "nominal":
            assert info["safety_clearance_m"] > 0.0
    assert infos[-1]["moving_collisions"] == 0


def reach(body: np.ndarray, target: np.ndarray, frames: int) -> np.ndarray:
    """``(frames, 15, 3)``: ``body`` stands still while its right wrist moves in a straight
    line to ``target`` (the elbow halfway, 5 cm below the line)."""
    out = np.repeat(body[None], frames, axis=0)
    s = np.linspace(0.0, 1.0, frames)[:, None]
    wrist = body[11] + s * (target - body[11])
    out[:, 11] = wrist
    out[:, 10] = 0.5 * (body[9] + wrist) - np.array([0.0, 0.0, 0.05])
    return out


def test_backing_off_clears_an_operator_who_reaches_for_the_parked_arm():
    """The agent stops the robot as it lowers a part into the bay; then the operator's hand
    moves slowly (10 cm/s) to where the stopped robot's tool is. The threshold shield stays
    put and is touched at
    once; the verified shield backs off along the robot's path and is not."""
    body = pose_at(np.array([0.3, -0.6, 1.0]))  # standing off the bench, out of the robot's way
    probe = ChicoHRCEnv(motion="procedural:span_light:1")
    probe.reset(seed=0)
    run_steps = 0
    while probe.program.phase.name != "place" or probe.program.planner.arrived:
        probe.step(FULL)
        run_steps += 1
    run_steps += 10  # the robot is on its way down into the bay when the agent stops it

    def run(kind, motion):
        env = ChicoHRCEnv(motion=motion, safety="forecast", forecaster="oracle",
                          shield=ShieldConfig(kind=kind))
        env.reset(seed=0)
        seps, modes, info, refs = [], [], {}, []
        advance = env.program.advance
        env.program.advance = lambda speed, n: refs.append(advance(speed, n)) or refs[-1]
        for k in range(motion.num_frames - 11):
            *_, info = env.step(FULL if k < run_steps else STOP)
            seps.append(info["min_separation_m"])
            modes.append(info["safety_mode"])
        assert_within_limits(env, refs)  # through the back-off too
        return env, min(seps[run_steps:]), modes, info

    still = Motion(np.repeat(body[None], run_steps + 20, axis=0),
                   np.ones((run_steps + 20, NUM_JOINTS), bool), source="still")
    env, *_ = run("threshold", still)
    tool = env.robot.link_capsules(env.program.q)[-1].mean(axis=0)  # the parked tool
    dist = np.linalg.norm(tool - body[11])
    frames = int(dist / 0.1 * 25)
    assert dist > 0.5
    positions = np.concatenate([np.repeat(body[None], run_steps + 20, axis=0),
                                reach(body, tool, frames),
                                np.repeat(reach(body, tool, 2)[-1:], 40, axis=0)])
    motion = Motion(positions, np.ones((len(positions), NUM_JOINTS), bool), source="reach-in")
    _, held, _, _ = run("threshold", motion)
    _, backed, modes, info = run("verified", motion)
    assert held <= 0.0  # the stopped robot is touched
    assert "retreat" in modes and backed > 0.0 and info["collisions"] == 0


def test_touching_the_fixed_base_is_not_a_moving_collision():
    """An operator appearing at the robot's base while the arm moves: a collision, but not one
    of a moving robot part; appearing at the moving tool instead is one."""
    probe = ChicoHRCEnv(motion="procedural:span_light:1")
    probe.reset(seed=0)
    for _ in range(30):
        probe.step(FULL)
    caps = probe.robot.link_capsules(probe.program.q)
    assert np.abs(probe.scene.robot_qd).max() > 0.05  # the arm is moving

    def appear_at(point):
        far = np.broadcast_to(np.array([0.0, -3.0, 1.0]), (30 + 10, NUM_JOINTS, 3))
        near = np.broadcast_to(point, (20, NUM_JOINTS, 3))
        positions = np.concatenate([far, near])
        env = ChicoHRCEnv(motion=Motion(positions, np.ones((60, NUM_JOINTS), bool), source="x"))
        env.reset(seed=0)
        for _ in range(31):
            *_, info = env.step(FULL)
        return info

    at_base = appear_at(caps[0].mean(axis=0))
    assert at_base["collisions"] == 1 and at_base["closest_link"] == "base"
    assert at_base["moving_collisions"] == 0
    at_tool = appear_at(caps[-1].mean(axis=0))
    assert at_tool["collisions"] == 1 and at_tool["moving_collisions"] == 1


def test_a_contact_moves_only_if_a_joint_between_the_base_and_its_link_turns(monkeypatch):
    """A touched link counts as moving only when a joint between the base and it turns: with
    only the wrist turning, a touch of the upper arm is contact with a stopped robot part, and
    a touch of the tool is a moving collision."""
    from types import SimpleNamespace

    env = ChicoHRCEnv(motion=still_motion(pose_at(FAR), 40))
    env.reset(seed=0)
    frames = [c.frame for c in env.robot.capsules]
    upper, tool = frames.index(2), len(frames) - 1
    qd = np.zeros(7)
    monkeypatch.setattr(type(env.scene), "robot_qd", property(lambda self: qd))
    qd[5] = 0.5  # the wrist alone turns
    env._separation = SimpleNamespace(index_b=upper, distance=0.0)
    assert not env._contact_moving()
    env._separation = SimpleNamespace(index_b=tool, distance=0.0)
    assert env._contact_moving()
    qd[1] = 0.5  # and the shoulder
    env._separation = SimpleNamespace(index_b=upper, distance=0.0)
    assert env._contact_moving()


@pytest.mark.parametrize("away_frames, events", [(10, 1), (40, 2)])
def test_touches_within_the_protective_stop_hold_are_one_collision(away_frames, events):
    """An operator touching the parked tool for 0.2 s, away for ``away_frames``, then back:
    back within the protective stop's hold (1 s) it is the same collision event, later a new
    one; resting on the arm is one event, not one per frame."""
    probe = ChicoHRCEnv(motion=still_motion(pose_at(FAR), 40))
    probe.reset(seed=0)
    tool = probe.robot.link_capsules(probe.program.q)[-1].mean(axis=0)
    far = np.broadcast_to(FAR, (10, NUM_JOINTS, 3))
    near = np.broadcast_to(tool, (5, NUM_JOINTS, 3))
    positions = np.concatenate([far, near, np.broadcast_to(FAR, (away_frames, NUM_JOINTS, 3)),
                                near, far, far])
    motion = Motion(positions, np.ones((len(positions), NUM_JOINTS), bool), source="touches")
    env, _, infos = agent_episode([0.0] * (len(positions) - 12), motion)
    assert sum(i["min_separation_m"] <= 0.0 for i in infos) >= 8  # both touches happened
    assert infos[-1]["collisions"] == events and infos[-1]["moving_collisions"] == 0


def test_the_cost_charges_contact_and_near_misses_and_with_moving_only_spares_a_parked_arm():
    """The operator touches the parked tool: each touching step costs 1 (contact, not also a
    near miss), each step within ``near_contact_distance`` but apart costs
    ``near_contact_cost``; with ``cost_moving_only`` a parked arm costs nothing, while a touch of
    the moving tool still costs 1."""
    probe = ChicoHRCEnv(motion=still_motion(pose_at(FAR), 40))
    probe.reset(seed=0)
    tool = probe.robot.link_capsules(probe.program.q)[-1].mean(axis=0)
    start = tool + np.array([0.0, -0.5, 0.0])  # half a metre off, then a 1.2 s approach
    path = start + np.linspace(0.0, 1.0, 30)[:, None] * (tool - start)
    approach = np.repeat(path[:, None], NUM_JOINTS, axis=1)
    far = np.broadcast_to(FAR, (10, NUM_JOINTS, 3))
    positions = np.concatenate([far, approach, approach[-1:].repeat(5, axis=0), far, far])
    motion = Motion(positions, np.ones((len(positions), NUM_JOINTS), bool), source="touch")
    reward = {"near_contact_cost": 0.25}
    steps = len(positions) - 12
    _, _, infos = agent_episode([0.0] * steps, motion, reward=reward)
    touching = [i for i in infos if i["min_separation_m"] <= 0.0]
    close = [i for i in infos if 0.0 < i["min_separation_m"] < 0.10]
    assert touching and all(i["cost"] == 1.0 and i["cost_near"] == 0.0 for i in touching)
    assert close and all(i["cost"] == 0.25 and i["cost_near"] == 1.0 for i in close)
    _, _, spared = agent_episode([0.0] * steps, motion,
                                 reward={**reward, "cost_moving_only": True})
    assert sum(i["cost_contact"] for i in spared) == len(touching)
    assert all(i["cost"] == 0.0 for i in spared)

    probe = ChicoHRCEnv(motion=still_motion(pose_at(FAR), 60))
    probe.reset(seed=0)
    for _ in range(30):
        probe.step(FULL)
    moving_tool = probe.robot.link_capsules(probe.program.q)[-1].mean(axis=0)
    positions = np.concatenate([np.broadcast_to(FAR, (40, NUM_JOINTS, 3)),
                                np.broadcast_to(moving_tool, (20, NUM_JOINTS, 3))])
    _, _, hit = agent_episode([1.0] * 31, Motion(positions, np.ones((60, NUM_JOINTS), bool),
                                                 source="x"), reward={"cost_moving_only": True})
    assert hit[-1]["moving_collisions"] == 1 and hit[-1]["cost"] == 1.0


# ---------------------------------------------------------------------- the agent backs off
FAR = np.array([0.3, -3.0, 1.0])  # an operator well away from the robot


def agent_episode(actions, motion, **kwargs):
    """Step ``actions`` (speed commands) on ``motion``; the env, executed references, infos."""
    env = ChicoHRCEnv(motion=motion, **kwargs)
    env.reset(seed=0)
    refs, infos = [], []
    advance = env.program.advance
    env.program.advance = lambda speed, n: refs.append(advance(speed, n)) or refs[-1]
    for a in actions:
        *_, info = env.step(np.array([a], np.float32))
        infos.append(info)
    return env, refs, infos


def still_motion(body, frames):
    return Motion(np.repeat(body[None], frames, axis=0), np.ones((frames, NUM_JOINTS), bool),
                  source="still")


def test_a_negative_speed_command_retraces_the_executed_path_within_limits():
    """Forward 4 s (into the transfer to the bay), back at full speed 1 s, forward again: the
    robot retraces its own path (every configuration it backs through lies on the path it came
    along), cycle progress is not paid twice, and the limits hold through both reversals."""
    actions = [1.0] * 100 + [-1.0] * 25 + [1.0] * 100
    env, refs, infos = agent_episode(actions, still_motion(pose_at(FAR), 240))
    assert infos[99]["speed_scale"] == 1.0
    q = np.concatenate([r.q for r in refs])
    n = env.config.substeps
    forward, back = q[: 100 * n], q[100 * n: 125 * n]
    # After the jerk-limited turn-around (0.4 s, overshooting the last forward point by up to
    # 0.04 rad), it moves along the path it came along (rad, largest joint;
    # chords between targets 0.1 rad of path apart).
    off_path = np.abs(back[10 * n:, None] - forward[None]).max(axis=2).min(axis=1)
    assert off_path.max() < 0.01
    assert np.abs(back[-1] - forward[-1]).max() > 0.15  # it really backed off ...
    nearest = np.abs(back[-1] - forward).max(axis=1).argmin()
    assert nearest < 100 * n - 10 * n  # ... to where it was more than 0.4 s earlier
    assert all(i["speed_scale"] < 0 for i in infos[101:125])
    progress = [i["reward_progress"] for i in infos]
    # Nothing is paid from the turn-around until it is back where it turned (the same ground).
    assert min(progress) >= 0.0 and sum(progress[104:145]) == 0.0
    assert sum(progress[145:]) > 0.0  # forward again: the cycle goes on
    assert_within_limits(env, refs)


def test_the_verified_shield_lets_a_clear_back_off_run_and_blocks_one_into_the_operator():
    """The robot runs 2 s and is told to back off for 2 s. With the operator away the back-off
    runs as requested. With an operator appearing 0.4 s into the back-off, hand on the path the
    robot came along (where the tool was at 0.6 s), the unshielded back-off hits the operator
    while moving; the verified shield, which sees it coming, does not."""
    actions = [1.0] * 50 + [-1.0] * 50
    probe, _, _ = agent_episode(actions[:15], still_motion(pose_at(FAR), 120))
    tool = probe.robot.link_capsules(probe.program.q)[-1].mean(axis=0)
    away = still_motion(pose_at(FAR), 70).positions
    hand = np.repeat(pose_at(tool + np.array([0.0, 0.0, 0.04]))[None], 50, axis=0)
    on_path = Motion(np.concatenate([away, hand]), np.ones((120, NUM_JOINTS), bool),
                     source="hand-on-path")

    _, _, clear = agent_episode(actions, still_motion(pose_at(FAR), 120), safety="forecast",
                                forecaster="oracle")
    assert all(i["speed_scale"] < 0 and i["safety_mode"] == "nominal" for i in clear[52:70])
    _, _, unshielded = agent_episode(actions, on_path)
    assert unshielded[-1]["moving_collisions"] >= 1
    env, refs, shielded = agent_episode(actions, on_path, safety="forecast", forecaster="oracle")
    assert shielded[-1]["moving_collisions"] == 0
    assert_within_limits(env, refs)


def test_compiled_verdict_minima_follow_their_definitions():
    """The check's moving frames are those from which the plan still moves to the horizon's end
    (the last frame: whether it moved into it); clearance, parked and settled are the minima
    over the moving frames, the resting ones and the first ``settle`` resting ones."""
    from hrc_env.safety.failsafe import _moving_prefix, _verdict_minima

    rng = np.random.default_rng(0)
    for _ in range(300):
        n, h = int(rng.integers(1, 5)), int(rng.integers(2, 26))
        plans = np.cumsum(rng.normal(size=(n, h, 7)) * (rng.random((n, h, 1)) < 0.5), axis=1)
        for i, cut in enumerate(rng.integers(0, h + 1, size=n)):
            plans[i, cut:] = plans[i, max(cut - 1, 0)]  # comes to rest at frame cut - 1
        step = np.abs(np.diff(plans, axis=1)).max(axis=2) > 1e-6
        moving = np.array([[step[i, k:].any() if k < h - 1 else step[i, -1] for k in range(h)]
                           for i in range(n)])
        m = _moving_prefix(plans, 1e-6)
        assert np.array_equal(np.arange(h)[None] < m[:, None], moving)
        dist = rng.normal(size=(n, h))
        dist[rng.random((n, h)) < 0.2] = np.inf  # frames PFL passed
        settle = int(rng.integers(0, 30))
        clearance, worst, parked, settled = _verdict_minima(dist, m, settle)
        for i in range(n):
            hard = np.where(moving[i], dist[i], np.inf)
            assert clearance[i] == hard.min() and worst[i] == hard.argmin()
            assert parked[i] == np.where(moving[i], np.inf, dist[i]).min()
            window = ~moving[i] & (np.arange(h) < m[i] + settle)
            assert settled[i] == np.where(window, dist[i], np.inf).min()


def test_shield_forecaster_of_its_own_decides_while_the_observation_keeps_the_envs():
    """ShieldConfig(forecaster=...): the robot moves exactly as in an env that runs that
    forecaster for everything, while the observation's forecast is the env forecaster's."""
    shield = ShieldConfig(forecaster="const_velocity", margins="clearance", alpha=0.05)
    own = ShieldConfig(margins="clearance", alpha=0.05)
    # Scripted operators: a reactive one would wait for the robot, which moves differently here.
    kw = dict(motion="procedural:place-hp:3", safety="forecast",
              operator={"turn_taking": "scripted"})
    split = ChicoHRCEnv(forecaster="zero_velocity", shield=shield, **kw)
    whole = ChicoHRCEnv(forecaster="const_velocity", shield=own, **kw)
    plain = ChicoHRCEnv(forecaster="zero_velocity", shield=own, **kw)
    sl = split.observation_structure["forecast"]
    for env in (split, whole, plain):
        env.reset(seed=4)
    modes, moved_apart = set(), False
    for _ in range(300):
        o_split, *_, i_split = split.step(FULL)
        o_whole, *_, i_whole = whole.step(FULL)
        o_plain, *_, i_plain = plain.step(FULL)
        assert np.array_equal(split.scene.robot_q, whole.scene.robot_q)
        assert i_split["safety_mode"] == i_whole["safety_mode"]
        assert i_split["safety_margin_m"] == i_whole["safety_margin_m"]
        assert np.array_equal(o_split[sl], o_plain[sl])  # the operator does not see the robot
        moved_apart |= not np.array_equal(split.scene.robot_q, plain.scene.robot_q)
        modes.add(i_split["safety_mode"])
    assert modes - {"nominal"} and moved_apart  # the two shields decided differently
    # the observation's forecast is zero velocity's: every forecast frame repeats the last
    forecast = o_split[sl].reshape(25, 15, 3)
    assert np.allclose(forecast, forecast[:1])


def test_shield_forecaster_must_be_a_known_name():
    for bad in ("", 3):
        with pytest.raises(ConfigError, match="ShieldConfig.forecaster"):
            ShieldConfig(forecaster=bad)
    with pytest.raises(ConfigError, match="no_such_model"):
        ChicoHRCEnv(safety="forecast", shield=ShieldConfig(forecaster="no_such_model"))


def test_back_offs_are_planned_only_when_slowing_and_braking_will_not_do(monkeypatch):
    """A decision that slows or stops checks at most the 3 slowed requests and braking in its
    second round; back-off candidates come in a third round, only when those fail."""
    import hrc_env.safety.failsafe as fs

    rounds: list[int] = []
    real = fs.check_batch
    monkeypatch.setattr(fs, "check_batch", lambda requests: (
        rounds.append(sum(len(r[2]) for r in requests)) or real(requests)))
    env = ChicoHRCEnv(motion="procedural:place-hp:3", safety="forecast",
                      forecaster="const_velocity", shield={"margins": "fixed", "alpha": 0.1})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    seen = {}
    for _ in range(400):
        rounds.clear()
        *_, info = env.step(rng.uniform(-0.2, 1.0, 1).astype(np.float32))
        seen.setdefault((info["safety_mode"], len(rounds)), []).append(list(rounds))
    checked = [r for (mode, n), rs in seen.items() if mode in ("slow", "stop") and n == 2
               for r in rs]
    assert checked and all(r[1] <= 4 for r in checked)
    assert all(mode in ("retreat", "stop", "nominal") for mode, n in seen if n == 3)


# --------------------------------------------------------------- several forecasts at once
def test_bodies_axis_map_gives_each_bodys_limb_axes():
    from hrc_env.skeleton import bodies_axis_map, limb_axes

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 4, NUM_JOINTS, 3))
    both = bodies_axis_map(2) @ np.concatenate([a, b], axis=1)         # (4, 4 L, 3)
    one_a, one_b = limb_axes(a), limb_axes(b)                         # (4, 2 L, 3)
    n = NUM_LIMBS
    np.testing.assert_allclose(both[:, :n], one_a[:, :n])             # starts of body a
    np.testing.assert_allclose(both[:, n:2 * n], one_b[:, :n])        # starts of body b
    np.testing.assert_allclose(both[:, 2 * n:3 * n], one_a[:, n:])    # axes of body a
    np.testing.assert_allclose(both[:, 3 * n:], one_b[:, n:])         # axes of body b


def test_a_union_of_forecasts_is_clear_only_where_every_body_is():
    """Two forecast bodies, each with its own margins: each candidate's clearance (and its
    tightest limb) is that of the body closer to it, as two one-body checks give."""
    robot = Iiwa14(DEFAULT_WORKCELL.robot_base_transform())
    program = RobotProgram(robot=robot)
    program.advance(1.0, 20 * 10)
    tip = tool_point(robot, program.q)
    near = np.repeat(pose_at(tip + [0, -0.35, 0])[None], 25, 0)
    far = np.repeat(pose_at(tip + [0, -0.9, 0.1])[None], 25, 0)
    m_near, m_far = np.full((25, NUM_LIMBS), 0.02), np.full((25, NUM_LIMBS), 0.3)
    cfg = ShieldConfig()
    union = FailsafeShield(cfg, robot, TIMES, np.concatenate([m_near, m_far], 1))
    only_near = FailsafeShield(cfg, robot, TIMES, m_near)
    only_far = FailsafeShield(cfg, robot, TIMES, m_far)
    plans = np.stack([union._go_then_brake(program, s) for s in (1.0, 0.5, 0.0)])
    both = np.concatenate([near, far], axis=1)
    for order in ((near, far), (far, near)):
        shield = union if order[0] is near else FailsafeShield(
            cfg, robot, TIMES, np.concatenate([m_far, m_near], 1))
        got = shield.check(np.concatenate(order, axis=1), plans)
        a, b = only_near.check(near, plans), only_far.check(far, plans)
        np.testing.assert_allclose(got.clearance, np.minimum(a.clearance, b.clearance),
                                   atol=1e-12)
        np.testing.assert_allclose(got.parked, np.minimum(a.parked, b.parked), atol=1e-12)
        closer = np.where(a.clearance <= b.clearance, 0, 1)
        assert list(got.limb) == [(a.limb, b.limb)[c][i] for i, c in enumerate(closer)]
    assert union.check(both, plans).clearance.min() < only_far.check(far, plans).clearance.min()
    with pytest.raises(ValueError, match="34\\) radii"):
        union.check(both, plans, np.zeros((2, 25, NUM_LIMBS)))  # one body's radii for two
    with pytest.raises(ValueError, match="margins must be"):
        union.step_radii(np.zeros((2, 25, NUM_LIMBS)))


def test_shield_forecaster_union_takes_each_members_calibrated_margins():
    from hrc_env.safety.layer import UnionForecaster, shield_margins

    kw = dict(margins="clearance", alpha=0.05)
    env = ChicoHRCEnv(safety="forecast", motion="procedural:place-hp:3",
                      shield=ShieldConfig(forecaster="sesgcn+const_velocity", **kw))
    layer = env.safety
    assert isinstance(layer.shield_forecaster, UnionForecaster)
    assert layer.shield_forecaster.names == ("sesgcn", "const_velocity")
    parts = [shield_margins(ShieldConfig(**kw), m, 25, 0.04) for m in ("sesgcn",
                                                                      "const_velocity")]
    np.testing.assert_array_equal(layer.failsafe.margins,
                                  np.concatenate([parts[0][0], parts[1][0]], axis=1))
    env.reset(seed=4)
    modes = {env.step(FULL)[-1]["safety_mode"] for _ in range(200)}
    assert modes - {"nominal"}
    # the shield decides on both bodies: SeS-GCN's (the observation's), then constant velocity's
    import forecaster

    decided = layer._checked.forecast
    assert decided.shape == (25, 2 * NUM_JOINTS, 3)
    np.testing.assert_array_equal(decided[:, :NUM_JOINTS], layer.last_forecast)
    cv = forecaster.make("const_velocity").predict(env._inp.operator_past[None])[0]
    np.testing.assert_allclose(decided[:, NUM_JOINTS:], cv, atol=1e-12)


@pytest.mark.parametrize("bad, match", [
    (dict(forecaster="sesgcn+"), "empty member"),
    (dict(forecaster="sesgcn+no_such_model"), "no_such_model"),
    (dict(forecaster="sesgcn+const_velocity", contact="pfl"), "contact='pfl'"),
    (dict(forecaster="sesgcn+const_velocity", kind="threshold"), "threshold shield"),
    (dict(forecaster="sesgcn+const_velocity", margins="adaptive"), "margins='adaptive'"),
    (dict(forecaster="sesgcn+const_velocity", calibration="x.json"), "calibration file"),
])
def test_shield_forecaster_union_refuses_what_it_cannot_carry(bad, match):
    with pytest.raises(ConfigError, match=match):
        ChicoHRCEnv(safety="forecast", shield=ShieldConfig(**bad))


def test_no_clear_plan_cost_charges_the_steps_on_which_the_shield_finds_nothing_clear():
    """An operator who appears right on the path of the moving tool, seen through a zero-velocity
    forecast: even braking at once cannot keep clear of them, so those steps cost
    ``no_clear_plan_cost`` more and ``cost_no_clear`` marks them. With the operator away
    nothing is charged."""
    from hrc_env.config import RewardConfig

    probe, _, _ = agent_episode([1.0] * 20, still_motion(pose_at(FAR), 40))
    ahead = probe.robot.link_capsules(probe.program.q)[-1].mean(axis=0)  # the tool at 0.8 s
    away = still_motion(pose_at(FAR), 14).positions
    there = np.repeat(pose_at(ahead + np.array([0.0, 0.0, 0.05]))[None], 46, axis=0)
    appears = Motion(np.concatenate([away, there]), np.ones((60, NUM_JOINTS), bool),
                     source="appears-ahead")
    reward = RewardConfig(no_clear_plan_cost=0.5)
    _, _, infos = agent_episode([1.0] * 30, appears, safety="forecast",
                                forecaster="zero_velocity", reward=reward)
    flags = [i["cost_no_clear"] for i in infos]
    assert flags == [float(i["safety_clearance_m"] < 0) for i in infos] and max(flags) == 1.0
    for info in infos:
        assert info["cost"] == pytest.approx(info["cost_contact"] + 0.1 * info["cost_near"]
                                             + 0.5 * info["cost_no_clear"])
    _, _, calm = agent_episode([1.0] * 30, still_motion(pose_at(FAR), 40), safety="forecast",
                               forecaster="zero_velocity", reward=reward)
    assert all(i["cost_no_clear"] == 0.0 and i["cost"] == 0.0 for i in calm)
    with pytest.raises(ConfigError, match="no_clear_plan_cost"):
        RewardConfig(no_clear_plan_cost=-1.0)


# ------------------------------------------------------- the decision rule, verdict by verdict
def scripted_decision(program, requested, *answers):
    """Drive :meth:`FailsafeShield.decide_steps` with the given ``(clearance, parked, settle)``
    answers, one per check it asks for; returns the command and the candidate counts asked."""
    from hrc_env.safety.failsafe import Verdict

    shield, *_ = shield_and_program()
    steps = shield.decide_steps(cluster([5.0, 5.0, 5.0]), requested, program)
    asked = []
    try:
        request = next(steps)
        for clearance, parked, settle in answers:
            asked.append(len(request[2]))
            n = len(request[2])
            verdict = Verdict(*(np.broadcast_to(np.asarray(a, float), (n,)).copy()
                                for a in (clearance, parked, settle)),
                              limb=("hand",) * n, link=("link7",) * n)
            request = steps.send(verdict)
        raise AssertionError(f"the decision asked for more checks than the {len(answers)} given")
    except StopIteration as done:
        return done.value, asked


def moved_program(seconds=2.0):
    """A robot program run at full speed for ``seconds``, one 40 ms step at a time (the path
    memory records each step's configuration)."""
    _, program, _ = shield_and_program()
    for _ in range(int(round(seconds / 0.04))):
        program.advance(1.0, 20)
    return program


def test_the_fastest_clear_slowed_request_runs():
    """Request not clear; of the slowed requests (0.75, 0.5, 0.25) the two slower are clear:
    the shield runs the faster of those two, 0.5, not any slower one."""
    no, yes = -0.1, 0.1
    command, asked = scripted_decision(moved_program(), 1.0, (no, yes, yes),
                                       ([no, yes, yes, yes], yes, yes))
    assert asked == [1, 4]
    assert command.mode == "slow" and command.speed_cap == pytest.approx(0.5)


def test_an_agent_back_off_runs_only_if_its_rest_is_clear_too():
    """An agent's back-off (negative request) whose motion is clear but whose first moments at
    rest are not is not run as requested: the shield decides as for a stop request."""
    no, yes = -0.1, 0.1
    program = moved_program()
    command, asked = scripted_decision(program, -1.0, (yes, yes, no), (yes, yes, yes))
    assert asked == [1, 1]  # the back-off, then braking (no slowed candidates at speed 0)
    assert command.speed_cap == 0.0 and command.retreat_q is None
    command, _ = scripted_decision(moved_program(), -1.0, (yes, yes, yes))
    assert command.mode == "nominal" and command.speed_cap == 1.0


def test_a_chosen_back_off_shortens_the_path_memory_to_its_target():
    """Nothing slowed is clear and braking leaves the resting arm in the forecast's way: the
    nearest clear back-off is chosen, and the path memory forgets what lies beyond it, so the
    next back-off starts from there (not from where the robot turned)."""
    no, yes = -0.1, 0.1
    program = moved_program(3.0)
    before = len(program.path)
    targets, index = program.path.targets(ShieldConfig().retreat_distances)
    assert len(targets) >= 2
    answers = [(no, yes, yes), ([no, no, no, yes], [yes, yes, yes, no], yes),
               ([no] + [yes] * (len(targets) - 1), yes, yes)]
    command, asked = scripted_decision(program, 1.0, *answers)
    assert asked == [1, 4, len(targets)]
    assert command.mode == "retreat"
    np.testing.assert_array_equal(command.retreat_q, targets[1])
    assert len(program.path) < before and len(program.path) == int(index[1]) + 1
