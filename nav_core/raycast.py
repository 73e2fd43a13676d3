"""Exact 2D ray casting against line segments (numba), for LiDAR models and simulators.

A scene is an (M, 4) float64 array of segments ``[x0, y0, x1, y1]`` in the
map frame [m]. Rays start at one origin; each returns the distance to the
first segment it crosses, or +inf when it crosses none within ``max_range``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["first_hit", "first_hit_segment", "raycast_segments", "rectangle_segments", "polygon_segments"]


@numba.njit(cache=True, inline="always")
def first_hit_segment(ox, oy, dx, dy, segments, max_range):
    """(distance, index): the distance along the ray from (ox, oy) with unit direction (dx, dy) to
    the first of the segments ((M, 4) ``[x0, y0, x1, y1]``) it crosses within ``max_range``, and
    that segment's row; (+inf, -1) when none (numba, callable from other kernels). A ray parallel
    to a segment never hits it."""
    best = max_range
    hit = -1
    for j in range(segments.shape[0]):
        ax = segments[j, 0]
        ay = segments[j, 1]
        ex = segments[j, 2] - ax
        ey = segments[j, 3] - ay
        denom = dx * ey - dy * ex
        if denom == 0.0:
            continue  # parallel: a grazing ray does not hit a wall's face
        wx = ax - ox
        wy = ay - oy
        t = (wx * ey - wy * ex) / denom  # distance along the ray
        u = (wx * dy - wy * dx) / denom  # position along the segment
        if t >= 0.0 and 0.0 <= u <= 1.0 and t <= best:
            best = t
            hit = j
    return (best, hit) if hit >= 0 else (np.inf, -1)


@numba.njit(cache=True, inline="always")
def first_hit(ox, oy, dx, dy, segments, max_range):
    """Distance along the ray from (ox, oy) with unit direction (dx, dy) to the first of the
    segments ((M, 4) ``[x0, y0, x1, y1]``) it crosses within ``max_range``, +inf when none
    (:func:`first_hit_segment` without the index)."""
    return first_hit_segment(ox, oy, dx, dy, segments, max_range)[0]


@numba.njit(cache=True)
def _raycast(ox, oy, angles, segments, max_range, out):
    for i in range(angles.shape[0]):
        out[i] = first_hit(ox, oy, math.cos(angles[i]), math.sin(angles[i]), segments, max_range)


def raycast_segments(
    origin_x: float,
    origin_y: float,
    angles: np.ndarray,
    segments: np.ndarray,
    max_range: float = np.inf,
) -> np.ndarray:
    """Distance [m] along each ray (map-frame ``angles`` [rad]) to the first segment hit.

    Rays that hit nothing within ``max_range`` [m] return +inf.
    """
    angles = np.ascontiguousarray(angles, dtype=np.float64).reshape(-1)
    segments = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 4)
    out = np.empty(angles.shape[0], dtype=np.float64)
    _raycast(float(origin_x), float(origin_y), angles, segments, float(max_range), out)
    return out


def polygon_segments(vertices: np.ndarray) -> np.ndarray:
    """The edges of a closed polygon ((N, 2) vertices [m]) as (N, 4) segments."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    out = np.empty((len(v), 4))
    out[:, :2] = v
    out[:-1, 2:] = v[1:]
    out[-1, 2:] = v[0]
    return out


def rectangle_segments(x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
    """The four edges of an axis-aligned rectangle [m] as (4, 4) segments."""
    return polygon_segments(np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]]))
