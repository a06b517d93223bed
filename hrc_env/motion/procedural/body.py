"""The operator's body: per-seed :class:`Anthropometry` and the :class:`Body` placed in the
cell on planted feet (trunk geometry, rest wrists, head).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.motion.procedural.config import ProceduralConfig
from hrc_env.motion.procedural.constants import (
    ANKLE_HEIGHT,
    CH,
    FOREARM,
    HIP_JOINT_WIDTH,
    LEG_SLACK,
    NECK_ABOVE_SHOULDERS,
    NOSE_FORWARD,
    NOSE_UP,
    PROPORTION_CLIP,
    REST_WRIST,
    SHANK,
    SHOULDER_ABOVE_HIP,
    SHOULDER_JOINT_WIDTH,
    STAGGER,
    STANCE_WIDER,
    THIGH,
    TRUNK_CHANNELS,
    UPPER_ARM,
)
from hrc_env.motion.procedural.kinematics import rotation, yaw_frame
from hrc_env.workcell import Workcell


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
        shares = np.array([ANKLE_HEIGHT, SHANK, THIGH, HIP_JOINT_WIDTH, SHOULDER_ABOVE_HIP,
                           SHOULDER_JOINT_WIDTH, NECK_ABOVE_SHOULDERS, UPPER_ARM, FOREARM,
                           NOSE_FORWARD, NOSE_UP])
        jitter = np.clip(rng.normal(1.0, config.proportion_jitter, shares.size),
                         1 - PROPORTION_CLIP, 1 + PROPORTION_CLIP)
        return cls(h, *(float(v) for v in h * shares * jitter))




@dataclass(frozen=True)
class Body:
    """One seeded operator standing in the cell: segment lengths, stance and local geometry."""

    anthro: Anthropometry
    base: np.ndarray  # (3,) floor point under the pelvis
    yaw: float  # facing direction
    ankles: np.ndarray  # (2, 3) right, left: planted
    pelvis_height: float
    trunk_local: np.ndarray  # (5, 3) r_hip, l_hip, neck, r_shoulder, l_shoulder (fwd, left, up)

    @classmethod
    def place(cls, anthro: Anthropometry, rng: np.random.Generator, cfg: ProceduralConfig,
              cell: Workcell) -> "Body":
        radius = cfg.position_jitter * np.sqrt(rng.uniform())
        angle = rng.uniform(0, 2 * np.pi)
        base = np.array([cell.operator_position[0] + radius * np.cos(angle),
                         cell.operator_position[1] + radius * np.sin(angle), 0.0])
        yaw = float(cell.operator_yaw + rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter))
        half_stance = anthro.hip_width / 2 + rng.uniform(*STANCE_WIDER)
        stagger = rng.uniform(-STAGGER, STAGGER)  # left foot ahead when positive
        feet_local = np.array([[-stagger / 2, -half_stance, 0.0], [stagger / 2, half_stance, 0.0]])
        ankles = base + yaw_frame(np.full(2, yaw), feet_local)
        ankles[:, 2] = anthro.ankle_height
        spread = np.hypot(stagger / 2, half_stance - anthro.hip_width / 2)
        pelvis_height = anthro.ankle_height + np.sqrt((LEG_SLACK * anthro.leg) ** 2 - spread**2)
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
        p = self.base + yaw_frame(np.array(self.yaw), np.array([forward, left, 0.0]))
        p[2] = z
        return p

    def pelvis(self, trunk: np.ndarray) -> np.ndarray:
        """``(N, 3)`` pelvis positions for trunk channels ``(N, 8)``."""
        shift = np.stack([trunk[:, CH["forward"]], trunk[:, CH["left"]],
                          np.zeros(len(trunk))], axis=-1)
        p = self.base + yaw_frame(np.full(len(trunk), self.yaw), shift)
        p[:, 2] = self.pelvis_height - trunk[:, CH["drop"]]
        return p

    def trunk_points(self, trunk: np.ndarray) -> np.ndarray:
        """``(N, 6, 3)`` pelvis, r_hip, l_hip, neck, r_shoulder, l_shoulder for ``(N, 8)``."""
        rot = rotation(self.yaw + trunk[:, CH["yaw"]], trunk[:, CH["pitch"]],
                        trunk[:, CH["roll"]])
        pelvis = self.pelvis(trunk)
        points = pelvis[:, None, :] + np.swapaxes(rot @ self.trunk_local.T, 1, 2)
        return np.concatenate([pelvis[:, None, :], points], axis=1)

    def nose(self, neck: np.ndarray, trunk: np.ndarray) -> np.ndarray:
        """Nose from the neck: head turned by trunk yaw + head yaw, pitched in the world frame."""
        a = self.anthro
        heading = self.yaw + trunk[:, CH["yaw"]] + trunk[:, CH["head_yaw"]]
        rot = rotation(heading, trunk[:, CH["head_pitch"]], np.zeros(len(trunk)))
        return neck + rot @ np.array([a.nose_forward, 0.0, a.nose_up])

    def rest_wrists(self, shoulders: np.ndarray, trunk_yaw: np.ndarray) -> np.ndarray:
        """``(N, 2, 3)`` relaxed ready-pose wrists, below and ahead of ``shoulders`` (N, 2, 3)."""
        local = np.array([REST_WRIST, REST_WRIST]) * self.anthro.arm
        local[1, 1] *= -1  # mirror for the left hand
        yaw = np.broadcast_to((self.yaw + trunk_yaw)[:, None], shoulders.shape[:2])
        return shoulders + yaw_frame(yaw, local)

    def upright_rest(self) -> np.ndarray:
        """``(2, 3)`` rest wrists of the upright neutral pose (for movement timing)."""
        trunk = np.zeros((1, len(TRUNK_CHANNELS)))
        return self.rest_wrists(self.trunk_points(trunk)[:, 4:6], trunk[:, 0])[0]

    def azimuth(self, points: np.ndarray) -> np.ndarray:
        """Angle of world ``points`` (..., 3) from the facing direction (rad, + to the left)."""
        d = np.asarray(points)[..., :2] - self.base[:2]
        return (np.arctan2(d[..., 1], d[..., 0]) - self.yaw + np.pi) % (2 * np.pi) - np.pi
