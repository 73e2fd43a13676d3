"""Grid traversal: the cells a segment crosses, in order (exact, numba).

Shared by the SLAM's free-space ray tracing and the obstacle layer's clearing.

:func:`walk_ray` walks a whole segment and needs a buffer as long as the
walk. The kernels that trace beams into a grid of known size use
:func:`walk_ray_clipped`, which first clips the segment to the grid's
rectangle widened by :data:`CLIP_MARGIN` cells (Liang-Barsky,
:func:`clip_segment`): a beam from a sensor far off the grid walks only
the part near the grid, in a buffer of :func:`ray_buffer_size` cells, and a
beam that misses the grid walks nothing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .grid import MapMetaData

__all__ = ["walk_ray", "walk_ray_clipped", "clip_segment", "ray_buffer_size", "grid_ray_cells", "CLIP_MARGIN"]

CLIP_MARGIN = 2.0
"""Segments are clipped to the grid widened by this many cells on every side [cells].

Far wider than the rounding of a clipped end point, so the clipped walk enters
and leaves the grid itself along the original segment. A segment lying within
the band is walked as it is: the SLAM and the obstacle layer used to clamp a
beam's far end into this same band, so every beam they walked unbent before is
walked cell for cell as before.
"""

_MAX_CELL_COORD = 2.0**62
"""Beyond this [cells] a coordinate's cell index does not fit an int64."""


@numba.njit(cache=True)
def walk_ray(gx0, gy0, gx1, gy1, out_ix, out_iy):
    """Cells crossed from (gx0, gy0) to (gx1, gy1) [cell units], end cell excluded.

    Exact traversal: every cell the segment passes through, in order. Writes
    into ``out_ix`` / ``out_iy`` (sized for |dx| + |dy| + 1 cells) and returns
    how many it wrote. Cells are not bounds-checked. A non-finite coordinate
    walks nothing (returns 0); a walk longer than the buffers raises
    IndexError instead of writing past them.
    """
    fx0 = np.floor(gx0)
    fy0 = np.floor(gy0)
    fx1 = np.floor(gx1)
    fy1 = np.floor(gy1)
    if not (math.isfinite(fx0) and math.isfinite(fy0) and math.isfinite(fx1) and math.isfinite(fy1)):
        return 0
    nf = abs(fx1 - fx0) + abs(fy1 - fy0)
    if nf > out_ix.shape[0] or nf > out_iy.shape[0]:
        raise IndexError("walk_ray: the walk is longer than its buffers")
    if nf == 0.0:
        return 0
    if max(abs(fx0), abs(fy0), abs(fx1), abs(fy1)) >= _MAX_CELL_COORD:
        raise IndexError("walk_ray: cell coordinates beyond the int64 range")
    return _walk(gx0, gy0, gx1, gy1, out_ix, out_iy)


@numba.njit(cache=True)
def _walk(gx0, gy0, gx1, gy1, out_ix, out_iy):
    """:func:`walk_ray` unchecked: finite coordinates within the int64 range, buffers long enough."""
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


@numba.njit(cache=True)
def _clip_unscaled(x0, y0, x1, y1, x_min, y_min, x_max, y_max):
    dx = x1 - x0
    dy = y1 - y0
    t0 = 0.0
    t1 = 1.0
    side0 = -1  # the side the segment enters (t0) / leaves (t1) the rectangle through, -1: none
    side1 = -1
    for side in range(4):
        if side == 0:
            p, q = -dx, x0 - x_min
        elif side == 1:
            p, q = dx, x_max - x0
        elif side == 2:
            p, q = -dy, y0 - y_min
        else:
            p, q = dy, y_max - y0
        if p == 0.0:
            if q < 0.0:
                return False, x0, y0, x1, y1  # parallel to this side and outside it
        else:
            r = q / p
            if p < 0.0:
                if r > t1:
                    return False, x0, y0, x1, y1
                if r > t0:
                    t0 = r
                    side0 = side
            else:
                if r < t0:
                    return False, x0, y0, x1, y1
                if r < t1:
                    t1 = r
                    side1 = side
    # an end point the clip did not move is kept exactly; a moved one lies on the side it was
    # clipped at exactly, and its other coordinate is put back into the rectangle should
    # rounding have left it a hair outside
    cx0, cy0, cx1, cy1 = x0, y0, x1, y1
    if side0 >= 0:
        cx0, cy0 = _on_side(side0, x0 + t0 * dx, y0 + t0 * dy, x_min, y_min, x_max, y_max)
    if side1 >= 0:
        cx1, cy1 = _on_side(side1, x0 + t1 * dx, y0 + t1 * dy, x_min, y_min, x_max, y_max)
    return True, cx0, cy0, cx1, cy1


@numba.njit(cache=True, inline="always")
def _on_side(side, x, y, x_min, y_min, x_max, y_max):
    if side == 0:
        x = x_min
    elif side == 1:
        x = x_max
    elif side == 2:
        y = y_min
    else:
        y = y_max
    return min(max(x, x_min), x_max), min(max(y, y_min), y_max)


@numba.njit(cache=True)
def clip_segment(x0, y0, x1, y1, x_min, y_min, x_max, y_max):
    """Liang-Barsky: the part of the segment (x0, y0) -> (x1, y1) inside the rectangle.

    Returns ``(inside, cx0, cy0, cx1, cy1)``: ``inside`` is False when the
    segment misses the (closed) rectangle or a coordinate is not finite.
    An end point inside the rectangle is returned unchanged, so a segment
    lying in it is returned as it is; the clipped end points lie in it.
    """
    if (x_min <= x0 <= x_max and y_min <= y0 <= y_max and x_min <= x1 <= x_max and y_min <= y1 <= y_max):
        return True, x0, y0, x1, y1  # inside: the common case, as it is
    if not (math.isfinite(x0) and math.isfinite(y0) and math.isfinite(x1) and math.isfinite(y1)):
        return False, x0, y0, x1, y1
    if math.isfinite(x1 - x0) and math.isfinite(y1 - y0):
        return _clip_unscaled(x0, y0, x1, y1, x_min, y_min, x_max, y_max)
    # the segment's extent overflows: clip it at half scale (exact for powers of two)
    ok, cx0, cy0, cx1, cy1 = _clip_unscaled(
        0.5 * x0, 0.5 * y0, 0.5 * x1, 0.5 * y1, 0.5 * x_min, 0.5 * y_min, 0.5 * x_max, 0.5 * y_max
    )
    if not ok:
        return False, x0, y0, x1, y1
    return True, 2.0 * cx0, 2.0 * cy0, 2.0 * cx1, 2.0 * cy1


@numba.njit(cache=True)
def ray_buffer_size(width, height):
    """Cells a :func:`walk_ray_clipped` walk on a width x height grid can write, at most."""
    return width + height + 4 * int(CLIP_MARGIN) + 1


@numba.njit(cache=True)
def walk_ray_clipped(gx0, gy0, gx1, gy1, width, height, out_ix, out_iy):
    """:func:`walk_ray` of the segment clipped to a width x height grid widened by :data:`CLIP_MARGIN`.

    The cells written that lie on the grid are the ones the whole segment
    crosses (its end cell excluded when the end lies in the widened grid);
    the others lie in the margin. A segment missing the widened grid, or
    with a non-finite coordinate, walks nothing. The buffers need
    :func:`ray_buffer_size` cells.
    """
    cap = ray_buffer_size(width, height)
    if out_ix.shape[0] < cap or out_iy.shape[0] < cap:
        raise IndexError("walk_ray_clipped: buffers shorter than ray_buffer_size(width, height)")
    ok, cx0, cy0, cx1, cy1 = clip_segment(
        gx0, gy0, gx1, gy1, -CLIP_MARGIN, -CLIP_MARGIN, width + CLIP_MARGIN, height + CLIP_MARGIN
    )
    if not ok:
        return 0
    # the clipped end points lie in the widened grid: at most ray_buffer_size cells apart
    return _walk(cx0, cy0, cx1, cy1, out_ix, out_iy)


def grid_ray_cells(info: MapMetaData, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The grid cells (N, 2) ``(ix, iy)`` the segment from (x0, y0) to (x1, y1) [m] crosses.

    In order from the start cell; the end point's cell is excluded (the cells
    a beam ending there clears). Cells off the grid are left out; the segment
    is clipped to the grid first, so a segment from far away costs no more
    than one across the grid. A non-finite coordinate is a ValueError.
    """
    res = info.resolution
    gx0, gy0 = (x0 - info.origin.x) / res, (y0 - info.origin.y) / res
    gx1, gy1 = (x1 - info.origin.x) / res, (y1 - info.origin.y) / res
    if not all(math.isfinite(v) for v in (gx0, gy0, gx1, gy1)):
        raise ValueError(f"segment ({x0!r}, {y0!r}) -> ({x1!r}, {y1!r}) must be finite, in grid cells too")
    cap = ray_buffer_size(info.width, info.height)
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    n = walk_ray_clipped(gx0, gy0, gx1, gy1, info.width, info.height, bx, by)
    cells = np.column_stack((bx[:n], by[:n]))
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < info.width) & (cells[:, 1] >= 0) & (cells[:, 1] < info.height)
    return cells[ok]
