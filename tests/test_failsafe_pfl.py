"""The verified shield with ISO/TS 15066 power and force limiting (``ShieldConfig(contact="pfl")``):
a forecast contact under the body region's energy limit does not force a stop, one over it does.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.controllers import from_spec
from agents.curves import CurveConfig, points
from hrc_env.contact import REGIONS
from hrc_env.errors import ConfigError
from hrc_env.safety.failsafe import pfl_contact_clear
from hrc_env.safety.shield import ShieldConfig
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII
from hrc_env.workcell import DEFAULT_WORKCELL
from test_failsafe import TIMES, assert_within_limits, episode, shield_and_program, tool_point

ARM = LIMB_NAMES.index("r_upper_arm")  # region upper_arm: m_H 3 kg, 1.5 J / 0.375 J
R_LINK = 0.06
TOP = DEFAULT_WORKCELL.table_height


def arm_contact(robot_v, limb_v=(0.0, 0.0, 0.0), z=1.5, from_above=False, second_link=False,
                fraction=1.0):
    """One frame: the right upper arm (along y at height ``z``) overlapped 5 mm by a robot
    capsule beside it (or above it), the robot moving at ``robot_v`` and the limb at
    ``limb_v`` (m/s); every other limb and the second robot capsule far away (or the second
    capsule 1 cm beyond the arm's other side)."""
    r = float(LIMB_RADII[ARM])
    limbs = np.full((1, len(LIMB_NAMES), 2, 3), 5.0)
    limbs[0, ARM] = [[0.0, -0.15, z], [0.0, 0.15, z]]
    gap = r + R_LINK - 0.005
    link = [[0.0, -0.1, z + gap], [0.0, 0.1, z + gap]] if from_above else \
        [[-gap, -0.1, z], [-gap, 0.1, z]]
    other = [[r + R_LINK + 0.01, -0.1, z], [r + R_LINK + 0.01, 0.1, z]] if second_link else \
        [[-5.0, -5.0, 5.0], [-5.0, -4.9, 5.0]]
    links = np.array([[link, other]])
    limb_vel = np.zeros_like(limbs)
    limb_vel[0, ARM] = limb_v
    link_vel = np.zeros_like(links)
    link_vel[0, 0] = robot_v
    return pfl_contact_clear(limbs, limb_vel, np.broadcast_to(LIMB_RADII, (1, len(LIMB_NAMES))),
                             links, link_vel, np.array([R_LINK, R_LINK]), fraction)[0]


def test_the_energy_judgement_matches_the_hand_computed_limits():
    # Transient: 1/2 * 3 kg * v^2 <= 1.5 J  <=>  v <= 1 m/s (robot mass taken as infinite).
    assert REGIONS["upper_arm"].transient_energy == pytest.approx(1.5)
    assert arm_contact((0.99, 0, 0)) and not arm_contact((1.01, 0, 0))
    # Moving along the contact (no normal speed) transfers nothing.
    assert arm_contact((0.0, 3.0, 0))
    # The forecast limb's approach adds to the closing speed ...
    assert not arm_contact((0.8, 0, 0), limb_v=(-0.3, 0, 0))
    # ... but a receding limb never takes speed off the robot's.
    assert not arm_contact((1.01, 0, 0), limb_v=(0.5, 0, 0))
    assert arm_contact((0.99, 0, 0), limb_v=(0.5, 0, 0))
    # Share of the limit: 1/4 of the energy is half the speed.
    assert arm_contact((0.49, 0, 0), fraction=0.25)
    assert not arm_contact((0.51, 0, 0), fraction=0.25)


def test_a_clamped_contact_uses_the_quasi_static_limit():
    # Quasi-static: 1/2 * 3 kg * v^2 <= 0.375 J  <=>  v <= 0.5 m/s.
    on_bench = TOP + float(LIMB_RADII[ARM]) + 0.005
    assert arm_contact((0, 0, -0.49), z=on_bench, from_above=True)
    assert not arm_contact((0, 0, -0.51), z=on_bench, from_above=True)
    # Pushed sideways along the bench top it is not pinned: the transient limit.
    assert arm_contact((0.9, 0, 0), z=on_bench)
    # A second robot capsule just beyond the arm clamps it too.
    assert arm_contact((0.49, 0, 0), second_link=True)
    assert not arm_contact((0.51, 0, 0), second_link=True)


def test_frames_are_judged_separately_and_far_frames_are_clear():
    r = float(LIMB_RADII[ARM])
    limbs = np.full((3, len(LIMB_NAMES), 2, 3), 5.0)
    limbs[:, ARM] = [[0.0, -0.15, 1.5], [0.0, 0.15, 1.5]]
    gap = np.array([r + R_LINK - 0.005, r + R_LINK - 0.005, 1.0])  # the third frame: 1 m off
    links = np.zeros((3, 1, 2, 3))
    links[:, 0, :, 0] = -gap[:, None]
    links[:, 0, :, 1] = [-0.1, 0.1]
    links[:, 0, :, 2] = 1.5
    link_vel = np.zeros_like(links)
    link_vel[:, 0, :, 0] = np.array([0.5, 1.5, 9.0])[:, None]
    ok = pfl_contact_clear(limbs, np.zeros_like(limbs),
                           np.broadcast_to(LIMB_RADII, (3, len(LIMB_NAMES))), links, link_vel,
                           np.array([R_LINK]))
    np.testing.assert_array_equal(ok, [True, False, True])


def hand_at(point, robot_base):
    """``(15, 3)``: the right wrist at ``point``, the forearm pointing away from the robot's
    base and the rest of the body 1.2 m further out (only the hand and forearm near the arm)."""
    u = point - robot_base
    u[2] = 0.0
    u /= np.linalg.norm(u)
    pose = np.repeat((point + 1.2 * u)[None], 15, axis=0)
    pose[10] = point + 0.25 * u
    pose[11] = point
    return pose


def decide_with_hand_ahead(**cfg):
    """The shield's command at full speed with the operator's hand still on the tool's path
    0.2 s ahead (the robot at 0.15 m/s)."""
    shield, program, robot = shield_and_program(**cfg)
    program.advance(1.0, 20 * 100)
    ahead = tool_point(robot, program.preview([0.2], 1.0)[0])
    forecast = np.repeat(hand_at(ahead, DEFAULT_WORKCELL.robot_base_transform()[:3, 3])[None],
                         len(TIMES), axis=0)
    command = shield.decide(forecast, 1.0, program, operator_now=forecast[0])
    verdict = shield.check(forecast, shield._go_then_brake(program, 1.0)[None],
                           q0=program.q, operator_now=forecast[0])
    return command, verdict, shield


def test_a_contact_under_the_limit_passes_where_the_contact_free_shield_stops():
    free, verdict, _ = decide_with_hand_ahead()
    assert free.mode == "stop" and free.speed_cap == 0.0 and verdict.pfl_frames is None
    assert verdict.clearance[0] <= 0.0  # the request would touch the inflated hand
    pfl, verdict, shield = decide_with_hand_ahead(contact="pfl")
    assert pfl.mode == "nominal" and pfl.speed_cap == 1.0
    assert verdict.pfl_frames[0] > 0 and verdict.clearance[0] > 0.0
    assert shield.pfl_passes == 1 and "PFL" in pfl.reason


def test_a_contact_over_the_limit_still_stops():
    # 0.1 % of the hand's 0.52 J: a closing speed above ~4 cm/s is too much.
    over, verdict, _ = decide_with_hand_ahead(contact="pfl", pfl_fraction=0.001)
    assert over.mode == "stop" and over.speed_cap == 0.0
    assert verdict.clearance[0] <= 0.0


def test_the_pfl_shield_keeps_the_planner_limits_and_only_slows():
    env, refs, modes, infos = episode("procedural:place-lp:101", 400, safety="forecast",
                                      forecaster="oracle", shield=ShieldConfig(contact="pfl"))
    assert_within_limits(env, refs)
    for info in infos:
        assert info["speed_scale"] <= info["speed_command"] + 1e-12
    assert infos[-1]["safety_pfl_passes"] > 0  # the PFL judgement was used
    assert infos[-1]["pfl_robot_violations"] == 0


def test_config_and_controller_spelling():
    with pytest.raises(ConfigError, match="contact"):
        ShieldConfig(contact="ssm")
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="pfl_fraction"):
            ShieldConfig(contact="pfl", pfl_fraction=bad)
    controller = from_spec("forecast_yield:contact=pfl,pfl_fraction=0.5")
    shield = controller.env_kwargs()["shield"]
    assert (shield.contact, shield.pfl_fraction, shield.kind) == ("pfl", 0.5, "verified")
    assert from_spec("forecast_yield").env_kwargs()["shield"].contact == "none"
    with pytest.raises(ConfigError, match="verified"):
        from_spec("forecast_yield:shield=threshold,contact=pfl")
    with pytest.raises(ConfigError, match="contact"):
        from_spec("forecast_yield:contact=maybe")
    cfg = CurveConfig(out="unused", controllers=("forecast_yield:alpha=0.1",
                                                 "forecast_yield:alpha=0.1,contact=pfl"))
    assert [c for c, _ in points(cfg)] == ["forecast_yield", "forecast_yield+pfl"]
