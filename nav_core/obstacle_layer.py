"""The costmap's obstacle layer fed by LiDAR scans: marking and ray-traced clearing (Nav2's ObstacleLayer).

For each scan, in Nav2's order:

1. **Clearing**: every beam is traced from the sensor through the grid; the
   cells it crosses (its end cell excluded, since that is where it hit
   something) are free space, and any obstacle marked there earlier is
   removed. Only ``raytrace_min_range`` .. ``raytrace_max_range`` of each
   beam clears; with ``inf_is_valid`` a no-return beam clears out to
   ``raytrace_max_range``.
2. **Marking**: the end points of beams that returned within
   ``obstacle_min_range`` .. ``obstacle_max_range`` become obstacles, except
   those on (within ``static_tolerance`` of) an obstacle of the static map:
   a wall seen by the LiDAR is already in the map and is not duplicated.

Marking after clearing lets an obstacle seen in this scan win over a ray of
the same scan that grazes it. The result: the planner avoids the opponent
robot where the LiDAR sees it, and forgets it once beams pass through the
place it left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from scipy import ndimage

from .config import ConfigError, require_non_negative, require_positive
from .costmap import LETHAL_OBSTACLE, Costmap
from .geometry import Pose2D
from .laser import LaserScan
from .traversal import CLIP_MARGIN, clip_segment, ray_buffer_size, walk_ray, walk_ray_clipped

__all__ = ["ObstacleLayerConfig", "ObstacleLayer", "ObstacleLayerUpdate"]


@dataclass(frozen=True)
class ObstacleLayerConfig:
    """Parameters of the obstacle layer (Nav2's obstacle_layer / observation source names).

    obstacle_max_range: end points farther than this from the sensor are not
        marked [m] (Nav2 default 2.5).
    obstacle_min_range: end points closer than this are not marked [m].
    raytrace_max_range: beams clear free space out to this distance at most [m]
        (Nav2 default 3.0).
    raytrace_min_range: beams clear free space from this distance on [m].
    inf_is_valid: a no-return beam (inf, or >= range_max) clears out to
        raytrace_max_range instead of being ignored.
    marking: whether scans mark obstacles.
    clearing: whether scans clear obstacles.
    static_tolerance: an end point whose cell is within this gap (between cell
        edges) of a static-map obstacle cell is taken to be that obstacle and
        not marked [m]; 0 still spares the cells touching a wall, where a
        point on the wall's face lands half the time. Covers range noise and
        localisation error at walls.
    """

    obstacle_max_range: float = 2.5
    obstacle_min_range: float = 0.0
    raytrace_max_range: float = 3.0
    raytrace_min_range: float = 0.0
    inf_is_valid: bool = False
    marking: bool = True
    clearing: bool = True
    static_tolerance: float = 0.03

    def __post_init__(self) -> None:
        require_positive("obstacle_max_range", self.obstacle_max_range)
        require_non_negative("obstacle_min_range", self.obstacle_min_range)
        if self.obstacle_min_range >= self.obstacle_max_range:
            raise ConfigError("obstacle_min_range", "must be below obstacle_max_range")
        require_positive("raytrace_max_range", self.raytrace_max_range)
        require_non_negative("raytrace_min_range", self.raytrace_min_range)
        if self.raytrace_min_range >= self.raytrace_max_range:
            raise ConfigError("raytrace_min_range", "must be below raytrace_max_range")
        require_non_negative("static_tolerance", self.static_tolerance)


class ObstacleLayerUpdate(NamedTuple):
    """What one scan did: obstacle points marked, obstacle cells cleared, beams traced."""

    marked: int
    cleared: int
    traced: int


@numba.njit(cache=True)
def _free_cells_mask(mask, sx, sy, ax, ay, bx, by, ox, oy, res):
    """Set ``mask`` on the cells crossed from (ax, ay) to (bx, by) for each beam, end cell excluded.

    (sx, sy) is the sensor; a beam's cells before its start point (ax, ay)
    are not set. Returns the number of cells set (with repeats).
    """
    height, width = mask.shape
    # each beam is clipped to the grid (plus a margin) before it is walked: one buffer of the
    # clipped walk's size serves a sensor anywhere; a beam missing the grid walks nothing
    cap = ray_buffer_size(width, height)
    buf_x = np.empty(cap, dtype=np.int64)
    buf_y = np.empty(cap, dtype=np.int64)
    count = 0
    for b in range(ax.shape[0]):
        gx0 = (ax[b] - ox) / res
        gy0 = (ay[b] - oy) / res
        gx1 = (bx[b] - ox) / res
        gy1 = (by[b] - oy) / res
        n = walk_ray_clipped(gx0, gy0, gx1, gy1, width, height, buf_x, buf_y)
        for k in range(n):
            cx = buf_x[k]
            cy = buf_y[k]
            if 0 <= cx < width and 0 <= cy < height:
                mask[cy, cx] = True
                count += 1
    return count


# a beam's walk stays within a cell of its segment: beams farther than this [cells] from an
# obstacle cell's centre cannot cross it (half a diagonal, plus a cell of margin for rounding)
_WALK_REACH = 0.5 * math.sqrt(2.0) + 1.0


@numba.njit(cache=True)
def _cleared_obstacles(obstacles, r0, r1, c0, c1, mask, ax, ay, bx, by, ox, oy, res):
    """Set ``mask`` on the obstacle cells that the beams' clearing walks cross; how many there are.

    The cells of ``obstacles`` lie in rows r0:r1, columns c0:c1. Each beam
    runs from (ax, ay) to (bx, by) [m] and clears the cells that
    :func:`_free_cells_mask` sets for it; only the beams passing near an
    obstacle cell are walked, so the obstacle cells set are the same.
    """
    height, width = mask.shape
    m = 0
    for i in range(r0, r1):
        for j in range(c0, c1):
            if obstacles[i, j]:
                m += 1
    if m == 0:
        return 0
    px = np.empty(m)
    py = np.empty(m)
    m = 0
    for i in range(r0, r1):
        for j in range(c0, c1):
            if obstacles[i, j]:
                px[m] = j + 0.5
                py[m] = i + 0.5
                m += 1
    cap = ray_buffer_size(width, height)
    buf_x = np.empty(cap, dtype=np.int64)
    buf_y = np.empty(cap, dtype=np.int64)
    reach2 = _WALK_REACH * _WALK_REACH
    found = 0
    for b in range(ax.shape[0]):
        # the same clipped segment as walk_ray_clipped's in _free_cells_mask
        inside, gx0, gy0, gx1, gy1 = clip_segment(
            (ax[b] - ox) / res, (ay[b] - oy) / res, (bx[b] - ox) / res, (by[b] - oy) / res,
            -CLIP_MARGIN, -CLIP_MARGIN, width + CLIP_MARGIN, height + CLIP_MARGIN,
        )
        if not inside:
            continue
        dx = gx1 - gx0
        dy = gy1 - gy0
        len2 = dx * dx + dy * dy
        near = False
        for k in range(m):
            u = 0.0
            if len2 > 0.0:
                u = min(max(((px[k] - gx0) * dx + (py[k] - gy0) * dy) / len2, 0.0), 1.0)
            ex = px[k] - gx0 - u * dx
            ey = py[k] - gy0 - u * dy
            if ex * ex + ey * ey <= reach2:
                near = True
                break
        if not near:
            continue
        n = walk_ray(gx0, gy0, gx1, gy1, buf_x, buf_y)
        for k in range(n):
            cx = buf_x[k]
            cy = buf_y[k]
            if 0 <= cx < width and 0 <= cy < height and obstacles[cy, cx] and not mask[cy, cx]:
                mask[cy, cx] = True
                found += 1
    return found


class ObstacleLayer:
    """Marks and clears a :class:`Costmap`'s obstacle layer from LiDAR scans.

    The static obstacles are read from ``costmap`` when the layer is created
    (lethal cells not in the obstacle layer), so create it before marking
    anything by hand.
    """

    def __init__(self, costmap: Costmap, config: ObstacleLayerConfig | None = None) -> None:
        self.costmap = costmap
        self.config = config or ObstacleLayerConfig()
        self.info = costmap.info
        static = (costmap.costs == LETHAL_OBSTACLE) & ~costmap.obstacle_mask
        if static.any():
            self._static_distance = ndimage.distance_transform_edt(~static) * self.info.resolution
        else:
            self._static_distance = np.full(static.shape, np.inf)
        self._mask = np.zeros(static.shape, dtype=bool)

    def update(self, robot_pose: Pose2D, scan: LaserScan) -> ObstacleLayerUpdate:
        """Clear, then mark, the costmap from ``scan`` taken with the robot at ``robot_pose`` (map frame).

        Beams are clipped to the costmap before they are traced: a sensor off the
        costmap, however far, clears and marks only what its beams reach on it, and a
        non-finite pose clears and marks nothing.
        """
        cfg = self.config
        sensor = robot_pose.compose(scan.sensor_pose)
        ranges = scan.ranges
        angles = scan.angles + sensor.theta
        valid = scan.valid_mask()
        cleared = traced = 0
        if cfg.clearing:
            cleared, traced = self._clear(sensor, ranges, angles, valid, scan.range_max)
        marked = 0
        if cfg.marking:
            marked = self._mark(sensor, ranges, angles, valid)
        return ObstacleLayerUpdate(marked, cleared, traced)

    def _clear(
        self, sensor: Pose2D, ranges: np.ndarray, angles: np.ndarray, valid: np.ndarray, range_max: float
    ) -> tuple[int, int]:
        cfg = self.config
        reach = np.where(valid, ranges, np.nan)
        if cfg.inf_is_valid:
            with np.errstate(invalid="ignore"):
                no_return = np.isposinf(ranges) | (ranges >= range_max)
            reach = np.where(no_return, cfg.raytrace_max_range, reach)
        use = np.isfinite(reach) & (reach > cfg.raytrace_min_range)
        if not use.any():
            return 0, 0
        reach = np.minimum(reach[use], cfg.raytrace_max_range)
        c, s = np.cos(angles[use]), np.sin(angles[use])
        start = cfg.raytrace_min_range
        r0, r1, c0, c1 = self.costmap.obstacle_bounds
        if r1 <= r0 or c1 <= c0:
            return 0, int(use.sum())  # nothing to clear
        mask = self._mask
        mask[:] = False
        o = self.info.origin
        before = _cleared_obstacles(
            self.costmap.obstacle_mask, r0, r1, c0, c1, mask,
            sensor.x + start * c, sensor.y + start * s,
            sensor.x + reach * c, sensor.y + reach * s,
            o.x, o.y, self.info.resolution,
        )
        if before:
            self.costmap.clear_cells(mask)
        return before, int(use.sum())

    def _mark(self, sensor: Pose2D, ranges: np.ndarray, angles: np.ndarray, valid: np.ndarray) -> int:
        cfg = self.config
        with np.errstate(invalid="ignore"):
            use = valid & (ranges >= cfg.obstacle_min_range) & (ranges <= cfg.obstacle_max_range)
        if not use.any():
            return 0
        r = ranges[use]
        pts = np.column_stack((sensor.x + r * np.cos(angles[use]), sensor.y + r * np.sin(angles[use])))
        info = self.info
        # on the grid or not is decided in float: a point far off it (or NaN, from a
        # non-finite pose) has no int64 cell index
        with np.errstate(invalid="ignore", over="ignore"):
            g = np.floor((pts - (info.origin.x, info.origin.y)) / info.resolution)
            on = (g[:, 0] >= 0) & (g[:, 0] < info.width) & (g[:, 1] >= 0) & (g[:, 1] < info.height)
        if not on.any():
            return 0
        pts = pts[on]
        cells = info.world_to_grid_array(pts)
        gap = self._static_distance[cells[:, 1], cells[:, 0]] - info.resolution
        away = gap > cfg.static_tolerance + 1e-9
        if not away.any():
            return 0
        return self.costmap.mark_points(pts[away])
