"""The robot's sensors on the physics world: LiDAR, wheel odometry, camera detections.

Each sensor draws its noise from its own Generator (spawned from the env's),
so adding or removing one sensor does not change the others' noise.
"""

from __future__ import annotations

import math
import statistics

import numba
import numpy as np

from nav_core.geometry import Pose2D, Twist2D, wrap_angle
from nav_core.kernels import py_hypot, wrap_angle_k
from nav_core.laser import LaserScan
from nav_core.raycast import first_hit, first_hit_segment, polygon_segments, raycast_segments

from .. import rules
from ..messages import CrateDetection, Odometry, PantryDetection
from ..rules import Team
from ..table_map import table_lidar_segments
from .config import CameraConfig, LidarConfig, OdometryConfig
from .physics import TableWorld

__all__ = ["Lidar", "WheelOdometry", "Camera"]


class Lidar:
    """A 2D LiDAR at the robot's centre: exact ray casting, then the error model of LidarConfig.

    Beams run counter-clockwise from -pi in the robot frame. Sees the static
    faces taller than the mount height and the other robot (robots are taller
    than any mount height); crates (0.03 m) only if mounted below them.

    With the config's error model off (the default: constant noise and
    dropout only), a scan draws ``normal(0, noise_sigma, n_beams)`` then
    ``random(n_beams)`` for the dropouts, as the sensor always did. With it on,
    each scan draws ``standard_normal(n_beams)`` then ``random((5, n_beams))``
    (dropout, spurious pick, spurious range, mixed-pixel pick, mixed-pixel
    fraction), whatever terms are on. ``range_scale``: this unit's range
    scale [-] (a reading is range_scale times the range, plus noise), its
    spread drawn once, when the sensor is built, if range_scale_spread > 0.
    """

    def __init__(self, config: LidarConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self._static = table_lidar_segments(config.mount_height)
        self._increment = 2.0 * math.pi / config.n_beams
        self._beam_angles = -math.pi + self._increment * np.arange(config.n_beams)
        self._error_model = config.uses_error_model
        spread = config.range_scale_spread
        self.range_scale = 1.0 + config.range_scale_error + (rng.uniform(-spread, spread) if spread > 0 else 0.0)

    def scan(self, world: TableWorld, team: Team, noisy: bool = True) -> LaserScan:
        """One sweep from ``team``'s robot at the world's current time (``noisy=False``: the exact ranges)."""
        cfg = self.config
        pose = world.robot_pose(team)
        parts = [self._static, polygon_segments(world.robot_footprint(team.opponent))]
        if rules.CRATE_HEIGHT > cfg.mount_height:
            for crate in world.crates():
                if crate.holder is None:
                    parts.append(_crate_segments(crate.x, crate.y, crate.yaw))
        segments = np.vstack(parts)
        angles = self._beam_angles + pose.theta
        if noisy and self._error_model:
            ranges = self._modelled_ranges(pose.x, pose.y, angles, segments)
            return LaserScan(-math.pi, self._increment, ranges, cfg.range_min, cfg.range_max, world.time)
        ranges = raycast_segments(pose.x, pose.y, angles, segments, cfg.range_max)
        if noisy:
            if cfg.noise_sigma > 0:
                ranges = ranges + self.rng.normal(0.0, cfg.noise_sigma, cfg.n_beams)
            if cfg.dropout > 0:
                ranges[self.rng.random(cfg.n_beams) < cfg.dropout] = np.inf
        ranges[ranges >= cfg.range_max] = np.inf
        return LaserScan(-math.pi, self._increment, ranges, cfg.range_min, cfg.range_max, world.time)

    def _modelled_ranges(self, x: float, y: float, angles: np.ndarray, segments: np.ndarray) -> np.ndarray:
        """The ranges of one sweep from (x, y) along map-frame ``angles`` under the full error model [m]."""
        cfg = self.config
        n = cfg.n_beams
        exact = np.empty(n)
        cos_incidence = np.empty(n)
        _cast_with_incidence(x, y, angles, segments, cfg.range_max, exact, cos_incidence)
        z = self.rng.standard_normal(n)
        u = self.rng.random((5, n))
        out = np.empty(n)
        _apply_error_model(exact, cos_incidence, z, u, self.range_scale, cfg.noise_sigma, cfg.noise_sigma_per_m,
                           cfg.dropout, cfg.grazing_dropout, math.cos(cfg.grazing_onset), cfg.spurious_rate,
                           cfg.mixed_pixel_rate, cfg.mixed_pixel_threshold, cfg.range_min, cfg.range_max, out)
        return out


@numba.njit(cache=True)
def _cast_with_incidence(ox, oy, angles, segments, max_range, ranges, cos_incidence):
    """nav_core.raycast's exact cast (:func:`~nav_core.raycast.first_hit_segment`, so the same ranges),
    keeping the segment each ray hits: ranges[i] is the distance along ray i to the first segment within
    ``max_range`` (+inf when none), cos_incidence[i] the cosine of the ray's angle to that segment's
    normal (1 when nothing is hit)."""
    for i in range(angles.shape[0]):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best, hit = first_hit_segment(ox, oy, dx, dy, segments, max_range)
        if hit < 0:
            ranges[i] = np.inf
            cos_incidence[i] = 1.0
        else:
            ex = segments[hit, 2] - segments[hit, 0]
            ey = segments[hit, 3] - segments[hit, 1]
            ranges[i] = best
            cos_incidence[i] = abs(dx * ey - dy * ex) / math.sqrt(ex * ex + ey * ey)


@numba.njit(cache=True)
def _apply_error_model(exact, cos_incidence, z, u, scale, sigma0, sigma_per_m, dropout, grazing, cos_onset,
                       spurious, mixed, threshold, range_min, range_max, out):
    """LidarConfig's error model on one sweep's exact ranges (+inf: no hit), into ``out``.

    z: a standard normal per beam; u: (5, n) uniforms per beam: dropout, spurious pick, spurious
    range, mixed-pixel pick, mixed-pixel fraction. The beams are a full turn, so beam 0 and beam
    n - 1 are neighbours.
    """
    n = exact.shape[0]
    for i in range(n):
        true = exact[i]
        r = true
        if mixed > 0.0 and math.isfinite(true) and u[3, i] < mixed:
            # the neighbour across the larger depth step, if one exceeds the threshold
            other = true
            step = threshold
            for j in ((i + n - 1) % n, (i + 1) % n):
                d = abs(exact[j] - true)
                if math.isfinite(exact[j]) and d > step:
                    other = exact[j]
                    step = d
            r = true + u[4, i] * (other - true)
        if math.isfinite(r):
            r = scale * r + (sigma0 + sigma_per_m * r) * z[i]
        p = dropout
        if grazing > 0.0 and math.isfinite(true) and cos_incidence[i] < cos_onset:
            p = p + (1.0 - p) * grazing * (cos_onset - cos_incidence[i]) / cos_onset
        if u[0, i] < p:
            r = np.inf
        elif u[1, i] < spurious:
            top = min(true, range_max)
            r = range_min + u[2, i] * max(top - range_min, 0.0)
        out[i] = np.inf if r >= range_max else r


def _crate_segments(x: float, y: float, yaw: float) -> np.ndarray:
    hl, hw = 0.5 * rules.CRATE_LENGTH, 0.5 * rules.CRATE_WIDTH
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    world = np.column_stack((x + c * corners[:, 0] - s * corners[:, 1], y + s * corners[:, 0] + c * corners[:, 1]))
    return polygon_segments(world)


class _NormalBlocks:
    """Standard normals of a Generator, drawn a block at a time into an array read in order: the
    same numbers as drawing them one by one (numpy fills an array element by element)."""

    def __init__(self, rng: np.random.Generator, block: int = 256) -> None:
        self.rng = rng
        self._block = block
        self._buffer = np.empty(0)
        self._next = 0

    def reserve(self, n: int) -> tuple[np.ndarray, int]:
        """(buffer, start): at least ``n`` normals not yet taken lie in buffer[start:]."""
        if len(self._buffer) - self._next < n:
            rest = self._buffer[self._next:]
            more = self.rng.standard_normal(max(self._block, n - len(rest)))
            self._buffer, self._next = np.concatenate((rest, more)), 0
        return self._buffer, self._next

    def advance(self, used: int) -> None:
        """Take ``used`` normals from the start :meth:`reserve` gave."""
        self._next += used


class WheelOdometry:
    """Wheel odometry: the wheels' true travel since the last update, with slip noise, integrated.

    The true motion between updates is split into left and right wheel travel
    (differential drive, ``wheel_base``), each scaled by (1 + scale_error)
    and perturbed by relative Gaussian slip, then integrated with the
    midpoint rule into the odom-frame pose, which starts at the robot's
    true start pose and drifts from there.
    """

    def __init__(self, config: OdometryConfig, wheel_base: float, rng: np.random.Generator, start: Pose2D) -> None:
        self.config = config
        self.wheel_base = wheel_base
        self.rng = rng
        self._last_true = start
        self._pose = start
        self._twist = Twist2D(0.0, 0.0)
        self._stamp = 0.0
        # the slip draws, two an update, drawn in blocks (the same stream); a list popped from Python,
        # not the camera's _NormalBlocks: for two a period that costs ~1 % more of a fast match
        self._normals: list[float] = []

    def _normal(self) -> float:
        """The next standard normal of rng: drawn 256 at a time, the same numbers one by one."""
        if not self._normals:
            self._normals = self.rng.standard_normal(256).tolist()
            self._normals.reverse()
        return self._normals.pop()

    @property
    def pose(self) -> Pose2D:
        """The current odom-frame pose [m, rad]."""
        return self._pose

    @property
    def twist(self) -> Twist2D:
        """The latest body twist estimate [m/s, rad/s]."""
        return self._twist

    def skip_to(self, true_pose: Pose2D) -> None:
        """Forget the motion up to ``true_pose`` (the robot was carried: the wheels did not turn)."""
        self._last_true = true_pose

    def update(self, true_pose: Pose2D, stamp: float, travel_scale: float = 1.0) -> Odometry:
        """Integrate the motion from the previous true pose to ``true_pose``; returns the reading.

        travel_scale: an extra multiplier of both wheels' travel (injected faults).
        """
        cfg = self.config
        scale = (1.0 + cfg.scale_error) * travel_scale
        if cfg.slip_sigma > 0:
            z_left, z_right = self._normal(), self._normal()
        else:
            z_left = z_right = 0.0
        b, p = self._last_true, self._pose
        x, y, theta, v, omega = _integrate_odometry(
            b.x, b.y, b.theta, true_pose.x, true_pose.y, true_pose.theta, self.wheel_base, scale, cfg.slip_sigma,
            z_left, z_right, p.x, p.y, p.theta, stamp - self._stamp, self._twist.v, self._twist.omega)
        self._last_true = true_pose
        self._pose = Pose2D(x, y, theta)
        self._twist = Twist2D(v, omega)
        self._stamp = stamp
        return Odometry(self._pose, self._twist, stamp)


@numba.njit(cache=True)
def _integrate_odometry(bx, by, bth, tx, ty, tth, wheel_base, scale, slip_sigma, z_left, z_right, px, py, pth, dt,
                        v_last, omega_last):
    """One WheelOdometry.update: the true motion from pose b to pose t in b's frame (Pose2D.inverse,
    then compose, spelled out), split into wheel travel, scaled and slipped (slip_sigma times the
    standard normals z), integrated from pose p by the midpoint rule; returns the new pose and the
    twist over ``dt`` (the last twist when dt <= 0): the arithmetic of the Python it replaced, bit
    for bit (hence py_hypot)."""
    c = math.cos(bth)
    s = math.sin(bth)
    ix = -c * bx - s * by
    iy = s * bx - c * by
    ith = wrap_angle_k(-bth)
    c = math.cos(ith)
    s = math.sin(ith)
    rel_x = ix + c * tx - s * ty
    rel_y = iy + s * tx + c * ty
    drot = wrap_angle_k(ith + tth)
    dtrans = math.copysign(py_hypot(rel_x, rel_y), rel_x if abs(rel_x) > 1e-12 else 1.0)
    half_b = 0.5 * wheel_base
    left = dtrans - half_b * drot
    right = dtrans + half_b * drot
    if slip_sigma > 0:
        left *= scale + slip_sigma * z_left
        right *= scale + slip_sigma * z_right
    else:
        left *= scale
        right *= scale
    n_trans = 0.5 * (left + right)
    n_rot = (right - left) / wheel_base
    mid = pth + 0.5 * n_rot
    if dt > 0:
        v_last = n_trans / dt
        omega_last = n_rot / dt
    return px + n_trans * math.cos(mid), py + n_trans * math.sin(mid), wrap_angle_k(pth + n_rot), v_last, omega_last


class Camera:
    """The perception camera: crates and pantries in its field of view, in the robot frame.

    A crate is detected when its centre lies within ``max_range`` of the
    camera and within half the field of view of the camera's axis, no robot
    stands between camera and crate (occlusion: the line of sight crosses the
    other robot's footprint), and the miss draw does not drop it. Pantries
    likewise (by their centre; the floor marking is never occluded by crates).
    Reported positions carry Gaussian noise; colours are the face up.
    """

    def __init__(self, config: CameraConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self._pantry_xy = np.array([p.centre for p in rules.PANTRIES])
        self._pantry_id_list = [p.id for p in rules.PANTRIES]
        self._normals = _NormalBlocks(rng)
        p = config.miss_probability  # a standard normal below this is a miss
        self._miss_quantile = -math.inf if p <= 0 else (math.inf if p >= 1 else statistics.NormalDist().inv_cdf(p))

    def detect(self, world: TableWorld, team: Team) -> tuple[list[CrateDetection], list[PantryDetection]]:
        """What ``team``'s camera reports now.

        Three standard normals of the camera's Generator per point in view
        (drawn in blocks: the same stream), in index order: the first below
        the miss probability's normal quantile drops the point (a
        Bernoulli(miss_probability) draw), the other two times
        position_sigma are the noise on its robot-frame position.
        """
        cfg = self.config
        pose = world.robot_pose(team)
        ids, xy, colours = world.crate_positions()
        n = len(ids)
        noisy = cfg.miss_probability > 0 or cfg.position_sigma > 0
        normals, start = self._normals.reserve(3 * (n + len(self._pantry_xy)) if noisy else 0)
        # crates and pantries at once: (index, robot-frame x, y) of each point seen, not occluded, not missed
        rows, used = _in_view(xy, self._pantry_xy, pose.x, pose.y, pose.theta, cfg.offset, cfg.max_range,
                              0.5 * cfg.fov, world.robot_footprint(team.opponent), noisy, normals, start,
                              self._miss_quantile, cfg.position_sigma)
        self._normals.advance(used)
        idx, rx, ry = rows.tolist()
        if not idx:
            return [], []
        crates = [CrateDetection(x, y, colours[int(i)]) for i, x, y in zip(idx, rx, ry) if i < n]
        pantry_ids = self._pantry_id_list
        pantries = [PantryDetection(pantry_ids[int(i) - n], x, y) for i, x, y in zip(idx, rx, ry) if i >= n]
        return crates, pantries


@numba.njit(cache=True)
def _in_view(xy1, xy2, px, py, theta, offset, max_range, half_fov, blocker, noisy, normals, start, miss, sigma):
    """Rows (index, robot-frame x, robot-frame y) of the map points (those of xy1, then of xy2) the
    camera sees from the robot pose (px, py, theta): within ``max_range`` of the camera (``offset``
    ahead of the centre) and ``half_fov`` of its axis, in front of it, and with the line of sight
    reaching the point before the outline of the blocker polygon (nav_core.raycast.first_hit).

    When ``noisy``, each point seen takes the next three of ``normals`` from ``start``: it is
    dropped when the first is below ``miss``, else moved by ``sigma`` times the other two.
    Returns the rows and how many normals were taken.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    camx = px + offset * c
    camy = py + offset * s
    n1 = xy1.shape[0]
    n = n1 + xy2.shape[0]
    m = blocker.shape[0]
    edges = np.empty((m, 4))  # the blocker's outline as segments (raycast's polygon_segments)
    for j in range(m):
        edges[j, 0] = blocker[j, 0]
        edges[j, 1] = blocker[j, 1]
        edges[j, 2] = blocker[(j + 1) % m, 0]
        edges[j, 3] = blocker[(j + 1) % m, 1]
    out = np.empty((3, n))
    k = 0
    used = 0
    for i in range(n):
        x = xy1[i, 0] if i < n1 else xy2[i - n1, 0]
        y = xy1[i, 1] if i < n1 else xy2[i - n1, 1]
        dx = x - px
        dy = y - py
        rx = c * dx + s * dy
        ry = -s * dx + c * dy
        cx = rx - offset  # camera frame, on the robot's axis
        if not (cx > 0 and math.hypot(cx, ry) <= max_range and abs(math.atan2(ry, cx)) <= half_fov):
            continue
        dxc = x - camx
        dyc = y - camy
        sight = math.atan2(dyc, dxc)
        if first_hit(camx, camy, math.cos(sight), math.sin(sight), edges, np.inf) >= math.hypot(dxc, dyc):
            if noisy:
                z = start + used
                used += 3
                if normals[z] < miss:
                    continue
                rx += sigma * normals[z + 1]
                ry += sigma * normals[z + 2]
            out[0, k] = i
            out[1, k] = rx
            out[2, k] = ry
            k += 1
    return out[:, :k], used
