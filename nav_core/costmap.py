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
from .grid import OccupancyGrid, _mark_polygon, _polygon_bounds, polygon_array

__all__ = [
    "FREE_SPACE",
    "LETHAL_OBSTACLE",
    "INSCRIBED_INFLATED_OBSTACLE",
    "MAX_NON_OBSTACLE",
    "NO_INFORMATION",
    "CostmapConfig",
    "Costmap",
    "inflate",
    "max_cost_under",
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


MAX_INFLATION_RADIUS = 3.0
"""Largest inflation radius [m]: the table's length (its cost and clearance tables hold
(radius / resolution)^2 entries, about 23 000 at 3 m and 2 cm)."""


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
        # the inflation tables grow with the square of the radius in cells
        require_positive("inflation_radius", self.inflation_radius, MAX_INFLATION_RADIUS, "m")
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
    robot) marked from points or polygons and cleared again; the keep-out
    layer holds what must not be touched though it is not seen. The combined
    costs are recomputed lazily on the first read after a change, and only
    in the window that the change can affect.

    Inflation is monotone (the cost falls with the distance to the nearest
    lethal cell), so inflating the union of layers is the cell-wise maximum
    of inflating its parts: the static and keep-out layers (which change
    once per option) are inflated together, the obstacle layer (which
    changes every scan) on its own, each by an exact windowed EDT in
    integer squared cell distances (numba), and the two are combined by
    max (costs) and min (clearance). This gives the same costs
    and clearances, bit for bit, as inflating the union at once.

    Clearance is exact up to ``inflation_radius`` and capped at
    ``inflation_radius + resolution`` beyond (all such cells cost 0).
    """

    def __init__(self, grid: OccupancyGrid, config: CostmapConfig | None = None) -> None:
        self.config = config or CostmapConfig()
        self.info = grid.info
        self._static_lethal = grid.occupied_mask(self.config.lethal_threshold)
        self._static_clearance: np.ndarray | None = None  # see static_clearance, computed on first use
        self._fixed_clearance: tuple[np.ndarray, np.ndarray] | None = None  # keep-out layer, fixed_clearance
        shape = self._static_lethal.shape
        self._unknown = grid.unknown_mask() if self.config.track_unknown_space else None
        self._unknown_arg = self._unknown if self._unknown is not None else np.zeros((1, 1), dtype=bool)
        self._obstacles = np.zeros(shape, dtype=bool)
        self._pending_polygon: np.ndarray | None = None  # set_obstacle_polygon's, not drawn yet
        self._keepout = np.zeros(shape, dtype=bool)
        self._costs = np.empty(shape, dtype=np.uint8)
        self._clearance = np.empty(shape, dtype=np.float64)
        # static + keep-out, inflated (raw costs: unknown space not applied)
        self._base_costs = np.empty(shape, dtype=np.uint8)
        self._base_clearance = np.empty(shape, dtype=np.float64)
        self._inflated_keepout: np.ndarray | None = None  # the keep-out layer the base reflects
        self._keepout_changed = False
        # the obstacle layer, inflated: squared cell distance to its nearest cell, clipped at _d2_cap
        self._inflated_obstacles = np.zeros(shape, dtype=bool)  # the obstacle layer _obstacle_d2 reflects
        # bounding boxes [r0, r1, c0, c1] (half-open) of the obstacle layer's cells changed since the
        # last update (a few apart: a robot's old and new footprints far from each other are two),
        # and of all its cells (conservative: grown by marks, emptied by clear_obstacles, empty
        # when r1 <= r0), so an update looks at these cells only
        h, w = shape
        self._changed_boxes = [[0, h, 0, w]]  # the first update looks everywhere
        self._occupied_box = [0, h, 0, w]
        self.max_clearance = self.config.inflation_radius + self.info.resolution
        # cells farther than this (Chebyshev) from a change keep their costs
        self._reach = int(math.ceil(self.max_clearance / self.info.resolution)) + 1
        self._d2_cap = self._reach * self._reach  # sqrt(cap) * resolution > max_clearance
        self._obstacle_d2 = np.full(shape, self._d2_cap, dtype=np.int32)
        self._dirty = True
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
        # cost and clearance by squared cell distance, as inflate() computes them from scipy's EDT
        d = np.sqrt(np.arange(self._d2_cap + 1, dtype=np.float64)) * self.info.resolution
        self._lut_clearance = np.minimum(d, self.max_clearance)
        self._lut_cost = inflation_cost(self._lut_clearance, self.inscribed_radius, self.config.inflation_radius,
                                        self.config.cost_scaling_factor)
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
        self._draw_pending()
        view = self._obstacles.view()
        view.flags.writeable = False
        return view

    @property
    def obstacle_bounds(self) -> tuple[int, int, int, int]:
        """Rows and columns (r0, r1, c0, c1), half-open, outside which the obstacle layer is empty
        (a bounding box, maybe larger than the tightest one; empty when r1 <= r0 or c1 <= c0)."""
        self._draw_pending()
        r0, r1, c0, c1 = self._occupied_box
        return r0, r1, c0, c1

    def mark_points(self, points_map: np.ndarray) -> int:
        """Mark the cells holding the given map-frame points [m] ((N, 2)) as obstacles.

        Points off the grid are ignored. Returns the number of points marked.
        """
        self._draw_pending()
        cells = self._cells_on_grid(points_map)
        if len(cells):
            self._obstacles[cells[:, 1], cells[:, 0]] = True
            box = _cells_box(cells)
            self._note_change(*box)
            _grow(self._occupied_box, *box)
            self._dirty = True
        return len(cells)

    def mark_flat_cells(self, flat: np.ndarray) -> int:
        """Mark the obstacle-layer cells at the given flat (row-major) indices; returns how many.

        :meth:`mark_points` for cells already known: no trip through map
        coordinates. Indices must lie on the grid.
        """
        return self._write_flat(flat, True)

    def _write_flat(self, flat: np.ndarray, value: bool) -> int:
        """:meth:`mark_flat_cells` (``value`` True) and :meth:`clear_flat_cells` (False)."""
        self._draw_pending()
        flat = np.asarray(flat, dtype=np.int64).reshape(-1)
        if len(flat):
            box = self._set_flat(flat, value)
            self._note_change(*box)
            if value:
                _grow(self._occupied_box, *box)
            self._dirty = True
        return len(flat)

    def _set_flat(self, flat: np.ndarray, value: bool) -> tuple[int, int, int, int]:
        """Set the obstacle layer to ``value`` at the flat indices (non-empty); their bounding box."""
        w, h = self.info.width, self.info.height
        r0, r1, c0, c1 = _set_flat_cells(self._obstacles.reshape(-1), flat, w, h, value)
        if r0 < 0:
            raise ValueError(f"flat cell indices must lie in [0, {w * h})")
        return int(r0), int(r1), int(c0), int(c1)

    def clear_points(self, points_map: np.ndarray) -> int:
        """Clear the obstacle-layer cells holding the given map points [m]; returns how many."""
        self._draw_pending()
        cells = self._cells_on_grid(points_map)
        if len(cells):
            self._obstacles[cells[:, 1], cells[:, 0]] = False
            self._note_change(*_cells_box(cells))
            self._dirty = True
        return len(cells)

    def clear_flat_cells(self, flat: np.ndarray) -> int:
        """Clear the obstacle-layer cells at the given flat (row-major) indices; returns how many.

        :meth:`clear_points` for cells already known: no trip through map
        coordinates. Indices must lie on the grid.
        """
        return self._write_flat(flat, False)

    def clear_cells(self, mask: np.ndarray) -> None:
        """Clear the obstacle layer wherever the boolean (H, W) ``mask`` is True."""
        self._draw_pending()
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape:
            raise ValueError(f"mask shape {mask.shape} does not match the costmap {self.shape}")
        hits = self._obstacles & mask
        rows = np.flatnonzero(hits.any(axis=1))
        if len(rows):
            cols = np.flatnonzero(hits.any(axis=0))
            self._obstacles &= ~mask
            self._note_change(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
            self._dirty = True

    def mark_polygon(self, vertices_map: np.ndarray) -> None:
        """Mark every cell whose centre lies inside a map-frame polygon [m] as an obstacle."""
        self._draw_pending()
        box = self.info.mark_polygon(self._obstacles, vertices_map)
        if box is not None:
            self._note_change(*box)
            _grow(self._occupied_box, *box)
            self._dirty = True

    def set_obstacle_polygon(self, vertices_map: np.ndarray) -> None:
        """Replace the obstacle layer by one polygon: :meth:`clear_obstacles`, then :meth:`mark_polygon`.

        The polygon's cells are filled in when the layer is next used: an
        obstacle tracked at the scan rate while far from where the costs are
        read (:meth:`layers_near`) costs its bounding box per move, not a
        rasterisation; only the last polygon is ever drawn.
        """
        poly = polygon_array(vertices_map).copy()  # a copy: it is drawn later
        info = self.info
        r0, r1, c0, c1 = self._occupied_box
        if r1 > r0 and c1 > c0:  # the cells drawn before will be cleared
            self._note_change(r0, r1, c0, c1)
        ix0, iy0, ix1, iy1 = _polygon_bounds(poly, info.origin.x, info.origin.y, info.resolution, info.width,
                                             info.height)
        if ix0 <= ix1 and iy0 <= iy1:
            self._note_change(iy0, iy1 + 1, ix0, ix1 + 1)
        self._pending_polygon = poly
        self._dirty = True

    def _draw_pending(self) -> None:
        """Fill in the polygon :meth:`set_obstacle_polygon` left to draw, if any (its changes are noted)."""
        poly = self._pending_polygon
        if poly is None:
            return
        self._pending_polygon = None
        info = self.info
        box = self._occupied_box
        ix0, iy0, ix1, iy1, marked = _replace_with_polygon(
            self._obstacles, box[0], box[1], box[2], box[3], poly, info.origin.x, info.origin.y, info.resolution,
            info.width, info.height)
        box[:] = (iy0, iy1 + 1, ix0, ix1 + 1) if marked else (0, 0, 0, 0)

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
        if not polygons_map and not self._keepout.any():
            return
        keep = np.zeros_like(self._keepout)
        for poly in polygons_map:
            self._fill_polygon(keep, poly)
        if not np.array_equal(keep, self._keepout):
            self._keepout = keep
            self._keepout_changed = True
            self._dirty = True

    def clear_obstacles(self) -> None:
        """Empty the obstacle layer."""
        self._pending_polygon = None  # never drawn: its cells were noted, clearing covers the rest
        r0, r1, c0, c1 = self._occupied_box
        if r1 > r0 and c1 > c0 and _clear_box(self._obstacles, r0, r1, c0, c1):
            self._note_change(r0, r1, c0, c1)
            self._dirty = True
        self._occupied_box[:] = (0, 0, 0, 0)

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
        self._draw_pending()
        h, w = self.shape
        if self._inflated_keepout is None:
            self._inflate_base(slice(None), slice(None), slice(None), slice(None))
            self._inflated_keepout = self._keepout.copy()
            self._keepout_changed = False
            self._update_obstacles()
            self._combine(0, h, 0, w)
            self.full_updates += 1
            self._dirty = False
            return
        rows = ()
        if self._keepout_changed:
            changed = self._keepout ^ self._inflated_keepout
            rows = np.flatnonzero(changed.any(axis=1))
            self._keepout_changed = False
        if len(rows):
            cols = np.flatnonzero(changed.any(axis=0))
            r = self._reach
            # cells whose cost can change, and the window their nearest obstacles lie in
            a_r = slice(max(0, rows[0] - r), min(h, rows[-1] + r + 1))
            a_c = slice(max(0, cols[0] - r), min(w, cols[-1] + r + 1))
            w_r = slice(max(0, a_r.start - r), min(h, a_r.stop + r))
            w_c = slice(max(0, a_c.start - r), min(w, a_c.stop + r))
            if (w_r.stop - w_r.start) * (w_c.stop - w_c.start) > 0.6 * h * w:
                self._inflate_base(slice(None), slice(None), slice(None), slice(None))
                a_r, a_c = slice(0, h), slice(0, w)
                self.full_updates += 1
            else:
                self._inflate_base(w_r, w_c, slice(a_r.start - w_r.start, a_r.stop - w_r.start),
                                   slice(a_c.start - w_c.start, a_c.stop - w_c.start))
                self.window_updates += 1
            self._inflated_keepout = self._keepout.copy()
            self._combine(a_r.start, a_r.stop, a_c.start, a_c.stop)
        if self._update_obstacles():
            self.window_updates += 1
        self._dirty = False

    def _note_change(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """Record that obstacle-layer cells in rows r0:r1, columns c0:c1 may have changed.

        A box whose cells' costs can interact with another's (closer than
        twice the inflation reach) is merged with it; distant ones are kept
        apart, so each is re-inflated in its own small window.
        """
        gap = 2 * self._reach
        boxes = self._changed_boxes
        k = 0
        while k < len(boxes):
            b0, b1, b2, b3 = boxes[k]
            if r0 <= b1 + gap and b0 <= r1 + gap and c0 <= b3 + gap and b2 <= c1 + gap:
                r0, r1, c0, c1 = min(r0, b0), max(r1, b1), min(c0, b2), max(c1, b3)
                boxes.pop(k)
                k = 0  # the grown box may now reach another
            else:
                k += 1
        boxes.append([r0, r1, c0, c1])

    def _update_obstacles(self) -> bool:
        """Re-inflate the obstacle layer where it changed and combine there; whether it had changed.

        Each changed box on its own: the distances come from the current
        layer, so cells that two boxes' windows share get the same values.
        """
        changed = False
        for box in self._changed_boxes:
            changed |= _reinflate_obstacles(self._obstacles, self._inflated_obstacles, self._obstacle_d2,
                                            self._reach, self._d2_cap, *box, *self._occupied_box, self._base_costs,
                                            self._base_clearance, self._lut_cost, self._lut_clearance,
                                            self._unknown_arg, self._unknown is not None, self._costs, self._clearance)
        self._changed_boxes.clear()
        return changed

    def _inflate_base(self, w_r: slice, w_c: slice, a_r: slice, a_c: slice) -> None:
        """Inflate static + keep-out in the window (w_r, w_c); keep the result for its inner part (a_r, a_c).

        What :func:`inflate` gives with ``max_clearance``, bit for bit: the
        squared cell distances (exact below the cap, numba) through the
        cost and clearance tables.
        """
        lethal = self._static_lethal[w_r, w_c] | self._keepout[w_r, w_c]
        d2 = _capped_squared_distance(lethal, self._reach, self._d2_cap)[a_r, a_c]
        self._base_costs[w_r, w_c][a_r, a_c] = self._lut_cost[d2]
        self._base_clearance[w_r, w_c][a_r, a_c] = self._lut_clearance[d2]

    def _combine(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """Combined costs and clearance over rows r0:r1, columns c0:c1 from the base and the obstacle layer."""
        _combine_layers(self._base_costs, self._base_clearance, self._obstacle_d2, self._lut_cost,
                        self._lut_clearance, self._unknown_arg, self._unknown is not None,
                        self._costs, self._clearance, r0, r1, c0, c1)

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

    def layers_near(self, x: float, y: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(:attr:`costs`, :attr:`clearance`), exact at every cell within ``radius`` [m] of map point
        (x, y); elsewhere they may lag changes of the obstacle layer.

        A change of the obstacle layer moves costs only within the inflation
        reach of the changed cells. While every such window stays farther than
        ``radius``, its re-inflation waits for the next read of the whole map
        (:attr:`costs`, :meth:`update`), which then brings the windows of all
        the changes since up to date at once, to the same numbers. A
        controller reading only around the robot so skips re-inflating an
        obstacle tracked at the scan rate while it is far away.
        """
        if self._dirty and (self._inflated_keepout is None or self._keepout_changed
                            or self._changes_within(x, y, radius)):
            self.update()
        return self._costs, self._clearance

    def _changes_within(self, x: float, y: float, radius: float) -> bool:
        """Whether a pending obstacle-layer change can move a cost within ``radius`` [m] of (x, y)."""
        info = self.info
        res, r = info.resolution, self._reach
        # cells at most ``reach`` (Chebyshev) from a changed box can change; one cell of slack more
        px = (x - info.origin.x) / res
        py = (y - info.origin.y) / res
        limit = radius / res + 1.0
        for r0, r1, c0, c1 in self._changed_boxes:
            dx = max(c0 - r - px, 0.0, px - (c1 + r))
            dy = max(r0 - r - py, 0.0, py - (r1 + r))
            if dx * dx + dy * dy <= limit * limit:
                return True
        return False

    def cost_at(self, x: float, y: float) -> int:
        """Cost of the cell holding map point (x, y) [m]; off the grid counts as lethal."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return LETHAL_OBSTACLE
        return int(self.costs[iy, ix])

    def cost_at_with_keepout(self, x: float, y: float, keepout: np.ndarray) -> int:
        """The cost at map point (x, y) [m] were ``keepout`` (boolean (H, W)) the keep-out layer.

        What :meth:`cost_at` would return after the keep-out layer were
        replaced by ``keepout``, to the same value, but worked out around the
        point alone (the costmap itself is left as it is): a way to ask
        "what if" of the keep-out layer without re-inflating.
        """
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return LETHAL_OBSTACLE
        keepout = np.asarray(keepout, dtype=bool)
        if keepout.shape != self.shape:
            raise ValueError(f"keep-out shape {keepout.shape} does not match the costmap {self.shape}")
        self._draw_pending()
        return int(_cost_around(self._static_lethal, self._obstacles, keepout, self._unknown_arg,
                                self._unknown is not None, ix, iy, self._reach, self._d2_cap, self._lut_cost))

    def clearance_at(self, x: float, y: float) -> float:
        """Clearance [m] at map point (x, y); 0 off the grid."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return 0.0
        return float(self.clearance[iy, ix])

    @property
    def static_clearance(self) -> np.ndarray:
        """Distance [m] from each cell centre to the nearest lethal cell of the static layer (the map
        alone: no obstacle, no keep-out), (H, W), uncapped (+inf without any such cell); computed on
        first use; do not modify."""
        if self._static_clearance is None:
            lethal = self._static_lethal
            self._static_clearance = (ndimage.distance_transform_edt(~lethal) * self.info.resolution
                                      if lethal.any() else np.full(lethal.shape, np.inf))
        return self._static_clearance

    def static_clearance_at(self, x: float, y: float) -> float:
        """:attr:`static_clearance` [m] at map point (x, y); 0 off the grid."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return 0.0
        return float(self.static_clearance[iy, ix])

    @property
    def fixed_clearance(self) -> np.ndarray:
        """Distance [m] from each cell centre to the nearest lethal cell of the static layer or the
        keep-out layer (what the robot must not touch, without the obstacle layer's passing
        obstacles), (H, W), uncapped; :attr:`static_clearance` while the keep-out layer is empty,
        else computed again after each change of it; do not modify."""
        keepout = self._keepout
        cached = self._fixed_clearance
        if cached is None or cached[0] is not keepout:  # set_keepout replaces the array on a change
            field = (ndimage.distance_transform_edt(~(self._static_lethal | keepout)) * self.info.resolution
                     if keepout.any() else self.static_clearance)
            cached = self._fixed_clearance = (keepout, field)
        return cached[1]

    def fixed_clearance_at(self, x: float, y: float) -> float:
        """:attr:`fixed_clearance` [m] at map point (x, y); 0 off the grid."""
        ix, iy = self.info.world_to_grid(x, y)
        if not self.info.in_bounds(ix, iy):
            return 0.0
        return float(self.fixed_clearance[iy, ix])

    @property
    def footprint_samples(self) -> np.ndarray:
        """The robot-frame points [m] that :meth:`footprint_cost` checks, (N, 2); do not modify."""
        return self._footprint_samples

    def footprint_cost(self, pose: Pose2D) -> int:
        """The highest cost under the footprint placed at ``pose``.

        Samples the outline and the interior outside the inscribed circle (the
        part that the centre cell's inflated cost does not already cover) at
        half a cell, so an obstacle inside a square robot's corner counts too.
        """
        info = self.info
        return int(max_cost_under(self.costs, self._footprint_samples, pose.x, pose.y, pose.theta,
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
def max_cost_under(costs, samples, x, y, theta, ox, oy, res):
    """Highest cost under robot-frame ``samples`` placed at (x, y, theta); off the map is lethal.

    The kernel of :meth:`Costmap.footprint_cost` (with its
    :attr:`Costmap.footprint_samples`), callable from other numba kernels.
    """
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


@numba.njit(cache=True)
def _set_flat_cells(layer, flat, width, height, value):
    """Set ``layer`` (flat view of an (height, width) layer) to ``value`` at the flat indices, and return
    their bounding box (r0, r1, c0, c1), half-open; (-1, -1, -1, -1), and nothing set, when an index
    lies off the grid."""
    r0 = c0 = height + width
    r1 = c1 = -1
    for k in range(flat.shape[0]):
        f = flat[k]
        if f < 0 or f >= width * height:
            return -1, -1, -1, -1
        r = f // width
        c = f - r * width
        r0 = min(r0, r)
        r1 = max(r1, r)
        c0 = min(c0, c)
        c1 = max(c1, c)
    for k in range(flat.shape[0]):
        layer[flat[k]] = value
    return r0, r1 + 1, c0, c1 + 1


def _cells_box(cells: np.ndarray) -> tuple[int, int, int, int]:
    """Bounding box (r0, r1, c0, c1), half-open, of (N, 2) (ix, iy) cells."""
    lo = cells.min(axis=0)
    hi = cells.max(axis=0)
    return int(lo[1]), int(hi[1]) + 1, int(lo[0]), int(hi[0]) + 1


def _grow(box: list[int], r0: int, r1: int, c0: int, c1: int) -> None:
    """Grow the half-open box [r0, r1, c0, c1] in place to cover another (an empty one: replace it)."""
    b0, b1, b2, b3 = box
    if b1 <= b0 or b3 <= b2:
        box[:] = (r0, r1, c0, c1)
    else:
        box[:] = (min(b0, r0), max(b1, r1), min(b2, c0), max(b3, c1))


@numba.njit(cache=True)
def _cost_around(static, obstacles, keepout, unknown, track_unknown, ix, iy, reach, cap, lut_cost):
    """Cost of cell (ix, iy) from the lethal cells of the three layers within ``reach`` of it.

    Rows are searched outwards from the cell's own, and the search stops at
    the first row farther than the nearest lethal cell found.
    """
    h, w = static.shape
    best = cap
    j0 = max(0, ix - reach)
    j1 = min(w, ix + reach + 1)
    for k in range(2 * reach + 1):
        di = (k + 1) // 2 if k % 2 else -(k // 2)  # 0, 1, -1, 2, -2, ...
        if di * di >= best:
            break
        i = iy + di
        if i < 0 or i >= h:
            continue
        for j in range(j0, j1):
            if static[i, j] or obstacles[i, j] or keepout[i, j]:
                dj = j - ix
                d = di * di + dj * dj
                if d < best:
                    best = d
    c = lut_cost[best]
    if track_unknown and c < 253 and unknown[iy, ix]:
        c = 255
    return c


@numba.njit(cache=True)
def _replace_with_polygon(layer, r0, r1, c0, c1, poly, ox, oy, res, width, height):
    """_clear_box over rows r0:r1, columns c0:c1, then grid's _mark_polygon: the polygon's window
    (ix0, iy0, ix1, iy1) and whether any cell was marked."""
    if r1 > r0 and c1 > c0:
        _clear_box(layer, r0, r1, c0, c1)
    return _mark_polygon(layer, poly, ox, oy, res, width, height)


@numba.njit(cache=True)
def _clear_box(layer, r0, r1, c0, c1):
    """Clear rows r0:r1, columns c0:c1 of a boolean layer; whether any cell was set."""
    found = False
    for i in range(r0, r1):
        for j in range(c0, c1):
            if layer[i, j]:
                layer[i, j] = False
                found = True
    return found


@numba.njit(cache=True, inline="always")
def _lower_envelope(row, n, cap, v, z):
    """The lower envelope of the parabolas (x - q)^2 + row[q] of the columns q < n with
    row[q] < cap (Felzenszwalb and Huttenlocher): v[0..k] their columns left to right, z[j] the
    x where parabola v[j] takes over (z[0] = -inf, z[k + 1] = +inf); returns k, -1 when no
    column is below cap. The breakpoints' float comparisons are exact at these magnitudes."""
    k = -1
    for q in range(n):
        fq = row[q]
        if fq >= cap:
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -np.inf
            z[1] = np.inf
            continue
        s = ((fq + q * q) - (row[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        while s <= z[k]:
            k -= 1
            s = ((fq + q * q) - (row[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    return k


@numba.njit(cache=True)
def _capped_squared_distance(lethal, reach, cap):
    """Squared Euclidean distance [cells^2] from each cell to the nearest True cell of ``lethal``,
    exact where it is below ``cap`` (= reach^2), ``cap`` elsewhere (int32).

    Separable, as :func:`_update_obstacle_distance`: the vertical distance
    to the column's nearest lethal cell, then the lower envelope of the
    parabolas (x - q)^2 + g(q)^2 along each row (Felzenszwalb and
    Huttenlocher).
    """
    h, w = lethal.shape
    far = 1 << 30
    g2 = np.empty((h, w), dtype=np.int64)
    for j in range(w):
        last = -far
        for i in range(h):
            if lethal[i, j]:
                last = i
            g2[i, j] = i - last
        nxt = far
        for i in range(h - 1, -1, -1):
            if lethal[i, j]:
                nxt = i
            g = min(g2[i, j], nxt - i)
            g2[i, j] = g * g if g < reach else cap
    out = np.empty((h, w), dtype=np.int32)
    v = np.empty(w, dtype=np.int64)
    z = np.empty(w + 1, dtype=np.float64)
    for i in range(h):
        row = g2[i]
        k = _lower_envelope(row, w, cap, v, z)
        if k < 0:
            for j in range(w):
                out[i, j] = cap
            continue
        k0 = 0
        for j in range(w):
            while z[k0 + 1] < j:
                k0 += 1
            dq = j - v[k0]
            d = dq * dq + row[v[k0]]
            out[i, j] = d if d < cap else cap
    return out


@numba.njit(cache=True)
def _update_obstacle_distance(obstacles, inflated, d2, reach, cap, ch_r0, ch_r1, ch_c0, ch_c1,
                              oc_r0, oc_r1, oc_c0, oc_c1, base_costs, base_clearance, lut_cost, lut_clearance,
                              unknown, track_unknown, costs, clearance):
    """Bring the squared distance field ``d2`` of the obstacle layer up to date with ``obstacles``.

    ``inflated`` is the layer ``d2`` reflects; they can differ only inside
    the changed box (ch_*) and ``obstacles`` is empty outside the occupied
    box (oc_*) (half-open boxes: rows r0:r1, columns c0:c1). The cells within ``reach``
    (Chebyshev) of a change get the exact squared Euclidean distance
    [cells^2] to the nearest obstacle cell, clipped at ``cap`` (= reach^2:
    farther cells are beyond the clearance cap anyway), which lies within
    ``reach`` of them. ``inflated`` is then updated, and each cell whose
    distance changed gets its combined cost and clearance (_combine_cell).
    Returns the rows and columns (r0, r1, c0, c1) looked at (r1 <= r0:
    nothing changed).

    The distance is separable: a column pass finds each cell's vertical
    distance to the nearest obstacle in its column, a row pass the lower
    envelope of the parabolas (x - q)^2 + g(q)^2 (Felzenszwalb and
    Huttenlocher), all in integers but the envelope's breakpoints, whose
    float comparisons are exact at these magnitudes.
    """
    h, w = obstacles.shape
    r0 = h
    r1 = -1
    c0 = w
    c1 = -1
    for i in range(max(0, ch_r0), min(h, ch_r1)):
        for j in range(max(0, ch_c0), min(w, ch_c1)):
            if obstacles[i, j] != inflated[i, j]:
                inflated[i, j] = obstacles[i, j]
                if i < r0:
                    r0 = i
                r1 = i
                if j < c0:
                    c0 = j
                if j > c1:
                    c1 = j
    if r1 < 0:
        return 0, 0, 0, 0
    # the cells whose distance may change, and the sources of their distances
    a_r0 = max(0, r0 - reach)
    a_r1 = min(h, r1 + reach + 1)
    a_c0 = max(0, c0 - reach)
    a_c1 = min(w, c1 + reach + 1)
    s_r0 = max(a_r0 - reach, oc_r0, 0)
    s_r1 = min(a_r1 + reach, oc_r1, h)
    s_c0 = max(a_c0 - reach, oc_c0, 0)
    s_c1 = min(a_c1 + reach, oc_c1, w)
    if s_r1 <= s_r0 or s_c1 <= s_c0:
        for i in range(a_r0, a_r1):
            for j in range(a_c0, a_c1):
                if d2[i, j] != cap:
                    d2[i, j] = cap
                    _combine_cell(base_costs, base_clearance, d2, lut_cost, lut_clearance, unknown, track_unknown,
                                  costs, clearance, i, j)
        return a_r0, a_r1, a_c0, a_c1
    nr = a_r1 - a_r0
    nc = s_c1 - s_c0
    far = 1 << 30
    lo = min(a_r0, s_r0)
    hi = max(a_r1, s_r1)
    # column pass: squared vertical distance to the column's nearest obstacle, cap if none within reach
    g2 = np.empty((nr, nc), dtype=np.int64)
    up = np.empty(nr, dtype=np.int64)
    for jj in range(nc):
        j = s_c0 + jj
        last = -far
        for i in range(lo, a_r1):
            if s_r0 <= i < s_r1 and obstacles[i, j]:
                last = i
            if i >= a_r0:
                up[i - a_r0] = i - last
        nxt = far
        for i in range(hi - 1, a_r0 - 1, -1):
            if s_r0 <= i < s_r1 and obstacles[i, j]:
                nxt = i
            if i < a_r1:
                g = min(up[i - a_r0], nxt - i)
                g2[i - a_r0, jj] = g * g if g < reach else cap
    # row pass: lower envelope of the parabolas of the columns with an obstacle within reach
    v = np.empty(nc, dtype=np.int64)
    z = np.empty(nc + 1, dtype=np.float64)
    for ii in range(nr):
        row = g2[ii]
        k = _lower_envelope(row, nc, cap, v, z)
        i = a_r0 + ii
        k0 = k
        k = 0
        for j in range(a_c0, a_c1):
            if k0 < 0:
                d = cap
            else:
                q = j - s_c0
                while z[k + 1] < q:
                    k += 1
                dq = q - v[k]
                d = dq * dq + row[v[k]]
                if d > cap:
                    d = cap
            # only where the distance changed can the costs: _combine_cell written out, as numba does
            # not inline the call here and calling it made this pass about 4x slower (measured)
            if d != d2[i, j]:
                d2[i, j] = d
                c = lut_cost[d]
                b = base_costs[i, j]
                if b > c:
                    c = b
                if track_unknown and c < 253 and unknown[i, j]:
                    c = 255
                costs[i, j] = c
                cl = lut_clearance[d]
                bc = base_clearance[i, j]
                clearance[i, j] = bc if bc < cl else cl
    return a_r0, a_r1, a_c0, a_c1


@numba.njit(cache=True)
def _reinflate_obstacles(obstacles, inflated, d2, reach, cap, ch_r0, ch_r1, ch_c0, ch_c1, oc_r0, oc_r1, oc_c0, oc_c1,
                         base_costs, base_clearance, lut_cost, lut_clearance, unknown, track_unknown, costs, clearance):
    """_update_obstacle_distance; whether anything changed."""
    r0, r1, c0, c1 = _update_obstacle_distance(obstacles, inflated, d2, reach, cap, ch_r0, ch_r1, ch_c0, ch_c1,
                                               oc_r0, oc_r1, oc_c0, oc_c1, base_costs, base_clearance, lut_cost,
                                               lut_clearance, unknown, track_unknown, costs, clearance)
    return r1 > r0


@numba.njit(cache=True)
def _combine_layers(base_costs, base_clearance, d2, lut_cost, lut_clearance, unknown, track_unknown,
                    costs, clearance, r0, r1, c0, c1):
    """_combine_cell over rows r0:r1, columns c0:c1."""
    for i in range(r0, r1):
        for j in range(c0, c1):
            _combine_cell(base_costs, base_clearance, d2, lut_cost, lut_clearance, unknown, track_unknown,
                          costs, clearance, i, j)


@numba.njit(cache=True)
def _combine_cell(base_costs, base_clearance, d2, lut_cost, lut_clearance, unknown, track_unknown,
                  costs, clearance, i, j):
    """Cost = max(base, inflated obstacle layer), clearance = min of both, unknown space applied."""
    k = d2[i, j]
    c = lut_cost[k]
    b = base_costs[i, j]
    if b > c:
        c = b
    if track_unknown and c < 253 and unknown[i, j]:
        c = 255
    costs[i, j] = c
    cl = lut_clearance[k]
    bc = base_clearance[i, j]
    clearance[i, j] = bc if bc < cl else cl
