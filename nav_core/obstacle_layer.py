"""The costmap's obstacle layer fed by LiDAR scans: marking with evidence, ray-traced clearing and
footprint clearing (Nav2's ObstacleLayer, with a confirmation step as STVL's users configure).

For each scan:

1. **Returns**: the end points of beams that returned within
   ``obstacle_min_range`` .. ``obstacle_max_range`` are obstacle returns,
   except those on (within ``static_tolerance`` of) an obstacle of the static
   map (a wall seen by the LiDAR is already in the map) and those inside the
   robot's own footprint.
2. **Clearing**: every beam is traced from the sensor through the grid; the
   cells it crosses (its end cell excluded, since that is where it hit
   something) are free space: an obstacle marked there is removed and the
   evidence gathered there is forgotten, unless a return of this same scan
   falls in the cell (marking wins over a ray of the same scan that grazes
   it). Only ``raytrace_min_range`` .. ``raytrace_max_range`` of each beam
   clears; with ``inf_is_valid`` a no-return beam clears out to
   ``raytrace_max_range``.
3. **Marking, with evidence**: a return's cell becomes lethal when it is
   confirmed, either

   * by **repetition**: at least ``confirm_hits`` of the last
     ``confirm_window`` scans had a return in the cell or within
     ``confirm_reach`` cells of it (and no ray cleared them since), or
   * by its **cluster**: at least ``cluster_points`` returns of this scan
     (itself included; those just beyond the marking range count, as the
     rest of a body the range cuts) lie within its cluster radius
     (``cluster_radius``, growing to ``cluster_beams`` beam spacings far away),
     or
   * by its **range**: it lies within ``entry_band`` of ``obstacle_max_range``,
     where a body coming into the marking range is first seen, by a beam or
     two, and where a stray return is too far away to box the robot in.

   A spurious return is a single beam, alone where it lands, and the next
   scans' rays pass through its cell: to be confirmed it needs another one
   next to it within the window, before a ray clears it, which is rare. A
   body (the opponent robot, a box) gives a run of adjacent returns in every
   scan: it is lethal after the first scan that sees it, as without evidence,
   when cluster_points of its returns are seen or it comes into the marking
   range; seen by fewer nearer (an edge coming out from behind something), it
   waits for the next scan. ``confirm_hits = 1``
   marks every return at once (the layer without evidence). A confirmed
   cell stays lethal until a ray clears it, as in Nav2.
4. **Footprint clearing** (Nav2's ``footprint_clearing_enabled``): the cells
   under the robot's own footprint (their centres inside it) are cleared,
   evidence and all: nothing but the robot can be where it stands.

The result: the planner avoids the opponent robot from the scan that first
sees its body, forgets it once beams pass through the place it left, and is
not boxed in by single stray returns next to the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from scipy import ndimage

from .config import ConfigError, require_non_negative, require_positive, require_range
from .costmap import LETHAL_OBSTACLE, Costmap
from .grid import _polygon_window
from .geometry import Pose2D
from .kernels import inside_polygon_k
from .laser import LaserScan
from .traversal import CLIP_MARGIN, clip_segment, ray_buffer_size, walk_ray, walk_ray_clipped

__all__ = ["ObstacleLayerConfig", "ObstacleLayer", "ObstacleLayerUpdate", "MAX_CONFIRM_WINDOW"]


MAX_CONFIRM_WINDOW = 32
"""Longest confirmation window [scans]: a cell's evidence is one bit per scan in a uint32."""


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
    confirm_hits: scans with a return in a cell (or near it, see
        confirm_reach) among the last confirm_window that make the cell
        lethal [scans], 1 to 32; 1 marks every return at once.
    confirm_window: the scans, counted back from the current one, in which
        confirm_hits must fall [scans], confirm_hits to 32; scans lost before
        they reach the layer do not count.
    confirm_reach: a return within this many cells (Chebyshev) of the cell
        counts as a hit of it [cells], 0 to 3: range noise and a slowly moving
        body move the end points of the same beams by a cell or so from scan
        to scan.
    cluster_points: a return with at least this many returns of the same scan
        (itself included) within its cluster radius is confirmed at once
        [returns], 0 to 4096; 0 turns the rule off, 1 confirms every return.
        Returns beyond obstacle_max_range (by a cluster radius at most) count
        as neighbours, though they are not marked: a body entering the range
        is confirmed by the part of it still beyond.
    cluster_radius: see cluster_points [m], in (0, 0.5]: at least the gap
        between adjacent beams' end points on a body near the robot, plus the
        range noise.
    cluster_beams: the radius grows with the range to this many beam
        spacings (range x angle_increment) [spacings], in [0, 16]: farther
        away, a body's returns lie farther apart (1 degree at 2.5 m: 4.4 cm)
        and a lost beam doubles the gap.
    entry_band: returns farther from the sensor than obstacle_max_range minus
        this are confirmed at once [m], in [0, obstacle_max_range]; 0 turns
        the rule off. A body entering the marking range is first seen there,
        often by one or two beams (the opponent on the table, at 2.2-2.5 m).
    footprint_clearing_enabled: clear the cells under the robot's footprint at
        every update, and drop the returns inside it.
    footprint_clearing_radius: None clears the costmap's footprint polygon
        placed at the robot's pose (Nav2's behaviour); a number clears a disc
        of that radius about the robot's centre instead [m], in [0, 1].
    """

    obstacle_max_range: float = 2.5
    obstacle_min_range: float = 0.0
    raytrace_max_range: float = 3.0
    raytrace_min_range: float = 0.0
    inf_is_valid: bool = False
    marking: bool = True
    clearing: bool = True
    static_tolerance: float = 0.03
    confirm_hits: int = 2
    confirm_window: int = 3
    confirm_reach: int = 1
    cluster_points: int = 3
    cluster_radius: float = 0.06
    cluster_beams: float = 3.0
    entry_band: float = 0.3
    footprint_clearing_enabled: bool = True
    footprint_clearing_radius: float | None = None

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
        require_range("confirm_hits", self.confirm_hits, 1, MAX_CONFIRM_WINDOW, "scans")
        require_range("confirm_window", self.confirm_window, 1, MAX_CONFIRM_WINDOW, "scans")
        if self.confirm_window < self.confirm_hits:
            raise ConfigError("confirm_window",
                              f"must be >= confirm_hits ({self.confirm_window} < {self.confirm_hits})")
        require_range("confirm_reach", self.confirm_reach, 0, 3, "cells")
        require_range("cluster_points", self.cluster_points, 0, 4096, "returns")
        require_positive("cluster_radius", self.cluster_radius, 0.5, "m")
        require_non_negative("cluster_beams", self.cluster_beams, 16.0, "beam spacings")
        require_non_negative("entry_band", self.entry_band, self.obstacle_max_range, "m")
        if self.footprint_clearing_radius is not None:
            require_range("footprint_clearing_radius", self.footprint_clearing_radius, 0.0, 1.0, "m")


class ObstacleLayerUpdate(NamedTuple):
    """What one scan did: returns marked (their cells lethal), obstacle cells cleared (by rays and
    by the footprint), beams traced, and returns that only added evidence (not confirmed yet)."""

    marked: int
    cleared: int
    traced: int
    pending: int = 0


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


# a beam's walk stays within a cell of its segment: beams farther than this [cells] from a
# candidate cell's centre cannot cross it (half a diagonal, plus a cell of margin for rounding)
_WALK_REACH = 0.5 * math.sqrt(2.0) + 1.0


@numba.njit(cache=True)
def _clearing_reach(ranges, valid, range_max, inf_is_valid, min_range, max_range):
    """Which beams clear (boolean per beam) and how far each of those clears [m].

    A valid reading clears out to its range, with ``inf_is_valid`` a no-return
    (+inf, or at/above range_max) out to max_range; a beam clears when that
    reach is finite and beyond min_range, to max_range at most.
    """
    n = ranges.shape[0]
    use = np.zeros(n, dtype=np.bool_)
    reach = np.empty(n)
    m = 0
    for i in range(n):
        r = ranges[i]
        if inf_is_valid and (r == np.inf or r >= range_max):
            d = max_range
        elif valid[i]:
            d = r
        else:
            continue
        if math.isfinite(d) and d > min_range:
            use[i] = True
            reach[m] = d if d < max_range else max_range
            m += 1
    return use, reach[:m]


@numba.njit(cache=True)
def _by_value(values, idx):
    """``idx`` ordered by ``values[idx]`` (ties in any order), for indices whose values are nearly
    sorted up to one rotation (a scan's bearings, wrapped once at +-pi): rotated to start after the
    largest drop, then sorted by insertion; np.argsort when that would take long."""
    n = idx.shape[0]
    if n < 2:
        return idx.copy()
    start = 0
    drop = 0.0
    for k in range(1, n):
        d = values[idx[k - 1]] - values[idx[k]]
        if d > drop:
            drop = d
            start = k
    out = np.empty(n, dtype=np.int64)
    for k in range(n):
        out[k] = idx[(start + k) % n]
    budget = 8 * n
    for k in range(1, n):
        b = out[k]
        v = values[b]
        q = k
        while q > 0 and values[out[q - 1]] > v:
            out[q] = out[q - 1]
            q -= 1
            budget -= 1
        out[q] = b
        if budget < 0:
            return idx[np.argsort(values[idx])]
    return out


@numba.njit(cache=True)
def _crossed_cells(obstacles, r0, r1, c0, c1, evidence, candidate, sx, sy, cos_b, sin_b, start, reach, ox, oy, res):
    """Flat indices of the candidate cells (the obstacle cells, which lie in rows r0:r1 and columns
    c0:c1, and the ``evidence`` cells, flat) that the beams' clearing walks cross, each once.

    Beam b, of direction (cos_b[b], sin_b[b]) from the sensor (sx, sy) [m],
    runs from ``start`` to reach[b] [m] along it, and crosses the cells that :func:`_free_cells_mask` sets for
    it. Only the beams passing near a candidate are walked, so the cells found
    are the same; and only the beams whose bearing from the sensor lies
    within a candidate's angular reach are tested for passing near it.
    ``candidate`` is a flat boolean scratch, all False on entry and on return.
    """
    height, width = obstacles.shape
    # the obstacle cells row by row: counted first (a loop without branches), then listed from the
    # rows that have some, each row's scan stopping at its last one
    row_count = np.zeros(max(r1 - r0, 0), dtype=np.int64)
    m = evidence.shape[0]
    for i in range(r0, r1):
        k = 0
        for j in range(c0, c1):
            k += obstacles[i, j]
        row_count[i - r0] = k
        m += k
    cells = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(r0, r1):
        left = row_count[i - r0]
        j = c0
        while left > 0:
            if obstacles[i, j]:
                cells[m] = i * width + j
                candidate[i * width + j] = True
                m += 1
                left -= 1
            j += 1
    for k in range(evidence.shape[0]):
        c = evidence[k]
        if not candidate[c]:
            cells[m] = c
            candidate[c] = True
            m += 1
    out = np.empty(m, dtype=np.int64)
    nb = reach.shape[0]
    if m == 0 or nb == 0:
        for k in range(m):
            candidate[cells[k]] = False
        return out[:0]
    # each beam clipped as walk_ray_clipped clips it in _free_cells_mask, and its bearing
    seg = np.empty((nb, 4))
    inside = np.zeros(nb, dtype=np.bool_)
    bearing = np.empty(nb)
    for b in range(nb):
        ax = sx + start * cos_b[b]
        ay = sy + start * sin_b[b]
        bx = sx + reach[b] * cos_b[b]
        by = sy + reach[b] * sin_b[b]
        ok, gx0, gy0, gx1, gy1 = clip_segment(
            (ax - ox) / res, (ay - oy) / res, (bx - ox) / res, (by - oy) / res,
            -CLIP_MARGIN, -CLIP_MARGIN, width + CLIP_MARGIN, height + CLIP_MARGIN,
        )
        inside[b] = ok
        seg[b, 0] = gx0
        seg[b, 1] = gy0
        seg[b, 2] = gx1
        seg[b, 3] = gy1
        bearing[b] = math.atan2(by - ay, bx - ax) if ok else 0.0
    # the beams on the grid by bearing (the others cross nothing); a scan's beams come nearly sorted
    order = np.empty(nb, dtype=np.int64)
    n_on = 0
    for b in range(nb):
        if inside[b]:
            order[n_on] = b
            n_on += 1
    order = _by_value(bearing, order[:n_on])
    sorted_bearing = bearing[order]
    nb_sorted = n_on
    near = np.zeros(nb, dtype=np.bool_)
    gsx = (sx - ox) / res
    gsy = (sy - oy) / res
    reach2 = _WALK_REACH * _WALK_REACH
    for k in range(m):
        pxk = cells[k] % width + 0.5
        pyk = cells[k] // width + 0.5
        d = math.hypot(pxk - gsx, pyk - gsy)
        # a beam within reach of the cell's centre has its ray from the sensor within reach: its
        # bearing is within asin(reach / d) of the cell's (a margin for rounding)
        if not (d > _WALK_REACH + 1e-6) or not math.isfinite(d):
            lo_1, hi_1, lo_2, hi_2 = 0, nb_sorted, 0, 0
        else:
            phi = math.atan2(pyk - gsy, pxk - gsx)
            half = math.asin(_WALK_REACH / d) + 1e-6
            lo_1 = np.searchsorted(sorted_bearing, phi - half)
            hi_1 = np.searchsorted(sorted_bearing, phi + half, side="right")
            lo_2 = hi_2 = 0
            if phi - half < -math.pi:  # the interval wraps round -pi
                lo_2 = np.searchsorted(sorted_bearing, phi - half + 2.0 * math.pi)
                hi_2 = nb_sorted
            elif phi + half > math.pi:
                lo_2 = 0
                hi_2 = np.searchsorted(sorted_bearing, phi + half - 2.0 * math.pi, side="right")
        for part in range(2):
            lo, hi = (lo_1, hi_1) if part == 0 else (lo_2, hi_2)
            for q in range(lo, hi):
                b = order[q]
                if near[b]:
                    continue
                gx0 = seg[b, 0]
                gy0 = seg[b, 1]
                dx = seg[b, 2] - gx0
                dy = seg[b, 3] - gy0
                len2 = dx * dx + dy * dy
                u = 0.0
                if len2 > 0.0:
                    u = min(max(((pxk - gx0) * dx + (pyk - gy0) * dy) / len2, 0.0), 1.0)
                ex = pxk - gx0 - u * dx
                ey = pyk - gy0 - u * dy
                if ex * ex + ey * ey <= reach2:
                    near[b] = True
    cap = ray_buffer_size(width, height)
    buf_x = np.empty(cap, dtype=np.int64)
    buf_y = np.empty(cap, dtype=np.int64)
    found = 0
    for b in range(nb):
        if not near[b]:
            continue
        n = walk_ray(seg[b, 0], seg[b, 1], seg[b, 2], seg[b, 3], buf_x, buf_y)
        for k in range(n):
            cx = buf_x[k]
            cy = buf_y[k]
            if 0 <= cx < width and 0 <= cy < height and candidate[cy * width + cx]:
                candidate[cy * width + cx] = False
                out[found] = cy * width + cx
                found += 1
    for k in range(m):
        candidate[cells[k]] = False
    return out[:found]


@numba.njit(cache=True)
def _obstacle_returns(ranges, angles, valid, sx, sy, mark_lo, mark_hi, beyond, ox, oy, res, width, height,
                      static_distance, static_gap, footprint, footprint_reach, disc, rx, ry, rtheta):
    """The obstacle returns of a scan: (x, y [m], range [m], cell (flat)) of each, those in the
    marking range mark_lo..mark_hi first, then those up to ``beyond`` [m] outside it, and how many
    are in it.

    A return counts when its cell lies on the grid, more than ``static_gap`` [m] (between cell
    edges) from the static map (``static_distance``: per cell (flat) to the nearest static cell,
    between centres [m]) and, unless ``footprint`` is empty, outside the robot at (rx, ry,
    rtheta): inside the polygon ``footprint`` (robot frame, the even-odd rule of
    :func:`nav_core.geometry.points_in_polygon`) or, when ``disc`` > 0, the disc of that radius.
    """
    n = ranges.shape[0]
    px = np.empty(n)
    py = np.empty(n)
    dist = np.empty(n)
    cell = np.empty(n, dtype=np.int64)
    inside = np.zeros(n, dtype=np.bool_)
    c = math.cos(rtheta)
    s = math.sin(rtheta)
    nv = footprint.shape[0]
    m = 0
    for b in range(n):
        r = ranges[b]
        if not valid[b] or r < mark_lo - beyond or r > mark_hi + beyond:
            continue
        x = sx + r * math.cos(angles[b])
        y = sy + r * math.sin(angles[b])
        fx = math.floor((x - ox) / res)
        fy = math.floor((y - oy) / res)
        if not (fx >= 0 and fx < width and fy >= 0 and fy < height):
            continue
        k = int(fy) * width + int(fx)
        if not static_distance[k] - res > static_gap:
            continue
        dx = x - rx
        dy = y - ry
        if disc > 0.0:
            if dx * dx + dy * dy < disc * disc:
                continue
        elif nv > 0 and dx * dx + dy * dy <= footprint_reach * footprint_reach:
            qx = c * dx + s * dy
            qy = -s * dx + c * dy
            if inside_polygon_k(footprint, qx, qy):
                continue
        px[m] = x
        py[m] = y
        dist[m] = r
        cell[m] = k
        inside[m] = mark_lo <= r <= mark_hi
        m += 1
    order = np.empty(m, dtype=np.int64)
    n_in = 0
    for k in range(m):
        if inside[k]:
            order[n_in] = k
            n_in += 1
    j = n_in
    for k in range(m):
        if not inside[k]:
            order[j] = k
            j += 1
    return px[order], py[order], dist[order], cell[order], n_in


@numba.njit(cache=True)
def _weigh_evidence(hit, px, py, radius, crossed, history, last_hit, scan, window, hits, reach, min_points,
                    width, height, scratch):
    """One scan's evidence: the crossed cells that no return of the scan fell in are forgotten
    (their history reset), the cells of the returns get this scan's hit, and each return is
    confirmed or not. Returns (the forgotten cells, per return whether it is confirmed).

    hit: per return its cell (flat); px, py: the returns [m], followed by the returns beyond the
    marking range that count as their cluster's neighbours; radius: per return its cluster
    radius [m]; crossed: the cells the clearing walks crossed (flat, each once); history,
    last_hit: the cells' evidence (flat): bit k of history is a hit k scans before last_hit;
    window, hits, reach, min_points: confirm_window, confirm_hits, confirm_reach and
    cluster_points. ``scratch`` is a flat uint8 grid, all 0 on entry and on return.
    """
    n = hit.shape[0]
    for k in range(n):
        scratch[hit[k]] = 1
    forget = np.empty(crossed.shape[0], dtype=np.int64)
    nf = 0
    for k in range(crossed.shape[0]):
        c = crossed[k]
        if scratch[c] == 0:
            history[c] = 0
            forget[nf] = c
            nf += 1
    for k in range(n):
        c = hit[k]
        if scratch[c] == 1:  # once per cell and scan, however many returns fall in it
            scratch[c] = 2
            age = scan - last_hit[c]
            h = (np.int64(history[c]) << age) & 0xFFFFFFFF if age < 32 else np.int64(0)
            history[c] = np.uint32(h | 1)
            last_hit[c] = scan
    bits = (np.int64(1) << window) - 1
    confirmed = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        cy = hit[k] // width
        cx = hit[k] - cy * width
        seen = np.int64(0)
        for i in range(max(0, cy - reach), min(height, cy + reach + 1)):
            for j in range(max(0, cx - reach), min(width, cx + reach + 1)):
                age = scan - last_hit[i * width + j]
                if age < window:
                    seen |= (np.int64(history[i * width + j]) << age) & bits
        count = 0
        while seen:
            count += seen & 1
            seen >>= 1
        confirmed[k] = count >= hits
    if min_points > 0:
        for i in range(n):
            if confirmed[i]:
                continue
            r2 = radius[i] * radius[i]
            count = 1
            for j in range(px.shape[0]):
                if j != i:
                    dx = px[j] - px[i]
                    dy = py[j] - py[i]
                    if dx * dx + dy * dy <= r2:
                        count += 1
            confirmed[i] = count >= min_points
    for k in range(n):
        scratch[hit[k]] = 0
    return forget[:nf], confirmed


@numba.njit(cache=True)
def _live_evidence(evidence, hit, listed, history, last_hit, scan, window):
    """The cells (flat) whose evidence can still confirm them: those of ``evidence`` and ``hit``
    with a hit within the last ``window`` scans and a history not reset, each once; ``listed``
    (flat boolean) is True exactly at them on return, as at ``evidence`` on entry."""
    out = np.empty(evidence.shape[0] + hit.shape[0], dtype=np.int64)
    n = 0
    for k in range(evidence.shape[0]):
        listed[evidence[k]] = False
    for src in (evidence, hit):
        for k in range(src.shape[0]):
            c = src[k]
            if not listed[c] and history[c] != 0 and scan - last_hit[c] < window:
                listed[c] = True
                out[n] = c
                n += 1
    return out[:n]


@numba.njit(cache=True)
def _footprint_cells(footprint, x, y, c, s, ox, oy, res, width, height):
    """The cells (flat, row-major order) whose centres lie inside the robot-frame polygon ``footprint``
    placed at (x, y) with heading cosine and sine (c, s): those :meth:`MapMetaData.mark_polygon` sets
    for the polygon's map-frame vertices."""
    nv = footprint.shape[0]
    poly = np.empty((nv, 2))
    for k in range(nv):
        poly[k, 0] = x + c * footprint[k, 0] - s * footprint[k, 1]
        poly[k, 1] = y + s * footprint[k, 0] + c * footprint[k, 1]
    ix0, iy0, ix1, iy1, inside = _polygon_window(poly, ox, oy, res, width, height)
    n = 0
    for r in range(inside.shape[0]):
        for q in range(inside.shape[1]):
            if inside[r, q]:
                n += 1
    cells = np.empty(n, dtype=np.int64)
    n = 0
    for r in range(inside.shape[0]):
        for q in range(inside.shape[1]):
            if inside[r, q]:
                cells[n] = (iy0 + r) * width + ix0 + q
                n += 1
    return cells


class ObstacleLayer:
    """Marks and clears a :class:`Costmap`'s obstacle layer from LiDAR scans.

    The static obstacles are read from ``costmap`` when the layer is created
    (lethal cells not in the obstacle layer), so create it before marking
    anything by hand. The robot's footprint is the costmap's
    (``costmap.config.footprint``). Cells marked or cleared by others (by
    hand, a recovery clearing the costmap) are the layer's as well: rays
    clear them, the footprint clears them.
    """

    def __init__(self, costmap: Costmap, config: ObstacleLayerConfig | None = None) -> None:
        self.costmap = costmap
        self.config = config or ObstacleLayerConfig()
        self.info = costmap.info
        static = (costmap.costs == LETHAL_OBSTACLE) & ~costmap.obstacle_mask
        if static.any():
            self._static_distance = (ndimage.distance_transform_edt(~static) * self.info.resolution).reshape(-1)
        else:
            self._static_distance = np.full(static.size, np.inf)
        self._footprint = np.asarray(costmap.config.footprint, dtype=np.float64)
        self._footprint_reach = float(np.max(np.hypot(self._footprint[:, 0], self._footprint[:, 1])))
        size = static.size
        # evidence per cell (flat): bit k of _history is a return k scans before the scan _last_hit
        self._history = np.zeros(size, dtype=np.uint32)
        self._last_hit = np.full(size, -(1 << 40), dtype=np.int64)
        self._scan = 0  # scans received
        self._evidence = np.zeros(0, dtype=np.int64)  # the cells whose evidence is live (flat)
        self._listed = np.zeros(size, dtype=bool)  # True at _evidence
        # scratches of the kernels, all False / 0 between updates
        self._candidate = np.zeros(size, dtype=bool)
        self._scratch = np.zeros(size, dtype=np.uint8)
        self._footprint_mask = np.zeros(static.shape, dtype=bool)

    def evidence_hits(self) -> np.ndarray:
        """Per cell, the scans among the last ``confirm_window`` with a return in it (int (H, W))."""
        window = self.config.confirm_window
        out = np.zeros(self._history.size, dtype=np.int64)
        cells = self._evidence
        age = self._scan - self._last_hit[cells]
        bits = (self._history[cells].astype(np.int64) << age) & ((1 << window) - 1)
        out[cells] = [int(b).bit_count() for b in bits]
        return out.reshape(self._footprint_mask.shape)

    def update(self, robot_pose: Pose2D, scan: LaserScan) -> ObstacleLayerUpdate:
        """Clear, mark, then clear the footprint of, the costmap from ``scan`` taken with the robot at
        ``robot_pose`` (map frame).

        Beams are clipped to the costmap before they are traced: a sensor off the
        costmap, however far, clears and marks only what its beams reach on it, and a
        non-finite pose clears and marks nothing.
        """
        cfg = self.config
        info = self.info
        self._scan += 1
        sensor = robot_pose.compose(scan.sensor_pose)
        ranges = scan.ranges
        angles = scan.angles + sensor.theta
        valid = scan.valid_mask()
        px, py, dist, cells, n = self._returns(robot_pose, sensor, ranges, angles, valid, abs(scan.angle_increment))
        hit = cells[:n]
        crossed, traced = self._crossed(sensor, ranges, angles, valid, scan.range_max) if cfg.clearing else (hit[:0], 0)
        radius = np.maximum(cfg.cluster_radius, cfg.cluster_beams * abs(scan.angle_increment) * dist[:n])
        forget, confirmed = _weigh_evidence(
            hit, px, py, radius, crossed, self._history, self._last_hit, self._scan,
            cfg.confirm_window, cfg.confirm_hits, cfg.confirm_reach, cfg.cluster_points, info.width, info.height,
            self._scratch,
        )
        cleared = self._clear_obstacles(forget)
        confirmed |= dist[:n] > cfg.obstacle_max_range - cfg.entry_band
        marked = int(np.count_nonzero(confirmed))
        if marked:
            # the returns' own cells: on the grid, where mark_points would put their points
            self.costmap.mark_flat_cells(hit[confirmed])
        if cfg.footprint_clearing_enabled:
            cleared += self._clear_footprint(robot_pose)
        self._evidence = _live_evidence(self._evidence, hit, self._listed, self._history, self._last_hit,
                                        self._scan, cfg.confirm_window)
        return ObstacleLayerUpdate(marked, cleared, traced, n - marked)

    # --- the steps ---
    def _returns(self, robot_pose: Pose2D, sensor: Pose2D, ranges: np.ndarray, angles: np.ndarray,
                 valid: np.ndarray, increment: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """The obstacle returns: x, y [m] (map frame), range [m] and cell (flat) of each, and how many
        are in the marking range (those come first). On the grid, away from the static map and,
        with footprint clearing, outside the footprint; after those in the marking range, the ones
        a cluster radius beyond it at most, which may be their neighbours (the rest of a body the
        range cuts)."""
        cfg = self.config
        if not cfg.marking:
            empty = np.zeros(0)
            return empty, empty, empty, np.zeros(0, dtype=np.int64), 0
        beyond = 0.0
        if cfg.cluster_points:
            beyond = max(cfg.cluster_radius, cfg.cluster_beams * increment * cfg.obstacle_max_range)
        footprint, disc = self._footprint, 0.0
        if not cfg.footprint_clearing_enabled:
            footprint = self._footprint[:0]
        elif cfg.footprint_clearing_radius is not None:
            footprint, disc = self._footprint[:0], cfg.footprint_clearing_radius
        info = self.info
        return _obstacle_returns(
            ranges, angles, valid, sensor.x, sensor.y, cfg.obstacle_min_range, cfg.obstacle_max_range, beyond,
            info.origin.x, info.origin.y, info.resolution, info.width, info.height, self._static_distance,
            cfg.static_tolerance + 1e-9, footprint, self._footprint_reach, disc, robot_pose.x, robot_pose.y,
            robot_pose.theta,
        )

    def _crossed(self, sensor: Pose2D, ranges: np.ndarray, angles: np.ndarray, valid: np.ndarray,
                 range_max: float) -> tuple[np.ndarray, int]:
        """The obstacle and evidence cells (flat indices) this scan's clearing walks cross, and the
        number of beams traced."""
        cfg = self.config
        none = np.zeros(0, dtype=np.int64)
        use, reach = _clearing_reach(np.ascontiguousarray(ranges, dtype=np.float64), np.ascontiguousarray(valid),
                                     float(range_max), bool(cfg.inf_is_valid), float(cfg.raytrace_min_range),
                                     float(cfg.raytrace_max_range))
        traced = len(reach)
        if not traced:
            return none, 0
        r0, r1, c0, c1 = self.costmap.obstacle_bounds
        if (r1 <= r0 or c1 <= c0) and not len(self._evidence):
            return none, traced  # nothing to clear
        a = angles[use]
        o = self.info.origin
        crossed = _crossed_cells(
            self.costmap.obstacle_mask, r0, max(r0, r1), c0, max(c0, c1), self._evidence, self._candidate,
            float(sensor.x), float(sensor.y), np.cos(a), np.sin(a), float(cfg.raytrace_min_range), reach,
            o.x, o.y, self.info.resolution,
        )
        return crossed, traced

    def _clear_obstacles(self, cells: np.ndarray) -> int:
        """Clear the obstacle cells among ``cells`` (flat); how many there were."""
        lethal = cells[self.costmap.obstacle_mask.reshape(-1)[cells]]
        if len(lethal):
            self.costmap.clear_flat_cells(lethal)
        return len(lethal)

    def _clear_footprint(self, robot_pose: Pose2D) -> int:
        """Free the cells whose centres lie under the robot's footprint (or clearing disc) at
        ``robot_pose``, evidence and obstacles; returns how many obstacle cells were cleared."""
        if not (math.isfinite(robot_pose.x) and math.isfinite(robot_pose.y) and math.isfinite(robot_pose.theta)):
            return 0
        info = self.info
        radius = self.config.footprint_clearing_radius
        if radius is None:
            if len(self._footprint) < 3:
                raise ValueError(f"a polygon needs at least 3 vertices (got {len(self._footprint)})")
            cells = _footprint_cells(self._footprint, robot_pose.x, robot_pose.y, math.cos(robot_pose.theta),
                                     math.sin(robot_pose.theta), info.origin.x, info.origin.y, info.resolution,
                                     info.width, info.height)
            if not len(cells):
                return 0
            self._history[cells] = 0
            return self._clear_obstacles(cells)
        else:
            res = info.resolution
            k = int(math.ceil(radius / res)) + 1
            ix = int(math.floor((robot_pose.x - info.origin.x) / res))
            iy = int(math.floor((robot_pose.y - info.origin.y) / res))
            r0, r1 = max(0, iy - k), min(info.height, iy + k + 1)
            c0, c1 = max(0, ix - k), min(info.width, ix + k + 1)
            if r1 <= r0 or c1 <= c0:
                return 0
            xs = info.origin.x + (np.arange(c0, c1) + 0.5) * res - robot_pose.x
            ys = info.origin.y + (np.arange(r0, r1) + 0.5) * res - robot_pose.y
            rows, cols = np.nonzero(xs[None, :] ** 2 + ys[:, None] ** 2 < radius * radius)
        cells = (rows + r0) * info.width + cols + c0
        self._history[cells] = 0
        return self._clear_obstacles(cells)
