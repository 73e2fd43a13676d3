"""2D geometry in the map frame: poses, angle wrapping, SE(2) algebra, quaternions.

Units: metres and radians. A :class:`Pose2D` is the pose of a frame (usually the
robot's) expressed in a parent frame (usually the map): x forward, y to the
left, theta counter-clockwise from the parent's x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "Pose2D",
    "Quaternion",
    "Twist2D",
    "wrap_angle",
    "angle_diff",
    "robot_to_map",
    "points_robot_to_map",
    "quaternion_to_yaw",
    "yaw_to_quaternion",
    "integrate_unicycle",
    "points_in_polygon",
    "pad_convex_polygon",
    "convex_polygons_overlap",
    "outline_points",
]

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi) [rad]."""
    return (angle + math.pi) % _TWO_PI - math.pi


def angle_diff(a: float, b: float) -> float:
    """The signed smallest rotation from ``b`` to ``a``, in [-pi, pi) [rad]."""
    return wrap_angle(a - b)


class Quaternion(NamedTuple):
    """A unit quaternion (geometry_msgs/Quaternion field order: x, y, z, w)."""

    x: float
    y: float
    z: float
    w: float


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw of ``q`` [rad], with the seed's formula (atan2 of the z-axis terms)."""
    siny_cosp = 2.0 * (q.w * q.z + q.x * q.y)
    cosy_cosp = 1.0 - 2.0 * (q.y * q.y + q.z * q.z)
    return math.atan2(siny_cosp, cosy_cosp)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """The quaternion of a rotation by ``yaw`` [rad] about z."""
    half = 0.5 * yaw
    return Quaternion(0.0, 0.0, math.sin(half), math.cos(half))


class Twist2D(NamedTuple):
    """A planar velocity command (geometry_msgs/Twist's linear.x and angular.z).

    v: forward speed [m/s]; omega: yaw rate [rad/s], counter-clockwise positive.
    """

    v: float
    omega: float


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A pose in SE(2): position [m] and heading [rad] of a child frame in a parent frame."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def compose(self, other: "Pose2D") -> "Pose2D":
        """``self ⊕ other``: ``other`` (given in this pose's frame) expressed in the parent frame."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.theta + other.theta),
        )

    def inverse(self) -> "Pose2D":
        """The parent frame's pose in this frame, so ``p.compose(p.inverse())`` is identity."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.theta))

    def relative_to(self, base: "Pose2D") -> "Pose2D":
        """This pose expressed in ``base``'s frame: ``base.inverse() ⊕ self``."""
        return base.inverse().compose(self)

    def transform_point(self, x: float, y: float) -> tuple[float, float]:
        """A point given in this pose's frame, in the parent frame [m]."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return self.x + c * x - s * y, self.y + s * x + c * y

    def distance_to(self, other: "Pose2D") -> float:
        """Euclidean distance between the two positions [m]."""
        return math.hypot(self.x - other.x, self.y - other.y)

    def as_array(self) -> np.ndarray:
        """``[x, y, theta]`` as a float64 array."""
        return np.array([self.x, self.y, self.theta], dtype=np.float64)

    @property
    def orientation(self) -> Quaternion:
        """Heading as a quaternion (the PoseStamped form)."""
        return yaw_to_quaternion(self.theta)

    @classmethod
    def from_array(cls, values: np.ndarray | tuple[float, float, float]) -> "Pose2D":
        """A pose from ``[x, y, theta]``."""
        return cls(float(values[0]), float(values[1]), float(values[2]))


def robot_to_map(robot_pose: Pose2D, rel_x: float, rel_y: float) -> tuple[float, float]:
    """The seed's ``robot_to_map``: a robot-frame point (x forward, y left) in the map frame [m].

    ``map = (rx + rel_x cos θ - rel_y sin θ, ry + rel_x sin θ + rel_y cos θ)``.
    """
    return robot_pose.transform_point(rel_x, rel_y)


def points_robot_to_map(robot_pose: Pose2D, points_robot: np.ndarray) -> np.ndarray:
    """Vectorised :func:`robot_to_map` for an (N, 2) array of robot-frame points [m]."""
    pts = np.asarray(points_robot, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(robot_pose.theta), math.sin(robot_pose.theta)
    out = np.empty_like(pts)
    out[:, 0] = robot_pose.x + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = robot_pose.y + s * pts[:, 0] + c * pts[:, 1]
    return out


def integrate_unicycle(pose: Pose2D, v: float, omega: float, dt: float) -> Pose2D:
    """Pose after driving (v [m/s], omega [rad/s]) for ``dt`` [s] from ``pose``: exact arc."""
    dth = omega * dt
    if abs(dth) < 1e-9:
        c, s = math.cos(pose.theta + 0.5 * dth), math.sin(pose.theta + 0.5 * dth)
        return Pose2D(pose.x + v * dt * c, pose.y + v * dt * s, wrap_angle(pose.theta + dth))
    r = v / omega
    th1 = pose.theta + dth
    return Pose2D(
        pose.x + r * (math.sin(th1) - math.sin(pose.theta)),
        pose.y - r * (math.cos(th1) - math.cos(pose.theta)),
        wrap_angle(th1),
    )


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Boolean per (N, 2) point: inside the closed ``polygon`` ((M, 2) vertices), even-odd rule."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    poly = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    px, py = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), dtype=bool)
    n = len(poly)
    for k in range(n):
        ax, ay = poly[k]
        bx, by = poly[(k + 1) % n]
        if ay == by:
            continue  # a horizontal edge never crosses a horizontal ray
        crosses = (ay > py) != (by > py)
        x_cross = ax + (py - ay) * ((bx - ax) / (by - ay))
        inside ^= crosses & (px < x_cross)
    return inside


def pad_convex_polygon(polygon: np.ndarray, padding: float) -> np.ndarray:
    """The convex ``polygon`` ((M, 2) vertices, either winding) grown outwards by ``padding`` [m]
    (Nav2's ``footprint_padding``): every edge moves ``padding`` along its outward normal and each
    vertex to where its two edges meet again. A new (M, 2) array; ``padding`` 0 copies."""
    poly = np.ascontiguousarray(polygon, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 3:
        raise ValueError(f"a polygon needs at least 3 vertices (got {len(poly)})")
    if not math.isfinite(padding) or padding < 0.0:
        raise ValueError(f"padding must be a finite length >= 0 [m] (got {padding})")
    if padding == 0.0:
        return poly.copy()
    out = _pad_convex(poly, float(padding))
    if out is None:
        raise ValueError("a polygon to pad must not repeat a vertex")
    return out


@numba.njit(cache=True)
def _pad_convex(poly, padding):
    """pad_convex_polygon's arithmetic (None when an edge has no length)."""
    n = poly.shape[0]
    normals = np.empty((n, 2))
    area2 = 0.0
    for k in range(n):
        j = (k + 1) % n
        ex, ey = poly[j, 0] - poly[k, 0], poly[j, 1] - poly[k, 1]
        length = math.hypot(ex, ey)
        if length <= 0.0:
            return None
        normals[k, 0], normals[k, 1] = ey / length, -ex / length
        area2 += poly[k, 0] * poly[j, 1] - poly[j, 0] * poly[k, 1]
    sign = 1.0 if area2 > 0.0 else -1.0  # counter-clockwise: the outward normal is the edge turned right
    out = np.empty((n, 2))
    for k in range(n):
        bx, by = sign * normals[k - 1, 0], sign * normals[k - 1, 1]  # the edge that ends at vertex k
        nx, ny = sign * normals[k, 0], sign * normals[k, 1]
        # along the bisector, the two edges' offsets meet at padding / cos(half the turn)
        scale = padding / max(1.0 + (bx * nx + by * ny), 1e-12)
        out[k, 0] = poly[k, 0] + (bx + nx) * scale
        out[k, 1] = poly[k, 1] + (by + ny) * scale
    return out


def convex_polygons_overlap(a: np.ndarray, b: np.ndarray, depth: float = 0.0) -> bool:
    """Whether two convex polygons ((M, 2) and (K, 2) vertices [m], either winding) overlap by more
    than ``depth`` [m] along every one of their edges' normals (separating axes): touching, or
    overlapping by ``depth`` or less along some normal, does not count."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for ex, ey in edges:
            length = math.hypot(ex, ey)
            if length == 0.0:
                continue
            n = np.array([ey, -ex]) / length
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() + depth or pb.max() <= pa.min() + depth:
                return False
    return True


def outline_points(polygon: np.ndarray, spacing: float = 0.01) -> np.ndarray:
    """Points [m] along a closed polygon's outline ((M, 2) vertices), ``spacing`` apart at most, (N, 2)."""
    poly = np.ascontiguousarray(polygon, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 2:
        raise ValueError(f"an outline needs at least 2 vertices (got {len(poly)})")
    if not spacing > 0.0:
        raise ValueError(f"spacing must be > 0 [m] (got {spacing})")
    return _outline(poly, float(spacing))


@numba.njit(cache=True)
def _outline(poly, spacing):
    """outline_points' arithmetic: each edge from its first vertex, in steps of at most ``spacing``."""
    m = poly.shape[0]
    counts = np.empty(m, dtype=np.int64)
    for k in range(m):
        j = (k + 1) % m
        counts[k] = max(1, int(math.ceil(math.hypot(poly[j, 0] - poly[k, 0], poly[j, 1] - poly[k, 1]) / spacing)))
    out = np.empty((int(counts.sum()), 2))
    i = 0
    for k in range(m):
        j = (k + 1) % m
        for q in range(counts[k]):
            t = q / counts[k]
            out[i, 0] = poly[k, 0] + t * (poly[j, 0] - poly[k, 0])
            out[i, 1] = poly[k, 1] + t * (poly[j, 1] - poly[k, 1])
            i += 1
    return out
