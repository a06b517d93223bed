"""ISO/TS 15066 contact measurement: region limits, effective mass, hand-computed energies,
clamping, forecast contacts and the env's onset report."""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from hrc_env.contact import (
    LIMB_REGIONS,
    REGION_NAMES,
    REGIONS,
    BodyRegion,
    ContactConfig,
    RobotDynamics,
    assess_contact,
    clamp_state,
    limb_region,
    permissible_speed,
    predicted_contact_energy,
    reduced_mass,
    region,
    transferred_energy,
)
from hrc_env.errors import ConfigError
from hrc_env.motion import Motion, load
from hrc_env.scene import Scene, SceneConfig
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, NUM_JOINTS
from hrc_env.task import PickPlaceTask
from hrc_env.workcell import Workcell

UPPER_ARM = LIMB_NAMES.index("r_upper_arm")
FOREARM = LIMB_NAMES.index("r_forearm")
DT = 0.04


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(config=SceneConfig(meshes="primitives"))


@pytest.fixture(scope="module")
def dyn(scene) -> RobotDynamics:
    return RobotDynamics.from_scene(scene)


@pytest.fixture(scope="module")
def bay_q() -> np.ndarray:
    """The robot over the bay, tool pointing down (tool capsule axis vertical)."""
    return PickPlaceTask().waypoints["bay"].q


def dense_effective_mass(dyn, q, body, point, normal) -> float:
    """1 / (n^T J M^-1 J^T n) with MuJoCo's dense mass matrix and numpy's solver."""
    data = mujoco.MjData(dyn.model)
    data.qpos[:7] = q
    mujoco.mj_forward(dyn.model, data)
    full = np.zeros((dyn.model.nv, dyn.model.nv))
    mujoco.mj_fullM(dyn.model, data, full)
    jac = np.zeros((3, dyn.model.nv))
    mujoco.mj_jac(dyn.model, data, jac, None, point, body)
    row = normal @ jac
    return 1.0 / float(row @ np.linalg.solve(full, row))


def test_region_limits_follow_the_ts15066_formula():
    hand = region("hand")
    assert hand.transient_energy == pytest.approx(280.0**2 / (2 * 75_000.0))   # 0.523 J
    assert hand.quasi_static_energy == pytest.approx(140.0**2 / (2 * 75_000.0))
    assert hand.energy_limit(clamped=True) == hand.quasi_static_energy
    # The SaRA values of FACTS.md (lower arm 1.3, upper arm 1.5, torso 1.6, head 0.11 J).
    for name, sara in (("lower_arm", 1.3), ("upper_arm", 1.5), ("torso", 1.6), ("head", 0.11)):
        assert REGIONS[name].transient_energy == pytest.approx(sara, abs=0.035)  # rounded
    assert set(LIMB_REGIONS) == set(LIMB_NAMES)
    assert set(LIMB_REGIONS.values()) <= set(REGION_NAMES)
    assert set(REGION_NAMES) - set(LIMB_REGIONS.values()) == {"hand"}  # the forearms' cap


def test_hand_is_the_forearms_distal_cap():
    assert REGION_NAMES[int(limb_region(FOREARM, 1.0))] == "hand"
    assert REGION_NAMES[int(limb_region(FOREARM, 0.6))] == "lower_arm"
    assert REGION_NAMES[int(limb_region(UPPER_ARM, 1.0))] == "upper_arm"
    assert REGION_NAMES[int(limb_region(LIMB_NAMES.index("head"), 0.0))] == "head"


def test_bad_regions_and_limits_are_clear_errors():
    with pytest.raises(ConfigError, match="unknown body region 'knee'.*'hand'"):
        region("knee")
    with pytest.raises(ConfigError, match="quasi_static_force must be a finite number > 0"):
        BodyRegion("hand", -140.0, 75_000.0, 0.6)
    with pytest.raises(ConfigError, match="spring_constant"):
        BodyRegion("hand", 140.0, float("nan"), 0.6)
    with pytest.raises(ConfigError, match="masses must be > 0"):
        reduced_mass(0.6, float("nan"))
    with pytest.raises(ConfigError, match="energy limits must be >= 0"):
        permissible_speed(-1.0, 0.5)
    with pytest.raises(ConfigError, match="limb index"):
        limb_region(99)
    with pytest.raises(ConfigError, match="clamp_distance"):
        ContactConfig(clamp_distance=-0.01)


def test_reduced_mass_and_energy():
    assert reduced_mass(2.0, 2.0) == pytest.approx(1.0)
    assert reduced_mass(0.6, math.inf) == pytest.approx(0.6)   # rigid robot: the region's mass
    assert transferred_energy(1.0, 2.0) == pytest.approx(2.0)
    assert transferred_energy(1.0, -2.0) == 0.0                  # separating: no energy
    assert permissible_speed(2.0, 1.0) == pytest.approx(2.0)


def test_mujoco_jacobian_matches_a_finite_difference_of_the_link_point(scene, dyn, bay_q):
    qd = np.array([0.3, -0.2, 0.4, 0.25, -0.5, 0.35, 0.6])
    eps = 1e-7
    caps = scene.robot.link_capsules(np.stack((bay_q, bay_q + eps * qd)))
    for k in (3, 5, 8):  # link3, link5, tool: end points fixed in their link frames
        point = caps[0, k, 1]
        fd = (caps[1, k, 1] - point) / eps
        jac = dyn.point_jacobian(bay_q, dyn.capsule_bodies[k], point)
        np.testing.assert_allclose(jac @ qd, fd, rtol=1e-5, atol=1e-6)


def test_effective_mass_is_positive_bounded_and_exact(scene, dyn, bay_q):
    tip = scene.robot.link_capsules(bay_q)[-1, 1]
    body = dyn.capsule_bodies[-1]
    assert dyn.moving_mass == pytest.approx(25.61 + 0.6)  # links 1-7 and the tool, not the base
    rng = np.random.default_rng(0)
    directions = np.vstack((np.eye(3), rng.normal(size=(5, 3))))
    for n in directions / np.linalg.norm(directions, axis=1, keepdims=True):
        mass, fallback = dyn.effective_mass(bay_q, body, tip, n)
        assert not fallback and 0.0 < mass <= dyn.moving_mass
        assert mass == pytest.approx(dense_effective_mass(dyn, bay_q, body, tip, n), rel=1e-9)


def test_rigid_directions_fall_back_to_infinite_mass_never_zero_energy(scene, dyn, bay_q):
    caps = scene.robot.link_capsules(bay_q)
    # The fixed base, and a point on joint 1's axis (link1's capsule end): the robot cannot
    # move them, so the contact meets a rigid robot and mu is the region's own mass.
    for k in (0, 1):
        mass, fallback = dyn.effective_mass(bay_q, dyn.capsule_bodies[k], caps[k, 1],
                                            np.array([1.0, 0.0, 0.0]))
        assert fallback and mass == math.inf
    mu = reduced_mass(REGIONS["hand"].effective_mass, math.inf)
    assert transferred_energy(mu, 1.0) == pytest.approx(0.3)


def side_contact(q, scene, limb=UPPER_ARM, speed=1.0, overlap=0.002):
    """A limb crossing the vertical tool capsule from the operator's side (-y), moving at
    ``speed`` m/s towards it; returns (limb now, limb before, links, normal robot->limb)."""
    links = scene.robot.link_capsules(q)
    tool = links[-1]
    axis = (tool[1] - tool[0]) / np.linalg.norm(tool[1] - tool[0])
    normal = np.array([0.0, -1.0, 0.0])
    normal -= (normal @ axis) * axis
    normal /= np.linalg.norm(normal)
    across = np.cross(axis, normal)
    centre = tool.mean(axis=0) + (scene.robot.capsule_radii[-1] + LIMB_RADII[limb]
                                  - overlap) * normal
    now = np.stack((centre - 0.15 * across, centre + 0.15 * across))
    before = now + speed * DT * normal
    return now, before, links, normal


def test_hand_computed_contact_energy(scene, dyn, bay_q):
    now, before, links, normal = side_contact(bay_q, scene, speed=1.2)
    res = assess_contact(now, before, UPPER_ARM, links, scene.robot.capsule_radii, 8, bay_q,
                         np.zeros(7), dyn, DT)
    np.testing.assert_allclose(res.normal, normal, atol=1e-9)
    tool = links[-1]
    point = tool.mean(axis=0) + scene.robot.capsule_radii[-1] * normal
    np.testing.assert_allclose(res.point, point, atol=1e-9)
    m_r = dense_effective_mass(dyn, bay_q, dyn.capsule_bodies[-1], point, normal)
    mu = 1.0 / (1.0 / 3.0 + 1.0 / m_r)                       # upper arm: 3 kg
    assert res.region == "upper_arm" and res.closing_speed == pytest.approx(1.2)
    assert res.robot_mass == pytest.approx(m_r) and res.reduced_mass == pytest.approx(mu)
    assert res.energy == pytest.approx(0.5 * mu * 1.2**2)
    assert not res.clamped and res.limit == REGIONS["upper_arm"].transient_energy
    assert res.violation == (0.5 * mu * 1.2**2 > 1.5)
    # The robot moving into a still limb: the robot's point speed along the normal counts.
    qd = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    qd[0] = -0.4
    still = assess_contact(now, now, UPPER_ARM, links, scene.robot.capsule_radii, 8, bay_q, qd,
                           dyn, DT)
    v = float(normal @ dyn.point_jacobian(bay_q, dyn.capsule_bodies[-1], point) @ qd)
    assert v != 0.0
    assert still.closing_speed == pytest.approx(v)
    assert still.energy == pytest.approx(0.5 * mu * max(v, 0.0) ** 2)
    assert still.robot_energy == pytest.approx(still.energy)   # the limb is at rest
    assert res.robot_energy == 0.0 and res.robot_speed == 0.0  # the robot is at rest


def bench_contact_case(q, scene, speed):
    """A forearm lying on a bench under the tool, which comes down onto it at ``speed``."""
    links = scene.robot.link_capsules(q)
    tip = links[-1, 1]  # the tool capsule's lower end
    r_limb = LIMB_RADII[FOREARM]
    z = tip[2] - scene.robot.capsule_radii[-1] - r_limb + 0.001
    now = np.array([[tip[0] - 0.2, tip[1], z], [tip[0] + 0.05, tip[1], z]])  # wrist past tip
    before = now - np.array([0.0, 0.0, speed * DT])  # the forearm rising into the tool
    bench = Workcell(table_height=float(z - r_limb - 0.005))
    return now, before, links, bench


def test_clamped_contact_uses_the_quasi_static_limit(scene, dyn, bay_q):
    # Between the two limits: E / the quasi-static limit > 1 > E / the transient limit.
    now, before, links, bench = bench_contact_case(bay_q, scene, speed=0.9)
    args = (now, before, FOREARM, links, scene.robot.capsule_radii, 8, bay_q, np.zeros(7),
            dyn, DT)
    clamped = assess_contact(*args, workcell=bench)
    lower_arm = REGIONS["lower_arm"]
    assert clamped.region == "lower_arm" and clamped.clamped_by == "bench"
    np.testing.assert_allclose(clamped.normal, [0.0, 0.0, -1.0], atol=1e-9)
    assert clamped.limit == lower_arm.quasi_static_energy
    assert lower_arm.quasi_static_energy < clamped.energy < lower_arm.transient_energy
    assert clamped.violation
    free = assess_contact(*args, workcell=Workcell(table_height=0.5))  # bench far below
    assert not free.clamped and free.limit == lower_arm.transient_energy
    assert free.energy == pytest.approx(clamped.energy) and not free.violation


def test_clamping_needs_an_opposing_second_surface():
    limb = np.array([[0.0, -0.1, 1.0], [0.0, 0.1, 1.0]])
    r = 0.05
    links = np.array([[[0.1, -0.1, 1.0], [0.1, 0.1, 1.0]],     # touching, on +x
                      [[-0.1, -0.1, 1.0], [-0.1, 0.1, 1.0]],   # opposite side: pinches
                      [[0.1, 0.2, 1.0], [0.1, 0.4, 1.0]]])     # same side, next along
    radii = np.array([0.05, 0.055, 0.05])
    push = np.array([-1.0, 0.0, 0.0])  # robot (at +x) -> limb
    far = Workcell(table_height=0.3)
    assert clamp_state(limb, r, push, links, radii, 0, workcell=far) == "link:1"
    assert clamp_state(limb, r, push, links[[0, 2]], radii[[0, 2]], 0, workcell=far) == ""
    loose = ContactConfig(require_opposed=False, clamp_distance=0.06)
    assert clamp_state(limb, r, push, links[[0, 2]], radii[[0, 2]], 0, loose, far) == "link:1"
    # On a bench: clamped when pushed down onto it, not when pushed sideways along it.
    bench = Workcell(table_height=1.0 - r - 0.005)
    down = np.array([0.0, 0.0, -1.0])
    assert clamp_state(limb, r, down, links[:1], radii[:1], 0, workcell=bench) == "bench"
    assert clamp_state(limb, r, push, links[:1], radii[:1], 0, workcell=bench) == ""


def test_predicted_contact_energy_per_frame(scene, dyn, bay_q):
    speeds = np.array([0.2, 1.0, 2.0])
    now, _, links, normal = side_contact(bay_q, scene)
    from hrc_env.skeleton import limb_segments

    pose = load("procedural:hammer:0").positions[0] + np.array([0.0, -3.0, 0.0])  # far away
    limbs = np.repeat(limb_segments(pose)[None], 4, axis=0)
    limbs[:3, UPPER_ARM] = now
    limb_v = np.zeros_like(limbs)
    limb_v[:3, UPPER_ARM] = -speeds[:, None, None] * normal
    link_caps = np.repeat(links[None], 4, axis=0)
    point = links[-1].mean(axis=0) + scene.robot.capsule_radii[-1] * normal
    m_r = dyn.effective_mass(bay_q, dyn.capsule_bodies[-1], point, normal)[0]
    pred = predicted_contact_energy(limbs, limb_v, link_caps, np.zeros_like(link_caps),
                                    scene.robot.capsule_radii, robot_mass=m_r)
    mu = 1.0 / (1.0 / 3.0 + 1.0 / m_r)
    np.testing.assert_allclose(pred.energy[:3], 0.5 * mu * speeds**2)
    assert list(pred.limb[:3]) == [UPPER_ARM] * 3 and list(pred.link[:3]) == [8] * 3
    assert np.all(pred.distance[:3] < 0) and pred.distance[3] > 1.0
    assert np.all(pred.limit[:3] == REGIONS["upper_arm"].transient_energy)
    assert list(pred.under_limit[:3]) == list(0.5 * mu * speeds**2 <= 1.5)
    assert pred.energy[3] == 0.0  # nothing moves in the last frame
    # Exact per-frame masses from the dynamics at the planned joints: the same mass here.
    exact = predicted_contact_energy(limbs, limb_v, link_caps, np.zeros_like(link_caps),
                                     scene.robot.capsule_radii, dynamics=dyn,
                                     plan_q=np.repeat(bay_q[None], 4, axis=0))
    np.testing.assert_allclose(exact.robot_mass[:3], m_r)
    np.testing.assert_allclose(exact.energy, pred.energy)
    np.testing.assert_allclose(exact.point[:3], np.repeat(point[None], 3, axis=0), atol=1e-9)
    # The same as the onset measurement of one frame.
    single = assess_contact(now, now + 2.0 * DT * normal, UPPER_ARM, links,
                            scene.robot.capsule_radii, 8, bay_q, np.zeros(7), dyn, DT)
    assert pred.energy[2] == pytest.approx(single.energy)
    # Without a robot mass: the conservative rigid robot (mu = the region's 3 kg).
    rigid = predicted_contact_energy(limbs, limb_v, link_caps, np.zeros_like(link_caps),
                                     scene.robot.capsule_radii)
    np.testing.assert_allclose(rigid.energy[:3], 0.5 * 3.0 * speeds**2)
    with pytest.raises(ConfigError, match=r"\(H, L, 2, 3\)"):
        predicted_contact_energy(limbs[0], limb_v[0], link_caps, link_caps,
                                 scene.robot.capsule_radii)


def moving_operator(speed: float, frames: int = 80, contact_frame: int = 30) -> Motion:
    """A rigid procedural pose gliding along +y (towards the parked robot) at ``speed`` m/s,
    first touching it at about ``contact_frame``."""
    from hrc_env.geometry import min_capsule_distance
    from hrc_env.robot import Iiwa14
    from hrc_env.skeleton import limb_segments

    robot = Iiwa14()
    links, radii = robot.link_capsules(PickPlaceTask().home.q), robot.capsule_radii
    pose = load("procedural:hammer:0").positions[0]
    y = np.array([0.0, 1.0, 0.0])
    lo, hi = -1.0, 1.0  # shifts along y: apart, overlapping
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        gap = min_capsule_distance(limb_segments(pose + mid * y), LIMB_RADII, links, radii)
        lo, hi = (mid, hi) if gap.distance > 0 else (lo, mid)
    start = hi - speed * DT * (contact_frame - 0.5)
    shift = (start + speed * DT * np.arange(frames))[:, None, None] * y
    return Motion(pose[None] + shift, np.ones((frames, NUM_JOINTS), bool),
                  source=f"glide-{speed}")


@pytest.mark.parametrize("speed", [0.02, 3.0])
def test_env_reports_contact_onsets_and_counts_pfl_violations(speed):
    env = gym.make("CHICO-HRC-v0", motion=moving_operator(speed))
    env.reset(seed=0)
    onsets = []
    for _ in range(69):
        *_, info = env.step(np.array([0.0], np.float32))  # parked robot (0: stop)
        if info["contact_region"]:
            onsets.append(dict(info))
        else:
            assert info["contact_energy_j"] == 0.0 and not info["pfl_violation"]
            assert not info["contact_clamped"] and info["contact_limit_j"] == 0.0
    assert onsets, "the gliding operator never reached the robot"
    first = onsets[0]
    assert first["contact_region"] in REGION_NAMES and first["collision"]
    assert 0.5 * speed < first["contact_speed_mps"] <= 1.001 * speed  # the normal's share
    assert first["contact_limit_j"] > 0 and first["contact_energy_j"] > 0
    assert first["pfl_violation"] == (first["contact_energy_j"] > first["contact_limit_j"])
    assert first["pfl_violation"] == (speed > 1.0)
    assert info["pfl_violations"] == int(speed > 1.0) <= info["collisions"]
    assert info["moving_collisions"] == 0  # the robot was parked: not a "moving" collision
    # ... and none of the robot's own making: its speed along the normal is 0.
    assert first["contact_robot_energy_j"] == pytest.approx(0.0, abs=1e-12)
    assert info["pfl_robot_violations"] == 0


def test_dynamics_survive_a_copy(dyn, bay_q, scene):
    import copy
    import pickle

    tip = scene.robot.link_capsules(bay_q)[-1, 1]
    n = np.array([0.0, 1.0, 0.0])
    for other in (copy.deepcopy(dyn), pickle.loads(pickle.dumps(dyn))):
        assert other.effective_mass(bay_q, other.capsule_bodies[-1], tip, n) == \
            dyn.effective_mass(bay_q, dyn.capsule_bodies[-1], tip, n)
