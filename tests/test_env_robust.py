"""Hostile or unusual inputs to the env: forecasters that edit their input, motions at other
frame rates, actions that are not numbers, headless rendering, copying and pickling."""

from __future__ import annotations

import numpy as np
import pytest

from hrc_env.env import ChicoHRCEnv
from hrc_env.motion import Motion, load
from hrc_env.skeleton import NUM_JOINTS

FAST = "procedural:span_light:1"
HORIZON = 25


class EditsItsInput:
    """A forecaster that writes into the history it is given, even unlocking it first."""

    def __init__(self, unlock: bool) -> None:
        self.unlock = unlock
        self.refused = 0

    def predict(self, past):
        try:
            if self.unlock:
                past.setflags(write=True)
            past += 1.0
        except ValueError:  # a read-only array
            self.refused += 1
        return np.repeat(np.asarray(past)[:, -1:] - 1.0, HORIZON, axis=1)


@pytest.mark.parametrize("unlock", [False, True])
def test_a_forecaster_editing_its_input_leaves_the_motion_unchanged(unlock):
    model = EditsItsInput(unlock)
    env = ChicoHRCEnv(motion=FAST, safety="forecast", forecaster=model)
    env.reset(seed=0)
    before = env.motion.positions.copy()
    for _ in range(20):
        env.step(np.array([1.0], np.float32))
    np.testing.assert_array_equal(env.motion.positions, before)
    # Without unlocking, every call saw a read-only array: the probe at construction, the
    # forecast at reset and one per step.
    if not unlock:
        assert model.refused == 22


def test_motion_arrays_are_read_only_views():
    positions = load("procedural:hammer:0").positions[:12].copy()
    valid = np.ones((12, NUM_JOINTS), bool)
    motion = Motion(positions, valid, source="test")
    with pytest.raises(ValueError):
        motion.positions[0, 0, 0] = 5.0
    with pytest.raises(ValueError):
        motion.valid[0, 0] = False
    positions[0, 0, 0] += 0.0  # the caller's arrays stay writable
    assert positions.flags.writeable and valid.flags.writeable
    assert not motion.slice(2, 5).positions.flags.writeable


def _moving_operator(fps: float, seconds: float,
                     invalid_frame: int) -> tuple[Motion, np.ndarray, np.ndarray]:
    """A rigid operator walking at a constant velocity, sampled at ``fps`` (exact under linear
    interpolation), with joint 3 invalid in one frame; returns the motion, its first pose and
    the velocity (m/s)."""
    base = load("procedural:hammer:0").positions[0]
    velocity = np.array([0.05, -0.02, 0.0])
    times = np.arange(int(round(seconds * fps))) / fps
    positions = base[None] + times[:, None, None] * velocity
    valid = np.ones(positions.shape[:2], bool)
    valid[invalid_frame, 3] = False
    return Motion(positions, valid, fps=fps, source=f"walk@{fps}"), base, velocity


@pytest.mark.parametrize(("fps", "invalid_frame", "invalid_after"), [
    (100.0, 12, [3]),    # 0.12 s: exactly env frame 3
    (30.0, 13, [11]),    # 0.433 s: between env frames 10 (0.40 s, on source frame 12) and 11
])
def test_a_motion_at_another_frame_rate_plays_at_its_recorded_speed(fps, invalid_frame,
                                                                    invalid_after):
    motion, base, velocity = _moving_operator(fps, 2.0, invalid_frame)
    env = ChicoHRCEnv(motion=motion)
    env.reset(seed=0)
    dt = env.config.frame_dt
    assert env.motion.fps == pytest.approx(1.0 / dt)
    assert env.motion.num_frames == int(np.floor(1.96 / dt + 1e-6)) + 1
    for _ in range(15):
        t = env.operator.frame * dt  # a clip without turns: one frame per step
        np.testing.assert_allclose(env.operator_now(), base + t * velocity, atol=1e-12)
        env.step(np.array([0.0], np.float32))
    # An invalid source frame invalidates the env frames interpolated from it, and only those.
    assert np.flatnonzero(~env.motion.valid[:, 3]).tolist() == invalid_after
    assert env.motion.metadata["resampled_from_fps"] == fps


@pytest.mark.parametrize(("action", "words"), [
    ("0.5", ["real number", "<U3"]),
    (np.array(["0.5"]), ["real number", "<U3"]),
    (1 + 2j, ["real number", "complex"]),
    (np.array([0.5 + 0j]), ["real number", "complex"]),
    (object(), ["real number", "object"]),
    ([None], ["real number", "object"]),
    (np.array([True]), ["real number", "bool"]),
    (np.zeros(2, np.float32), ["shape (1,)", "(2,)"]),
    (np.zeros((1, 2)), ["shape (1,)", "(1, 2)"]),
])
def test_actions_that_are_not_one_real_number_are_refused(action, words):
    from hrc_env.errors import ActionError, HRCError

    env = ChicoHRCEnv(motion=FAST)
    env.reset(seed=0)
    with pytest.raises(ActionError) as err:
        env.step(action)
    assert isinstance(err.value, HRCError) and isinstance(err.value, ValueError)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


@pytest.mark.parametrize(("mode", "action", "speed", "invalid"), [
    ("reverse", np.array([1.0], np.float32), 1.0, False), ("reverse", 0.0, 0.0, False),
    ("reverse", [-1], -1.0, False), ("reverse", np.int64(3), 1.0, False),
    ("reverse", np.array([[0.5]]), 0.5, False), ("reverse", -7.0, -1.0, False),
    ("reverse", float("nan"), 0.0, True), ("reverse", np.array([-np.inf]), 0.0, True),
    ("forward", 0.0, 0.5, False), ("forward", [-1], 0.0, False),
    ("forward", np.array([[0.5]]), 0.75, False), ("forward", float("nan"), 0.0, True),
])
def test_real_actions_map_to_speed_and_nan_stops(mode, action, speed, invalid):
    env = ChicoHRCEnv(motion=FAST, action_mode=mode)
    env.reset(seed=0)
    *_, info = env.step(action)
    assert info["speed_command"] == pytest.approx(speed)
    assert info["invalid_action"] is invalid
    assert info["speed_scale"] >= 0.0  # nothing to back off along yet: a reverse brakes


# ---------------------------------------------------------------------- headless rendering
def _headless_env() -> dict:
    import os

    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    return env


def test_render_works_headless_without_mujoco_gl():
    import subprocess
    import sys

    code = (
        "import mujoco, gymnasium as gym, hrc_env, os\n"  # mujoco imported first, on purpose
        f"env = gym.make('CHICO-HRC-v0', motion='{FAST}', render_mode='rgb_array',\n"
        "               scene={'render_width': 64, 'render_height': 48})\n"
        "env.reset(seed=0)\n"
        "frame = env.render()\n"
        "print(frame.shape, frame.dtype, int(frame.std() > 0), os.environ['MUJOCO_GL'])\n")
    out = subprocess.run([sys.executable, "-c", code], env=_headless_env(), capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    shape, dtype, varied, backend = out.stdout.strip().splitlines()[-1].rsplit(" ", 3)
    assert (shape, dtype, varied) == ("(48, 64, 3)", "uint8", "1")
    assert backend in ("egl", "osmesa")
    assert out.stderr.count(f"rendering with MUJOCO_GL={backend}") == 1


@pytest.fixture
def gl(monkeypatch):
    """hrc_env.gl with its decision reset, no display, no MUJOCO_GL, and the backends it
    switches to recorded in ``gl_used`` instead of switched to."""
    from hrc_env import gl

    monkeypatch.setattr(gl, "_choice", gl._UNDECIDED)
    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    used: list[str] = []
    monkeypatch.setattr(gl, "use_backend", used.append)
    return gl, used


def test_a_users_mujoco_gl_or_display_is_left_alone(gl, monkeypatch):
    gl, used = gl
    tried: list[str] = []
    monkeypatch.setattr(gl, "backend_works", lambda b: tried.append(b) or True)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert gl.ensure_gl_backend() is None
    monkeypatch.setattr(gl, "_choice", gl._UNDECIDED)
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    assert gl.ensure_gl_backend() is None
    assert tried == [] and used == []


def test_egl_first_then_osmesa_then_a_clear_error(gl, monkeypatch):
    from hrc_env.errors import RenderError

    gl, used = gl
    tried: list[str] = []
    monkeypatch.setattr(gl, "backend_works", lambda b: tried.append(b) or b == "osmesa")
    with pytest.warns(UserWarning, match="rendering with MUJOCO_GL=osmesa"):
        assert gl.ensure_gl_backend() == "osmesa"
    assert tried == ["egl", "osmesa"] and used == ["osmesa"]
    assert gl.ensure_gl_backend() == "osmesa" and len(tried) == 2  # decided once
    monkeypatch.setattr(gl, "_choice", gl._UNDECIDED)
    monkeypatch.setattr(gl, "backend_works", lambda b: False)
    with pytest.raises(RenderError, match="no display.*egl, osmesa.*MUJOCO_GL"):
        gl.ensure_gl_backend()


# ---------------------------------------------------------------------- copying and pickling
def _steps(env, actions):
    return [env.step(a) for a in actions]


@pytest.mark.parametrize("safety", ["forecast", "ssm"])
def test_deepcopy_and_pickle_mid_episode_continue_identically(safety):
    import copy
    import pickle

    import gymnasium as gym

    env = gym.make("CHICO-HRC-v0", motion="procedural:hammer:3", safety=safety,
                   render_mode="rgb_array", scene={"render_width": 64, "render_height": 48})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    _steps(env, rng.uniform(-1, 1, (40, 1)).astype(np.float32))
    env.render()  # a live GL context must not stop the copy
    twin = copy.deepcopy(env)
    thawed = pickle.loads(pickle.dumps(env))
    actions = rng.uniform(-1, 1, (60, 1)).astype(np.float32)
    runs = [_steps(e, actions) for e in (env, twin, thawed)]
    for other in runs[1:]:
        for (obs, reward, _, trunc, info), (obs2, reward2, _, trunc2, info2) in zip(
                runs[0], other, strict=True):
            np.testing.assert_array_equal(obs, obs2)
            assert (reward, trunc) == (reward2, trunc2)
            assert info == info2
    frames = [e.render() for e in (env, twin, thawed)]
    np.testing.assert_array_equal(frames[0], frames[1])
    np.testing.assert_array_equal(frames[0], frames[2])
    # the copies are independent: stepping one leaves the others where they were
    played = len(env.unwrapped.operator.trajectory())
    twin.step(np.array([1.0], np.float32))
    assert len(env.unwrapped.operator.trajectory()) == played
    assert len(twin.unwrapped.operator.trajectory()) == played + 1


def test_a_pickled_planner_recomputes_its_trajectories():
    import pickle

    from hrc_env.planner import Planner

    planner = Planner(q0=[0.0] * 7)
    planner.push_goal([0.5] * 7, dwell=0.2)
    planner.push_goal([0.0] * 7, dwell=0.2)
    planner.advance(150)
    copy = pickle.loads(pickle.dumps(planner))
    for p in (planner, copy):
        p.set_speed_scale(0.4)
    np.testing.assert_array_equal(planner.advance(400).q, copy.advance(400).q)
    np.testing.assert_array_equal(planner.preview([0.1, 0.5], 0.0), copy.preview([0.1, 0.5], 0.0))
    assert planner.status == copy.status
