"""Jerk-limited joint trajectories for the iiwa: goals, online slowdown, stops and a preview.

The planner is the robot's reference generator. It executes a queue of joint-space goals, each
reached at rest and held for a dwell time, as a chain of state-to-state ruckig trajectories
(community edition: no intermediate waypoints, which call a cloud service, and no speed scaling,
which is Pro only). Online commands change the plan from the current state:

- a speed scale ``s`` in [0, 1] lowers the velocity limits to ``s`` times the nominal ones;
  ruckig brakes jerk-limited into a lowered limit when the robot is faster;
- ``s == 0`` pauses the program: a jerk-limited stop (``ControlInterface.Velocity`` to zero
  velocity), then standstill until ``s > 0`` again;
- :meth:`Planner.protective_stop` halts as fast as the stop limits allow and ignores speed
  commands until a hold time has passed after standstill (the iiwa after a contact; CHICO: 1 s).

Trajectories are computed once per command change (``Ruckig.calculate``, microseconds) and
sampled with ruckig's formulas (``Trajectory.at_time``, or a compiled copy of it that gives the
same numbers), so :meth:`Planner.advance` (the substeps the position servos track) and
:meth:`Planner.preview` (the plan at future times, for the collision detector) walk the same
timeline: the preview is exactly what is executed while the command does not change.

Every ruckig call is checked. A failure (``RuckigError``, or a result other than ``Working``)
falls back to a stop with the protective limits, or, if even that fails, to holding the current
position at zero velocity; it is recorded in :attr:`Planner.status`, and the planner stays stopped
until the next command change. No exception leaves :meth:`advance` or :meth:`preview`.

A planner pickles and deep-copies (with an env mid-episode): ruckig's objects do not, so each
trajectory keeps the inputs it was computed from and is recomputed on unpickling (ruckig is
deterministic: the copy follows exactly the same timeline).
"""

from __future__ import annotations

import enum
import functools
import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np
import ruckig

from hrc_env.errors import ConfigError, PlannerError
from hrc_env.robot import JOINT_RANGE, MAX_VELOCITY

N_JOINTS = 7
_ZERO = (0.0,) * N_JOINTS  # velocity and acceleration at rest

# Acceleration and jerk limits are not in KUKA's data sheet; these are estimates expressed as the
# time the limit needs to reach the next quantity (smooth cobot motion; a category-1 stop of a few
# tenths of a second from full speed).
NOMINAL_ACCELERATION_TIME = 0.5
"""s from rest to data-sheet speed at the nominal acceleration."""
NOMINAL_JERK_TIME = 0.1
"""s from zero to the nominal acceleration at the nominal jerk."""
STOP_ACCELERATION_TIME = 0.2
"""s from data-sheet speed to rest at the protective-stop deceleration."""
STOP_JERK_TIME = 0.05
"""s from zero to the protective-stop deceleration at the stop jerk."""

_DATASHEET = tuple(float(v) for v in MAX_VELOCITY)
_NOMINAL_ACC = tuple(v / NOMINAL_ACCELERATION_TIME for v in _DATASHEET)
_STOP_ACC = tuple(v / STOP_ACCELERATION_TIME for v in _DATASHEET)

# ruckig's Python enum lacks some C++ codes; calculate() then raises ValueError with the number.
_RESULT_NAMES = {-101: "ErrorTrajectoryDuration", -110: "ErrorZeroLimits"}


def _vector(name: str, value, positive: bool = True) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (N_JOINTS,):
        raise ConfigError(f"{name} must have shape ({N_JOINTS},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    if positive and np.any(arr <= 0.0):
        raise ConfigError(f"{name} must be > 0 for every joint, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


#: Limits a commanded stop can use (``PlannerConfig.stop_limits``).
STOP_LIMITS = ("nominal", "protective")


@dataclass(frozen=True)
class PlannerConfig:
    """Limits and timing of the planner. SI units: s, rad, rad/s, rad/s^2, rad/s^3."""

    control_period: float = 0.002
    """Seconds between reference samples: the physics substep (500 Hz)."""
    velocity_fraction: float = 0.25
    """Nominal speed at scale 1 as a fraction of the data-sheet joint speeds. CHICO capped the
    cobot's Cartesian link speed at 200 mm/s for the operator's safety; a quarter of the data-sheet
    speeds gives a peak tool-tip (and link) speed of 0.25 m/s on the default pick-and-place, the
    "reduced speed" of ISO 10218-1, and a 10.5 s cycle (``scripts/bench_planner.py``)."""
    max_velocity: tuple[float, ...] = _DATASHEET
    """Data-sheet joint speeds (KUKA LBR iiwa 14 R820: 85, 85, 100, 75, 130, 135, 135 deg/s)."""
    max_acceleration: tuple[float, ...] = _NOMINAL_ACC
    """Nominal joint acceleration (estimate: data-sheet speed in NOMINAL_ACCELERATION_TIME)."""
    max_jerk: tuple[float, ...] = tuple(a / NOMINAL_JERK_TIME for a in _NOMINAL_ACC)
    """Nominal joint jerk (estimate: nominal acceleration in NOMINAL_JERK_TIME)."""
    stop_acceleration: tuple[float, ...] = _STOP_ACC
    """Protective-stop deceleration (estimate: data-sheet speed to rest in STOP_ACCELERATION_TIME);
    also used by the fallback stop after a ruckig error. At least the nominal acceleration."""
    stop_jerk: tuple[float, ...] = tuple(a / STOP_JERK_TIME for a in _STOP_ACC)
    """Protective-stop jerk (estimate: stop deceleration in STOP_JERK_TIME); >= the nominal."""
    protective_hold: float = 1.0
    """Seconds a protective stop holds after standstill (CHICO: the robot stops for 1 s)."""
    stop_limits: str | None = None
    """Limits of a commanded stop (speed 0: the agent's stop request, a safety layer's stop and
    the verified shield's fallback brake, which it checks with the same planner). None (the
    default): the env chooses, ``"protective"`` under the verified forecast shield and
    ``"nominal"`` otherwise (a planner on its own: nominal; ``EnvConfig``). Else
    ``"nominal"`` (``max_acceleration``, ``max_jerk``) or ``"protective"`` (``stop_acceleration``,
    ``stop_jerk``: the robot's fastest controlled stop, as in the protective stop, but with
    the joints synchronised so the arm stays on its path). A protective stop always uses the
    stop limits. ``SSMConfig.stop_limits`` names the same two choices for the stopping time in
    S_p; under ``safety="ssm"`` set both alike."""
    min_speed_scale: float = 0.01
    """Speed scales below this are a stop: ruckig cannot plan with near-zero velocity limits (its
    trajectories are limited to a few thousand seconds)."""
    speed_quantum: float = 0.01
    """Speed scales are rounded down to multiples of this, so that a continuous speed command
    replans only when it changes by a step (0 disables rounding)."""
    joint_range: tuple[tuple[float, float], ...] = tuple(
        (float(lo), float(hi)) for lo, hi in np.asarray(JOINT_RANGE)
    )
    """Joint position limits (rad); goals outside are rejected (ruckig community has none)."""

    @property
    def command_stop_limits(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(acceleration, jerk) limits of a commanded stop (see ``stop_limits``)."""
        if self.stop_limits == "protective":
            return self.stop_acceleration, self.stop_jerk
        return self.max_acceleration, self.max_jerk

    def __post_init__(self) -> None:
        for name in ("control_period", "velocity_fraction", "protective_hold",
                     "min_speed_scale", "speed_quantum"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(
                    f"PlannerConfig.{name} must be a finite number >= 0, got {value!r}"
                )
        if self.control_period <= 0:
            raise ConfigError(
                f"PlannerConfig.control_period must be > 0, got {self.control_period}"
            )
        if not 0 < self.velocity_fraction <= 1:
            raise ConfigError(
                f"PlannerConfig.velocity_fraction must be in (0, 1], got {self.velocity_fraction}"
            )
        if not 0 < self.min_speed_scale <= 1 or self.speed_quantum > 1:
            raise ConfigError(
                "PlannerConfig.min_speed_scale must be in (0, 1] and speed_quantum in [0, 1], got "
                f"{self.min_speed_scale} and {self.speed_quantum}"
            )
        for name in ("max_velocity", "max_acceleration", "max_jerk", "stop_acceleration",
                     "stop_jerk"):
            object.__setattr__(self, name, _vector(f"PlannerConfig.{name}", getattr(self, name)))
        for stop, nominal in (("stop_acceleration", "max_acceleration"), ("stop_jerk", "max_jerk")):
            if any(s < n for s, n in zip(getattr(self, stop), getattr(self, nominal))):
                raise ConfigError(f"PlannerConfig.{stop} must be >= {nominal} for every joint")
        if self.stop_limits is not None and self.stop_limits not in STOP_LIMITS:
            raise ConfigError(f"PlannerConfig.stop_limits must be one of "
                              f"{', '.join(map(repr, STOP_LIMITS))}, got {self.stop_limits!r}")
        rng = np.asarray(self.joint_range, dtype=float)
        well_formed = rng.shape == (N_JOINTS, 2) and np.all(np.isfinite(rng))
        if not well_formed or np.any(rng[:, 0] >= rng[:, 1]):
            raise ConfigError(
                f"PlannerConfig.joint_range must be {N_JOINTS} finite (low, high) pairs with "
                f"low < high, got {rng.tolist()}"
            )
        object.__setattr__(self, "joint_range", tuple((float(a), float(b)) for a, b in rng))

    @property
    def nominal_velocity(self) -> np.ndarray:
        """Joint speed limits at speed scale 1 (rad/s)."""
        return self.velocity_fraction * np.asarray(self.max_velocity)


class Mode(enum.Enum):
    """What the planner is doing."""

    IDLE = "idle"                        # at rest, no goal
    MOVING = "moving"                    # following a trajectory to the active goal
    DWELLING = "dwelling"                # at rest at the active goal, dwell time running
    STOPPING = "stopping"                # braking to rest (speed 0, or goals cleared)
    STOPPED = "stopped"                  # at rest, paused by speed 0
    RETREATING = "retreating"            # backing off to a detour configuration
    PROTECTIVE_STOP = "protective_stop"  # braking or holding after a protective stop
    FAULT = "fault"                      # a ruckig error: stopped until the command changes


@dataclass(frozen=True)
class Goal:
    """A joint configuration to reach at rest, then hold for ``dwell`` seconds."""

    q: tuple[float, ...]
    dwell: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class Reference:
    """Reference samples for the position servos, one row per control period."""

    t: np.ndarray
    """(n,) planner time of each sample (s since reset)."""
    q: np.ndarray
    """(n, 7) joint positions (rad)."""
    qd: np.ndarray
    """(n, 7) joint velocities (rad/s)."""
    qdd: np.ndarray
    """(n, 7) joint accelerations (rad/s^2)."""


@dataclass(frozen=True)
class PlannerStatus:
    """A snapshot of the planner's state, for info dicts and logs."""

    mode: Mode
    speed_scale: float
    """Effective speed scale (after the stop threshold and rounding)."""
    goals_completed: int
    """Goals reached and dwelt at since reset."""
    replans: int
    """ruckig trajectories computed for the executed timeline (cache hits not counted)."""
    errors: int
    """ruckig failures since reset."""
    last_error: str | None
    protective_hold_left: float
    """Seconds of protective hold still to run after standstill (0 when none)."""


class _Trajectory(ruckig.Trajectory):
    """A ruckig trajectory that remembers its inputs (``recipe``: planner config, kind, state,
    target, speed scale), so that pickling and deep copies recompute it instead of failing.

    From its second sampling on it also keeps its pieces as one array (:meth:`pieces`), which
    the compiled samplers below evaluate with ruckig's own formulas: the same numbers as
    ``at_time``, without a Python call per sample. (Reading the pieces costs about as much as
    25 ``at_time`` calls, so a trajectory sampled once, like most of the shield's trial brakes,
    is never converted.)"""

    recipe: tuple
    _table: np.ndarray | None = None
    _uses: int = 0

    def __reduce__(self):
        return _rebuild_trajectory, self.recipe

    def pieces(self) -> np.ndarray | None:
        """``(7, 48)`` piecewise-constant-jerk pieces per joint (layout in :func:`_state_at`),
        or None on the first call."""
        if self._table is None:
            self._uses += 1
            if self._uses < 2 or len(self.profiles) != 1:
                return None  # (one section always: no intermediate waypoints are used)
            rows = []
            for p in self.profiles[0]:
                b = p.brake
                rows.append([b.duration, b.t[0], *itertools.accumulate(p.t), *b.p, *b.v, *b.a,
                             *b.j, *p.p, *p.v, *p.a, *p.j])
            self._table = np.array(rows)
        return self._table


@numba.njit(cache=True, nogil=True, inline="always")
def _state_at(r, t):
    """(p, v, a) of one joint at time ``t`` from its row ``r`` of :meth:`_Trajectory.pieces`:
    [brake duration, brake t0, 7 cumulative phase ends, brake p(2) v(2) a(2) j(2), p(8), v(8),
    a(8), j(7)]. Mirrors ruckig's ``Trajectory::at_time`` (brake pre-trajectory, then the phase
    whose end is the first one past ``t``, then constant acceleration) operation for operation,
    so the results are bit-identical to it for ``t`` before the trajectory's end (the samplers
    never ask past it)."""
    k = -1  # piece: 0-1 brake, 2-8 profile phases
    if r[0] > 0.0:
        if t < r[0]:
            if t < r[1]:
                k = 0
            else:
                k = 1
                t -= r[1]
        else:
            t -= r[0]
    if k < 0:
        if t >= r[8]:  # past this joint's own profile (no time synchronisation):
            # ruckig integrates its end state with jerk 0; the zero terms keep its rounding
            t -= r[8]
            return (r[24] + t * (r[32] + t * (r[40] / 2 + t * 0.0 / 6)),
                    r[32] + t * (r[40] + t * 0.0 / 2), r[40] + t * 0.0)
        k = 0
        while r[2 + k] <= t:
            k += 1
        if k > 0:
            t -= r[1 + k]
        p0, v0, a0, j = r[17 + k], r[25 + k], r[33 + k], r[41 + k]
    else:
        p0, v0, a0, j = r[9 + k], r[11 + k], r[13 + k], r[15 + k]
    return (p0 + t * (v0 + t * (a0 / 2 + t * j / 6)), v0 + t * (a0 + t * j / 2), a0 + t * j)


@numba.njit(cache=True, nogil=True)
def _sample_pva(table, times, out):
    """``out[i] = (q, qd, qdd)`` at each of ``times`` (s into the trajectory), ``(n, 3, 7)``."""
    for i in range(times.shape[0]):
        for d in range(table.shape[0]):
            out[i, 0, d], out[i, 1, d], out[i, 2, d] = _state_at(table[d], times[i])


@numba.njit(cache=True, nogil=True)
def _walk(table, duration, t, times, i, prev, out):
    """Walk a cursor at ``t`` s into a trajectory through ``times[i:]`` (branch-clock times,
    the last one taken ``prev``) while they stay inside it, writing positions to ``out``.
    Returns the index of the first time that leaves the trajectory, the cursor's time and
    ``prev``; the times are accumulated step by step exactly like the Python walk."""
    while i < times.shape[0]:
        dt = times[i] - prev
        if not t + dt < duration:
            break
        t += dt
        prev = times[i]
        for d in range(table.shape[0]):
            out[i, d] = _state_at(table[d], t)[0]
        i += 1
    return i, t, prev


@functools.lru_cache(maxsize=8)
def _solver(config: "PlannerConfig") -> "Planner":
    """A scratch planner for recomputing trajectories of ``config`` (unpickling only)."""
    return Planner(config)


def _rebuild_trajectory(config, kind, state, target, scale) -> _Trajectory:
    traj = _solver(config)._solve(kind, state, target, scale)
    if isinstance(traj, str):  # cannot happen for inputs that solved before
        raise PlannerError(f"cannot recompute a pickled trajectory: {traj}")
    return traj


@dataclass
class _Cursor:
    """Where a timeline stands: the executed one, or a copy walked ahead by preview()."""

    head: int = 0                     # index of the active goal in Planner._goals
    completed: int = 0
    traj: ruckig.Trajectory | None = None
    t: float = 0.0                    # time within traj
    kind: str = ""                    # "goal", "stop" or "pstop" while traj is set
    q: tuple[float, ...] = field(default=(0.0,) * N_JOINTS)  # rest position when traj is None
    arrived: bool = False             # at the active goal, dwelling
    detour: Goal | None = None        # a back-off goal reached before the active one (not counted)
    parked: bool = False              # at rest at the detour, until the back-off is cancelled
    dwell_left: float = 0.0
    protective: bool = False
    hold_left: float = 0.0
    fault: bool = False
    replans: int = 0
    errors: int = 0
    last_error: str | None = None

    def copy(self) -> _Cursor:
        new = _Cursor.__new__(_Cursor)
        new.__dict__.update(self.__dict__)
        return new


class Planner:
    """Online ruckig planner for the 7 iiwa joints (see the module docstring).

    Typical use, once per 40 ms env step: ``set_speed_scale(s)``, ``advance(20)`` for the servo
    references, ``preview(times)`` for the detector; ``push_goal`` keeps the goal queue filled.
    """

    _CACHE_SIZE = 4096  # rest-to-rest segments x speed levels of a cyclic task fit

    def __init__(self, config: PlannerConfig | None = None, q0: Sequence[float] | None = None):
        self.config = config if config is not None else PlannerConfig()
        if not isinstance(self.config, PlannerConfig):
            raise ConfigError(f"config must be a PlannerConfig, got {type(self.config).__name__}")
        cfg = self.config
        self._dt = cfg.control_period
        self._range = np.asarray(cfg.joint_range)
        self._nominal_v = cfg.nominal_velocity
        self._make_solvers()
        self._cache: dict[tuple, ruckig.Trajectory | str] = {}
        self.reset(np.zeros(N_JOINTS) if q0 is None else q0)

    def _make_solvers(self) -> None:
        """The ruckig generator and one input per trajectory kind (not picklable: rebuilt)."""
        cfg = self.config
        self._otg = ruckig.Ruckig(N_JOINTS)
        self._inputs = {
            "goal": self._input(ruckig.ControlInterface.Position, ruckig.Synchronization.Time,
                                cfg.max_acceleration, cfg.max_jerk),
            "stop": self._input(ruckig.ControlInterface.Velocity, ruckig.Synchronization.Time,
                                *cfg.command_stop_limits),
            "pstop": self._input(ruckig.ControlInterface.Velocity, ruckig.Synchronization.No,
                                 cfg.stop_acceleration, cfg.stop_jerk),
        }

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_otg"], state["_inputs"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_solvers()

    def _input(self, interface, sync, acc, jerk) -> ruckig.InputParameter:
        inp = ruckig.InputParameter(N_JOINTS)
        inp.control_interface = interface
        inp.synchronization = sync
        inp.max_velocity = list(self.config.max_velocity)
        inp.max_acceleration = list(acc)
        inp.max_jerk = list(jerk)
        inp.target_velocity = [0.0] * N_JOINTS
        inp.target_acceleration = [0.0] * N_JOINTS
        return inp

    # ----------------------------------------------------------------------------- commands
    def reset(self, q: Sequence[float], qd: Sequence[float] | None = None,
              qdd: Sequence[float] | None = None) -> None:
        """Start over at joint state ``q`` (rest unless ``qd``/``qdd`` are given), no goals,
        speed scale 1, clock 0. A moving state is braked to rest with the nominal limits."""
        q = self._check_q("reset q", q)
        qd = _ZERO if qd is None else _vector("reset qd", qd, positive=False)
        qdd = _ZERO if qdd is None else _vector("reset qdd", qdd, positive=False)
        self._goals: list[Goal] = []
        self._scale = 1.0
        self._time = 0.0
        self._cur = _Cursor(q=q)
        if qd != _ZERO or qdd != _ZERO:
            self._apply_command(self._cur, self._scale, (q, qd, qdd))

    def push_goal(self, q: Sequence[float], dwell: float = 0.0, label: str = "") -> Goal:
        """Append a goal: reach ``q`` (rad, in the joint range) at rest, then hold ``dwell`` s."""
        goal = Goal(self._check_q("goal q", q), float(dwell), str(label))
        if not math.isfinite(goal.dwell) or goal.dwell < 0:
            raise ConfigError(f"goal dwell must be a finite number of seconds >= 0, got {dwell!r}")
        self._trim()
        self._goals.append(goal)
        if len(self._goals) == self._cur.head + 1:  # it became the active goal: a new command
            self._cur.fault = False
            self._apply_command(self._cur, self._scale)
        return goal

    def clear_goals(self) -> None:
        """Drop the active and pending goals; a moving robot brakes to rest (nominal limits)."""
        c = self._cur
        del self._goals[c.head:]
        c.arrived, c.dwell_left, c.fault = False, 0.0, False
        self._apply_command(c, self._scale)

    def set_speed_scale(self, scale: float) -> None:
        """Command a speed scale in [0, 1] (fraction of the nominal velocity limits); replans
        only when the effective (thresholded, rounded) scale changes."""
        s = self._effective_scale(scale)
        if s != self._scale:
            self._scale = s
            self._cur.fault = False
            self._apply_command(self._cur, s)

    def protective_stop(self, hold_s: float | None = None) -> None:
        """Stop as fast as the stop limits allow and ignore speed commands until ``hold_s``
        (default ``config.protective_hold``) seconds have passed after standstill."""
        hold = self.config.protective_hold if hold_s is None else hold_s
        if not isinstance(hold, (int, float)) or not math.isfinite(hold) or hold < 0:
            raise ConfigError(
                f"protective stop hold_s must be a finite number >= 0, got {hold_s!r}"
            )
        c = self._cur
        c.hold_left = max(c.hold_left, float(hold)) if c.protective else float(hold)
        if c.traj is not None and c.kind != "pstop":
            self._stop(c, self._state(c), protective=True)
        c.protective = True

    def duration(self, q_from: Sequence[float], q_to: Sequence[float],
                 speed_scale: float = 1.0) -> float:
        """Seconds of the rest-to-rest motion ``q_from -> q_to`` at ``speed_scale`` (> 0).

        Raises PlannerError if ruckig cannot plan it (this is not part of the step path)."""
        start = self._check_q("q_from", q_from)
        scale = self._effective_scale(speed_scale)
        if scale == 0.0:
            raise ConfigError(
                f"duration needs a speed scale >= min_speed_scale "
                f"({self.config.min_speed_scale}), got {speed_scale!r}"
            )
        goal = Goal(self._check_q("q_to", q_to))
        traj = self._plan_goal(_Cursor(), (start, _ZERO, _ZERO), goal, scale, at_rest=True)
        if isinstance(traj, str):
            raise PlannerError(f"no trajectory from {list(start)} to {list(goal.q)}: {traj}")
        return float(traj.duration)

    # ---------------------------------------------------------------------------- execution
    def advance(self, n_substeps: int = 1) -> Reference:
        """Execute ``n_substeps`` control periods and return the reference at the end of each."""
        if not isinstance(n_substeps, (int, np.integer)) or n_substeps < 1:
            raise ConfigError(f"n_substeps must be a positive integer, got {n_substeps!r}")
        n, dt, c = int(n_substeps), self._dt, self._cur
        t = self._time + dt * np.arange(1, n + 1)
        self._time = float(t[-1])
        flat: list[float] = []  # q, qd, qdd of each sample, one flat list: cheapest to convert
        if c.traj is not None and c.t + n * dt < c.traj.duration:
            # Fast path: all samples inside the current trajectory.
            times = c.t + dt * np.arange(1, n + 1)
            c.t = float(times[-1])
            table = c.traj.pieces()
            if table is not None:
                pva = np.empty((n, 3, N_JOINTS))
                _sample_pva(table, times, pva)
                return Reference(t=t, q=pva[:, 0], qd=pva[:, 1], qdd=pva[:, 2])
            at = c.traj.at_time
            for x in times.tolist():
                for row in at(x):
                    flat.extend(row)
        else:
            for _ in range(n):
                self._elapse(c, dt, self._scale)
                for row in (c.traj.at_time(c.t) if c.traj is not None else (c.q, _ZERO, _ZERO)):
                    flat.extend(row)
        pva = np.fromiter(flat, float, 3 * N_JOINTS * n).reshape(n, 3, N_JOINTS)
        return Reference(t=t, q=pva[:, 0], qd=pva[:, 1], qdd=pva[:, 2])

    def preview(self, times, speed_scale: float | None = None) -> np.ndarray:
        """Planned joint positions ``(N, 7)`` at ``times`` s from now (non-decreasing, >= 0).

        Walks the current command through the goal queue (dwell times included) without changing
        the planner; ``speed_scale`` previews a hypothetical command instead (e.g. 0: the stop).
        """
        branch = self.branch()
        if speed_scale is not None:
            branch.command(speed_scale)
        return branch.sample(times)

    def branch(self) -> Branch:
        """A what-if copy of the executed timeline (see :class:`Branch`); the planner is not
        changed by anything done to it."""
        return Branch(self, self._cur.copy(), self._scale)

    def retreat(self, q: Sequence[float], speed_scale: float = 1.0) -> None:
        """Back off: move to ``q`` (jerk-limited, velocity limits scaled by ``speed_scale``) before
        the active goal, then wait at rest there until :meth:`cancel_retreat`. The detour is not
        a goal: goal and cycle counts are unchanged. Replans only when ``q`` or the scale
        change."""
        c = self._cur
        target = self._check_q("retreat q", q)
        s = self._effective_scale(speed_scale)
        if c.detour is not None and c.detour.q == target and s == self._scale:
            return
        self._scale = s
        c.detour, c.parked, c.arrived, c.dwell_left, c.fault = (
            Goal(target, 0.0, "retreat"), False, False, 0.0, False)
        self._apply_command(c, s)

    def cancel_retreat(self) -> None:
        """End a back-off: head for the active goal again at the current speed scale."""
        c = self._cur
        if c.detour is not None:
            c.detour, c.parked, c.fault = None, False, False
            self._apply_command(c, self._scale)

    @property
    def retreating(self) -> bool:
        """True while backing off or waiting at the back-off configuration."""
        return self._cur.detour is not None

    @property
    def detour_q(self) -> np.ndarray | None:
        """The back-off configuration being reached or held (None when not backing off)."""
        d = self._cur.detour
        return None if d is None else np.array(d.q)

    # ------------------------------------------------------------------------------- state
    @property
    def q(self) -> np.ndarray:
        """Current reference joint positions (rad)."""
        return np.array(self._state(self._cur)[0])

    @property
    def qd(self) -> np.ndarray:
        """Current reference joint velocities (rad/s)."""
        return np.array(self._state(self._cur)[1])

    @property
    def qdd(self) -> np.ndarray:
        """Current reference joint accelerations (rad/s^2)."""
        return np.array(self._state(self._cur)[2])

    @property
    def time(self) -> float:
        """Seconds executed since reset."""
        return self._time

    @property
    def speed_scale(self) -> float:
        """The effective speed scale now in force."""
        return self._scale

    @property
    def goals_completed(self) -> int:
        """Goals reached and dwelt at since reset."""
        return self._cur.completed

    @property
    def active_goal(self) -> Goal | None:
        """The goal being approached or dwelt at (None when idle)."""
        return self._goal(self._cur.head)

    @property
    def pending_goals(self) -> int:
        """Number of goals not yet completed, the active one included."""
        return len(self._goals) - self._cur.head

    @property
    def arrived(self) -> bool:
        """True while at rest at the active goal (dwelling)."""
        return self._cur.arrived

    @property
    def dwell_remaining(self) -> float:
        """Seconds of dwell left at the active goal (0 unless dwelling)."""
        return self._cur.dwell_left if self._cur.arrived else 0.0

    @property
    def mode(self) -> Mode:
        c = self._cur
        if c.fault:
            return Mode.FAULT
        if c.protective:
            return Mode.PROTECTIVE_STOP
        if c.traj is not None:
            if c.kind == "goal":
                return Mode.RETREATING if c.detour is not None else Mode.MOVING
            return Mode.STOPPING
        if self._goal(c.head) is None:
            return Mode.IDLE
        if self._scale == 0.0 or c.parked:
            return Mode.STOPPED
        return Mode.DWELLING if c.arrived else Mode.MOVING

    @property
    def is_stopped(self) -> bool:
        """True at standstill because of a stop: speed 0, protective stop or fault."""
        return self._cur.traj is None and self.mode in (Mode.STOPPED, Mode.PROTECTIVE_STOP,
                                                        Mode.FAULT)

    @property
    def status(self) -> PlannerStatus:
        c = self._cur
        return PlannerStatus(
            mode=self.mode, speed_scale=self._scale, goals_completed=c.completed,
            replans=c.replans, errors=c.errors, last_error=c.last_error,
            protective_hold_left=c.hold_left if c.protective else 0.0,
        )

    # ---------------------------------------------------------------------------- internals
    def _goal(self, index: int) -> Goal | None:
        return self._goals[index] if index < len(self._goals) else None

    def _target(self, c: _Cursor) -> Goal | None:
        """Where a cursor is heading: its back-off detour if any, else its active goal."""
        return c.detour if c.detour is not None else self._goal(c.head)

    def _trim(self) -> None:
        """Forget completed goals now and then (cursor heads index into the list)."""
        if self._cur.head > 64:
            del self._goals[: self._cur.head]
            self._cur.head = 0

    def _check_q(self, name: str, q) -> tuple[float, ...]:
        values = _vector(name, q, positive=False)
        arr = np.asarray(values)
        bad = np.flatnonzero((arr < self._range[:, 0]) | (arr > self._range[:, 1]))
        if bad.size:
            j = int(bad[0])
            lo, hi = self._range[j]
            raise ConfigError(
                f"{name}: joint {j + 1} = {arr[j]:.4f} rad is outside its range "
                f"[{lo:.4f}, {hi:.4f}]"
            )
        return values

    def _effective_scale(self, scale: float) -> float:
        if not isinstance(scale, (int, float, np.floating, np.integer)) or not 0.0 <= scale <= 1.0:
            raise ConfigError(f"speed scale must be a number in [0, 1], got {scale!r}")
        s = float(scale)
        if s < self.config.min_speed_scale:
            return 0.0
        q = self.config.speed_quantum
        if q > 0:
            s = math.floor(s / q + 1e-9) * q
        return max(min(s, 1.0), self.config.min_speed_scale)

    @staticmethod
    def _state(c: _Cursor):
        """(q, qd, qdd) of a cursor as sequences."""
        if c.traj is not None:
            return c.traj.at_time(c.t)
        return c.q, _ZERO, _ZERO

    def _calculate(self, c: _Cursor, kind: str, state, target=None,
                   scale: float = 1.0) -> ruckig.Trajectory | str:
        """:meth:`_solve`, counting the replans of cursor ``c``."""
        traj = self._solve(kind, state, target, scale)
        if not isinstance(traj, str):
            c.replans += 1
        return traj

    def _solve(self, kind: str, state, target=None, scale: float = 1.0) -> _Trajectory | str:
        """Run ruckig from ``state`` (q, qd, qdd): to rest at ``target`` with the velocity
        limits scaled by ``scale`` (kind "goal"), or to zero velocity with the commanded-stop
        ("stop", ``PlannerConfig.stop_limits``) or protective ("pstop") limits. Returns the
        trajectory, or a message saying why it failed."""
        inp = self._inputs[kind]
        inp.current_position, inp.current_velocity, inp.current_acceleration = state
        if kind == "goal":
            inp.target_position = target
            inp.max_velocity = (scale * self._nominal_v).tolist()
        traj = _Trajectory(N_JOINTS)
        traj.recipe = (self.config, kind, state, target, scale)
        try:
            result = self._otg.calculate(inp, traj)
        except ruckig.RuckigError as err:
            return "ruckig: " + " ".join(str(err).split()).removeprefix("[ruckig] ")[:300]
        except ValueError as err:  # a result code the Python enum does not know
            code = re.match(r"-?\d+", str(err))
            if code is None:
                return f"ruckig: {err}"
            value = int(code.group())
            return f"ruckig: result {value} ({_RESULT_NAMES.get(value, 'unknown')})"
        if result != ruckig.Result.Working or not math.isfinite(traj.duration):
            return f"ruckig: calculate returned {result}, duration {traj.duration}"
        return traj

    def _plan_goal(self, c: _Cursor, state, goal: Goal, scale: float,
                   at_rest: bool) -> ruckig.Trajectory | str:
        """Trajectory from ``state`` to rest at ``goal`` with velocity limits scaled by ``scale``.
        From rest it is cached: the chained segments of a cyclic task repeat."""
        key = (tuple(state[0]), goal.q, scale)
        if at_rest and key in self._cache:
            return self._cache[key]
        traj = self._calculate(c, "goal", state, goal.q, scale)
        if at_rest:
            if len(self._cache) >= self._CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = traj
        return traj

    def _stop(self, c: _Cursor, state, protective: bool) -> None:
        """Plan a jerk-limited stop from the moving ``state`` (protective: fastest per joint)."""
        traj = self._calculate(c, "pstop" if protective else "stop", state)
        if isinstance(traj, str):
            self._fault(c, state, traj, moving=True)
        else:
            c.traj, c.t, c.kind = traj, 0.0, "pstop" if protective else "stop"

    def _fault(self, c: _Cursor, state, message: str, moving: bool) -> None:
        """Record a ruckig failure; a moving robot stops with the protective limits or, if ruckig
        fails on that too, holds where it is (zero velocity); it stays stopped until the next
        command change."""
        c.errors += 1
        c.last_error = message
        c.traj, c.t, c.kind = None, 0.0, ""
        c.q = tuple(float(v) for v in state[0])
        if moving:
            traj = self._calculate(c, "pstop", state)
            if isinstance(traj, str):
                c.errors += 1
                c.last_error = f"{message}; fallback stop failed too, holding: {traj}"
            else:
                c.traj, c.kind = traj, "pstop"
        c.fault = True

    def _apply_command(self, c: _Cursor, scale: float, state=None) -> None:
        """Replan from the cursor's current state (or ``state``, a moving one) after a change."""
        if c.protective or c.parked:
            return  # commands wait for the end of the hold / of the back-off
        moving = c.traj is not None or state is not None
        state = self._state(c) if state is None else state
        goal = self._target(c)
        if scale == 0.0 or goal is None or c.arrived:
            if moving:
                self._stop(c, state, protective=False)
            return
        traj = self._plan_goal(c, state, goal, scale, at_rest=not moving)
        if isinstance(traj, str):
            self._fault(c, state, traj, moving)
        else:
            c.traj, c.t, c.kind = traj, 0.0, "goal"

    def _elapse(self, c: _Cursor, dt: float, scale: float) -> None:
        """Walk a cursor ``dt`` seconds along its timeline, through trajectory ends, holds,
        dwells and the following goals."""
        while True:
            if c.traj is not None:
                left = c.traj.duration - c.t
                if dt < left:
                    c.t += dt
                    return
                dt -= left
                self._finish(c)
                continue
            if c.fault or c.parked or (scale == 0.0 and not c.protective):
                return  # paused at rest
            if c.protective:
                if dt < c.hold_left:
                    c.hold_left -= dt
                    return
                dt -= c.hold_left
                c.protective, c.hold_left = False, 0.0
                continue
            goal = self._target(c)
            if goal is None:
                return  # idle
            if c.arrived:
                if dt < c.dwell_left:
                    c.dwell_left -= dt
                    return
                dt -= c.dwell_left
                c.arrived, c.dwell_left = False, 0.0
                c.head += 1
                c.completed += 1
                continue
            traj = self._plan_goal(c, (c.q, _ZERO, _ZERO), goal, scale, at_rest=True)
            if isinstance(traj, str):
                self._fault(c, (c.q, _ZERO, _ZERO), traj, moving=False)
                return
            c.traj, c.t, c.kind = traj, 0.0, "goal"

    def _finish(self, c: _Cursor) -> None:
        """A trajectory ended: come to rest at its end (exactly at the goal for a goal)."""
        if c.kind == "goal" and c.detour is not None:
            c.q, c.parked = c.detour.q, True  # backed off: wait there for cancel_retreat()
        elif c.kind == "goal":
            goal = self._goals[c.head]
            c.q, c.arrived, c.dwell_left = goal.q, True, goal.dwell
        else:
            c.q = tuple(c.traj.at_time(c.traj.duration)[0])
        c.traj, c.t, c.kind = None, 0.0, ""


@numba.njit(cache=True, nogil=True)
def _count_down(left, times, i, prev, q, out):
    """At rest at ``q`` through ``times[i:]`` while ``left`` s of a hold or dwell remain
    (``inf``: for good), subtracting each step like the Python walk. Returns the index of the
    time that ends the countdown, what is left of it and ``prev``."""
    while i < times.shape[0]:
        dt = times[i] - prev
        if not dt < left:
            break
        left -= dt
        prev = times[i]
        out[i] = q
        i += 1
    return i, left, prev


class Branch:
    """A what-if copy of a planner's timeline: apply commands, let time pass, sample positions.

    The safety shield tries "this command for one step, then the fallback" on branches and only
    then tells the planner what to execute; nothing done to a branch changes the planner (the
    ruckig trajectory objects are shared read-only, cursors are copied). Times are relative to
    the branch's own clock, which starts at the planner's present.
    """

    def __init__(self, planner: Planner, cursor: _Cursor, scale: float) -> None:
        self._p, self._c, self._scale = planner, cursor, scale
        self.elapsed = 0.0
        """Seconds this branch has been walked ahead of the planner."""

    def command(self, speed_scale: float) -> Branch:
        """Speed scale in [0, 1] from here on (0: jerk-limited stop, then rest); ends a back-off
        like the executed planner does only through :meth:`cancel_retreat`."""
        s = self._p._effective_scale(speed_scale)
        if s != self._scale:
            self._scale = s
            self._c.fault = False
            self._p._apply_command(self._c, s)
        return self

    def stop(self) -> Branch:
        """Brake to rest with the commanded-stop limits (``PlannerConfig.stop_limits``; the
        shield's fallback) and stay there."""
        return self.command(0.0)

    def retreat(self, q: Sequence[float], speed_scale: float = 1.0) -> Branch:
        """Back off to ``q`` and wait there (as :meth:`Planner.retreat`)."""
        c, s = self._c, self._p._effective_scale(speed_scale)
        c.detour, c.parked, c.arrived, c.dwell_left, c.fault = (
            Goal(self._p._check_q("retreat q", q), 0.0, "retreat"), False, False, 0.0, False)
        self._scale = s
        self._p._apply_command(c, s)
        return self

    def cancel_retreat(self) -> Branch:
        """Head for the active goal again (as :meth:`Planner.cancel_retreat`)."""
        c = self._c
        if c.detour is not None:
            c.detour, c.parked, c.fault = None, False, False
            self._p._apply_command(c, self._scale)
        return self

    def sample(self, times) -> np.ndarray:
        """Joint positions ``(N, 7)`` at ``times`` s from the branch's present (1-D,
        non-decreasing, >= 0); the branch is walked to the last time."""
        ts = np.asarray(times, dtype=float)
        tl = ts.tolist() if ts.ndim == 1 else None
        # Plain-Python checks: cheaper than numpy calls for the detector's 25 times.
        if tl is None or not all(map(math.isfinite, tl)) or (tl and tl[0] < 0) or tl != sorted(tl):
            raise ConfigError(
                f"preview times must be a 1-D non-decreasing array >= 0, got {times!r}"
            )
        c, scale, elapse = self._c, self._scale, self._p._elapse
        n = len(tl)
        out = np.empty((n, N_JOINTS))
        ts = np.ascontiguousarray(ts, dtype=np.float64)
        prev, i, traj, table = 0.0, 0, None, None
        while i < n:
            if c.traj is not traj:  # (asked once per trajectory and call: see pieces())
                traj = c.traj
                table = traj.pieces() if traj is not None else None
            if table is not None:  # compiled: every time inside the current trajectory
                i, c.t, prev = _walk(table, c.traj.duration, c.t, ts, i, prev, out)
                if i == n:
                    break
            elif traj is None:  # compiled: every time at rest, before a hold or dwell ends
                i, prev = self._rest(c, scale, ts, i, prev, out)
                if i == n:
                    break
            ti = tl[i]  # one step in Python: through a trajectory's end, a dwell or a hold
            dt, prev = ti - prev, ti
            if c.traj is not None and c.t + dt < c.traj.duration:
                c.t += dt
            else:
                elapse(c, dt, scale)
            out[i] = c.traj.at_time(c.t)[0] if c.traj is not None else c.q
            i += 1
        self.elapsed += prev
        return out

    def _rest(self, c: _Cursor, scale: float, ts, i: int, prev: float, out) -> tuple[int, float]:
        """Fill ``out[i:]`` with the rest position while the cursor stays there (what
        :meth:`Planner._elapse` does at rest: paused, parked, faulted and idle never end, a
        protective hold and a dwell count down); returns where that ends."""
        if c.fault or c.parked or (scale == 0.0 and not c.protective):
            counter = None
        elif c.protective:
            counter = "hold_left"
        elif self._p._target(c) is None:
            counter = None
        elif c.arrived:
            counter = "dwell_left"
        else:
            return i, prev  # about to start the next goal: Planner._elapse plans it
        left = math.inf if counter is None else getattr(c, counter)
        i, left, prev = _count_down(left, ts, i, prev, np.asarray(c.q), out)
        if counter is not None:
            setattr(c, counter, left)
        return i, prev

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) of the branch now."""
        q, qd, qdd = self._p._state(self._c)
        return np.array(q), np.array(qd), np.array(qdd)

    @property
    def retreating(self) -> bool:
        return self._c.detour is not None


__all__ = ["Branch", "Goal", "Mode", "Planner", "PlannerConfig", "PlannerStatus", "Reference",
           "N_JOINTS"]
