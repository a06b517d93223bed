"""The robot's scripted job: a cyclic pick-and-place that loads the bay, as in CHICO.

The cycle runs between two bench locations: a supply point on the robot's side of the bench and
the bay (:attr:`Workcell.bay_position`), which is within the operator's reach, so that their
hands and the robot meet there. Each location has a grasp waypoint (tool tip just above the
bench) and an approach waypoint above it; the tool points straight down throughout::

    above_supply -pick-> supply (grasp dwell) -lift-> above_supply -transfer-> above_bay
                 -place-> bay (release dwell) -retreat-> above_bay -return-> above_supply

:class:`PickPlaceTask` turns the locations into joint targets once, by inverse kinematics,
and checks them; :class:`RobotProgram` is what the env drives every step: it feeds the cycle to
the ruckig :class:`~hrc_env.planner.Planner` and counts phases and cycles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.errors import ConfigError, HRCError
from hrc_env.planner import Branch, Mode, Planner, PlannerConfig, PlannerStatus, Reference
from hrc_env.robot import JOINT_RANGE, Iiwa14
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

#: Joint moves (rad, largest joint) smaller than this do not extend a path memory.
_PATH_STEP = 1e-3

# Tool pointing straight down: rotation by pi about x (tool z along world -z), then the yaw.
_TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class TaskConfig:
    """Where and how the robot picks and places. Positions in the world frame (m), times in s."""

    supply_position: tuple[float, float] = (0.05, 0.27)
    """(x, y) on the bench top where parts are picked: the far back corner on the robot's half
    of the bench (0.43 m from the base, the closest the tool reaches pointing down), so the arm
    waits out of the operator's way and only the place into the bay is shared."""
    place_position: tuple[float, float] | None = None
    """(x, y) where parts are placed; None: the workcell's bay (within the operator's reach)."""
    approach_height: float = 0.20
    """Tool-tip height above the bench top for approach, retreat and transfer."""
    grasp_height: float = 0.03
    """Tool-tip height above the bench top at grasp and release (the part's grip point)."""
    grasp_dwell: float = 0.5
    """Seconds at rest at the supply point while the gripper closes."""
    release_dwell: float = 0.5
    """Seconds at rest in the bay while the gripper opens."""
    tool_yaw: float = 0.0
    """Rotation of the downward tool about world z (0: tool x axis along world x)."""
    ik_seed: tuple[float, ...] = (0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0)
    """IK start for the first waypoint (elbow up, tool down); each further waypoint starts from
    the previous solution, so the whole cycle stays on one IK branch."""
    position_tolerance: float = 1e-3
    """Largest accepted tool-tip error of a solved waypoint (m)."""
    reverse_lookahead: float = 0.1
    """While the agent backs the robot off (a negative speed command), the back-off target is
    this far back along the executed path (rad, largest joint), re-chosen every step from
    where the robot is, so the robot retraces its path at the commanded speed."""
    path_memory: int = 400
    """Executed path points the program remembers for backing off (one per step that moved
    more than 1 mrad: 16 s of motion at 25 fps)."""

    def __post_init__(self) -> None:
        for name in ("approach_height", "grasp_height", "grasp_dwell", "release_dwell",
                     "tool_yaw", "position_tolerance"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ConfigError(f"TaskConfig.{name} must be a finite number, got {value!r}")
        if not (isinstance(self.reverse_lookahead, (int, float)) and self.reverse_lookahead > 0
                and np.isfinite(self.reverse_lookahead)):
            raise ConfigError(f"TaskConfig.reverse_lookahead must be a positive number (rad), "
                              f"got {self.reverse_lookahead!r}")
        if isinstance(self.path_memory, bool) or not (
                isinstance(self.path_memory, (int, np.integer)) and self.path_memory >= 2):
            raise ConfigError(f"TaskConfig.path_memory must be an integer >= 2, got "
                              f"{self.path_memory!r}")
        for name in ("grasp_height", "grasp_dwell", "release_dwell"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TaskConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.approach_height <= self.grasp_height:
            raise ConfigError(
                f"TaskConfig.approach_height ({self.approach_height}) must be above grasp_height "
                f"({self.grasp_height})"
            )
        if self.position_tolerance <= 0:
            raise ConfigError(
                f"TaskConfig.position_tolerance must be > 0, got {self.position_tolerance}"
            )
        seed = np.asarray(self.ik_seed, dtype=float)
        if seed.shape != (7,) or not np.all(np.isfinite(seed)):
            raise ConfigError(
                f"TaskConfig.ik_seed must be 7 finite joint angles, got {self.ik_seed!r}"
            )


@dataclass(frozen=True)
class Waypoint:
    """A named tool position and the joint configuration that reaches it."""

    name: str
    position: np.ndarray
    """(3,) world position of the tool tip (m)."""
    q: np.ndarray
    """(7,) joint positions (rad)."""


@dataclass(frozen=True)
class Segment:
    """One step of the cycle: move to ``waypoint``, then rest ``dwell`` seconds."""

    name: str
    waypoint: str
    dwell: float


@dataclass(frozen=True)
class TaskPhase:
    """Where the program stands in its cycle."""

    segment: int
    """Index of the current segment in :attr:`PickPlaceTask.segments`."""
    name: str
    """Name of the current segment ("pick", "lift", ...)."""
    progress: float
    """Fraction of the cycle done, 0..1 (weighted by the segments' full-speed durations)."""


class PickPlaceTask:
    """The cycle's waypoints and segments, solved by IK once at construction.

    Raises ConfigError when a location is off the bench or a waypoint cannot be reached with the
    tool pointing down inside the joint ranges.
    """

    def __init__(self, config: TaskConfig | None = None, robot: Iiwa14 | None = None,
                 workcell: Workcell | None = None):
        self.config = cfg = config if config is not None else TaskConfig()
        self.workcell = wc = workcell if workcell is not None else DEFAULT_WORKCELL
        self.robot = robot if robot is not None else Iiwa14(wc.robot_base_transform())
        place = wc.bay_position if cfg.place_position is None else cfg.place_position
        self.locations = {"supply": self._on_bench("supply_position", cfg.supply_position),
                          "bay": self._on_bench("place_position", place)}
        top = wc.table_top
        targets = [
            ("above_supply", self.locations["supply"], cfg.approach_height),
            ("supply", self.locations["supply"], cfg.grasp_height),
            ("above_bay", self.locations["bay"], cfg.approach_height),
            ("bay", self.locations["bay"], cfg.grasp_height),
        ]
        c, s = np.cos(cfg.tool_yaw), np.sin(cfg.tool_yaw)
        self.tool_rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ _TOOL_DOWN
        q = np.asarray(cfg.ik_seed, dtype=float)
        waypoints = {}
        for name, xy, height in targets:
            position = np.array([xy[0], xy[1], top + height])
            q = self._solve(name, position, q)
            waypoints[name] = Waypoint(name, position, q)
        self.waypoints: dict[str, Waypoint] = waypoints
        self.segments: tuple[Segment, ...] = (
            Segment("pick", "supply", float(cfg.grasp_dwell)),
            Segment("lift", "above_supply", 0.0),
            Segment("transfer", "above_bay", 0.0),
            Segment("place", "bay", float(cfg.release_dwell)),
            Segment("retreat", "above_bay", 0.0),
            Segment("return", "above_supply", 0.0),
        )
        self.home = self.waypoints[self.segments[-1].waypoint]
        """Where the cycle starts and ends (above the supply point)."""

    def _on_bench(self, name: str, xy) -> tuple[float, float]:
        arr = np.asarray(xy, dtype=float)
        half = np.asarray(self.workcell.table_size) / 2
        if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > half):
            raise ConfigError(
                f"TaskConfig.{name} must be (x, y) on the bench top, x in [{-half[0]}, {half[0]}]"
                f" and y in [{-half[1]}, {half[1]}] m, got {xy!r}"
            )
        return float(arr[0]), float(arr[1])

    def _solve(self, name: str, position: np.ndarray, q_init: np.ndarray) -> np.ndarray:
        try:
            q = self.robot.inverse_kinematics(position, self.tool_rotation, q_init)
        except HRCError as err:
            where = position.round(3).tolist()
            raise ConfigError(f"waypoint {name!r} at {where} m: {err}") from err
        q = np.asarray(q, dtype=float)
        if np.any(q < JOINT_RANGE[:, 0]) or np.any(q > JOINT_RANGE[:, 1]):
            raise ConfigError(f"waypoint {name!r}: IK left the joint range: {q.round(3).tolist()}")
        error = np.linalg.norm(self.robot.flange_pose(q)[:3, 3] - position)
        if error > self.config.position_tolerance:
            raise ConfigError(f"waypoint {name!r}: IK tool error {error * 1000:.1f} mm")
        q.setflags(write=False)
        return q

    def segment_q(self, index: int) -> np.ndarray:
        """(7,) joint target of segment ``index`` (modulo the cycle length)."""
        return self.waypoints[self.segments[index % len(self.segments)].waypoint].q


class PathMemory:
    """The robot's executed joint path (reference positions), for backing off along it.

    Points are appended while the robot moves forward; backing off to a point forgets the path
    beyond it, so the robot re-records it when it moves forward again.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.reset(None)

    def reset(self, q0) -> None:
        self._points: list[np.ndarray] = [] if q0 is None else [np.array(q0, dtype=float)]

    def __len__(self) -> int:
        return len(self._points)

    def record(self, q: np.ndarray) -> None:
        if not self._points or np.max(np.abs(q - self._points[-1])) > _PATH_STEP:
            self._points.append(np.array(q, dtype=float))
            if len(self._points) > self.capacity:
                del self._points[0]

    def targets(self, distances: tuple[float, ...], end: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(M, 7)`` at least each of ``distances`` (rad of path, largest joint) back
        from the newest point, or from point ``end - 1`` (the oldest point where the path is
        shorter; duplicates dropped), and their indices."""
        pts = np.asarray(self._points[:end])
        if len(pts) < 2:
            return np.empty((0, 7)), np.empty(0, dtype=np.intp)
        back = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(pts[::-1], axis=0)).max(axis=1))])
        rev = np.searchsorted(back, np.asarray(distances, dtype=float))
        rev = np.unique(np.minimum(rev, len(pts) - 1))
        rev = rev[rev > 0]
        idx = len(pts) - 1 - rev
        return pts[idx], idx

    def truncate(self, index: int) -> None:
        """Forget the path after point ``index`` (the robot backs off to it)."""
        del self._points[int(index) + 1:]


class RobotProgram:
    """The robot's cycle driven through the planner: what the env calls once per step.

    ``advance(speed_scale, n_substeps)`` executes the effective speed command (already the
    minimum of agent and safety) and returns the servo references; ``preview(times)`` is the
    plan for the collision detector; ``protective_stop`` reacts to a contact. The goal queue is
    kept at least a cycle ahead, so previews run on through the following segments.
    """

    def __init__(self, task_config: TaskConfig | None = None,
                 planner_config: PlannerConfig | None = None, robot: Iiwa14 | None = None,
                 workcell: Workcell | None = None):
        self.task = PickPlaceTask(task_config, robot, workcell)
        self.planner = Planner(planner_config, q0=self.task.home.q)
        n = len(self.task.segments)
        motion = np.array([self.planner.duration(self.task.segment_q(i - 1), self.task.segment_q(i))
                           for i in range(n)])
        dwell = np.array([seg.dwell for seg in self.task.segments])
        self.segment_durations = motion + dwell
        """(n,) full-speed seconds of each segment, dwell included."""
        self._motion_durations = motion
        self._offsets = np.concatenate([[0.0], np.cumsum(self.segment_durations)[:-1]])
        self.cycle_time = float(self.segment_durations.sum())
        """Seconds per cycle at full speed (ruckig's durations plus the dwells)."""
        self.path = PathMemory(self.task.config.path_memory)
        """The executed path (references while moving forward), for :meth:`reverse`."""
        self.reset()

    def reset(self) -> None:
        """Back to rest at the cycle's start, two cycles queued."""
        self.planner.reset(self.task.home.q)
        self.path.reset(self.task.home.q)
        self._reverse: tuple[int, np.ndarray] | None = None  # the agent's back-off target
        self._queued = 0
        self._progress = 0.0
        self._refill()

    def _refill(self) -> None:
        n = len(self.task.segments)
        while self.planner.pending_goals <= n:
            seg = self.task.segments[self._queued % n]
            self.planner.push_goal(self.task.waypoints[seg.waypoint].q, seg.dwell, seg.name)
            self._queued += 1

    # ------------------------------------------------------------------ commands
    def set_speed(self, speed_scale: float) -> None:
        """Command a speed scale in [0, 1] now (``advance`` does this too)."""
        self.planner.set_speed_scale(speed_scale)

    def advance(self, speed_scale: float, n_substeps: int) -> Reference:
        """Run ``n_substeps`` control periods at ``speed_scale`` in [0, 1]; servo references."""
        self.planner.set_speed_scale(speed_scale)
        reference = self.planner.advance(n_substeps)
        self._refill()
        self.update_progress()
        if not self.planner.retreating:
            self.path.record(self.planner.q)
        return reference

    def reverse(self, speed_scale: float) -> bool:
        """Back off along the executed path at ``speed_scale`` (in (0, 1]) of the nominal
        velocity limits. The robot heads for the path point ``TaskConfig.reverse_lookahead``
        back; within half of that of it, the path beyond is forgotten and the point that far
        further back becomes the target, so one call per step retraces the path without
        stopping (measured along the path, so a path that doubles back on itself, down to a
        grasp and up again, is retraced through its turn). Returns False, and brakes, when no
        path is left (just after reset, or at the oldest remembered point)."""
        current, target = self._current_reverse(), self._next_reverse()
        if current is not None and (target is None or target[0] != current[0]):
            self.path.truncate(current[0])  # the robot has reached the old target
        self._reverse = target
        if target is None:
            if self.planner.retreating:
                self.planner.retreat(self.planner.detour_q, speed_scale)
            else:
                self.planner.set_speed_scale(0.0)
            return False
        self.planner.retreat(target[1], speed_scale)
        return True

    def reverse_target(self) -> np.ndarray | None:
        """Where :meth:`reverse` would head now (``(7,)``), or None with no path to retrace."""
        target = self._next_reverse()
        return None if target is None else target[1]

    def _current_reverse(self) -> tuple[int, np.ndarray] | None:
        """(path index, q) of the agent's back-off target in force, if it still is."""
        cur, detour = self._reverse, self.planner.detour_q
        if cur is None or detour is None or cur[0] >= len(self.path) or \
                not np.array_equal(cur[1], detour):
            return None  # a forward move or the shield's own back-off came between
        return cur

    def _next_reverse(self) -> tuple[int, np.ndarray] | None:
        lookahead = self.task.config.reverse_lookahead
        cur = self._current_reverse()
        if cur is not None and np.abs(self.planner.q - cur[1]).max() > 0.5 * lookahead:
            return cur  # still on the way to it
        end = len(self.path) if cur is None else cur[0] + 1
        targets, index = self.path.targets((lookahead,), end=end)
        return (int(index[0]), targets[0]) if len(targets) else None

    def preview(self, times, speed_scale: float | None = None) -> np.ndarray:
        """``(N, 7)`` planned joint positions at ``times`` s from now (see Planner.preview)."""
        return self.planner.preview(times, speed_scale)

    def branch(self) -> Branch:
        """A what-if copy of the planner's timeline (see :class:`hrc_env.planner.Branch`)."""
        return self.planner.branch()

    def retreat(self, q, speed_scale: float = 1.0) -> None:
        """Back off to ``q`` before the current segment's goal (not counted as a segment)."""
        self.planner.retreat(q, speed_scale)

    def cancel_retreat(self) -> None:
        """Resume the cycle after a back-off."""
        self.planner.cancel_retreat()

    @property
    def retreating(self) -> bool:
        return self.planner.retreating

    def protective_stop(self, hold_s: float | None = None) -> None:
        """Halt as fast as the stop limits allow; hold ``hold_s`` s after standstill."""
        self.planner.protective_stop(hold_s)

    # ------------------------------------------------------------------ state
    @property
    def phase(self) -> TaskPhase:
        n = len(self.task.segments)
        index = self.planner.goals_completed % n
        return TaskPhase(index, self.task.segments[index].name, self._cycle_fraction(index))

    def _cycle_fraction(self, index: int) -> float:
        """Fraction of the cycle done, from the joint distance left in the current segment."""
        planner = self.planner
        seg = self.task.segments[index]
        if planner.arrived:
            done = self._motion_durations[index] + seg.dwell - planner.dwell_remaining
        else:
            start, goal = self.task.segment_q(index - 1), self.task.segment_q(index)
            span = np.max(np.abs(goal - start))
            left = np.max(np.abs(goal - planner.q))
            fraction = 1.0 - left / span if span > 0 else 1.0
            done = float(np.clip(fraction, 0.0, 1.0)) * self._motion_durations[index]
        return float((self._offsets[index] + done) / self.cycle_time)

    def update_progress(self) -> float:
        """Measure the cycle progress after the planner advanced (call once per step) and
        return :attr:`cycle_progress`."""
        n = len(self.task.segments)
        completed = self.planner.goals_completed
        value = completed // n + self._cycle_fraction(completed % n)
        self._progress = max(self._progress, value)
        return self._progress

    @property
    def cycle_progress(self) -> float:
        """Cycles done as a real number (completed cycles + fraction of the current one), as
        of the last :meth:`update_progress`; never decreases (a back-off or a replanned path
        moves away from the goal for a while, and the same ground is not paid twice)."""
        return self._progress

    @property
    def cycles_completed(self) -> int:
        """Whole cycles finished since reset (back above the supply point)."""
        return self.planner.goals_completed // len(self.task.segments)

    @property
    def is_stopped(self) -> bool:
        """At standstill because of a stop (speed 0, protective stop or planner fault)."""
        return self.planner.is_stopped

    @property
    def in_protective_stop(self) -> bool:
        return self.planner.mode is Mode.PROTECTIVE_STOP

    @property
    def protective_stop_remaining(self) -> float:
        """Seconds of protective hold left after standstill (0 when not in a protective stop)."""
        return self.planner.status.protective_hold_left

    @property
    def status(self) -> PlannerStatus:
        return self.planner.status

    @property
    def planner_status(self) -> str:
        """"ok", or the ruckig error the planner is stopped after (fault mode)."""
        status = self.planner.status
        return status.last_error if status.mode is Mode.FAULT else "ok"

    @property
    def q(self) -> np.ndarray:
        return self.planner.q

    @property
    def qd(self) -> np.ndarray:
        return self.planner.qd

    @property
    def qdd(self) -> np.ndarray:
        return self.planner.qdd

    @property
    def time(self) -> float:
        return self.planner.time


__all__ = ["PickPlaceTask", "RobotProgram", "Segment", "TaskConfig", "TaskPhase", "Waypoint"]
