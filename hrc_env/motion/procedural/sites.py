"""Task sites resolved in the world frame for one placed operator (:class:`Sites`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.motion.procedural.body import Body
from hrc_env.motion.procedural.config import TaskSites
from hrc_env.motion.procedural.constants import (
    HAMMER_RAISE,
    HANDS_ON_EDGE,
    ITEM_HOLD,
    ROBOT_BASE_CLEARANCE,
    WRIST_ABOVE_SURFACE,
)
from hrc_env.workcell import Workcell


@dataclass(frozen=True)
class Sites:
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
    def resolve(cls, cell: Workcell, s: TaskSites, body: Body) -> "Sites":
        top = cell.table_height
        wrist_z = top + WRIST_ABOVE_SURFACE
        bay = np.array([*cell.bay_position, wrist_z])
        half_x, half_y = cell.table_size[0] / 2, cell.table_size[1] / 2
        bench = np.array([-half_x, half_x, -half_y, half_y])

        def on_bench(offset) -> np.ndarray:
            return bay + np.array([offset[0], offset[1], 0.0])

        sign = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
        corners = bay + np.c_[sign * s.square_half, np.zeros(4)]
        impact_target = on_bench(s.strike[:2]) + [0.0, 0.0, s.strike[2] - WRIST_ABOVE_SURFACE]
        toward_op = body.base - impact_target
        toward_op[2] = 0.0
        toward_op /= np.linalg.norm(toward_op)
        left = np.array([toward_op[1], -toward_op[0], 0.0])  # the operator's left at the item
        impact = impact_target + s.hammer_handle * toward_op
        raise_offset = HAMMER_RAISE[0] * toward_op + np.array([0.0, 0.0, HAMMER_RAISE[1]])
        edge = _ray_into_box(body.base[:2], body.yaw, bench)
        edge_hands = None
        if edge is not None:
            inward, apart = HANDS_ON_EDGE
            edge_hands = np.array([body.at(edge + inward, -apart, wrist_z),
                                   body.at(edge + inward, apart, wrist_z)])
        tile_c = bay[:2] + np.asarray(s.tile_centre)
        return cls(
            top=top, bench=bench, bay=bay, corners=corners,
            own_bay=on_bench(s.own_bay), light_delivery=on_bench(s.light_delivery),
            heavy_delivery=body.at(s.heavy_delivery[0], s.heavy_delivery[1],
                                   s.heavy_delivery[2] + WRIST_ABOVE_SURFACE),
            tile=np.array([*tile_c, *s.tile_half]), tile_z=wrist_z + s.tile_thickness,
            impact=impact, item_hold=impact_target + ITEM_HOLD * left,
            raise_offset=raise_offset,
            shelf=body.at(s.shelf[0], s.shelf[1], cell.shelf_height + WRIST_ABOVE_SURFACE),
            robot_zone=np.asarray(s.robot_zone, dtype=float),
            robot_pose=cell.robot_base_transform(), edge_hands=edge_hands,
        )

    def off_robot_base(self, wrists: np.ndarray) -> np.ndarray:
        """Push wrists ``(..., 3)`` horizontally out of the robot's base column."""
        d = wrists[..., :2] - self.robot_pose[:2, 3]
        dist = np.linalg.norm(d, axis=-1, keepdims=True)
        scale = np.maximum(ROBOT_BASE_CLEARANCE / np.maximum(dist, 1e-9), 1.0)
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
