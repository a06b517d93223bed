"""The MuJoCo cell: model facts, capsules vs numpy FK, servos, operator mocap, rendering."""

from __future__ import annotations

import urllib.request

import mujoco
import numpy as np
import pytest
import ruckig

from hrc_env.errors import ConfigError, MotionError
from hrc_env.geometry import capsule_distances
from hrc_env.robot import HOME_Q, JOINT_NAMES, JOINT_RANGE, MAX_TORQUE, MAX_VELOCITY
from hrc_env.scene import Scene, SceneConfig
from hrc_env.skeleton import JOINT_NAMES as BODY_JOINTS
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, limb_segments
from hrc_env.workcell import DEFAULT_WORKCELL

# A standing operator at the workcell's place, facing +y (the bench), hands over the bench top.
_STANDING = {
    "pelvis": (0.0, 0.0, 0.95), "r_hip": (0.09, 0.0, 0.93), "r_knee": (0.1, 0.02, 0.5),
    "r_ankle": (0.1, 0.0, 0.08), "l_hip": (-0.09, 0.0, 0.93), "l_knee": (-0.1, 0.02, 0.5),
    "l_ankle": (-0.1, 0.0, 0.08), "nose": (0.0, 0.1, 1.62), "neck": (0.0, 0.0, 1.45),
    "r_shoulder": (0.18, 0.0, 1.42), "r_elbow": (0.22, 0.15, 1.15), "r_wrist": (0.25, 0.45, 1.0),
    "l_shoulder": (-0.18, 0.0, 1.42), "l_elbow": (-0.22, 0.1, 1.15), "l_wrist": (-0.15, 0.4, 0.95),
}


def standing_operator() -> np.ndarray:
    x, y = DEFAULT_WORKCELL.operator_position
    return np.array([_STANDING[n] for n in BODY_JOINTS]) + [x, y, 0.0]


def random_q(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.9 * JOINT_RANGE[:, 0], 0.9 * JOINT_RANGE[:, 1], (n, 7))


def geom_segments(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """World axis end points of capsule geoms, from MuJoCo's poses."""
    d, m = scene.data, scene.model
    axis = d.geom_xmat[ids].reshape(-1, 3, 3)[:, :, 2] * m.geom_size[ids, 1:2]
    return np.stack([d.geom_xpos[ids] - axis, d.geom_xpos[ids] + axis], axis=1)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(config=SceneConfig(meshes="primitives"))


def test_model_facts(scene):
    m = scene.model
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    for i, name in enumerate(JOINT_NAMES):
        j = m.joint(name)
        np.testing.assert_allclose(j.range, JOINT_RANGE[i])
        np.testing.assert_allclose(m.jnt_actfrcrange[j.id], [-MAX_TORQUE[i], MAX_TORQUE[i]])
        assert m.jnt_actgravcomp[j.id]
    robot_bodies = [m.body(n).id for n in ("link1", "link7")]
    np.testing.assert_allclose(m.body_gravcomp[robot_bodies], 1.0)
    assert m.nmocap == len(LIMB_NAMES)
    assert "overview" in scene.camera_names
    base = m.body("base").id
    np.testing.assert_allclose(scene.data.xpos[base], DEFAULT_WORKCELL.robot_base)
    bench = m.geom("bench_top").id
    top = scene.data.geom_xpos[bench][2] + m.geom_size[bench][2]
    assert top == pytest.approx(DEFAULT_WORKCELL.table_height)


@pytest.mark.parametrize("geometry", ["robot", "chico"])
def test_mujoco_capsules_coincide_with_numpy(geometry):
    scene = Scene(config=SceneConfig(meshes="primitives", geometry=geometry))
    ids = scene.robot_geom_ids
    np.testing.assert_allclose(scene.model.geom_size[ids, 0], scene.robot.capsule_radii)
    for q in random_q(10):
        scene.data.qpos[:7] = q
        mujoco.mj_kinematics(scene.model, scene.data)
        ours = scene.robot.link_capsules(q)
        np.testing.assert_allclose(geom_segments(scene, ids), ours, atol=1e-9)


def test_set_operator_places_limb_capsules_exactly(scene):
    pose = standing_operator()
    scene.set_operator(pose)
    scene.update_kinematics()
    ids = scene.limb_geom_ids
    np.testing.assert_allclose(geom_segments(scene, ids), limb_segments(pose), atol=1e-9)
    np.testing.assert_allclose(scene.model.geom_size[ids, 0], LIMB_RADII)
    assert scene.model.geom_size[ids[LIMB_NAMES.index("head")], 1] == 0.0
    # A limb pointing straight down (the -z special case of the orientation).
    pose2 = pose.copy()
    pose2[14] = pose2[13] - [0.0, 0.0, 0.25]
    scene.set_operator(pose2)
    scene.update_kinematics()
    np.testing.assert_allclose(geom_segments(scene, ids), limb_segments(pose2), atol=1e-9)
    with pytest.raises(MotionError, match=r"\(15, 3\)"):
        scene.set_operator(np.zeros((14, 3)))
    with pytest.raises(MotionError, match="finite"):
        scene.set_operator(np.full((15, 3), np.nan))


def test_geometry_distances_match_mj_geom_distance(scene):
    pose = standing_operator()
    scene.set_operator(pose)
    limbs = limb_segments(pose)
    # Tool point at the right wrist (capsules overlap), 10 cm beyond it (near), random (far).
    q_touch = scene.robot.inverse_kinematics(pose[11], None, HOME_Q)
    q_near = scene.robot.inverse_kinematics(pose[11] + [0.0, 0.1, 0.0], None, HOME_Q)
    closest = []
    for q in np.vstack([q_touch, q_near, random_q(3, seed=5)]):
        scene.reset(q)
        scene.update_kinematics()
        robot = scene.robot
        ours = capsule_distances(limbs, LIMB_RADII, robot.link_capsules(q), robot.capsule_radii)
        theirs = np.array(
            [
                [
                    mujoco.mj_geomDistance(scene.model, scene.data, int(a), int(b), 10.0, None)
                    for b in scene.robot_geom_ids
                ]
                for a in scene.limb_geom_ids
            ]
        )
        np.testing.assert_allclose(ours, theirs, atol=1e-6)
        closest.append(ours.min())
    assert closest[0] < 0.0 < closest[1] < 0.1


def _ruckig_move(q0, q1, dt, acc_factor):
    otg = ruckig.Ruckig(7, dt)
    inp, out = ruckig.InputParameter(7), ruckig.OutputParameter(7)
    inp.current_position, inp.target_position = list(q0), list(q1)
    inp.max_velocity = list(MAX_VELOCITY)
    inp.max_acceleration = list(acc_factor * MAX_VELOCITY)
    inp.max_jerk = list(10 * acc_factor * MAX_VELOCITY)
    qs, qds = [], []
    while True:
        result = otg.update(inp, out)
        assert result in (ruckig.Result.Working, ruckig.Result.Finished)
        qs.append(list(out.new_position))
        qds.append(list(out.new_velocity))
        out.pass_to_input(inp)
        if result == ruckig.Result.Finished:
            return np.array(qs), np.array(qds)


def test_servos_track_a_fast_move_within_torque_limits(scene):
    q1 = np.array([1.5, -0.3, 1.2, -1.9, 1.5, 1.2, -2.0])
    q_ref, qd_ref = _ruckig_move(HOME_Q, q1, scene.model.opt.timestep, acc_factor=4.0)
    # A full-speed move: the slowest-to-arrive joint runs at its data-sheet speed.
    assert np.isclose(np.abs(qd_ref).max(axis=0), MAX_VELOCITY, rtol=1e-3).any()
    scene.reset(HOME_Q)
    errors, torques = [], []
    for q, qd in zip(q_ref, qd_ref):
        scene.set_robot_reference(q, qd)
        scene.step()
        errors.append(scene.robot_q - q)
        torques.append(scene.robot_torque)
    assert np.abs(errors).max() < 1.5e-3  # rad, at every 2 ms step
    assert np.all(np.abs(torques).max(axis=0) < 0.9 * MAX_TORQUE)  # never near the clamp
    # follow() is the same loop with one check for the whole reference.
    scene.reset(HOME_Q)
    reached = scene.follow(q_ref, qd_ref)
    np.testing.assert_allclose(reached[-1], q1, atol=1e-3)


def test_gravity_compensation_holds_static_poses(scene):
    for q in random_q(4, seed=3):
        scene.reset(q)
        scene.step(500)  # 1 s
        np.testing.assert_allclose(scene.robot_q, q, atol=1e-9)
        # The actuators carry the arm's weight: their torque is the gravity torque.
        np.testing.assert_allclose(scene.robot_torque, scene.data.qfrc_bias[:7], atol=1e-6)
    assert scene.model.opt.gravity[2] == pytest.approx(-9.81)


def test_kinematic_playback_is_exact():
    scene = Scene(config=SceneConfig(meshes="primitives", kinematic=True))
    q, qd = random_q(1, seed=4)[0], np.full(7, 0.1)
    scene.set_robot_reference(q, qd)
    scene.step(3)
    np.testing.assert_array_equal(scene.robot_q, q)
    np.testing.assert_array_equal(scene.robot_qd, qd)
    assert scene.time == pytest.approx(0.006)


def test_bad_inputs_raise_clear_errors(scene):
    with pytest.raises(ConfigError, match="'auto', 'menagerie', 'primitives'"):
        SceneConfig(meshes="stl")
    with pytest.raises(ConfigError, match="timestep"):
        SceneConfig(timestep=0.0)
    with pytest.raises(ConfigError, match="q_ref"):
        scene.set_robot_reference(np.zeros(6), np.zeros(7))
    with pytest.raises(ConfigError, match="qd_ref"):
        scene.set_robot_reference(np.zeros(7), np.full(7, np.inf))
    with pytest.raises(ConfigError, match="'overview'"):
        scene.render((32, 32), camera="nope")


@pytest.fixture
def no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the scene tried to download")

    monkeypatch.setattr(urllib.request, "urlopen", refuse)


def test_auto_falls_back_to_primitives_without_network(monkeypatch, tmp_path, no_network):
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))  # resolves to nothing
    assert not Scene(config=SceneConfig(meshes="auto")).uses_meshes
    with pytest.raises(ConfigError, match="MENAGERIE_ROOT"):
        Scene(config=SceneConfig(meshes="menagerie"))
    monkeypatch.delenv("MENAGERIE_ROOT")
    monkeypatch.setenv("MENAGERIE_CACHE_DIR", str(tmp_path / "cache"))  # empty cache: no download
    scene = Scene(config=SceneConfig(meshes="auto"))
    assert not scene.uses_meshes and scene.model.nmesh == 0


def _render_checks(scene: Scene) -> np.ndarray:
    scene.set_operator(standing_operator())
    image = scene.render()
    assert image.shape == (96, 128, 3) and image.dtype == np.uint8
    assert image.std() > 10  # a picture, not a blank frame
    assert scene.render((48, 64), camera="top").shape == (48, 64, 3)
    scene.close()
    return image


def test_render_primitives_headless(no_network):
    scene = Scene(config=SceneConfig(meshes="primitives", render_width=128, render_height=96))
    assert not scene.uses_meshes and scene.model.nmesh == 0
    assert np.all(scene.model.geom_group[scene.robot_geom_ids] == 2)  # the capsules show
    _render_checks(scene)


def test_render_menagerie_meshes(monkeypatch, menagerie_root, no_network):
    monkeypatch.setenv("MENAGERIE_ROOT", str(menagerie_root))
    size = dict(render_width=128, render_height=96)
    scene = Scene(config=SceneConfig(meshes="menagerie", **size))
    assert scene.uses_meshes
    assert np.all(scene.model.geom_group[scene.robot_geom_ids] == 3)  # capsules hidden
    meshes = scene.model.geom_type == mujoco.mjtGeom.mjGEOM_MESH
    assert meshes.sum() == 15 and np.all(scene.model.geom_contype[meshes] == 0)
    assert np.all(scene.model.geom_conaffinity[meshes] == 0)
    with_meshes = _render_checks(scene)
    auto = Scene(config=SceneConfig(meshes="auto", **size))
    assert auto.uses_meshes  # MENAGERIE_ROOT resolves offline
    primitives = _render_checks(Scene(config=SceneConfig(meshes="primitives", **size)))
    assert np.abs(primitives.astype(int) - with_meshes).mean() > 1.0


def test_robot_capsules_from_mujoco_match_numpy_kinematics():
    import numpy as np

    from hrc_env.robot import JOINT_RANGE
    from hrc_env.scene import Scene

    scene = Scene()
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = rng.uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1])
        scene.reset(q)
        np.testing.assert_allclose(scene.robot_capsules(), scene.robot.link_capsules(q), atol=1e-9)
