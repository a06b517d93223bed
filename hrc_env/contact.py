"""Contact severity after ISO/TS 15066 Annex A: body regions, energy limits, transferred energy.

A contact between a limb capsule and a robot capsule is measured the way the standard's power
and force limiting (PFL) judges it: the robot and the body region are two masses meeting at the
relative speed along the contact normal, so the energy the contact transfers is

    E = 1/2 mu v^2,   mu = (1/m_H + 1/m_R)^-1

with ``m_H`` the effective mass of the body region (TS 15066 table A.3) and ``m_R`` the robot's
effective mass at the contact point along the normal, ``1 / (n^T J M^-1 J^T n)`` from MuJoCo's
translational Jacobian ``J`` and joint-space mass matrix ``M`` (:class:`RobotDynamics`). A
region may take the transient energy ``(2 F_qs)^2 / (2 k)``; a clamped one (also pressed against
the bench or a second robot link) only the quasi-static ``F_qs^2 / (2 k)``.

Limb capsules map to body regions by :data:`LIMB_REGIONS`. CHICO's skeleton ends at the wrist,
so there is no hand capsule: the forearm capsule's distal round cap (the part beyond the wrist
joint) stands for the hand, the rest of it is the lower arm (:func:`limb_region`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hrc_env.errors import ConfigError, choices
from hrc_env.geometry import capsule_distances, segment_closest_points
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, NUM_LIMBS
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

#: Where the region numbers come from.
REGION_SOURCE = ("ISO/TS 15066:2016 tables A.2 (quasi-static force, spring constant) and A.3 "
                 "(effective mass), as summarised in shared/docs/FACTS.md")


@dataclass(frozen=True)
class BodyRegion:
    """One body region's biomechanical limits (SI units).

    Attributes:
        name: region name (a key of :data:`REGIONS`).
        quasi_static_force: permissible quasi-static force F_qs, N.
        spring_constant: effective spring constant k, N/m (TS 15066 gives N/mm).
        effective_mass: effective mass m_H of the region, kg.
    """

    name: str
    quasi_static_force: float
    spring_constant: float
    effective_mass: float

    def __post_init__(self) -> None:
        for field in ("quasi_static_force", "spring_constant", "effective_mass"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)
                    and value > 0):
                raise ConfigError(f"body region {self.name!r}: {field} must be a finite number "
                                  f"> 0, got {value!r}")

    @property
    def transient_force(self) -> float:
        """Permissible transient force, N: twice the quasi-static one (TS 15066 A.3.2)."""
        return 2.0 * self.quasi_static_force

    @property
    def transient_energy(self) -> float:
        """Permissible transient contact energy ``F_t^2 / (2 k)``, J."""
        return self.transient_force ** 2 / (2.0 * self.spring_constant)

    @property
    def quasi_static_energy(self) -> float:
        """Permissible energy of a clamped (quasi-static) contact ``F_qs^2 / (2 k)``, J."""
        return self.quasi_static_force ** 2 / (2.0 * self.spring_constant)

    def energy_limit(self, clamped: bool) -> float:
        """The permissible energy, J: quasi-static when ``clamped``, else transient."""
        return self.quasi_static_energy if clamped else self.transient_energy


def _region(name: str, force: float, k_n_per_mm: float, mass: float) -> BodyRegion:
    return BodyRegion(name, force, 1000.0 * k_n_per_mm, mass)


#: The body regions the operator's capsules stand for (see :data:`REGION_SOURCE`). "torso" takes
#: the chest's values (the lowest energy of the trunk: chest 1.57 J, back/shoulders 2.5 J) and
#: "head" the face's (lower than the forehead's), as SaRA does. Transient energies: hand 0.52,
#: lower arm 1.28, upper arm 1.50, torso 1.57, head 0.11, neck 0.90, pelvis 2.59, thigh 1.94,
#: lower leg 0.56 J.
REGIONS: dict[str, BodyRegion] = {r.name: r for r in (
    _region("hand", 140.0, 75.0, 0.6),        # hand and fingers
    _region("lower_arm", 160.0, 40.0, 2.0),   # lower arm and wrist
    _region("upper_arm", 150.0, 30.0, 3.0),   # upper arm and elbow
    _region("torso", 140.0, 25.0, 40.0),      # chest
    _region("head", 65.0, 75.0, 4.4),         # face
    _region("neck", 150.0, 50.0, 1.2),
    _region("pelvis", 180.0, 25.0, 40.0),
    _region("thigh", 220.0, 50.0, 75.0),      # thigh and knee
    _region("lower_leg", 130.0, 60.0, 75.0),
)}
REGION_NAMES: tuple[str, ...] = tuple(REGIONS)

#: Limb capsule -> body region. The trunk's capsules (flanks, clavicles, torso) are the torso;
#: the forearms are the lower arm except their distal cap, the hand (see :func:`limb_region`).
LIMB_REGIONS: dict[str, str] = {
    "r_pelvis": "pelvis", "l_pelvis": "pelvis",
    "r_thigh": "thigh", "l_thigh": "thigh",
    "r_shank": "lower_leg", "l_shank": "lower_leg",
    "r_flank": "torso", "l_flank": "torso",
    "neck": "neck",
    "r_clavicle": "torso", "l_clavicle": "torso",
    "r_upper_arm": "upper_arm", "l_upper_arm": "upper_arm",
    "r_forearm": "lower_arm", "l_forearm": "lower_arm",
    "torso": "torso",
    "head": "head",
}
if set(LIMB_REGIONS) != set(LIMB_NAMES):  # pragma: no cover - guards edits of either table
    raise ImportError("LIMB_REGIONS must name every capsule of skeleton.LIMB_NAMES")
#: ``(L,)`` index into :data:`REGION_NAMES` of each limb capsule's region.
LIMB_REGION_INDEX = np.array([REGION_NAMES.index(LIMB_REGIONS[n]) for n in LIMB_NAMES])
#: ``(L,)`` whether a limb capsule's distal cap is the hand (the forearms: wrist at their end).
HAND_CAP = np.array([n.endswith("forearm") for n in LIMB_NAMES])
_HAND = REGION_NAMES.index("hand")
#: ``(R,)`` per-region effective masses (kg), transient and quasi-static energies (J).
REGION_MASS = np.array([REGIONS[n].effective_mass for n in REGION_NAMES])
REGION_TRANSIENT = np.array([REGIONS[n].transient_energy for n in REGION_NAMES])
REGION_QUASI_STATIC = np.array([REGIONS[n].quasi_static_energy for n in REGION_NAMES])

#: Below this ``n^T J M^-1 J^T n`` (1/kg) the robot is rigid along n (effective mass > 1e9 kg).
_SINGULAR = 1e-9
_TINY_NORM = 1e-9  # m: closer capsule axes than this give no usable normal


def region(name: str) -> BodyRegion:
    """The :class:`BodyRegion` called ``name``; an unknown name is a :class:`ConfigError`."""
    if name not in REGIONS:
        raise ConfigError(f"unknown body region {name!r}; valid: {choices(REGION_NAMES)}")
    return REGIONS[name]


def limb_region(limb: np.ndarray | int, along: np.ndarray | float = 0.0) -> np.ndarray:
    """Region index (into :data:`REGION_NAMES`) of a contact on limb capsule ``limb`` whose
    closest axis point is at fraction ``along`` (0 at the first joint, 1 at the second): the
    forearm's distal end (``along`` = 1, i.e. on the cap beyond the wrist) is the hand."""
    limb = np.asarray(limb, dtype=np.intp)
    if np.any((limb < 0) | (limb >= NUM_LIMBS)):
        raise ConfigError(f"limb index must be in [0, {NUM_LIMBS}), got {limb!r}")
    hand = HAND_CAP[limb] & (np.asarray(along) >= 1.0 - 1e-9)
    return np.where(hand, _HAND, LIMB_REGION_INDEX[limb])


def reduced_mass(human_mass, robot_mass) -> np.ndarray:
    """Two-body reduced mass ``(1/m_H + 1/m_R)^-1``, kg; an infinite robot mass gives ``m_H``."""
    m_h = np.asarray(human_mass, dtype=np.float64)
    m_r = np.asarray(robot_mass, dtype=np.float64)
    if np.any(~(m_h > 0)) or np.any(~(m_r > 0)):  # NaN fails both
        raise ConfigError(f"masses must be > 0 kg, got human {human_mass!r}, robot {robot_mass!r}")
    return 1.0 / (1.0 / m_h + 1.0 / m_r)


def transferred_energy(reduced: np.ndarray, closing_speed: np.ndarray) -> np.ndarray:
    """``1/2 mu v^2`` (J) for closing speeds ``v`` (m/s); separating contacts (v < 0) give 0."""
    v = np.maximum(np.asarray(closing_speed, dtype=np.float64), 0.0)
    return 0.5 * np.asarray(reduced, dtype=np.float64) * v * v


def permissible_speed(limit: np.ndarray, reduced: np.ndarray) -> np.ndarray:
    """Closing speed (m/s) at which ``1/2 mu v^2`` reaches the energy ``limit`` (J)."""
    limit = np.asarray(limit, dtype=np.float64)
    if np.any(~(limit >= 0)):
        raise ConfigError(f"energy limits must be >= 0 J, got {limit!r}")
    return np.sqrt(2.0 * limit / np.asarray(reduced, dtype=np.float64))


# ---------------------------------------------------------------------- robot dynamics
class RobotDynamics:
    """The robot's point Jacobians and effective masses, from a compiled MuJoCo model.

    Works on its own ``MjData``, so the simulation's state is never touched. The robot's joints
    must be the model's first ``nv`` dofs or a consecutive block of them (the scene builds them
    so).

    Args:
        model: the scene's ``MjModel``.
        joint_names: the robot's hinge joints, in order.
        capsule_bodies: body id of each robot capsule (in ``Iiwa14.capsule_names`` order).
    """

    def __init__(self, model, joint_names, capsule_bodies) -> None:
        import mujoco

        self.model = model
        self.data = mujoco.MjData(model)
        joints = [model.joint(n) for n in joint_names]
        self._qpos = np.array([j.qposadr[0] for j in joints])
        self._dof = np.array([j.dofadr[0] for j in joints])
        self.capsule_bodies = np.asarray(capsule_bodies, dtype=np.intp)
        moving = [b for b in range(model.nbody) if self._moves(b)]
        self.moving_mass = float(model.body_mass[moving].sum())
        """Mass (kg) of the bodies the robot's joints move: the bound of any effective mass that
        is not along a rigid direction."""
        self._jacp = np.zeros((3, model.nv))
        self._q = None

    def _moves(self, body: int) -> bool:
        dofs = set(self._dof.tolist())
        while body > 0:
            start, n = self.model.body_dofadr[body], self.model.body_dofnum[body]
            if n and set(range(start, start + n)) & dofs:
                return True
            body = self.model.body_parentid[body]
        return False

    @classmethod
    def from_scene(cls, scene) -> "RobotDynamics":
        """The dynamics of a :class:`hrc_env.scene.Scene`'s robot."""
        from hrc_env.robot import JOINT_NAMES

        bodies = scene.model.geom_bodyid[scene.robot_geom_ids]
        return cls(scene.model, JOINT_NAMES, bodies)

    def _set(self, q: np.ndarray) -> None:
        import mujoco

        q = np.asarray(q, dtype=np.float64)
        if q.shape != (len(self._qpos),) or not np.isfinite(q).all():
            raise ConfigError(f"q must be a finite ({len(self._qpos)},) vector, got {q.shape}")
        if self._q is None or not np.array_equal(q, self._q):
            self.data.qpos[self._qpos] = q
            mujoco.mj_fwdPosition(self.model, self.data)  # kinematics, CRB, factorised M
            self._q = q.copy()

    def point_jacobian(self, q: np.ndarray, body: int, point: np.ndarray) -> np.ndarray:
        """``(3, 7)`` translational Jacobian of the world ``point`` (m) fixed to ``body``."""
        import mujoco

        self._set(q)
        mujoco.mj_jac(self.model, self.data, self._jacp, None,
                        np.asarray(point, dtype=np.float64), int(body))
        return self._jacp[:, self._dof].copy()

    def inverse_mass(self, q: np.ndarray, body: int, point: np.ndarray,
                     normal: np.ndarray) -> float:
        """``n^T J M^-1 J^T n`` (1/kg) at ``point`` on ``body`` along unit ``normal``."""
        import mujoco

        jac = self.point_jacobian(q, body, point)
        row = np.zeros((1, self.model.nv))
        row[0, self._dof] = np.asarray(normal, dtype=np.float64) @ jac
        sol = np.zeros_like(row)
        mujoco.mj_solveM(self.model, self.data, sol, row)
        return float(row[0] @ sol[0])

    def effective_mass(self, q: np.ndarray, body: int, point: np.ndarray,
                       normal: np.ndarray) -> tuple[float, bool]:
        """The robot's effective mass (kg) at ``point`` on ``body`` along ``normal``, and whether
        it fell back.

        ``1 / (n^T J M^-1 J^T n)``. Where the robot cannot move the point along ``n`` (a
        singular direction, a point on the fixed base, or a failed solve giving a non-finite
        value) the mass is ``inf``: the robot acts as rigid there, so the reduced mass is the
        body region's own, the largest (most conservative) value it can take. Never 0.
        """
        try:
            inv = self.inverse_mass(q, body, point, normal)
        except (ValueError, FloatingPointError):
            inv = math.nan
        if not math.isfinite(inv) or inv <= _SINGULAR:
            return math.inf, True
        return 1.0 / inv, False


# ---------------------------------------------------------------------- clamping
@dataclass(frozen=True)
class ContactConfig:
    """How contacts are judged (SI units)."""

    clamp_distance: float = 0.02
    """A limb within this distance (m) of the bench top or of a second robot capsule, pressed
    from the opposite side, is clamped (CHICO's pose error is 2.5 cm)."""
    require_opposed: bool = True
    """Clamped only when the second surface presses against the robot's push (the normals from
    robot and from bench / second link to the limb point against each other); False: any
    second surface within ``clamp_distance`` clamps (more conservative)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.clamp_distance) and self.clamp_distance >= 0):
            raise ConfigError(f"ContactConfig.clamp_distance must be a finite number >= 0 m, "
                              f"got {self.clamp_distance!r}")


def bench_box(workcell: Workcell = DEFAULT_WORKCELL) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents (m) of the bench top slab in the world frame."""
    half = np.array([workcell.table_size[0] / 2, workcell.table_size[1] / 2,
                     workcell.table_thickness / 2])
    centre = np.array([0.0, 0.0, workcell.table_height - workcell.table_thickness / 2])
    return centre, half


_BENCH_SAMPLES = np.linspace(0.0, 1.0, 129)


def bench_contact(segments: np.ndarray, radii: np.ndarray,
                  workcell: Workcell = DEFAULT_WORKCELL) -> tuple[np.ndarray, np.ndarray]:
    """Surface distance (m) of capsules ``(..., 2, 3)`` to the bench top, and the unit normal
    from the bench to each capsule's closest point ``(..., 3)``.

    The segment is sampled at 129 points (the distance to a box is convex along a segment, so
    the sampled minimum exceeds the true one by at most length / 256).
    """
    seg = np.asarray(segments, dtype=np.float64)
    centre, half = bench_box(workcell)
    pts = seg[..., :1, :] + _BENCH_SAMPLES[:, None] * (seg[..., 1:, :] - seg[..., :1, :])
    local = pts - centre
    nearest = np.clip(local, -half, half)
    gap = local - nearest
    dist = np.linalg.norm(gap, axis=-1)                                  # (..., S)
    best = dist.argmin(axis=-1)
    d = np.take_along_axis(dist, best[..., None], axis=-1)[..., 0]
    g = np.take_along_axis(gap, best[..., None, None], axis=-2)[..., 0, :]
    inside = d < _TINY_NORM  # axis inside the slab: push out through the top
    normal = np.where(inside[..., None], [0.0, 0.0, 1.0],
                      g / np.maximum(d, _TINY_NORM)[..., None])
    return d - np.asarray(radii, dtype=np.float64), normal


def clamp_state(limb_segment: np.ndarray, limb_radius: float, robot_normal: np.ndarray,
                links: np.ndarray, link_radii: np.ndarray, touching: int,
                config: ContactConfig = ContactConfig(),
                workcell: Workcell = DEFAULT_WORKCELL, links_too: bool = True) -> str:
    """What clamps a limb the robot touches at link ``touching`` with normal ``robot_normal``
    (robot -> limb): ``"bench"``, ``"link:<index>"`` or ``""`` (not clamped).

    Args:
        limb_segment: ``(2, 3)`` the limb's axis, m.
        links: ``(K, 2, 3)`` robot capsule axes, m; ``link_radii`` ``(K,)``.
        links_too: also test the other robot capsules (else the bench only).
    """
    seg = np.asarray(limb_segment, dtype=np.float64)
    normal = np.asarray(robot_normal, dtype=np.float64)
    # Cheap bound first: a limb whose lowest point is above the bench top by more than the
    # clamp distance cannot be near the bench.
    if seg[:, 2].min() - limb_radius - workcell.table_height <= config.clamp_distance:
        dist, bench_normal = bench_contact(seg, limb_radius, workcell)
        if dist <= config.clamp_distance and (not config.require_opposed
                                              or float(normal @ bench_normal) < 0.0):
            return "bench"
    if not links_too:
        return ""
    gaps = capsule_distances(seg[None], np.array([limb_radius]), links, link_radii)[0]
    gaps[touching] = np.inf
    for k in np.flatnonzero(gaps <= config.clamp_distance):
        if not config.require_opposed:
            return f"link:{k}"
        _, other_normal, _ = closest_normal(seg, links[k])
        if float(normal @ other_normal) < 0.0:
            return f"link:{k}"
    return ""


def closest_normal(limb_segment: np.ndarray, link_segment: np.ndarray,
                   fallback: np.ndarray | None = None):
    """Closest axis points of a limb and a robot capsule and the unit normal robot -> limb.

    Returns ``(limb fraction s, normal (3,), link fraction t)``. Where the axes cross (no
    direction) the normal is ``fallback`` (normalised) or +z.
    """
    a, b = np.asarray(limb_segment, dtype=np.float64), np.asarray(link_segment, dtype=np.float64)
    d1, d2, r = a[1] - a[0], b[1] - b[0], a[0] - b[0]
    # segment_closest_points for one pair, in scalars (numpy's per-call cost dominates here).
    aa, ee = max(float(d1 @ d1), 1e-24), max(float(d2 @ d2), 1e-24)
    bb, c, f = float(d1 @ d2), float(d1 @ r), float(d2 @ r)
    s = min(max((bb * f - c * ee) / max(aa * ee - bb * bb, 1e-24), 0.0), 1.0)
    t = min(max((bb * s + f) / ee, 0.0), 1.0)
    s = min(max((bb * t - c) / aa, 0.0), 1.0)
    gap = r + s * d1 - t * d2
    norm = float(np.linalg.norm(gap))
    if norm > _TINY_NORM:
        return float(s), gap / norm, float(t)
    if fallback is not None and np.linalg.norm(fallback) > 1e-12:
        return float(s), np.asarray(fallback, dtype=np.float64) / np.linalg.norm(fallback), \
            float(t)
    return float(s), np.array([0.0, 0.0, 1.0]), float(t)


# ---------------------------------------------------------------------- one contact
@dataclass(frozen=True)
class ContactAssessment:
    """One contact measured after ISO/TS 15066 Annex A (SI units).

    Attributes:
        limb, link: indices of the touching limb (``LIMB_NAMES``) and robot capsule.
        region: body region name.
        point: ``(3,)`` contact point on the robot capsule's surface, m.
        normal: ``(3,)`` unit normal from the robot to the limb.
        closing_speed: relative speed along the normal (robot minus limb), m/s; > 0 closing.
        robot_speed: the robot point's speed along the normal, m/s.
        robot_mass: robot effective mass at the point along the normal, kg (inf: rigid).
        mass_fallback: whether ``robot_mass`` is the rigid fallback (singular direction).
        reduced_mass: mu, kg.
        energy: 1/2 mu max(v, 0)^2, J.
        clamped_by: ``"bench"``, ``"link:<k>"`` or ``""``.
        limit: the permissible energy (quasi-static when clamped), J.
    """

    limb: int
    link: int
    region: str
    point: np.ndarray
    normal: np.ndarray
    closing_speed: float
    robot_speed: float
    robot_mass: float
    mass_fallback: bool
    reduced_mass: float
    energy: float
    clamped_by: str
    limit: float

    @property
    def clamped(self) -> bool:
        return bool(self.clamped_by)

    @property
    def violation(self) -> bool:
        """Whether the energy exceeds the region's permissible one."""
        return bool(self.energy > self.limit)

    @property
    def robot_energy(self) -> float:
        """The energy the robot's own motion brings, J: ``1/2 mu max(robot_speed, 0)^2`` (the
        limb at rest), the part a controller can change."""
        return float(transferred_energy(self.reduced_mass, self.robot_speed))

    @property
    def robot_violation(self) -> bool:
        """Whether the robot's own motion alone exceeds the region's permissible energy."""
        return bool(self.robot_energy > self.limit)


def assess_contact(limb_now: np.ndarray, limb_before: np.ndarray, limb: int, links: np.ndarray,
                   link_radii: np.ndarray, link: int, q: np.ndarray, qd: np.ndarray,
                   dynamics: RobotDynamics, frame_dt: float,
                   config: ContactConfig = ContactConfig(),
                   workcell: Workcell = DEFAULT_WORKCELL) -> ContactAssessment:
    """Measure a contact of limb ``limb`` with robot capsule ``link``.

    Args:
        limb_now, limb_before: ``(2, 3)`` the limb's capsule axis now and one frame earlier
            (its point velocity is the backward difference over ``frame_dt`` s; the normal is
            the direction from the robot capsule to the limb one frame earlier), m.
        links: ``(K, 2, 3)`` robot capsule axes now, m; ``link_radii`` ``(K,)``.
        q, qd: ``(7,)`` robot joint positions (rad) and velocities (rad/s).
        dynamics: the robot's :class:`RobotDynamics` (capsule ``link`` rides on
            ``dynamics.capsule_bodies[link]``).
    """
    if not (math.isfinite(frame_dt) and frame_dt > 0):
        raise ConfigError(f"frame_dt must be > 0 s, got {frame_dt!r}")
    now = np.asarray(limb_now, dtype=np.float64)
    before = np.asarray(limb_before, dtype=np.float64)
    links = np.asarray(links, dtype=np.float64)
    qd = np.asarray(qd, dtype=np.float64)
    body = int(dynamics.capsule_bodies[link])
    # The normal and the contact's place on both capsules are those of the separation one frame
    # earlier (limb then, robot now): a 40 ms frame can carry a fast limb deep into a capsule,
    # where the overlapping axes' direction says little about how they met.
    s, normal, t = closest_normal(before, links[link])
    limb_point = lambda seg: seg[0] + s * (seg[1] - seg[0])  # noqa: E731
    v_limb = (limb_point(now) - limb_point(before)) / frame_dt
    axis_point = links[link, 0] + t * (links[link, 1] - links[link, 0])
    point = axis_point + link_radii[link] * normal
    v_robot = dynamics.point_jacobian(q, body, point) @ qd
    if np.linalg.norm(limb_point(before) - axis_point) <= _TINY_NORM:  # axes cross: worst case
        _, normal, _ = closest_normal(before, links[link], fallback=v_robot - v_limb)
        point = axis_point + link_radii[link] * normal
        v_robot = dynamics.point_jacobian(q, body, point) @ qd
    robot_speed = float(normal @ v_robot)
    closing = float(normal @ (v_robot - v_limb))
    m_r, fallback = dynamics.effective_mass(q, body, point, normal)
    reg = REGIONS[REGION_NAMES[int(limb_region(limb, s))]]
    mu = float(reduced_mass(reg.effective_mass, m_r))
    clamp = clamp_state(now, float(LIMB_RADII[limb]), normal, links, link_radii, link, config,
                        workcell)
    return ContactAssessment(
        limb=int(limb), link=int(link), region=reg.name, point=point, normal=normal,
        closing_speed=closing, robot_speed=robot_speed, robot_mass=m_r, mass_fallback=fallback,
        reduced_mass=mu, energy=float(transferred_energy(mu, closing)), clamped_by=clamp,
        limit=reg.energy_limit(bool(clamp)),
    )


# ---------------------------------------------------------------------- forecast contacts
@dataclass(frozen=True)
class PredictedContacts:
    """Per frame, the closest limb x robot capsule pair of a forecast and its contact energy.

    Attributes (``(H,)`` each unless noted): ``distance`` (m, negative: overlap), ``limb``,
    ``link``, ``region`` (index into :data:`REGION_NAMES`), ``point`` ``(H, 3)`` (on the
    robot capsule's surface, m), ``normal`` ``(H, 3)`` (robot -> limb), ``closing_speed``
    (m/s), ``robot_mass`` (kg), ``energy`` (J, were the pair to touch at this closing speed),
    ``clamped`` (the limb within ``clamp_distance`` of the bench, pressed against the robot's
    push), ``limit`` (J).
    """

    distance: np.ndarray
    limb: np.ndarray
    link: np.ndarray
    region: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    closing_speed: np.ndarray
    robot_mass: np.ndarray
    energy: np.ndarray
    clamped: np.ndarray
    limit: np.ndarray

    @property
    def under_limit(self) -> np.ndarray:
        """``(H,)`` whether each frame's predicted contact energy stays within its limit."""
        return self.energy <= self.limit


def predicted_contact_energy(limbs: np.ndarray, limb_velocities: np.ndarray, links: np.ndarray,
                             link_velocities: np.ndarray, link_radii: np.ndarray,
                             robot_mass=math.inf, limb_radii: np.ndarray = LIMB_RADII,
                             config: ContactConfig = ContactConfig(),
                             workcell: Workcell = DEFAULT_WORKCELL,
                             dynamics: RobotDynamics | None = None,
                             plan_q: np.ndarray | None = None) -> PredictedContacts:
    """Energy of the closest forecast contact per frame, and its region's limit (vectorised).

    Args:
        limbs: ``(H, L, 2, 3)`` forecast limb capsule axes, m; ``limb_velocities`` the same
            shape, m/s (e.g. finite differences of the forecast).
        links: ``(H, K, 2, 3)`` planned robot capsule axes, m; ``link_velocities`` the same
            shape, m/s: velocities of the capsule end points (a link point's velocity is
            interpolated between them, exact for a rigid link).
        link_radii: ``(K,)`` robot capsule radii, m.
        robot_mass: the robot's effective mass, kg: a scalar, ``(H,)`` or ``(H, K)`` (e.g.
            TS 15066's half the moving mass, or :class:`RobotDynamics` per frame); the default
            ``inf`` is the conservative bound (mu = the region's mass).
        dynamics, plan_q: with both, the exact effective mass of each frame's closest link
            point along its normal at the planned joints ``plan_q`` ``(H, 7)`` (one MuJoCo
            solve per frame, ~0.1 ms), instead of ``robot_mass``.

    For a forecast ``F`` ``(H, 15, 3)`` after the observed frame ``P`` and a plan ``Q``
    ``(H, 7)`` after the joints ``q``, ``dt`` s apart: ``limbs = limb_segments(F)``,
    ``limb_velocities = np.diff(limb_segments(np.concatenate((P[None], F))), axis=0) / dt``,
    ``links = robot.link_capsules(Q)`` and ``link_velocities`` likewise from ``q`` and ``Q``.

    The normal is the closest axis points' direction (robot -> limb); where the axes cross, the
    relative velocity's (the worst case). Clamping is checked against the bench only.
    """
    limbs = np.asarray(limbs, dtype=np.float64)
    links = np.asarray(links, dtype=np.float64)
    vl = np.asarray(limb_velocities, dtype=np.float64)
    vr = np.asarray(link_velocities, dtype=np.float64)
    if limbs.ndim != 4 or links.ndim != 4 or limbs.shape[0] != links.shape[0] \
            or vl.shape != limbs.shape or vr.shape != links.shape:
        raise ConfigError(f"expected limbs and their velocities (H, L, 2, 3) and links and "
                          f"theirs (H, K, 2, 3), got {limbs.shape}, {vl.shape}, {links.shape}, "
                          f"{vr.shape}")
    h = np.arange(limbs.shape[0])
    dist = capsule_distances(limbs, limb_radii, links, link_radii)     # (H, L, K)
    flat = dist.reshape(len(h), -1).argmin(axis=1)
    li, ki = np.unravel_index(flat, dist.shape[1:])
    a, b = limbs[h, li], links[h, ki]                                  # (H, 2, 3)
    s, t = segment_closest_points(a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    lerp = lambda x, u: x[:, 0] + u[:, None] * (x[:, 1] - x[:, 0])  # noqa: E731
    gap = lerp(a, s) - lerp(b, t)
    v_rel = lerp(vr[h, ki], t) - lerp(vl[h, li], s)
    norm = np.linalg.norm(gap, axis=1)
    rel_norm = np.linalg.norm(v_rel, axis=1)
    normal = np.where((norm > _TINY_NORM)[:, None], gap / np.maximum(norm, _TINY_NORM)[:, None],
                      v_rel / np.maximum(rel_norm, 1e-12)[:, None])
    closing = np.einsum("hi,hi->h", normal, v_rel)
    point = lerp(b, t) + np.asarray(link_radii, dtype=np.float64)[ki, None] * normal
    if dynamics is not None and plan_q is not None:
        plan_q = np.asarray(plan_q, dtype=np.float64)
        if plan_q.shape != (len(h), 7):
            raise ConfigError(f"plan_q must be ({len(h)}, 7) joint positions, got "
                              f"{plan_q.shape}")
        mass = np.array([dynamics.effective_mass(plan_q[i], dynamics.capsule_bodies[ki[i]],
                                                 point[i], normal[i])[0] for i in h])
    else:
        mass = np.asarray(robot_mass, dtype=np.float64)
        if mass.ndim == 2:
            mass = mass[h, ki]
        mass = np.broadcast_to(mass, h.shape)
    reg = limb_region(li, s)
    mu = reduced_mass(REGION_MASS[reg], mass)
    bench_gap, bench_normal = bench_contact(a, limb_radii[li], workcell)
    clamped = bench_gap <= config.clamp_distance
    if config.require_opposed:
        clamped &= np.einsum("hi,hi->h", normal, bench_normal) < 0.0
    limit = np.where(clamped, REGION_QUASI_STATIC[reg], REGION_TRANSIENT[reg])
    return PredictedContacts(distance=dist.reshape(len(h), -1)[h, flat], limb=li, link=ki,
                             region=reg, point=point, normal=normal, closing_speed=closing,
                             robot_mass=mass,
                             energy=transferred_energy(mu, closing), clamped=clamped,
                             limit=limit)
