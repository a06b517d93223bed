"""KUKA LBR iiwa 14 R820: data-sheet limits, batched forward kinematics, link capsules and IK.

Pure numpy, no simulator: the env's hot path calls :meth:`Iiwa14.link_capsules` for the 25
future configurations of the plan every step, so forward kinematics is one short chain of
batched 4x4 products. :mod:`hrc_env.scene` builds the MuJoCo model from the same tables, so
the simulated capsules coincide with these.

Frames follow the MuJoCo Menagerie model (``kuka_iiwa_14/iiwa14.xml``, BSD-3, from Drake): every
joint turns about the z axis of its link's frame; the fixed offsets and rotations between the
link frames are in ``_LINK_POS`` and ``_LINK_QUAT``. Frame 0 is the base (mounting plate), frames
1..7 are links 1..7; the flange is 0.045 m along link 7's z axis.

Two collision models (``geometry=``):

* ``"robot"``: one capsule per link (base, link1..link7) plus the tool, each the capsule of
  smallest rounded size around the link's Menagerie visual mesh (every mesh vertex lies inside,
  see ``tests/test_robot.py``), so separations are measured from the real outer shell.
* ``"chico"``: the CHICO paper's model, 8 cm diameter capsules along the chain of the 9 points
  base, link1..link7 origins, flange (the chain CHICO records as the robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial.transform import Rotation

from hrc_env.errors import ConfigError, PlannerError, choices
from hrc_env.workcell import DEFAULT_WORKCELL

# --- Data sheet (KUKA LBR iiwa 14 R820, via Drake's iiwa_description README and the Menagerie
# model's joint ranges; see ../shared/menagerie/README.md) -----------------------------------
NUM_JOINTS = 7
JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, NUM_JOINTS + 1))
#: Frame names, index 0..7 of :meth:`Iiwa14.forward_kinematics`.
LINK_NAMES: tuple[str, ...] = ("base",) + tuple(f"link{i}" for i in range(1, NUM_JOINTS + 1))

_RANGE_DEG = np.array([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
#: ``(7, 2)`` joint position limits in radians (lower, upper).
JOINT_RANGE: np.ndarray = np.stack([-np.deg2rad(_RANGE_DEG), np.deg2rad(_RANGE_DEG)], axis=1)
#: ``(7,)`` maximum joint speeds in rad/s (data sheet: 85, 85, 100, 75, 130, 135, 135 deg/s).
MAX_VELOCITY: np.ndarray = np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])
#: ``(7,)`` maximum joint torques in N m (data sheet).
MAX_TORQUE: np.ndarray = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])
#: The Menagerie model's "home" keyframe: elbow bent, flange above the base.
HOME_Q: np.ndarray = np.array([0.0, 0.785398, 0.0, -1.5708, 0.0, 0.0, 0.0])

# --- Kinematics (Menagerie iiwa14.xml body offsets, metres; quaternions w, x, y, z) -------------
_LINK_POS = np.array(
    [
        [0.0, 0.0, 0.1575],
        [0.0, 0.0, 0.2025],
        [0.0, 0.2045, 0.0],
        [0.0, 0.0, 0.2155],
        [0.0, 0.1845, 0.0],
        [0.0, 0.0, 0.2155],
        [0.0, 0.081, 0.0],
    ]
)
_SQRT_HALF = np.sqrt(0.5)
_Q_FLIP = (0.0, 0.0, _SQRT_HALF, _SQRT_HALF)  # 180 deg about (y + z): next axis along parent y
_Q_TILT = (_SQRT_HALF, _SQRT_HALF, 0.0, 0.0)  # +90 deg about x
_LINK_QUAT = np.array([(1.0, 0.0, 0.0, 0.0), _Q_FLIP, _Q_FLIP, _Q_TILT, _Q_FLIP, _Q_TILT, _Q_FLIP])
#: Flange (Menagerie ``attachment_site``) distance along link 7's z axis, metres.
FLANGE_OFFSET = 0.045

# --- Link inertia (Menagerie iiwa14.xml, from Drake): mass kg, centre of mass m, diag inertia ---
#: ``(name, mass, com (3,), diagonal inertia (3,))`` of base and links 1..7, in link frames.
LINK_INERTIA: tuple[tuple[str, float, tuple[float, ...], tuple[float, ...]], ...] = (
    ("base", 5.0, (-0.1, 0.0, 0.07), (0.05, 0.06, 0.03)),
    ("link1", 5.76, (0.0, -0.03, 0.12), (0.0333, 0.033, 0.0123)),
    ("link2", 6.35, (0.0003, 0.059, 0.042), (0.0305, 0.0304, 0.011)),
    ("link3", 3.5, (0.0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    ("link4", 3.5, (0.0, 0.067, 0.034), (0.017, 0.0164, 0.006)),
    ("link5", 3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449)),
    ("link6", 1.8, (0.0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036)),
    ("link7", 1.2, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
)

# --- Tool: a generic short parallel gripper (an assumption: CHICO does not document its tool) --
#: Flange-to-fingertip length of the default tool, metres; the tool point is at its tip.
TOOL_LENGTH = 0.12
#: Radius of the tool's capsule, metres (a gripper body about 8 cm across).
TOOL_RADIUS = 0.04
#: Mass of the default tool, kg (used by the scene's dynamics).
TOOL_MASS = 0.6

# --- Collision capsules of geometry="robot" ----------------------------------------------------
# (name, frame index, end point a, end point b in that frame, radius). End points rounded by hand
# from a minimum-volume fit around each link's Menagerie visual mesh; each radius is the largest
# mesh-vertex distance from the segment, rounded up to the millimetre.
_ROBOT_CAPSULES: tuple[tuple[str, int, tuple[float, ...], tuple[float, ...], float], ...] = (
    ("base", 0, (-0.035, 0.0, 0.07), (0.0, 0.0, 0.06), 0.137),
    ("link1", 1, (0.0, -0.03, 0.20), (0.0, 0.0, 0.03), 0.094),
    ("link2", 2, (0.0, 0.0, 0.04), (0.0, 0.14, 0.0), 0.096),
    ("link3", 3, (0.0, 0.0, 0.035), (0.0, 0.04, 0.215), 0.080),
    ("link4", 4, (0.0, 0.148, 0.0), (0.0, 0.0, 0.04), 0.081),
    ("link5", 5, (0.0, 0.0, 0.02), (0.0, 0.05, 0.20), 0.072),
    ("link6", 6, (0.0, 0.028, -0.005), (0.0, -0.017, 0.0), 0.079),
    ("link7", 7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.015), 0.052),
)
#: Radius of every link capsule in the CHICO paper's model (8 cm diameter cylinders).
CHICO_LINK_RADIUS = 0.04

GEOMETRIES = ("robot", "chico")


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)`` (MuJoCo's convention)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# cos(q - phase) for phase 0 and pi/2 gives (cos q, sin q) of every joint in one call.
_COS_SIN_JOINT = np.r_[np.arange(NUM_JOINTS), np.arange(NUM_JOINTS)]
_COS_SIN_PHASE = np.r_[np.zeros(NUM_JOINTS), np.full(NUM_JOINTS, np.pi / 2)]


def _local_transform_map(base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear map ``(cos q, sin q) (14,) -> 7 flattened link transforms (112,)``, plus constant.

    Link ``i`` turns by ``fixed_i @ Rz(q_i)``: its first column is ``c x + s y`` and its second
    ``c y - s x`` (x, y the fixed part's first two columns); the base transform is folded into
    link 1.
    """
    fixed = _fixed_transforms(base)
    const = fixed.copy()
    const[:, :, :2] = 0.0
    cos_part = np.zeros_like(fixed)
    cos_part[:, :, :2] = fixed[:, :, :2]
    sin_part = np.zeros_like(fixed)
    sin_part[:, :, 0], sin_part[:, :, 1] = fixed[:, :, 1], -fixed[:, :, 0]
    linear = np.zeros((2 * NUM_JOINTS, NUM_JOINTS, 16))
    linear[np.arange(NUM_JOINTS), np.arange(NUM_JOINTS)] = cos_part.reshape(NUM_JOINTS, 16)
    linear[NUM_JOINTS + np.arange(NUM_JOINTS), np.arange(NUM_JOINTS)] = sin_part.reshape(
        NUM_JOINTS, 16
    )
    return linear.reshape(2 * NUM_JOINTS, -1), const.reshape(-1)


def _fixed_transforms(base: np.ndarray) -> np.ndarray:
    """``(7, 4, 4)`` fixed placement of links 1..7 in their parents, base folded into link 1."""
    fixed = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    fixed[:, :3, :3] = [_quat_to_matrix(q) for q in _LINK_QUAT]
    fixed[:, :3, 3] = _LINK_POS
    fixed[0] = base @ fixed[0]
    return fixed


@numba.njit(cache=True, nogil=True)
def _capsules_kernel(q, base, fixed, cap_frame, cap_points, out):  # noqa: C901  # pragma: no cover
    # Compiled forward kinematics and capsule end points, one configuration at a time: the
    # shield checks a few hundred configurations per step, where numpy's per-call overhead and
    # small BLAS products dominate. frames[f] is the 3 x 4 world pose of LINK_NAMES[f].
    frames = np.empty((NUM_JOINTS + 1, 3, 4))
    for r in range(3):
        for col in range(4):
            frames[0, r, col] = base[r, col]
    local = np.empty((3, 4))
    for m in range(q.shape[0]):
        for i in range(NUM_JOINTS):
            c, s = math.cos(q[m, i]), math.sin(q[m, i])
            for r in range(3):  # fixed_i @ Rz(q_i): the first two columns turn
                local[r, 0] = c * fixed[i, r, 0] + s * fixed[i, r, 1]
                local[r, 1] = c * fixed[i, r, 1] - s * fixed[i, r, 0]
                local[r, 2] = fixed[i, r, 2]
                local[r, 3] = fixed[i, r, 3]
            if i == 0:  # the base is folded into link 1's fixed part
                for r in range(3):
                    for col in range(4):
                        frames[1, r, col] = local[r, col]
                continue
            for r in range(3):
                for col in range(4):
                    v = frames[i, r, 0] * local[0, col] + frames[i, r, 1] * local[1, col] + \
                        frames[i, r, 2] * local[2, col]
                    if col == 3:
                        v += frames[i, r, 3]
                    frames[i + 1, r, col] = v
        for k in range(cap_frame.shape[0]):
            f = cap_frame[k]
            for e in range(2):
                for r in range(3):
                    out[m, k, e, r] = frames[f, r, 0] * cap_points[k, e, 0] + \
                        frames[f, r, 1] * cap_points[k, e, 1] + \
                        frames[f, r, 2] * cap_points[k, e, 2] + frames[f, r, 3]


def _capsule_map(capsules) -> np.ndarray:
    """Linear map from the 8 flattened frames ``(128,)`` to capsule end points ``(K * 6,)``."""
    linear = np.zeros((NUM_JOINTS + 1, 4, 4, len(capsules), 2, 3))
    for k, cap in enumerate(capsules):  # built once per robot
        for end, point in enumerate((cap.a, cap.b)):
            for row in range(3):  # world[row] = frame[row, :3] @ point + frame[row, 3]
                linear[cap.frame, row, :, k, end, row] = (*point, 1.0)
    return linear.reshape((NUM_JOINTS + 1) * 16, -1)


def _wrist_distance_range() -> tuple[float, float]:
    """Shoulder-to-wrist-centre distances the elbow (joint 4 within its range) can make, m."""
    upper = _LINK_POS[2, 1] + _LINK_POS[3, 2]  # joint 2 axis -> joint 4 axis
    fore = _LINK_POS[4, 1] + _LINK_POS[5, 2]  # joint 4 axis -> joint 6 axis
    bend = JOINT_RANGE[3, 1]
    closest = np.sqrt(upper**2 + fore**2 + 2 * upper * fore * np.cos(bend))
    return float(closest), float(upper + fore)


def link_offsets() -> tuple[np.ndarray, np.ndarray]:
    """Fixed placement of links 1..7 in their parent frames: ``(pos (7,3), quat (7,4) wxyz)``."""
    return _LINK_POS.copy(), _LINK_QUAT.copy()


@dataclass(frozen=True)
class CapsuleSpec:
    """One collision capsule fixed to a robot frame.

    Attributes:
        name: the link it covers (``"base"``, ``"link1"``.. ``"link7"``, ``"tool"``).
        frame: index into :data:`LINK_NAMES` of the frame it rides on.
        a, b: segment end points ``(3,)`` in that frame, metres.
        radius: metres.
    """

    name: str
    frame: int
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class IKConfig:
    """Damped least-squares inverse kinematics settings (see :meth:`Iiwa14.inverse_kinematics`)."""

    position_tolerance: float = 1e-4
    """Accepted tool-point position error, metres."""
    rotation_tolerance: float = 1e-3
    """Accepted orientation error (rotation angle), radians."""
    damping: float = 0.02
    """Levenberg damping lambda: keeps steps finite near singularities."""
    max_iterations: int = 200
    """Iterations per attempt."""
    max_step: float = 0.3
    """Largest joint change per iteration, radians (keeps the linearisation valid)."""
    null_space_gain: float = 0.05
    """Pull towards ``q_init`` in the null space (redundancy resolution: stay near the start)."""
    limit_margin: float = 0.02
    """Solutions stay this far inside the joint range, radians."""
    restarts: int = 10
    """Extra attempts from random configurations when the one from ``q_init`` fails."""
    seed: int = 0
    """Seed of the restart configurations (IK is deterministic)."""


class Iiwa14:
    """Kinematic model of an iiwa 14 mounted at ``base_transform`` in the world.

    Args:
        base_transform: ``(4, 4)`` robot base frame -> world; defaults to the CHICO workcell's.
        geometry: ``"robot"`` (capsules around the real links and tool) or ``"chico"`` (the
            paper's 8 cm capsules along the joint chain).
        tool_length: flange-to-tool-point length, metres (0: the bare flange, no tool capsule).
        ik: settings of :meth:`inverse_kinematics`.
    """

    def __init__(
        self,
        base_transform: np.ndarray | None = None,
        geometry: str = "robot",
        tool_length: float = TOOL_LENGTH,
        ik: IKConfig | None = None,
    ) -> None:
        if base_transform is None:
            base_transform = DEFAULT_WORKCELL.robot_base_transform()
        base = np.asarray(base_transform, dtype=np.float64)
        if base.shape != (4, 4) or not np.all(np.isfinite(base)):
            raise ConfigError(
                f"base_transform must be a finite (4, 4) matrix, got shape {base.shape}"
            )
        if not np.allclose(base[:3, :3] @ base[:3, :3].T, np.eye(3), atol=1e-6) or not np.allclose(
            base[3], [0, 0, 0, 1]
        ):
            raise ConfigError("base_transform must be a rigid transform (orthonormal rotation)")
        if geometry not in GEOMETRIES:
            raise ConfigError(f"unknown geometry {geometry!r}; choose one of {choices(GEOMETRIES)}")
        if not (np.isfinite(tool_length) and 0.0 <= tool_length <= 0.5):
            raise ConfigError(f"tool_length must be in [0, 0.5] m, got {tool_length!r}")
        self.base_transform = base
        self.geometry = geometry
        self.tool_length = float(tool_length)
        self.ik_config = ik or IKConfig()

        self._tool_point = np.array([0.0, 0.0, FLANGE_OFFSET + self.tool_length])
        self._local_map, self._local_const = _local_transform_map(base)

        self.capsules: tuple[CapsuleSpec, ...] = self._capsule_specs()
        self.capsule_names: tuple[str, ...] = tuple(c.name for c in self.capsules)
        self.capsule_radii: np.ndarray = np.array([c.radius for c in self.capsules])
        self.capsule_radii.setflags(write=False)
        self._capsule_map = _capsule_map(self.capsules)
        self._fixed = _fixed_transforms(base)
        self._cap_frame = np.array([c.frame for c in self.capsules], dtype=np.intp)
        self._cap_points = np.array([(c.a, c.b) for c in self.capsules], dtype=np.float64)

    # ------------------------------------------------------------------ geometry tables
    def _capsule_specs(self) -> tuple[CapsuleSpec, ...]:
        if self.geometry == "chico":
            # Segment k joins frame origins k and k+1; the last joins link7 to the flange.
            origins = np.vstack([_LINK_POS, [0.0, 0.0, FLANGE_OFFSET]])
            return tuple(
                CapsuleSpec(LINK_NAMES[k], k, (0.0, 0.0, 0.0), tuple(origins[k]), CHICO_LINK_RADIUS)
                for k in range(NUM_JOINTS + 1)
            )
        specs = [CapsuleSpec(n, f, a, b, r) for n, f, a, b, r in _ROBOT_CAPSULES]
        if self.tool_length > 0.0:
            # The gripper body spans the flange to the tool point along link 7's z axis.
            lo = FLANGE_OFFSET + min(TOOL_RADIUS, self.tool_length / 2)
            hi = FLANGE_OFFSET + max(self.tool_length - TOOL_RADIUS, self.tool_length / 2)
            specs.append(CapsuleSpec("tool", 7, (0.0, 0.0, lo), (0.0, 0.0, hi), TOOL_RADIUS))
        return tuple(specs)

    @property
    def num_capsules(self) -> int:
        return len(self.capsules)

    @property
    def tool_point(self) -> np.ndarray:
        """Tool point ``(3,)`` in link 7's frame, metres."""
        return self._tool_point.copy()

    # ------------------------------------------------------------------ kinematics
    @staticmethod
    def _as_q(q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != NUM_JOINTS:
            raise ConfigError(f"joint positions must have shape (..., {NUM_JOINTS}), got {q.shape}")
        return q

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        """World frames of base and links 1..7.

        Args:
            q: ``(..., 7)`` joint positions, radians.

        Returns:
            ``(..., 8, 4, 4)`` homogeneous transforms link frame -> world (index as LINK_NAMES).
        """
        q = self._as_q(q)
        batch = q.shape[:-1]
        flat = q.reshape(-1, NUM_JOINTS)
        n = flat.shape[0]
        # Every link transform base @ fixed_i @ Rz(q_i) (base folded into link 1) is linear in
        # (cos q, sin q): one small matrix product gives all of them.
        cos_sin = np.cos(flat[:, _COS_SIN_JOINT] - _COS_SIN_PHASE)
        local = (cos_sin @ self._local_map + self._local_const).reshape(n, NUM_JOINTS, 4, 4)
        frames = np.empty((n, NUM_JOINTS + 1, 4, 4))
        frames[:, 0] = self.base_transform
        frames[:, 1] = local[:, 0]
        for i in range(1, NUM_JOINTS):  # the chain is sequential by nature: 6 batched products
            np.matmul(frames[:, i], local[:, i], out=frames[:, i + 1])
        return frames.reshape(*batch, NUM_JOINTS + 1, 4, 4)

    def link_capsules(self, q: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """World end points of every collision capsule.

        Args:
            q: ``(..., 7)`` joint positions, radians.
            frames: optional ``forward_kinematics(q)`` already computed for the same ``q``.

        Returns:
            ``(..., K, 2, 3)`` metres; radii in :attr:`capsule_radii`, names in
            :attr:`capsule_names`.

        Without ``frames`` one compiled loop (numba) computes kinematics and end points; with
        them, one linear map of the frames (the same points to rounding, tested).
        """
        if frames is None:
            q = self._as_q(q)
            flat = np.ascontiguousarray(q.reshape(-1, NUM_JOINTS))
            out = np.empty((flat.shape[0], self.num_capsules, 2, 3))
            _capsules_kernel(flat, self.base_transform, self._fixed, self._cap_frame,
                             self._cap_points, out)
            return out.reshape(*q.shape[:-1], self.num_capsules, 2, 3)
        batch = frames.shape[:-3]
        # World end points are linear in the frames' entries: one matrix product for all.
        flat = frames.reshape(-1, (NUM_JOINTS + 1) * 16) @ self._capsule_map
        return flat.reshape(*batch, self.num_capsules, 2, 3)

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        """``(..., 4, 4)`` world pose of the tool point (link 7's axes, at the tool tip).

        With ``tool_length=0`` this is the bare flange.
        """
        frames = self.forward_kinematics(q)
        pose = frames[..., NUM_JOINTS, :, :].copy()
        pose[..., :3, 3] = frames[..., NUM_JOINTS, :3, :3] @ self._tool_point + pose[..., :3, 3]
        return pose

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """``(..., 9, 3)`` base, link1..link7 origins and flange: the chain CHICO records."""
        frames = self.forward_kinematics(q)
        flange = frames[..., NUM_JOINTS, :3, :3] @ np.array([0.0, 0.0, FLANGE_OFFSET])
        flange = flange + frames[..., NUM_JOINTS, :3, 3]
        return np.concatenate([frames[..., :3, 3], flange[..., None, :]], axis=-2)

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Geometric Jacobian of the tool point for one configuration.

        Returns:
            ``(J (6, 7), pose (4, 4))``: rows 0-2 linear velocity (m/s per rad/s), rows 3-5
            angular velocity, both in the world frame; and the tool pose at ``q``.
        """
        q = self._as_q(q)
        frames = self.forward_kinematics(q.reshape(NUM_JOINTS))
        tip = frames[NUM_JOINTS, :3, :3] @ self._tool_point + frames[NUM_JOINTS, :3, 3]
        axes = frames[1:, :3, 2]  # joint i turns about z of link i
        origins = frames[1:, :3, 3]
        jac = np.vstack([np.cross(axes, tip - origins).T, axes.T])
        pose = frames[NUM_JOINTS].copy()
        pose[:3, 3] = tip
        return jac, pose

    # ------------------------------------------------------------------ inverse kinematics
    def reach(self) -> float:
        """Largest distance from the shoulder (joint 2 axis) to the tool point, metres."""
        return float(_LINK_POS[2:, :].sum() + FLANGE_OFFSET + self.tool_length)

    def inverse_kinematics(
        self,
        position: np.ndarray,
        rotation: np.ndarray | None = None,
        q_init: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint positions that put the tool point at ``position`` (and axes at ``rotation``).

        Damped least squares with a null-space pull towards ``q_init``; every iterate is clipped
        into the joint range (less ``IKConfig.limit_margin``). If the attempt from ``q_init``
        fails, seeded random restarts follow, so the result is deterministic.

        Args:
            position: ``(3,)`` world target of the tool point, metres.
            rotation: ``(3, 3)`` world orientation of the tool frame, or None for position only
                (for a tool pointing down use ``diag(1, -1, -1)``-like matrices: z along -z).
            q_init: ``(7,)`` start configuration (default :data:`HOME_Q`).

        Returns:
            ``(7,)`` joint positions within :data:`JOINT_RANGE`.

        Raises:
            ConfigError: malformed arguments. PlannerError: target out of reach or not solved.
        """
        target_p = np.asarray(position, dtype=np.float64)
        if target_p.shape != (3,) or not np.all(np.isfinite(target_p)):
            raise ConfigError(f"IK position must be a finite (3,) vector, got {position!r}")
        target_r = None
        if rotation is not None:
            target_r = np.asarray(rotation, dtype=np.float64)
            if target_r.shape != (3, 3) or not np.all(np.isfinite(target_r)):
                raise ConfigError(f"IK rotation must be a finite (3, 3) matrix, got {rotation!r}")
            if not np.allclose(target_r @ target_r.T, np.eye(3), atol=1e-6):
                raise ConfigError("IK rotation must be orthonormal")
        q0 = HOME_Q if q_init is None else np.asarray(q_init, dtype=np.float64)
        if q0.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ConfigError(f"IK q_init must be a finite ({NUM_JOINTS},) vector, got {q_init!r}")

        shoulder = self.forward_kinematics(np.zeros(NUM_JOINTS))[2, :3, 3]
        distance = float(np.linalg.norm(target_p - shoulder))
        if distance > self.reach():
            raise PlannerError(
                f"IK target {np.round(target_p, 3).tolist()} is {distance:.3f} m from the shoulder,"
                f" beyond the arm's reach of {self.reach():.3f} m"
            )
        if target_r is not None:
            # The wrist centre (joint 6 axis) sits a fixed length behind the tool point, and its
            # distance from the shoulder is set by the elbow alone (joint 4 within its range).
            wrist = target_p - target_r[:, 2] * (_LINK_POS[6, 1] + FLANGE_OFFSET + self.tool_length)
            lo_d, hi_d = _wrist_distance_range()
            d = float(np.linalg.norm(wrist - shoulder))
            if not lo_d - 1e-9 <= d <= hi_d + 1e-9:
                raise PlannerError(
                    f"IK target {np.round(target_p, 3).tolist()} with the given rotation puts the"
                    f" wrist {d:.3f} m from the shoulder; the elbow allows {lo_d:.3f}..{hi_d:.3f} m"
                    f" ({'too close to' if d < lo_d else 'too far from'} the robot base)"
                )
        cfg = self.ik_config
        lo = JOINT_RANGE[:, 0] + cfg.limit_margin
        hi = JOINT_RANGE[:, 1] - cfg.limit_margin
        rng = np.random.default_rng(cfg.seed)
        starts = [np.clip(q0, lo, hi)] + [rng.uniform(lo, hi) for _ in range(cfg.restarts)]
        best = (np.inf, np.inf)
        for start in starts:
            q, err = self._solve(target_p, target_r, start, np.clip(q0, lo, hi), lo, hi)
            if err[0] <= cfg.position_tolerance and err[1] <= cfg.rotation_tolerance:
                return q
            best = min(best, err)
        raise PlannerError(
            f"IK found no solution for position {np.round(target_p, 3).tolist()}"
            f"{' with the given rotation' if target_r is not None else ''} within the joint"
            f" ranges after {len(starts)} attempts (best error {best[0] * 1000:.1f} mm,"
            f" {np.rad2deg(best[1]):.2f} deg)"
        )

    def _solve(self, target_p, target_r, q, q_rest, lo, hi) -> tuple[np.ndarray, tuple]:
        """One damped least-squares descent; returns ``(q, (position error, rotation error))``."""
        cfg = self.ik_config
        rows = 3 if target_r is None else 6
        lam2 = cfg.damping**2 * np.eye(rows)
        err = (np.inf, np.inf)
        for _ in range(cfg.max_iterations):
            jac, pose = self.jacobian(q)
            e_pos = target_p - pose[:3, 3]
            if target_r is None:
                e = e_pos
                err = (float(np.linalg.norm(e_pos)), 0.0)
            else:
                e_rot = Rotation.from_matrix(target_r @ pose[:3, :3].T).as_rotvec()
                e = np.concatenate([e_pos, e_rot])
                err = (float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot)))
            if err[0] <= cfg.position_tolerance and err[1] <= cfg.rotation_tolerance:
                break
            j = jac[:rows]
            pinv = j.T @ np.linalg.inv(j @ j.T + lam2)
            # Exact null-space projector: the damped one would leak the pull into the task.
            null = np.eye(NUM_JOINTS) - np.linalg.pinv(j) @ j
            dq = pinv @ e + cfg.null_space_gain * null @ (q_rest - q)
            step = np.max(np.abs(dq))
            if step > cfg.max_step:
                dq *= cfg.max_step / step
            q = np.clip(q + dq, lo, hi)
        return q, err
