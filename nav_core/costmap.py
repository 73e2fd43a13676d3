"""A 2D costmap with Nav2's cost semantics: static layer, obstacle layer, inflation.

Costs are uint8, as in nav2_costmap_2d:

* 254 ``LETHAL_OBSTACLE``: an obstacle cell,
* 253 ``INSCRIBED_INFLATED_OBSTACLE``: the robot's centre here puts its
  inscribed circle on an obstacle,
* 252 * exp(-k (d - r_inscribed)) for r_inscribed < d <= inflation_radius,
  d the distance to the nearest lethal cell and k the cost_scaling_factor,
* 0 further away, and 255 ``NO_INFORMATION`` for unknown cells when unknown
  space is tracked.

The distance transform behind the inflation (scipy.ndimage, exact Euclidean,
between cell centres) is kept, so controllers can read the clearance [m] at
any cell directly instead of inverting the cost formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from .config import ConfigError, require_non_negative, require_positive, require_range
from .geometry import Pose2D, points_in_polygon
from .grid import OccupancyGrid

__all__ = [
    "FREE_SPACE",
    "LETHAL_OBSTACLE",
    "INSCRIBED_INFLATED_OBSTACLE",
    "MAX_NON_OBSTACLE",
    "NO_INFORMATION",
    "CostmapConfig",
    "Costmap",
    "inflate",
    "square_footprint",
]

FREE_SPACE = 0
MAX_NON_OBSTACLE = 252
INSCRIBED_INFLATED_OBSTACLE = 253
LETHAL_OBSTACLE = 254
NO_INFORMATION = 255


def square_footprint(length: float, width: float) -> tuple[tuple[float, float], ...]:
    """A rectangular footprint centred on the robot's origin, as robot-frame vertices [m]."""
    hl, hw = 0.5 * length, 0.5 * width
    return ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))


@dataclass(frozen=True)
class CostmapConfig:
    """Parameters of the costmap (Nav2's global_costmap / local_costmap sections).

    footprint: robot outline as robot-frame vertices [m]; the default is the
        0.30 x 0.30 m robot of a typical Eurobot team.
    inflation_radius: distance from obstacles out to which costs are inflated [m].
    cost_scaling_factor: exponential decay rate k of the inflated cost [1/m]
        (Nav2's default of 3.0 suits a warehouse; a 3 x 2 m table needs a
        steeper decay so that the corridors between zones stay cheap).
    lethal_threshold: occupancy (0..100) from which a map cell is an obstacle.
    track_unknown_space: unknown map cells become NO_INFORMATION (impassable)
        instead of free space.
    """

    footprint: tuple[tuple[float, float], ...] = square_footprint(0.30, 0.30)
    inflation_radius: float = 0.35
    cost_scaling_factor: float = 10.0
    lethal_threshold: int = 65
    track_unknown_space: bool = False

    def __post_init__(self) -> None:
        if len(self.footprint) < 3:
            raise ConfigError("footprint", f"needs at least 3 vertices (got {len(self.footprint)})")
        for i, (vx, vy) in enumerate(self.footprint):
            if not (math.isfinite(vx) and math.isfinite(vy)):
                raise ConfigError(f"footprint[{i}]", f"must be finite (got {(vx, vy)!r})")
        if self.inscribed_radius <= 0:
            raise ConfigError("footprint", "must enclose the robot's origin")
        require_positive("inflation_radius", self.inflation_radius)
        require_non_negative("cost_scaling_factor", self.cost_scaling_factor)
        require_range("lethal_threshold", self.lethal_threshold, 1, 100)

    @property
    def inscribed_radius(self) -> float:
        """Radius of the largest circle about the origin inside the footprint [m]."""
        pts = np.asarray(self.footprint, dtype=np.float64)
        a, b = pts, np.roll(pts, -1, axis=0)
        edge = b - a
        lengths = np.hypot(edge[:, 0], edge[:, 1])
        # signed distance from the origin to each edge's line
        cross = (a[:, 0] * edge[:, 1] - a[:, 1] * edge[:, 0]) / np.maximum(lengths, 1e-12)
        return float(np.min(np.abs(cross))) if np.all(cross > 0) or np.all(cross < 0) else 0.0

    @property
    def circumscribed_radius(self) -> float:
        """Distance from the origin to the farthest footprint vertex [m]."""
        pts = np.asarray(self.footprint, dtype=np.float64)
        return float(np.max(np.hypot(pts[:, 0], pts[:, 1])))


def inflation_cost(distance: np.ndarray, inscribed_radius: float, inflation_radius: float,
                   cost_scaling_factor: float) -> np.ndarray:
    """Nav2's inflation cost for distances [m] to the nearest lethal cell (uint8 array)."""
    d = np.asarray(distance, dtype=np.float64)
    with np.errstate(over="ignore"):
        decayed = np.floor(
            MAX_NON_OBSTACLE * np.exp(-cost_scaling_factor * (d - inscribed_radius))
        )
    cost = np.where(d <= inflation_radius, np.minimum(decayed, MAX_NON_OBSTACLE), FREE_SPACE)
    cost = np.where(d <= inscribed_radius, INSCRIBED_INFLATED_OBSTACLE, cost)
    cost = np.where(d <= 0.0, LETHAL_OBSTACLE, cost)
    return cost.astype(np.uint8)


def inflate(
    lethal: np.ndarray,
    resolution: float,
    inscribed_radius: float,
    inflation_radius: float,
    cost_scaling_factor: float,
    max_clearance: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Costs (uint8) and clearance [m] for a boolean (H, W) mask of lethal cells.

    Clearance is the exact Euclidean distance between cell centres to the
    nearest lethal cell, capped at ``max_clearance`` [m] (+inf everywhere
    when there is no lethal cell and no cap).
    """
    lethal = np.asarray(lethal, dtype=bool)
    if not lethal.any():
        distance = np.full(lethal.shape, float(max_clearance))
    else:
        distance = ndimage.distance_transform_edt(~lethal) * resolution
        if np.isfinite(max_clearance):
            np.minimum(distance, max_clearance, out=distance)
    return inflation_cost(distance, inscribed_radius, inflation_radius, cost_scaling_factor), distance


class Costmap:
    """Layered costmap over an occupancy grid: static map + marked obstacles, inflated.

    The static layer comes from ``grid`` (cells >= lethal_threshold are
    obstacles). The obstacle layer holds dynamic obstacles (the opponent
    robot) marked from points or polygons and cleared again; the combined
    costs are recomputed lazily on the first read after a change, and only
    in the window that the change can affect (the changed cells' bounding
    box grown by twice the clearance cap), which gives the same costs as a
    full recomputation at a fraction of its price.

    Clearance is exact up to ``inflation_radius`` and capped at
    ``inflation_radius + resolution`` beyond (all such cells cost 0).
    """

    def __init__(self, grid: OccupancyGrid, config: CostmapConfig | None = None) -> None:
        self.config = config or CostmapConfig()
        self.info = grid.info
        self._static_lethal = grid.occupied_mask(self.config.lethal_threshold)
        self._unknown = grid.unknown_mask() if self.config.track_unknown_space else None
        self._obstacles = np.zeros(self._static_lethal.shape, dtype=bool)
        self._keepout = np.zeros(self._static_lethal.shape, dtype=bool)
        self._costs = np.empty(self._static_lethal.shape, dtype=np.uint8)
        self._clearance = np.empty(self._static_lethal.shape, dtype=np.float64)
        self._dirty = True
        self._inflated_obstacles: np.ndarray | None = None  # the obstacle layer the costs reflect
        self.max_clearance = self.config.inflation_radius + self.info.resolution
        self.full_updates = 0
        self.window_updates = 0
        self.inscribed_radius = self.config.inscribed_radius
        self.circumscribed_radius = self.config.circumscribed_radius
        self.circumscribed_cost = int(
            inflation_cost(
                np.array(self.circumscribed_radius),
                self.inscribed_radius,
                self.config.inflation_radius,
                self.config.cost_scaling_factor,
            )
        )
        fp = np.asarray(self.config.footprint, dtype=np.float64)
        self._footprint_samples = _sample_footprint(fp, 0.5 * self.info.resolution, self.inscribed_radius)

    # --- layers ---
    @property
    def resolution(self) -> float:
        """Cell edge [m]."""
        return self.info.resolution

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells."""
        return self._static_lethal.shape  # type: ignore[return-value]

    @property
    def obstacle_mask(self) -> np.ndarray:
        """Read-only view of the obstacle layer (boolean (H, W))."""
        view = self._obstacles.view()
        view.flags.writeable = False
        return view

    def mark_points(self, points_map: np.ndarray) -> int:
        """Mark the cells holding the given map-frame points [m] ((N, 2)) as obstacles.

        Points off the grid are ignored. Returns the number of points marked.
        """
        cells = self._cells_on_grid(points_map)
        if len(cells):
            self._obstacles[cells[:, 1], cells[:, 0]] = True
            self._dirty = True
        return len(cells)

    def clear_points(self, points_map: np.ndarray) -> int:
        """Clear the obstacle-layer cells holding the given map points [m]; returns how many."""
        cells = self._cells_on_grid(points_map)
        if len(cells):
            self._obstacles[cells[:, 1], cells[:, 0]] = False
            self._dirty = True
        return len(cells)

    def clear_cells(self, mask: np.ndarray) -> None:
        """Clear the obstacle layer wherever the boolean (H, W) ``mask`` is True."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape:
            raise ValueError(f"mask shape {mask.shape} does not match the costmap {self.shape}")
        if np.any(self._obstacles & mask):
            self._obstacles &= ~mask
            self._dirty = True

    def mark_polygon(self, vertices_map: np.ndarray) -> None:
        """Mark every cell whose centre lies inside a map-frame polygon [m] as an obstacle."""
        if self._fill_polygon(self._obstacles, vertices_map):
            self._dirty = True

    def _fill_polygon(self, layer: np.ndarray, vertices_map: np.ndarray) -> bool:
        """Set the cells of ``layer`` whose centres lie inside the polygon; whether any did."""
        window = self.info.polygon_cells(vertices_map)
        if window is None or not window[2].any():
            return False
        rows, cols, inside = window
        layer[rows, cols] |= inside
        return True

    @property
    def keepout_mask(self) -> np.ndarray:
        """Read-only view of the keep-out layer (boolean (H, W))."""
        view = self._keepout.view()
        view.flags.writeable = False
        return view

    def set_keepout(self, polygons_map: list[np.ndarray]) -> None:
        """Replace the keep-out layer: cells inside these map-frame polygons [m] are lethal.

        A third layer beside the static map and the obstacle layer, for things
        the robot must not touch though its LiDAR sees over them (crates it
        placed, say); the obstacle layer's clearing never removes them.
        """
        keep = np.zeros_like(self._keepout)
        for poly in polygons_map:
            self._fill_polygon(keep, poly)
        if not np.array_equal(keep, self._keepout):
            self._keepout = keep
            self._dirty = True

    def clear_obstacles(self) -> None:
        """Empty the obstacle layer."""
        if self._obstacles.any():
            self._obstacles[:] = False
            self._dirty = True

    def _cells_on_grid(self, points_map: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_map, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        cells = self.info.world_to_grid_array(pts)
        ok = (
            (cells[:, 0] >= 0)
            & (cells[:, 0] < self.info.width)
            & (cells[:, 1] >= 0)
            & (cells[:, 1] < self.info.height)
        )
        return cells[ok]

    # --- combined costs ---
    def update(self) -> None:
        """Recompute the combined, inflated costs now (reads do this lazily)."""
        if self._inflated_obstacles is None:
            self._update_window(slice(None), slice(None), slice(None), slice(None))
            self.full_updates += 1
        else:
            changed = (self._obstacles | self._keepout) ^ self._inflated_obstacles
            rows = np.flatnonzero(changed.any(axis=1))
            if len(rows):
                cols = np.flatnonzero(changed.any(axis=0))
                h, w = self.shape
                r = int(math.ceil(self.max_clearance / self.info.resolution)) + 1
                # cells whose cost can change, and the window their nearest obstacles lie in
                a_r = slice(max(0, rows[0] - r), min(h, rows[-1] + r + 1))
                a_c = slice(max(0, cols[0] - r), min(w, cols[-1] + r + 1))
                w_r = slice(max(0, a_r.start - r), min(h, a_r.stop + r))
                w_c = slice(max(0, a_c.start - r), min(w, a_c.stop + r))
                if (w_r.stop - w_r.start) * (w_c.stop - w_c.start) > 0.6 * h * w:
                    self._update_window(slice(None), slice(None), slice(None), slice(None))
                    self.full_updates += 1
                else:
                    self._update_window(w_r, w_c, slice(a_r.start - w_r.start, a_r.stop - w_r.start),
                                        slice(a_c.start - w_c.start, a_c.stop - w_c.start))
                    self.window_updates += 1
        self._inflated_obstacles = self._obstacles | self._keepout
        self._dirty = False

    def _update_window(self, w_r: slice, w_c: slice, a_r: slice, a_c: slice) -> None:
        """Inflate the window (w_r, w_c) and keep the result for its inner part (a_r, a_c)."""
        lethal = self._static_lethal[w_r, w_c] | self._obstacles[w_r, w_c] | self._keepout[w_r, w_c]
        costs, clearance = inflate(
            lethal,
            self.info.resolution,
            self.inscribed_radius,
            self.config.inflation_radius,
            self.config.cost_scaling_factor,
            self.max_clearance,
        )
        if self._unknown is not None:
            unknown = self._unknown[w_r, w_c] & (costs < INSCRIBED_INFLATED_OBSTACLE)
            costs[unknown] = NO_INFORMATION
        if a_r == slice(None):
            self._costs, self._clearance = costs, clearance
            return
        self._costs[w_r, w_c][a_r, a_c] = costs[a_r, a_c]
        self._clearance[w_r, w_c][a_r, a_c] = clearance[a_r, a_c]

    @property
    def costs(self) -> np.ndarray:
        """Combined costs, uint8 (H, W), indexed ``[iy, ix]``; do not modify."""
        if self._dirty:
            self.update()
        return self._costs

    @property
    def clearance(self) -> np.ndarray:
        """Distance from each cell centre to the nearest lethal cell centre [m], (H, W)."""
        if self._dirty:
            self.update()
        return self._clearance

    def cost_at(self, x: float, y: float) -> int:
        """Cost of the cell holding map point (x, y) [m]; off the grid counts as lethal."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return LETHAL_OBSTACLE
        return int(self.costs[iy, ix])

    def clearance_at(self, x: float, y: float) -> float:
        """Clearance [m] at map point (x, y); 0 off the grid."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return 0.0
        return float(self.clearance[iy, ix])

    def footprint_cost(self, pose: Pose2D) -> int:
        """The highest cost under the footprint placed at ``pose``.

        Samples the outline and the interior outside the inscribed circle (the
        part that the centre cell's inflated cost does not already cover) at
        half a cell, so an obstacle inside a square robot's corner counts too.
        """
        info = self.info
        return int(_max_cost_under(self.costs, self._footprint_samples, pose.x, pose.y, pose.theta,
                                   info.origin.x, info.origin.y, info.resolution))

    def in_collision(self, pose: Pose2D) -> bool:
        """Whether the robot's footprint at ``pose`` touches a lethal cell.

        The centre cell decides most cases (inside the inscribed radius:
        collision; farther than the circumscribed radius: free); only in
        between is the footprint's outline checked.
        """
        centre = self.cost_at(pose.x, pose.y)
        if centre >= INSCRIBED_INFLATED_OBSTACLE:  # inscribed, lethal or unknown
            return True
        if centre < self.circumscribed_cost:
            return False
        return self.footprint_cost(pose) >= LETHAL_OBSTACLE


def _sample_footprint(polygon: np.ndarray, spacing: float, inscribed_radius: float) -> np.ndarray:
    """Robot-frame points covering a footprint polygon outside its inscribed circle [m].

    The outline at ``spacing``, plus a lattice at ``spacing`` of the interior
    points farther than ``inscribed_radius - 2 spacing`` from the origin.
    """
    pts = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / spacing)))
        t = np.arange(n)[:, None] / n
        pts.append(a + t * (b - a))
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing))
    lattice = np.column_stack((gx.ravel(), gy.ravel()))
    inside = points_in_polygon(lattice, polygon)
    ring = np.hypot(lattice[:, 0], lattice[:, 1]) > inscribed_radius - 2 * spacing
    pts.append(lattice[inside & ring])
    return np.vstack(pts)


@numba.njit(cache=True)
def _max_cost_under(costs, samples, x, y, theta, ox, oy, res):
    """Highest cost under robot-frame ``samples`` placed at (x, y, theta); off the map is lethal."""
    c = math.cos(theta)
    s = math.sin(theta)
    h, w = costs.shape
    worst = 0
    for k in range(samples.shape[0]):
        px = x + c * samples[k, 0] - s * samples[k, 1]
        py = y + s * samples[k, 0] + c * samples[k, 1]
        ix = int(math.floor((px - ox) / res))
        iy = int(math.floor((py - oy) / res))
        if ix < 0 or iy < 0 or ix >= w or iy >= h:
            return 254
        v = costs[iy, ix]
        if v > worst:
            worst = v
    return worst
