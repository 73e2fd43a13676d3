"""LiDAR scans (sensor_msgs/LaserScan semantics) and the likelihood field of a map.

Invalid readings (NaN, +-inf, below ``range_min`` or at/above ``range_max``,
i.e. "no return") are not obstacles: they are dropped by :meth:`LaserScan.valid_mask`
and never reach a measurement model or a map update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from .geometry import Pose2D
from .grid import OccupancyGrid
from .kernels import cell_values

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
        return _valid_mask(self.ranges, float(self.range_min), float(self.range_max))

    def points_robot(self) -> np.ndarray:
        """(M, 2) end points of the valid beams in the robot frame [m]."""
        r, ca, sa = self._valid_polar()
        sp = self.sensor_pose
        return _end_points(r, ca, sa, sp.x, sp.y, 0.0, 0.0, 1.0, 0.0, False)

    def points_map(self, robot_pose: Pose2D) -> np.ndarray:
        """(M, 2) end points of the valid beams in the map frame, for a robot at ``robot_pose`` [m]."""
        r, ca, sa = self._valid_polar()
        sp = self.sensor_pose
        return _end_points(r, ca, sa, sp.x, sp.y, robot_pose.x, robot_pose.y, math.cos(robot_pose.theta),
                           math.sin(robot_pose.theta), True)

    def _valid_polar(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Range [m] and the cosine and sine of the robot-frame bearing of every valid beam."""
        idx = valid_indices(self.ranges, float(self.range_min), float(self.range_max))
        r, a = beam_polar(self.ranges, idx, float(self.angle_min), float(self.angle_increment),
                          float(self.sensor_pose.theta))
        return r, np.cos(a), np.sin(a)


@numba.njit(cache=True)
def _valid_mask(ranges, range_min, range_max):
    out = np.empty(ranges.shape[0], dtype=np.bool_)
    for i in range(ranges.shape[0]):
        r = ranges[i]
        out[i] = math.isfinite(r) and r >= range_min and r < range_max
    return out


@numba.njit(cache=True)
def valid_indices(ranges, range_min, range_max):
    """Indices of the valid readings (:meth:`LaserScan.valid_mask`: finite, in [range_min, range_max))."""
    idx = np.empty(ranges.shape[0], dtype=np.int64)
    m = 0
    for i in range(ranges.shape[0]):
        r = ranges[i]
        if math.isfinite(r) and r >= range_min and r < range_max:
            idx[m] = i
            m += 1
    return idx[:m]


@numba.njit(cache=True)
def beam_polar(ranges, idx, angle_min, angle_increment, theta):
    """Range [m] and robot-frame bearing ``angle_min + angle_increment * i + theta`` [rad] of the
    beams ``idx`` (:attr:`LaserScan.angles` plus the sensor's yaw)."""
    m = idx.shape[0]
    r = np.empty(m)
    a = np.empty(m)
    for k in range(m):
        i = idx[k]
        r[k] = ranges[i]
        a[k] = angle_min + angle_increment * i + theta
    return r, a


@numba.njit(cache=True)
def _end_points(r, ca, sa, sx, sy, x, y, c, s, to_map):
    """(M, 2) end points ``(sx + r cos a, sy + r sin a)`` in the robot frame, or, with ``to_map``,
    those placed at the robot pose (x, y) of heading cosine and sine (c, s)."""
    m = r.shape[0]
    out = np.empty((m, 2))
    for k in range(m):
        px = sx + r[k] * ca[k]
        py = sy + r[k] * sa[k]
        if to_map:
            out[k, 0] = x + c * px - s * py
            out[k, 1] = y + s * px + c * py
        else:
            out[k, 0] = px
            out[k, 1] = py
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
        return cell_values(pts, self.distance, info.origin.x, info.origin.y, info.resolution, self.max_distance)
