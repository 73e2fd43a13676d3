"""The static occupancy map of the Eurobot table, as the main robot's navigation sees it.

Obstacles for a main robot are the borders and the granary (forbidden to main
robots, 0.055 m high). Crates (0.03 m) are pushed, not avoided, and zones are
flat, so neither is in the map.
"""

from __future__ import annotations

import numpy as np

from nav_core.grid import OCCUPIED, OccupancyGrid
from nav_core.raycast import rectangle_segments

from . import rules

__all__ = ["table_occupancy_grid", "table_lidar_segments"]


def table_occupancy_grid(resolution: float = 0.02, margin: float = 0.0) -> OccupancyGrid:
    """The table's occupancy grid at ``resolution`` [m/cell].

    margin: extra map around the playing area [m]. With 0 the map is exactly
    the 3.0 x 2.0 m playing area (150 x 100 cells at 2 cm) and the borders,
    which stand just outside it, are its outermost ring of cells; with a
    margin of at least the border thickness the borders are rasterised where
    they are and the cells beyond them are occupied too (nothing to see
    there).
    """
    if margin < 0:
        raise ValueError(f"margin must be >= 0 m (got {margin!r})")
    grid = OccupancyGrid.from_extent(
        -margin, -margin, rules.TABLE_LENGTH + margin, rules.TABLE_WIDTH + margin, resolution
    )
    if margin < 0.5 * resolution:
        grid.fill_border(1, OCCUPIED)
    else:
        area = rules.PLAYING_AREA
        grid.data[:] = OCCUPIED
        # free the playing area: every cell whose centre is inside it
        grid.fill_rectangle(area.x_min, area.y_min, area.x_max, area.y_max, 0)
    g = rules.GRANARY
    grid.fill_rectangle(g.x_min, g.y_min, g.x_max, g.y_max, OCCUPIED)
    return grid


def table_lidar_segments(mount_height: float = 0.05) -> np.ndarray:
    """The table's static faces that a scan plane at ``mount_height`` [m] sees, as (M, 4) segments [m].

    With the default 0.05 m mount: the borders' inner faces (0.07 m high,
    the playing area's edges) and the granary's outline (0.055 m); never the
    0.03 m crates, which move and are not part of the static table.
    """
    segments = []
    if rules.BORDER_HEIGHT > mount_height:
        segments.append(rectangle_segments(0.0, 0.0, rules.TABLE_LENGTH, rules.TABLE_WIDTH))
    if rules.GRANARY_HEIGHT > mount_height:
        g = rules.GRANARY
        segments.append(rectangle_segments(g.x_min, g.y_min, g.x_max, g.y_max))
    return np.vstack(segments) if segments else np.empty((0, 4))
