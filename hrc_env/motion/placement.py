"""Placing a recorded operator in the workcell's world frame (``hrc_env/workcell.py``).

A recording comes in its own lab frame (already metres and z up after loading). A placement is
one rigid move about the vertical, ``p' = R_z(yaw) p + t``, applied to the operator and to any
recorded robot points alike, so what the recording says about their relation is kept. Modes:

``"none"``
    The source frame as it is (metres, z up).
``"robot_base"`` (CHICO's default)
    The recorded robot base, ``robot_points[0, 0]``, lands on ``Workcell.robot_base``; the yaw
    turns the direction from the base to the operator's median pelvis onto the direction from
    the workcell's robot base to its operator position. CHICO's world frame is otherwise unknown
    relative to ours, but its human-robot relation is the point of the data, so it is kept.
``"origin"``
    The source origin lands on ``Workcell.robot_base`` (the Vicon lab origin is the robot base
    on the table surface), axes unchanged (yaw 0: the Vicon subject faces +y, as our operator
    does). The operator stands where they stood relative to that robot. Not Vicon's default:
    in some recordings (CollaborativeLifting) the hands never come within 1 m of that origin.
``"operator"`` (BVH's and Vicon's default)
    The operator's mean pelvis (x, y) lands on ``Workcell.operator_position`` and the direction
    they face turns to ``Workcell.operator_yaw``; the source's z = 0 lands at ``source_z0`` (the
    floor for BVH, the table surface for Vicon, so the hands keep their height over the bench).
    The facing is the source's documented one where it has one (Vicon: +y, towards the robot
    and the table), else the clip's mean facing from its shoulder and hip lines (BVH).

``PlacementConfig.offset`` and ``extra_yaw`` shift any mode afterwards, e.g. to study an
operator standing closer to the robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.skeleton import JOINT_INDEX
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

PLACEMENT_MODES: tuple[str, ...] = ("none", "robot_base", "origin", "operator")

#: Horizontal separations below this (m) carry no direction.
_MIN_DIRECTION = 1e-6


@dataclass(frozen=True)
class PlacementConfig:
    """How a loader places its recording (see the module docstring for the modes)."""

    mode: str | None = None
    """One of :data:`PLACEMENT_MODES`; ``None`` picks the source's default."""
    workcell: Workcell = DEFAULT_WORKCELL
    """The cell whose robot base and operator place the modes refer to."""
    extra_yaw: float = 0.0
    """Rotation about the vertical through the placed robot base (rad), applied after the mode."""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World translation (m) applied last."""


@dataclass(frozen=True)
class Placement:
    """A rigid placement ``p' = R_z(yaw) p + translation`` (metres, radians)."""

    mode: str
    yaw: float
    translation: tuple[float, float, float]

    @property
    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Move ``(..., 3)`` points."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + np.array(self.translation)

    def then(self, yaw: float, pivot: np.ndarray, offset: np.ndarray) -> "Placement":
        """This placement followed by a turn of ``yaw`` about the vertical through ``pivot``
        and a translation ``offset``."""
        if yaw == 0.0 and not np.any(offset):
            return self
        turn = Placement(self.mode, yaw, (0.0, 0.0, 0.0)).rotation
        pivot = np.asarray(pivot, dtype=np.float64)
        t = turn @ (np.array(self.translation) - pivot) + pivot + np.asarray(offset)
        return Placement(self.mode, self.yaw + yaw, tuple(float(v) for v in t))

    def as_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "yaw": self.yaw, "translation": list(self.translation)}


def _yaw_of(vector_xy: np.ndarray) -> float:
    return float(np.arctan2(vector_xy[1], vector_xy[0]))


def facing_yaw(positions: np.ndarray, valid: np.ndarray) -> float:
    """Mean direction the operator faces, as an angle from +x (rad).

    Per frame, forward = lateral x up with lateral = (left - right) shoulder plus (left - right)
    hip where those are valid; the mean is taken over unit forward vectors (a circular mean).
    """
    pos = np.asarray(positions, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    lateral = np.zeros(pos.shape[:1] + (3,))
    for left, right in (("l_shoulder", "r_shoulder"), ("l_hip", "r_hip")):
        li, ri = JOINT_INDEX[left], JOINT_INDEX[right]
        ok = (valid[:, li] & valid[:, ri])[:, None]
        lateral += np.where(ok, pos[:, li] - pos[:, ri], 0.0)
    forward = np.stack([lateral[:, 1], -lateral[:, 0]], axis=-1)  # lateral x (0, 0, 1)
    norm = np.linalg.norm(forward, axis=-1, keepdims=True)
    good = norm[:, 0] > _MIN_DIRECTION
    if not good.any():
        raise MotionError("cannot tell which way the operator faces: no valid shoulders or hips")
    return _yaw_of((forward[good] / norm[good]).sum(axis=0))


def robot_base_placement(positions: np.ndarray, robot_points: np.ndarray | None,
                         workcell: Workcell) -> Placement:
    """Recorded robot base onto the workcell's, operator towards the workcell's operator side."""
    if robot_points is None:
        raise MotionError("placement 'robot_base' needs recorded robot points")
    base = np.asarray(robot_points, dtype=np.float64)[0, 0]
    pelvis = np.median(np.asarray(positions)[:, JOINT_INDEX["pelvis"], :2], axis=0)
    target_base = np.asarray(workcell.robot_base, dtype=np.float64)
    recorded = pelvis - base[:2]
    target = np.asarray(workcell.operator_position) - target_base[:2]
    yaw = 0.0 if np.linalg.norm(recorded) < _MIN_DIRECTION else _yaw_of(target) - _yaw_of(recorded)
    p = Placement("robot_base", yaw, (0.0, 0.0, 0.0))
    t = target_base - p.rotation @ base
    return Placement("robot_base", yaw, tuple(float(v) for v in t))


def origin_placement(workcell: Workcell) -> Placement:
    """Source origin onto the workcell's robot base, axes unchanged."""
    return Placement("origin", 0.0, tuple(float(v) for v in workcell.robot_base))


def operator_placement(positions: np.ndarray, valid: np.ndarray, workcell: Workcell,
                       source_z0: float, source_facing: float | None = None) -> Placement:
    """Mean pelvis onto the operator position, facing ``workcell.operator_yaw``.

    ``source_facing`` is the direction (angle from +x) the subject faces in the source frame;
    None estimates it with :func:`facing_yaw`.
    """
    facing = facing_yaw(positions, valid) if source_facing is None else float(source_facing)
    yaw = float(workcell.operator_yaw) - facing
    pelvis = np.asarray(positions, dtype=np.float64)[:, JOINT_INDEX["pelvis"]]
    ok = np.asarray(valid, dtype=bool)[:, JOINT_INDEX["pelvis"]]
    mean_xy = (pelvis[ok] if ok.any() else pelvis)[:, :2].mean(axis=0)
    p = Placement("operator", yaw, (0.0, 0.0, 0.0))
    xy = np.asarray(workcell.operator_position, dtype=np.float64) - (p.rotation[:2, :2] @ mean_xy)
    return Placement("operator", yaw, (float(xy[0]), float(xy[1]), float(source_z0)))


def compute_placement(
    config: PlacementConfig,
    default_mode: str,
    allowed: tuple[str, ...],
    positions: np.ndarray,
    valid: np.ndarray,
    robot_points: np.ndarray | None = None,
    source_z0: float = 0.0,
    source_facing: float | None = None,
) -> Placement:
    """The placement ``config`` asks for, for one source.

    Args:
        config: requested mode (``None``: ``default_mode``) and the workcell.
        default_mode: the source's default mode.
        allowed: modes that make sense for the source (the error lists them).
        positions, valid: the recording in its source frame (m, z up).
        robot_points: ``(T, 9, 3)`` recorded robot, for ``"robot_base"``.
        source_z0: world height of the source's z = 0 for ``"operator"``.
        source_facing: the source frame's documented facing direction for ``"operator"``
            (rad from +x), None to estimate it from the clip.
    """
    mode = default_mode if config.mode is None else config.mode
    if mode not in allowed:
        raise ConfigError(f"unknown or unsupported placement {mode!r} for this source; "
                          f"valid: {choices(allowed)}")
    wc = config.workcell
    if mode == "none":
        placement = Placement("none", 0.0, (0.0, 0.0, 0.0))
    elif mode == "robot_base":
        placement = robot_base_placement(positions, robot_points, wc)
    elif mode == "origin":
        placement = origin_placement(wc)
    else:
        placement = operator_placement(positions, valid, wc, source_z0, source_facing)
    offset = np.asarray(config.offset, dtype=np.float64)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)) or not np.isfinite(config.extra_yaw):
        raise ConfigError(f"placement offset must be 3 finite numbers and extra_yaw finite, got "
                          f"{config.offset!r}, {config.extra_yaw!r}")
    return placement.then(float(config.extra_yaw), np.asarray(wc.robot_base), offset)


def placed_loader(source: str, load, default_config):
    """A spec loader for ``"SOURCE:PATH[?placement=MODE]"``: ``load(path, config)`` with the
    default config, its placement mode overridden by the option (BVH and Vicon share this)."""
    from dataclasses import replace

    from hrc_env.motion import split_options

    def load_spec(argument: str):
        path, options = split_options(argument, ("placement",))
        config = default_config()
        if "placement" in options:
            config = replace(config, placement=replace(config.placement, mode=options["placement"]))
        return replace(load(path, config), source=f"{source}:{argument}")

    return load_spec
