"""Building-scale 2D SLAM: a map that grows with the robot, per-scan cost bounded by the LiDAR's reach.

:class:`nav_core.slam.OccupancyGridSlam` keeps one grid of a fixed rectangle
and rebuilds its matching lookups over the whole of it at every scan: right
for the 3 x 2 m table, slow and awkward for a building (the rectangle must be
guessed beforehand, and the cost grows with its area). :class:`SubmapSlam`
is organised the way Cartographer and slam_toolbox are:

* **Submaps.** Scans are inserted into local submaps, each a log-odds grid
  in the frame of its first scan's pose graph node, stored in 32 x 32 cell
  tiles taken from a pool shared by all submaps where the beams reach: a
  submap grows by taking tiles (nothing is copied), and a finished one gives
  its tiles back, to be cleared a few a scan and handed out again, so that
  memory and cost follow what was seen. Two submaps are active at a time: every
  ``scans_per_submap`` scans a new one starts, every scan goes into both, and
  a submap is finished once it holds ``2 x scans_per_submap`` scans, so the
  older active one always holds at least ``scans_per_submap`` scans to match
  against.
* **Lookups kept up to date locally.** A scan changes the occupancy of a few
  hundred cells; the matching lookups (a blurred hit map for the coarse
  search, a likelihood field about each occupied cell's mean hit for the
  refinement, as in :mod:`nav_core.slam`) are updated about those cells only,
  so a scan costs the same in a corridor as in a hall, whatever the building's
  size.
* **No-return beams.** A beam with no return (at or beyond the LiDAR's range
  limit, or +inf) says that the space in front of the sensor is free, up to
  the range; it is traced free for ``no_return_range`` [m] and marks no hit.
  Returns beyond ``max_range`` are traced free up to ``max_range``.
* **Scan matching** of each scan against the older active submap: an
  exhaustive correlative search about the odometry's prediction, then a
  hill-climbing refinement on the likelihood field (bilinear lookups), an
  odometry prior subtracted from the score. The front end works in its own
  local frame, which optimisation never moves (Cartographer's local
  trajectory): submap contents stay where their scans were inserted, and
  consecutive nodes' local poses give the sequential edges.
* **Pose graph and loop closure.** Every accepted scan is a node of a
  :class:`~nav_core.pose_graph.PoseGraph`, tied to the previous one by the
  front end's relative pose. Every ``loop_every`` nodes, searches of the
  newest node's scan against finished submaps near it (their centre within
  ``loop_search_distance`` of the node's pose) are queued: a branch-and-bound search
  (Cartographer's fast correlative matcher: max-pooled lookup pyramids give
  an upper bound of the score of every pose in a block of the window, so
  most of the window is never scored) finds the best pose within
  ``loop_linear_window`` and ``loop_angular_window`` of the graph's
  prediction, exactly as an exhaustive search at one cell and
  :func:`loop_angular_step` would. Cells the submap never saw score
  ``loop_unknown_value`` (a scan reaching past a submap's edge must not be
  drawn towards its middle). A match scoring at least ``loop_min_score``,
  not at the window's edge (a best at the edge, where the drift may have
  carried the true pose past the window, is searched again about itself,
  ``loop_window_recentres`` times), and with no pose farther than
  ``loop_ambiguity_radius`` scoring ``loop_ambiguity_ratio`` of it (a
  corridor) is refined and becomes an edge from the submap's anchor node,
  under a Huber kernel. The edge's positional uncertainty comes from the
  match's response, as correlative matchers estimate it (Olson's, Karto's):
  the positions about the best that score nearly as well
  (``loop_response_delta``, within ``loop_response_radius``) give a
  covariance, added to ``loop_sigma_linear``'s, so that a match along a
  corridor, where every shift along it scores alike, constrains the pose
  across the corridor and hardly along it; several such matches that agree
  with each other and not with the sequential chain cannot outvote it,
  and are dropped by the rejection below. Submaps driven past within
  ``loop_min_travel`` are left out (the sequential edges tie them already).
* **Bounded work per scan.** No scan pays for a whole loop search or a whole
  optimisation: the back end gets ``back_end_work_per_scan`` work units a
  scan (a unit: one lookup per point of the loop scan, about 0.15 us; each
  step of a job also pays its own fixed cost in units: ``LOOP_STEP_UNITS``,
  ``STEP_UNITS_FIXED``), and
  carries its jobs on over as many scans as they take. The queued searches
  run oldest first; the branch and bound stops mid-search and resumes where
  it was (ending exactly as it would in one go), a submap's pyramid is built
  a level a step, and a refinement or a pyramid level that does not fit in
  what is left waits for the next scan (unless it is the scan's first step,
  whose overrun the next scans pay back). Online optimisation works
  on a submap graph: a node per submap's anchor, which the nodes of its
  submap ride on (their poses on it fixed by the front end), tied by the
  sequential chains between anchors (their information carried along the
  chain) and by the loop edges moved onto the anchors. Once loops have been
  added and ``optimize_every`` nodes have passed, it runs one
  Levenberg-Marquardt step a scan (:meth:`~nav_core.pose_graph.PoseGraph.step`,
  charged to the same budget: a fixed cost and the graph's edges): a few steps, then, while
  a loop edge disagrees with the graph (``loop_reject_distance``,
  ``loop_reject_angle``), steps to convergence and the worst such edge
  dropped. Finishing a submap is charged to its scan's budget as well.
  :meth:`SubmapSlam.finish` optimises the whole node graph once at the end.
  The front end carries on in the corrected frame.
* **The map** (:meth:`SubmapSlam.occupancy_grid`) is rendered from every
  node's scan at its optimised pose into a grid spanning what was seen.

Deterministic: no randomness; numba kernels (``cache=True``) for the hot loops.

Limits (``python -m benchmarks.bench_slam_log``): a narrow likelihood field
(the default ``fine_sigma``, half a cell) is bumpy between the hits of
1-degree beams, which are centimetres apart on a wall, so that the front end
alone wanders by a few centimetres even on noise-free scans; the replay's
building configuration widens it to two cells (smooth between the hits,
at the price of updates that reach farther) and sets an odometry prior
that holds the rest, as long as the odometry is good to a few percent;
loop closure is a chain of accept/reject decisions,
so that a tiny change can close a building's big loop, or miss it, on a
given log; and a loop edge comes some scans after its scan (more when many
searches queue up), searches beyond ``loop_queue_length`` waiting are
dropped. The online optimisation's step is a sparse factorisation of the
submap graph, whose cost grows with the graph (about 2 ms for the Intel
lab's 182 submaps).
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from .config import ConfigError, require_non_negative, require_positive, require_range
from .geometry import Pose2D, wrap_angle
from .grid import UNKNOWN, MapMetaData, OccupancyGrid
from .laser import LaserScan
from .pose_graph import PoseGraph, information_matrix
from .slam import _logit, check_occupancy_model
from .traversal import ray_buffer_size, walk_ray_clipped

__all__ = ["SubmapSlamConfig", "SubmapSlam", "SubmapScanResult", "loop_angular_step"]


MAX_SUBMAP_CELLS = 16_000_000
"""Most cells of one submap's box [-]: about 40 bytes a cell while active."""

MAX_MAP_CELLS = 200_000_000
"""Most cells of the rendered map (:meth:`SubmapSlam.occupancy_grid`) [-]: one byte a cell (a campus of
700 x 700 m at 5 cm), rendered in bands of rows."""

MAP_BAND_ROWS = 256
"""Rows of the rendered map computed at a time [-]."""

MAX_REJECTIONS = 20
"""Loop edges dropped at most by one optimisation [-] (one at a time, the graph optimised again after each)."""

SETTLE_ITERATIONS = 5
"""Iterations of an online optimisation before its loop edges are judged [-]."""

CONVERGE_ITERATIONS = 100
"""Iterations at most to convergence before the worst disagreeing loop edge is judged [-]."""

STEP_UNITS_PER_EDGE = 40
"""What an optimisation step is charged to the back end's budget per edge of the submap graph, in block
scores [-] (its assembly, factorisation and two cost evaluations)."""

STEP_UNITS_FIXED = 4000
"""What an optimisation step is charged besides its edges' share, in block scores [-]: its fixed cost
(the factorisation's set-up, the poses copied back), about 0.5-0.9 ms where a block score takes about
0.15 us."""

LOOP_STEP_UNITS = 400
"""What each step of a loop search that does work is charged besides its block scores [-]: its own
fixed cost (the call and its bookkeeping; a search's set-up, its points turned by every angle),
about 0.06-0.09 ms."""

FINISH_UNITS_PER_TILE = 25
"""What finishing a submap is charged to its scan's back-end budget per tile of its grid, in block
scores [-] (its loop lookups cropped and packed)."""

OPTIMIZE_TOLERANCE = 1e-6
"""An online optimisation has converged once a step moves no pose coordinate by more than this [m, rad]."""

PYRAMID_CACHE_BYTES = 64 * 2**20
"""Memory the kept branch-and-bound pyramids of finished submaps may take [bytes] (the least recently
searched go first)."""


@dataclass(frozen=True)
class SubmapSlamConfig:
    """Parameters of :class:`SubmapSlam`.

    resolution: cell edge of the submaps and of the rendered map [m/cell].
    hit_log_odds, miss_log_odds, min_log_odds, max_log_odds, occupied_threshold, hit_depth,
    free_space_margin, free_space_margin_per_m: the log-odds mapping, as in
        :class:`nav_core.slam.SlamConfig` (one update per cell per scan: a hit if at least as
        many beams ended in it as crossed it).
    max_range: returns beyond this are not hits; they clear space up to it [m].
    no_return_range: a beam without a return clears space this far [m] (0: not traced).
    scans_per_submap: a new submap starts every this many accepted scans; each takes twice as many.
    minimum_travel_distance, minimum_travel_heading: travel since the last accepted scan before
        the next one is processed [m, rad].
    min_scan_points: scans with fewer valid returns are not processed.
    coarse_linear_window, coarse_linear_step, coarse_angular_window, coarse_angular_step:
        the front end's exhaustive search about the odometry's prediction [m, rad].
    fine_linear_resolution, fine_angular_resolution: the refinement halves its steps down to these.
    coarse_sigma, fine_sigma: blur of the coarse lookup and of the likelihood field [m].
    fine_reach: the likelihood field reaches this many fine_sigma about each hit (0 beyond it) [-]: its
        updates cost about the square of it.
    prior_linear_sigma, prior_angular_sigma, odometry_prior_weight: the odometry prior, as in
        :class:`nav_core.slam.SlamConfig`.
    minimum_match_response: a front-end match scoring below this keeps the prediction [-].
    max_match_beams, max_refine_beams: beams of the coarse search and of the refinement.
    min_map_cells: fewer occupied cells in the submap matched against and the scan is not matched.
    loop_every: nodes between loop-closure searches (1: every node).
    back_end_work_per_scan: the back end's work per scan (loop searches and optimisation steps), in
        block scores (one lookup per point of the scan, ``loop_match_beams`` of them, about 0.15 us):
        searches are queued and carried on over as many scans as they take, so that no scan pays for a
        whole search; each step of a search is also charged its fixed cost (``LOOP_STEP_UNITS``), an
        optimisation step its fixed cost and the submap graph's edges [-].
    loop_queue_length: searches waiting at most; more are dropped [-].
    loop_search_distance: finished submaps whose centre lies within this of the node are searched [m].
    loop_submaps_per_search: at most this many of them (the nearest) per search.
    loop_linear_window, loop_angular_window: half-widths of the branch-and-bound search [m, rad].
    loop_min_score: a loop match's coarse score (mean blurred-hit value of its beams) must reach this.
    loop_match_beams: beams of the loop search.
    loop_min_travel: finished submaps whose newest node lies less than this far back along the
        front end's path [m] are left out of the loop search (they share the node's drift and are
        tied to it by the sequential edges already).
    loop_blur: the blur of the loop search's lookup [m].
    loop_unknown_value: what a point scores in the loop search where the submap saw nothing [-].
    loop_ambiguity_ratio, loop_ambiguity_radius: a loop match is dropped when a pose farther than the
        radius from it [m] scores at least this share of its score (1: no check).
    loop_response_delta, loop_response_radius: a loop edge's positional uncertainty is taken from its
        match's response: the positions within ``loop_response_radius`` [m] of the best whose coarse score
        (mean blurred-hit value of the beams, 0 to 1) lies within ``loop_response_delta`` of the best
        one's, weighted by their scores, give a covariance, added to ``loop_sigma_linear``'s (a match
        along a corridor is uncertain along it); 0: ``loop_sigma_linear`` alone.
    loop_window_recentres: a loop search whose best pose lies at its window's edge (the drift may have
        carried the true one past it) is searched again about that pose, up to this many times [-].
    sequential_sigma_linear, sequential_sigma_angular, loop_sigma_linear, loop_sigma_angular:
        the edges' uncertainties [m, rad]; loop edges are under a Huber kernel.
    optimize_every: nodes between graph optimisations (once new loop edges are in).
    optimize_iterations_per_scan: Levenberg-Marquardt iterations of the online optimisation per scan
        (on the submap graph: a node per submap).
    loop_reject_distance, loop_reject_angle: after an optimisation, loop edges still this far from
        agreeing with the graph [m, rad] are dropped and the graph optimised again without them.
    """

    resolution: float = 0.05
    hit_log_odds: float = 0.85
    miss_log_odds: float = -0.4
    min_log_odds: float = -2.0
    max_log_odds: float = 3.5
    occupied_threshold: int = 65
    hit_depth: float = 0.01
    free_space_margin: float = 0.01
    free_space_margin_per_m: float = 0.0075
    max_range: float = 25.0
    no_return_range: float = 5.0
    scans_per_submap: int = 5
    minimum_travel_distance: float = 0.05
    minimum_travel_heading: float = math.radians(3.0)
    min_scan_points: int = 20
    coarse_linear_window: float = 0.3
    coarse_linear_step: float = 0.05
    coarse_angular_window: float = math.radians(10.0)
    coarse_angular_step: float = math.radians(2.0)
    fine_linear_resolution: float = 0.0025
    fine_angular_resolution: float = math.radians(0.1)
    coarse_sigma: float = 0.05
    fine_sigma: float = 0.025
    fine_reach: float = 3.0
    prior_linear_sigma: float = 0.2
    prior_angular_sigma: float = math.radians(10.0)
    odometry_prior_weight: float = 0.05
    minimum_match_response: float = 0.1
    max_match_beams: int = 120
    max_refine_beams: int = 400
    min_map_cells: int = 20
    loop_every: int = 2
    back_end_work_per_scan: int = 20_000
    loop_queue_length: int = 32
    loop_search_distance: float = 10.0
    loop_submaps_per_search: int = 2
    loop_linear_window: float = 3.0
    loop_angular_window: float = math.radians(20.0)
    loop_min_score: float = 0.65
    loop_match_beams: int = 90
    loop_min_travel: float = 10.0
    loop_ambiguity_ratio: float = 0.9
    loop_unknown_value: float = 0.5
    loop_blur: float = 0.05
    loop_ambiguity_radius: float = 0.5
    loop_response_delta: float = 0.1
    loop_response_radius: float = 0.75
    loop_window_recentres: int = 1
    sequential_sigma_linear: float = 0.02
    sequential_sigma_angular: float = math.radians(0.5)
    loop_sigma_linear: float = 0.1
    loop_sigma_angular: float = math.radians(2.0)
    optimize_every: int = 50
    optimize_iterations_per_scan: int = 1
    loop_reject_distance: float = 0.3
    loop_reject_angle: float = math.radians(3.0)

    def __post_init__(self) -> None:
        require_range("resolution", self.resolution, 1e-3, 1.0, "m per cell")
        check_occupancy_model(self)
        require_non_negative("free_space_margin", self.free_space_margin)
        require_range("free_space_margin_per_m", self.free_space_margin_per_m, 0.0, 0.5)
        require_positive("max_range", self.max_range, 1000.0, "m")
        require_range("no_return_range", self.no_return_range, 0.0, self.max_range, "m")
        require_range("scans_per_submap", self.scans_per_submap, 1, 100_000)
        require_non_negative("minimum_travel_distance", self.minimum_travel_distance)
        require_non_negative("minimum_travel_heading", self.minimum_travel_heading)
        require_range("min_scan_points", self.min_scan_points, 3, 100_000)
        require_non_negative("coarse_linear_window", self.coarse_linear_window, 5.0, "m")
        require_positive("coarse_linear_step", self.coarse_linear_step)
        require_range("coarse_angular_window", self.coarse_angular_window, 0.0, math.pi)
        require_positive("coarse_angular_step", self.coarse_angular_step)
        n_lin = round(self.coarse_linear_window / self.coarse_linear_step)
        n_ang = round(self.coarse_angular_window / self.coarse_angular_step)
        if (2 * n_lin + 1) ** 2 * (2 * n_ang + 1) > 100_000:
            raise ConfigError("coarse_linear_window", "the coarse search holds more than 100000 poses: "
                                                      "narrow the windows or widen the steps")
        for key, coarse in (("fine_linear_resolution", self.coarse_linear_step),
                            ("fine_angular_resolution", self.coarse_angular_step)):
            value = getattr(self, key)
            require_positive(key, value)
            if not 1e-5 <= value <= coarse:
                raise ConfigError(key, f"must be in [1e-05, {coarse}] (got {value!r})")
        for key in ("coarse_sigma", "fine_sigma"):
            value = getattr(self, key)
            require_positive(key, value)
            if not 0.1 * self.resolution <= value <= 10 * self.resolution:
                raise ConfigError(key, f"must be within 0.1 and 10 cells of {self.resolution} m (got {value!r})")
        require_range("fine_reach", self.fine_reach, 1.0, 5.0)
        if math.ceil(self.fine_reach * self.fine_sigma / self.resolution) >= TILE - 1:
            raise ConfigError("fine_reach", f"the likelihood field must reach fewer than {TILE - 1} cells "
                                            f"(fine_reach x fine_sigma / resolution)")
        require_positive("prior_linear_sigma", self.prior_linear_sigma)
        require_positive("prior_angular_sigma", self.prior_angular_sigma)
        require_non_negative("odometry_prior_weight", self.odometry_prior_weight)
        require_range("minimum_match_response", self.minimum_match_response, 0.0, 1.0)
        require_range("max_match_beams", self.max_match_beams, 3, 100_000)
        require_range("max_refine_beams", self.max_refine_beams, 3, 100_000)
        require_range("min_map_cells", self.min_map_cells, 1, 10_000_000)
        require_range("loop_every", self.loop_every, 1, 100_000)
        require_range("back_end_work_per_scan", self.back_end_work_per_scan, 1, 10**9)
        require_range("loop_queue_length", self.loop_queue_length, 1, 10_000)
        require_non_negative("loop_search_distance", self.loop_search_distance)
        require_range("loop_submaps_per_search", self.loop_submaps_per_search, 0, 1000)
        require_range("loop_linear_window", self.loop_linear_window, 0.0, 50.0, "m")
        require_range("loop_angular_window", self.loop_angular_window, 0.0, math.pi)
        if self.loop_linear_window / self.resolution > 4096:
            raise ConfigError("loop_linear_window", "must span at most 4096 cells")
        require_range("loop_min_score", self.loop_min_score, 0.0, 1.0)
        require_range("loop_match_beams", self.loop_match_beams, 3, 100_000)
        require_non_negative("loop_min_travel", self.loop_min_travel)
        require_range("loop_ambiguity_ratio", self.loop_ambiguity_ratio, 0.0, 1.0)
        require_range("loop_unknown_value", self.loop_unknown_value, 0.0, 1.0)
        require_range("loop_blur", self.loop_blur, 0.1 * self.resolution, 10 * self.resolution, "m")
        if self.loop_unknown_value >= self.loop_min_score:
            raise ConfigError("loop_unknown_value", "must be below loop_min_score (a scan in unseen space "
                                                    "would close a loop)")
        require_non_negative("loop_ambiguity_radius", self.loop_ambiguity_radius, 50.0, "m")
        require_range("loop_response_delta", self.loop_response_delta, 0.0, 1.0)
        require_non_negative("loop_response_radius", self.loop_response_radius, 10.0, "m")
        require_range("loop_window_recentres", self.loop_window_recentres, 0, 10)
        for key in ("sequential_sigma_linear", "sequential_sigma_angular", "loop_sigma_linear", "loop_sigma_angular"):
            require_positive(key, getattr(self, key))
        require_range("optimize_every", self.optimize_every, 1, 100_000)
        require_range("optimize_iterations_per_scan", self.optimize_iterations_per_scan, 1, 1000)
        require_positive("loop_reject_distance", self.loop_reject_distance)
        require_positive("loop_reject_angle", self.loop_reject_angle)


def loop_angular_step(resolution: float, reach: float) -> float:
    """The angle step [rad] at which a point ``reach`` [m] from the sensor moves one cell (Cartographer's
    rule ``acos(1 - r^2 / 2 d^2)``), for the loop search; at least 0.05 degree."""
    reach = max(reach, resolution)
    return max(math.acos(max(-1.0, 1.0 - resolution**2 / (2.0 * reach**2))), math.radians(0.05))


@dataclass(frozen=True)
class SubmapScanResult:
    """Outcome of one scan: the pose estimate (map frame) [m, rad]; the match's response (NaN if not
    matched); whether it was matched; whether it became a node and was inserted; its valid returns;
    the loop-closure edges it added."""

    pose: Pose2D
    response: float
    matched: bool
    integrated: bool
    n_points: int
    loop_closures: int = 0


# --- numba kernels -------------------------------------------------------------

TILE_SHIFT = 5
TILE = 1 << TILE_SHIFT
"""Cells along a tile's edge [-]: grids are stored as 32 x 32 tiles, allocated where scans reach."""
TILE_CELLS = TILE * TILE
_TILE_MASK = TILE - 1


@numba.njit(cache=True, inline="always")
def _cell(table, x, y):
    """Where cell (x, y) [cells of the table's box] lies in the tile pool's arrays; -1 where no tile holds it."""
    if x < 0 or y < 0:
        return -1
    ty = y >> TILE_SHIFT
    tx = x >> TILE_SHIFT
    if ty >= table.shape[0] or tx >= table.shape[1]:
        return -1
    t = table[ty, tx]
    if t < 0:
        return -1
    return t * TILE_CELLS + ((y & _TILE_MASK) << TILE_SHIFT) + (x & _TILE_MASK)


@numba.njit(cache=True, inline="always")
def _value(table, field, default, x, y):
    j = _cell(table, x, y)
    if j < 0:
        return default
    return field[j]


@numba.njit(cache=True)
def _beam_cells(gx0, gy0, rx, ry, has_hit, depth, free_margin, free_margin_per_m, width, height, buf_x, buf_y):
    """One beam from (gx0, gy0) to (rx, ry) [cells] on a width x height box: the cells it clears (into the
    buffers; it clears up to ``free_margin`` plus ``free_margin_per_m`` of its length short of ``depth``
    behind its end when ``has_hit``, else all the way) and its hit cell, ``depth`` behind its end.
    Returns (cells cleared, hit x, hit y), the hit (-1, -1) for none or off the box."""
    length = math.hypot(rx - gx0, ry - gy0)
    if length <= 0.0:
        return 0, -1, -1
    if has_hit:
        reach = length + depth - free_margin - free_margin_per_m * length
    else:
        reach = length
    n = 0
    if reach > 0.0:
        f = reach / length
        n = walk_ray_clipped(gx0, gy0, gx0 + f * (rx - gx0), gy0 + f * (ry - gy0), width, height, buf_x, buf_y)
    if has_hit:
        f_hit = 1.0 + depth / length
        hx1 = gx0 + f_hit * (rx - gx0)
        hy1 = gy0 + f_hit * (ry - gy0)
        if 0.0 <= hx1 < width and 0.0 <= hy1 < height:
            return n, int(hx1), int(hy1)
    return n, -1, -1


@numba.njit(cache=True)
def _needed_tiles(table, gx0, gy0, ex, ey, has_hit, depth, free_margin, free_margin_per_m, margin,
                  buf_x, buf_y, out_tx, out_ty):
    """The tiles a scan's insertion writes that the table lacks: every tile within ``margin`` cells
    (Chebyshev, margin < TILE) of a cell a beam clears or hits. Marks each -2 in the table and lists it in
    (out_tx, out_ty); returns how many."""
    th, tw = table.shape
    width = tw * TILE
    height = th * TILE
    m = 0
    for b in range(ex.shape[0]):
        n, hx, hy = _beam_cells(gx0, gy0, ex[b], ey[b], has_hit[b], depth, free_margin, free_margin_per_m,
                                width, height, buf_x, buf_y)
        for k in range(n + 1):
            if k < n:
                cx = buf_x[k]
                cy = buf_y[k]
            else:
                if hx < 0:
                    continue
                cx = hx
                cy = hy
            if not (0 <= cx < width and 0 <= cy < height):
                continue
            lx = cx & _TILE_MASK
            ly = cy & _TILE_MASK
            if margin <= lx < TILE - margin and margin <= ly < TILE - margin \
                    and table[cy >> TILE_SHIFT, cx >> TILE_SHIFT] != -1:
                continue  # inside a tile that is there already
            # the square about the cell spans at most two tiles a side: its corners name them all
            for sx in range(2):
                x = min(max(cx - margin + 2 * margin * sx, 0), width - 1)
                for sy in range(2):
                    y = min(max(cy - margin + 2 * margin * sy, 0), height - 1)
                    tx = x >> TILE_SHIFT
                    ty = y >> TILE_SHIFT
                    if table[ty, tx] == -1:
                        table[ty, tx] = -2
                        out_tx[m] = tx
                        out_ty[m] = ty
                        m += 1
    return m


@numba.njit(cache=True)
def _insert_scan(table, lo, seen, hx, hy, hc, coarse, fine, mark, source, mark_id, hits, misses, touched, buf_x, buf_y,
                 gx0, gy0, ex, ey, has_hit, depth, free_margin, free_margin_per_m,
                 l_hit, l_miss, l_min, l_max, l_occ, kernel, fine_r, inv_two_var, lookups, off_x, off_y):
    """Trace one scan into a tiled grid [cells of the table's box]; keep the lookups current about the changes.

    Beams run from (gx0, gy0) to (ex[b], ey[b]) (see :func:`_beam_cells`); the tiles they reach must be
    in the table (:func:`_needed_tiles`). Per cell one update: a hit if at least as many beams ended in it
    as crossed it, and the cell is marked in ``seen``. With ``lookups``, the coarse lookup (an unclipped
    sum of ``kernel`` over occupied cells) gains or loses a kernel where a cell's occupancy changed, and
    the likelihood field (max of exp(-d^2 inv_two_var) over occupied cells within ``fine_r``, d from a
    cell's mean hit) is recomputed about every changed cell. Returns the change in the number of
    occupied cells.
    """
    th, tw = table.shape
    width = tw * TILE
    height = th * TILE
    n_touched = 0
    for b in range(ex.shape[0]):
        n, cxh, cyh = _beam_cells(gx0, gy0, ex[b], ey[b], has_hit[b], depth, free_margin, free_margin_per_m,
                                  width, height, buf_x, buf_y)
        for k in range(n):
            cx = buf_x[k]
            cy = buf_y[k]
            if 0 <= cx < width and 0 <= cy < height:
                idx = _cell(table, cx, cy)
                if idx < 0:
                    continue
                if hits[idx] == 0 and misses[idx] == 0:
                    touched[n_touched] = cy * width + cx
                    n_touched += 1
                misses[idx] += 1
        if cxh >= 0:
            idx = _cell(table, cxh, cyh)
            if idx >= 0:
                if hits[idx] == 0 and misses[idx] == 0:
                    touched[n_touched] = cyh * width + cxh
                    n_touched += 1
                hits[idx] += 1
                hx[idx] += ex[b] + off_x  # in lattice cells: unchanged when the table grows
                hy[idx] += ey[b] + off_y
                hc[idx] += 1.0
    kr = kernel.shape[0] // 2
    n_dirty = 0
    d_occ = 0
    for k in range(n_touched):
        c = touched[k]
        iy = c // width
        ix = c - iy * width
        idx = _cell(table, ix, iy)
        was = lo[idx] >= l_occ
        hit = hits[idx] > 0 and hits[idx] >= misses[idx]
        v = lo[idx] + (l_hit if hit else l_miss)
        lo[idx] = min(max(v, l_min), l_max)
        seen[idx] = 1
        now = lo[idx] >= l_occ
        moved = hits[idx] > 0
        hits[idx] = 0
        misses[idx] = 0
        if was != now:
            d_occ += 1 if now else -1
        if not lookups:
            continue
        if was != now:
            sign = 1.0 if now else -1.0
            for ky in range(-kr, kr + 1):
                for kx in range(-kr, kr + 1):
                    j = _cell(table, ix + kx, iy + ky)
                    if j >= 0:
                        coarse[j] += sign * kernel[ky + kr, kx + kr]
        if was != now or (now and moved):
            touched[n_dirty] = c  # reuse the buffer: n_dirty <= k
            n_dirty += 1
    if lookups:
        # every cell within fine_r of a dirty cell is recomputed: first set to 0 and marked...
        for k in range(n_dirty):
            c = touched[k]
            iy = c // width
            ix = c - iy * width
            for y in range(iy - fine_r, iy + fine_r + 1):
                for x in range(ix - fine_r, ix + fine_r + 1):
                    j = _cell(table, x, y)
                    if j < 0 or mark[j] == mark_id:
                        continue
                    mark[j] = mark_id
                    fine[j] = 0.0
        # ...then every occupied cell within 2 fine_r of a dirty cell (each once, ``source`` marking it)
        # raises the marked cells within fine_r of it to its value there: the same max as gathering over
        # each marked cell's neighbours, at a cost that follows the few occupied cells, not every cell
        r2 = 2 * fine_r
        for k in range(n_dirty):
            c = touched[k]
            iy = c // width
            ix = c - iy * width
            for yy in range(iy - r2, iy + r2 + 1):
                for xx in range(ix - r2, ix + r2 + 1):
                    q = _cell(table, xx, yy)
                    if q < 0 or source[q] == mark_id:
                        continue
                    source[q] = mark_id
                    if lo[q] < l_occ or hc[q] <= 0.0:
                        continue
                    mx = hx[q] / hc[q]
                    my = hy[q] / hc[q]
                    for y in range(yy - fine_r, yy + fine_r + 1):
                        for x in range(xx - fine_r, xx + fine_r + 1):
                            j = _cell(table, x, y)
                            if j < 0 or mark[j] != mark_id:
                                continue
                            dx = x + 0.5 + off_x - mx
                            dy = y + 0.5 + off_y - my
                            val = math.exp(-(dx * dx + dy * dy) * inv_two_var)
                            if val > fine[j]:
                                fine[j] = val
    return d_occ


@numba.njit(cache=True)
def _gather(table, field, default, i0, j0, out):
    """out[y, x] = the field at cell (i0 + x, j0 + y) of the table's box (``default`` where no tile)."""
    h, w = out.shape
    th, tw = table.shape
    out[:, :] = default
    for ty in range(th):
        for tx in range(tw):
            t = table[ty, tx]
            if t < 0:
                continue
            for ly in range(TILE):
                y = ty * TILE + ly - j0
                if y < 0 or y >= h:
                    continue
                base = t * TILE_CELLS + ly * TILE
                for lx in range(TILE):
                    x = tx * TILE + lx - i0
                    if 0 <= x < w:
                        out[y, x] = field[base + lx]


@numba.njit(cache=True)
def _seen_box(table, seen):
    """(j0, j1, i0, i1): the rows j0 .. j1 - 1 and columns i0 .. i1 - 1 holding the seen cells; zeros for none."""
    th, tw = table.shape
    j0, j1, i0, i1 = th * TILE, -1, tw * TILE, -1
    for ty in range(th):
        for tx in range(tw):
            t = table[ty, tx]
            if t < 0:
                continue
            for ly in range(TILE):
                base = t * TILE_CELLS + ly * TILE
                for lx in range(TILE):
                    if seen[base + lx]:
                        y = ty * TILE + ly
                        x = tx * TILE + lx
                        j0 = min(j0, y)
                        j1 = max(j1, y)
                        i0 = min(i0, x)
                        i1 = max(i1, x)
    if j1 < 0:
        return 0, 0, 0, 0
    return j0, j1 + 1, i0, i1 + 1


@numba.njit(cache=True)
def _to_u8(value, seen, unknown):
    """A lookup value in [0, 1] as uint8 (x 255, rounded); at least ``unknown`` where the cell was never seen."""
    v = round(min(max(value, 0.0), 1.0) * 255.0)
    if seen == 0 and v < unknown:
        v = unknown
    return np.uint8(v)


@numba.njit(cache=True)
def _crop_u8(table, field, seen, i0, j0, unknown, out):
    """out[y, x] = :func:`_to_u8` of the field at cell (i0 + x, j0 + y); ``unknown`` where no tile."""
    h, w = out.shape
    th, tw = table.shape
    out[:, :] = unknown
    for ty in range(th):
        for tx in range(tw):
            t = table[ty, tx]
            if t < 0:
                continue
            for ly in range(TILE):
                y = ty * TILE + ly - j0
                if y < 0 or y >= h:
                    continue
                base = t * TILE_CELLS + ly * TILE
                for lx in range(TILE):
                    x = tx * TILE + lx - i0
                    if 0 <= x < w:
                        out[y, x] = _to_u8(field[base + lx], seen[base + lx], unknown)


@numba.njit(cache=True)
def _tiles_u8(table, field, seen, unknown, out_table, out):
    """The table's tiles packed (in row order) into ``out`` as :func:`_to_u8` values, ``out_table`` naming
    each one's place in it (-1 where no tile)."""
    th, tw = table.shape
    m = 0
    for ty in range(th):
        for tx in range(tw):
            t = table[ty, tx]
            if t < 0:
                out_table[ty, tx] = -1
                continue
            out_table[ty, tx] = m
            for c in range(TILE_CELLS):
                out[m * TILE_CELLS + c] = _to_u8(field[t * TILE_CELLS + c], seen[t * TILE_CELLS + c], unknown)
            m += 1


@numba.njit(cache=True)
def _prior(dx, dy, dth, inv_var_lin, inv_var_ang, weight):
    return 0.5 * weight * ((dx * dx + dy * dy) * inv_var_lin + dth * dth * inv_var_ang)


@numba.njit(cache=True)
def _coarse_search(table, coarse, px, py, x0, y0, th0, n_lin, lin_step, n_ang, ang_step, inv_var_lin, inv_var_ang,
                   weight):
    """Exhaustive search about (x0, y0, th0) [cells, rad] on the clipped coarse lookup (tiled), nearest cells.
    px, py: the points in the robot frame [cells]. Returns (x, y, theta, response)."""
    n = px.shape[0]
    gx = np.empty(n)
    gy = np.empty(n)
    best = -np.inf
    bx, by, bth, bresp = x0, y0, th0, 0.0
    for a in range(-n_ang, n_ang + 1):
        th = th0 + a * ang_step
        c = math.cos(th)
        s = math.sin(th)
        for k in range(n):
            gx[k] = x0 + c * px[k] - s * py[k]
            gy[k] = y0 + s * px[k] + c * py[k]
        for i in range(-n_lin, n_lin + 1):
            ox = i * lin_step
            for j in range(-n_lin, n_lin + 1):
                oy = j * lin_step
                total = 0.0
                for k in range(n):
                    u = gx[k] + ox
                    v = gy[k] + oy
                    if u >= 0.0 and v >= 0.0:
                        q = _cell(table, int(u), int(v))
                        if q >= 0:
                            total += min(coarse[q], 1.0)
                resp = total / n
                score = resp - _prior(ox, oy, a * ang_step, inv_var_lin, inv_var_ang, weight)
                if score > best:
                    best = score
                    bx, by, bth, bresp = x0 + ox, y0 + oy, th, resp
    return bx, by, bth, bresp


@numba.njit(cache=True)
def _bilinear(table, field, default, px, py, x, y, th):
    """Mean bilinear value of a tiled ``field`` (``default`` where no tile) at the points (robot frame,
    cells) placed at (x, y, th) [cells]."""
    c = math.cos(th)
    s = math.sin(th)
    total = 0.0
    n = px.shape[0]
    for k in range(n):
        u = x + c * px[k] - s * py[k] - 0.5
        v = y + s * px[k] + c * py[k] - 0.5
        i0 = int(math.floor(u))
        j0 = int(math.floor(v))
        fu = u - i0
        fv = v - j0
        total += ((1.0 - fu) * (1.0 - fv) * _value(table, field, default, i0, j0)
                  + fu * (1.0 - fv) * _value(table, field, default, i0 + 1, j0)
                  + (1.0 - fu) * fv * _value(table, field, default, i0, j0 + 1)
                  + fu * fv * _value(table, field, default, i0 + 1, j0 + 1))
    return total / n


@numba.njit(cache=True)
def _refine(table, field, default, px, py, x, y, th, xp, yp, thp, lin_step, ang_step, lin_min, ang_min,
            inv_var_lin, inv_var_ang, weight, max_iter):
    """Hill-climb over the 26 neighbours of the pose, halving the steps down to the minimum [cells, rad];
    the prior is centred on (xp, yp, thp). Returns (x, y, theta, response)."""
    resp = _bilinear(table, field, default, px, py, x, y, th)
    best = resp - _prior(x - xp, y - yp, th - thp, inv_var_lin, inv_var_ang, weight)
    while True:
        lin_step = max(0.5 * lin_step, lin_min)
        ang_step = max(0.5 * ang_step, ang_min)
        for _ in range(max_iter):
            cx, cy, cth = x, y, th
            moved = False
            for a in range(-1, 2):
                t = cth + a * ang_step
                for i in range(-1, 2):
                    for j in range(-1, 2):
                        if a == 0 and i == 0 and j == 0:
                            continue
                        u = cx + i * lin_step
                        v = cy + j * lin_step
                        r = _bilinear(table, field, default, px, py, u, v, t)
                        sc = r - _prior(u - xp, v - yp, t - thp, inv_var_lin, inv_var_ang, weight)
                        if sc > best:
                            best = sc
                            resp = r
                            x, y, th = u, v, t
                            moved = True
            if not moved:
                break
        if lin_step <= lin_min and ang_step <= ang_min:
            break
    return x, y, th, resp


@numba.njit(cache=True)
def _level_score(level, size, gx, gy, a, ix, iy):
    """Sum over the points of angle ``a`` of pyramid ``level`` at offset (ix, iy) [cells]: an upper bound
    of every level-0 score of offsets ix .. ix + size - 1, iy .. iy + size - 1."""
    height, width = level.shape
    total = 0
    for k in range(gx.shape[1]):
        u = gx[a, k] + ix
        v = gy[a, k] + iy
        if u < 0:
            if u + size <= 0:
                continue
            u = 0
        if v < 0:
            if v + size <= 0:
                continue
            v = 0
        if u < width and v < height:
            total += level[v, u]
    return total


def _bnb_state(pyramid, gx, w):
    """A fresh state of :func:`_bnb_advance` for this pyramid, angles (rows of gx) and window (w cells):
    (scalars, stack, top-level blocks)."""
    n_levels = pyramid.shape[0]
    step = 1 << (n_levels - 1)
    per_axis = (2 * w) // step + 1
    n_top = gx.shape[0] * per_axis * per_axis
    return (np.zeros(BNB_STATE, dtype=np.int64), np.empty((5, n_top + 4 * n_levels + 8), dtype=np.int64),
            np.empty((4, n_top), dtype=np.int64))


BNB_STATE = 8
"""Scalars of a branch-and-bound search's state: phase (0 scoring the top level, 1 depth-first, 2 done),
top-level blocks scored, stack depth, best total, best angle, x, y, block scores so far."""


@numba.njit(cache=True)
def _bnb_advance(pyramid, gx, gy, w, min_total, ex_x, ex_y, ex_r, st, stack, top, budget, first=False):
    """Advance a branch-and-bound search (see :func:`_branch_and_bound`) by about ``budget`` block scores
    (one block score: one lookup per point; a call may run over by at most 4); the state (``st``, ``stack``,
    ``top``, from :func:`_bnb_state`) carries it to the next call, so that a search can be spread over
    scans and ends exactly as it would in one go. With ``first``, the search ends at the first pose that
    beats ``min_total`` (whether there is one, not which is best). Returns the block scores computed."""
    n_levels = pyramid.shape[0]
    lev_top = n_levels - 1
    step = 1 << lev_top
    n_ang = gx.shape[0]
    per_axis = (2 * w) // step + 1
    n_top = n_ang * per_axis * per_axis
    used = 0
    if st[0] == 0:
        if st[1] == 0:
            st[3] = min_total
            st[4] = -1
        m = st[1]
        while m < n_top and used < budget:
            a = m // (per_axis * per_axis)
            r = m - a * per_axis * per_axis
            i = r // per_axis
            j = r - i * per_axis
            ix = -w + i * step
            iy = -w + j * step
            top[0, m] = a
            top[1, m] = ix
            top[2, m] = iy
            top[3, m] = _level_score(pyramid[lev_top], step, gx, gy, a, ix, iy)
            m += 1
            used += 1
        st[1] = m
        if m < n_top:
            st[7] += used
            return used
        order = np.argsort(top[3, :n_top], kind="mergesort")  # ascending: the best ends on top of the stack
        sp = 0
        for q in range(n_top):
            k = order[q]
            if top[3, k] > min_total:
                stack[0, sp] = top[0, k]
                stack[1, sp] = top[1, k]
                stack[2, sp] = top[2, k]
                stack[3, sp] = lev_top
                stack[4, sp] = top[3, k]
                sp += 1
        st[2] = sp
        st[0] = 1
    if st[0] == 1:
        sp = st[2]
        best = st[3]
        ba, bx, by = st[4], st[5], st[6]
        ch_s = np.empty(4, dtype=np.int64)
        ch_x = np.empty(4, dtype=np.int64)
        ch_y = np.empty(4, dtype=np.int64)
        while sp > 0 and used < budget:
            sp -= 1
            if stack[4, sp] <= best:
                continue
            a, ix, iy, lev, sc = stack[0, sp], stack[1, sp], stack[2, sp], stack[3, sp], stack[4, sp]
            if lev == 0:
                if ex_r >= 0 and abs(ix - ex_x) <= ex_r and abs(iy - ex_y) <= ex_r:
                    continue
                best = sc
                ba, bx, by = a, ix, iy
                if first:
                    sp = 0
                    break
                continue
            half = 1 << (lev - 1)
            nc = 0
            for di in range(2):
                for dj in range(2):
                    x = ix + di * half
                    y = iy + dj * half
                    if x > w or y > w:
                        continue
                    s = _level_score(pyramid[lev - 1], half, gx, gy, a, x, y)
                    used += 1
                    if s > best:
                        ch_s[nc] = s
                        ch_x[nc] = x
                        ch_y[nc] = y
                        nc += 1
            # push the children in ascending order of score, so the best is explored first
            for p in range(nc):
                lo_i = p
                for q in range(p + 1, nc):
                    if ch_s[q] < ch_s[lo_i]:
                        lo_i = q
                ch_s[p], ch_s[lo_i] = ch_s[lo_i], ch_s[p]
                ch_x[p], ch_x[lo_i] = ch_x[lo_i], ch_x[p]
                ch_y[p], ch_y[lo_i] = ch_y[lo_i], ch_y[p]
                stack[0, sp] = a
                stack[1, sp] = ch_x[p]
                stack[2, sp] = ch_y[p]
                stack[3, sp] = lev - 1
                stack[4, sp] = ch_s[p]
                sp += 1
        st[2] = sp
        st[3] = best
        st[4], st[5], st[6] = ba, bx, by
        if sp == 0:
            st[0] = 2
    st[7] += used
    return used


def _bnb_result(st: np.ndarray) -> tuple[int, int, int, int]:
    """(a, ix, iy, total) of a finished search, total -1 when nothing beat its minimum."""
    return int(st[4]), int(st[5]), int(st[6]), (int(st[3]) if st[4] >= 0 else -1)


@numba.njit(cache=True)
def _response_covariance(level, gx, gy, a, bx, by, r, min_total):
    """The score-weighted covariance [cells^2] (xx, xy, yy) of the offsets within ``r`` cells (Chebyshev) of
    (bx, by) whose level-0 score at angle ``a`` is at least ``min_total``, about (bx, by); (2r + 1)^2 block
    scores."""
    sw = 0.0
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            s = _level_score(level, 1, gx, gy, a, bx + i, by + j)
            if s >= min_total:
                sw += s
                sxx += s * i * i
                sxy += s * i * j
                syy += s * j * j
    if sw <= 0.0:
        return 0.0, 0.0, 0.0
    return sxx / sw, sxy / sw, syy / sw


@numba.njit(cache=True)
def _range_quantile(points, q):
    """The ``q`` quantile of the points' distances from the origin, as ``np.quantile`` computes it (linear
    interpolation), bit for bit."""
    n = points.shape[0]
    d = np.empty(n)
    for k in range(n):
        d[k] = math.hypot(points[k, 0], points[k, 1])
    d.sort()
    v = (n - 1) * q
    i = int(math.floor(v))
    g = v - i
    lo = d[i]
    hi = d[min(i + 1, n - 1)]
    diff = hi - lo
    return hi - diff * (1.0 - g) if g >= 0.5 else lo + diff * g


@numba.njit(cache=True)
def _rotated_cells(px, py, c, s, x0, y0, res, gx, gy):
    """The cells [of a submap's box] of points (px, py) [m, the scan's frame] turned by each angle (its
    cosine ``c`` and sine ``s``) and put at (x0, y0) [cells]: gx[a, k], gy[a, k]."""
    for a in range(c.shape[0]):
        for k in range(px.shape[0]):
            gx[a, k] = math.floor(x0 + (c[a] * px[k] - s[a] * py[k]) / res)
            gy[a, k] = math.floor(y0 + (s[a] * px[k] + c[a] * py[k]) / res)


def _branch_and_bound(pyramid, gx, gy, w, min_total, ex_x, ex_y, ex_r):
    """Best (angle, ix, iy) over angles x offsets [-w, w]^2 [cells] of the level-0 score (sum of the
    points' uint8 lookups), depth-first from the coarsest level, best child first, pruning blocks whose
    bound is not above the best found; only totals above ``min_total`` count, and offsets within ``ex_r``
    cells (Chebyshev) of (ex_x, ex_y) are left out (ex_r < 0: none). Returns (a, ix, iy, total), total -1
    when nothing beats ``min_total``. In one go: :func:`_bnb_advance` spreads it over calls."""
    st, stack, top = _bnb_state(pyramid, gx, w)
    while st[0] != 2:
        _bnb_advance(pyramid, gx, gy, w, min_total, ex_x, ex_y, ex_r, st, stack, top, 1 << 40)
    return _bnb_result(st)


# --- grids and submaps -----------------------------------------------------------


def _kernel(sigma: float, resolution: float) -> np.ndarray:
    r = max(1, int(math.ceil(3.0 * sigma / resolution)))
    k = np.arange(-r, r + 1) * resolution
    g = np.exp(-0.5 * k**2 / sigma**2)
    return np.outer(g, g) / g.sum()  # a straight wall one cell thick peaks at 1 along its centre line


TABLE_PAD = 4
"""Tiles a grid's table grows by at least, where it grows [-] (the table is small: growing it copies no cells)."""

ZERO_TILES_PER_SCAN = 96
"""Tiles of finished submaps cleared for reuse after each scan, at most [-] (the rest wait for later scans)."""


class _TilePool:
    """The cells of a SLAM's grids, in 32 x 32 tiles: flat arrays of ``capacity`` tiles per field, tile t
    holding cells t * TILE_CELLS ... Tiles a finished grid gives back are cleared a few at a time
    (:meth:`clear`, at most ``ZERO_TILES_PER_SCAN`` a scan) and handed out again, so that after the first
    submaps a new one costs no allocation; ``hits``/``misses`` are scratch, zero between insertions, and
    ``mark`` and ``source`` are compared with ids that only grow, so none of them is cleared."""

    def __init__(self, lookups: bool, capacity: int) -> None:
        self.lookups = lookups
        self.capacity = 0
        self.mark_id = 0
        self._clear: list[int] = []  # given back and cleared
        self._dirty: list[int] = []  # given back, not cleared yet
        self._fresh = 0  # tiles from here on were never handed out (zero)
        self.n_grown = 0
        self._grow(max(1, capacity))

    def _fields(self) -> tuple[str, ...]:
        base = ("lo", "seen", "hx", "hy", "hc", "hits", "misses")
        return base + (("coarse", "fine", "mark", "source") if self.lookups else ())

    def _grow(self, capacity: int) -> None:
        dtypes = dict(lo=np.float32, seen=np.uint8, hx=np.float64, hy=np.float64, hc=np.float32, hits=np.int16,
                      misses=np.int16, coarse=np.float32, fine=np.float32, mark=np.int32,
                      source=np.int32)
        old = self.capacity * TILE_CELLS
        for name in self._fields():
            a = np.zeros(capacity * TILE_CELLS, dtype=dtypes[name])  # untouched pages cost no memory
            if old:
                a[:old] = getattr(self, name)
            setattr(self, name, a)
        if not self.lookups:
            self.coarse = self.fine = np.zeros(1, dtype=np.float32)
            self.mark = self.source = np.zeros(1, dtype=np.int32)
        if self.capacity:
            self.n_grown += 1
        self.capacity = capacity

    def _zero(self, ids: list[int]) -> None:
        idx = np.asarray(ids, dtype=np.int64)
        for name in ("lo", "seen", "hx", "hy", "hc") + (("coarse", "fine") if self.lookups else ()):
            getattr(self, name).reshape(-1, TILE_CELLS)[idx] = 0

    def take(self, k: int) -> np.ndarray:
        """``k`` zeroed tiles: cleared ones first, then ones waiting to be cleared, then new ones."""
        out: list[int] = []
        while len(out) < k:
            if self._clear:
                m = min(k - len(out), len(self._clear))
                out += self._clear[-m:]
                del self._clear[-m:]
            elif self._dirty:
                m = min(k - len(out), len(self._dirty))
                ids = self._dirty[-m:]
                del self._dirty[-m:]
                self._zero(ids)
                out += ids
            elif self._fresh < self.capacity:
                m = min(k - len(out), self.capacity - self._fresh)
                out += range(self._fresh, self._fresh + m)
                self._fresh += m
            else:
                self._grow(2 * self.capacity)
        return np.array(out, dtype=np.int32)

    def give_back(self, ids: np.ndarray) -> None:
        self._dirty += [int(t) for t in ids]

    def clear(self, budget: int = ZERO_TILES_PER_SCAN) -> int:
        """Clear up to ``budget`` given-back tiles for reuse; returns how many."""
        m = min(budget, len(self._dirty))
        if m:
            ids = self._dirty[:m]
            del self._dirty[:m]
            self._zero(ids)
            self._clear += ids
        return m

    @property
    def n_in_use(self) -> int:
        return self._fresh - len(self._clear) - len(self._dirty)


class _Grid:
    """A log-odds grid in a local frame, stored in tiles of a :class:`_TilePool` that are taken where the
    scans reach: cost and memory follow what was seen, and growing copies no cells. ``table`` (tiles
    over a box of the frame's lattice) names each tile's place in the pool (-1: none); cell (0, 0) of
    the box is cell (off_x, off_y) of the lattice (cell (i, j) spans [i res, (i + 1) res) x [j res, ...)).
    The hit sums (hx, hy) are kept in lattice cells, so growing the box leaves them as they are."""

    def __init__(self, cfg: SubmapSlamConfig, lookups: bool, pool: _TilePool | None = None,
                 max_cells: int | None = None, what: str = "a submap") -> None:
        self.cfg = cfg
        self.max_cells = MAX_SUBMAP_CELLS if max_cells is None else max_cells
        self.what = what
        self.res = cfg.resolution
        self.lookups = lookups
        self.kernel = _kernel(cfg.coarse_sigma, self.res)
        self.fine_r = max(1, int(math.ceil(cfg.fine_reach * cfg.fine_sigma / self.res)))
        self.inv_two_var = 0.5 * (self.res / cfg.fine_sigma) ** 2
        self.l_occ = _logit(cfg.occupied_threshold / 100.0)
        # tiles are taken this far [cells] about every cell a beam reaches: the kernels write that far
        self.margin = max(self.kernel.shape[0] // 2, self.fine_r) + 1
        if self.margin >= TILE:
            raise ConfigError("coarse_sigma", f"the lookups' blur must stay below {TILE} cells")
        self.pool = pool or _TilePool(lookups, 64)
        self.table = np.full((0, 0), -1, dtype=np.int32)
        self.tile_x = self.tile_y = 0  # the table's first tile, in lattice tiles
        self.n_tiles = 0
        self.n_occupied = 0
        self.n_scans = 0

    @property
    def off_x(self) -> int:
        return self.tile_x * TILE

    @property
    def off_y(self) -> int:
        return self.tile_y * TILE

    @property
    def shape(self) -> tuple[int, int]:
        """Cells of the table's box (rows, columns)."""
        return self.table.shape[0] * TILE, self.table.shape[1] * TILE

    def ensure(self, x_min: float, y_min: float, x_max: float, y_max: float) -> None:
        """Grow the table (no cells are copied) so that the box [m, local frame] lies in it with a margin."""
        m = self.margin + 2
        t0x = (math.floor(x_min / self.res) - m) >> TILE_SHIFT
        t0y = (math.floor(y_min / self.res) - m) >> TILE_SHIFT
        t1x = (math.floor(x_max / self.res) + m) >> TILE_SHIFT
        t1y = (math.floor(y_max / self.res) + m) >> TILE_SHIFT
        th, tw = self.table.shape
        if tw and t0x >= self.tile_x and t0y >= self.tile_y and t1x < self.tile_x + tw and t1y < self.tile_y + th:
            return
        if tw:
            n0x = min(t0x, self.tile_x - (TABLE_PAD if t0x < self.tile_x else 0))
            n0y = min(t0y, self.tile_y - (TABLE_PAD if t0y < self.tile_y else 0))
            n1x = max(t1x + (TABLE_PAD if t1x >= self.tile_x + tw else 0), self.tile_x + tw - 1)
            n1y = max(t1y + (TABLE_PAD if t1y >= self.tile_y + th else 0), self.tile_y + th - 1)
        else:
            n0x, n0y, n1x, n1y = t0x, t0y, t1x, t1y
        nw, nh = n1x - n0x + 1, n1y - n0y + 1
        if nw * nh * TILE_CELLS > self.max_cells:
            raise ConfigError("resolution", f"{self.what} of {nw * TILE} x {nh * TILE} cells at {self.res} m exceeds "
                                            f"{self.max_cells} cells: lower max_range or coarsen the resolution")
        table = np.full((nh, nw), -1, dtype=np.int32)
        if tw:
            dx, dy = self.tile_x - n0x, self.tile_y - n0y
            table[dy:dy + th, dx:dx + tw] = self.table
        self.table = table
        self.tile_x, self.tile_y = n0x, n0y

    def insert(self, sensor: Pose2D, ends_local: np.ndarray, has_hit: np.ndarray) -> None:
        """Trace beams from ``sensor`` (local frame) to ``ends_local`` (M, 2) [m]; hits where ``has_hit``."""
        cfg = self.cfg
        xs = np.concatenate((ends_local[:, 0], [sensor.x]))
        ys = np.concatenate((ends_local[:, 1], [sensor.y]))
        self.ensure(float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
        h, w = self.shape
        inv = 1.0 / self.res
        gx0 = sensor.x * inv - self.off_x
        gy0 = sensor.y * inv - self.off_y
        ex = np.ascontiguousarray(ends_local[:, 0] * inv - self.off_x)
        ey = np.ascontiguousarray(ends_local[:, 1] * inv - self.off_y)
        hit = np.ascontiguousarray(has_hit)
        cap = ray_buffer_size(w, h)
        buf_x = np.empty(cap, dtype=np.int64)
        buf_y = np.empty(cap, dtype=np.int64)
        depth, margin, margin_per_m = cfg.hit_depth * inv, cfg.free_space_margin * inv, cfg.free_space_margin_per_m
        out_tx = np.empty(self.table.size, dtype=np.int64)
        out_ty = np.empty(self.table.size, dtype=np.int64)
        k = _needed_tiles(self.table, gx0, gy0, ex, ey, hit, depth, margin, margin_per_m, self.margin,
                          buf_x, buf_y, out_tx, out_ty)
        if k:
            self.table[out_ty[:k], out_tx[:k]] = self.pool.take(k)
            self.n_tiles += k
        walk = int(np.sum(np.abs(ex - gx0) + np.abs(ey - gy0))) + 4 * len(ex) + 8
        touched = np.empty(walk + len(ex) + 8, dtype=np.int64)
        pool = self.pool
        pool.mark_id += 1
        self.n_occupied += _insert_scan(
            self.table, pool.lo, pool.seen, pool.hx, pool.hy, pool.hc, pool.coarse, pool.fine, pool.mark,
            pool.source, pool.mark_id, pool.hits, pool.misses, touched, buf_x, buf_y, gx0, gy0, ex, ey, hit,
            depth, margin, margin_per_m, cfg.hit_log_odds, cfg.miss_log_odds, cfg.min_log_odds, cfg.max_log_odds,
            self.l_occ, self.kernel, self.fine_r, self.inv_two_var, self.lookups, self.off_x, self.off_y)
        self.n_scans += 1

    def to_cells(self, pose: Pose2D) -> tuple[float, float]:
        """A local position [m] in the table box's cell units."""
        return pose.x / self.res - self.off_x, pose.y / self.res - self.off_y

    def dense(self, field: str, i0: int = 0, j0: int = 0, shape: tuple[int, int] | None = None,
              default: float = 0.0) -> np.ndarray:
        """A field as a dense (rows, columns) float64 array over cells (i0, j0) ... of the table's box
        (all of it by default), ``default`` where no tile holds a cell."""
        out = np.empty(shape or self.shape, dtype=np.float64)
        _gather(self.table, getattr(self.pool, field), default, i0, j0, out)
        return out

    def release(self) -> None:
        """Give the tiles back to the pool; the grid is empty afterwards."""
        ids = self.table[self.table >= 0]
        self.pool.give_back(ids)
        self.table = np.full((0, 0), -1, dtype=np.int32)
        self.n_tiles = 0


@dataclass
class _Submap:
    """A submap: its anchor node (whose frame it is in), its grid while active, and once finished the
    lookups the loop search needs: the clipped coarse lookup as dense uint8 cropped to the cells it saw
    (cell (0, 0) at lattice cell (off_x, off_y)), and the likelihood field as uint8 tiles (``fine_table``
    naming each tile's place in ``fine_u8``, tile (0, 0) at lattice cell (fine_off_x, fine_off_y))."""

    anchor: int
    grid: _Grid | None
    nodes: list[int]
    off_x: int = 0
    off_y: int = 0
    coarse_u8: np.ndarray | None = None
    fine_u8: np.ndarray | None = None
    fine_table: np.ndarray | None = None
    fine_off_x: int = 0
    fine_off_y: int = 0
    unknown_u8: int = 0
    centre: tuple[float, float] = (0.0, 0.0)  # mean position of its nodes, local frame [m]

    def finish(self, node_local: list[Pose2D], unknown_value: float, loop_kernel: np.ndarray) -> None:
        g = self.grid
        pool = g.pool
        h, w = g.shape
        j0, j1, i0, i1 = _seen_box(g.table, pool.seen)
        m = max(g.kernel.shape[0], loop_kernel.shape[0])
        if j1 > j0:
            j0, j1, i0, i1 = max(0, j0 - m), min(h, j1 + m), max(0, i0 - m), min(w, i1 + m)
        else:
            j0, j1, i0, i1 = 0, 1, 0, 1
        self.off_x, self.off_y = g.off_x + i0, g.off_y + j0
        # a point where the submap saw nothing is neither for nor against a pose: such cells score
        # unknown_value, so that a match is not drawn towards the submap's middle, where more of the scan
        # falls on what it saw
        u = int(round(unknown_value * 255.0))
        self.unknown_u8 = u
        # the loop search's lookup: the occupied cells blurred by loop_blur (wider than the front end's,
        # as a loop is closed from another view, and far points land less exactly)
        self.coarse_u8 = np.empty((j1 - j0, i1 - i0), dtype=np.uint8)
        if loop_kernel.shape == g.kernel.shape and np.array_equal(loop_kernel, g.kernel):
            _crop_u8(g.table, pool.coarse, pool.seen, i0, j0, u, self.coarse_u8)  # the front end's blur already
        else:
            occupied = (g.dense("lo", i0, j0, self.coarse_u8.shape) >= g.l_occ).astype(np.float64)
            blurred = ndimage.convolve(occupied, loop_kernel, mode="constant")
            unseen = g.dense("seen", i0, j0, self.coarse_u8.shape) == 0
            self.coarse_u8[:] = np.round(np.clip(blurred, 0.0, 1.0) * 255.0).astype(np.uint8)
            self.coarse_u8[unseen] = np.maximum(self.coarse_u8[unseen], np.uint8(u))
        self.fine_table = np.empty_like(g.table)
        self.fine_u8 = np.empty(g.n_tiles * TILE_CELLS, dtype=np.uint8)
        _tiles_u8(g.table, pool.fine, pool.seen, u, self.fine_table, self.fine_u8)
        self.fine_off_x, self.fine_off_y = g.off_x, g.off_y
        self.centre = (float(np.mean([p.x for p in node_local])), float(np.mean([p.y for p in node_local])))
        g.release()
        self.grid = None


def _pyramid_level(out: np.ndarray, lev: int) -> None:
    """Fill level ``lev`` >= 1 of a pyramid (n_levels, H, W) from level lev - 1: the max over 2 x 2 blocks
    of its cells 2^(lev - 1) apart, so that level h at (y, x) is the max of level 0 over
    [y, y + 2^h) x [x, x + 2^h)."""
    h, w = out.shape[1:]
    s = 1 << (lev - 1)
    prev = out[lev - 1]
    cur = prev.copy()
    if s < w:
        np.maximum(cur[:, :w - s], prev[:, s:], out=cur[:, :w - s])
    tmp = cur.copy()
    if s < h:
        np.maximum(tmp[:h - s, :], cur[s:, :], out=tmp[:h - s, :])
    out[lev] = tmp


def _pyramid(level0: np.ndarray, n_levels: int) -> np.ndarray:
    """(n_levels, H, W) uint8: level h at (y, x) is the max of level 0 over [y, y + 2^h) x [x, x + 2^h)."""
    h, w = level0.shape
    out = np.zeros((n_levels, h, w), dtype=np.uint8)
    out[0] = level0
    for lev in range(1, n_levels):
        _pyramid_level(out, lev)
    return out


PYRAMID_CELLS_PER_UNIT = 150
"""Cells of one pyramid level that cost about one block score of the loop search (a block score: one
lookup per point of the scan) [-]: how a pyramid's construction is charged to the per-scan budget."""

REFINE_UNITS = 4000
"""What a loop match's refinement is charged to the per-scan budget, in block scores [-]."""


@dataclass
class _OptimizationJob:
    """The online optimisation under way: its phase ("settle" or "converge", see
    :meth:`SubmapSlam._run_optimization`), the iterations left in it, the loop edges it dropped."""

    phase: str = "settle"
    left: int = SETTLE_ITERATIONS
    rejections: int = 0
    damping: float = 1e-4


@dataclass
class _LoopJob:
    """One loop search, spread over scans: node ``node``'s scan against finished submap ``submap`` about
    ``predicted`` (the node's pose in the submap's frame when the job was queued). Stages: 0 building
    the submap's pyramid (a level per step), 1 the branch-and-bound search, 2 the ambiguity search, 3 the
    refinement."""

    node: int
    submap: _Submap
    predicted: Pose2D
    points: np.ndarray  # the scan's hits, robot frame [m]
    stage: int = 0
    pyramid: np.ndarray | None = None
    level: int = 0  # pyramid levels built so far
    gx: np.ndarray | None = None
    gy: np.ndarray | None = None
    angles: np.ndarray | None = None
    x0: float = 0.0
    y0: float = 0.0
    n_ang: int = 0
    dth: float = 0.0
    w: int = 0
    state: tuple | None = None
    best: tuple[int, int, int, int] = (0, 0, 0, -1)
    information: np.ndarray | None = None  # the edge's, once refined
    recentres: int = 0  # searches again about a best at the window's edge


# --- the SLAM ------------------------------------------------------------------


class SubmapSlam:
    """Online 2D SLAM over growing submaps with a pose graph (see the module's docstring).

    ``process(odom_pose, scan)`` takes each scan with the odometry pose it was taken at; the map frame
    is the first scan's odometry frame (or ``initial_pose``).
    """

    def __init__(self, config: SubmapSlamConfig | None = None, initial_pose: Pose2D | None = None) -> None:
        self.config = config or SubmapSlamConfig()
        cfg = self.config
        self.graph = PoseGraph()
        self._initial_pose = initial_pose
        self._map_from_odom: Pose2D | None = None
        self._pose = initial_pose or Pose2D()
        self._last_odom: Pose2D | None = None
        self._local: list[Pose2D] = []  # the nodes' poses in the front end's local frame
        self._travel: list[float] = []  # the front end's path length up to each node [m]
        self._scans: list[tuple[np.ndarray, np.ndarray, Pose2D]] = []  # per node: ends, has_hit (robot frame), sensor
        self._submaps: list[_Submap] = []
        self._active: list[_Submap] = []
        self._seq_info = information_matrix(cfg.sequential_sigma_linear, cfg.sequential_sigma_angular)
        self._loop_info = information_matrix(cfg.loop_sigma_linear, cfg.loop_sigma_angular)
        # the loop edges' response covariance: its patch's half-width [cells] (-1: off) and a refinement's charge
        self._response_r = int(round(cfg.loop_response_radius / cfg.resolution)) if cfg.loop_response_delta > 0 else -1
        self._refine_cost = REFINE_UNITS + (2 * self._response_r + 1) ** 2 if self._response_r >= 0 else REFINE_UNITS
        self._pyramids: OrderedDict[int, np.ndarray] = OrderedDict()
        self._pyramid_bytes = 0
        # the finished submaps, and for the loop search their anchors, newest nodes and centres (local frame)
        self._finished: list[_Submap] = []
        self._finished_anchor = np.zeros(16, dtype=np.int64)
        self._finished_last = np.zeros(16, dtype=np.int64)
        self._finished_centre = np.zeros((16, 2))
        # room for the tiles of about three submaps, each as wide as the LiDAR's reach both ways (pages
        # never written cost no memory); the pool doubles if that is not enough
        side = int(math.ceil(2.0 * cfg.max_range / (cfg.resolution * TILE))) + 3
        self._pool = _TilePool(True, 3 * side * side)
        self._loop_kernel = _kernel(cfg.loop_blur, cfg.resolution)
        self._pending_loops = 0
        self._since_optimize = 0
        self._loop_jobs: deque[_LoopJob] = deque()
        self._loop_debt = 0
        self._front_end_charge = 0  # this scan's work beyond matching and inserting, in block scores
        self.last_back_end_work = 0  # block scores the last scan's back end (loop searches, optimisation) was charged
        self.n_loop_dropped = 0
        # the submap graph: a node per submap's anchor, which the nodes of its submap ride on; optimised
        # online (a few iterations a scan), the node graph once at the end (finish)
        self._submap_graph = PoseGraph()
        self._anchors: list[int] = []  # the submap graph's nodes' node indices
        self._block = np.zeros(64, dtype=np.int64)  # per node: its submap graph node
        self._rel = np.zeros((64, 3))  # per node: its local pose on its anchor's (x, y, theta)
        self._opt_job: _OptimizationJob | None = None
        self.n_optimizer_iterations = 0
        self.n_integrated = 0
        self.n_matched = 0
        self.n_loop_closures = 0
        self.n_loop_searches = 0
        self.n_loop_ambiguous = 0
        self.n_loop_rejected = 0
        self.n_optimizations = 0
        # the coarsest level's blocks half the window's width (more levels prune less, fewer start with
        # more blocks)
        self._n_levels = max(1, int(math.ceil(math.log2(max(2.0, cfg.loop_linear_window / cfg.resolution)))))

    # --- outputs ---
    @property
    def pose(self) -> Pose2D:
        """The latest pose estimate in the map frame [m, rad]."""
        return self._pose

    @property
    def map_to_odom(self) -> Pose2D:
        """The odom frame's pose in the map frame [m, rad]."""
        return self._map_from_odom or Pose2D()

    @property
    def n_submaps(self) -> int:
        return len(self._submaps)

    def node_poses(self) -> np.ndarray:
        """(N, 3) optimised poses of the nodes (the accepted scans) [m, rad]."""
        return self.graph.poses()

    def finish(self, iterations: int = 30) -> None:
        """Once the log is over: the loop searches still queued are run to the end, then the whole node
        graph is optimised with every loop edge found."""
        while self._loop_jobs:
            self._run_loop_jobs(0, budget=1 << 60)
        self._loop_debt = 0
        if self._pending_loops or self.n_optimizations:
            self._optimize(iterations)

    def occupancy_grid(self) -> OccupancyGrid:
        """The map: every node's scan at its optimised pose, on a grid spanning what they saw
        (-1 never observed, else round(100 p))."""
        cfg = self.config
        if not self._scans:
            return OccupancyGrid(MapMetaData(cfg.resolution, 1, 1, Pose2D()), np.full((1, 1), UNKNOWN, np.int8))
        poses = self.graph.poses()
        ends_all = []
        for k, (ends, _, sensor) in enumerate(self._scans):
            p = Pose2D(*poses[k])
            ends_all.append(_transform(ends, p))
            s = p.compose(sensor)
            ends_all.append(np.array([[s.x, s.y]]))
        xy = np.concatenate(ends_all)
        x_min, y_min = xy.min(axis=0)
        x_max, y_max = xy.max(axis=0)
        pool = _TilePool(False, 64)
        grid = _Grid(cfg, lookups=False, pool=pool, max_cells=MAX_MAP_CELLS, what="the map")
        grid.ensure(float(x_min), float(y_min), float(x_max), float(y_max))
        for k, (ends, has_hit, sensor) in enumerate(self._scans):
            p = Pose2D(*poses[k])
            grid.insert(p.compose(sensor), _transform(ends, p), has_hit)
        # the map spans what was seen, with the margin the lookups would need
        margin = grid.kernel.shape[0] + grid.fine_r + 3
        i0, j0 = math.floor(x_min / cfg.resolution) - margin, math.floor(y_min / cfg.resolution) - margin
        i1, j1 = math.floor(x_max / cfg.resolution) + margin, math.floor(y_max / cfg.resolution) + margin
        shape = (j1 - j0 + 1, i1 - i0 + 1)
        data = np.empty(shape, dtype=np.int8)
        for r0 in range(0, shape[0], MAP_BAND_ROWS):  # a band of rows at a time: the floats stay small
            band = (min(MAP_BAND_ROWS, shape[0] - r0), shape[1])
            observed = grid.dense("seen", i0 - grid.off_x, j0 + r0 - grid.off_y, band) > 0
            lo = grid.dense("lo", i0 - grid.off_x, j0 + r0 - grid.off_y, band)
            with np.errstate(over="ignore"):
                prob = 1.0 / (1.0 + np.exp(-lo))
            rows = np.round(100.0 * prob).astype(np.int8)
            rows[~observed] = UNKNOWN
            data[r0:r0 + band[0]] = rows
        info = MapMetaData(cfg.resolution, shape[1], shape[0], Pose2D(i0 * cfg.resolution, j0 * cfg.resolution, 0.0))
        return OccupancyGrid(info, data)

    # --- processing ---
    def update(self, odom_pose: Pose2D, scan: LaserScan) -> Pose2D:
        return self.process(odom_pose, scan).pose

    def process(self, odom_pose: Pose2D, scan: LaserScan) -> SubmapScanResult:
        """One scan taken at ``odom_pose`` (odom frame)."""
        if not all(math.isfinite(v) for v in (odom_pose.x, odom_pose.y, odom_pose.theta)):
            raise ValueError(f"odometry pose must be finite (got {odom_pose!r})")
        cfg = self.config
        if self._map_from_odom is None:
            start = self._initial_pose or odom_pose
            self._map_from_odom = start.compose(odom_pose.inverse())
        predicted = self._map_from_odom.compose(odom_pose)
        self._pose = predicted
        ends, has_hit = _beams(scan, cfg.max_range, cfg.no_return_range)
        n_points = int(has_hit.sum())
        skipped = SubmapScanResult(predicted, math.nan, False, False, n_points)
        if self._last_odom is not None:
            moved = odom_pose.relative_to(self._last_odom)
            if math.hypot(moved.x, moved.y) < cfg.minimum_travel_distance \
                    and abs(moved.theta) < cfg.minimum_travel_heading:
                return skipped
        if n_points < cfg.min_scan_points:
            return skipped
        # the front end works in its own local frame, which the graph's optimisation never moves: the
        # submaps' contents stay where their scans were inserted, and consecutive nodes' local poses
        # give the sequential edges
        if self._local:
            local = self._local[-1].compose(odom_pose.relative_to(self._last_odom))
        else:
            local = predicted
        response, matched = math.nan, False
        target = self._active[0] if self._active else None
        if target is not None and target.grid.n_occupied >= cfg.min_map_cells:
            frame = self._local[target.anchor]
            found, response = self._match(target.grid, ends[has_hit], local.relative_to(frame))
            if response >= cfg.minimum_match_response:
                local, matched = frame.compose(found), True
                self.n_matched += 1
        if self._local:
            step = local.relative_to(self._local[-1])
            n = self.graph.add_node(self.graph.pose(self.graph.n_nodes - 1).compose(step))
            self.graph.add_edge(n - 1, n, step, self._seq_info)
        else:
            n = self.graph.add_node(local)
        if self._local:
            self._travel.append(self._travel[-1] + math.hypot(step.x, step.y))
        else:
            self._travel.append(0.0)
        self._local.append(local)
        self._add_to_submap_graph(n, local, self._starts_submap())
        self._scans.append((ends, has_hit, scan.sensor_pose))
        self._insert(n, local, ends, has_hit, scan.sensor_pose)
        self._last_odom = odom_pose
        self.n_integrated += 1
        if n % cfg.loop_every == 0:
            self._queue_loops(n, ends[has_hit])
        self._since_optimize += 1
        # the back end's work, bounded per scan: an optimisation step, then loop searches for what is left
        closed = self._run_loop_jobs(self._front_end_charge + self._run_optimization())
        self._front_end_charge = 0
        pose = self.graph.pose(n)
        self._map_from_odom = pose.compose(odom_pose.inverse())
        self._pose = pose
        self._pool.clear()
        return SubmapScanResult(pose, response, matched, True, n_points, closed)

    def _optimize(self, iterations: int) -> None:
        """Optimise the graph; then, while a loop edge disagrees with it (a residual beyond
        loop_reject_distance or loop_reject_angle: a wrong match the Huber kernel only muted), drop the
        one that disagrees most and optimise again (a wrong edge bends the graph, so that true edges
        near it disagree too until it is gone)."""
        cfg = self.config
        self.graph.optimize(max_iterations=iterations)
        self.n_optimizations += 1
        self._pending_loops = 0
        self._since_optimize = 0
        for _ in range(MAX_REJECTIONS):
            graph = self.graph
            if not graph.n_edges:
                return
            robust = np.array(graph._robust, dtype=bool)
            e = graph.edge_errors()
            excess = np.maximum(np.hypot(e[:, 0], e[:, 1]) / cfg.loop_reject_distance,
                                np.abs(e[:, 2]) / cfg.loop_reject_angle)
            excess[~robust] = 0.0
            if excess.max() <= 1.0:
                return
            # a loop that closes for the first time moves the graph a long way: optimise to
            # convergence before judging its edges, so that a true closure is not taken for a wrong one
            graph.optimize(max_iterations=100)
            e = graph.edge_errors()
            excess = np.maximum(np.hypot(e[:, 0], e[:, 1]) / cfg.loop_reject_distance,
                                np.abs(e[:, 2]) / cfg.loop_reject_angle)
            excess[~robust] = 0.0
            worst = int(np.argmax(excess))
            if excess[worst] <= 1.0:
                return
            rebuilt = PoseGraph()
            rebuilt.fixed = set(graph.fixed)
            for p in graph.poses():
                rebuilt.add_node(Pose2D(*p))
            for k in range(graph.n_edges):
                if k != worst:
                    rebuilt.add_edge(graph._edges_i[k], graph._edges_j[k], Pose2D(*graph._z[k]), graph._info[k],
                                     robust=bool(robust[k]))
            self.graph = rebuilt
            self.n_loop_rejected += 1
            self.n_loop_closures -= 1
            self.graph.optimize(max_iterations=iterations)

    def _match(self, grid: _Grid, points: np.ndarray, predicted: Pose2D) -> tuple[Pose2D, float]:
        """Coarse-to-fine match of the points (robot frame) in ``grid`` about ``predicted`` (its frame)."""
        cfg = self.config
        inv = 1.0 / grid.res
        x0, y0 = grid.to_cells(predicted)
        pts = _subsample(points, cfg.max_match_beams) * inv
        lin_step = cfg.coarse_linear_step * inv
        inv_var_lin = 1.0 / (cfg.prior_linear_sigma * inv) ** 2
        inv_var_ang = 1.0 / cfg.prior_angular_sigma**2
        x, y, th, _ = _coarse_search(
            grid.table, grid.pool.coarse, np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), x0, y0,
            predicted.theta,
            int(round(cfg.coarse_linear_window / cfg.coarse_linear_step)), lin_step,
            int(round(cfg.coarse_angular_window / cfg.coarse_angular_step)), cfg.coarse_angular_step,
            inv_var_lin, inv_var_ang, cfg.odometry_prior_weight)
        fine_pts = _subsample(points, cfg.max_refine_beams) * inv
        x, y, th, resp = _refine(
            grid.table, grid.pool.fine, 0.0, np.ascontiguousarray(fine_pts[:, 0]), np.ascontiguousarray(fine_pts[:, 1]),
            x, y, th,
            x0, y0, predicted.theta, lin_step, cfg.coarse_angular_step, cfg.fine_linear_resolution * inv,
            cfg.fine_angular_resolution, inv_var_lin, inv_var_ang, cfg.odometry_prior_weight, 8)
        return Pose2D((x + grid.off_x) * grid.res, (y + grid.off_y) * grid.res, wrap_angle(th)), float(resp)

    def _starts_submap(self) -> bool:
        """Whether the next node anchors a new submap."""
        return not self._active or self._active[-1].grid.n_scans >= self.config.scans_per_submap

    def _insert(self, n: int, pose: Pose2D, ends: np.ndarray, has_hit: np.ndarray, sensor_pose: Pose2D) -> None:
        """Insert node ``n``'s scan, taken at ``pose`` (the front end's local frame), into the active submaps."""
        cfg = self.config
        if self._starts_submap():
            sub = _Submap(n, _Grid(cfg, lookups=True, pool=self._pool), [])
            self._submaps.append(sub)
            self._active.append(sub)
        for sub in self._active:
            local = pose.relative_to(self._local[sub.anchor])
            sub.grid.insert(local.compose(sensor_pose), _transform(ends, local), has_hit)
            sub.nodes.append(n)
        if self._active[0].grid.n_scans >= 2 * cfg.scans_per_submap:
            done = self._active.pop(0)
            # finishing a submap (its loop lookups) is work of this scan: taken off its back-end budget
            self._front_end_charge += FINISH_UNITS_PER_TILE * done.grid.n_tiles
            frame = self._local[done.anchor]
            done.finish([self._local[k].relative_to(frame) for k in done.nodes], cfg.loop_unknown_value,
                        self._loop_kernel)
            k = len(self._finished)
            if k == len(self._finished_anchor):
                self._finished_anchor = np.concatenate((self._finished_anchor, np.zeros_like(self._finished_anchor)))
                self._finished_last = np.concatenate((self._finished_last, np.zeros_like(self._finished_last)))
                self._finished_centre = np.concatenate((self._finished_centre, np.zeros_like(self._finished_centre)))
            self._finished.append(done)
            self._finished_anchor[k] = done.anchor
            self._finished_last[k] = done.nodes[-1]
            self._finished_centre[k] = done.centre

    # --- the submap graph and its optimisation, spread over scans ---
    def _add_to_submap_graph(self, n: int, local: Pose2D, new_block: bool) -> None:
        """Node ``n`` (front-end pose ``local``) joins the submap graph: a new node there when it anchors a
        new submap (tied to the previous anchor by the chain of sequential edges between them), else it
        rides on its submap's anchor."""
        if n >= len(self._block):
            self._block = np.concatenate((self._block, np.zeros_like(self._block)))
            self._rel = np.concatenate((self._rel, np.zeros_like(self._rel)))
        if new_block or not self._anchors:
            b = self._submap_graph.add_node(self.graph.pose(n))
            if b:
                a = self._anchors[-1]
                self._submap_graph.add_edge(b - 1, b, local.relative_to(self._local[a]), self._chain_information(a, n))
            self._anchors.append(n)
            self._block[n] = b
            self._rel[n] = 0.0
        else:
            r = local.relative_to(self._local[self._anchors[-1]])
            self._block[n] = len(self._anchors) - 1
            self._rel[n] = (r.x, r.y, r.theta)

    def _chain_information(self, a: int, n: int) -> np.ndarray:
        """The information of the chain of sequential edges from node a to node n, as one edge (first
        order: each step's error carried to n's frame)."""
        cov = np.zeros((3, 3))
        step_cov = np.linalg.inv(self._seq_info)
        for k in range(a + 1, n + 1):
            m = _adjoint(self._local[n].relative_to(self._local[k]))
            cov += m @ step_cov @ m.T
        info = np.linalg.inv(cov)
        return 0.5 * (info + info.T)

    def _add_loop_edge(self, anchor: int, n: int, z: Pose2D, information: np.ndarray | None = None) -> None:
        """A loop edge (``information``: its own, else ``loop_sigma_*``'s): in the node graph as found, in
        the submap graph from the anchor's node to node n's submap's anchor (the measurement carried by
        n's pose on its anchor, the information with it)."""
        information = self._loop_info if information is None else information
        self.graph.add_edge(anchor, n, z, information, robust=True)
        r = Pose2D(*map(float, self._rel[n]))
        m = _adjoint(r)
        info = m.T @ information @ m
        self._submap_graph.add_edge(int(self._block[anchor]), int(self._block[n]), z.compose(r.inverse()),
                                    0.5 * (info + info.T), robust=True)

    def _sync_poses(self) -> None:
        """Every node's pose from its submap's anchor in the submap graph."""
        n = self.graph.n_nodes
        a = self._submap_graph.poses()[self._block[:n]]
        rel = self._rel[:n]
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        out = np.column_stack((a[:, 0] + c * rel[:, 0] - s * rel[:, 1], a[:, 1] + s * rel[:, 0] + c * rel[:, 1],
                               a[:, 2] + rel[:, 2]))
        out[:, 2] = (out[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
        self.graph.set_poses(out)

    def _worst_loop_edge(self) -> tuple[float, int]:
        """(excess, index among the loop edges) of the loop edge that disagrees most with the node graph:
        its residual over loop_reject_distance or loop_reject_angle, whichever is larger (0, -1: none)."""
        cfg = self.config
        robust = np.array(self.graph._robust, dtype=bool)
        if not robust.any():
            return 0.0, -1
        e = self.graph.edge_errors()[robust]
        excess = np.maximum(np.hypot(e[:, 0], e[:, 1]) / cfg.loop_reject_distance,
                            np.abs(e[:, 2]) / cfg.loop_reject_angle)
        k = int(np.argmax(excess))
        return float(excess[k]), k

    def _drop_loop_edge(self, k: int) -> None:
        """Drop the k-th loop edge from both graphs (they hold the loop edges in the same order)."""
        for graph in (self.graph, self._submap_graph):
            robust = np.flatnonzero(np.array(graph._robust, dtype=bool))
            graph.remove_edge(int(robust[k]))
        self.n_loop_rejected += 1
        self.n_loop_closures -= 1

    def _run_optimization(self) -> int:
        """Work on the submap graph's optimisation for at most ``optimize_iterations_per_scan`` iterations;
        returns what they are charged to the back end's budget (:data:`STEP_UNITS_PER_EDGE`).

        An optimisation starts once loops have been added and ``optimize_every`` nodes have passed: a
        few iterations ("settle"); then, while a loop edge disagrees with the graph (beyond
        loop_reject_distance or loop_reject_angle: a wrong match the Huber kernel only muted), iterations
        to convergence ("converge": a loop that closes for the first time moves the graph a long way,
        and a true closure must not be taken for a wrong one), the worst edge dropped if it still
        disagrees, and settling again. Nodes and edges added meanwhile join it as they come."""
        cfg = self.config
        job = self._opt_job
        if job is None:
            if not (self._pending_loops and self._since_optimize >= cfg.optimize_every):
                return 0
            job = self._opt_job = _OptimizationJob()
            self._pending_loops = 0
            self._since_optimize = 0
            self.n_optimizations += 1
        charged = 0
        for _ in range(cfg.optimize_iterations_per_scan):
            charged += STEP_UNITS_FIXED + STEP_UNITS_PER_EDGE * self._submap_graph.n_edges
            taken, job.damping, change = self._submap_graph.step(job.damping)
            self.n_optimizer_iterations += 1
            job.left -= 1
            converged = (taken and change < OPTIMIZE_TOLERANCE) or (not taken and job.damping >= 1e8)
            if job.left > 0 and not converged:
                continue
            self._sync_poses()
            excess, worst = self._worst_loop_edge()
            if job.phase == "converge" and excess > 1.0:
                self._drop_loop_edge(worst)
                job.rejections += 1
                if job.rejections < MAX_REJECTIONS:
                    job.phase, job.left = "settle", SETTLE_ITERATIONS
                    continue
            elif job.phase == "settle" and excess > 1.0:
                job.phase, job.left = "converge", CONVERGE_ITERATIONS
                continue
            self._opt_job = None
            break
        self._sync_poses()
        return charged

    # --- loop closure ---
    def _queue_loops(self, n: int, points: np.ndarray) -> None:
        """Queue loop searches of node ``n``'s scan against the finished submaps near it (the nearest
        ``loop_submaps_per_search``); dropped when ``loop_queue_length`` searches wait already."""
        cfg = self.config
        k = len(self._finished)
        if not k or cfg.loop_submaps_per_search == 0:
            return
        # the finished submaps' centres in the map frame, from their anchors in the submap graph
        anchors = self._finished_anchor[:k]
        a = self._submap_graph.poses()[self._block[anchors]]
        c, si = np.cos(a[:, 2]), np.sin(a[:, 2])
        cx, cy = self._finished_centre[:k, 0], self._finished_centre[:k, 1]
        pose = self.graph.pose(n)
        d = np.hypot(a[:, 0] + c * cx - si * cy - pose.x, a[:, 1] + si * cx + c * cy - pose.y)
        travel = np.asarray(self._travel)
        ok = (travel[n] - travel[self._finished_last[:k]] >= cfg.loop_min_travel) & (d <= cfg.loop_search_distance)
        idx = np.flatnonzero(ok)
        idx = idx[np.lexsort((anchors[idx], d[idx]))]  # nearest first, ties by anchor
        for s in (self._finished[i] for i in idx[: cfg.loop_submaps_per_search]):
            if len(self._loop_jobs) >= cfg.loop_queue_length:
                self.n_loop_dropped += 1
                continue
            self._loop_jobs.append(_LoopJob(n, s, pose.relative_to(self.graph.pose(s.anchor)), points))

    def _run_loop_jobs(self, charged: int, budget: int | None = None) -> int:
        """Work on the queued loop searches, oldest first, for what is left of ``back_end_work_per_scan``
        (block scores; ``budget`` instead when given) once the optimisation's ``charged`` and what the
        last scan ran over by are taken off; returns the loop edges added."""
        cfg = self.config
        available = (cfg.back_end_work_per_scan if budget is None else budget) - self._loop_debt
        budget = available - charged
        used_total = 0
        closed = 0
        while self._loop_jobs and used_total < budget:
            job = self._loop_jobs[0]
            # a step that does not fit in what is left waits for the next scan, unless it is the first
            used, done, found = self._advance_loop_job(job, budget - used_total, used_total > 0)
            if not used and not done:
                break
            used_total += used + LOOP_STEP_UNITS
            if done:
                self._loop_jobs.popleft()
                if found is not None:
                    self._add_loop_edge(job.submap.anchor, job.node, found, job.information)
                    closed += 1
        self._loop_debt = max(0, charged + used_total - available)
        self.last_back_end_work = charged + used_total
        self.n_loop_closures += closed
        self._pending_loops += closed
        return closed

    def _advance_loop_job(self, job: _LoopJob, budget: int, may_wait: bool = False
                          ) -> tuple[int, bool, Pose2D | None]:
        """One step of a loop search, about ``budget`` block scores at most (a pyramid level or the
        refinement run over by their own cost, or, with ``may_wait``, do nothing when they do not fit);
        returns (block scores charged, finished, the edge's measurement or None)."""
        cfg = self.config
        res = cfg.resolution
        s = job.submap
        level_cost = 1 + s.coarse_u8.size // PYRAMID_CELLS_PER_UNIT
        if may_wait and level_cost > budget and job.stage == 0 and job.level < self._n_levels \
                and s.anchor not in self._pyramids:
            return 0, False, None
        if may_wait and self._refine_cost > budget and job.stage == 3:
            return 0, False, None
        if job.stage == 0:  # the submap's pyramid: cached, or built a level at a time
            if job.pyramid is None:
                pyr = self._pyramids.get(s.anchor)
                if pyr is not None:
                    self._pyramids.move_to_end(s.anchor)
                    job.pyramid, job.level = pyr, self._n_levels
                else:
                    job.pyramid = np.empty((self._n_levels,) + s.coarse_u8.shape, dtype=np.uint8)
                    job.pyramid[0] = s.coarse_u8
                    job.level = 1
                    return level_cost, False, None
            if job.level < self._n_levels:
                _pyramid_level(job.pyramid, job.level)
                job.level += 1
                if job.level == self._n_levels:
                    self._pyramids[s.anchor] = job.pyramid
                    self._pyramid_bytes += job.pyramid.nbytes
                    while self._pyramid_bytes > PYRAMID_CACHE_BYTES and len(self._pyramids) > 1:
                        self._pyramid_bytes -= self._pyramids.popitem(last=False)[1].nbytes
                return level_cost, False, None
            pts = _subsample(job.points, cfg.loop_match_beams)
            reach = _range_quantile(pts, 0.9)
            dth = loop_angular_step(res, reach)
            job.dth = dth
            job.n_ang = int(math.ceil(cfg.loop_angular_window / dth))
            job.angles = job.predicted.theta + dth * np.arange(-job.n_ang, job.n_ang + 1)
            job.x0 = job.predicted.x / res - s.off_x
            job.y0 = job.predicted.y / res - s.off_y
            job.gx = np.empty((len(job.angles), len(pts)), dtype=np.int64)
            job.gy = np.empty_like(job.gx)
            _rotated_cells(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), np.cos(job.angles),
                           np.sin(job.angles), job.x0, job.y0, res, job.gx, job.gy)
            job.w = int(round(cfg.loop_linear_window / res))
            job.state = _bnb_state(job.pyramid, job.gx, job.w)
            job.stage = 1
            return len(job.angles), False, None
        if job.stage in (1, 2):
            if job.stage == 1:
                min_total, ex_x, ex_y, ex_r = int(cfg.loop_min_score * 255 * job.gx.shape[1]), 0, 0, -1
            else:
                min_total = int(cfg.loop_ambiguity_ratio * job.best[3])
                ex_x, ex_y, ex_r = job.best[1], job.best[2], int(round(cfg.loop_ambiguity_radius / res))
            st, stack, top = job.state
            used = _bnb_advance(job.pyramid, job.gx, job.gy, job.w, min_total, ex_x, ex_y, ex_r, st, stack, top,
                                max(1, budget), job.stage == 2)
            if st[0] != 2:
                return used, False, None
            if job.stage == 1:
                self.n_loop_searches += 1
                a, ix, iy, total = job.best = _bnb_result(st)
                if total < 0:
                    return used, True, None
                if max(abs(ix), abs(iy)) >= job.w - 1 or abs(a - job.n_ang) >= job.n_ang - 1 > 0:
                    # at the window's edge: the best pose may lie outside it; search again about it
                    if job.recentres < cfg.loop_window_recentres:
                        job.recentres += 1
                        job.predicted = Pose2D(job.predicted.x + ix * res, job.predicted.y + iy * res,
                                               float(job.angles[a]))
                        job.stage = 0  # the pyramid is built: the next step sets the search up about it
                        return used, False, None
                    return used, True, None
                if cfg.loop_ambiguity_ratio < 1.0:
                    job.state = _bnb_state(job.pyramid, job.gx, job.w)
                    job.stage = 2
                else:
                    job.stage = 3
                return used, False, None
            # a place that looks as good elsewhere in the window (a corridor, a row of doors) is no match
            if _bnb_result(st)[3] >= 0:
                self.n_loop_ambiguous += 1
                return used, True, None
            job.stage = 3
            return used, False, None
        # the refinement on the likelihood field's tiles, whose cell (0, 0) is (fine_off_x, fine_off_y)
        a, ix, iy, _ = job.best
        th = float(job.angles[a])
        fine_pts = _subsample(job.points, cfg.max_refine_beams) / res
        fx, fy = job.x0 + ix + (s.off_x - s.fine_off_x), job.y0 + iy + (s.off_y - s.fine_off_y)
        x, y, th, _ = _refine(s.fine_table, s.fine_u8, float(s.unknown_u8), np.ascontiguousarray(fine_pts[:, 0]),
                              np.ascontiguousarray(fine_pts[:, 1]), fx, fy, th, fx, fy, th, 1.0, job.dth,
                              cfg.fine_linear_resolution / res, cfg.fine_angular_resolution,
                              1.0, 1.0, 0.0, 8)
        z = Pose2D((x + s.fine_off_x) * res, (y + s.fine_off_y) * res, wrap_angle(th))
        job.information = self._loop_information(job, z)
        return self._refine_cost, True, z

    def _loop_information(self, job: _LoopJob, z: Pose2D) -> np.ndarray | None:
        """The loop edge's information from its match's response (``loop_response_delta``): the covariance
        of the positions scoring near the best, in the submap's frame, turned into z's and added to
        ``loop_sigma_linear``'s; None (the fixed ``loop_sigma_*``) when the check is off."""
        cfg = self.config
        if self._response_r < 0:
            return None
        a, ix, iy, total = job.best
        min_total = total - int(cfg.loop_response_delta * 255 * job.gx.shape[1])
        cxx, cxy, cyy = _response_covariance(job.pyramid[0], job.gx, job.gy, a, ix, iy, self._response_r, min_total)
        cov = np.array([[cxx, cxy], [cxy, cyy]]) * cfg.resolution**2
        c, s = math.cos(z.theta), math.sin(z.theta)
        rot = np.array([[c, -s], [s, c]])  # z's axes in the submap's frame
        xy = np.linalg.inv(rot.T @ cov @ rot + np.eye(2) * cfg.loop_sigma_linear**2)
        info = self._loop_info.copy()  # its angular term
        info[:2, :2] = 0.5 * (xy + xy.T)
        return info


# --- helpers ---------------------------------------------------------------------


def _beams(scan: LaserScan, max_range: float, no_return_range: float) -> tuple[np.ndarray, np.ndarray]:
    """End points (M, 2) in the robot frame and whether each is a hit: the valid returns within
    ``max_range``; returns beyond it cut at ``max_range``; no-return beams (at or beyond the range
    limit, or +inf) cut at ``no_return_range`` (left out when that is 0). NaN and short readings are left out."""
    r = scan.ranges
    a = scan.angles + scan.sensor_pose.theta
    with np.errstate(invalid="ignore"):
        valid = scan.valid_mask()
        no_return = (np.isposinf(r) | (r >= scan.range_max)) & ~np.isnan(r)
        hit = valid & (r <= max_range)
        far = valid & (r > max_range)
    length = np.where(hit, r, np.where(far, max_range, no_return_range))
    keep = hit | far | (no_return & (no_return_range > 0))
    sp = scan.sensor_pose
    ends = np.column_stack((sp.x + length[keep] * np.cos(a[keep]), sp.y + length[keep] * np.sin(a[keep])))
    return ends, hit[keep]


def _adjoint(t: Pose2D) -> np.ndarray:
    """M with t^-1 E t = M e for a small pose error E = e = (x, y, theta): how an error next to ``t`` shows
    once carried past it."""
    c, s = math.cos(t.theta), math.sin(t.theta)
    # t^-1 E t = (R^T (e_xy + e_theta J t_xy), e_theta), J a quarter turn
    return np.array([[c, s, c * -t.y + s * t.x],
                     [-s, c, -s * -t.y + c * t.x],
                     [0.0, 0.0, 1.0]])


def _transform(points: np.ndarray, pose: Pose2D) -> np.ndarray:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = np.empty_like(points)
    out[:, 0] = pose.x + c * points[:, 0] - s * points[:, 1]
    out[:, 1] = pose.y + s * points[:, 0] + c * points[:, 1]
    return out


def _subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    n = len(points)
    if n <= max_points:
        return points
    idx = np.floor(np.arange(max_points) * (n / max_points)).astype(np.int64)
    return points[idx]
