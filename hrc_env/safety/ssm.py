"""Speed and separation monitoring (SSM) after ISO/TS 15066: the classic, forecast-free baseline.

The robot must be able to stop before the operator reaches it. ISO/TS 15066 (clause 5.5.4) asks
that the measured human-robot separation never falls below the protective separation distance

    S_p = S_h + S_r + S_s + C + Z_d + Z_r

with ``S_h = v_h (T_r + T_s)`` the operator's travel while the robot reacts and stops,
``S_r = v_r T_r`` the robot's travel during its reaction time, ``S_s`` its stopping distance,
``C`` the intrusion distance and ``Z_d``, ``Z_r`` the position uncertainties of operator and
robot. The operator's speed follows ISO 13855: 2.0 m/s, or 1.6 m/s where that already gives a
distance beyond 0.5 m (never less than 0.5 m then).

By default (``speed_selection=True``) the robot runs at the largest speed the standard allows:
``S_r`` and ``S_s`` (and ``S_h`` through the stopping time) grow with the robot's speed, so
:meth:`SSMMonitor.select_speed` inverts ``S_p`` in the speed scale and picks the largest scale
whose ``S_p`` fits the measured separation (0, a stop, below the speed-independent part). The
env executes it through the planner, which brakes into it jerk-limited. With
``speed_selection=False`` the monitor is the earlier stop-or-go one: stop below ``S_p``, slow
within a further ``slow_margin``, else full speed.

Lowering ``human_speed_near`` / ``human_speed_far`` below ISO 13855's 2.0 / 1.6 m/s is a
departure from the standard (an assumption about this operator, not a certified value);
:attr:`SSMConfig.iso_human_speeds` says whether a config keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hrc_env.errors import ConfigError, choices
from hrc_env.geometry import min_capsule_distance
from hrc_env.planner import STOP_LIMITS
from hrc_env.skeleton import LIMB_RADII, NUM_JOINTS, limb_segments

#: SSM decisions, least to most restrictive.
SSM_MODES = ("nominal", "slow", "stop")

_FD_STEP = 1e-6  # s: forward-difference step for link point velocities (exact to ~1e-6 m/s)


@dataclass(frozen=True)
class SSMConfig:
    """Parameters of the protective separation distance (SI units)."""

    human_speed_near: float = 2.0
    """Operator approach speed when S_p comes out within ``near_distance``, m/s (ISO 13855)."""
    human_speed_far: float = 1.6
    """Operator approach speed when S_p with ``human_speed_near`` exceeds ``near_distance``,
    m/s (ISO 13855: walking speed)."""
    near_distance: float = 0.5
    """Distance at which ISO 13855 switches between the two speeds, m."""
    reaction_time: float = 0.1
    """T_r, s: time from the operator's move to the robot starting to brake. Estimate: one
    40 ms camera frame, one 40 ms control step, 20 ms of pose estimation."""
    intrusion_distance: float = 0.0
    """C, m: reach past the sensing. Zero because every limb is tracked as its own capsule
    (ISO 13855's body-part allowances assume a sensor that only sees the body's outline)."""
    human_uncertainty: float = 0.025
    """Z_d, m: operator pose error; CHICO's Voxelpose MPJPE is 24.99 mm."""
    robot_uncertainty: float = 0.0001
    """Z_r, m: robot position error; the iiwa 14's declared repeatability is +-0.1 mm."""
    slow_margin: float = 0.2
    """Extra distance beyond S_p in which the robot slows instead of running at full speed, m."""
    stop_limits: str = "nominal"
    """Planner limits the stopping time is computed with; one of :data:`STOP_LIMITS`."""
    speed_selection: bool = True
    """Run at the largest speed scale whose S_p fits the separation (ISO/TS 15066 speed
    selection, :meth:`SSMMonitor.select_speed`); False: the stop / slow / nominal monitor."""
    clearance: float = 0.0
    """Speed selection only: distance (m) kept beyond S_p at the selected speed (0: the
    standard's S_p exactly)."""

    def __post_init__(self) -> None:
        for name in ("human_speed_near", "human_speed_far", "near_distance", "reaction_time",
                     "intrusion_distance", "human_uncertainty", "robot_uncertainty",
                     "slow_margin", "clearance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value)
                    and value >= 0):
                raise ConfigError(f"SSMConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.stop_limits not in STOP_LIMITS:
            raise ConfigError(f"unknown SSMConfig.stop_limits {self.stop_limits!r}; valid: "
                              f"{choices(STOP_LIMITS)}")

    @property
    def iso_human_speeds(self) -> bool:
        """Whether the operator speeds are at least ISO 13855's (lower ones depart from it)."""
        return self.human_speed_near >= 2.0 and self.human_speed_far >= 1.6

    @classmethod
    def with_human_speed(cls, speed: float, **kwargs) -> "SSMConfig":
        """A config assuming the operator approaches at ``speed`` m/s: ``human_speed_near =
        speed`` and ``human_speed_far = min(speed, 1.6)``, so 2.0 gives ISO 13855's speeds and
        lower values depart from the standard."""
        if not (isinstance(speed, (int, float, np.floating)) and np.isfinite(speed)
                and speed >= 0):
            raise ConfigError(f"SSM human speed must be a finite number >= 0 m/s, got {speed!r}")
        return cls(human_speed_near=float(speed), human_speed_far=min(float(speed), 1.6),
                   **kwargs)


@dataclass(frozen=True)
class SeparationTerms:
    """The terms of ``S_p`` for one instant, m (``human_speed`` in m/s)."""

    human: float
    robot_reaction: float
    robot_stopping: float
    intrusion: float
    human_uncertainty: float
    robot_uncertainty: float
    human_speed: float

    @property
    def total(self) -> float:
        """The protective separation distance S_p, m."""
        return (self.human + self.robot_reaction + self.robot_stopping + self.intrusion
                + self.human_uncertainty + self.robot_uncertainty)


@dataclass(frozen=True)
class SSMVerdict:
    """One SSM decision.

    Attributes:
        mode: ``"nominal"``, ``"slow"`` or ``"stop"``.
        separation: measured operator-robot surface separation, m.
        protective_distance: S_p, m.
        slow_distance: S_p + slow margin, m.
        robot_speed: robot speed towards the operator, m/s.
        stop_time: time the robot needs to stop, s.
        terms: the terms of S_p.
    """

    mode: str
    separation: float
    protective_distance: float
    slow_distance: float
    robot_speed: float
    stop_time: float
    terms: SeparationTerms

    @property
    def reason(self) -> str:
        return (f"ssm: separation {self.separation:.3f} m, S_p {self.protective_distance:.3f} m "
                f"(robot {self.robot_speed:.2f} m/s, stop {self.stop_time:.2f} s)")


def stopping_time(qd: np.ndarray, max_deceleration: np.ndarray, max_jerk: np.ndarray) -> float:
    """Time a jerk-limited stop from joint speeds ``qd`` (zero acceleration) takes, s.

    Per joint with speed ``v``, deceleration limit ``A`` and jerk limit ``J``, the time-optimal
    stop is ``v / A + A / J`` when it reaches ``A`` (``v >= A^2 / J``), else ``2 sqrt(v / J)``;
    the joints are synchronised to the slowest (ruckig's time synchronisation).
    """
    return float(stopping_times(np.asarray(qd, dtype=np.float64).reshape(-1),
                                max_deceleration, max_jerk))


def stopping_times(qd: np.ndarray, max_deceleration: np.ndarray,
                   max_jerk: np.ndarray) -> np.ndarray:
    """:func:`stopping_time` for a batch of joint speeds ``(..., 7)``: ``(...)`` s."""
    v = np.abs(np.asarray(qd, dtype=np.float64))
    acc = np.asarray(max_deceleration, dtype=np.float64)
    jerk = np.asarray(max_jerk, dtype=np.float64)
    reaches = v >= acc * acc / jerk
    t = np.where(reaches, v / acc + acc / jerk, 2.0 * np.sqrt(v / jerk))
    return t.max(axis=-1, initial=0.0)


def approach_speed(points: np.ndarray, velocities: np.ndarray, operator: np.ndarray) -> float:
    """Largest speed of a robot point towards the operator, m/s (0 when all move away).

    Args:
        points: ``(N, 3)`` robot points (capsule end points), m.
        velocities: ``(N, 3)`` their velocities, m/s.
        operator: ``(15, 3)`` joint positions, m; each point's direction is towards the closest
            point of the closest limb axis.
    """
    unit = towards_operator(points, operator)
    return float(max(0.0, np.einsum("ni,ni->n", velocities, unit).max(initial=0.0)))


def towards_operator(points: np.ndarray, operator: np.ndarray) -> np.ndarray:
    """``(N, 3)`` unit directions from robot ``points`` ``(N, 3)`` to the closest point of the
    closest limb axis of ``operator`` ``(15, 3)`` (m)."""
    seg = limb_segments(operator)                                 # (L, 2, 3)
    a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    rel = points[:, None, :] - a[None]                            # (N, L, 3)
    dd = np.maximum(np.einsum("li,li->l", d, d), 1e-24)
    s = np.clip(np.einsum("nli,li->nl", rel, d) / dd, 0.0, 1.0)
    closest = a[None] + s[..., None] * d[None]                    # (N, L, 3)
    gap = closest - points[:, None, :]
    dist = np.linalg.norm(gap, axis=-1)
    nearest = dist.argmin(axis=1)
    rows = np.arange(len(points))
    return gap[rows, nearest] / np.maximum(dist[rows, nearest], 1e-12)[:, None]


@dataclass(frozen=True)
class SpeedSelection:
    """One SSM speed selection.

    Attributes:
        scale: the largest speed scale in [0, 1] whose S_p fits the separation (0: stop).
        separation: measured operator-robot surface separation, m.
        protective_distance: S_p at ``scale``, m.
        standstill_distance: S_p of a robot at rest (the speed-independent part), m.
        approach_speed: robot speed towards the operator at speed scale 1, m/s.
        stop_time: the stopping time at ``scale``, s.
    """

    scale: float
    separation: float
    protective_distance: float
    standstill_distance: float
    approach_speed: float
    stop_time: float

    @property
    def mode(self) -> str:
        """``"nominal"`` at full speed, ``"stop"`` at 0, else ``"slow"``."""
        return "nominal" if self.scale >= 1.0 else "stop" if self.scale <= 0.0 else "slow"


#: Speed scales the selection chooses among: the planner's 0.01 speed quantum.
SPEED_SCALES = np.round(np.linspace(0.0, 1.0, 101), 2)


class SSMMonitor:
    """Decides stop / slow / nominal from the measured separation and the robot's motion.

    Args:
        config: the S_p parameters.
        robot: ``hrc_env.robot.Iiwa14`` (or an object with ``link_capsules``, ``capsule_radii``)
            for :meth:`assess`; default: the iiwa in the default workcell.
        planner_config: ``hrc_env.planner.PlannerConfig`` whose limits bound the stop.
    """

    def __init__(self, config: SSMConfig | None = None, robot=None, planner_config=None) -> None:
        self.config = config or SSMConfig()
        if robot is None:
            from hrc_env.robot import Iiwa14

            robot = Iiwa14()
        if planner_config is None:
            from hrc_env.planner import PlannerConfig

            planner_config = PlannerConfig()
        self.robot = robot
        acc, jerk = replace(planner_config, stop_limits=self.config.stop_limits).command_stop_limits
        self.stop_deceleration = np.asarray(acc, dtype=np.float64)
        self.stop_jerk = np.asarray(jerk, dtype=np.float64)

    def terms(self, robot_speed: float, stop_time: float,
              stop_distance: float | None = None) -> SeparationTerms:
        """The terms of S_p for a robot moving towards the operator at ``robot_speed`` (m/s)
        that needs ``stop_time`` (s) and ``stop_distance`` (m; default ``v_r T_s / 2``, exact
        for a deceleration profile symmetric in time, as a jerk-limited stop's is)."""
        for name, value in (("robot_speed", robot_speed), ("stop_time", stop_time)):
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"SSM {name} must be a finite number >= 0, got {value!r}")
        cfg = self.config
        s_s = 0.5 * robot_speed * stop_time if stop_distance is None else float(stop_distance)
        fixed = (robot_speed * cfg.reaction_time + s_s + cfg.intrusion_distance
                 + cfg.human_uncertainty + cfg.robot_uncertainty)
        human_time = cfg.reaction_time + stop_time
        v_h = cfg.human_speed_near
        if v_h * human_time + fixed > cfg.near_distance:
            # ISO 13855: beyond 0.5 m the slower walking speed applies, but not below 0.5 m.
            v_h = cfg.human_speed_far
            human_time = max(human_time, (cfg.near_distance - fixed) / v_h)
        return SeparationTerms(
            human=v_h * human_time,
            robot_reaction=robot_speed * cfg.reaction_time,
            robot_stopping=s_s,
            intrusion=cfg.intrusion_distance,
            human_uncertainty=cfg.human_uncertainty,
            robot_uncertainty=cfg.robot_uncertainty,
            human_speed=v_h,
        )

    def protective_distances(self, robot_speed: np.ndarray, stop_time: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`terms` ``.total`` (stopping distance ``v_r T_s / 2``), m."""
        cfg = self.config
        v_r = np.asarray(robot_speed, dtype=np.float64)
        t_s = np.asarray(stop_time, dtype=np.float64)
        fixed = (v_r * cfg.reaction_time + 0.5 * v_r * t_s + cfg.intrusion_distance
                 + cfg.human_uncertainty + cfg.robot_uncertainty)
        human_time = cfg.reaction_time + t_s
        near = cfg.human_speed_near * human_time + fixed
        # ISO 13855: beyond 0.5 m the slower walking speed applies, but not below 0.5 m.
        far = np.maximum(cfg.human_speed_far * human_time + fixed, cfg.near_distance)
        return np.where(near > cfg.near_distance, far, near)

    def max_speed_scale(self, separation: float, approach_speed: float,
                        qd: np.ndarray) -> SpeedSelection:
        """The largest speed scale whose S_p fits ``separation`` (pure; arrays in SI units).

        Args:
            separation: measured operator-robot surface separation, m.
            approach_speed: the robot's speed towards the operator at speed scale 1, m/s.
            qd: ``(N, 7)`` joint velocities at speed scale 1 (rad/s); the stopping time at
                scale ``s`` is the longest over ``s qd``.

        At scale ``s`` the robot moves at ``s`` times its scale-1 velocities (the planner
        scales its velocity limits), so ``S_r``, ``S_s`` and ``S_h`` are evaluated at
        ``s v_r`` and ``T_s(s qd)`` on the candidate scales :data:`SPEED_SCALES`; ``S_p`` is
        non-decreasing in ``s``. Below the speed-independent part (``S_p`` at rest plus
        ``clearance``) the scale is 0.
        """
        if not np.isfinite(separation):
            raise ConfigError(f"SSM separation must be finite, got {separation!r}")
        if not (np.isfinite(approach_speed) and approach_speed >= 0):
            raise ConfigError(f"SSM approach_speed must be a finite number >= 0, got "
                              f"{approach_speed!r}")
        qd = np.atleast_2d(np.asarray(qd, dtype=np.float64))
        if qd.ndim != 2 or qd.shape[1] != 7 or not np.isfinite(qd).all():
            raise ConfigError(f"SSM qd must be finite (N, 7) joint velocities, got {qd.shape}")
        scales = SPEED_SCALES
        # A joint's stopping time grows with its speed, so the longest stop over the rows of
        # ``s qd`` is the stop from each joint's largest speed.
        peak = np.abs(qd).max(axis=0)
        t_s = stopping_times(scales[:, None] * peak, self.stop_deceleration, self.stop_jerk)
        s_p = self.protective_distances(scales * approach_speed, t_s)
        fits = np.flatnonzero(s_p + self.config.clearance <= separation)
        k = int(fits[-1]) if fits.size else 0
        return SpeedSelection(scale=float(scales[k]) if fits.size else 0.0,
                              separation=float(separation), protective_distance=float(s_p[k]),
                              standstill_distance=float(s_p[0]),
                              approach_speed=float(approach_speed), stop_time=float(t_s[k]))

    def select_speed(self, operator: np.ndarray, q: np.ndarray, qd: np.ndarray) -> SpeedSelection:
        """Speed selection from the operator's joints ``(15, 3)`` m, the robot's joints ``q``
        ``(7,)`` rad and its joint velocities at speed scale 1, ``qd`` ``(N, 7)`` rad/s (e.g.
        the full-speed plan's next frames): separation by exact capsule distances, approach
        speed of every capsule end point along each ``qd`` by forward kinematics."""
        op = np.asarray(operator, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        qd = np.atleast_2d(np.asarray(qd, dtype=np.float64))
        if op.shape != (NUM_JOINTS, 3) or not np.isfinite(op).all():
            raise ConfigError(f"operator must be a finite ({NUM_JOINTS}, 3) array in m, got "
                              f"shape {op.shape}")
        if q.shape != (7,) or qd.ndim != 2 or qd.shape[1] != 7 or not (
                np.isfinite(q).all() and np.isfinite(qd).all()):
            raise ConfigError(f"q must be finite (7,) and qd finite (N, 7), got {q.shape}, "
                              f"{qd.shape}")
        caps = self.robot.link_capsules(np.concatenate((q[None], q + _FD_STEP * qd)))
        separation = min_capsule_distance(limb_segments(op), LIMB_RADII, caps[0],
                                          self.robot.capsule_radii).distance
        unit = towards_operator(caps[0].reshape(-1, 3), op)              # (P, 3)
        velocities = (caps[1:] - caps[0]).reshape(len(qd), -1, 3) / _FD_STEP
        v_r = float(max(0.0, np.einsum("npi,pi->np", velocities, unit).max(initial=0.0)))
        return self.max_speed_scale(float(separation), v_r, qd)

    def check(self, separation: float, robot_speed: float, stop_time: float,
              stop_distance: float | None = None) -> SSMVerdict:
        """Decide from a measured ``separation`` (m) and the robot's motion (see :meth:`terms`)."""
        if not np.isfinite(separation):
            raise ConfigError(f"SSM separation must be finite, got {separation!r}")
        terms = self.terms(robot_speed, stop_time, stop_distance)
        s_p = terms.total
        slow = s_p + self.config.slow_margin
        mode = "stop" if separation < s_p else "slow" if separation < slow else "nominal"
        return SSMVerdict(mode=mode, separation=float(separation), protective_distance=s_p,
                          slow_distance=slow, robot_speed=float(robot_speed),
                          stop_time=float(stop_time), terms=terms)

    def assess(self, operator: np.ndarray, q: np.ndarray, qd: np.ndarray) -> SSMVerdict:
        """Full check from the operator's joints ``(15, 3)`` m and the robot state ``q``, ``qd``
        ``(7,)`` (rad, rad/s): separation by exact capsule distances, link point velocities by
        forward kinematics, stopping time by :func:`stopping_time` with the planner's limits."""
        op = np.asarray(operator, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        if op.shape != (NUM_JOINTS, 3) or not np.isfinite(op).all():
            raise ConfigError(f"operator must be a finite ({NUM_JOINTS}, 3) array in m, got "
                              f"shape {op.shape}")
        if q.shape != (7,) or qd.shape != (7,) or not (np.isfinite(q).all()
                                                       and np.isfinite(qd).all()):
            raise ConfigError(f"q and qd must be finite (7,) arrays, got {q.shape}, {qd.shape}")
        caps = self.robot.link_capsules(np.stack((q, q + _FD_STEP * qd)))  # (2, K, 2, 3)
        separation = min_capsule_distance(limb_segments(op), LIMB_RADII, caps[0],
                                          self.robot.capsule_radii).distance
        points = caps[0].reshape(-1, 3)
        velocities = (caps[1] - caps[0]).reshape(-1, 3) / _FD_STEP
        v_r = approach_speed(points, velocities, op)
        t_s = stopping_time(qd, self.stop_deceleration, self.stop_jerk)
        return self.check(float(separation), v_r, t_s)
