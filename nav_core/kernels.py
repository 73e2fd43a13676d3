"""Small numba helpers the kernels of several modules share."""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["cell_values", "inside_polygon_k", "py_hypot", "wrap_angle_k"]


@numba.njit(cache=True, inline="always")
def inside_polygon_k(poly, x, y):
    """Whether (x, y) lies inside the closed polygon ((M, 2) vertices), by the even-odd rule: the
    arithmetic of :func:`nav_core.geometry.points_in_polygon` for one point (a horizontal edge
    never crosses the horizontal ray)."""
    m = poly.shape[0]
    odd = False
    for k in range(m):
        ax = poly[k, 0]
        ay = poly[k, 1]
        bx = poly[(k + 1) % m, 0]
        by = poly[(k + 1) % m, 1]
        if ay == by:
            continue
        if (ay > y) != (by > y) and x < ax + (y - ay) * ((bx - ax) / (by - ay)):
            odd = not odd
    return odd


@numba.njit(cache=True, inline="always")
def _two_product(x, y):
    """x * y as hi + lo exactly (Dekker's product with Veltkamp's split: the pair an fma gives)."""
    hi = x * y
    c = 134217729.0 * x  # 2^27 + 1
    xh = c - (c - x)
    xl = x - xh
    c = 134217729.0 * y
    yh = c - (c - y)
    yl = y - yh
    return hi, ((xh * yh - hi) + xh * yl + xl * yh) + xl * yl


@numba.njit(cache=True)
def py_hypot(a, b):
    """Python's math.hypot(a, b), bit for bit for normal numbers (CPython's vector_norm: a lossless
    sum of the scaled squares, then one differential correction of the root; tested), where the C
    library's hypot, which numba calls, differs in the last bit for about 0.6 % of inputs.
    Subnormal results (below 2.2e-308 m: no motion to measure) may differ in the last digit."""
    a = abs(a)
    b = abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    top = max(a, b)
    if top == 0.0:
        return top
    _, e = math.frexp(top)
    factor = 1.0
    if e < -1023:  # subnormal: scaled to normal numbers first
        a /= 2.2250738585072014e-308
        b /= 2.2250738585072014e-308
        _, e = math.frexp(max(a, b))
        factor = 2.2250738585072014e-308
    scale = math.ldexp(1.0, -e)
    total = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a * scale, b * scale):
        hi, lo = _two_product(x, x)
        s = total + hi
        frac2 += (total - s) + hi
        total = s
        frac1 += lo
    h = math.sqrt(total - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = total + hi
    frac2 += (total - s) + hi
    total = s
    frac1 += lo
    h += (total - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return factor * (h / scale)


@numba.njit(cache=True)
def wrap_angle_k(angle):
    """nav_core.geometry.wrap_angle in numba, to the same bit (numba's float modulo is Python's)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def cell_values(pts, values, ox, oy, res, outside):
    """Per (N, 2) map point [m], ``values`` (H, W; origin (ox, oy) [m], cells ``res`` [m]) at the
    cell holding it, ``outside`` off the grid (or NaN); of ``values``' dtype."""
    h, w = values.shape
    out = np.empty(pts.shape[0], dtype=values.dtype)
    for k in range(pts.shape[0]):
        fx = math.floor((pts[k, 0] - ox) / res)
        fy = math.floor((pts[k, 1] - oy) / res)
        if fx >= 0 and fx < w and fy >= 0 and fy < h:
            out[k] = values[int(fy), int(fx)]
        else:
            out[k] = outside
    return out
