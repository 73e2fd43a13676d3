"""LiDAR scans (sensor_msgs/LaserScan semantics) and the likelihood field of a map.

Invalid readings (NaN, +-inf, below ``range_min`` or at/above ``range_max``,
i.e. "no return") are not obstacles: they are dropped by :meth:`LaserScan.valid_mask`
and never reach a measurement model or a map update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .geometry import Pose2D
from .grid import OccupancyGrid

__all__ = ["LaserScan", "LikelihoodField"]


@dataclass(frozen=True)
class LaserScan:
    """One LiDAR sweep in the sensor frame.

    angle_min: angle of the first beam [rad]; angle_increment: between beams
    [rad]; ranges: one reading per beam [m]; range_min, range_max: valid
    interval [m]; stamp: acquisition time [s]; sensor_pose: the sensor's pose
    in the robot frame (mounting offset) [m, rad].
    """

    angle_min: float
    angle_increment: float
    ranges: np.ndarray
    range_min: float = 0.12
    range_max: float = 3.5
    stamp: float = 0.0
    sensor_pose: Pose2D = Pose2D()

    def __post_init__(self) -> None:
        ranges = np.asarray(self.ranges, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "ranges", ranges)

    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the sensor frame [rad]."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def valid_mask(self) -> np.ndarray:
        """Boolean per beam: a finite reading in [range_min, range_max)."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r < self.range_max)

    def points_robot(self) -> np.ndarray:
        """(M, 2) end points of the valid beams in the robot frame [m]."""
        mask = self.valid_mask()
        r = self.ranges[mask]
        a = self.angles[mask] + self.sensor_pose.theta
        sp = self.sensor_pose
        return np.column_stack((sp.x + r * np.cos(a), sp.y + r * np.sin(a)))

    def points_map(self, robot_pose: Pose2D) -> np.ndarray:
        """(M, 2) end points of the valid beams in the map frame, for a robot at ``robot_pose`` [m]."""
        pts = self.points_robot()
        c, s = math.cos(robot_pose.theta), math.sin(robot_pose.theta)
        out = np.empty_like(pts)
        out[:, 0] = robot_pose.x + c * pts[:, 0] - s * pts[:, 1]
        out[:, 1] = robot_pose.y + s * pts[:, 0] + c * pts[:, 1]
        return out


class LikelihoodField:
    """Distance from every cell to the nearest occupied cell, capped at ``max_distance`` [m].

    The basis of the likelihood-field measurement model: a beam end point's
    likelihood depends only on its distance to the nearest obstacle. Points
    off the map get ``max_distance``.
    """

    def __init__(self, grid: OccupancyGrid, max_distance: float = 0.5, occupied_threshold: int = 65) -> None:
        if not (math.isfinite(max_distance) and max_distance > 0):
            raise ValueError(f"max_distance must be > 0 m (got {max_distance!r})")
        self.info = grid.info
        self.max_distance = float(max_distance)
        occupied = grid.occupied_mask(occupied_threshold)
        if occupied.any():
            dist = ndimage.distance_transform_edt(~occupied) * grid.info.resolution
        else:
            dist = np.full(occupied.shape, np.inf)
        self.distance = np.minimum(dist, self.max_distance).astype(np.float64)

    def distance_at(self, points_map: np.ndarray) -> np.ndarray:
        """Distance [m] to the nearest obstacle for each (N, 2) map point (max_distance off the map)."""
        pts = np.asarray(points_map, dtype=np.float64).reshape(-1, 2)
        info = self.info
        with np.errstate(invalid="ignore"):
            fx = np.floor((pts[:, 0] - info.origin.x) / info.resolution)
            fy = np.floor((pts[:, 1] - info.origin.y) / info.resolution)
        ok = (fx >= 0) & (fx < info.width) & (fy >= 0) & (fy < info.height)
        out = np.full(len(pts), self.max_distance)
        out[ok] = self.distance[fy[ok].astype(np.int64), fx[ok].astype(np.int64)]
        return out
