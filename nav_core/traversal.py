"""Grid traversal: the cells a segment crosses, in order (exact, numba).

Shared by the SLAM's free-space ray tracing and the obstacle layer's clearing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .grid import MapMetaData

__all__ = ["walk_ray", "grid_ray_cells"]


@numba.njit(cache=True)
def walk_ray(gx0, gy0, gx1, gy1, out_ix, out_iy):
    """Cells crossed from (gx0, gy0) to (gx1, gy1) [cell units], end cell excluded.

    Exact traversal: every cell the segment passes through, in order. Writes
    into ``out_ix`` / ``out_iy`` (sized for |dx| + |dy| + 1 cells) and returns
    how many it wrote. Cells are not bounds-checked.
    """
    ix = int(math.floor(gx0))
    iy = int(math.floor(gy0))
    ex = int(math.floor(gx1))
    ey = int(math.floor(gy1))
    dx = gx1 - gx0
    dy = gy1 - gy0
    if dx > 0.0:
        step_x = 1
        t_max_x = (ix + 1.0 - gx0) / dx
        t_dx = 1.0 / dx
    elif dx < 0.0:
        step_x = -1
        t_max_x = (gx0 - ix) / -dx
        t_dx = -1.0 / dx
    else:
        step_x = 0
        t_max_x = np.inf
        t_dx = np.inf
    if dy > 0.0:
        step_y = 1
        t_max_y = (iy + 1.0 - gy0) / dy
        t_dy = 1.0 / dy
    elif dy < 0.0:
        step_y = -1
        t_max_y = (gy0 - iy) / -dy
        t_dy = -1.0 / dy
    else:
        step_y = 0
        t_max_y = np.inf
        t_dy = np.inf
    n = abs(ex - ix) + abs(ey - iy)
    for k in range(n):
        out_ix[k] = ix
        out_iy[k] = iy
        # step the axis whose boundary comes first, but never past the end cell,
        # so rounding at a corner cannot make the walk miss the end cell
        if iy == ey or (ix != ex and t_max_x < t_max_y):
            ix += step_x
            t_max_x += t_dx
        else:
            iy += step_y
            t_max_y += t_dy
    return n


def grid_ray_cells(info: MapMetaData, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The grid cells (N, 2) ``(ix, iy)`` the segment from (x0, y0) to (x1, y1) [m] crosses.

    In order from the start cell; the end point's cell is excluded (the cells
    a beam ending there clears). Cells off the grid are left out.
    """
    res = info.resolution
    gx0, gy0 = (x0 - info.origin.x) / res, (y0 - info.origin.y) / res
    gx1, gy1 = (x1 - info.origin.x) / res, (y1 - info.origin.y) / res
    cap = abs(math.floor(gx1) - math.floor(gx0)) + abs(math.floor(gy1) - math.floor(gy0)) + 1
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    n = walk_ray(gx0, gy0, gx1, gy1, bx, by)
    cells = np.column_stack((bx[:n], by[:n]))
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < info.width) & (cells[:, 1] >= 0) & (cells[:, 1] < info.height)
    return cells[ok]
