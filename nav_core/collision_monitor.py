"""A collision monitor: the last check of each velocity command against raw points.

As Nav2's collision_monitor with a footprint polygon and its "approach"
action: the command, held for ``time_before_collision`` [s], is simulated on
the unicycle model in steps of a few millimetres of the footprint's travel,
and refused when the footprint would come within ``margin`` [m] of a point.
The points are what the robot knows of another body as it is, not as the
costmap's cells show it: a scan's returns, or a known outline. The costmap
checks see a point through 2 cm cells, and what lies within a cell or two of
the footprint is left out of the turn checks (so a robot touching a wall can
turn away from it); this one does not quantise, and leaves nothing out.

A robot within the margin (pressed, or pushed) may still move in a way that
brings its footprint no closer to the points than it is now: the command is
refused when, at some instant of the horizon, the nearest point is nearer
than ``min(now, margin)``. The points may also move, all at one velocity (the
other robot's, tracked or known): then the command is refused as well when,
carried on at it, they come nearer than ``min(standing still, margin)``
(an opponent coming on is no reason to turn into it). Distances are the footprint's
edge-line distance (the largest over edges of a point's signed distance to
the edge's line): exact in front of an edge, less than the Euclidean distance
off a corner, so never more than it; negative inside.

Deterministic and free of random numbers; one check costs a few microseconds
when points lie within reach and a hypot when none do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .config import ConfigError, require_positive, require_range
from .geometry import Pose2D, Twist2D, outline_points

__all__ = ["CollisionMonitorConfig", "CollisionMonitor"]


@dataclass(frozen=True)
class CollisionMonitorConfig:
    """enabled: check every command (False: no monitor);
    time_before_collision: how long [s] each command is simulated (long enough
        for the base to stop from it: 0.25 s from 0.5 m/s at 2 m/s^2);
    margin: the gap [m] kept to every point;
    step: the footprint's travel [m] between two simulated poses."""

    enabled: bool = True
    time_before_collision: float = 0.3
    margin: float = 0.01
    step: float = 0.005

    def __post_init__(self) -> None:
        require_positive("time_before_collision", self.time_before_collision, 5.0, "s")
        require_range("margin", self.margin, 0.0, 0.5)
        require_positive("step", self.step, 0.1, "m")


@numba.njit(cache=True)
def _bounding_circle(pts):
    """A circle ((cx, cy), r) [m] holding every point: about the bounding box's centre."""
    lox, loy, hix, hiy = pts[0, 0], pts[0, 1], pts[0, 0], pts[0, 1]
    for j in range(pts.shape[0]):
        lox, hix = min(lox, pts[j, 0]), max(hix, pts[j, 0])
        loy, hiy = min(loy, pts[j, 1]), max(hiy, pts[j, 1])
    cx, cy = 0.5 * (lox + hix), 0.5 * (loy + hiy)
    r = 0.0
    for j in range(pts.shape[0]):
        r = max(r, math.hypot(pts[j, 0] - cx, pts[j, 1] - cy))
    return (cx, cy), r


class CollisionMonitor:
    """Checks commands for a robot with the convex ``footprint`` ((M, 2) robot-frame vertices [m],
    either winding) against the points last set (:meth:`set_points`, :meth:`set_polygon`)."""

    def __init__(self, footprint: np.ndarray, config: CollisionMonitorConfig | None = None) -> None:
        self.config = config or CollisionMonitorConfig()
        fp = np.asarray(footprint, dtype=np.float64).reshape(-1, 2)
        if len(fp) < 3:
            raise ConfigError("footprint", f"a footprint needs at least 3 vertices (got {len(fp)})")
        nxt = np.roll(fp, -1, axis=0)
        edges = nxt - fp
        lengths = np.hypot(edges[:, 0], edges[:, 1])
        if np.any(lengths <= 0.0):
            raise ConfigError("footprint", "a footprint must not repeat a vertex")
        area2 = float(np.sum(fp[:, 0] * nxt[:, 1] - nxt[:, 0] * fp[:, 1]))
        sign = 1.0 if area2 > 0 else -1.0  # outward normals for either winding
        self._normals = np.ascontiguousarray(sign * np.column_stack((edges[:, 1], -edges[:, 0])) / lengths[:, None])
        self._offsets = np.ascontiguousarray(np.sum(self._normals * fp, axis=1))
        self.radius = float(np.max(np.hypot(fp[:, 0], fp[:, 1])))  # the footprint's circumscribed radius
        self._points: np.ndarray | None = None
        self._polygon: np.ndarray | None = None  # a known outline's vertices, its points drawn when needed
        self._centre = (0.0, 0.0)  # of the points' bounding circle
        self._spread = 0.0  # its radius

    @property
    def empty(self) -> bool:
        """Whether there is nothing to check commands against."""
        return self._points is None and self._polygon is None

    @property
    def points(self) -> np.ndarray | None:
        """The points [m] commands are checked against (map frame, (N, 2); a known outline's points
        1 cm apart), None when there are none."""
        if self._points is None and self._polygon is not None:
            self._points = outline_points(self._polygon, 0.01)
        return self._points

    def set_points(self, points: np.ndarray | None) -> None:
        """Check commands against these map-frame points [m] ((N, 2); None or empty: against nothing)."""
        self._polygon = None
        if points is None or len(points) == 0:
            self._points = None
            return
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        self._points = pts
        self._centre, self._spread = _bounding_circle(pts)

    def set_polygon(self, polygon: np.ndarray) -> None:
        """Check commands against a known body's outline ((M, 2) map-frame vertices [m], not
        modified after); its points are drawn when first needed."""
        poly = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
        if len(poly) < 2:
            raise ValueError(f"an outline needs at least 2 vertices (got {len(poly)})")
        self._polygon = poly
        self._points = None
        self._centre, self._spread = _bounding_circle(poly)

    def allows(self, pose: Pose2D, cmd: Twist2D, velocity: tuple[float, float] = (0.0, 0.0)) -> bool:
        """Whether ``cmd`` from ``pose`` keeps the footprint off the points, moving at ``velocity``
        [m/s] (map frame), over the horizon (see the module)."""
        if self.empty or (cmd.v == 0.0 and cmd.omega == 0.0):
            return True
        cfg = self.config
        horizon = cfg.time_before_collision
        vx, vy = float(velocity[0]), float(velocity[1])
        reach = self.radius + (abs(cmd.v) + math.hypot(vx, vy)) * horizon + cfg.margin + cfg.step
        if math.hypot(pose.x - self._centre[0], pose.y - self._centre[1]) - self._spread > reach:
            return True
        return _approach_allows(self.points, vx, vy, self._normals, self._offsets, pose.x, pose.y, pose.theta, cmd.v,
                                cmd.omega, horizon, cfg.step, reach, self.radius, cfg.margin)

    def limit(self, pose: Pose2D, cmd: Twist2D, velocity: tuple[float, float] = (0.0, 0.0)) -> Twist2D | None:
        """``cmd``, or the same arc at a half or a quarter of its speed, the first allowed (points
        moving at ``velocity``); None when none is."""
        for scale in (1.0, 0.5, 0.25):
            scaled = cmd if scale == 1.0 else Twist2D(cmd.v * scale, cmd.omega * scale)
            if self.allows(pose, scaled, velocity):
                return scaled
        return None


_SLACK = 1e-4  # [m] rounding of the simulated poses: a move along a face at a constant gap stays allowed


@numba.njit(cache=True)
def _nearest(points, near, m, ox, oy, x, y, th, normals, offsets):
    """The least edge-line distance [m] of points[near[:m]] + (ox, oy) from the footprint at (x, y, th)."""
    c, s = math.cos(th), math.sin(th)
    nearest = 1e9
    for q in range(m):
        j = near[q]
        dx, dy = points[j, 0] + ox - x, points[j, 1] + oy - y
        rx, ry = c * dx + s * dy, -s * dx + c * dy  # the point in the robot's frame at this pose
        d = -1e9
        for e in range(normals.shape[0]):
            de = normals[e, 0] * rx + normals[e, 1] * ry - offsets[e]
            if de > d:
                d = de
        if d < nearest:
            nearest = d
    return nearest


@numba.njit(cache=True)
def _approach_allows(points, vx, vy, normals, offsets, x0, y0, th0, v, omega, horizon, step, reach, radius, margin):
    """CollisionMonitor.allows past the reach test (see the module)."""
    near = np.empty(points.shape[0], dtype=np.int64)
    m = 0
    r2 = reach * reach
    for j in range(points.shape[0]):
        dx, dy = points[j, 0] - x0, points[j, 1] - y0
        if dx * dx + dy * dy <= r2:
            near[m] = j
            m += 1
    if m == 0:
        return True
    moving = vx != 0.0 or vy != 0.0
    travel = max(abs(v) * horizon, abs(omega) * horizon * radius) + math.hypot(vx, vy) * horizon
    n = max(1, int(math.ceil(travel / step)))
    floor = min(_nearest(points, near, m, 0.0, 0.0, x0, y0, th0, normals, offsets), margin) - _SLACK
    for k in range(1, n + 1):
        t = horizon * k / n
        th = th0 + omega * t
        if abs(omega) > 1e-9:
            x = x0 + v / omega * (math.sin(th) - math.sin(th0))
            y = y0 - v / omega * (math.cos(th) - math.cos(th0))
        else:
            x = x0 + v * t * math.cos(th0)
            y = y0 + v * t * math.sin(th0)
        # the points where they are now: no nearer than min(now, margin)
        if _nearest(points, near, m, 0.0, 0.0, x, y, th, normals, offsets) < floor:
            return False
        if moving:  # and carried on: no nearer than min(standing still, margin)
            ox, oy = vx * t, vy * t
            still = _nearest(points, near, m, ox, oy, x0, y0, th0, normals, offsets)
            if _nearest(points, near, m, ox, oy, x, y, th, normals, offsets) < min(still, margin) - _SLACK:
                return False
    return True
