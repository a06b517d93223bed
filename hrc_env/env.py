"""``CHICO-HRC-v0``: a KUKA iiwa 14 loads a bay while a recorded human operator works beside it.

The env is thin glue: motion sources, the MuJoCo scene, the ruckig robot program, the safety
layer and the forecaster each live in their own module; this one wires one 40 ms step of them
together and speaks Gymnasium.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hrc_env import motion as motion_sources
from hrc_env.config import EnvConfig
from hrc_env.contact import ContactConfig, assess_contact
from hrc_env.errors import ActionError, MotionError
from hrc_env.geometry import (
    PairwiseDistance,
    capsule_axes,
    closest_capsule_pairs,
    stack_batch,
)
from hrc_env.operator import OperatorPlayback
from hrc_env.profiling import StageClock
from hrc_env.robot import JOINT_RANGE, MAX_VELOCITY, Iiwa14
from hrc_env.sensor import Sensor, SensorConfig
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, NUM_JOINTS, limb_segments

#: Joint speed (rad/s) above which the robot counts as moving at a collision.
_MOVING_SPEED = 0.01
#: Time-to-collision observation when no collision is forecast within the horizon.
_TTC_NONE = -1.0
#: Bound on operator coordinates in the robot base frame (m); forecasts are clipped to it.
_POSITION_BOUND = 10.0
#: Separation observations are capped here (m): "far"; also the forecast one before any forecast.
_SEPARATION_NONE = 5.0


class ChicoHRCEnv(gym.Env):
    """A cobot cycle beside a human operator, with optional forecast-based safety.

    ## Description
    A KUKA LBR iiwa 14 R820 on the CHICO workbench (0.9 m x 0.6 m) runs a scripted, cyclic
    pick-and-place that loads a bay inside the operator's reach. A recorded or generated
    operator (15 CHICO joints at 25 fps, shown as capsule limbs) is replayed beside it. The
    agent chooses how fast the robot runs its cycle; collisions (any limb capsule touching any
    robot capsule) trigger the iiwa's protective stop: the robot halts for 1 s before resuming.
    With ``safety="forecast"`` a pose forecaster predicts the operator's next second once per
    step, and a shield decides the next step's motion from it: by default the verified
    failsafe shield (:mod:`hrc_env.safety.failsafe`: the requested motion runs one more step
    only if a jerk-limited brake from where it leads stays clear of the forecast operator,
    inflated by calibrated margins; otherwise the fastest clear slowdown, a stop, or backing off
    along the robot's path), or with ``ShieldConfig(kind="threshold")`` the paper's detector
    threshold (slow or stop on a forecast within 13 cm). A shield can only slow the robot or
    back it off, never speed it up.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``.

    | index | meaning | min | max | unit |
    |---|---|---|---|---|
    | 0 | speed command for the cycle (``action_mode="reverse"``, the default): 1 = full speed, 0 = jerk-limited stop, ``a < 0`` = back off along the robot's own executed path at ``|a|`` of the nominal velocity limits (yielding; -1 = as fast as forward). ``action_mode="forward"`` (older policies): speed scale ``(a + 1) / 2``, -1 stops, no backing off | -1 | 1 | - |

    Out-of-range actions are clipped; a NaN (or infinite) action is treated as a stop and
    flagged in ``info["invalid_action"]``. An action that is not one real number (a string, a
    complex number, a bool, an object, several values) raises
    :class:`~hrc_env.errors.ActionError` (a ``ValueError``).

    ## Observation Space
    ``Box(low, high, (n,), float32)`` with physical bounds: n = 469 for ``safety="none"``/``"ssm"``/``"pfl"`` and 1596 for
    ``"forecast"``. ``env.unwrapped.observation_structure`` maps names to slices.

    | slice | name | meaning | unit |
    |---|---|---|---|
    | 0:7 | robot_q | joint positions | rad |
    | 7:14 | robot_qd | joint velocities | rad/s |
    | 14:16 | task_phase | sin, cos of 2 pi x cycle progress | - |
    | 16:17 | speed_scale | speed scale the robot executed last step (negative: backing off; 0 in ``action_mode="forward"``) | - |
    | 17:18 | protective_stop | seconds left in the protective stop | s |
    | 18:468 | operator_history | last 10 operator frames x 15 joints x xyz, oldest first, in the robot base frame, as the sensor delivers them (see Sensor) | m |
    | 468:469 | min_separation | current minimum human-robot capsule distance (negative: overlap) | m |
    | 469:1594 | forecast | (forecast only) next 25 frames x 15 joints x xyz, robot base frame | m |
    | 1594:1595 | time_to_collision | (forecast only) forecast time to collision against the plan in force, -1 if none within 1 s | s |
    | 1595:1596 | forecast_min_separation | (forecast only) minimum forecast separation from the plan in force over 1 s | m |

    The forecast is made after each step's physics from the history ending at the current
    frame, so its first frame is the next operator frame; the same forecast drives the next
    step's shield decision.

    ## Rewards
    ``reward = progress - time_penalty - cost_weight * cost``: progress pays ``reward_per_cycle``
    spread over the cycle's phase (1 per completed pick-and-place by default), the time penalty
    (0.001 per step) makes idling cost, and ``cost_weight`` (default 0) folds the safety cost
    in. The terms are in ``info`` (``reward_progress``, ``reward_time``, ``reward_cost``) and sum
    exactly to the reward.

    ## Cost
    ``info["cost"] = cost_contact + near_contact_cost * cost_near`` (safety-gymnasium
    convention): ``cost_contact`` is 1 on a step in contact, ``cost_near`` is 1 on a step with a
    separation below ``near_contact_distance`` (0.10 m) but no contact. With
    ``RewardConfig(cost_moving_only=True)`` the cost is 0 while the robot stands still. With
    ``RewardConfig(no_clear_plan_cost=c)`` a step on which the verified shield found no clear
    plan (``cost_no_clear``: ``safety_clearance_m < 0``) adds ``c``.

    ## Starting State
    The robot rests at the cycle's home configuration; the operator motion starts at its 10th
    frame so that a full 0.4 s history exists. A :class:`~hrc_env.motion.Motion` at another frame
    rate than the env's 25 fps is linearly resampled to it at reset (a frame is valid where both
    source frames around it are), so it plays at its recorded speed. Motion and procedural seeds come from the reset
    seed, so ``reset(seed=s)`` is deterministic.

    ## Episode End
    ``terminated`` is always False: a collision does not end the episode (the robot stops and
    resumes, as the real cell does), so a collision is never hidden by an ending. ``truncated``
    is True when the operator motion runs out of frames, or after ``max_episode_steps`` (1500
    steps = 60 s, set at registration, applied by Gymnasium's TimeLimit).

    ## Operator
    The clip plays one frame per step. Procedural operators take turns with the robot at the
    bay: by default (``operator={"turn_taking": "reactive"}``, :mod:`hrc_env.operator`) a
    patient operator about to reach into the bay waits, standing still, while the real robot's
    tool is there or is planned to be there before the hand arrives, so a robot that runs late
    is waited for. ``"scripted"`` plays the clips as generated, paced to the robot's nominal
    cycle (the benchmark before reactive operators). Recorded clips play unchanged.

    ## Sensor
    ``sensor={"latency_s": ..., "noise_m": ..., "dropout": ..., "offset_m": ...,
    "occlusion": ..., "occlusion_s": ...}`` (:class:`hrc_env.sensor.SensorConfig`, default
    exact) puts a model of the operator sensor between the played frames and the robot: the
    newest frame it has is ``ceil(latency_s / frame_dt)`` frames old, each joint of each frame
    carries Gaussian noise, a lost frame repeats the last delivered one, each joint carries one
    offset per episode, and a hidden joint keeps its last delivered position. The
    observed ``operator_history``, the forecast and every safety layer see the sensed frames;
    contacts, separations, costs and the oracle's future use the true body. The sensor says
    which frames and joints it lost, and the forecast shield puts them back before it forecasts
    (``ShieldConfig.lost_frames``).

    ## Info
    | key | meaning |
    |---|---|
    | cost, cost_contact, cost_near, cost_no_clear | safety cost of the step (see Cost) |
    | min_separation_m | exact minimum limb x link capsule distance (m) |
    | collision | True if in contact this step |
    | collisions | collision events so far: contact onsets more than ``protective_stop_s`` after the previous contact |
    | moving_collisions | the collisions at which the touching robot part was moving (a joint between the base and that link faster than 0.01 rad/s; the fixed base never counts); ISO/TS 15066 SSM permits contact only with a stopped robot |
    | contact_energy_j, contact_limit_j | on a contact onset (limb and robot touch, untouched the step before): energy 1/2 mu v^2 the contact transfers (ISO/TS 15066 Annex A: relative speed along the contact normal, robot effective mass from MuJoCo's Jacobian and mass matrix) and the region's permissible energy (J); 0 on other steps |
    | contact_region, contact_clamped, contact_speed_mps | on a contact onset: body region touched (``hrc_env.contact.REGION_NAMES``), whether the limb is clamped (against the bench or a second link: quasi-static limit), closing speed (m/s); "", False, 0 on other steps |
    | pfl_violation | True on a contact onset whose energy exceeds its region's limit |
    | pfl_violations | collision events with at least one such onset so far (ISO/TS 15066 PFL) |
    | contact_robot_energy_j, pfl_robot_violations | on an onset, the energy of the robot's own speed along the normal (the limb at rest; 0 otherwise), and the collision events in which that alone exceeded the limit: the violations a controller can avoid |
    | closest_limb, closest_link | names of the closest limb and robot capsule |
    | cycles_completed | pick-and-place cycles done |
    | cycle_progress | cycles done as a real number: completed cycles plus the fraction of the current one (never decreases; a back-off is not paid twice) |
    | speed_command, speed_scale | agent's speed command and the speed executed after safety |
    | protective_stop | True while the protective stop holds the robot |
    | forecast_alarm, time_to_collision_s | (forecast) detector verdict, TTC (inf if none) |
    | safety_interventions, time_stopped_s | shield interventions so far; time spent stopped (s) |
    | safety_mode | shield's mode this step: "nominal", "slow", "stop" or "retreat" (backing off along the robot's path; verified shield) |
    | safety_speed, safety_clearance_m, safety_margin_m | (forecast) the shield's speed scale (cap, or back-off speed), the verified clearance of the chosen plan (m; inf for the threshold shield), and the largest calibrated limb margin at the horizon's end (m) |
    | safety_pfl_passes | (forecast, ``ShieldConfig(contact="pfl")``) decisions so far whose chosen plan had a moving-frame forecast contact that counted as clear under the PFL limits |
    | reward_progress, reward_time, reward_cost | the reward terms |
    | planner_status | "ok" or the ruckig error the planner fell back from |
    | invalid_action | True if the action was NaN or infinite (the robot then stops) |
    | motion | spec of the operator motion, frame | its current frame index |
    | operator_waiting | True while the operator holds still at a turn, waiting for the robot to leave the bay |

    ## Arguments
    Every field of :class:`hrc_env.config.EnvConfig` is a keyword of ``gym.make``: ``motion``
    (spec, Motion, or list), ``safety`` ("none" | "ssm" | "pfl" | "forecast"), ``forecaster``
    ("sesgcn" | "sts" | "zero_velocity" | "const_velocity" | "oracle" or an object with
    ``predict``), ``frame_dt``, ``substeps``, ``history``, ``horizon``, ``protective_stop_s``,
    ``workcell``, ``reward`` and the nested ``scene``, ``task``, ``planner``, ``detector``,
    ``shield``, ``ssm``, ``pfl``, ``contact``, ``operator``, ``sensor`` configs; plus ``render_mode``
    ("rgb_array" | "human").

    ## Version History
    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        from hrc_env.scene import Scene
        from hrc_env.task import RobotProgram

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.config = cfg = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        self.scene = Scene(cfg.workcell, cfg.scene)
        self.robot: Iiwa14 = self.scene.robot  # one kinematic model for scene, plan and detector
        self.program = RobotProgram(
            robot=self.robot, task_config=cfg.task, planner_config=cfg.planner, workcell=cfg.workcell
        )
        self._base = cfg.workcell.robot_base_transform()
        self._contact_config = cfg.contact if cfg.contact is not None else ContactConfig()
        self._dynamics = None  # RobotDynamics, built on first use (contact onsets, PFL)
        self.safety = _make_safety(cfg, self.robot, self.program, self.robot_dynamics)
        self._signed = cfg.action_mode == "reverse"
        self.operator = OperatorPlayback(cfg.operator, cfg.frame_dt)
        self.sensor = Sensor(cfg.sensor or SensorConfig(), cfg.frame_dt, cfg.history)
        bay = self.program.task.waypoints["bay"].position
        self._bay = (np.asarray(bay[:2], dtype=float), cfg.workcell.table_top)
        self._build_spaces()
        self.clock = StageClock()  # per-stage timing for `chico-hrc bench env`; off by default
        self._viewer = None
        self._motion_cache: dict[str, motion_sources.Motion] = {}
        self.motion: motion_sources.Motion | None = None
        self._prepared = None  # (action, step result) held by a batched step

    def __getstate__(self) -> dict:
        # Pickling and deep copies carry the whole simulation state; the viewer window stays.
        state = self.__dict__.copy()
        state["_viewer"] = None
        return state

    # ------------------------------------------------------------------ spaces
    def _build_spaces(self) -> None:
        cfg = self.config
        reach = _POSITION_BOUND
        horizon_s = cfg.horizon * cfg.frame_dt
        # (name, size, low, high): generous physical bounds, so that every reachable value is in
        # the space and learners get a scale hint.
        layout = [
            ("robot_q", 7, 1.05 * JOINT_RANGE[:, 0], 1.05 * JOINT_RANGE[:, 1]),
            ("robot_qd", 7, -2.0 * MAX_VELOCITY, 2.0 * MAX_VELOCITY),
            ("task_phase", 2, -1.0, 1.0),
            ("speed_scale", 1, -1.0 if self._signed else 0.0, 1.0),
            ("protective_stop", 1, 0.0, cfg.protective_stop_s),
            ("operator_history", cfg.history * NUM_JOINTS * 3, -reach, reach),
            ("min_separation", 1, -1.0, _SEPARATION_NONE),
        ]
        if cfg.safety == "forecast":
            layout += [
                ("forecast", cfg.horizon * NUM_JOINTS * 3, -reach, reach),
                ("time_to_collision", 1, _TTC_NONE, horizon_s),
                ("forecast_min_separation", 1, -1.0, _SEPARATION_NONE),
            ]
        self.observation_structure: dict[str, slice] = {}
        lows, highs, start = [], [], 0
        for name, size, low, high in layout:
            self.observation_structure[name] = slice(start, start + size)
            lows.append(np.broadcast_to(low, (size,)))
            highs.append(np.broadcast_to(high, (size,)))
            start += size
        self.observation_space = spaces.Box(
            np.concatenate(lows).astype(np.float32), np.concatenate(highs).astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    # ------------------------------------------------------------------ reset / step
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._prepared = None
        options = options or {}
        # One env step is one frame: a motion at another rate is resampled to the env's.
        motion = self._draw_motion(options.get("motion"))
        self.motion = motion.resampled(1.0 / self.config.frame_dt)
        if self.motion.num_frames < self.config.min_motion_frames:
            raise _too_short(self.motion, self.config.history)
        self.operator.reset(self.motion, self.config.history - 1)
        if not self.sensor.exact:  # its own stream, so an exact sensor changes no other draw
            rng = np.random.default_rng(int(self.np_random.integers(2**63)))
            self.sensor.reset(self.operator.past(self.config.history), rng)
        self.program.reset()
        self.scene.reset(self.program.q)
        self._inp = self._safety_input()
        self.safety.reset(self._inp)
        self.safety.observe(self._inp)
        self._speed = 0.0
        self._no_clear_plan = False
        self._collisions = 0
        self._moving_collisions = 0
        self._pfl_violations = 0
        self._pfl_robot_violations = 0
        self._event_violated = False
        self._event_robot_violated = False
        self._onset = None
        self._time_since_contact = np.inf
        self._time_stopped = 0.0
        self._last_phase = self.program.cycle_progress
        self._separation = self._measure_separation()
        if self.render_mode is not None:
            self.scene.set_operator(self.operator.now())
        return self._observation(), self._info(reward_terms=None, speed_command=0.0)

    def step(self, action):
        # A step in a batch of envs (hrc_env.vector) was computed already: return its result.
        if self._prepared is not None:
            return self._take_prepared(action)
        clock = self.clock
        clock.start()
        speed_command, invalid = self.speed_command(action)
        # The layer decides on the forecast made after the previous step's physics (the one
        # the agent observed); the program executes the command: the shield can only slow
        # the robot or back it off, never speed it up.
        # The state has not changed since that forecast: its input, with the request added.
        command = self.safety.decide(self.decision_input(speed_command))
        self.act(command, speed_command)
        self._separation = self._measure_separation()
        clock.lap("separation")
        self._inp = self._safety_input()
        self.safety.observe(self._inp)  # one forecast per step, after physics
        clock.lap("forecast")
        return self.finish_step(speed_command, invalid)

    # ------------------------------------------------------------------ phases of a step
    # ``step`` is decide -> act -> separation -> observe -> finish_step. A vector env
    # (:mod:`hrc_env.vector`) calls the same phases for all its envs, batching the shield's
    # geometry, the separation and the forecast across them, so both give the same episodes.
    def speed_command(self, action) -> tuple[float, bool]:
        """The agent's speed command for ``action`` and whether the action was invalid (NaN)."""
        return _speed_from_action(action, self.config.action_mode)

    def decision_input(self, speed_command: float):
        """The safety input of this step's decision: the post-physics input of the previous
        step (the state has not changed since), with the agent's request added."""
        return replace(self._inp, requested=speed_command)

    def act(self, command, speed_command: float) -> None:
        """Execute the safety ``command`` for the request, advance the planner and the physics
        by one frame, and move the operator to the next frame."""
        cfg, clock = self.config, self.clock
        self._speed, planner_speed = self._execute(command, speed_command)
        self._no_clear_plan = bool(command.clearance < 0.0)
        clock.lap("safety")
        reference = self.program.advance(planner_speed, cfg.substeps)
        clock.lap("planner")
        self.scene.follow(reference.q, reference.qd)  # one servo target per 2 ms substep
        clock.lap("physics")
        self.operator.advance(self.robot_in_bay)
        if not self.sensor.exact:
            self.sensor.record(self.operator.now())

    def finish_step(self, speed_command: float, invalid: bool):
        """Contact bookkeeping, reward, observation and info of the step (after ``observe``)."""
        contact = self._register_contact()
        terms = self._reward_terms(contact)
        reward = terms["reward_progress"] + terms["reward_time"] + terms["reward_cost"]
        truncated = self.operator.finished
        if self.render_mode is not None:
            self.scene.set_operator(self.operator.now())
        info = self._info(terms, speed_command)
        info["invalid_action"] = invalid
        obs = self._observation()
        self.clock.lap("observation_info")
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), False, bool(truncated), info

    def prepare_result(self, action, result) -> None:
        """Hold ``result`` (computed in a batch for ``action``) for the next ``step(action)``,
        so that wrappers around this env see an ordinary step."""
        self._prepared = (action, result)

    def _take_prepared(self, action):
        prepared_action, result = self._prepared
        self._prepared = None
        if action is not prepared_action and not np.array_equal(
                np.asarray(action), np.asarray(prepared_action), equal_nan=True):
            raise ActionError(f"a wrapper changed the action of a batched step from "
                              f"{_short_repr(prepared_action)} to {_short_repr(action)}; batched "
                              f"stepping (hrc_env.vector) needs wrappers that keep actions")
        return result

    # ------------------------------------------------------------------ pieces of a step
    def _draw_motion(self, override) -> motion_sources.Motion:
        """Pick this episode's operator from the configured list (seeded by the env RNG)."""
        candidates = (override,) if override is not None else self.config.motion
        spec = candidates[int(self.np_random.integers(len(candidates)))]
        if isinstance(spec, motion_sources.Motion):
            return spec
        if spec.startswith("procedural:"):  # generated in ~10 ms for this env's cell: not cached
            from hrc_env.motion import procedural

            if spec.count(":") == 1:
                spec = f"{spec}:{int(self.np_random.integers(2**31 - 1))}"
            action, seed = procedural.parse_argument(spec.partition(":")[2])
            return procedural.generate(action, seed, workcell=self.config.workcell)
        if spec not in self._motion_cache:  # recorded files are read once per env
            self._motion_cache[spec] = motion_sources.load(spec)
        return self._motion_cache[spec]

    def _execute(self, command, requested: float) -> tuple[float, float]:
        """Hand the safety command to the robot program. Returns the speed scale executed
        (negative while backing off in ``action_mode="reverse"``; 0 in ``"forward"``) and the
        planner's speed scale for the step."""
        if command.mode == "retreat":  # the safety layer's own back-off
            self.program.retreat(command.retreat_q, command.speed_cap)
            return (-command.speed_cap if self._signed else 0.0), command.speed_cap
        if requested < 0.0:  # the agent backs off; a layer's cap bounds its speed too
            speed = min(-requested, command.speed_cap)
            if speed >= self.program.planner.config.min_speed_scale and \
                    self.program.reverse(speed):
                return -speed, speed
            requested = 0.0  # nothing left to retrace, or too slow to move: brake
        speed = min(requested, command.speed_cap)
        if self.program.retreating and speed > 0.0:
            self.program.set_speed(speed)  # the new speed first: no replan at the back-off's
            self.program.cancel_retreat()
        return speed, speed

    def _safety_input(self):
        """What the safety layer sees of the state now (``requested`` added at decision)."""
        from hrc_env.safety.layer import SafetyInput

        q, qd = self.robot_state()
        past = self.operator_past().copy()  # a copy: no layer or forecaster edits the motion
        past.setflags(write=False)
        future = self.operator_future() if self.safety.needs_future else None
        delivered = None
        if self.sensor.config.dropout or self.sensor.config.occlusion:  # what it lost
            delivered = self.sensor.delivered(self.config.history)  # a new array
            delivered.setflags(write=False)
        return SafetyInput(past, q, qd, None, future, delivered)

    def operator_past(self) -> np.ndarray:
        """``(history, 15, 3)`` operator frames up to now as the robot sees them, through the
        sensor (world frame, m)."""
        if self.sensor.exact:
            return self.operator.past(self.config.history)
        return self.sensor.past(self.config.history)

    def operator_now(self) -> np.ndarray:
        """``(15, 3)`` the operator's current frame (world frame, m)."""
        return self.operator.now()

    def robot_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions (rad) and velocities (rad/s) of the simulated robot."""
        return self.scene.robot_q, self.scene.robot_qd

    def robot_dynamics(self):
        """The robot's :class:`hrc_env.contact.RobotDynamics` (Jacobians, effective masses) on
        the scene's model, with its own MuJoCo data."""
        if self._dynamics is None:
            from hrc_env.contact import RobotDynamics

            self._dynamics = RobotDynamics.from_scene(self.scene)
        return self._dynamics

    def robot_in_bay(self, start_s: float, end_s: float) -> bool:
        """Whether the robot's tool point is in the bay (``OperatorConfig.bay_radius`` of the
        place point, below ``bay_height``) at any of 5 times of its plan from ``start_s`` to
        ``end_s`` s ahead: what a reactive operator checks before reaching there."""
        op = self.operator.config
        times = np.linspace(start_s, end_s, 5)
        tool = self.robot.flange_pose(self.program.preview(times))[:, :3, 3]
        xy, top = self._bay
        near = np.linalg.norm(tool[:, :2] - xy, axis=1) <= op.bay_radius
        return bool(np.any(near & (tool[:, 2] <= top + op.bay_height)))

    def operator_future(self) -> np.ndarray:
        """``(horizon, 15, 3)`` true future frames (the oracle), repeating the last frame; the
        held frame while the operator waits (:meth:`hrc_env.operator.OperatorPlayback.future`)."""
        return self.operator.future(self.config.horizon)

    def _measure_separation(self):
        """Exact minimum over all limb x robot-link capsule pairs, from the simulated joints."""
        return measure_separations([self])[0]

    def separation_capsules(self) -> tuple[np.ndarray, np.ndarray]:
        """``(17, 2, 3)`` operator limb and ``(K, 2, 3)`` robot capsule end points now (world
        frame, m): the pairs of :meth:`_measure_separation`."""
        return limb_segments(self.operator.now()), self.scene.robot_capsules()

    def _robot_moving(self) -> bool:
        """Whether any joint turns faster than ``_MOVING_SPEED`` (a "moving" robot for collision
        counts and the moving-only cost)."""
        return bool(np.max(np.abs(self.scene.robot_qd)) > _MOVING_SPEED)

    def _contact_moving(self) -> bool:
        """Whether the robot capsule of the closest (touching) pair moves: some joint between the
        base and that capsule's link turns faster than ``_MOVING_SPEED``. The base capsule never
        moves, so an operator leaning on the base while the arm moves elsewhere is contact with
        a stopped robot part, not a collision the robot's motion causes."""
        frame = self.robot.capsules[int(self._separation.index_b)].frame
        return frame > 0 and bool(np.max(np.abs(self.scene.robot_qd[:frame])) > _MOVING_SPEED)

    def _register_contact(self) -> bool:
        """Contact bookkeeping after the robot moved: protective stop, collision events, time
        stopped. Returns whether limb and robot capsules touch now."""
        cfg = self.config
        contact = bool(self._separation.distance <= 0.0)
        self._onset = None
        if contact:
            # One collision event per contact episode: touches within the protective stop's
            # hold of an earlier one (a limb resting on the stopped arm) are the same event.
            if self._time_since_contact > cfg.protective_stop_s:
                self._collisions += 1
                self._event_violated = self._event_robot_violated = False
                # ISO/TS 15066 SSM allows contact only with a stopped robot: count the contacts
                # with a moving robot part.
                if self._contact_moving():
                    self._moving_collisions += 1
            if self._time_since_contact > 0.0:  # a contact onset: measure it (PFL)
                self._onset = self._assess_contact()
                if self._onset.violation and not self._event_violated:
                    self._pfl_violations += 1
                    self._event_violated = True
                if self._onset.robot_violation and not self._event_robot_violated:
                    self._pfl_robot_violations += 1
                    self._event_robot_violated = True
            self._time_since_contact = 0.0
            self.program.protective_stop(cfg.protective_stop_s)
        else:
            self._time_since_contact += cfg.frame_dt
        if self._speed == 0.0 or self.program.in_protective_stop:
            self._time_stopped += cfg.frame_dt
        return contact

    def _assess_contact(self):
        """ISO/TS 15066 measurement of the touching limb x link pair (on onsets only)."""
        sep = self._separation
        limb, link = int(sep.index_a), int(sep.index_b)
        now, before = self.operator.now(), self.operator.now(back=1)
        return assess_contact(
            limb_segments(now)[limb], limb_segments(before)[limb],
            limb, self.scene.robot_capsules(), self.robot.capsule_radii, link,
            self.scene.robot_q, self.scene.robot_qd, self.robot_dynamics(), self.config.frame_dt,
            self._contact_config, self.config.workcell)

    def _reward_terms(self, contact: bool) -> dict[str, float]:
        rc = self.config.reward
        progress = self.program.cycle_progress
        delta = progress - self._last_phase
        self._last_phase = progress
        cost_contact = float(contact)
        cost_near = float((not contact) and self._separation.distance < rc.near_contact_distance)
        cost_no_clear = float(self._no_clear_plan)
        cost = cost_contact + rc.near_contact_cost * cost_near \
            + rc.no_clear_plan_cost * cost_no_clear
        if rc.cost_moving_only and not self._robot_moving():
            cost = 0.0
        return {
            "reward_progress": rc.reward_per_cycle * float(delta),
            "reward_time": -rc.time_penalty,
            "reward_cost": -rc.cost_weight * cost,
            "cost": cost,
            "cost_contact": cost_contact,
            "cost_near": cost_near,
            "cost_no_clear": cost_no_clear,
        }

    def _observation(self) -> np.ndarray:
        cfg = self.config
        rot, origin = self._base[:3, :3], self._base[:3, 3]
        to_base = lambda p: (p - origin) @ rot  # noqa: E731  world -> robot base frame
        phase = 2.0 * np.pi * (self.program.cycle_progress % 1.0)
        parts = [
            self.scene.robot_q, self.scene.robot_qd, [np.sin(phase), np.cos(phase)],
            [self._speed], [self.program.protective_stop_remaining],
            np.clip(to_base(self.operator_past()), -_POSITION_BOUND, _POSITION_BOUND).ravel(),
            [min(self._separation.distance, _SEPARATION_NONE)],
        ]
        if cfg.safety == "forecast":
            det = self.safety.last_detection
            forecast = self.safety.last_forecast
            if forecast is None:  # before the first step, or after a rejected forecast
                forecast = self.operator_past()[-1:].repeat(cfg.horizon, axis=0)
            ttc = det.time_to_collision if det is not None and det.alarm else _TTC_NONE
            forecast = np.clip(to_base(forecast), -_POSITION_BOUND, _POSITION_BOUND)
            parts += [forecast.ravel(), [ttc],
                      [min(det.min_separation, _SEPARATION_NONE) if det is not None
                       else _SEPARATION_NONE]]
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts]).astype(np.float32)

    def _info(self, reward_terms, speed_command: float) -> dict[str, Any]:
        sep = self._separation
        info: dict[str, Any] = dict(reward_terms or {
            "reward_progress": 0.0, "reward_time": 0.0, "reward_cost": 0.0,
            "cost": 0.0, "cost_contact": 0.0, "cost_near": 0.0, "cost_no_clear": 0.0,
        })
        info.update(
            min_separation_m=float(sep.distance),
            collision=bool(sep.distance <= 0.0),
            collisions=self._collisions,
            moving_collisions=self._moving_collisions,
            pfl_violations=self._pfl_violations,
            pfl_robot_violations=self._pfl_robot_violations,
            closest_limb=LIMB_NAMES[int(sep.index_a)],
            closest_link=self.robot.capsule_names[int(sep.index_b)],
            cycles_completed=int(self.program.cycles_completed),
            cycle_progress=float(self.program.cycle_progress),
            speed_command=float(speed_command),
            speed_scale=float(self._speed),
            protective_stop=bool(self.program.in_protective_stop),
            time_stopped_s=float(self._time_stopped),
            planner_status=self.program.planner_status,
            motion=self.motion.source,
            frame=self.operator.frame,
            operator_waiting=self.operator.waiting,
            invalid_action=False,
        )
        onset = self._onset
        info.update(
            contact_energy_j=float(onset.energy) if onset else 0.0,
            contact_limit_j=float(onset.limit) if onset else 0.0,
            contact_region=onset.region if onset else "",
            contact_clamped=bool(onset.clamped) if onset else False,
            contact_speed_mps=float(onset.closing_speed) if onset else 0.0,
            contact_robot_energy_j=float(onset.robot_energy) if onset else 0.0,
            pfl_violation=bool(onset.violation) if onset else False,
        )
        info.update(self.safety.info())
        return info

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.render_mode == "rgb_array":
            return self.scene.render()
        if self._viewer is None:
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(self.scene.model, self.scene.data)
        self._viewer.sync()
        return None

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.scene.close()


# ---------------------------------------------------------------------- helpers
def _too_short(motion, history: int) -> MotionError:
    return MotionError(
        f"motion {motion.source!r} has {motion.num_frames} frames; the env needs at least "
        f"{history + 1} (a {history}-frame history and one step)"
    )


#: numpy dtype kinds that are real numbers: float, signed and unsigned int (not bool, complex,
#: strings or objects).
_REAL_KINDS = frozenset("fiu")


def _speed_from_action(action, mode: str = "reverse") -> tuple[float, bool]:
    """Map an action to the speed command: for ``EnvConfig.action_mode`` ``"reverse"`` the
    clipped action itself in [-1, 1] (negative: back off), for ``"forward"`` ``(a + 1) / 2`` in
    [0, 1]; NaN (or inf) means stop.

    Raises:
        ActionError: the action is not one real number (strings, complex numbers, bools,
            objects or more than one value are refused rather than coerced).
    """
    if type(action) is not np.ndarray:  # the fast path is a float array (what SB3 sends)
        if type(action) is float or type(action) is int:
            action = np.float64(action)
        try:
            action = np.asarray(action)
        except Exception as err:  # noqa: BLE001 - an arbitrary object the user passed
            raise ActionError(f"action must be one real number, got {type(action).__name__}: "
                              f"{err}") from None
    if action.dtype.kind not in _REAL_KINDS:
        raise ActionError(f"action must be a real number, got dtype {action.dtype} "
                          f"({_short_repr(action)})")
    if action.size != 1:
        raise ActionError(f"action must have shape (1,), got {action.shape}")
    value = float(action.item())
    if not math.isfinite(value):
        return 0.0, True
    value = min(max(value, -1.0), 1.0)
    return (value if mode == "reverse" else (value + 1.0) / 2.0), False


def _short_repr(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def measure_separations(envs) -> list:
    """The exact separation (``PairwiseDistance`` with 0-d fields) of each env, in one distance
    call for all of them (the envs share one robot geometry)."""
    limbs, links = zip(*(env.separation_capsules() for env in envs))
    dist, pair = closest_capsule_pairs(capsule_axes(stack_batch(limbs)), LIMB_RADII,
                                       capsule_axes(stack_batch(links)),
                                       envs[0].robot.capsule_radii)
    nk = len(envs[0].robot.capsule_radii)
    return [PairwiseDistance(np.asarray(dist[i]), np.asarray(pair[i] // nk),
                             np.asarray(pair[i] % nk)) for i in range(len(envs))]


def _make_safety(cfg: EnvConfig, robot: Iiwa14, program, dynamics):
    from hrc_env.safety.layer import make_safety_layer

    return make_safety_layer(cfg, robot, program, dynamics)

