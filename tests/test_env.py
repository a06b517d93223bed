"""CHICO-HRC-v0 as users meet it: registration, checkers, spaces, determinism, bad input."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import hrc_env
from hrc_env.env import ChicoHRCEnv
from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import Motion, load
from hrc_env.skeleton import NUM_JOINTS

FAST = "procedural:span_light:1"


def make(**kwargs):
    kwargs.setdefault("motion", FAST)
    return gym.make("CHICO-HRC-v0", **kwargs)


def static_operator(offset_xyz, frames=60) -> Motion:
    """A motionless operator: a procedural pose shifted by ``offset_xyz``."""
    base = load("procedural:hammer:0").positions[0] + np.asarray(offset_xyz)
    return Motion(np.repeat(base[None], frames, axis=0), np.ones((frames, NUM_JOINTS), bool),
                  source="static-test")


def test_make_without_import_in_fresh_process():
    code = ("import gymnasium as gym; env = gym.make('hrc_env:CHICO-HRC-v0', "
            f"motion='{FAST}'); o, i = env.reset(seed=0); "
            "o, r, te, tr, i = env.step(env.action_space.sample()); print(o.shape, 'ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_gymnasium_and_sb3_checkers_pass():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = ChicoHRCEnv(motion=FAST)
    gym_check(env, skip_render_check=True)
    sb3_check(ChicoHRCEnv(motion=FAST), warn=True)


def test_spaces_match_docstring_table():
    env = ChicoHRCEnv(motion=FAST)
    doc = ChicoHRCEnv.__doc__
    rows = re.findall(r"^\s*\| (\d+):(\d+) \| (\w+) \|", doc, flags=re.M)
    table = {name: slice(int(a), int(b)) for a, b, name in rows}
    none_keys = [k for k in table if k in env.observation_structure]
    assert none_keys == list(env.observation_structure)
    for name, sl in env.observation_structure.items():
        assert table[name] == sl, name
    assert env.observation_space.shape == (469,)
    fenv = ChicoHRCEnv(motion=FAST, safety="forecast", forecaster="const_velocity")
    assert fenv.observation_space.shape == (1596,)
    for name, sl in fenv.observation_structure.items():
        assert table[name] == sl, name
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert ChicoHRCEnv.metadata["render_fps"] == 25


def test_reset_is_deterministic_for_a_seed():
    env = make()
    rollouts = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        trace = [obs]
        for k in range(30):
            obs, r, *_ = env.step(np.array([np.sin(k)], dtype=np.float32))
            trace.append(obs)
        rollouts.append(np.stack(trace))
    np.testing.assert_array_equal(rollouts[0], rollouts[1])
    # unseeded procedural specs draw a new operator per seed
    env2 = make(motion="procedural:hammer")
    a, _ = env2.reset(seed=1)
    b, _ = env2.reset(seed=2)
    assert not np.allclose(a, b)


def test_reward_terms_sum_and_info_keys():
    env = make(reward=hrc_env.config.RewardConfig(cost_weight=0.5))
    _, info = env.reset(seed=0)
    paid, start = 0.0, info["cycle_progress"]
    for _ in range(40):
        _, reward, terminated, _, info = env.step(np.ones(1, np.float32))
        assert not terminated
        total = info["reward_progress"] + info["reward_time"] + info["reward_cost"]
        assert reward == pytest.approx(total, abs=1e-12)
        paid += info["reward_progress"]
    # the progress reward pays exactly the cycle progress (1 per cycle by default)
    assert paid == pytest.approx(info["cycle_progress"] - start) and paid > 0.0
    for key in ("cost", "min_separation_m", "collision", "cycles_completed", "closest_limb",
                "closest_link"):
        assert key in info


def test_full_speed_completes_cycles_and_stop_action_halts():
    env = make(motion=static_operator((0.0, -2.0, 0.0), frames=800))  # operator far away
    env.reset(seed=0)
    for _ in range(700):
        _, _, _, truncated, info = env.step(np.ones(1, np.float32))
    assert info["cycles_completed"] >= 1
    assert info["collisions"] == 0 and info["cost"] == 0.0
    # cycle_progress: the completed cycles plus the current one's fraction, which the progress
    # reward pays out step by step
    assert info["cycles_completed"] <= info["cycle_progress"] <= info["cycles_completed"] + 1
    assert info["cycle_progress"] > info["cycles_completed"]  # 700 steps: 3.1 cycles of 8.96 s
    for _ in range(40):  # 0 = stop: after the jerk-limited stop the robot stands still
        obs, *_ = env.step(np.zeros(1, np.float32))
    qd = obs[env.unwrapped.observation_structure["robot_qd"]]
    assert np.max(np.abs(qd)) < 1e-3
    forward = make(motion=static_operator((0.0, -2.0, 0.0), frames=800), action_mode="forward")
    forward.reset(seed=0)
    for _ in range(100):
        forward.step(np.ones(1, np.float32))
    for _ in range(40):  # action_mode="forward": -1 = stop (no backing off)
        obs, _, _, _, info = forward.step(-np.ones(1, np.float32))
        assert info["speed_scale"] == 0.0
    qd = obs[forward.unwrapped.observation_structure["robot_qd"]]
    assert np.max(np.abs(qd)) < 1e-3


def test_nan_and_out_of_range_actions_are_safe():
    env = make()
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([np.nan], dtype=np.float32))
    assert info["invalid_action"] and info["speed_scale"] == 0.0
    _, _, _, _, info = env.step(np.array([25.0], dtype=np.float32))
    assert info["speed_scale"] == 1.0 and not info["invalid_action"]
    from hrc_env.robot import MAX_VELOCITY

    for _ in range(50):
        obs, *_ = env.step(np.array([1e9], dtype=np.float32))
        qd = obs[env.unwrapped.observation_structure["robot_qd"]]
        assert np.all(np.abs(qd) <= MAX_VELOCITY * 1.02)


def test_contact_triggers_protective_stop_and_costs():
    # An operator standing on the robot's base: contact from the first step.
    base = np.array(hrc_env.workcell.DEFAULT_WORKCELL.robot_base)
    motion = static_operator((0, 0, 0), frames=120)
    pelvis_shift = base - motion.positions[0, 11] + np.array([0, 0, 0.3])  # r_wrist at the robot
    motion = Motion(motion.positions + pelvis_shift, motion.valid, source="touching")
    env = make(motion=motion)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.ones(1, np.float32))
    assert info["collision"] and info["cost_contact"] == 1.0 and info["cost"] >= 1.0
    assert info["protective_stop"] and not terminated
    assert info["collisions"] == 1


def test_short_motion_truncates_and_too_short_is_refused():
    env = make(motion=static_operator((0, -2, 0), frames=15))
    env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        *_, truncated, _ = env.step(np.ones(1, np.float32))
        steps += 1
    assert steps == 15 - 10
    with pytest.raises(MotionError, match="at least"):
        make(motion=static_operator((0, -2, 0), frames=5)).reset(seed=0)


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ConfigError, match="safety"):
        ChicoHRCEnv(safety="sometimes")
    with pytest.raises(ConfigError, match="forecaster.*checkpoint path ending in .pt"):
        ChicoHRCEnv(safety="forecast", forecaster="crystal_ball")
    with pytest.raises(ConfigError, match="forecaster '/no/such.pt': .*does not exist"):
        ChicoHRCEnv(safety="forecast", forecaster="/no/such.pt")
    with pytest.raises(ConfigError, match="unknown CHICO-HRC-v0 argument"):
        ChicoHRCEnv(speed=3)
    with pytest.raises(MotionError, match="unknown motion source"):
        ChicoHRCEnv(motion="dance:tango").reset(seed=0)
    with pytest.raises(ValueError, match="render_mode"):
        ChicoHRCEnv(render_mode="ascii")


def test_rgb_array_render():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.ones(1, np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 1.0  # not a blank image


@pytest.mark.parametrize("forecaster", ["oracle", "sts"])
def test_forecast_shield_prevents_the_collisions_the_robot_causes(forecaster):
    """place-lp:101 at full speed: the moving robot meets the operator twice in 20 s; with the
    forecast shield it never does (the operator may still touch the stopped arm)."""
    def run(**kwargs):
        env = make(motion="procedural:place-lp:101", **kwargs)
        env.reset(seed=0)
        for _ in range(500):
            *_, info = env.step(np.ones(1, np.float32))
        return info

    unsafe = run()
    shielded = run(safety="forecast", forecaster=forecaster)
    assert unsafe["moving_collisions"] >= 1
    assert shielded["moving_collisions"] == 0
    assert shielded["safety_interventions"] >= 1
    if forecaster == "oracle":  # an exact forecast needs no margin: the robot keeps working
        assert shielded["cycles_completed"] >= 1


def test_bench_env_prints_both_modes_with_the_ratio_to_none(capsys):
    from hrc_env.cli import main

    assert main(["bench", "env", "--steps", "20", "--warmup", "2", "--safety", "forecast",
                 "--forecaster", "const_velocity"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["safety"] for r in lines] == ["none", "forecast"]
    assert lines[0]["ratio_to_none"] == 1.0 and lines[1]["ratio_to_none"] > 0
    assert lines[1]["steps"] == 20 and "safety" in lines[1]["stage_us_per_step"]
    assert main(["bench", "env", "--steps", "0"]) == 2
    assert "--steps must be >= 1" in capsys.readouterr().err


def test_a_checkpoint_path_selects_the_forecaster():
    from hrc_env.assets import path

    weights = str(path("sesgcn_student.pt"))
    env = ChicoHRCEnv(motion=FAST, safety="forecast", forecaster=weights)
    obs, info = env.reset(seed=0)
    obs, *_ = env.step(np.ones(1, np.float32))
    assert env.observation_space.contains(obs)
    shipped = ChicoHRCEnv(motion=FAST, safety="forecast", forecaster="sesgcn")
    shipped.reset(seed=0)
    other = shipped.step(np.ones(1, np.float32))[0]
    part = env.observation_structure["forecast"]
    assert np.abs(obs[part]).max() > 0
    np.testing.assert_allclose(obs[part], other[part], atol=1e-6)
