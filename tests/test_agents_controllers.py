"""Controllers, their registry and spec strings, and the agents' env wrappers, on the real env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hrc_env  # noqa: F401  registers CHICO-HRC-v0
from agents.controllers import (
    CONTROLLERS,
    SCRIPTED,
    FixedSpeed,
    ForecastYield,
    from_spec,
    make_controller,
    parse_spec,
    sweep,
)
from agents.wrappers import SEED_SPLITS, CostPenalty, ProceduralSplit, split_motion
from hrc_env.config import RewardConfig
from hrc_env.errors import ConfigError

MOTION = "procedural:place-hp:3"


def test_unknown_controller_lists_valid_names():
    with pytest.raises(ConfigError) as err:
        make_controller("warp_speed")
    for name in CONTROLLERS:
        assert repr(name) in str(err.value)


def test_unknown_parameter_lists_valid_ones():
    with pytest.raises(ConfigError, match="'slowdown', 'threshold'"):
        make_controller("forecast_yield", treshold=0.1)


@pytest.mark.parametrize("spec, expected", [
    ("fixed_speed:0.5", FixedSpeed(0.5)),
    ("fixed_speed:speed=0.25", FixedSpeed(0.25)),
    ("forecast_yield:0.2,0.4", ForecastYield(0.2, 0.4)),
    ("forecast_yield:slowdown=0.1,threshold=0.3", ForecastYield(0.3, 0.1)),
    ("forecast_yield:threshold=0.3,forecaster=oracle", ForecastYield(0.3, 0.3, "oracle")),
])
def test_spec_strings(spec, expected):
    controller = from_spec(spec)
    assert controller == expected
    assert from_spec(controller.spec) == controller  # spec round trip


def test_ppo_spec_keeps_the_whole_path():
    assert parse_spec("ppo:runs/a,b=c") == ("ppo", {"path": "runs/a,b=c"})


@pytest.mark.parametrize("spec", ["fixed_speed:1.5", "fixed_speed:abc", "fixed_speed:nan",
                                  "ssm:-0.1", "forecast_yield:0.1,2", "full_speed:1",
                                  "forecast_yield:0.1,0.2,sesgcn,4", "ppo", ""])
def test_bad_specs_are_config_errors(spec):
    with pytest.raises(ConfigError):
        from_spec(spec)


def test_every_scripted_controller_sweeps_valid_points():
    for name in SCRIPTED:
        points = sweep(name)
        assert points and all(p.name == name for p in points)
        for p in points:
            p.env_kwargs()  # builds the safety configs, which validate themselves
    assert len({p.threshold for p in sweep("forecast_yield")}) > 1


def _run(controller, steps=25, **extra):
    env = gym.make("CHICO-HRC-v0", motion=MOTION, **controller.env_kwargs(), **extra)
    controller.check_env(env)
    obs, info = env.reset(seed=0)
    infos = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(controller.act(obs, info))
        infos.append(info)
    env.close()
    return infos


def test_fixed_speed_executes_its_speed_without_safety():
    infos = _run(make_controller("fixed_speed", speed=0.4))
    assert all(i["speed_command"] == pytest.approx(0.4) for i in infos)
    assert infos[-1]["safety_mode"] == "nominal"


def test_full_speed_commands_one():
    infos = _run(make_controller("full_speed"))
    assert all(i["speed_command"] == 1.0 for i in infos)


def test_ssm_controller_drives_an_ssm_env():
    controller = make_controller("ssm", margin=0.3, human_speed=1.0)
    ssm = controller.env_kwargs()["ssm"]
    assert ssm.clearance == 0.3 and ssm.speed_selection
    assert (ssm.human_speed_near, ssm.human_speed_far) == (1.0, 1.0) and not ssm.iso_human_speeds
    iso = make_controller("ssm").env_kwargs()["ssm"]
    assert (iso.human_speed_near, iso.human_speed_far) == (2.0, 1.6) and iso.iso_human_speeds
    infos = _run(controller)
    assert infos[-1]["safety_mode"] in ("nominal", "slow", "stop")
    assert "forecast_alarm" not in infos[-1] or not infos[-1]["forecast_alarm"]


def test_forecast_yield_configures_detector_and_shield():
    controller = make_controller("forecast_yield", threshold=0.2, slowdown=0.25,
                                 forecaster="const_velocity", margin_rate=0.05)
    kwargs = controller.env_kwargs()
    assert kwargs["safety"] == "forecast" and kwargs["detector"].threshold == 0.2
    assert kwargs["detector"].margin_rate == 0.05
    assert kwargs["shield"].slow_cap == 0.25
    infos = _run(controller)
    assert "forecast_alarm" in infos[-1]
    # the shield only lowers the speed: executed <= commanded, and 'slow' means <= the cap
    for i in infos:
        assert i["speed_scale"] <= i["speed_command"] + 1e-12
        if i["safety_mode"] == "slow":
            assert i["speed_scale"] <= 0.25 + 1e-12


def test_forecast_yield_passes_margin_kind_and_parked_alpha_to_the_shield():
    shield = from_spec("forecast_yield:margins=clearance,alpha=0.02,parked_alpha=0.2"
                       ).env_kwargs()["shield"]
    assert (shield.margins, shield.alpha, shield.parked_alpha) == ("clearance", 0.02, 0.2)
    with pytest.raises(ConfigError, match="parked_alpha must be a number in \\[0.1,"):
        from_spec("forecast_yield:alpha=0.1,parked_alpha=0.05")
    with pytest.raises(ConfigError, match="margins must be one of"):
        from_spec("forecast_yield:margins=clearances")
    kwargs = from_spec("forecast_yield:shield_forecaster=const_velocity").env_kwargs()
    assert kwargs["forecaster"] == "sesgcn" and kwargs["shield"].forecaster == "const_velocity"
    assert from_spec("forecast_yield").env_kwargs()["shield"].forecaster is None
    with pytest.raises(ConfigError, match="no_such"):
        from_spec("forecast_yield:shield_forecaster=no_such")
    union = from_spec("forecast_yield:shield_forecaster=sesgcn+const_velocity").env_kwargs()
    assert union["shield"].forecaster == "sesgcn+const_velocity"
    with pytest.raises(ConfigError, match="no_such"):
        from_spec("forecast_yield:shield_forecaster=sesgcn+no_such")
    # brake=protective: the robot's commanded stops (the shield's fallback) use the stop limits
    planner = from_spec("forecast_yield:brake=protective").env_kwargs()["planner"]
    assert planner.stop_limits == "protective"
    assert "planner" not in from_spec("forecast_yield").env_kwargs()  # the env's choice
    assert from_spec("forecast_yield:brake=nominal").env_kwargs()["planner"].stop_limits == \
        "nominal"
    with pytest.raises(ConfigError, match="brake must be one of"):
        from_spec("forecast_yield:brake=hard")


def test_cost_penalty_equals_reward_config_cost_weight():
    """CostPenalty(w) on cost_weight 0 gives exactly the reward of RewardConfig(cost_weight=w)."""
    w = 2.5
    near = "procedural:lift:1"  # the operator reaches the bay while the robot is there
    a = CostPenalty(gym.make("CHICO-HRC-v0", motion=near), cost_weight=w)
    b = gym.make("CHICO-HRC-v0", motion=near, reward=RewardConfig(cost_weight=w))
    a.reset(seed=1)
    b.reset(seed=1)
    costs, total = [], 0.0
    for _ in range(150):
        _, ra, _, _, ia = a.step(np.ones(1, np.float32))
        _, rb, _, _, _ = b.step(np.ones(1, np.float32))
        assert ra == pytest.approx(rb, abs=1e-12)
        costs.append(ia["cost"])
        total += ia["cost"]
    assert sum(costs) > 0, "the test motion must come near the robot to test anything"
    assert ia["episode_cost"] == pytest.approx(total)
    assert ia["episode_min_separation_m"] <= ia["min_separation_m"]
    with pytest.raises(ConfigError):
        a.set_cost_weight(-1.0)


@pytest.mark.parametrize("split", ["train", "validation", "test"])
def test_procedural_split_keeps_seeds_in_range(split):
    env = ProceduralSplit(gym.make("CHICO-HRC-v0"), split=split)
    low, high = SEED_SPLITS[split]
    seen = []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        source, action, s = info["motion"].split(":")
        assert source == "procedural" and low <= int(s) < high
        seen.append(info["motion"])
    assert len(set(seen)) == 3
    assert env.reset(seed=0)[1]["motion"] == seen[0]  # seeded: repeatable
    if split != "train":
        return
    test_low, _ = SEED_SPLITS["test"]
    assert int(split_motion("test", 0).rsplit(":", 1)[1]) >= test_low
    with pytest.raises(ConfigError, match="'test', 'train', 'validation'"):
        ProceduralSplit(gym.make("CHICO-HRC-v0"), split="holdout")


def test_controller_lists_keep_multi_parameter_specs_whole():
    from agents.cli import _controller_list

    specs = _controller_list("full_speed, forecast_yield:threshold=0.13,margin_rate=0.05,"
                             "fixed_speed:0.5,ppo:runs/a,b")
    assert specs == ("full_speed", "forecast_yield:threshold=0.13,margin_rate=0.05",
                     "fixed_speed:0.5", "ppo:runs/a,b")
    assert from_spec(specs[1]).margin_rate == 0.05


def test_cost_moving_only_charges_contacts_of_a_moving_robot_only():
    near = "procedural:lift:1"
    a = gym.make("CHICO-HRC-v0", motion=near)
    b = gym.make("CHICO-HRC-v0", motion=near, reward=RewardConfig(cost_moving_only=True))
    a.reset(seed=1)
    b.reset(seed=1)
    charged_moving = charged_still = 0.0
    for _ in range(300):
        _, _, _, _, ia = a.step(np.ones(1, np.float32))
        _, _, _, _, ib = b.step(np.ones(1, np.float32))
        moving = float(np.max(np.abs(b.unwrapped.scene.robot_qd))) > 0.01
        assert ib["cost_contact"] == ia["cost_contact"] and ib["cost_near"] == ia["cost_near"]
        assert ib["cost"] == (ia["cost"] if moving else 0.0)
        charged_moving += ia["cost"] * moving
        charged_still += ia["cost"] * (not moving)
    assert charged_moving > 0 and charged_still > 0, "the motion must exercise both cases"
    from agents.ppo import TrainConfig, _env_setup, load_hyperparams

    hp = load_hyperparams()
    kwargs, _ = _env_setup(TrainConfig(out="x", cost_moving_only=True), hp)
    assert kwargs["reward"].cost_moving_only
    # The flag keeps the YAML's other reward terms (env_kwargs: reward: {...}).
    hp.env_kwargs["reward"] = {"near_contact_cost": 0.01}
    kwargs, _ = _env_setup(TrainConfig(out="x", cost_moving_only=True), hp)
    assert kwargs["reward"].cost_moving_only and kwargs["reward"].near_contact_cost == 0.01


def test_scripted_controllers_refuse_the_forward_action_mapping():
    import gymnasium as gym

    from agents.controllers import from_spec, speed_to_action

    assert speed_to_action(0.5)[0] == pytest.approx(0.5)
    assert speed_to_action(0.5, "forward")[0] == pytest.approx(0.0)
    controller = from_spec("fixed_speed:0.5")
    controller.check_env(gym.make("CHICO-HRC-v0"))
    with pytest.raises(ConfigError, match="action_mode"):
        controller.check_env(gym.make("CHICO-HRC-v0", action_mode="forward"))
