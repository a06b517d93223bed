"""The keyframe mini-language action scripts are written in (:class:`Script`): moves of
either hand to world points or rest poses, dwells, waits with fidgets and glances, turn-taking
with the robot at the bay.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.motion.procedural.body import Body
from hrc_env.motion.procedural.config import ProceduralConfig
from hrc_env.motion.procedural.constants import (
    APPROACH_HEIGHT,
    CH,
    FIDGET,
    FIDGET_EVERY,
    GLANCE_FRACTION,
    GLANCE_P,
    HANDS_ON_BENCH_P,
    HEAD_YAW_MAX,
    LEFT_HAND_P,
    MIN_MOVE,
    TRUNK_CHANNELS,
)
from hrc_env.motion.procedural.sites import Sites

_KEEP = object()


@dataclass(frozen=True)
class Rest:
    """A wrist at its ready pose (which follows the trunk), moved by ``offset`` (fwd, left, up)."""

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


AT_REST = Rest()


#: Turn-taking: seconds from the decision to the hand's arrival at the bay; the safety margin
#: (s) before the robot's busy window; the operator's reaction after the robot leaves (s).
TURN_LEAD = 0.6
TURN_MARGIN = 0.4
TURN_REACTION = (0.2, 0.8)


class Script:
    """Accumulates keyframes: wrist targets (world points or :class:`Rest`), trunk overrides.

    ``move`` reaches the new state after a duration from the movement time law (unless given),
    then dwells ``hold`` seconds there. The hands come to a stop at every keyframe (min-jerk).
    """

    def __init__(self, body: Body, sites: Sites, cfg: ProceduralConfig,
                 rng: np.random.Generator, tempo: float, start: float, robot: np.ndarray):
        self.body, self.sites, self.cfg, self.rng, self.tempo = body, sites, cfg, rng, tempo
        self.end = cfg.duration
        self.t = start
        self.times: list[float] = [start]
        self.hands: list[tuple] = [(AT_REST, AT_REST)]
        self.trunk: list[dict] = [{}]
        self.rest_estimate = body.upright_rest()
        c, sn = np.cos(body.yaw), np.sin(body.yaw)
        self._to_world = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        self._robot_azimuth = float(body.azimuth(robot))
        self.turns: list[tuple[float, float]] = []
        """(time, lead) of every bay pick that takes its turn: the instant (s) the operator
        decides to reach, after any wait for the nominal robot, and the hand's lead (s)."""
        self.impatient: list[tuple[float, float]] = []
        """(time, lead) of every bay pick that does not wait (``impatience``)."""

    def _pos(self, target, side: int) -> np.ndarray:
        """Approximate world position of a target (rest poses as if standing upright)."""
        if isinstance(target, Rest):
            return self.rest_estimate[side] + self._to_world @ target.offset
        return target

    def move(self, right=_KEEP, left=_KEEP, duration: float | None = None, hold: float = 0.0,
             speed: float = 1.0, at_least: float = 0.0, **trunk: float) -> None:
        """Move the given hands (others keep their target), with trunk channel overrides."""
        prev_r, prev_l = self.hands[-1]
        new_r = prev_r if right is _KEEP else right
        new_l = prev_l if left is _KEEP else left
        if duration is None:
            travel = max(np.linalg.norm(self._pos(new_r, 0) - self._pos(prev_r, 0)),
                         np.linalg.norm(self._pos(new_l, 1) - self._pos(prev_l, 1)))
            law = self.cfg.reach_time_base + self.cfg.reach_time_per_metre * travel
            duration = max(at_least, law / (self.tempo * speed))
        for step in (max(duration, MIN_MOVE), hold):
            if step > 0:
                self.t += step
                self.times.append(self.t)
                self.hands.append((new_r, new_l))
                self.trunk.append(dict(trunk))

    def dwell(self, span: tuple[float, float]) -> float:
        """A tempo-scaled random dwell time drawn from ``span`` (s)."""
        return float(self.rng.uniform(*span)) / self.tempo

    def scatter(self, point: np.ndarray, radius: float) -> np.ndarray:
        """``point`` moved by up to ``radius`` in the horizontal plane."""
        r, a = radius * np.sqrt(self.rng.uniform()), self.rng.uniform(0, 2 * np.pi)
        return point + np.array([r * np.cos(a), r * np.sin(a), 0.0])

    def hand(self) -> str:
        """Which hand does the next one-handed pick and place (mostly the right)."""
        return "left" if self.rng.uniform() < LEFT_HAND_P else "right"

    def pick(self, nominal: np.ndarray) -> np.ndarray:
        """``nominal``, or with ``workspace_reach_fraction`` a point right in front of the robot."""
        if self.rng.uniform() < self.cfg.workspace_reach_fraction:
            return self.sites.robot_zone_point(self.rng)
        return nominal

    def take_turn(self, lead: float = TURN_LEAD) -> None:
        """Before a bay pick: wait until the robot's arm has left the bay, so that the hand
        (arriving about ``lead`` s from now) does not meet it, unless the operator is impatient.
        Paced to the robot's nominal cycle, so a robot running late is still met; the decision
        instant is recorded in :attr:`turns`, where a reactive playback
        (:mod:`hrc_env.operator`) looks at the real robot once more."""
        cfg = self.cfg
        if cfg.robot_cycle <= 0:
            return
        if self.rng.uniform() < cfg.impatience:
            self.impatient.append((self.t, lead))
            return
        phase = (self.t + lead - cfg.robot_phase) % cfg.robot_cycle
        busy0, busy1 = cfg.robot_bay_busy
        if busy0 - TURN_MARGIN <= phase <= busy1:
            self.wait(busy1 - phase + self.rng.uniform(*TURN_REACTION) / self.tempo)
        self.turns.append((self.t, lead))

    def reach_down(self, side: str, point: np.ndarray, dwell: float, speed: float = 1.0) -> None:
        """Come down onto ``point`` from above with one hand, dwell there, and lift off again."""
        above = point + np.array([0.0, 0.0, APPROACH_HEIGHT])
        self.move(**{side: above}, speed=speed)
        self.move(**{side: point}, hold=dwell, speed=speed)
        self.move(**{side: above}, speed=speed)

    def wait(self, seconds: float) -> None:
        """Wait for the robot: hands at rest or on the bench edge, shifting a little now and
        then, perhaps glancing at the robot."""
        edge = self.sites.edge_hands
        on_bench = edge is not None and self.rng.uniform() < HANDS_ON_BENCH_P
        glance = float(np.clip(self._robot_azimuth * self.rng.uniform(*GLANCE_FRACTION),
                               -HEAD_YAW_MAX, HEAD_YAW_MAX))
        glance_at = self.rng.integers(0, 3) if self.rng.uniform() < GLANCE_P else -1
        shift = np.zeros((2, 3))
        end, k = self.t + seconds, 0
        while k == 0 or end - self.t > FIDGET_EVERY[0]:
            if on_bench:
                right, left = edge[0] + shift[0], edge[1] + shift[1]
            else:
                right, left = Rest(tuple(shift[0])), Rest(tuple(shift[1]))
            head = {"head_yaw": glance} if k == glance_at else {}
            self.move(right=right, left=left, at_least=self.rng.uniform(*FIDGET_EVERY), **head)
            shift = np.clip(self.rng.normal(0.0, FIDGET, (2, 3)), -2 * FIDGET, 2 * FIDGET)
            if on_bench:
                shift[:, 2] = 0.0  # hands slide on the bench top
            k += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Key times (K,), wrist targets (K, 2, 3) with NaN at rest, rest offsets (K, 2, 3)
        (forward, left, up) and trunk channels (K, 8) with NaN where automatic."""
        nan3 = np.full(3, np.nan)
        hands = np.array([[nan3 if isinstance(h, Rest) else h for h in pair]
                          for pair in self.hands])
        offsets = np.array([[h.offset if isinstance(h, Rest) else (0.0, 0.0, 0.0) for h in pair]
                            for pair in self.hands])
        trunk = np.full((len(self.trunk), len(TRUNK_CHANNELS)), np.nan)
        for i, overrides in enumerate(self.trunk):
            for name, value in overrides.items():
                trunk[i, CH[name]] = value
        return np.array(self.times), hands, offsets, trunk
