"""EnvConfig and RewardConfig check types and finiteness at construction, and take dicts for
their nested configs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hrc_env  # noqa: F401  (registers CHICO-HRC-v0)
from hrc_env.config import EnvConfig, RewardConfig
from hrc_env.errors import ConfigError
from hrc_env.planner import PlannerConfig
from hrc_env.scene import SceneConfig
from hrc_env.task import TaskConfig
from hrc_env.workcell import Workcell

FAST = "procedural:span_light:1"


def test_dicts_become_their_dataclasses():
    cfg = EnvConfig(reward={"cost_weight": 0.5}, workcell={"table_height": 0.9},
                    scene={"render_width": 320, "render_height": 240},
                    task={"supply_position": [0.05, 0.25]},  # a JSON list for a tuple field
                    planner={"velocity_fraction": 0.5})
    assert cfg.reward == RewardConfig(cost_weight=0.5)
    assert cfg.workcell == Workcell(table_height=0.9)
    assert cfg.scene == SceneConfig(render_width=320, render_height=240)
    assert cfg.task == TaskConfig(supply_position=(0.05, 0.25))
    assert cfg.planner == PlannerConfig(velocity_fraction=0.5, stop_limits="nominal")


def test_the_env_picks_the_brake_of_the_safety_layer():
    """Left to the env, commanded stops brake at the protective-stop limits under the verified
    shield (its fallback brake) and at the nominal ones otherwise; a given choice is kept."""
    from hrc_env.safety.shield import ShieldConfig

    assert EnvConfig().planner.stop_limits == "nominal"
    assert EnvConfig(safety="ssm").planner.stop_limits == "nominal"
    assert EnvConfig(safety="forecast").planner.stop_limits == "protective"
    threshold = EnvConfig(safety="forecast", shield=ShieldConfig(kind="threshold"))
    assert threshold.planner.stop_limits == "nominal"
    kept = EnvConfig(safety="forecast", planner=PlannerConfig(stop_limits="nominal"))
    assert kept.planner.stop_limits == "nominal"
    env = gym.make("CHICO-HRC-v0", safety="forecast", motion=FAST)
    assert env.unwrapped.program.planner.config.stop_limits == "protective"


def test_a_dict_reward_drives_the_env():
    env = gym.make("CHICO-HRC-v0", motion=FAST, reward={"time_penalty": 0.01})
    env.reset(seed=0)
    _, reward, *_ , info = env.step(np.array([0.0], np.float32))
    assert info["reward_time"] == -0.01 and np.isfinite(reward)


def test_numpy_ints_and_plain_ints_are_accepted():
    cfg = EnvConfig(history=np.int64(12), horizon=np.int32(20), substeps=np.int16(20),
                    frame_dt=np.float32(0.04), protective_stop_s=1)
    assert (cfg.history, cfg.horizon, cfg.substeps) == (12, 20, 20)
    assert type(cfg.history) is int and type(cfg.frame_dt) is float
    assert RewardConfig(cost_weight=np.float64(2.0), reward_per_cycle=1).cost_weight == 2.0


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"reward": {"cost_weight": "0.5"}}, ["reward.cost_weight", "'0.5'"]),
    ({"reward": {"cost_weigth": 0.5}}, ["unknown RewardConfig", "'cost_weigth'", "cost_weight"]),
    ({"reward": 0.5}, ["EnvConfig.reward", "RewardConfig", "0.5"]),
    ({"history": 10.5}, ["EnvConfig.history", "integer", "10.5"]),
    ({"history": True}, ["EnvConfig.history", "True"]),
    ({"horizon": "25"}, ["EnvConfig.horizon", "'25'"]),
    ({"substeps": 20.0}, ["EnvConfig.substeps", "20.0"]),
    ({"frame_dt": "0.04"}, ["EnvConfig.frame_dt", "'0.04'"]),
    ({"protective_stop_s": float("inf")}, ["EnvConfig.protective_stop_s", "inf"]),
    ({"safety": None}, ["EnvConfig.safety", "string"]),
    ({"workcell": "lab"}, ["EnvConfig.workcell", "Workcell", "'lab'"]),
    ({"workcell": {"table_height": float("nan")}}, ["workcell.table_height", "nan"]),
    ({"workcell": Workcell(robot_base=(0.4, 0.0))}, ["Workcell.robot_base", "3 entries"]),
    ({"scene": {"render_width": 320.5}}, ["scene.render_width", "320.5"]),
    ({"scene": 5}, ["EnvConfig.scene", "SceneConfig", "5"]),
    ({"shield": {"slow_cap": "a"}}, ["shield.slow_cap", "'a'"]),
    ({"planner": {"max_velocity": [1.0] * 6 + ["fast"]}}, ["planner.max_velocity[6]", "fast"]),
    ({"task": {"grasp_dwell": None}}, ["task.grasp_dwell", "None"]),
    ({"detector": {"bogus": 1}}, ["unknown DetectorConfig", "'bogus'", "threshold"]),
])
def test_bad_fields_are_config_errors_naming_field_and_value(kwargs, words):
    with pytest.raises(ConfigError) as err:
        EnvConfig(**kwargs)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"cost_weight": float("nan")}, ["RewardConfig.cost_weight", "nan"]),
    ({"time_penalty": "0.001"}, ["RewardConfig.time_penalty", "'0.001'"]),
    ({"reward_per_cycle": float("-inf")}, ["RewardConfig.reward_per_cycle", "-inf"]),
    ({"near_contact_distance": -0.1}, ["near_contact_distance", ">= 0"]),
    ({"cost_moving_only": "yes"}, ["RewardConfig.cost_moving_only", "'yes'"]),
])
def test_reward_config_refuses_non_finite_and_non_numeric_values(kwargs, words):
    with pytest.raises(ConfigError) as err:
        RewardConfig(**kwargs)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_gym_make_reports_the_config_error():
    with pytest.raises(ConfigError, match="history"):
        gym.make("CHICO-HRC-v0", motion=FAST, history=10.5)
