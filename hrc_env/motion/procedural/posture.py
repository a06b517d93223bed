"""From keyframes to joints: the trunk lean/turn solver, rest-pose filling and the
whole-body pose (legs and arms by two-link IK).
"""

from __future__ import annotations

import numpy as np

from hrc_env.motion.procedural.body import Body
from hrc_env.motion.procedural.config import ProceduralConfig
from hrc_env.motion.procedural.constants import (
    ARM_MAX_EXTENSION,
    ARM_POLE,
    CH,
    HEAD_PITCH_FOLLOW,
    HEAD_PITCH_MAX,
    HEAD_PITCH_TASK,
    HEAD_YAW_MAX,
    KNEE_POLE,
    KNEE_TURN_FOLLOW,
    LEAN_GRID,
    LEG_MAX_EXTENSION,
    TRUNK_CHANNELS,
    TURN_FOLLOW_ONE_HAND,
    TURN_FOLLOW_TWO_HANDS,
    WRIST_ABOVE_SURFACE,
)
from hrc_env.motion.procedural.kinematics import two_link, yaw_frame
from hrc_env.motion.procedural.sites import Sites
from hrc_env.skeleton import JOINT_INDEX, NUM_JOINTS


def solve_posture(body: Body, cfg: ProceduralConfig, hands: np.ndarray,
                   trunk: np.ndarray) -> np.ndarray:
    """Fill the automatic (NaN) trunk channels of keyframes from their wrist targets.

    Yaw turns part of the way to the working hands; lean is the smallest on a grid that brings
    every working shoulder within ``reach_fraction`` of an arm length of its target (or the lean
    that gets closest). ``hands`` (K, 2, 3) with NaN for resting hands; returns (K, 8).
    """
    trunk = trunk.copy()
    for name in ("roll", "forward", "left", "drop"):
        col = trunk[:, CH[name]]
        col[np.isnan(col)] = 0.0
    active = ~np.isnan(hands[..., 0])
    n_active = active.sum(axis=1)
    centre = np.where(active[..., None], hands, 0.0).sum(axis=1) / np.maximum(n_active, 1)[:, None]
    azimuth = body.azimuth(centre)
    follow = np.where(n_active == 2, TURN_FOLLOW_TWO_HANDS, TURN_FOLLOW_ONE_HAND)
    auto_yaw = np.where(n_active > 0, np.clip(follow * azimuth, -cfg.max_turn, cfg.max_turn), 0.0)
    yaw = trunk[:, CH["yaw"]]
    yaw[np.isnan(yaw)] = auto_yaw[np.isnan(yaw)]

    leans = np.linspace(0.0, cfg.max_lean, LEAN_GRID)
    k = len(trunk)
    grid = np.repeat(trunk[:, None, :], LEAN_GRID, axis=1)
    grid[:, :, CH["pitch"]] = leans
    shoulders = body.trunk_points(grid.reshape(-1, len(TRUNK_CHANNELS)))[:, 4:6]
    dist = np.linalg.norm(hands[:, None] - shoulders.reshape(k, LEAN_GRID, 2, 3), axis=-1)
    excess = np.where(active[:, None, :], dist - cfg.reach_fraction * body.anthro.arm, -np.inf)
    worst = excess.max(axis=-1)  # (K, G)
    feasible = worst <= 0
    best = np.where(feasible.any(axis=1), feasible.argmax(axis=1), worst.argmin(axis=1))
    auto_pitch = np.where(n_active > 0, leans[best], 0.0)
    pitch = trunk[:, CH["pitch"]]
    pitch[np.isnan(pitch)] = auto_pitch[np.isnan(pitch)]

    head_yaw = trunk[:, CH["head_yaw"]]
    auto_head = np.where(n_active > 0, np.clip(azimuth - yaw, -HEAD_YAW_MAX, HEAD_YAW_MAX), 0)
    head_yaw[np.isnan(head_yaw)] = auto_head[np.isnan(head_yaw)]
    head_pitch = trunk[:, CH["head_pitch"]]
    auto_hp = np.clip(HEAD_PITCH_FOLLOW * pitch + np.where(n_active > 0, HEAD_PITCH_TASK, 0.0),
                      0.0, HEAD_PITCH_MAX)
    head_pitch[np.isnan(head_pitch)] = auto_hp[np.isnan(head_pitch)]
    return trunk


def fill_rest(body: Body, sites: Sites, hands: np.ndarray, offsets: np.ndarray,
               trunk: np.ndarray) -> np.ndarray:
    """Replace resting (NaN) wrist targets of keyframes by the ready pose of that posture."""
    shoulders = body.trunk_points(trunk)[:, 4:6]
    yaw = trunk[:, CH["yaw"]]
    rest = body.rest_wrists(shoulders, yaw)
    rest += yaw_frame(np.repeat((body.yaw + yaw)[:, None], 2, axis=1), offsets)
    rest = sites.clear_bench(rest, WRIST_ABOVE_SURFACE)  # a resting hand leans on the bench
    return np.where(np.isnan(hands), rest, hands)


def pose(body: Body, trunk: np.ndarray, hands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions ``(T, 15, 3)`` for trunk channels ``(T, 8)`` and wrist targets ``(T, 2, 3)``.

    Also returns how far each wrist fell short of its target ``(T, 2)`` (out-of-reach targets).
    """
    a = body.anthro
    points = body.trunk_points(trunk)  # pelvis, r_hip, l_hip, neck, r_shoulder, l_shoulder
    # Lower the body where a leg would have to straighten past its length (feet stay planted).
    to_hip = points[:, 1:3] - body.ankles
    reach = LEG_MAX_EXTENSION * a.leg
    rise = np.sqrt(np.maximum(reach**2 - to_hip[..., 0] ** 2 - to_hip[..., 1] ** 2, 0.0))
    drop = np.maximum(to_hip[..., 2] - rise, 0.0).max(axis=1)
    points[..., 2] -= drop[:, None]
    heading = body.yaw + trunk[:, CH["yaw"]]
    mirror = np.array([1.0, -1.0, 1.0])
    knee_local = np.array([KNEE_POLE, np.multiply(KNEE_POLE, mirror)])
    knee_heading = body.yaw + KNEE_TURN_FOLLOW * trunk[:, CH["yaw"]]
    knee_pole = yaw_frame(np.repeat(knee_heading[:, None], 2, 1), knee_local)
    knees, ankles = two_link(points[:, 1:3], np.broadcast_to(body.ankles, to_hip.shape),
                              a.thigh, a.shank, knee_pole, 1.0)
    arm_local = np.array([ARM_POLE, np.multiply(ARM_POLE, mirror)])
    arm_pole = yaw_frame(np.repeat(heading[:, None], 2, 1), arm_local)
    elbows, wrists = two_link(points[:, 4:6], hands, a.upper_arm, a.forearm, arm_pole,
                               ARM_MAX_EXTENSION)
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
