"""ISO/TS 15066 power and force limiting: the speed cap's formula, its knob, clamping, the env
layer and the controller."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.controllers import from_spec, make_controller
from hrc_env.contact import REGION_NAMES, REGIONS, ContactConfig, RobotDynamics, limb_region
from hrc_env.errors import ConfigError
from hrc_env.geometry import min_capsule_distance, segment_closest_points
from hrc_env.motion import load
from hrc_env.safety.pfl import PFLConfig, pfl_speed_cap
from hrc_env.scene import Scene, SceneConfig
from hrc_env.skeleton import LIMB_RADII, limb_segments
from hrc_env.task import PickPlaceTask
from hrc_env.workcell import Workcell

QD = np.array([0.3, 0.2, 0.0, 0.3, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def setup():
    scene = Scene(config=SceneConfig(meshes="primitives"))
    q = PickPlaceTask().waypoints["bay"].q
    operator = load("procedural:hammer:0").positions[0] + np.array([0.0, -0.1, 0.0])
    return scene.robot, RobotDynamics.from_scene(scene), q, operator


def test_cap_keeps_the_contact_at_the_allowed_share_of_the_limit(setup):
    robot, dyn, q, op = setup
    # The region is that of the closest limb, found independently here.
    limbs, links = limb_segments(op), robot.link_capsules(q)
    pair = min_capsule_distance(limbs, LIMB_RADII, links, robot.capsule_radii)
    li, ki = int(pair.index_a), int(pair.index_b)
    s, _ = segment_closest_points(*limbs[li], *links[ki])
    expected_region = REGION_NAMES[int(limb_region(li, s))]
    caps = {}
    for fraction in (1.0, 0.1, 0.01, 0.003):
        res = pfl_speed_cap(q, np.vstack((QD, -QD)), op, robot, dyn,
                            PFLConfig(fraction, pairs="closest"))
        assert res.region == expected_region and not res.clamped
        assert res.separation == pytest.approx(float(pair.distance))
        limit = fraction * REGIONS[res.region].transient_energy
        assert res.limit == pytest.approx(limit)
        assert res.full_speed > 0
        m_h = REGIONS[res.region].effective_mass
        if res.robot_mass == math.inf:  # too slow to need a cap even at mu = m_H: not computed
            assert res.cap == 1.0
            assert res.full_speed <= math.sqrt(2.0 * fraction * REGIONS[res.region]
                                               .quasi_static_energy / m_h)
        else:
            mu = 1.0 / (1.0 / m_h + 1.0 / res.robot_mass)
            assert res.reduced_mass == pytest.approx(mu)
            assert res.permissible_speed == pytest.approx(math.sqrt(2.0 * limit / mu))
            assert res.cap == pytest.approx(min(1.0, res.permissible_speed / res.full_speed))
        if res.cap < 1.0:  # at the capped speed the contact carries exactly the allowed energy
            assert 0.5 * mu * (res.cap * res.full_speed) ** 2 == pytest.approx(limit)
        caps[fraction] = res.cap
    assert caps[1.0] == 1.0 and caps[0.003] < caps[0.01] < 1.0
    assert caps[0.003] == pytest.approx(caps[0.01] * math.sqrt(0.3))
    # Twice as fast at scale 1: half the cap; no motion, or none towards the body: no cap.
    closest = PFLConfig(0.01, pairs="closest")
    faster = pfl_speed_cap(q, 2 * np.vstack((QD, -QD)), op, robot, dyn, closest)
    assert faster.cap == pytest.approx(caps[0.01] / 2)
    assert pfl_speed_cap(q, np.zeros((1, 7)), op, robot, dyn, closest).cap == 1.0


def test_each_link_takes_the_lowest_cap_over_the_robot_capsules(setup):
    robot, dyn, q, op = setup
    qd = np.vstack((QD, -QD))
    each = pfl_speed_cap(q, qd, op, robot, dyn, PFLConfig(0.003))
    closest = pfl_speed_cap(q, qd, op, robot, dyn, PFLConfig(0.003, pairs="closest"))
    assert each.cap <= closest.cap < 1.0
    # The winner is the cap of its own capsule with that capsule's closest limb.
    limbs, links = limb_segments(op), robot.link_capsules(q)
    from hrc_env.geometry import capsule_distances

    gaps = capsule_distances(limbs, LIMB_RADII, links, robot.capsule_radii)[:, each.link]
    assert each.separation == pytest.approx(gaps.min())
    assert 0.5 * each.reduced_mass * (each.cap * each.full_speed) ** 2 == pytest.approx(
        each.limit)


def test_a_limb_on_the_bench_takes_the_quasi_static_limit(setup):
    robot, dyn, q, op = setup
    limbs = limb_segments(op)
    pair = min_capsule_distance(limbs, LIMB_RADII, robot.link_capsules(q), robot.capsule_radii)
    li = int(pair.index_a)
    bench = Workcell(table_size=(3.0, 3.0),  # under the whole operator
                     table_height=float(limbs[li, :, 2].min() - LIMB_RADII[li] - 0.005))
    cfg = PFLConfig(0.01, contact=ContactConfig(require_opposed=False))
    free = pfl_speed_cap(q, QD[None], op, robot, dyn, cfg, Workcell(table_height=0.3))
    clamped = pfl_speed_cap(q, QD[None], op, robot, dyn, cfg, bench)
    assert clamped.clamped and not free.clamped
    assert clamped.limit == pytest.approx(0.01 * REGIONS[clamped.region].quasi_static_energy)
    assert clamped.cap == pytest.approx(free.cap / 2)  # (F_qs / 2 F_qs): half the speed
    off = pfl_speed_cap(q, QD[None], op, robot, dyn,
                        PFLConfig(0.01, clamped_limits=False, contact=cfg.contact), bench)
    assert not off.clamped and off.cap == pytest.approx(free.cap)


def test_bad_pfl_settings_are_clear_errors(setup):
    robot, dyn, q, op = setup
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="fraction must be in"):
            PFLConfig(fraction=bad)
    with pytest.raises(ConfigError, match="unknown PFLConfig.pairs"):
        PFLConfig(pairs="all")
    with pytest.raises(ConfigError, match="lookahead"):
        PFLConfig(lookahead=-1.0)
    with pytest.raises(ConfigError, match=r"qd \(N, 7\)"):
        pfl_speed_cap(q, np.zeros((1, 6)), op, robot, dyn)
    with pytest.raises(ConfigError, match="operator"):
        pfl_speed_cap(q, QD[None], op[:14], robot, dyn)
    with pytest.raises(ConfigError, match="pfl fraction"):
        from_spec("pfl:2")


def test_pfl_env_kwargs_survive_the_policy_metadata():
    from agents.policy import decode_kwargs, encode_kwargs

    kwargs = {"safety": "pfl", "pfl": PFLConfig(0.05, contact=ContactConfig(0.03)),
              "contact": ContactConfig(require_opposed=False)}
    assert decode_kwargs(encode_kwargs(kwargs)) == kwargs


def _run(fraction: float, steps: int = 150):
    controller = make_controller("pfl", fraction=fraction)
    env = gym.make("CHICO-HRC-v0", motion="procedural:place-lp:101", **controller.env_kwargs())
    obs, info = env.reset(seed=0)
    infos = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(controller.act(obs, info))
        infos.append(info)
    return infos


def test_pfl_env_executes_the_capped_speed():
    strict, loose = _run(0.002), _run(1.0)
    for info in strict:
        assert info["speed_scale"] <= info["pfl_speed_cap"] + 1e-12
        assert info["pfl_region"] in REGION_NAMES
    assert min(i["pfl_speed_cap"] for i in strict) < 0.5
    assert strict[-1]["safety_interventions"] >= 1
    assert np.mean([i["speed_scale"] for i in strict]) < np.mean(
        [i["speed_scale"] for i in loose])
    assert strict[-1]["cycles_completed"] <= loose[-1]["cycles_completed"]
