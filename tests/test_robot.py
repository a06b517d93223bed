"""iiwa 14 kinematics: data-sheet limits, FK against the Menagerie model, capsules, IK."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hrc_env.errors import ConfigError, PlannerError
from hrc_env.geometry import segment_distance
from hrc_env.robot import (
    FLANGE_OFFSET,
    HOME_Q,
    JOINT_RANGE,
    LINK_NAMES,
    MAX_TORQUE,
    MAX_VELOCITY,
    Iiwa14,
)
from hrc_env.workcell import Workcell

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


def random_q(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1], (n, 7))


@pytest.fixture(scope="module")
def menagerie_model(menagerie_root):
    return mujoco.MjModel.from_xml_path(str(menagerie_root / "kuka_iiwa_14" / "iiwa14.xml"))


def test_limits_are_the_data_sheet():
    np.testing.assert_allclose(np.rad2deg(JOINT_RANGE[:, 1]), [170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(JOINT_RANGE[:, 0], -JOINT_RANGE[:, 1])
    np.testing.assert_allclose(np.rad2deg(MAX_VELOCITY), [85, 85, 100, 75, 130, 135, 135])
    np.testing.assert_allclose(MAX_TORQUE, [320, 320, 176, 176, 110, 40, 40])


def test_limits_match_menagerie(menagerie_model):
    np.testing.assert_allclose(menagerie_model.jnt_range, JOINT_RANGE, atol=1e-5)


def test_forward_kinematics_matches_menagerie(menagerie_model):
    m = menagerie_model
    d = mujoco.MjData(m)
    robot = Iiwa14(base_transform=np.eye(4), tool_length=0.0)
    qs = random_q(20)
    frames = robot.forward_kinematics(qs)
    site = m.site("attachment_site").id
    for q, f in zip(qs, frames):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for i, name in enumerate(LINK_NAMES):
            body = m.body(name).id
            np.testing.assert_allclose(f[i, :3, 3], d.xpos[body], atol=1e-12)
            np.testing.assert_allclose(f[i, :3, :3], d.xmat[body].reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(robot.flange_pose(q)[:3, 3], d.site_xpos[site], atol=1e-12)
        np.testing.assert_allclose(robot.chain_points(q)[-1], d.site_xpos[site], atol=1e-12)


def test_base_transform_and_batch_shapes():
    cell = Workcell()
    robot = Iiwa14(cell.robot_base_transform())
    qs = random_q(12).reshape(3, 4, 7)
    frames = robot.forward_kinematics(qs)
    assert frames.shape == (3, 4, 8, 4, 4)
    base = np.broadcast_to(cell.robot_base_transform(), (3, 4, 4, 4))
    np.testing.assert_allclose(frames[..., 0, :, :], base)
    np.testing.assert_allclose(frames[1, 2], robot.forward_kinematics(qs[1, 2]))
    caps = robot.link_capsules(qs)
    assert caps.shape == (3, 4, robot.num_capsules, 2, 3)
    assert robot.flange_pose(qs).shape == (3, 4, 4, 4)
    # Zero pose: the arm stands straight up from the base on the bench top.
    top = robot.chain_points(np.zeros(7))[-1]
    np.testing.assert_allclose(top, np.array(cell.robot_base) + [0, 0, 1.306], atol=1e-12)


def test_robot_capsules_cover_every_link_mesh_vertex(menagerie_model):
    """Each Menagerie visual-mesh vertex lies inside the capsule of its own link."""
    m = menagerie_model
    robot = Iiwa14(base_transform=np.eye(4))
    assert 8 <= robot.num_capsules <= 12
    assert robot.capsule_names == LINK_NAMES + ("tool",)
    for k, cap in enumerate(robot.capsules[:8]):
        body = m.body(LINK_NAMES[cap.frame]).id
        meshes = (m.geom_bodyid == body) & (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
        for g in np.flatnonzero(meshes):
            mesh = m.geom_dataid[g]
            start = m.mesh_vertadr[mesh]
            verts = m.mesh_vert[start : start + m.mesh_vertnum[mesh]].astype(np.float64)
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            local = verts @ rot.reshape(3, 3).T + m.geom_pos[g]
            dist = segment_distance(local, local, np.array(cap.a), np.array(cap.b))
            assert dist.max() <= robot.capsule_radii[k] + 1e-6, (cap.name, dist.max())


def test_collision_sphere_centres_lie_in_the_capsules(menagerie_model):
    m = menagerie_model
    d = mujoco.MjData(m)
    robot = Iiwa14(base_transform=np.eye(4))
    spheres = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE)
    assert len(spheres) == 46
    for q in random_q(10, seed=1):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        caps = robot.link_capsules(q)
        centres = d.geom_xpos[spheres][:, None, :]
        dist = segment_distance(centres, centres, caps[None, :, 0], caps[None, :, 1])
        inside = dist <= robot.capsule_radii[None, :]
        assert inside.any(axis=1).all()


def test_chico_geometry_is_the_joint_chain():
    robot = Iiwa14(geometry="chico")
    assert robot.capsule_names == LINK_NAMES
    np.testing.assert_allclose(robot.capsule_radii, 0.04)
    qs = random_q(5, seed=2)
    caps = robot.link_capsules(qs)
    chain = robot.chain_points(qs)
    np.testing.assert_allclose(caps[..., 0, :], chain[..., :-1, :], atol=1e-12)
    np.testing.assert_allclose(caps[..., 1, :], chain[..., 1:, :], atol=1e-12)


def test_tool_capsule_and_tool_point():
    robot = Iiwa14(tool_length=0.12)
    q = random_q(1, seed=3)[0]
    f7 = robot.forward_kinematics(q)[7]
    tip = robot.flange_pose(q)
    np.testing.assert_allclose(tip[:3, 3], f7[:3, 3] + f7[:3, 2] * (FLANGE_OFFSET + 0.12))
    np.testing.assert_allclose(tip[:3, :3], f7[:3, :3])
    tool = robot.link_capsules(q)[robot.capsule_names.index("tool")]
    # The tool capsule reaches exactly from the flange to the tool point.
    r = robot.capsule_radii[-1]
    flange = f7[:3, 3] + f7[:3, 2] * FLANGE_OFFSET
    np.testing.assert_allclose(np.linalg.norm(tool[0] - flange), r, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(tool[1] - tip[:3, 3]), r, atol=1e-12)
    assert "tool" not in Iiwa14(tool_length=0.0).capsule_names


def test_jacobian_matches_finite_differences():
    robot = Iiwa14()
    q = random_q(1, seed=4)[0]
    jac, pose = robot.jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        plus, minus = robot.flange_pose(q + dq), robot.flange_pose(q - dq)
        np.testing.assert_allclose((plus[:3, 3] - minus[:3, 3]) / (2 * eps), jac[:3, i], atol=1e-6)
        skew = (plus[:3, :3] - minus[:3, :3]) / (2 * eps) @ pose[:3, :3].T
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], jac[3:, i], atol=1e-6)


@pytest.mark.parametrize("xy", [(-0.05, 0.12), (0.0, -0.2), (-0.3, 0.1), (-0.3, -0.25)])
def test_ik_reaches_bench_targets_with_tool_down(xy):
    cell = Workcell()
    robot = Iiwa14(cell.robot_base_transform())
    target = np.array([xy[0], xy[1], cell.table_top + 0.05])
    q = robot.inverse_kinematics(target, TOOL_DOWN, HOME_Q)
    assert np.all(q >= JOINT_RANGE[:, 0]) and np.all(q <= JOINT_RANGE[:, 1])
    pose = robot.flange_pose(q)
    np.testing.assert_allclose(pose[:3, 3], target, atol=2e-4)
    np.testing.assert_allclose(pose[:3, :3], TOOL_DOWN, atol=2e-3)


def test_ik_position_only_and_determinism():
    robot = Iiwa14()
    target = np.array([0.0, 0.1, 1.1])
    q1 = robot.inverse_kinematics(target, None, HOME_Q)
    q2 = robot.inverse_kinematics(target, None, HOME_Q)
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_allclose(robot.flange_pose(q1)[:3, 3], target, atol=2e-4)


def test_ik_unreachable_targets_raise_planner_error():
    robot = Iiwa14()
    with pytest.raises(PlannerError, match="beyond the arm's reach"):
        robot.inverse_kinematics(np.array([2.0, 0.0, 1.0]), None, HOME_Q)
    base = np.array(Workcell().robot_base)
    with pytest.raises(PlannerError, match="too close"):
        robot.inverse_kinematics(base + [-0.15, 0.0, 0.05], TOOL_DOWN, HOME_Q)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ConfigError, match="'chico', 'robot'"):
        Iiwa14(geometry="cylinders")
    with pytest.raises(ConfigError, match="4, 4"):
        Iiwa14(base_transform=np.eye(3))
    with pytest.raises(ConfigError, match="tool_length"):
        Iiwa14(tool_length=-0.1)
    robot = Iiwa14()
    with pytest.raises(ConfigError, match=r"\(\.\.\., 7\)"):
        robot.forward_kinematics(np.zeros(6))
    with pytest.raises(ConfigError, match="position"):
        robot.inverse_kinematics(np.array([np.nan, 0.0, 1.0]))
    with pytest.raises(ConfigError, match="orthonormal"):
        robot.inverse_kinematics(np.array([0.0, 0.0, 1.2]), np.ones((3, 3)))
    with pytest.raises(ConfigError, match="q_init"):
        robot.inverse_kinematics(np.array([0.0, 0.0, 1.2]), None, np.zeros(3))


def test_compiled_capsules_match_the_linear_map_of_the_frames():
    robot = Iiwa14(Workcell().robot_base_transform())
    rng = np.random.default_rng(3)
    q = rng.uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1], size=(4, 6, 7))
    fast = robot.link_capsules(q)
    reference = robot.link_capsules(q, frames=robot.forward_kinematics(q))
    assert fast.shape == (4, 6, robot.num_capsules, 2, 3)
    np.testing.assert_allclose(fast, reference, atol=1e-12)
    np.testing.assert_allclose(robot.link_capsules(q[0, 0]), reference[0, 0], atol=1e-12)
