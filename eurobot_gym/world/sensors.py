"""The robot's sensors on the physics world: LiDAR, wheel odometry, camera detections.

Each sensor draws its noise from its own Generator (spawned from the env's),
so adding or removing one sensor does not change the others' noise.
"""

from __future__ import annotations

import math

import numpy as np

from nav_core.geometry import Pose2D, Twist2D, wrap_angle
from nav_core.laser import LaserScan
from nav_core.raycast import polygon_segments, raycast_segments

from .. import rules
from ..messages import CrateDetection, Odometry, PantryDetection
from ..rules import Team
from ..table_map import table_lidar_segments
from .config import CameraConfig, LidarConfig, OdometryConfig
from .physics import TableWorld

__all__ = ["Lidar", "WheelOdometry", "Camera"]


class Lidar:
    """A 2D LiDAR at the robot's centre: exact ray casting, Gaussian noise, dropouts.

    Beams run counter-clockwise from -pi in the robot frame. Sees the static
    faces taller than the mount height and the other robot (robots are taller
    than any mount height); crates (0.03 m) only if mounted below them.
    """

    def __init__(self, config: LidarConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self._static = table_lidar_segments(config.mount_height)
        self._increment = 2.0 * math.pi / config.n_beams
        self._beam_angles = -math.pi + self._increment * np.arange(config.n_beams)

    def scan(self, world: TableWorld, team: Team, noisy: bool = True) -> LaserScan:
        """One sweep from ``team``'s robot at the world's current time."""
        cfg = self.config
        pose = world.robot_pose(team)
        parts = [self._static, polygon_segments(world.robot_footprint(team.opponent))]
        if rules.CRATE_HEIGHT > cfg.mount_height:
            for crate in world.crates():
                if crate.holder is None:
                    parts.append(_crate_segments(crate.x, crate.y, crate.yaw))
        segments = np.vstack(parts)
        ranges = raycast_segments(pose.x, pose.y, self._beam_angles + pose.theta, segments, cfg.range_max)
        if noisy:
            if cfg.noise_sigma > 0:
                ranges = ranges + self.rng.normal(0.0, cfg.noise_sigma, cfg.n_beams)
            if cfg.dropout > 0:
                ranges[self.rng.random(cfg.n_beams) < cfg.dropout] = np.inf
        ranges[ranges >= cfg.range_max] = np.inf
        return LaserScan(-math.pi, self._increment, ranges, cfg.range_min, cfg.range_max, world.time)


def _crate_segments(x: float, y: float, yaw: float) -> np.ndarray:
    hl, hw = 0.5 * rules.CRATE_LENGTH, 0.5 * rules.CRATE_WIDTH
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    world = np.column_stack((x + c * corners[:, 0] - s * corners[:, 1], y + s * corners[:, 0] + c * corners[:, 1]))
    return polygon_segments(world)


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
        rel = true_pose.relative_to(self._last_true)
        self._last_true = true_pose
        dtrans = math.copysign(math.hypot(rel.x, rel.y), rel.x if abs(rel.x) > 1e-12 else 1.0)
        drot = rel.theta
        half_b = 0.5 * self.wheel_base
        left = dtrans - half_b * drot
        right = dtrans + half_b * drot
        cfg = self.config
        scale = (1.0 + cfg.scale_error) * travel_scale
        if cfg.slip_sigma > 0:
            left *= scale + cfg.slip_sigma * self.rng.standard_normal()
            right *= scale + cfg.slip_sigma * self.rng.standard_normal()
        else:
            left *= scale
            right *= scale
        n_trans = 0.5 * (left + right)
        n_rot = (right - left) / self.wheel_base
        p = self._pose
        mid = p.theta + 0.5 * n_rot
        self._pose = Pose2D(p.x + n_trans * math.cos(mid), p.y + n_trans * math.sin(mid), wrap_angle(p.theta + n_rot))
        dt = stamp - self._stamp
        self._twist = Twist2D(n_trans / dt, n_rot / dt) if dt > 0 else self._twist
        self._stamp = stamp
        return Odometry(self._pose, self._twist, stamp)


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
        self._pantry_ids = np.array([p.id for p in rules.PANTRIES])

    def _visible(self, pose: Pose2D, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mask of points in view, and their robot-frame coordinates."""
        cfg = self.config
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        dx, dy = xy[:, 0] - pose.x, xy[:, 1] - pose.y
        rx, ry = c * dx + s * dy, -s * dx + c * dy  # robot frame
        cx = rx - cfg.offset  # camera frame, on the robot's axis
        dist = np.hypot(cx, ry)
        bearing = np.arctan2(ry, cx)
        mask = (dist <= cfg.max_range) & (np.abs(bearing) <= 0.5 * cfg.fov) & (cx > 0)
        return mask, rx, ry

    def _unoccluded(self, cam_xy: tuple[float, float], targets: np.ndarray, blocker: np.ndarray) -> np.ndarray:
        """Mask of targets whose line of sight from the camera misses the blocker polygon."""
        if len(targets) == 0:
            return np.zeros(0, dtype=bool)
        angles = np.arctan2(targets[:, 1] - cam_xy[1], targets[:, 0] - cam_xy[0])
        dist = np.hypot(targets[:, 0] - cam_xy[0], targets[:, 1] - cam_xy[1])
        hit = raycast_segments(cam_xy[0], cam_xy[1], angles, polygon_segments(blocker), np.inf)
        return hit >= dist

    def _report(self, visible: np.ndarray, rx: np.ndarray, ry: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices kept after the miss draws, and their noisy robot-frame positions [m]."""
        cfg = self.config
        idx = visible
        if cfg.miss_probability > 0 and len(idx):
            idx = idx[self.rng.random(len(idx)) >= cfg.miss_probability]
        x, y = rx[idx], ry[idx]
        if cfg.position_sigma > 0 and len(idx):
            noise = self.rng.normal(0.0, cfg.position_sigma, (len(idx), 2))
            x, y = x + noise[:, 0], y + noise[:, 1]
        return idx, x, y

    def detect(self, world: TableWorld, team: Team) -> tuple[list[CrateDetection], list[PantryDetection]]:
        """What ``team``'s camera reports now."""
        cfg = self.config
        pose = world.robot_pose(team)
        cam = (pose.x + cfg.offset * math.cos(pose.theta), pose.y + cfg.offset * math.sin(pose.theta))
        blocker = world.robot_footprint(team.opponent)
        crates: list[CrateDetection] = []
        ids, xy, colours = world.crate_positions()
        if len(ids):
            mask, rx, ry = self._visible(pose, xy)
            idx = np.flatnonzero(mask)
            idx = idx[self._unoccluded(cam, xy[idx], blocker)]
            idx, x, y = self._report(idx, rx, ry)
            crates = [CrateDetection(float(a), float(b), colours[k]) for k, a, b in zip(idx, x, y)]
        mask, rx, ry = self._visible(pose, self._pantry_xy)
        idx = np.flatnonzero(mask)
        idx = idx[self._unoccluded(cam, self._pantry_xy[idx], blocker)]
        idx, x, y = self._report(idx, rx, ry)
        pantries = [PantryDetection(int(self._pantry_ids[k]), float(a), float(b)) for k, a, b in zip(idx, x, y)]
        return crates, pantries
