"""Where things stand in the CHICO cell: workbench, robot base and the operator's place.

One world frame for everything (metres, z up, origin on the floor under the workbench centre):
the 0.9 m x 0.6 m workbench runs along x, the iiwa is mounted on its top at the +x end facing
-x, and the operator stands at the -y long side facing +y, so that the operator's hands and
the robot share the bench top, as in CHICO's (dis-)assembly station.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Workcell:
    """Geometry of the cell. All lengths in metres, angles in radians."""

    table_size: tuple[float, float] = (0.9, 0.6)
    """Bench top extent along x and y (CHICO paper, appendix: 0.9 m x 0.6 m)."""
    table_height: float = 0.85
    """Height of the bench top above the floor (a standard assembly bench)."""
    table_thickness: float = 0.04
    robot_base: tuple[float, float, float] = (0.38, 0.0, 0.85)
    """Robot base on the bench top, 7 cm in from its +x end."""
    robot_yaw: float = np.pi
    """Robot base rotation about z: pi points its x axis along -x, over the bench."""
    operator_position: tuple[float, float] = (-0.20, -0.52)
    """Floor point under the operator's pelvis in the default placement: 22 cm behind the bench
    edge (where a person stands to work without leaning far), 0.58 m along the bench from the
    robot base, so that a parked arm is about 0.2 m from an operator at rest (median) and only
    the reaches into the bay and in front of the robot come close."""
    operator_yaw: float = np.pi / 2
    """Direction the operator faces (angle of the facing vector from +x): +y, over the bench."""
    shelf_height: float = 1.70
    """Height of the shelf the operator lifts to (CHICO's "High Lift")."""
    bay_position: tuple[float, float] = field(default=(-0.05, 0.12))
    """The bay the robot loads (x, y on the bench top), within the operator's reach."""

    @property
    def table_top(self) -> float:
        return self.table_height

    def robot_base_transform(self) -> np.ndarray:
        """4x4 homogeneous transform from the robot base frame to the world frame."""
        c, s = np.cos(self.robot_yaw), np.sin(self.robot_yaw)
        t = np.eye(4)
        t[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        t[:3, 3] = self.robot_base
        return t

    def world_to_robot_base(self, points: np.ndarray) -> np.ndarray:
        """Express world points ``(..., 3)`` in the robot base frame."""
        t = self.robot_base_transform()
        return (np.asarray(points) - t[:3, 3]) @ t[:3, :3]


DEFAULT_WORKCELL = Workcell()
