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
    """Wheel-odometry errors of a differential-drive robot, systematic and random.

    Random-walk terms grow with the square root of the distance or angle
    travelled, so the accumulated drift does not depend on the integration
    step; systematic terms (a wheel-diameter or wheel-base calibration error)
    grow linearly and dominate over a match, as on real robots.

    trans_sigma: per-step white error on translation, relative [-];
    rot_sigma: per-step white error on rotation, relative [-];
    rot_per_trans: per-step white heading error per metre travelled [rad/m];
    trans_scale_error: systematic translation scale error (wheel diameter) [-];
    rot_scale_error: systematic rotation scale error (wheel base) [-];
    heading_bias: systematic heading drift per metre travelled (left/right
        wheel mismatch) [rad/m];
    trans_walk: random-walk translation error [m/sqrt(m)];
    rot_walk: random-walk rotation error per turned angle [rad/sqrt(rad)];
    heading_walk: random-walk heading error per travelled distance [rad/sqrt(m)].

    The defaults drift by up to 10-30 cm and 5-10 degrees over the 100 s
    tour (about 36 m driven and 53 rad turned), a calibrated but imperfect
    Eurobot base (the earlier per-step white noise alone drifted 2-5 cm);
    :meth:`ideal` has no error at all.
    """

    trans_sigma: float = 0.02
    rot_sigma: float = 0.02
    rot_per_trans: float = 0.01
    trans_scale_error: float = 0.005
    rot_scale_error: float = 0.005
    heading_bias: float = 0.002
    trans_walk: float = 0.005
    rot_walk: float = 0.01
    heading_walk: float = 0.005

    @classmethod
    def ideal(cls) -> "OdometryNoise":
        """Odometry that integrates the true motion exactly."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def measured(self, dtrans: float, drot: float, rng: np.random.Generator) -> tuple[float, float]:
        """What the encoders report for a true step of ``dtrans`` [m] and ``drot`` [rad]."""
        a_trans, a_rot = abs(dtrans), abs(drot)
        n_trans = dtrans * (1.0 + self.trans_scale_error) + rng.normal(
            0.0, self.trans_sigma * a_trans + self.trans_walk * math.sqrt(a_trans) + 1e-12
        )
        n_rot = (
            drot * (1.0 + self.rot_scale_error)
            + self.heading_bias * dtrans
            + rng.normal(
                0.0,
                self.rot_sigma * a_rot
                + self.rot_per_trans * a_trans
                + self.rot_walk * math.sqrt(a_rot)
                + self.heading_walk * math.sqrt(a_trans)
                + 1e-12,
            )
        )
        return n_trans, n_rot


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
    kidnap: tuple[float, Pose2D] | None = None,
) -> list[TourSample]:
    """Drive the waypoint loop for ``duration`` s; one sample per LiDAR scan.

    The odometry pose starts equal to the true pose and drifts; the true path
    is a unicycle steered at the next waypoint, turning in place when the
    waypoint is more than 60 degrees off the heading.

    kidnap: ``(time [s], pose)``: at that time the robot is carried to
        ``pose`` (map frame) without its odometry noticing, the kidnapped-robot
        test; it then drives on towards its current waypoint.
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
    kidnap_step = None if kidnap is None else int(math.ceil(kidnap[0] / dt - 1e-9))
    for k in range(n_steps + 1):
        if k == kidnap_step:
            x, y, th = kidnap[1].x, kidnap[1].y, kidnap[1].theta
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
        n_trans, n_rot = odometry.measured(dtrans, drot, rng)
        ox += n_trans * math.cos(oth + 0.5 * n_rot)
        oy += n_trans * math.sin(oth + 0.5 * n_rot)
        oth = wrap_angle(oth + n_rot)
    return samples
