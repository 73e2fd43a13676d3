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
class Tour:
    """A closed path for :func:`scripted_tour`: name, waypoints (N, 2) [m], cruise speed [m/s]."""

    name: str
    waypoints: np.ndarray
    speed: float


def loop_tour() -> Tour:
    """The original loop (TOUR_WAYPOINTS) at 0.4 m/s."""
    return Tour("loop", TOUR_WAYPOINTS, 0.4)


def reverse_loop_tour() -> Tour:
    """The original loop driven the other way round, faster (0.6 m/s)."""
    return Tour("reverse-fast", TOUR_WAYPOINTS[::-1].copy(), 0.6)


def figure_eight_tour(n_points: int = 24) -> Tour:
    """A figure-eight over the table's free width (lobes about x = 0.55 and 2.45 m), 0.35 m/s."""
    t = 2.0 * math.pi * np.arange(n_points) / n_points
    pts = np.column_stack((1.5 + 1.15 * np.sin(t), 0.8 + 0.45 * np.sin(2.0 * t)))
    return Tour("figure-eight", pts, 0.35)


def back_and_forth_tour() -> Tour:
    """Lawnmower rows along the table (y = 0.3, 0.65, 1.0, 1.3 m) and straight back, 0.45 m/s."""
    rows = [0.3, 0.65, 1.0, 1.3]
    pts = []
    for k, y in enumerate(rows):
        xs = (0.3, 2.7) if k % 2 == 0 else (2.7, 0.3)
        pts += [(xs[0], y), (xs[1], y)]
    return Tour("back-and-forth", np.array(pts), 0.45)


def random_waypoint_tour(rng: np.random.Generator, n_points: int = 10) -> Tour:
    """Waypoints drawn uniformly over the free area below the granary (0.3-2.7 x 0.3-1.3 m),
    at least 0.4 m apart, with a cruise speed drawn in 0.3-0.5 m/s."""
    pts: list[tuple[float, float]] = []
    while len(pts) < n_points:
        p = (float(rng.uniform(0.3, 2.7)), float(rng.uniform(0.3, 1.3)))
        if not pts or math.hypot(p[0] - pts[-1][0], p[1] - pts[-1][1]) >= 0.4:
            pts.append(p)
    return Tour("random", np.array(pts), float(rng.uniform(0.3, 0.5)))


def benchmark_tours(seed: int = 0) -> list[Tour]:
    """Five different paths about the table: loop, reverse-fast, figure-eight, back-and-forth, random."""
    return [loop_tour(), reverse_loop_tour(), figure_eight_tour(), back_and_forth_tour(),
            random_waypoint_tour(np.random.default_rng(seed))]


@dataclass(frozen=True)
class LidarModel:
    """A 2D LiDAR: beam count, range interval [m], range noise sigma [m], dropout probability.

    With only those fields set (the default), a scan draws ``normal(0, sigma,
    n_beams)`` then, if ``dropout > 0``, ``random(n_beams)``: the original
    model, draw for draw. The other fields switch on an error model in the
    manner of the env's LiDAR (``eurobot_gym.world.sensors``), computed here
    on this simulator's own ray cast:

    range_scale: a reading is ``range_scale`` times the true range, plus noise [-];
    sigma_per_m: noise sigma growing with the range, added to ``sigma`` [m/m];
    grazing_dropout: probability that a return is lost edge-on, reached linearly
        from ``grazing_onset`` (angle of incidence to the face's normal) [-, rad];
    spurious_rate: probability that a beam returns a uniform range between
        ``range_min`` and its true range (dust, a cable, the robot's own mast) [-];
    mixed_pixel_rate: probability that a beam next to a depth step of more than
        ``mixed_pixel_threshold`` [m] returns a range between the two sides [-].

    With the error model on, a scan draws ``standard_normal(n_beams)`` then
    ``random((5, n_beams))`` (dropout, spurious pick, spurious range,
    mixed-pixel pick, mixed-pixel fraction).
    """

    n_beams: int = 360
    range_min: float = 0.12
    range_max: float = 3.5
    sigma: float = 0.01
    dropout: float = 0.0
    range_scale: float = 1.0
    sigma_per_m: float = 0.0
    grazing_dropout: float = 0.0
    grazing_onset: float = math.radians(60.0)
    spurious_rate: float = 0.0
    mixed_pixel_rate: float = 0.0
    mixed_pixel_threshold: float = 0.1

    @classmethod
    def biased(cls, sigma: float = 0.015, range_scale: float = 1.01) -> "LidarModel":
        """The default sensor with more noise (1.5 cm) and a range scale error (+1 %)."""
        return cls(sigma=sigma, range_scale=range_scale)

    @classmethod
    def realistic(cls, range_scale: float = 1.0) -> "LidarModel":
        """An RPLIDAR A2-class unit, the figures of the env's ``realistic`` LiDAR preset.

        400 beams at 10 Hz, 0.15-12 m; noise 2 mm + 1 % of the range; 1 % lost
        points; returns lost beyond 60 degrees of incidence, up to 90 % edge-on;
        a spurious short return every ~500 beams; mixed pixels on 30 % of the
        beams at a depth step over 10 cm. The env draws this unit's range scale
        within +-1 %; here it is an argument, so that a benchmark can fix it.
        """
        return cls(n_beams=400, range_min=0.15, range_max=12.0, sigma=0.002, dropout=0.01,
                   range_scale=range_scale, sigma_per_m=0.01, grazing_dropout=0.9,
                   grazing_onset=math.radians(60.0), spurious_rate=0.002, mixed_pixel_rate=0.3,
                   mixed_pixel_threshold=0.1)

    @property
    def uses_error_model(self) -> bool:
        """Whether any term beyond constant noise and dropout is on."""
        return (self.range_scale != 1.0 or self.sigma_per_m > 0 or self.grazing_dropout > 0
                or self.spurious_rate > 0 or self.mixed_pixel_rate > 0)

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
        if self.uses_error_model:
            ranges = self._modelled_ranges(pose, angles_robot + pose.theta, segments, rng)
            return LaserScan(-math.pi, inc, ranges, self.range_min, self.range_max, stamp)
        ranges = raycast_segments(pose.x, pose.y, angles_robot + pose.theta, segments, self.range_max)
        ranges = ranges + rng.normal(0.0, self.sigma, self.n_beams)
        if self.dropout > 0:
            ranges[rng.random(self.n_beams) < self.dropout] = np.nan
        ranges[ranges >= self.range_max] = np.inf
        return LaserScan(-math.pi, inc, ranges, self.range_min, self.range_max, stamp)

    def _modelled_ranges(
        self, pose: Pose2D, angles: np.ndarray, segments: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        n = self.n_beams
        exact, cos_incidence = _cast_with_incidence(pose.x, pose.y, angles, segments, self.range_max)
        z = rng.standard_normal(n)
        u = rng.random((5, n))
        finite = np.isfinite(exact)
        r = exact.copy()
        if self.mixed_pixel_rate > 0:
            # the neighbour across the larger depth step (the sweep is a full turn), if over the threshold
            other = exact.copy()
            step = np.full(n, self.mixed_pixel_threshold)
            for nb in (np.roll(exact, 1), np.roll(exact, -1)):
                with np.errstate(invalid="ignore"):
                    d = np.abs(nb - exact)
                take = np.isfinite(nb) & finite & (d > step)
                other[take] = nb[take]
                step[take] = d[take]
            mixed = finite & (u[3] < self.mixed_pixel_rate)
            r[mixed] = exact[mixed] + u[4, mixed] * (other[mixed] - exact[mixed])
        ok = np.isfinite(r)
        r[ok] = self.range_scale * r[ok] + (self.sigma + self.sigma_per_m * r[ok]) * z[ok]
        p = np.full(n, self.dropout)
        cos_onset = math.cos(self.grazing_onset)
        if self.grazing_dropout > 0:
            graze = finite & (cos_incidence < cos_onset)
            p[graze] += (1.0 - p[graze]) * self.grazing_dropout * (cos_onset - cos_incidence[graze]) / cos_onset
        lost = u[0] < p
        spurious = ~lost & (u[1] < self.spurious_rate)
        top = np.minimum(exact, self.range_max)
        r[spurious] = self.range_min + u[2, spurious] * np.maximum(top[spurious] - self.range_min, 0.0)
        r[lost] = np.inf
        r[r >= self.range_max] = np.inf
        return r


def _cast_with_incidence(
    ox: float, oy: float, angles: np.ndarray, segments: np.ndarray, max_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact ranges along map-frame ``angles`` from (ox, oy) (+inf: nothing within ``max_range``) and
    the cosine of each ray's angle to the normal of the face it hits (1 when none)."""
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ax, ay = segments[None, :, 0], segments[None, :, 1]
    ex, ey = segments[None, :, 2] - ax, segments[None, :, 3] - ay
    denom = dx * ey - dy * ex
    wx, wy = ax - ox, ay - oy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom
        u = (wx * dy - wy * dx) / denom
    valid = (denom != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0) & (t <= max_range)
    t = np.where(valid, t, np.inf)
    hit = np.argmin(t, axis=1)
    rows = np.arange(len(angles))
    ranges = t[rows, hit]
    seg_len = np.hypot(ex[0, hit], ey[0, hit])
    cos_incidence = np.abs(dx[:, 0] * ey[0, hit] - dy[:, 0] * ex[0, hit]) / seg_len
    cos_incidence[~np.isfinite(ranges)] = 1.0
    return ranges, cos_incidence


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


LIDAR_MODELS: dict[str, LidarModel] = {
    "1 cm": LidarModel(),
    "1.5 cm + 1% scale": LidarModel.biased(sigma=0.015, range_scale=1.01),
    "RPLIDAR A2": LidarModel.realistic(range_scale=1.01),
}
"""The LiDARs the table benchmarks (SLAM, localization) report each figure for: the project's own
(1 cm noise), a noisier one with a 1 % range scale error, and a datasheet-grade RPLIDAR A2-class unit
(range-proportional noise, grazing dropouts, spurious and mixed-pixel returns) reading 1 % long."""


def tour_samples(tour: Tour, lidar: LidarModel, seed: int, duration: float = 100.0) -> list[TourSample]:
    """The tour's samples under ``lidar``, odometry noise and LiDAR draws from ``seed``."""
    return scripted_tour(np.random.default_rng(seed), duration=duration, speed=tour.speed, lidar=lidar,
                         odometry=OdometryNoise(), waypoints=tour.waypoints)
