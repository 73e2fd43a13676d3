"""Occupancy grids with nav_msgs/OccupancyGrid semantics, and rasterising shapes into them.

A grid is ``width`` x ``height`` square cells of ``resolution`` metres, its
cell (0, 0) having its lower-left corner at ``origin`` in the map frame.
Cells are addressed ``(ix, iy)`` = (column, row); the array ``data`` is indexed
``data[iy, ix]``, row 0 at the lowest y, as in nav_msgs (row-major from the
origin). Values: -1 unknown, 0 free ... 100 occupied.

Cells exist only here and in the modules that plan on grids; everything else
speaks metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from .geometry import Pose2D

__all__ = ["MapMetaData", "OccupancyGrid", "polygon_array", "FREE", "OCCUPIED", "UNKNOWN"]

FREE = 0
OCCUPIED = 100
UNKNOWN = -1


def polygon_array(vertices) -> np.ndarray:
    """The polygon's vertices as a contiguous float64 (N, 2) array [m]; at least 3 of them."""
    poly = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 3:
        raise ValueError(f"a polygon needs at least 3 vertices (got {len(poly)})")
    return poly


@dataclass(frozen=True, slots=True)
class MapMetaData:
    """Size and placement of a grid (nav_msgs/MapMetaData).

    resolution: cell edge [m/cell]; width, height: number of cells along x and y;
    origin: map-frame pose of the lower-left corner of cell (0, 0) [m, rad]
    (only yaw = 0 is supported).
    """

    resolution: float
    width: int
    height: int
    origin: Pose2D = field(default_factory=Pose2D)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be > 0 m/cell (got {self.resolution!r})")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"grid size must be positive (got {self.width} x {self.height})")
        if self.origin.theta != 0.0:
            raise ValueError(f"only an origin yaw of 0 is supported (got {self.origin.theta!r})")

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent of the grid along x and y [m]."""
        return self.width * self.resolution, self.height * self.resolution

    def world_to_grid(self, x: float, y: float) -> tuple[int, int]:
        """The cell ``(ix, iy)`` that contains map point (x, y) [m]; may lie off the grid."""
        return (
            int(math.floor((x - self.origin.x) / self.resolution)),
            int(math.floor((y - self.origin.y) / self.resolution)),
        )

    def grid_to_world(self, ix: float, iy: float) -> tuple[float, float]:
        """Map coordinates [m] of the centre of cell ``(ix, iy)``."""
        return (
            self.origin.x + (ix + 0.5) * self.resolution,
            self.origin.y + (iy + 0.5) * self.resolution,
        )

    def world_to_grid_array(self, xy: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`world_to_grid`: (N, 2) metres -> (N, 2) int64 cells."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        cells = np.floor((xy - (self.origin.x, self.origin.y)) / self.resolution)
        return cells.astype(np.int64)

    def grid_to_world_array(self, cells: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`grid_to_world`: (N, 2) cells -> (N, 2) cell centres [m]."""
        cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        return (cells + 0.5) * self.resolution + (self.origin.x, self.origin.y)

    def in_bounds(self, ix: int, iy: int) -> bool:
        """Whether cell ``(ix, iy)`` lies on the grid."""
        return 0 <= ix < self.width and 0 <= iy < self.height

    def polygon_cells(self, vertices: np.ndarray) -> tuple[slice, slice, np.ndarray] | None:
        """The cells whose centres lie inside a map-frame polygon ((N, 2) [m], even-odd rule).

        Returns the row and column slices of the polygon's bounding window on
        the grid and a boolean mask over that window, or None when the
        polygon misses the grid.
        """
        poly = polygon_array(vertices)
        ix0, iy0, ix1, iy1, inside = _polygon_window(poly, self.origin.x, self.origin.y, self.resolution,
                                                      self.width, self.height)
        if ix0 > ix1 or iy0 > iy1:
            return None
        return slice(iy0, iy1 + 1), slice(ix0, ix1 + 1), inside

    def mark_polygon(self, layer: np.ndarray, vertices: np.ndarray) -> tuple[int, int, int, int] | None:
        """Set the cells of the boolean (height, width) ``layer`` that :meth:`polygon_cells` finds.

        Returns the polygon's window (row0, row1, col0, col1), half-open, when
        it holds a cell inside, else None (and ``layer`` is unchanged).
        """
        poly = polygon_array(vertices)
        ix0, iy0, ix1, iy1, any_inside = _mark_polygon(layer, poly, self.origin.x, self.origin.y,
                                                       self.resolution, self.width, self.height)
        return (iy0, iy1 + 1, ix0, ix1 + 1) if any_inside else None

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Map x and y [m] of every cell centre, each shaped (height, width)."""
        xs = self.origin.x + (np.arange(self.width) + 0.5) * self.resolution
        ys = self.origin.y + (np.arange(self.height) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)


class OccupancyGrid:
    """A 2D occupancy grid (nav_msgs/OccupancyGrid): metadata plus int8 cell values."""

    def __init__(self, info: MapMetaData, data: np.ndarray | None = None) -> None:
        self.info = info
        if data is None:
            data = np.zeros((info.height, info.width), dtype=np.int8)
        data = np.asarray(data)
        if data.shape != (info.height, info.width):
            raise ValueError(
                f"grid data shape {data.shape} does not match metadata "
                f"(height, width) = ({info.height}, {info.width})"
            )
        self.data = data.astype(np.int8, copy=False)

    @classmethod
    def from_extent(
        cls,
        x_min: float,
        y_min: float,
        x_max: float,
        y_max: float,
        resolution: float,
        fill: int = FREE,
    ) -> "OccupancyGrid":
        """A grid covering the rectangle [x_min, x_max] x [y_min, y_max] [m], filled with ``fill``."""
        width = int(round((x_max - x_min) / resolution))
        height = int(round((y_max - y_min) / resolution))
        info = MapMetaData(resolution, width, height, Pose2D(x_min, y_min, 0.0))
        return cls(info, np.full((height, width), fill, dtype=np.int8))

    # --- convenience pass-throughs ---
    @property
    def resolution(self) -> float:
        """Cell edge [m]."""
        return self.info.resolution

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells."""
        return self.data.shape  # type: ignore[return-value]

    def world_to_grid(self, x: float, y: float) -> tuple[int, int]:
        """See :meth:`MapMetaData.world_to_grid`."""
        return self.info.world_to_grid(x, y)

    def grid_to_world(self, ix: float, iy: float) -> tuple[float, float]:
        """See :meth:`MapMetaData.grid_to_world`."""
        return self.info.grid_to_world(ix, iy)

    def copy(self) -> "OccupancyGrid":
        """An independent copy."""
        return OccupancyGrid(self.info, self.data.copy())

    def occupied_mask(self, threshold: int = 65) -> np.ndarray:
        """Boolean (height, width): cells whose occupancy is >= ``threshold`` (0..100)."""
        return self.data >= threshold

    def unknown_mask(self) -> np.ndarray:
        """Boolean (height, width): cells of unknown occupancy."""
        return self.data < 0

    def free_mask(self, threshold: int = 25) -> np.ndarray:
        """Boolean (height, width): known cells with occupancy below ``threshold``."""
        return (self.data >= 0) & (self.data < threshold)

    # --- rasterising ---
    def fill_rectangle(
        self, x_min: float, y_min: float, x_max: float, y_max: float, value: int = OCCUPIED
    ) -> None:
        """Set every cell whose centre lies in [x_min, x_max] x [y_min, y_max] [m] to ``value``."""
        info = self.info
        res = info.resolution
        # centre (i + 0.5) res + o >= min  <=>  i >= (min - o)/res - 0.5
        ix0 = max(0, math.ceil((x_min - info.origin.x) / res - 0.5 - 1e-9))
        iy0 = max(0, math.ceil((y_min - info.origin.y) / res - 0.5 - 1e-9))
        ix1 = min(info.width - 1, math.floor((x_max - info.origin.x) / res - 0.5 + 1e-9))
        iy1 = min(info.height - 1, math.floor((y_max - info.origin.y) / res - 0.5 + 1e-9))
        if ix0 <= ix1 and iy0 <= iy1:
            self.data[iy0 : iy1 + 1, ix0 : ix1 + 1] = value

    def fill_polygon(self, vertices: np.ndarray, value: int = OCCUPIED) -> None:
        """Set every cell whose centre lies inside the polygon ``vertices`` ((N, 2) [m]) to ``value``.

        Inside is decided by the even-odd rule, so any simple polygon, convex or
        not, works.
        """
        window = self.info.polygon_cells(vertices)
        if window is not None:
            rows, cols, inside = window
            self.data[rows, cols][inside] = value

    def fill_border(self, cells: int = 1, value: int = OCCUPIED) -> None:
        """Set the outermost ``cells`` rings of the grid to ``value`` (walls at the grid's edge)."""
        if cells <= 0:
            return
        self.data[:cells, :] = value
        self.data[-cells:, :] = value
        self.data[:, :cells] = value
        self.data[:, -cells:] = value

    def __repr__(self) -> str:
        i = self.info
        return (
            f"OccupancyGrid({i.width}x{i.height} @ {i.resolution} m, "
            f"origin=({i.origin.x}, {i.origin.y}))"
        )


@numba.njit(cache=True)
def _polygon_bounds(poly, ox, oy, res, width, height):
    """The cells (ix0, iy0, ix1, iy1), inclusive and clipped to the grid (empty when ix0 > ix1 or
    iy0 > iy1), of the (N, 2) polygon's bounding box: every cell it can hold lies among them."""
    xmin = poly[0, 0]
    xmax = poly[0, 0]
    ymin = poly[0, 1]
    ymax = poly[0, 1]
    for k in range(1, poly.shape[0]):
        xmin = min(xmin, poly[k, 0])
        xmax = max(xmax, poly[k, 0])
        ymin = min(ymin, poly[k, 1])
        ymax = max(ymax, poly[k, 1])
    ix0 = max(0, int(math.floor((xmin - ox) / res)))
    iy0 = max(0, int(math.floor((ymin - oy) / res)))
    ix1 = min(width - 1, int(math.floor((xmax - ox) / res)))
    iy1 = min(height - 1, int(math.floor((ymax - oy) / res)))
    return ix0, iy0, ix1, iy1


@numba.njit(cache=True)
def _polygon_window(poly, ox, oy, res, width, height):
    """The polygon's bounding window on the grid (ix0, iy0, ix1, iy1, clipped; empty when ix0 > ix1
    or iy0 > iy1) and the mask of the window's cells whose centres lie inside (even-odd rule).

    The same arithmetic as :func:`nav_core.geometry.points_in_polygon` on the
    cell centres, so the same cells, without the (N, 2) arrays of centres.
    """
    n = poly.shape[0]
    ix0, iy0, ix1, iy1 = _polygon_bounds(poly, ox, oy, res, width, height)
    if ix0 > ix1 or iy0 > iy1:
        return ix0, iy0, ix1, iy1, np.zeros((0, 0), dtype=np.bool_)
    inside = np.zeros((iy1 - iy0 + 1, ix1 - ix0 + 1), dtype=np.bool_)
    for k in range(n):
        ax = poly[k, 0]
        ay = poly[k, 1]
        bx = poly[(k + 1) % n, 0]
        by = poly[(k + 1) % n, 1]
        if ay == by:
            continue  # a horizontal edge never crosses a horizontal ray
        slope = (bx - ax) / (by - ay)
        for r in range(iy1 - iy0 + 1):
            py = oy + ((iy0 + r) + 0.5) * res
            if (ay > py) == (by > py):
                continue
            x_cross = ax + (py - ay) * slope
            for c in range(ix1 - ix0 + 1):
                px = ox + ((ix0 + c) + 0.5) * res
                if px < x_cross:
                    inside[r, c] = not inside[r, c]
    return ix0, iy0, ix1, iy1, inside


@numba.njit(cache=True)
def _mark_polygon(layer, poly, ox, oy, res, width, height):
    """Set ``layer``'s cells inside the polygon; the window (ix0, iy0, ix1, iy1) and whether any was."""
    ix0, iy0, ix1, iy1, inside = _polygon_window(poly, ox, oy, res, width, height)
    found = False
    for r in range(inside.shape[0]):
        for c in range(inside.shape[1]):
            if inside[r, c]:
                layer[iy0 + r, ix0 + c] = True
                found = True
    return ix0, iy0, ix1, iy1, found
