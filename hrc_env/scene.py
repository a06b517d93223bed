"""The MuJoCo scene of the CHICO cell, composed with ``MjSpec``: bench, iiwa 14, operator, cameras.

The robot is built here from the tables in :mod:`hrc_env.robot` (link offsets, inertia, data-sheet
limits), so its collision capsules are exactly :meth:`Iiwa14.link_capsules`. It is driven by
gravity-compensated joint servos that track the reference ``(q_ref, qd_ref)`` the planner gives
each 2 ms substep. The operator is kinematic: one mocap body per limb capsule of
:mod:`hrc_env.skeleton`, placed from the recorded joints each frame.

Nothing in the scene makes contact: human-robot separation is computed exactly in numpy
(:mod:`hrc_env.geometry`), so MuJoCo's collision pipeline is switched off and a physics step costs
only the robot's dynamics. Every geom has ``contype = conaffinity = 0``.

Visuals: with ``meshes="menagerie"`` (or ``"auto"`` when they are available offline) the Menagerie
iiwa 14 meshes are attached to the links as visual-only geoms and the capsules are hidden (geom
group 3); otherwise the capsules render, coloured like the robot.

Servo design: joint ``i`` gets ``kp_i = I_i w^2`` and ``kv_i = 2 zeta I_i w``, with ``I_i`` the
largest diagonal entry of the joint-space inertia over a few poses, so every joint tracks with at
least the natural frequency ``w``. The velocity reference enters through the control:
``ctrl = q_ref + (kv/kp) qd_ref`` gives the force ``kp (q_ref - q) + kv (qd_ref - qd)`` with one
affine actuator per joint. Gravity compensation runs through the actuators (``actgravcomp``), so
servo plus gravity torque is clamped at the data-sheet torques (joint ``actfrcrange``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.gl import ensure_gl_backend
from hrc_env.robot import (
    HOME_Q,
    JOINT_NAMES,
    JOINT_RANGE,
    LINK_INERTIA,
    LINK_NAMES,
    MAX_TORQUE,
    NUM_JOINTS,
    TOOL_LENGTH,
    TOOL_MASS,
    TOOL_RADIUS,
    Iiwa14,
    link_offsets,
)
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, limb_segments
from hrc_env.skeleton import NUM_JOINTS as NUM_BODY_JOINTS
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

MESH_MODES = ("auto", "menagerie", "primitives")
MENAGERIE_ROBOT = "kuka_iiwa_14"

# Colours (rgba): the iiwa's orange joints and grey links, a neutral operator, a light bench.
ROBOT_ORANGE = (1.0, 0.42, 0.04, 1.0)
ROBOT_GREY = (0.55, 0.55, 0.58, 1.0)
OPERATOR_RGBA = (0.25, 0.45, 0.75, 1.0)
BENCH_RGBA = (0.72, 0.62, 0.48, 1.0)
BAY_RGBA = (0.1, 0.7, 0.3, 1.0)

# Geom groups: MuJoCo renders groups 0-2 by default.
GROUP_SCENE, GROUP_OPERATOR, GROUP_VISIBLE_ROBOT, GROUP_HIDDEN = 0, 1, 2, 3

#: Poses over which the servo sizes each joint's inertia (home, stretched out, folded).
_SIZING_POSES = np.array(
    [
        HOME_Q,
        [0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, np.pi / 2, np.pi / 2, 0.0, 0.0, np.pi / 2, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, np.pi / 4, 0.0, -np.pi / 2, 0.0, np.pi / 2, 0.0],
    ]
)


@dataclass(frozen=True)
class SceneConfig:
    """Options of :class:`Scene`. SI units."""

    timestep: float = 0.002
    """Physics step, s (500 Hz: the rate the planner's reference arrives at)."""
    meshes: str = "auto"
    """Robot visuals: "menagerie" (Menagerie meshes, error if not available offline or by
    download), "primitives" (the collision capsules), "auto" (meshes when MENAGERIE_ROOT or the
    mujoco-menagerie cache already holds them, never downloading; else primitives)."""
    geometry: str = "robot"
    """Capsule set of the robot geoms, as :class:`hrc_env.robot.Iiwa14` ("robot" or "chico")."""
    tool_length: float = TOOL_LENGTH
    """Flange-to-tool-point length, m (as :class:`hrc_env.robot.Iiwa14`)."""
    kinematic: bool = False
    """Play the reference back exactly (qpos = q_ref) instead of simulating the servos."""
    servo_frequency: float = 40.0
    """Natural frequency of every joint servo, Hz (at its largest inertia; higher elsewhere)."""
    servo_damping_ratio: float = 1.0
    """Damping ratio of the servos (1: critically damped)."""
    render_width: int = 640
    render_height: int = 480
    camera: str = "overview"
    """Default camera of :meth:`Scene.render`."""
    shadows: bool = False
    """Shadows cost much of the (software) render time; off by default."""

    def __post_init__(self) -> None:
        if self.meshes not in MESH_MODES:
            raise ConfigError(
                f"unknown meshes mode {self.meshes!r}; choose one of {choices(MESH_MODES)}"
            )
        if not (np.isfinite(self.timestep) and 0.0 < self.timestep <= 0.01):
            raise ConfigError(f"timestep must be in (0, 0.01] s, got {self.timestep!r}")
        if not (np.isfinite(self.servo_frequency) and self.servo_frequency > 0):
            raise ConfigError(f"servo_frequency must be positive, got {self.servo_frequency!r}")
        if not (np.isfinite(self.servo_damping_ratio) and self.servo_damping_ratio > 0):
            raise ConfigError(
                f"servo_damping_ratio must be positive, got {self.servo_damping_ratio!r}"
            )
        if not (16 <= self.render_width <= 4096 and 16 <= self.render_height <= 4096):
            raise ConfigError(
                "render size must be within 16..4096 px,"
                f" got {self.render_width}x{self.render_height}"
            )


def capsule_poses(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, orientation and half length of capsules given by their axis end points.

    Args:
        segments: ``(..., 2, 3)`` end points.

    Returns:
        ``(centre (..., 3), quat (..., 4) wxyz turning z onto the axis, half_length (...))``.
        A degenerate segment (both ends equal) gets the identity rotation and half length 0.
    """
    a, b = segments[..., 0, :], segments[..., 1, :]
    axis = b - a
    length = np.linalg.norm(axis, axis=-1)
    u = axis / np.where(length > 1e-12, length, 1.0)[..., None]
    u = np.where((length > 1e-12)[..., None], u, [0.0, 0.0, 1.0])
    # Shortest-arc quaternion from z to u: (1 + u_z, -u_y, u_x, 0), normalised; for u = -z the
    # arc is undefined, take a half turn about x.
    quat = np.stack([1.0 + u[..., 2], -u[..., 1], u[..., 0], np.zeros_like(length)], axis=-1)
    norm = np.linalg.norm(quat, axis=-1, keepdims=True)
    flipped = norm[..., 0] < 1e-9
    quat = quat / np.where(flipped[..., None], 1.0, norm)
    quat = np.where(flipped[..., None], [0.0, 1.0, 0.0, 0.0], quat)
    return 0.5 * (a + b), quat, 0.5 * length


def menagerie_path(allow_download: bool) -> Path | None:
    """Folder of the Menagerie iiwa 14 model, or None where it cannot be had.

    Uses ``mujoco_menagerie``: ``MENAGERIE_ROOT`` when set, else its cache; downloads only when
    ``allow_download`` (and returns None if that fails, e.g. offline).
    """
    try:
        import mujoco_menagerie
    except ImportError:
        return None
    try:
        robot = mujoco_menagerie.get(MENAGERIE_ROBOT)
        cache = mujoco_menagerie.Cache()
        if cache.root is None and not cache.is_cached(robot) and not allow_download:
            return None
        path = Path(robot.path(cache, progress=None))
    except (mujoco_menagerie.MenagerieError, OSError):
        return None
    return path if (path / "iiwa14.xml").is_file() else None


def _yaw_quat(yaw: float) -> list[float]:
    return [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


def _look_at(eye: np.ndarray, target: np.ndarray) -> list[float]:
    """``xyaxes`` of a camera at ``eye`` looking at ``target`` with the world z up."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return [*right, *up]


class Scene:
    """The cell as a MuJoCo model and data, with named handles for the env.

    Args:
        workcell: where bench, robot and operator are (default :data:`DEFAULT_WORKCELL`).
        config: :class:`SceneConfig`.

    Attributes:
        model, data: the compiled ``MjModel`` / ``MjData``.
        robot: the :class:`Iiwa14` whose capsules the robot geoms are.
        uses_meshes: whether the Menagerie meshes were attached.
    """

    def __init__(self, workcell: Workcell | None = None, config: SceneConfig | None = None) -> None:
        self.workcell = workcell or DEFAULT_WORKCELL
        self.config = cfg = config or SceneConfig()
        self.robot = Iiwa14(self.workcell.robot_base_transform(), cfg.geometry, cfg.tool_length)
        mesh_dir = None
        if cfg.meshes != "primitives":
            mesh_dir = menagerie_path(allow_download=cfg.meshes == "menagerie")
            if mesh_dir is None and cfg.meshes == "menagerie":
                raise ConfigError(
                    "meshes='menagerie' but the mujoco-menagerie package could not resolve"
                    f" {MENAGERIE_ROBOT!r}: set MENAGERIE_ROOT to a folder holding"
                    f" {MENAGERIE_ROBOT}/, or connect once so the package can download it;"
                    " or use meshes='primitives'"
                )
        self.uses_meshes = mesh_dir is not None
        # The spec is not kept: an MjSpec does not pickle, and the compiled model is all the
        # scene needs (so a Scene, and an env, can be pickled and deep-copied).
        self.model = self._build_spec(mesh_dir).compile()
        self.data = mujoco.MjData(self.model)
        self._bind_names()
        self._tune_servos()
        self._renderer: mujoco.Renderer | None = None
        self.reset()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a GL context does not pickle; the copy makes its own
        return state

    # ------------------------------------------------------------------ building
    def _build_spec(self, mesh_dir: Path | None) -> mujoco.MjSpec:
        cfg = self.config
        spec = mujoco.MjSpec()
        spec.modelname = "chico_cell"
        spec.compiler.degree = False  # all angles here are radians
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        spec.option.timestep = cfg.timestep
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        spec.visual.global_.offwidth = max(cfg.render_width, 640)
        spec.visual.global_.offheight = max(cfg.render_height, 480)
        spec.visual.quality.shadowsize = 4096 if cfg.shadows else 0
        self._add_room(spec)
        self._add_bench(spec)
        self._add_robot(spec, mesh_dir)
        self._add_operator(spec)
        self._add_cameras(spec)
        return spec

    @staticmethod
    def _visual_geom(body, **kwargs):
        return body.add_geom(contype=0, conaffinity=0, **kwargs)

    def _add_room(self, spec: mujoco.MjSpec) -> None:
        texture, builtin = mujoco.mjtTexture, mujoco.mjtBuiltin
        spec.add_texture(
            name="grid", type=texture.mjTEXTURE_2D, builtin=builtin.mjBUILTIN_CHECKER,
            rgb1=[0.82, 0.82, 0.82], rgb2=[0.74, 0.74, 0.74], width=256, height=256,
        )
        spec.add_texture(
            name="sky", type=texture.mjTEXTURE_SKYBOX, builtin=builtin.mjBUILTIN_GRADIENT,
            rgb1=[0.55, 0.62, 0.7], rgb2=[0.12, 0.14, 0.18], width=64, height=64,
        )
        spec.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8], reflectance=0.0)
        self._visual_geom(
            spec.worldbody, name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4, 4, 0.05],
            material="floor", group=GROUP_SCENE,
        )
        for name, pos, direction in (
            ("key_light", [0.0, -1.0, 3.2], [0.0, 0.3, -1.0]),
            ("fill_light", [1.5, 1.5, 2.8], [-0.4, -0.4, -1.0]),
        ):
            spec.worldbody.add_light(
                name=name, pos=pos, dir=direction, castshadow=self.config.shadows,
                diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1],
            )

    def _add_bench(self, spec: mujoco.MjSpec) -> None:
        cell = self.workcell
        half_x, half_y = cell.table_size[0] / 2, cell.table_size[1] / 2
        self._visual_geom(
            spec.worldbody, name="bench_top", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half_x, half_y, cell.table_thickness / 2],
            pos=[0.0, 0.0, cell.table_height - cell.table_thickness / 2], rgba=BENCH_RGBA,
            group=GROUP_SCENE,
        )
        leg_height = cell.table_height - cell.table_thickness
        for sx in (-1, 1):
            for sy in (-1, 1):
                self._visual_geom(
                    spec.worldbody, type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[0.025, 0.025, leg_height / 2],
                    pos=[sx * (half_x - 0.04), sy * (half_y - 0.04), leg_height / 2],
                    rgba=[0.3, 0.3, 0.32, 1.0], group=GROUP_SCENE,
                )
        bay = cell.bay_position
        self._visual_geom(
            spec.worldbody, name="bay", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.05, 0.002, 0],
            pos=[bay[0], bay[1], cell.table_height + 0.002], rgba=BAY_RGBA, group=GROUP_SCENE,
        )

    def _add_robot(self, spec: mujoco.MjSpec, mesh_dir: Path | None) -> None:
        cell, robot = self.workcell, self.robot
        link_pos, link_quat = link_offsets()
        capsule_group = GROUP_HIDDEN if mesh_dir is not None else GROUP_VISIBLE_ROBOT
        visuals = _menagerie_visuals(spec, mesh_dir) if mesh_dir is not None else {}
        bodies = []
        parent = spec.worldbody
        for i, (name, mass, com, inertia) in enumerate(LINK_INERTIA):
            if i == 0:
                pos, quat = cell.robot_base, _yaw_quat(cell.robot_yaw)
            else:
                pos, quat = link_pos[i - 1], link_quat[i - 1]
            body = parent.add_body(
                name=name, pos=list(pos), quat=list(quat), mass=mass, ipos=list(com),
                inertia=list(inertia), explicitinertial=True, gravcomp=1.0,
            )
            if i > 0:
                lo, hi = JOINT_RANGE[i - 1]
                body.add_joint(
                    name=JOINT_NAMES[i - 1], type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                    range=[lo, hi], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    actgravcomp=True, actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    actfrcrange=[-MAX_TORQUE[i - 1], MAX_TORQUE[i - 1]],
                )
            for mesh, material, gpos, gquat in visuals.get(name, ()):
                self._visual_geom(
                    body, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, material=material,
                    pos=gpos, quat=gquat, group=GROUP_VISIBLE_ROBOT,
                )
            bodies.append(body)
            parent = body
        if robot.tool_length > 0:
            # The tool's mass as a solid cylinder centred between flange and tool point.
            radial = TOOL_MASS * (3 * TOOL_RADIUS**2 + robot.tool_length**2) / 12
            bodies[-1].add_body(
                name="tool", pos=[0, 0, robot.tool_point[2] - robot.tool_length / 2],
                mass=TOOL_MASS, inertia=[radial, radial, TOOL_MASS * TOOL_RADIUS**2 / 2],
                explicitinertial=True, gravcomp=1.0,
            )
        bodies[-1].add_site(
            name="tool_point", pos=list(robot.tool_point), size=[0.01, 0, 0], group=GROUP_HIDDEN
        )
        local = np.array([[c.a, c.b] for c in robot.capsules])
        centres, quats, halves = capsule_poses(local)
        for k, cap in enumerate(robot.capsules):
            self._visual_geom(
                bodies[cap.frame], name=f"capsule_{cap.name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[cap.radius, halves[k], 0], pos=list(centres[k]), quat=list(quats[k]),
                rgba=ROBOT_ORANGE if k % 2 == 0 else ROBOT_GREY, group=capsule_group,
            )
        for i, name in enumerate(JOINT_NAMES):
            spec.add_actuator(
                name=f"servo{i + 1}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                gainprm=[1.0] + [0.0] * 9, biasprm=[0.0, -1.0, 0.0] + [0.0] * 7,
                ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
            )

    def _add_operator(self, spec: mujoco.MjSpec) -> None:
        for name, radius in zip(LIMB_NAMES, LIMB_RADII):
            body = spec.worldbody.add_body(name=f"operator_{name}", mocap=True)
            self._visual_geom(
                body, name=f"limb_{name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[radius, 0.1, 0], rgba=OPERATOR_RGBA, group=GROUP_OPERATOR,
            )

    def _add_cameras(self, spec: mujoco.MjSpec) -> None:
        cell = self.workcell
        op = np.array([*cell.operator_position, 1.0])
        base = np.array(cell.robot_base)
        target = 0.5 * (op + base) + [0.0, 0.0, 0.15]
        # Overview: from the operator's front-left, raised, so the bench lies between them.
        eye = target + np.array([-2.0, 0.7, 0.8])
        world = spec.worldbody
        world.add_camera(name="overview", pos=list(eye), xyaxes=_look_at(eye, target), fovy=50)
        world.add_camera(name="top", pos=[0.0, -0.2, 3.3], xyaxes=[1, 0, 0, 0, 1, 0], fovy=45)
        # Side: from behind the robot's side of the bench, facing the operator.
        eye = np.array([0.0, 2.2, 1.6])
        world.add_camera(
            name="side", pos=list(eye), xyaxes=_look_at(eye, np.array([0.0, -0.3, 1.0])), fovy=50
        )

    # ------------------------------------------------------------------ handles
    def _bind_names(self) -> None:
        m = self.model
        joints = [m.joint(n) for n in JOINT_NAMES]
        # The robot's joints, dofs and servos are consecutive: slices index them cheaply.
        self._qpos_adr = _as_slice([j.qposadr[0] for j in joints])
        self._dof_adr = _as_slice([j.dofadr[0] for j in joints])
        self._servo = _as_slice([m.actuator(f"servo{i + 1}").id for i in range(NUM_JOINTS)])
        self._limb_mocap = np.array([m.body(f"operator_{n}").mocapid[0] for n in LIMB_NAMES])
        self._limb_geom = np.array([m.geom(f"limb_{n}").id for n in LIMB_NAMES])
        names = self.robot.capsule_names
        self.robot_geom_ids = np.array([m.geom(f"capsule_{n}").id for n in names])
        """``(K,)`` geom ids of the robot capsules, in :attr:`Iiwa14.capsule_names` order."""
        self.limb_geom_ids = self._limb_geom.copy()
        """``(L,)`` geom ids of the operator capsules, in ``LIMB_NAMES`` order."""
        self.camera_names = tuple(m.camera(i).name for i in range(m.ncam))

    def _tune_servos(self) -> None:
        """Set each servo's gains from the joint's largest inertia (see the module docstring)."""
        m, cfg = self.model, self.config
        d = mujoco.MjData(m)
        inertia = np.zeros(NUM_JOINTS)
        for q in _SIZING_POSES:
            d.qpos[self._qpos_adr] = q
            mujoco.mj_forward(m, d)
            full = np.zeros((m.nv, m.nv))
            mujoco.mj_fullM(m, d, full)
            inertia = np.maximum(inertia, np.diag(full)[self._dof_adr])
        omega = 2 * np.pi * cfg.servo_frequency
        self.servo_kp = inertia * omega**2
        self.servo_kv = 2 * cfg.servo_damping_ratio * inertia * omega
        m.actuator_gainprm[self._servo, 0] = self.servo_kp
        m.actuator_biasprm[self._servo, 1] = -self.servo_kp
        m.actuator_biasprm[self._servo, 2] = -self.servo_kv
        # ctrl = q_ref + lead * qd_ref. The reference is the state wanted at the END of the step
        # (what a trajectory generator's next sample means); the servo force is evaluated at its
        # start, so the position target is moved back by one step along qd_ref.
        self._lead = self.servo_kv / self.servo_kp - m.opt.timestep

    # ------------------------------------------------------------------ state
    @property
    def robot_q(self) -> np.ndarray:
        """``(7,)`` joint positions, rad."""
        return self.data.qpos[self._qpos_adr].copy()

    @property
    def robot_qd(self) -> np.ndarray:
        """``(7,)`` joint velocities, rad/s."""
        return self.data.qvel[self._dof_adr].copy()

    @property
    def robot_torque(self) -> np.ndarray:
        """``(7,)`` actuator torques incl. gravity compensation, N m (within ``MAX_TORQUE``)."""
        return self.data.qfrc_actuator[self._dof_adr].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Robot at rest at ``q0`` (default :data:`HOME_Q`), servos holding it, time 0.

        The operator stays where :meth:`set_operator` last put it.
        """
        q0 = HOME_Q if q0 is None else self._check_q(q0, "q0")
        mocap = self.data.mocap_pos.copy(), self.data.mocap_quat.copy()
        mujoco.mj_resetData(self.model, self.data)
        self.data.mocap_pos[:], self.data.mocap_quat[:] = mocap
        self.data.qpos[self._qpos_adr] = q0
        self._q_ref = q0.copy()
        self._qd_ref = np.zeros(NUM_JOINTS)
        self.data.ctrl[self._servo] = q0
        mujoco.mj_forward(self.model, self.data)

    @staticmethod
    def _check_q(q, what: str) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise ConfigError(f"{what} must be a finite ({NUM_JOINTS},) vector, got {np.shape(q)}")
        return q

    def set_robot_reference(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Servo reference: the state wanted at the END of the next step (a trajectory
        generator's next sample, e.g. ruckig's ``new_position``/``new_velocity``).

        Args: ``q`` ``(7,)`` rad and ``qd`` ``(7,)`` rad/s. The robot reaches it within the
        servo's tracking error (well under a milliradian at data-sheet speeds).
        """
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        ctrl = q + self._lead * qd if q.shape == qd.shape == (NUM_JOINTS,) else None
        if ctrl is None or not np.isfinite(ctrl).all():  # one check covers NaN/inf in both
            self._check_q(q, "q_ref")
            self._check_q(qd, "qd_ref")
        self._q_ref, self._qd_ref = q, qd
        self.data.ctrl[self._servo] = ctrl

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (``n * timestep`` seconds) towards the current reference."""
        if self.config.kinematic:
            self.data.qpos[self._qpos_adr] = self._q_ref
            self.data.qvel[self._dof_adr] = self._qd_ref
            self.data.time += n * self.model.opt.timestep
            mujoco.mj_kinematics(self.model, self.data)
            return
        mujoco.mj_step(self.model, self.data, nstep=n)

    def follow(self, q_ref: np.ndarray, qd_ref: np.ndarray) -> np.ndarray:
        """Track a sampled reference, one physics step per row; returns the ``(n, 7)`` joint
        positions reached after each step (checks the arrays once, for the hot path)."""
        q_ref = np.asarray(q_ref, dtype=np.float64)
        qd_ref = np.asarray(qd_ref, dtype=np.float64)
        if q_ref.ndim != 2 or q_ref.shape[1] != NUM_JOINTS or qd_ref.shape != q_ref.shape:
            raise ConfigError(
                f"q_ref and qd_ref must both have shape (n, {NUM_JOINTS}), got {q_ref.shape}"
                f" and {qd_ref.shape}"
            )
        if not (np.all(np.isfinite(q_ref)) and np.all(np.isfinite(qd_ref))):
            raise ConfigError("q_ref and qd_ref must be finite")
        if self.config.kinematic:
            reached = np.empty_like(q_ref)
            for k in range(len(q_ref)):
                self._q_ref, self._qd_ref = q_ref[k], qd_ref[k]
                self.step()
                reached[k] = self.data.qpos[self._qpos_adr]
            return reached
        # The hot path: one servo target per physics step, no per-step Python beyond that.
        model, data, servo, qpos = self.model, self.data, self._servo, self._qpos_adr
        ctrl = q_ref + self._lead * qd_ref
        reached = np.empty_like(q_ref)
        ctrl_view, qpos_view = data.ctrl[servo], data.qpos[qpos]  # views into MuJoCo's arrays
        for k in range(len(q_ref)):
            ctrl_view[:] = ctrl[k]
            mujoco.mj_step(model, data)
            reached[k] = qpos_view
        self._q_ref, self._qd_ref = q_ref[-1], qd_ref[-1]
        return reached

    def robot_capsules(self) -> np.ndarray:
        """``(K, 2, 3)`` world end points of the robot's capsules at the current joint positions,
        read from MuJoCo's geom poses (same order and geometry as ``robot.link_capsules``)."""
        mujoco.mj_kinematics(self.model, self.data)  # poses of the current qpos (mj_step lags)
        ids = self.robot_geom_ids
        centre = self.data.geom_xpos[ids]
        axis = self.data.geom_xmat[ids][:, 2::3]  # z column of each rotation: the capsule axis
        half = self.model.geom_size[ids, 1][:, None] * axis
        out = np.empty((len(ids), 2, 3))
        np.subtract(centre, half, out=out[:, 0])
        np.add(centre, half, out=out[:, 1])
        return out

    def set_operator(self, positions: np.ndarray) -> None:
        """Place the operator's limb capsules from ``(15, 3)`` world joint positions, m."""
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (NUM_BODY_JOINTS, 3) or not np.all(np.isfinite(positions)):
            raise MotionError(
                f"operator positions must be a finite ({NUM_BODY_JOINTS}, 3) array, got shape"
                f" {positions.shape}"
            )
        centre, quat, half = capsule_poses(limb_segments(positions))
        self.data.mocap_pos[self._limb_mocap] = centre
        self.data.mocap_quat[self._limb_mocap] = quat
        self.model.geom_size[self._limb_geom, 1] = half
        self.model.geom_rbound[self._limb_geom] = half + LIMB_RADII

    def update_kinematics(self) -> None:
        """Recompute world poses (mocap limbs included) without stepping physics."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # ------------------------------------------------------------------ rendering
    def render(
        self, renderer: mujoco.Renderer | tuple[int, int] | None = None, camera: str | None = None
    ) -> np.ndarray:
        """``(H, W, 3)`` uint8 image of the current state.

        Args:
            renderer: a ``mujoco.Renderer`` to draw with, or ``(height, width)``, or None for the
                scene's own renderer at the configured size.
            camera: camera name (default ``config.camera``); one of :attr:`camera_names`.
        """
        camera = camera or self.config.camera
        if camera not in self.camera_names:
            raise ConfigError(
                f"unknown camera {camera!r}; choose one of {choices(self.camera_names)}"
            )
        if not isinstance(renderer, mujoco.Renderer):
            height, width = renderer or (self.config.render_height, self.config.render_width)
            limit = (self.model.vis.global_.offheight, self.model.vis.global_.offwidth)
            if not (0 < height <= limit[0] and 0 < width <= limit[1]):
                raise ConfigError(
                    f"render size {height}x{width} must be within 1..{limit[0]}x{limit[1]}"
                )
            current = self._renderer
            if current is None or (current.height, current.width) != (height, width):
                self.close()
                ensure_gl_backend()  # headless without MUJOCO_GL: EGL, else OSMesa
                self._renderer = mujoco.Renderer(self.model, height, width)
            renderer = self._renderer
        self.update_kinematics()
        renderer.update_scene(self.data, camera=camera)
        return renderer.render()

    def close(self) -> None:
        """Free the renderer's GL context (the scene stays usable)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _as_slice(indices) -> slice:
    """The slice covering consecutive ``indices`` (the scene is built so that they are)."""
    start, stop = int(indices[0]), int(indices[-1]) + 1
    if list(indices) != list(range(start, stop)):
        raise AssertionError(f"expected consecutive indices, got {list(indices)}")
    return slice(start, stop)


def _menagerie_visuals(spec: mujoco.MjSpec, mesh_dir: Path) -> dict[str, list[tuple]]:
    """Add the Menagerie iiwa's meshes and materials to ``spec``; return its visual geoms by body.

    Reads ``iiwa14.xml`` for which meshes sit on which link (visual geoms: mesh type, no contact)
    and where; the link frames of our model are the Menagerie's, so poses carry over as they are.
    """
    source = mujoco.MjSpec.from_file(str(mesh_dir / "iiwa14.xml"))
    mesh_root = mesh_dir / (source.meshdir or "")
    for mat in source.materials:
        spec.add_material(
            name=f"iiwa_{mat.name}", rgba=list(mat.rgba), specular=mat.specular,
            shininess=mat.shininess,
        )
    for mesh in source.meshes:
        spec.add_mesh(name=f"iiwa_{mesh.name}", file=os.fspath(mesh_root / mesh.file))
    visuals: dict[str, list[tuple]] = {}
    for name in LINK_NAMES:
        body = source.body(name)
        if body is None:
            raise ConfigError(f"the Menagerie model in {mesh_dir} has no body {name!r}")
        for geom in body.geoms:
            visual = geom.contype == 0 and geom.conaffinity == 0
            if geom.type == mujoco.mjtGeom.mjGEOM_MESH and visual:
                material = f"iiwa_{geom.material}" if geom.material else ""
                visuals.setdefault(name, []).append(
                    (f"iiwa_{geom.meshname}", material, list(geom.pos), list(geom.quat))
                )
    return visuals
