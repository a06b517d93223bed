"""A seeded generator of whole-body operator motion for the 7 CHICO actions (no data files).

``load("procedural:hammer:3")`` (or :func:`generate`) builds one clip in three vectorised steps:

1. **Script**: an action script (one small function per CHICO action) lays out keyframes: wrist
   targets at task sites of the workcell (the bay the robot loads, the 30 x 30 cm table, the tile,
   the 1.70 m shelf...), dwell times and optional trunk overrides. Only this step loops in Python,
   once per movement (a few hundred per minute), never per frame.
2. **Interpolate**: every keyframe channel (trunk yaw/pitch/roll, pelvis shift, head, both wrist
   targets) is minimum-jerk interpolated between keyframes (Flash & Hogan, 1985), all frames at
   once, plus a slow postural sway. Movement time grows with distance (Fitts-like law).
3. **Kinematics**: a rigid trunk (pelvis, hips, neck, shoulders) is posed on planted feet, the
   legs and arms are solved by analytic two-link IK with the knees pointing forward and the elbows
   swivelled down and out, so bone lengths are exact and constant within a clip.

The trunk leans and turns only as far as the reach needs: for every keyframe the smallest lean
that brings the active shoulders within ``reach_fraction`` of the arm length of their targets is
found on a grid (vectorised over keyframes), and the trunk turns part of the way to the target.

The seed picks the operator (stature and proportions: the same seed is the same person in every
action) and, together with the action, everything else (timing, targets, placement jitter, tempo).
Segment lengths are fractions of stature from Drillis & Contini (1966), as tabulated in Winter,
*Biomechanics and Motor Control of Human Movement* (4th ed., 2009, Fig. 4.1).

Task sites are not published beyond the paper's prose (appendix of ``seed/paper.tex``); the
placements here are assumptions made so that the operator's hands go where the robot works:
see :class:`TaskSites`. The mapping ``place-hp`` = Prec. P&P and ``place-lp`` = Rnd. P&P is
assumed (CHICO does not document it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from math import isfinite

import numpy as np

from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.motion import register_source
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.skeleton import JOINT_INDEX, NUM_JOINTS
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

__all__ = [
    "ACTIONS",
    "PAPER_NAMES",
    "Anthropometry",
    "ProceduralConfig",
    "TaskSites",
    "generate",
    "load_procedural",
]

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

# --- Body proportions, fractions of stature (Drillis & Contini 1966, via Winter 2009) ----------
_ANKLE_HEIGHT = 0.039
_SHANK = 0.246  # knee 0.285 - ankle 0.039
_THIGH = 0.245  # hip 0.530 - knee 0.285
_SHOULDER_ABOVE_HIP = 0.288  # shoulder 0.818 - hip 0.530
_UPPER_ARM = 0.186
_FOREARM = 0.146
_HIP_JOINT_WIDTH = 0.105  # between hip joint centres (about 0.55 of the 0.191 hip breadth)
_SHOULDER_JOINT_WIDTH = 0.22  # between shoulder joint centres (CMU subject 62: 368 mm / 1.6 m)
_NECK_ABOVE_SHOULDERS = 0.03  # CHICO's neck point sits a little above the shoulder line
_NOSE_FORWARD = 0.055  # nose ahead of the neck point
_NOSE_UP = 0.07  # nose (about 0.91) above the neck point (about 0.85)
_PROPORTION_CLIP = 0.1  # per-segment variation is clipped to +-10 % of the standard share

# --- Posture and kinematics ---------------------------------------------------------------------
_STANCE_WIDER = (0.01, 0.07)  # each ankle this much further out than its hip (m)
_STAGGER = 0.06  # one foot up to this far ahead of the other (m)
_LEG_SLACK = 0.99  # standing hip-ankle distance / leg length: relaxed knees (about 16 deg)
_LEG_MAX_EXTENSION = 0.999  # the pelvis drops rather than let a leg straighten past this
_ARM_MAX_EXTENSION = 0.995  # wrist targets further than this x arm length fall short
_ELBOW_MAX_FLEXION = np.deg2rad(145.0)  # anatomical limit; closer targets are pushed out
_ARM_POLE = (-0.2, -0.6, -1.0)  # right-elbow swivel direction (forward, left, up): down, out
_KNEE_POLE = (1.0, -0.15, 0.0)  # right-knee direction (forward, left, up): forward, slightly out
_KNEE_TURN_FOLLOW = 0.5  # the knees turn half as far as the trunk (the feet stay put)
_LEAN_GRID = 48  # lean angles tried when solving the posture of a keyframe
_TURN_FOLLOW_ONE_HAND = 0.6  # trunk yaw / target azimuth for one-handed reaches
_TURN_FOLLOW_TWO_HANDS = 0.95  # ... for two-handed carries: the body faces the load
_HEAD_YAW_MAX = np.deg2rad(60.0)
_HEAD_PITCH_MAX = np.deg2rad(35.0)  # below atan(nose_up/nose_forward) = 52 deg: nose over neck
_HEAD_PITCH_FOLLOW = 0.5  # head pitch (world) per unit trunk lean
_HEAD_PITCH_TASK = np.deg2rad(15.0)  # extra downward gaze while the hands work

# Rest ("ready") wrist, relative to the shoulder in the yaw-turned trunk frame, in arm lengths.
_REST_WRIST = (0.45, -0.08, -0.65)  # forward, left, up (right hand; the left is mirrored)
_HANDS_ON_BENCH_P = 0.35  # chance that a wait is spent with both hands on the bench edge
_FIDGET = 0.04  # rms of the small hand repositioning while waiting (m)
_FIDGET_EVERY = (0.8, 1.6)  # seconds between those repositionings
_LEFT_HAND_P = 0.3  # chance that a one-handed pick and place is done with the left hand

# --- Hands on things ----------------------------------------------------------------------------
_WRIST_ABOVE_SURFACE = 0.05  # wrist centre above a surface the hand touches (m)
_APPROACH_HEIGHT = 0.10  # a hand comes down onto a part from this far above it (m)
_WRIST_CLEARANCE = 0.035  # wrists stay above bench top + this over the bench (m) ...
_CLEARANCE_RAMP = 0.08  # ... from this far in from its edge (a smooth ramp, no jumps)
_TWO_HAND_GRIP = 0.14  # half the distance between the hands on a heavy tile (m)
_ITEM_HOLD = 0.14  # the left hand steadies the hammered item this far left of the impact (m)
_HANDS_ON_EDGE = (0.06, 0.18)  # idle wrists on the bench: in from its edge, out from the midline
_TILE_INSET = 0.04  # polishing strokes run this far in from the tile's border (m)
_TILE_HOLD_INSET = 0.06  # the holding hand sits this far in from the tile's near edge (m)
_ROBOT_BASE_CLEARANCE = 0.18  # hands stay this far (horizontally) from the robot's base axis (m)
_SCATTER = 0.03  # drop points and shelf places scatter within this radius (m)
_IMPACT_SCATTER = 0.015  # hammer blows land within this radius (m)
_CARRY_LIFT = 0.12  # a carried tile is lifted this far above the bench (m)

# --- Timing (seconds, before tempo scaling) ----------------------------------------------------
_MIN_MOVE = 0.12
_GRASP_DWELL = (0.15, 0.45)
_PRECISION_DWELL = (0.35, 0.8)
_RELEASE_DWELL = (0.08, 0.25)
_HEAVY_TEMPO = 0.8  # heavy tiles are moved this much slower
_GLANCE_P = 0.5  # chance of a glance at the robot during a wait
_GLANCE_FRACTION = (0.6, 1.0)  # the head turns this fraction of the way to the robot
_PREC_ROBOT_WAIT = (2.5, 5.0)  # the robot lays out four pieces
_HAMMER_PEAK_SPEED = (1.3, 1.8)  # wrist, m/s (recorded hammering peaks about 1.9 m/s)
_HAMMER_BACKSWING = 1.7  # backswing time / strike time
_HAMMER_HITS = (5, 12)
_HAMMER_CONTACT = 0.04  # the hammer rests on the item this long after a blow (s)
_HAMMER_PAUSE = (0.8, 2.5)
_HAMMER_RAISE = (0.08, 0.20)  # wrist at the top of a swing from impact: toward operator, up (m)
_POLISH_HALF_STROKE = (0.3, 0.5)
_POLISH_STROKES = (6, 14)
_POLISH_AMPLITUDE = (0.10, 0.22)
_POLISH_INSPECT_P = 0.3
_POLISH_TWO_HANDED_P = 0.35  # chance a border section is scrubbed with both hands on the sponge
_POLISH_HAND_GAP = 0.09  # left wrist beside the right on a two-handed sponge (m)
_POLISH_INSPECT = (0.8, 2.0)
_LIFT_OVER_P = 0.5  # chance a shelf reach arcs over the robot instead of going straight
_LIFT_ARC = 0.15  # height of that arc above the straight path (m)
_LIFT_RETRACT = 0.15  # the hand comes down from the shelf this far ahead of the straight path (m)

# --- Postural sway (rms amplitude per channel; 3 sinusoids each) -------------------------------
_SWAY_COMPONENTS = 3
_SWAY_FREQ = (0.08, 0.5)  # Hz, trunk and head
_HAND_SWAY_FREQ = (0.15, 1.0)  # Hz: hands fidget faster than the trunk sways
_TRUNK_SWAY = (np.deg2rad(2.0), np.deg2rad(1.5), np.deg2rad(1.0), 0.008, 0.012, 0.004,
               np.deg2rad(5.0), np.deg2rad(3.0))
_HAND_SWAY = 0.010  # m

_TRUNK_CHANNELS = ("yaw", "pitch", "roll", "forward", "left", "drop", "head_yaw", "head_pitch")
_CH = {name: i for i, name in enumerate(_TRUNK_CHANNELS)}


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


@dataclass(frozen=True)
class Anthropometry:
    """One operator's segment lengths (m). Drawn per seed; constant within a clip."""

    stature: float
    ankle_height: float
    shank: float
    thigh: float
    hip_width: float
    """Distance between the hip joint centres."""
    trunk: float
    """Height of the shoulder line above the hip joint centres, standing upright."""
    shoulder_width: float
    neck_rise: float
    upper_arm: float
    forearm: float
    nose_forward: float
    nose_up: float

    @property
    def arm(self) -> float:
        return self.upper_arm + self.forearm

    @property
    def leg(self) -> float:
        return self.thigh + self.shank

    @classmethod
    def sample(cls, rng: np.random.Generator, config: ProceduralConfig) -> "Anthropometry":
        """Stature uniform in ``config.stature_range``; each segment jittered around its share."""
        h = float(rng.uniform(*config.stature_range))
        shares = np.array([_ANKLE_HEIGHT, _SHANK, _THIGH, _HIP_JOINT_WIDTH, _SHOULDER_ABOVE_HIP,
                           _SHOULDER_JOINT_WIDTH, _NECK_ABOVE_SHOULDERS, _UPPER_ARM, _FOREARM,
                           _NOSE_FORWARD, _NOSE_UP])
        jitter = np.clip(rng.normal(1.0, config.proportion_jitter, shares.size),
                         1 - _PROPORTION_CLIP, 1 + _PROPORTION_CLIP)
        return cls(h, *(float(v) for v in h * shares * jitter))


# --- Small vectorised kinematics helpers --------------------------------------------------------


def _rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations Rz(yaw) Ry(pitch) Rx(roll); positive pitch tips +z toward +x."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    r = np.empty(np.shape(yaw) + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def _yaw_frame(yaw: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Rotate ``(..., 3)`` (forward, left, up) vectors by ``yaw`` (...,) about z into world axes."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, z = np.moveaxis(np.asarray(local), -1, 0)
    return np.stack(np.broadcast_arrays(c * x - s * y, s * x + c * y, z), axis=-1)


def _two_link(root: np.ndarray, target: np.ndarray, l1: float, l2: float,
              pole: np.ndarray, max_extension: float) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-link IK: the middle joint swings toward ``pole`` (N,3); lengths exact.

    Returns ``(middle, end)``: ``end`` equals ``target`` when it is within reach, else lies on the
    root-target line at the reachable distance.
    """
    v = target - root
    dist = np.linalg.norm(v, axis=-1, keepdims=True)
    direction = v / np.maximum(dist, 1e-9)
    d_min = np.sqrt(l1 * l1 + l2 * l2 - 2 * l1 * l2 * np.cos(np.pi - _ELBOW_MAX_FLEXION))
    d = np.clip(dist, d_min, (l1 + l2) * max_extension)
    along = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    radius = np.sqrt(np.maximum(l1 * l1 - along * along, 0.0))
    swivel = pole - np.sum(pole * direction, axis=-1, keepdims=True) * direction
    norm = np.linalg.norm(swivel, axis=-1, keepdims=True)
    # A pole parallel to the limb leaves the swivel free: any perpendicular will do.
    fallback = np.cross(direction, np.array([0.0, 0.0, 1.0]))
    fallback /= np.maximum(np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12)
    swivel = np.where(norm > 1e-6, swivel / np.maximum(norm, 1e-12), fallback)
    return root + along * direction + radius * swivel, root + d * direction


def _min_jerk(t: np.ndarray, key_t: np.ndarray, key_v: np.ndarray) -> np.ndarray:
    """Minimum-jerk interpolation (zero velocity and acceleration at every keyframe).

    ``t`` (T,), ``key_t`` (K,) increasing, ``key_v`` (K, ...) -> (T, ...).
    """
    k = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, key_t.size - 2)
    s = np.clip((t - key_t[k]) / (key_t[k + 1] - key_t[k]), 0.0, 1.0)
    w = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    w = w.reshape(w.shape + (1,) * (key_v.ndim - 1))
    return key_v[k] + w * (key_v[k + 1] - key_v[k])


def _sway(t: np.ndarray, rng: np.random.Generator, rms: np.ndarray,
          band: tuple[float, float]) -> np.ndarray:
    """Smooth random sway ``(T, *rms.shape)``: a few sinusoids per channel in ``band`` (Hz)."""
    shape = (_SWAY_COMPONENTS,) + rms.shape
    freq = rng.uniform(*band, size=shape)
    phase = rng.uniform(0.0, 2 * np.pi, size=shape)
    waves = np.sin(2 * np.pi * freq * t.reshape((-1,) + (1,) * len(shape)) + phase)
    return waves.sum(axis=1) * rms * np.sqrt(2.0 / _SWAY_COMPONENTS)


# --- The operator's body in the cell -------------------------------------------------------------


@dataclass(frozen=True)
class _Body:
    """One seeded operator standing in the cell: segment lengths, stance and local geometry."""

    anthro: Anthropometry
    base: np.ndarray  # (3,) floor point under the pelvis
    yaw: float  # facing direction
    ankles: np.ndarray  # (2, 3) right, left: planted
    pelvis_height: float
    trunk_local: np.ndarray  # (5, 3) r_hip, l_hip, neck, r_shoulder, l_shoulder (fwd, left, up)

    @classmethod
    def place(cls, anthro: Anthropometry, rng: np.random.Generator, cfg: ProceduralConfig,
              cell: Workcell) -> "_Body":
        radius = cfg.position_jitter * np.sqrt(rng.uniform())
        angle = rng.uniform(0, 2 * np.pi)
        base = np.array([cell.operator_position[0] + radius * np.cos(angle),
                         cell.operator_position[1] + radius * np.sin(angle), 0.0])
        yaw = float(cell.operator_yaw + rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter))
        half_stance = anthro.hip_width / 2 + rng.uniform(*_STANCE_WIDER)
        stagger = rng.uniform(-_STAGGER, _STAGGER)  # left foot ahead when positive
        feet_local = np.array([[-stagger / 2, -half_stance, 0.0], [stagger / 2, half_stance, 0.0]])
        ankles = base + _yaw_frame(np.full(2, yaw), feet_local)
        ankles[:, 2] = anthro.ankle_height
        spread = np.hypot(stagger / 2, half_stance - anthro.hip_width / 2)
        pelvis_height = anthro.ankle_height + np.sqrt((_LEG_SLACK * anthro.leg) ** 2 - spread**2)
        sh, hw = anthro.shoulder_width / 2, anthro.hip_width / 2
        trunk_local = np.array([[0, -hw, 0], [0, hw, 0], [0, 0, anthro.trunk + anthro.neck_rise],
                                [0, -sh, anthro.trunk], [0, sh, anthro.trunk]], dtype=float)
        return cls(anthro, base, yaw, ankles, float(pelvis_height), trunk_local)

    @property
    def facing(self) -> np.ndarray:
        """Horizontal unit vector the operator faces."""
        return np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])

    @property
    def left(self) -> np.ndarray:
        """Horizontal unit vector to the operator's left."""
        return np.array([-np.sin(self.yaw), np.cos(self.yaw), 0.0])

    def at(self, forward: float, left: float, z: float) -> np.ndarray:
        """World point at (forward, left) of the standing point and height ``z``."""
        p = self.base + _yaw_frame(np.array(self.yaw), np.array([forward, left, 0.0]))
        p[2] = z
        return p

    def pelvis(self, trunk: np.ndarray) -> np.ndarray:
        """``(N, 3)`` pelvis positions for trunk channels ``(N, 8)``."""
        shift = np.stack([trunk[:, _CH["forward"]], trunk[:, _CH["left"]],
                          np.zeros(len(trunk))], axis=-1)
        p = self.base + _yaw_frame(np.full(len(trunk), self.yaw), shift)
        p[:, 2] = self.pelvis_height - trunk[:, _CH["drop"]]
        return p

    def trunk_points(self, trunk: np.ndarray) -> np.ndarray:
        """``(N, 6, 3)`` pelvis, r_hip, l_hip, neck, r_shoulder, l_shoulder for ``(N, 8)``."""
        rot = _rotation(self.yaw + trunk[:, _CH["yaw"]], trunk[:, _CH["pitch"]],
                        trunk[:, _CH["roll"]])
        pelvis = self.pelvis(trunk)
        points = pelvis[:, None, :] + np.swapaxes(rot @ self.trunk_local.T, 1, 2)
        return np.concatenate([pelvis[:, None, :], points], axis=1)

    def nose(self, neck: np.ndarray, trunk: np.ndarray) -> np.ndarray:
        """Nose from the neck: head turned by trunk yaw + head yaw, pitched in the world frame."""
        a = self.anthro
        heading = self.yaw + trunk[:, _CH["yaw"]] + trunk[:, _CH["head_yaw"]]
        rot = _rotation(heading, trunk[:, _CH["head_pitch"]], np.zeros(len(trunk)))
        return neck + rot @ np.array([a.nose_forward, 0.0, a.nose_up])

    def rest_wrists(self, shoulders: np.ndarray, trunk_yaw: np.ndarray) -> np.ndarray:
        """``(N, 2, 3)`` relaxed ready-pose wrists, below and ahead of ``shoulders`` (N, 2, 3)."""
        local = np.array([_REST_WRIST, _REST_WRIST]) * self.anthro.arm
        local[1, 1] *= -1  # mirror for the left hand
        yaw = np.broadcast_to((self.yaw + trunk_yaw)[:, None], shoulders.shape[:2])
        return shoulders + _yaw_frame(yaw, local)

    def upright_rest(self) -> np.ndarray:
        """``(2, 3)`` rest wrists of the upright neutral pose (for movement timing)."""
        trunk = np.zeros((1, len(_TRUNK_CHANNELS)))
        return self.rest_wrists(self.trunk_points(trunk)[:, 4:6], trunk[:, 0])[0]

    def azimuth(self, points: np.ndarray) -> np.ndarray:
        """Angle of world ``points`` (..., 3) from the facing direction (rad, + to the left)."""
        d = np.asarray(points)[..., :2] - self.base[:2]
        return (np.arctan2(d[..., 1], d[..., 0]) - self.yaw + np.pi) % (2 * np.pi) - np.pi


# --- Task sites resolved in the world frame ---------------------------------------------------


@dataclass(frozen=True)
class _Sites:
    """World-frame wrist positions of one action's task sites for one placed operator."""

    top: float  # bench top height
    bench: np.ndarray  # (4,) x0, x1, y0, y1 of the bench footprint
    bay: np.ndarray  # (3,) wrist picking at the bay
    corners: np.ndarray  # (4, 3) wrist at the four Prec. P&P pieces
    own_bay: np.ndarray
    light_delivery: np.ndarray
    heavy_delivery: np.ndarray
    tile: np.ndarray  # (4,) centre x, y and half extents on the tile (wrist height: tile_z)
    tile_z: float
    impact: np.ndarray  # (3,) hammer wrist at impact
    item_hold: np.ndarray  # (3,) left wrist holding the hammered item
    raise_offset: np.ndarray  # (3,) wrist at the top of a swing, relative to impact
    shelf: np.ndarray
    robot_zone: np.ndarray  # (4,) x0, x1, y0, y1 in the robot base frame
    robot_pose: np.ndarray  # (4, 4) robot base to world
    edge_hands: np.ndarray | None  # (2, 3) wrists resting on the bench's near edge

    @classmethod
    def resolve(cls, cell: Workcell, s: TaskSites, body: _Body) -> "_Sites":
        top = cell.table_height
        wrist_z = top + _WRIST_ABOVE_SURFACE
        bay = np.array([*cell.bay_position, wrist_z])
        half_x, half_y = cell.table_size[0] / 2, cell.table_size[1] / 2
        bench = np.array([-half_x, half_x, -half_y, half_y])

        def on_bench(offset) -> np.ndarray:
            return bay + np.array([offset[0], offset[1], 0.0])

        sign = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
        corners = bay + np.c_[sign * s.square_half, np.zeros(4)]
        impact_target = on_bench(s.strike[:2]) + [0.0, 0.0, s.strike[2] - _WRIST_ABOVE_SURFACE]
        toward_op = body.base - impact_target
        toward_op[2] = 0.0
        toward_op /= np.linalg.norm(toward_op)
        left = np.array([toward_op[1], -toward_op[0], 0.0])  # the operator's left at the item
        impact = impact_target + s.hammer_handle * toward_op
        raise_offset = _HAMMER_RAISE[0] * toward_op + np.array([0.0, 0.0, _HAMMER_RAISE[1]])
        edge = _ray_into_box(body.base[:2], body.yaw, bench)
        edge_hands = None
        if edge is not None:
            inward, apart = _HANDS_ON_EDGE
            edge_hands = np.array([body.at(edge + inward, -apart, wrist_z),
                                   body.at(edge + inward, apart, wrist_z)])
        tile_c = bay[:2] + np.asarray(s.tile_centre)
        return cls(
            top=top, bench=bench, bay=bay, corners=corners,
            own_bay=on_bench(s.own_bay), light_delivery=on_bench(s.light_delivery),
            heavy_delivery=body.at(s.heavy_delivery[0], s.heavy_delivery[1],
                                   s.heavy_delivery[2] + _WRIST_ABOVE_SURFACE),
            tile=np.array([*tile_c, *s.tile_half]), tile_z=wrist_z + s.tile_thickness,
            impact=impact, item_hold=impact_target + _ITEM_HOLD * left,
            raise_offset=raise_offset,
            shelf=body.at(s.shelf[0], s.shelf[1], cell.shelf_height + _WRIST_ABOVE_SURFACE),
            robot_zone=np.asarray(s.robot_zone, dtype=float),
            robot_pose=cell.robot_base_transform(), edge_hands=edge_hands,
        )

    def off_robot_base(self, wrists: np.ndarray) -> np.ndarray:
        """Push wrists ``(..., 3)`` horizontally out of the robot's base column."""
        d = wrists[..., :2] - self.robot_pose[:2, 3]
        dist = np.linalg.norm(d, axis=-1, keepdims=True)
        scale = np.maximum(_ROBOT_BASE_CLEARANCE / np.maximum(dist, 1e-9), 1.0)
        out = wrists.copy()
        out[..., :2] = self.robot_pose[:2, 3] + d * scale
        return out

    def robot_zone_point(self, rng: np.random.Generator) -> np.ndarray:
        """A random wrist target on the bench top in front of the robot."""
        x0, x1, y0, y1 = self.robot_zone
        local = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), 0.0, 1.0])
        p = (self.robot_pose @ local)[:3]
        p[2] = self.bay[2]
        return p

    def clear_bench(self, wrists: np.ndarray, height: float, ramp: float = 0.0) -> np.ndarray:
        """Lift wrists ``(..., 3)`` over the bench to at least ``top + height``.

        With ``ramp > 0`` the lift fades in smoothly over the outer ``ramp`` metres of the bench,
        so that a trajectory crossing the edge stays continuous.
        """
        x0, x1, y0, y1 = self.bench
        x, y = wrists[..., 0], wrists[..., 1]
        inside = np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y))
        if ramp > 0:
            u = np.clip(inside / ramp, 0.0, 1.0)
            weight = u * u * (3.0 - 2.0 * u)
        else:
            weight = (inside > 0).astype(float)
        out = wrists.copy()
        out[..., 2] += weight * np.maximum(self.top + height - wrists[..., 2], 0.0)
        return out


def _ray_into_box(origin: np.ndarray, heading: float, box: np.ndarray) -> float | None:
    """Distance along a horizontal ray to where it enters the box (x0, x1, y0, y1), or None."""
    d = np.array([np.cos(heading), np.sin(heading)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (box[[0, 2]] - origin) / d
        t1 = (box[[1, 3]] - origin) / d
    t_near = np.nanmax(np.minimum(t0, t1))
    t_far = np.nanmin(np.maximum(t0, t1))
    if not (np.isfinite(t_near) and t_near <= t_far and t_near > 0):
        return None
    return float(t_near)


# --- Keyframe scripts --------------------------------------------------------------------------

_KEEP = object()


@dataclass(frozen=True)
class _Rest:
    """A wrist at its ready pose (which follows the trunk), moved by ``offset`` (fwd, left, up)."""

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


_AT_REST = _Rest()


#: Turn-taking: seconds from the decision to the hand's arrival at the bay; the safety margin
#: (s) before the robot's busy window; the operator's reaction after the robot leaves (s).
_TURN_LEAD = 0.6
_TURN_MARGIN = 0.4
_TURN_REACTION = (0.2, 0.8)


class _Script:
    """Accumulates keyframes: wrist targets (world points or :class:`_Rest`), trunk overrides.

    ``move`` reaches the new state after a duration from the movement time law (unless given),
    then dwells ``hold`` seconds there. The hands come to a stop at every keyframe (min-jerk).
    """

    def __init__(self, body: _Body, sites: _Sites, cfg: ProceduralConfig,
                 rng: np.random.Generator, tempo: float, start: float, robot: np.ndarray):
        self.body, self.sites, self.cfg, self.rng, self.tempo = body, sites, cfg, rng, tempo
        self.end = cfg.duration
        self.t = start
        self.times: list[float] = [start]
        self.hands: list[tuple] = [(_AT_REST, _AT_REST)]
        self.trunk: list[dict] = [{}]
        self.rest_estimate = body.upright_rest()
        c, sn = np.cos(body.yaw), np.sin(body.yaw)
        self._to_world = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        self._robot_azimuth = float(body.azimuth(robot))

    def _pos(self, target, side: int) -> np.ndarray:
        """Approximate world position of a target (rest poses as if standing upright)."""
        if isinstance(target, _Rest):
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
        for step in (max(duration, _MIN_MOVE), hold):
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
        return "left" if self.rng.uniform() < _LEFT_HAND_P else "right"

    def pick(self, nominal: np.ndarray) -> np.ndarray:
        """``nominal``, or with ``workspace_reach_fraction`` a point right in front of the robot."""
        if self.rng.uniform() < self.cfg.workspace_reach_fraction:
            return self.sites.robot_zone_point(self.rng)
        return nominal

    def take_turn(self, lead: float = _TURN_LEAD) -> None:
        """Before a bay pick: wait until the robot's arm has left the bay, so that the hand
        (arriving about ``lead`` s from now) does not meet it, unless the operator is impatient.
        Paced to the robot's nominal cycle: a robot running late is still met."""
        cfg = self.cfg
        if cfg.robot_cycle <= 0 or self.rng.uniform() < cfg.impatience:
            return
        phase = (self.t + lead - cfg.robot_phase) % cfg.robot_cycle
        busy0, busy1 = cfg.robot_bay_busy
        if busy0 - _TURN_MARGIN <= phase <= busy1:
            self.wait(busy1 - phase + self.rng.uniform(*_TURN_REACTION) / self.tempo)

    def reach_down(self, side: str, point: np.ndarray, dwell: float, speed: float = 1.0) -> None:
        """Come down onto ``point`` from above with one hand, dwell there, and lift off again."""
        above = point + np.array([0.0, 0.0, _APPROACH_HEIGHT])
        self.move(**{side: above}, speed=speed)
        self.move(**{side: point}, hold=dwell, speed=speed)
        self.move(**{side: above}, speed=speed)

    def wait(self, seconds: float) -> None:
        """Wait for the robot: hands at rest or on the bench edge, shifting a little now and
        then, perhaps glancing at the robot."""
        edge = self.sites.edge_hands
        on_bench = edge is not None and self.rng.uniform() < _HANDS_ON_BENCH_P
        glance = float(np.clip(self._robot_azimuth * self.rng.uniform(*_GLANCE_FRACTION),
                               -_HEAD_YAW_MAX, _HEAD_YAW_MAX))
        glance_at = self.rng.integers(0, 3) if self.rng.uniform() < _GLANCE_P else -1
        shift = np.zeros((2, 3))
        end, k = self.t + seconds, 0
        while k == 0 or end - self.t > _FIDGET_EVERY[0]:
            if on_bench:
                right, left = edge[0] + shift[0], edge[1] + shift[1]
            else:
                right, left = _Rest(tuple(shift[0])), _Rest(tuple(shift[1]))
            head = {"head_yaw": glance} if k == glance_at else {}
            self.move(right=right, left=left, at_least=self.rng.uniform(*_FIDGET_EVERY), **head)
            shift = np.clip(self.rng.normal(0.0, _FIDGET, (2, 3)), -2 * _FIDGET, 2 * _FIDGET)
            if on_bench:
                shift[:, 2] = 0.0  # hands slide on the bench top
            k += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Key times (K,), wrist targets (K, 2, 3) with NaN at rest, rest offsets (K, 2, 3)
        (forward, left, up) and trunk channels (K, 8) with NaN where automatic."""
        nan3 = np.full(3, np.nan)
        hands = np.array([[nan3 if isinstance(h, _Rest) else h for h in pair]
                          for pair in self.hands])
        offsets = np.array([[h.offset if isinstance(h, _Rest) else (0.0, 0.0, 0.0) for h in pair]
                            for pair in self.hands])
        trunk = np.full((len(self.trunk), len(_TRUNK_CHANNELS)), np.nan)
        for i, overrides in enumerate(self.trunk):
            for name, value in overrides.items():
                trunk[i, _CH[name]] = value
        return np.array(self.times), hands, offsets, trunk


def _grip(body: _Body, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left wrists holding a tile at ``centre`` by its sides, facing the operator."""
    d = centre[:2] - body.base[:2]
    right = np.array([d[1], -d[0], 0.0]) / np.linalg.norm(d)
    return centre + _TWO_HAND_GRIP * right, centre - _TWO_HAND_GRIP * right


def _around(body: _Body, a: np.ndarray, b: np.ndarray, lift: float) -> np.ndarray:
    """A point halfway from ``a`` to ``b`` around the operator (mean angle and radius), raised."""
    da, db = a[:2] - body.base[:2], b[:2] - body.base[:2]
    ang_a, ang_b = np.arctan2(da[1], da[0]), np.arctan2(db[1], db[0])
    ang = ang_a + ((ang_b - ang_a + np.pi) % (2 * np.pi) - np.pi) / 2
    radius = (np.linalg.norm(da) + np.linalg.norm(db)) / 2
    return np.array([body.base[0] + radius * np.cos(ang), body.base[1] + radius * np.sin(ang),
                     max(a[2], b[2]) + lift])


def _script_span_light(s: _Script) -> None:
    """Light P&P: one hand moves small parts from the robot's bay to the bench's far end."""
    while s.t < s.end:
        hand = s.hand()
        s.take_turn()
        s.reach_down(hand, s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter)),
                     s.dwell(_GRASP_DWELL))
        s.reach_down(hand, s.scatter(s.sites.light_delivery, _SCATTER), s.dwell(_RELEASE_DWELL))
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_span_heavy(s: _Script) -> None:
    """Heavy P&P: two hands carry a tile from the bay to a side table, turning the trunk."""
    lift = np.array([0.0, 0.0, _CARRY_LIFT])
    while s.t < s.end:
        s.take_turn(lead=2 * _TURN_LEAD)
        centre = s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter))
        drop = s.scatter(s.sites.heavy_delivery, _SCATTER)
        via = _around(s.body, centre, drop, _CARRY_LIFT)
        for k, (point, dwell) in enumerate(((centre, _GRASP_DWELL), (drop, _RELEASE_DWELL))):
            r, lt = _grip(s.body, point)
            s.move(right=r + lift, left=lt + lift, speed=_HEAVY_TEMPO)
            s.move(right=r, left=lt, hold=s.dwell(dwell), speed=_HEAVY_TEMPO)
            s.move(right=r + lift, left=lt + lift, speed=_HEAVY_TEMPO)
            if k == 0:
                vr, vl = _grip(s.body, via)
                s.move(right=vr, left=vl, speed=_HEAVY_TEMPO)
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_place_hp(s: _Script) -> None:
    """Prec. P&P: the robot lays four pieces on the table's corners; the operator clears them."""
    while s.t < s.end:
        s.wait(s.rng.uniform(*_PREC_ROBOT_WAIT))
        for corner in s.rng.permutation(4):
            hand = s.hand()
            s.take_turn()
            s.reach_down(hand, s.sites.corners[corner], s.dwell(_PRECISION_DWELL))
            s.reach_down(hand, s.scatter(s.sites.own_bay, _SCATTER), s.dwell(_RELEASE_DWELL))
            s.move(**{hand: _AT_REST})


def _script_place_lp(s: _Script) -> None:
    """Rnd. P&P: pieces appear anywhere on the 30 x 30 cm table; the operator removes each."""
    half = s.cfg.sites.square_half
    while s.t < s.end:
        nominal = s.sites.bay + np.array([*s.rng.uniform(-half, half, 2), 0.0])
        hand = s.hand()
        s.take_turn()
        s.reach_down(hand, s.pick(nominal), s.dwell(_GRASP_DWELL))
        s.reach_down(hand, s.scatter(s.sites.own_bay, _SCATTER), s.dwell(_RELEASE_DWELL))
        s.wait(s.rng.uniform(*s.cfg.wait_range) / 2)


def _script_lift(s: _Script) -> None:
    """High Lift: parts from the robot's bay up to the 1.70 m shelf, over the robot's workspace."""
    while s.t < s.end:
        s.take_turn()
        pick = s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter))
        s.reach_down("right", pick, s.dwell(_GRASP_DWELL))
        shelf = s.scatter(s.sites.shelf, _SCATTER)
        if s.rng.uniform() < _LIFT_OVER_P:
            above = pick + np.array([0.0, 0.0, _APPROACH_HEIGHT])
            s.move(right=(above + shelf) / 2 + np.array([0.0, 0.0, _LIFT_ARC]))
        s.move(right=shelf, hold=s.dwell(_RELEASE_DWELL))
        # Come down in front of the body: a straight line to the rest pose could pass the shoulder.
        s.move(right=(shelf + s.rest_estimate[0]) / 2 + _LIFT_RETRACT * s.body.facing)
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_hammer(s: _Script) -> None:
    """Hammer: the left hand steadies the item the robot holds; the right swings the hammer."""
    top = s.sites.impact + s.sites.raise_offset
    while s.t < s.end:
        s.move(right=top, left=s.sites.item_hold)
        for _ in range(int(s.rng.integers(_HAMMER_HITS[0], _HAMMER_HITS[1], endpoint=True))):
            impact = s.scatter(s.sites.impact, _IMPACT_SCATTER)
            strike = 1.875 * np.linalg.norm(top - impact) / (
                s.rng.uniform(*_HAMMER_PEAK_SPEED) * s.tempo)  # min-jerk peak = 1.875 D / T
            s.move(right=impact, duration=strike, hold=_HAMMER_CONTACT)
            s.move(right=top, duration=strike * _HAMMER_BACKSWING)
        s.move(right=_AT_REST, hold=s.dwell(_HAMMER_PAUSE))


def _script_polish(s: _Script) -> None:
    """Polishing: strokes along the tile's border, bent over it; the left hand holds the tile."""
    cx, cy, hx, hy = s.sites.tile
    inset = _TILE_INSET
    # Each edge: a point on it and the unit direction along it.
    edges = (((cx, cy - hy + inset), (1.0, 0.0)), ((cx, cy + hy - inset), (1.0, 0.0)),
             ((cx - hx + inset, cy), (0.0, 1.0)), ((cx + hx - inset, cy), (0.0, 1.0)))
    spans = (hx - inset, hx - inset, hy - inset, hy - inset)
    while s.t < s.end:
        edge = int(s.rng.integers(4))
        (px, py), (ux, uy) = edges[edge]
        amp = s.rng.uniform(*_POLISH_AMPLITUDE)
        centre = s.rng.uniform(-1, 1) * max(spans[edge] - amp / 2, 0.0)
        a, b = (np.array([px + (centre + k * amp / 2) * ux, py + (centre + k * amp / 2) * uy,
                          s.sites.tile_z]) for k in (-1, 1))
        gap = _POLISH_HAND_GAP * s.body.left
        if s.rng.uniform() < _POLISH_TWO_HANDED_P:
            def left_of(point):  # both hands on the sponge
                return point + gap
        else:
            hold_x = cx - hx / 2 if edge != 2 else cx + hx / 3
            hold = np.array([hold_x, cy - hy + _TILE_HOLD_INSET, s.sites.tile_z])

            def left_of(point):  # the left hand holds the tile still
                return hold
        lift = np.array([0.0, 0.0, _APPROACH_HEIGHT / 2])
        s.move(right=a + lift, left=left_of(a) + lift)
        s.move(right=a, left=left_of(a))
        for k in range(int(s.rng.integers(*_POLISH_STROKES))):
            end = b if k % 2 == 0 else a
            s.move(right=end, left=left_of(end), duration=s.dwell(_POLISH_HALF_STROKE))
        if s.rng.uniform() < _POLISH_INSPECT_P:
            s.move(right=_AT_REST, hold=s.dwell(_POLISH_INSPECT))


_SCRIPTS = {
    "hammer": _script_hammer,
    "lift": _script_lift,
    "place-hp": _script_place_hp,
    "place-lp": _script_place_lp,
    "polish": _script_polish,
    "span_heavy": _script_span_heavy,
    "span_light": _script_span_light,
}
_PHASE_OFFSET = 3.0  # clips start up to this many seconds into the script (s)


# --- From keyframes to joints ----------------------------------------------------------------


def _solve_posture(body: _Body, cfg: ProceduralConfig, hands: np.ndarray,
                   trunk: np.ndarray) -> np.ndarray:
    """Fill the automatic (NaN) trunk channels of keyframes from their wrist targets.

    Yaw turns part of the way to the working hands; lean is the smallest on a grid that brings
    every working shoulder within ``reach_fraction`` of an arm length of its target (or the lean
    that gets closest). ``hands`` (K, 2, 3) with NaN for resting hands; returns (K, 8).
    """
    trunk = trunk.copy()
    for name in ("roll", "forward", "left", "drop"):
        col = trunk[:, _CH[name]]
        col[np.isnan(col)] = 0.0
    active = ~np.isnan(hands[..., 0])
    n_active = active.sum(axis=1)
    centre = np.where(active[..., None], hands, 0.0).sum(axis=1) / np.maximum(n_active, 1)[:, None]
    azimuth = body.azimuth(centre)
    follow = np.where(n_active == 2, _TURN_FOLLOW_TWO_HANDS, _TURN_FOLLOW_ONE_HAND)
    auto_yaw = np.where(n_active > 0, np.clip(follow * azimuth, -cfg.max_turn, cfg.max_turn), 0.0)
    yaw = trunk[:, _CH["yaw"]]
    yaw[np.isnan(yaw)] = auto_yaw[np.isnan(yaw)]

    leans = np.linspace(0.0, cfg.max_lean, _LEAN_GRID)
    k = len(trunk)
    grid = np.repeat(trunk[:, None, :], _LEAN_GRID, axis=1)
    grid[:, :, _CH["pitch"]] = leans
    shoulders = body.trunk_points(grid.reshape(-1, len(_TRUNK_CHANNELS)))[:, 4:6]
    dist = np.linalg.norm(hands[:, None] - shoulders.reshape(k, _LEAN_GRID, 2, 3), axis=-1)
    excess = np.where(active[:, None, :], dist - cfg.reach_fraction * body.anthro.arm, -np.inf)
    worst = excess.max(axis=-1)  # (K, G)
    feasible = worst <= 0
    best = np.where(feasible.any(axis=1), feasible.argmax(axis=1), worst.argmin(axis=1))
    auto_pitch = np.where(n_active > 0, leans[best], 0.0)
    pitch = trunk[:, _CH["pitch"]]
    pitch[np.isnan(pitch)] = auto_pitch[np.isnan(pitch)]

    head_yaw = trunk[:, _CH["head_yaw"]]
    auto_head = np.where(n_active > 0, np.clip(azimuth - yaw, -_HEAD_YAW_MAX, _HEAD_YAW_MAX), 0)
    head_yaw[np.isnan(head_yaw)] = auto_head[np.isnan(head_yaw)]
    head_pitch = trunk[:, _CH["head_pitch"]]
    auto_hp = np.clip(_HEAD_PITCH_FOLLOW * pitch + np.where(n_active > 0, _HEAD_PITCH_TASK, 0.0),
                      0.0, _HEAD_PITCH_MAX)
    head_pitch[np.isnan(head_pitch)] = auto_hp[np.isnan(head_pitch)]
    return trunk


def _fill_rest(body: _Body, sites: _Sites, hands: np.ndarray, offsets: np.ndarray,
               trunk: np.ndarray) -> np.ndarray:
    """Replace resting (NaN) wrist targets of keyframes by the ready pose of that posture."""
    shoulders = body.trunk_points(trunk)[:, 4:6]
    yaw = trunk[:, _CH["yaw"]]
    rest = body.rest_wrists(shoulders, yaw)
    rest += _yaw_frame(np.repeat((body.yaw + yaw)[:, None], 2, axis=1), offsets)
    rest = sites.clear_bench(rest, _WRIST_ABOVE_SURFACE)  # a resting hand leans on the bench
    return np.where(np.isnan(hands), rest, hands)


def _pose(body: _Body, trunk: np.ndarray, hands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions ``(T, 15, 3)`` for trunk channels ``(T, 8)`` and wrist targets ``(T, 2, 3)``.

    Also returns how far each wrist fell short of its target ``(T, 2)`` (out-of-reach targets).
    """
    a = body.anthro
    points = body.trunk_points(trunk)  # pelvis, r_hip, l_hip, neck, r_shoulder, l_shoulder
    # Lower the body where a leg would have to straighten past its length (feet stay planted).
    to_hip = points[:, 1:3] - body.ankles
    reach = _LEG_MAX_EXTENSION * a.leg
    rise = np.sqrt(np.maximum(reach**2 - to_hip[..., 0] ** 2 - to_hip[..., 1] ** 2, 0.0))
    drop = np.maximum(to_hip[..., 2] - rise, 0.0).max(axis=1)
    points[..., 2] -= drop[:, None]
    heading = body.yaw + trunk[:, _CH["yaw"]]
    mirror = np.array([1.0, -1.0, 1.0])
    knee_local = np.array([_KNEE_POLE, np.multiply(_KNEE_POLE, mirror)])
    knee_heading = body.yaw + _KNEE_TURN_FOLLOW * trunk[:, _CH["yaw"]]
    knee_pole = _yaw_frame(np.repeat(knee_heading[:, None], 2, 1), knee_local)
    knees, ankles = _two_link(points[:, 1:3], np.broadcast_to(body.ankles, to_hip.shape),
                              a.thigh, a.shank, knee_pole, 1.0)
    arm_local = np.array([_ARM_POLE, np.multiply(_ARM_POLE, mirror)])
    arm_pole = _yaw_frame(np.repeat(heading[:, None], 2, 1), arm_local)
    elbows, wrists = _two_link(points[:, 4:6], hands, a.upper_arm, a.forearm, arm_pole,
                               _ARM_MAX_EXTENSION)
    nose = body.nose(points[:, 3], trunk)
    j = JOINT_INDEX
    pos = np.empty((len(trunk), NUM_JOINTS, 3))
    pos[:, j["pelvis"]] = points[:, 0]
    pos[:, [j["r_hip"], j["l_hip"]]] = points[:, 1:3]
    pos[:, [j["r_knee"], j["l_knee"]]] = knees
    pos[:, [j["r_ankle"], j["l_ankle"]]] = ankles
    pos[:, j["nose"]] = nose
    pos[:, j["neck"]] = points[:, 3]
    pos[:, [j["r_shoulder"], j["l_shoulder"]]] = points[:, 4:6]
    pos[:, [j["r_elbow"], j["l_elbow"]]] = elbows
    pos[:, [j["r_wrist"], j["l_wrist"]]] = wrists
    return pos, np.linalg.norm(hands - wrists, axis=-1)


# --- Public API ----------------------------------------------------------------------------------


def _check_action(action) -> str:
    if action not in PAPER_NAMES:
        raise MotionError(f"unknown procedural action {action!r}; valid: {choices(ACTIONS)}")
    return action


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MotionError(f"procedural seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def generate(action: str, seed: int = 0, config: ProceduralConfig | None = None,
             workcell: Workcell | None = None) -> Motion:
    """One procedural clip of ``action`` (a CHICO stem) by operator ``seed``, 25 fps, world frame.

    Deterministic in (action, seed, config, workcell). ``metadata`` holds the seed, the
    operator's anthropometry and placement, the tempo and the largest reach shortfall.
    """
    action = _check_action(action)
    seed = _check_seed(seed)
    cfg = ProceduralConfig() if config is None else config
    if not isinstance(cfg, ProceduralConfig):
        raise ConfigError(f"config must be a ProceduralConfig, got {type(cfg).__name__}")
    cell = DEFAULT_WORKCELL if workcell is None else workcell
    anthro = Anthropometry.sample(np.random.default_rng([seed, 0]), cfg)  # same person per seed
    rng = np.random.default_rng([seed, 1 + ACTIONS.index(action)])
    body = _Body.place(anthro, rng, cfg, cell)
    sites = _Sites.resolve(cell, cfg.sites, body)
    tempo = cfg.speed_scale * rng.uniform(1 - cfg.tempo_jitter, 1 + cfg.tempo_jitter)
    script = _Script(body, sites, cfg, rng, tempo, -rng.uniform(0, _PHASE_OFFSET),
                     np.asarray(cell.robot_base, dtype=float))
    _SCRIPTS[action](script)
    key_t, key_hands, key_offsets, key_trunk = script.arrays()
    key_trunk = _solve_posture(body, cfg, key_hands, key_trunk)
    key_hands = sites.off_robot_base(_fill_rest(body, sites, key_hands, key_offsets, key_trunk))

    t = np.arange(max(int(round(cfg.duration * CHICO_FPS)), 1)) / CHICO_FPS
    trunk = _min_jerk(t, key_t, key_trunk) + _sway(t, rng, cfg.sway * np.array(_TRUNK_SWAY),
                                                   _SWAY_FREQ)
    hands = _min_jerk(t, key_t, key_hands) + _sway(t, rng, np.full((2, 3), cfg.sway * _HAND_SWAY),
                                                   _HAND_SWAY_FREQ)
    hands = sites.clear_bench(hands, _WRIST_CLEARANCE, _CLEARANCE_RAMP)
    positions, shortfall = _pose(body, trunk, hands)
    metadata = {
        "seed": seed,
        "paper_action": PAPER_NAMES[action],
        "anthropometry": asdict(anthro),
        "operator_position": body.base[:2].tolist(),
        "operator_yaw": body.yaw,
        "tempo": float(tempo),
        "reach_shortfall_max": float(shortfall.max()),
        "config": {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name != "sites"},
    }
    return Motion(positions, np.ones(positions.shape[:2], dtype=bool), CHICO_FPS,
                  f"procedural:{action}:{seed}", action, None, metadata)


def parse_argument(argument: str) -> tuple[str, int]:
    """``"ACTION[:SEED]"`` -> (action, seed); seed 0 when omitted."""
    action, _, seed_text = argument.partition(":")
    if not action:
        raise MotionError(f"procedural spec needs an action: 'procedural:ACTION[:SEED]' with "
                          f"ACTION one of {choices(ACTIONS)}")
    _check_action(action)
    if seed_text == "":
        return action, 0
    if seed_text.isdigit() and seed_text.isascii():
        return action, int(seed_text)
    raise MotionError(f"procedural seed must be a non-negative integer, got {seed_text!r} "
                      f"in 'procedural:{argument}'")


def load_procedural(argument: str) -> Motion:
    """Loader for ``"procedural:<action>[:<seed>]"`` specs, in the default workcell."""
    return generate(*parse_argument(argument))


register_source("procedural", load_procedural)


def benchmark(seeds: range = range(5), config: ProceduralConfig | None = None) -> list[dict]:
    """Per action: median generation time and wrist-speed percentiles over ``seeds``.

    Run ``python -m hrc_env.motion.procedural`` to print them as JSON lines.
    """
    from time import perf_counter

    wrists = [JOINT_INDEX["r_wrist"], JOINT_INDEX["l_wrist"]]
    rows = []
    for action in ACTIONS:
        times, speeds = [], []
        for seed in seeds:
            start = perf_counter()
            motion = generate(action, seed, config)
            times.append(perf_counter() - start)
            w = motion.positions[:, wrists]
            speeds.append(np.linalg.norm(np.diff(w, axis=0), axis=-1).ravel() * motion.fps)
        v = np.concatenate(speeds)
        rows.append({
            "action": action, "seeds": len(times), "clip_s": motion.duration,
            "generate_ms_median": round(1e3 * float(np.median(times)), 2),
            "generate_ms_max": round(1e3 * max(times), 2),
            "wrist_speed_p50": round(float(np.percentile(v, 50)), 3),
            "wrist_speed_p99": round(float(np.percentile(v, 99)), 3),
            "wrist_speed_max": round(float(v.max()), 3),
        })
    return rows


if __name__ == "__main__":
    import json

    generate(ACTIONS[0], 0)  # warm up imports and caches before timing
    for row in benchmark(range(10)):
        print(json.dumps(row))
