"""A small kinematic simulator of a robot touring the Eurobot table, with noisy odometry and LiDAR.

Independent of the physics world: the robot is a unicycle that follows a
scripted loop of waypoints; the LiDAR ray-casts the table's static faces
(plus optional extra segments, e.g. an opponent's box) with nav_core's exact
segment caster. Used by the localization and SLAM tests and benchmarks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eurobot_gym.table_map import table_lidar_segments
from nav_core.geometry import Pose2D, wrap_angle
from nav_core.laser import LaserScan
from nav_core.raycast import raycast_segments

# A loop that keeps 0.25 m from the borders and stays below the granary.
TOUR_WAYPOINTS = np.array(
    [
        [2.70, 1.30],
        [2.70, 0.30],
        [1.50, 0.45],
        [0.30, 0.30],
        [0.30, 1.30],
        [1.00, 1.05],
        [1.50, 0.55],
        [2.00, 1.05],
    ]
)


@dataclass(frozen=True)
class LidarModel:
    """A 2D LiDAR: beam count, range interval [m], range noise sigma [m], dropout probability."""

    n_beams: int = 360
    range_min: float = 0.12
    range_max: float = 3.5
    sigma: float = 0.01
    dropout: float = 0.0

    def scan(
        self,
        pose: Pose2D,
        rng: np.random.Generator,
        extra_segments: np.ndarray | None = None,
        stamp: float = 0.0,
    ) -> LaserScan:
        """A noisy scan from a sensor at ``pose`` (map frame); no-return beams read +inf."""
        segments = table_lidar_segments()
        if extra_segments is not None:
            segments = np.vstack((segments, extra_segments))
        inc = 2.0 * math.pi / self.n_beams
        angles_robot = -math.pi + inc * np.arange(self.n_beams)
        ranges = raycast_segments(pose.x, pose.y, angles_robot + pose.theta, segments, self.range_max)
        ranges = ranges + rng.normal(0.0, self.sigma, self.n_beams)
        if self.dropout > 0:
            ranges[rng.random(self.n_beams) < self.dropout] = np.nan
        ranges[ranges >= self.range_max] = np.inf
        return LaserScan(-math.pi, inc, ranges, self.range_min, self.range_max, stamp)


@dataclass(frozen=True)
class OdometryNoise:
    """Per-step wheel-odometry errors: relative sigmas on translation and rotation increments.

    trans_sigma: std of the translation error per metre travelled [-];
    rot_sigma: std of the rotation error per radian turned [-];
    rot_per_trans: std of heading error per metre travelled [rad/m] (slip).
    """

    trans_sigma: float = 0.02
    rot_sigma: float = 0.02
    rot_per_trans: float = 0.01


@dataclass
class TourSample:
    """One LiDAR instant of the tour: time [s], true pose, odometry pose, scan."""

    t: float
    true_pose: Pose2D
    odom_pose: Pose2D
    scan: LaserScan


def scripted_tour(
    rng: np.random.Generator,
    duration: float = 100.0,
    dt: float = 0.01,
    scan_rate: float = 10.0,
    speed: float = 0.4,
    lidar: LidarModel | None = None,
    odometry: OdometryNoise | None = None,
    start: Pose2D | None = None,
    waypoints: np.ndarray | None = None,
) -> list[TourSample]:
    """Drive the waypoint loop for ``duration`` s; one sample per LiDAR scan.

    The odometry pose starts equal to the true pose and drifts; the true path
    is a unicycle steered at the next waypoint, turning in place when the
    waypoint is more than 60 degrees off the heading.
    """
    lidar = lidar or LidarModel()
    odometry = odometry or OdometryNoise()
    waypoints = TOUR_WAYPOINTS if waypoints is None else np.asarray(waypoints, dtype=float)
    if start is None:
        start = Pose2D(waypoints[-1, 0], waypoints[-1, 1], 0.0)
    x, y, th = start.x, start.y, start.theta
    ox, oy, oth = x, y, th
    target = 0
    steps_per_scan = max(1, int(round(1.0 / (scan_rate * dt))))
    samples: list[TourSample] = []
    n_steps = int(round(duration / dt))
    for k in range(n_steps + 1):
        if k % steps_per_scan == 0:
            t = k * dt
            pose = Pose2D(x, y, th)
            samples.append(TourSample(t, pose, Pose2D(ox, oy, oth), lidar.scan(pose, rng, stamp=t)))
        if k == n_steps:
            break
        wx, wy = waypoints[target]
        if math.hypot(wx - x, wy - y) < 0.05:
            target = (target + 1) % len(waypoints)
            wx, wy = waypoints[target]
        err = wrap_angle(math.atan2(wy - y, wx - x) - th)
        omega = max(-2.0, min(2.0, 3.0 * err))
        v = 0.0 if abs(err) > math.radians(60) else speed * math.cos(err)
        # true motion (midpoint integration)
        dtrans, drot = v * dt, omega * dt
        x += dtrans * math.cos(th + 0.5 * drot)
        y += dtrans * math.sin(th + 0.5 * drot)
        th = wrap_angle(th + drot)
        # odometry's belief of the same motion, with noise
        n_trans = dtrans * (1.0 + rng.normal(0.0, odometry.trans_sigma))
        n_rot = drot * (1.0 + rng.normal(0.0, odometry.rot_sigma)) + rng.normal(
            0.0, odometry.rot_per_trans * abs(dtrans) + 1e-12
        )
        ox += n_trans * math.cos(oth + 0.5 * n_rot)
        oy += n_trans * math.sin(oth + 0.5 * n_rot)
        oth = wrap_angle(oth + n_rot)
    return samples
