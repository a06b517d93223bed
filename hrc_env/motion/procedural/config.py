"""The procedural operator's settings: action names, task-site placement and the
:class:`ProceduralConfig` of timing, anthropometry ranges and turn-taking (validated).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import isfinite

import numpy as np

from hrc_env.errors import ConfigError
from hrc_env.motion.base import CHICO_FPS

#: CHICO action file stems, and the names the paper uses for them.
PAPER_NAMES: dict[str, str] = {
    "hammer": "Hammer",
    "lift": "High Lift",
    "place-hp": "Prec. P&P",  # assumed mapping (undocumented in CHICO)
    "place-lp": "Rnd. P&P",  # assumed mapping (undocumented in CHICO)
    "polish": "Polishing",
    "span_heavy": "Heavy P&P",
    "span_light": "Light P&P",
}
ACTIONS: tuple[str, ...] = tuple(PAPER_NAMES)


def _check_range(name: str, value, low: float, high: float) -> None:
    if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool):
        raise ConfigError(f"ProceduralConfig.{name} must be a number, got {value!r}")
    if not (isfinite(value) and low <= value <= high):
        raise ConfigError(f"ProceduralConfig.{name} = {value!r} is out of range [{low}, {high}]")


def _check_interval(name: str, value, low: float, high: float) -> None:
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ConfigError(f"ProceduralConfig.{name} must be a (low, high) pair, got {value!r}")
    for v in value:
        _check_range(name, v, low, high)
    if value[0] > value[1]:
        raise ConfigError(f"ProceduralConfig.{name} = {value!r}: low must not exceed high")


@dataclass(frozen=True)
class TaskSites:
    """Where the operator's hands work, relative to the workcell (metres, world axes).

    Bench-top sites are offsets (x, y) from ``Workcell.bay_position``; side sites are in the
    operator's frame (forward, left) from their standing point. These are assumptions: CHICO's
    paper only describes the sites in prose.
    """

    pick_jitter: float = 0.04
    """Radius of the scatter of pick points around the bay (m)."""
    square_half: float = 0.12
    """Half the spacing of the four Prec. P&P pieces: corners of the 30 x 30 cm table (3 cm in)."""
    own_bay: tuple[float, float] = (-0.30, -0.30)
    """The operator's drop-off for Prec./Rnd. P&P, offset from the bay (near-left on the bench)."""
    light_delivery: tuple[float, float] = (-0.33, -0.20)
    """Light P&P delivery place, offset from the bay: the bench's other (left) end."""
    heavy_delivery: tuple[float, float, float] = (0.25, 0.60, 0.80)
    """Heavy P&P side table: forward, left of the operator, and its height (m): a strong turn."""
    tile_centre: tuple[float, float] = (-0.12, -0.12)
    """Centre of the 60 x 40 cm tile being polished, offset from the bay: on the operator's half
    of the bench, so strokes end 10 cm short of the robot's base."""
    tile_half: tuple[float, float] = (0.30, 0.20)
    """Half extents of the polished tile along x and y (paper: 40 x 60 cm)."""
    tile_thickness: float = 0.01
    strike: tuple[float, float, float] = (-0.22, -0.12, 0.20)
    """Hammer impact point, offset from the bay (x, y) and height above the bench: beside the
    bay, where the robot's placed tile lies. The wrist sits 20 cm closer to the operator (the
    handle)."""
    hammer_handle: float = 0.20
    shelf: tuple[float, float] = (0.40, 0.30)
    """High-lift shelf (forward, left of the operator) at ``Workcell.shelf_height``: above the
    operator's end of the bench; parts come from the bay, so the lift starts in the shared zone."""
    robot_zone: tuple[float, float, float, float] = (0.16, 0.30, -0.18, 0.12)
    """Bench-top box in front of the robot, in the robot base frame (x0, x1, y0, y1): where the
    robot puts parts close to itself (reaches drawn with ``workspace_reach_fraction``)."""


@dataclass(frozen=True)
class ProceduralConfig:
    """Settings of the procedural operator (SI units). Defaults give one CHICO-like minute."""

    duration: float = 60.0
    """Clip length in seconds (the env episode)."""
    stature_range: tuple[float, float] = (1.55, 1.90)
    """Range the operator's stature is drawn from (m); segment lengths scale with it."""
    proportion_jitter: float = 0.02
    """Relative sd of per-segment length variation around the standard proportions."""
    speed_scale: float = 1.0
    """Tempo multiplier for every movement (2 = twice as fast)."""
    tempo_jitter: float = 0.12
    """Per-seed tempo varies uniformly within +-this fraction."""
    reach_time_base: float = 0.30
    """Movement time law T = (base + per_metre * distance) / tempo, seconds."""
    reach_time_per_metre: float = 0.75
    """Seconds added per metre of wrist travel in the movement time law."""
    wait_range: tuple[float, float] = (0.4, 2.5)
    """Seconds the operator waits for the robot between work cycles."""
    workspace_reach_fraction: float = 0.15
    """Fraction of pick reaches (P&P and lift) that go to the robot zone close to the robot."""
    robot_cycle: float = 8.96
    """Period (s) of the robot's full-speed cycle that the operator paces bay picks to, as
    CHICO's operators take turns with the robot ("robot places, human picks"); 0 disables
    turn-taking. The default is the default task's cycle time (checked by a test)."""
    robot_bay_busy: tuple[float, float] = (3.6, 7.9)
    """Seconds into the robot's cycle during which its arm is at the bay (end of the transfer
    to the end of the retreat, default task); the operator's hand waits for it to leave."""
    robot_phase: float = 0.36
    """Clip time (s) at which the robot's first cycle starts: the env starts a clip at frame 9,
    after the 10-frame history."""
    impatience: float = 0.15
    """Probability that a bay pick does not wait for the robot (the cause of most collisions)."""
    position_jitter: float = 0.03
    """Standing point scatter around ``Workcell.operator_position`` (m, uniform in a disc)."""
    yaw_jitter: float = 0.06
    """Facing direction scatter around ``Workcell.operator_yaw`` (rad, uniform +-)."""
    max_lean: float = 1.15
    """Largest forward trunk lean (rad, 66 deg)."""
    max_turn: float = 1.3
    """Largest trunk turn on planted feet (rad, 74 deg)."""
    reach_fraction: float = 0.93
    """The trunk leans until the wrist target is within this fraction of the arm length."""
    sway: float = 1.0
    """Scale of the postural sway (0 = none)."""
    sites: TaskSites = field(default_factory=TaskSites)
    """Task site placement."""

    def __post_init__(self) -> None:
        _check_range("duration", self.duration, 1.0 / CHICO_FPS, 3600.0)
        _check_interval("stature_range", self.stature_range, 1.40, 2.10)
        _check_range("proportion_jitter", self.proportion_jitter, 0.0, 0.05)
        _check_range("speed_scale", self.speed_scale, 0.25, 2.0)
        _check_range("tempo_jitter", self.tempo_jitter, 0.0, 0.5)
        _check_range("reach_time_base", self.reach_time_base, 0.05, 3.0)
        _check_range("reach_time_per_metre", self.reach_time_per_metre, 0.0, 5.0)
        _check_interval("wait_range", self.wait_range, 0.0, 60.0)
        _check_range("workspace_reach_fraction", self.workspace_reach_fraction, 0.0, 1.0)
        _check_range("robot_cycle", self.robot_cycle, 0.0, 600.0)
        _check_interval("robot_bay_busy", self.robot_bay_busy, 0.0, max(self.robot_cycle, 1e-9))
        _check_range("robot_phase", self.robot_phase, -600.0, 600.0)
        _check_range("impatience", self.impatience, 0.0, 1.0)
        _check_range("position_jitter", self.position_jitter, 0.0, 0.2)
        _check_range("yaw_jitter", self.yaw_jitter, 0.0, 0.5)
        _check_range("max_lean", self.max_lean, 0.0, 1.3)
        _check_range("max_turn", self.max_turn, 0.0, 1.6)
        _check_range("reach_fraction", self.reach_fraction, 0.5, 0.99)
        _check_range("sway", self.sway, 0.0, 3.0)
        if not isinstance(self.sites, TaskSites):
            raise ConfigError(f"ProceduralConfig.sites must be a TaskSites, got {self.sites!r}")
