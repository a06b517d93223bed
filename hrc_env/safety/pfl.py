"""Power and force limiting (PFL) after ISO/TS 15066: a speed cap from the nearest body region.

PFL lets the robot touch the operator as long as the energy of the contact stays under the body
region's permissible energy (:mod:`hrc_env.contact`). The baseline here caps the robot's speed
so that a contact with the nearest body region (the region of the closest limb; by default
each robot capsule's own closest limb, the lowest cap winning) would stay under ``fraction``
times that region's permissible energy, at the robot's effective mass at the closest link point
along the separation direction:

    v_max = sqrt(2 fraction E_lim / mu),   cap = min(1, v_max / v_1)

with ``mu`` the reduced mass of region and robot and ``v_1`` the speed of that link point along
the separation direction at speed scale 1 (the planner scales the robot's velocities with the
speed scale, so at scale ``s`` it moves at about ``s v_1``). Where the nearest limb lies on the
bench under the robot (a contact would clamp it) the quasi-static limit applies (the cap tests
the bench only; a clamp between two links is judged at the contact itself). The operator's
own speed is not part of the cap (the robot cannot choose it); the env's contact measurement
(:func:`hrc_env.contact.assess_contact`) counts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hrc_env.contact import (
    REGION_MASS,
    REGION_NAMES,
    REGION_QUASI_STATIC,
    REGION_TRANSIENT,
    REGIONS,
    ContactConfig,
    RobotDynamics,
    clamp_state,
    closest_normal,
    limb_region,
    permissible_speed,
    reduced_mass,
)
from hrc_env.errors import ConfigError, choices
from hrc_env.geometry import capsule_distances, min_capsule_distance, segment_closest_points
from hrc_env.skeleton import LIMB_RADII, NUM_JOINTS, limb_segments
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell


#: The contacts a PFL cap can be sized for (see :attr:`PFLConfig.pairs`).
PAIRS = ("each_link", "closest")


@dataclass(frozen=True)
class PFLConfig:
    """The PFL speed cap's settings (SI units)."""

    fraction: float = 1.0
    """Share of the region's permissible energy a contact may reach, in (0, 1]: the knob that
    trades safety margin for throughput (1: the standard's limit)."""
    lookahead: float = 0.5
    """Seconds of the full-speed plan whose fastest motion the cap is sized for (about the
    planner's jerk-limited stop plus a step: the time it takes to brake into a lower cap)."""
    clamped_limits: bool = True
    """Use the quasi-static limit where a contact with the nearest limb would clamp it."""
    contact: ContactConfig = field(default_factory=ContactConfig)
    """Clamping test (distance to the bench or a second link)."""
    pairs: str = "each_link"
    """Which contacts the cap is sized for: ``"each_link"`` (every robot capsule with its
    closest limb; the lowest cap wins) or ``"closest"`` (the closest limb x capsule pair only)."""

    def __post_init__(self) -> None:
        if isinstance(self.contact, dict):  # from saved env kwargs (dataclasses.asdict)
            object.__setattr__(self, "contact", ContactConfig(**self.contact))
        if not isinstance(self.contact, ContactConfig):
            raise ConfigError(f"PFLConfig.contact must be a ContactConfig, got "
                              f"{type(self.contact).__name__}")
        if not (isinstance(self.fraction, (int, float, np.floating))
                and math.isfinite(self.fraction) and 0.0 < self.fraction <= 1.0):
            raise ConfigError(f"PFLConfig.fraction must be in (0, 1], got {self.fraction!r}")
        if self.pairs not in PAIRS:
            raise ConfigError(f"unknown PFLConfig.pairs {self.pairs!r}; valid: "
                              f"{choices(PAIRS)}")
        if not (math.isfinite(self.lookahead) and self.lookahead >= 0):
            raise ConfigError(f"PFLConfig.lookahead must be a finite number >= 0 s, got "
                              f"{self.lookahead!r}")


@dataclass(frozen=True)
class PFLCap:
    """One PFL decision (SI units).

    Attributes:
        cap: speed scale cap in [0, 1].
        region: body region of the closest limb.
        clamped: whether the quasi-static limit applied.
        limit: ``fraction`` x the region's permissible energy, J.
        robot_mass: robot effective mass at the closest link point along the separation, kg.
        reduced_mass: mu, kg.
        permissible_speed: v_max, m/s. (Where the point moves slower than the region's lowest
            possible v_max, the cap is 1 without the mass: robot_mass inf, mu = m_H, v_max inf.)
        full_speed: that point's speed along the separation at speed scale 1, m/s.
        separation: surface distance of the limb and robot capsule the cap is for, m.
        link: index of that robot capsule.
    """

    cap: float
    region: str
    clamped: bool
    limit: float
    robot_mass: float
    reduced_mass: float
    permissible_speed: float
    full_speed: float
    separation: float
    link: int = -1

    @property
    def mode(self) -> str:
        return "nominal" if self.cap >= 1.0 else "stop" if self.cap <= 0.0 else "slow"


def pfl_speed_cap(q: np.ndarray, qd: np.ndarray, operator: np.ndarray, robot,
                  dynamics: RobotDynamics, config: PFLConfig = PFLConfig(),
                  workcell: Workcell = DEFAULT_WORKCELL) -> PFLCap:
    """The PFL speed cap for the robot at ``q`` near the operator (pure, SI arrays).

    Args:
        q: ``(7,)`` joint positions, rad.
        qd: ``(N, 7)`` joint velocities at speed scale 1, rad/s (e.g. the full-speed plan's next
            frames); the cap is sized for the fastest of them along the separation.
        operator: ``(15, 3)`` operator joints, m.
        robot: :class:`hrc_env.robot.Iiwa14` (capsules); ``dynamics`` its
            :class:`~hrc_env.contact.RobotDynamics`.

    With ``config.pairs == "each_link"`` every robot capsule is paired with its own closest
    limb and the lowest of their caps is returned (the capsule closest to the operator is often
    a slow one near the base while the tool closes in on a hand); ``"closest"`` takes the one
    closest limb x capsule pair.
    """
    q = np.asarray(q, dtype=np.float64)
    qd = np.atleast_2d(np.asarray(qd, dtype=np.float64))
    op = np.asarray(operator, dtype=np.float64)
    if q.shape != (7,) or qd.ndim != 2 or qd.shape[1] != 7 or not (
            np.isfinite(q).all() and np.isfinite(qd).all()):
        raise ConfigError(f"PFL needs finite q (7,) and qd (N, 7), got {q.shape}, {qd.shape}")
    if op.shape != (NUM_JOINTS, 3) or not np.isfinite(op).all():
        raise ConfigError(f"operator must be a finite ({NUM_JOINTS}, 3) array in m, got shape "
                          f"{op.shape}")
    links = robot.link_capsules(q)
    limbs = limb_segments(op)
    radii = robot.capsule_radii
    if config.pairs == "closest":
        pair = min_capsule_distance(limbs, LIMB_RADII, links, radii)
        li, ki = np.array([int(pair.index_a)]), np.array([int(pair.index_b)])
        gaps = np.array([float(pair.distance)])
    else:
        dist = capsule_distances(limbs, LIMB_RADII, links, radii)              # (L, K)
        ki = np.arange(links.shape[0])
        li = dist.argmin(axis=0)
        gaps = dist[li, ki]
    # Every pair at once: closest axis points, normals (robot -> limb), surface points and the
    # points' speeds along them at scale 1; only pairs fast enough to need a cap go further.
    a, b = limbs[li], links[ki]                                                # (P, 2, 3)
    s, t = segment_closest_points(a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    on_link = b[:, 0] + t[:, None] * (b[:, 1] - b[:, 0])
    gap = a[:, 0] + s[:, None] * (a[:, 1] - a[:, 0]) - on_link
    norm = np.linalg.norm(gap, axis=1)
    normal = gap / np.maximum(norm, 1e-12)[:, None]
    point = on_link + radii[ki, None] * normal
    bodies = dynamics.capsule_bodies[ki]
    jac = np.stack([dynamics.point_jacobian(q, bodies[i], point[i]) for i in range(len(ki))])
    velocities = np.einsum("pij,nj->pni", jac, qd)                             # (P, N, 3)
    crossed = norm <= 1e-9
    if crossed.any():  # axes cross (deep overlap): size for the fastest motion of that point
        for i in np.flatnonzero(crossed):
            fastest = velocities[i, np.argmax(np.linalg.norm(velocities[i], axis=1))]
            _, normal[i], _ = closest_normal(a[i], b[i], fallback=fastest)
            point[i] = on_link[i] + radii[ki[i]] * normal[i]
            velocities[i] = qd @ dynamics.point_jacobian(q, bodies[i], point[i]).T
    full_speed = np.maximum(np.einsum("pni,pi->pn", velocities, normal).max(axis=1), 0.0)
    regions = limb_region(li, s)
    # The lowest v_max a region can have (quasi-static limit if it may clamp, mu at most m_H):
    # a point slower than that needs no cap whatever the clamp test and the mass say.
    floor = config.fraction * (REGION_QUASI_STATIC if config.clamped_limits
                               else REGION_TRANSIENT)[regions]
    fast = full_speed > permissible_speed(floor, REGION_MASS[regions])
    caps = [_pair_cap(int(li[i]), int(ki[i]), float(gaps[i]), int(regions[i]), normal[i],
                      point[i], float(full_speed[i]), q, limbs, links, radii, dynamics, config,
                      workcell) for i in np.flatnonzero(fast)]
    if caps:
        return min(caps, key=lambda c: (c.cap, c.separation))
    i = int(np.argmin(gaps))  # no cap anywhere: report the closest pair
    reg = REGIONS[REGION_NAMES[int(regions[i])]]
    return PFLCap(cap=1.0, region=reg.name, clamped=False,
                  limit=config.fraction * reg.transient_energy, robot_mass=math.inf,
                  reduced_mass=reg.effective_mass, permissible_speed=math.inf,
                  full_speed=float(full_speed[i]), separation=float(gaps[i]), link=int(ki[i]))


def _pair_cap(li: int, ki: int, gap: float, region: int, normal, point, full_speed: float, q,
              limbs, links, link_radii, dynamics: RobotDynamics, config: PFLConfig,
              workcell: Workcell) -> PFLCap:
    """The cap for limb ``li`` and robot capsule ``ki`` (surface distance ``gap``, m) whose
    contact point moves at ``full_speed`` (m/s) along ``normal`` at speed scale 1."""
    reg = REGIONS[REGION_NAMES[region]]
    clamped = bool(config.clamped_limits and clamp_state(
        limbs[li], float(LIMB_RADII[li]), normal, links, link_radii, ki, config.contact,
        workcell, links_too=False))
    limit = config.fraction * reg.energy_limit(clamped)
    m_r, _ = dynamics.effective_mass(q, int(dynamics.capsule_bodies[ki]), point, normal)
    mu = float(reduced_mass(reg.effective_mass, m_r))
    v_max = float(permissible_speed(limit, mu))
    cap = 1.0 if full_speed <= v_max else v_max / full_speed
    return PFLCap(cap=float(cap), region=reg.name, clamped=clamped, limit=float(limit),
                  robot_mass=m_r, reduced_mass=mu, permissible_speed=v_max,
                  full_speed=full_speed, separation=gap, link=ki)
