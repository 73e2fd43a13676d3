"""Occupancy-grid SLAM (the slam_toolbox role): log-odds mapping, correlative scan matching, loop closure.

Each accepted scan is first matched against the map built so far, then
integrated into it at the matched pose:

* **Matching** is correlative and coarse to fine, as in slam_toolbox / Karto.
  The scan's end points are scored against a blurred hit map: the occupied
  cells convolved with a Gaussian, scaled so that a straight wall peaks at 1
  along its centre line, clipped to 1. A sum rather than a max of kernels
  keeps the peak of a wall two cells thick between its rows instead of
  flattening it into a plateau. An exhaustive search over a window about
  the odometry prediction (default +-0.25 m, +-20 degrees) uses a wide blur
  and nearest-cell lookups; a hill-climbing refinement with halving steps and
  bilinear lookups in a narrow blur then takes the pose down to a few
  millimetres and a tenth of a degree. A quadratic odometry prior is
  subtracted from the score, so that in a symmetric place the match stays
  near the odometry instead of jumping to a look-alike pose.
* **Mapping** is log-odds occupancy. Every beam is traced through the grid
  (exact cell traversal, Amanatides-Woo): the cells it crosses collect a
  *miss*, the cell ``hit_depth`` behind its end point a *hit*; the last
  ``free_space_margin`` (plus ``free_space_margin_per_m`` of the range) before
  the hit is left alone, so that range noise and a range scale error do not
  clear the faces they overshoot. Each beam is clipped to the map
  (plus a two-cell margin) before it is walked, so a sensor far off the map,
  however far, costs one map crossing per beam and marks only the cells of
  the map the beam really crosses. Per scan a cell takes one update,
  a hit if at least as many beams ended in it as crossed it, else a miss, so
  that the cells around the robot (crossed by hundreds of beams) are not
  over-weighted and a wall grazed by one beam and hit by another stays a wall.

* **Global consistency** is a pose graph (:mod:`nav_core.pose_graph`), in
  the spirit of slam_toolbox and Cartographer. Every ``node_every`` accepted
  scans become a node, joined to the previous one by the front end's
  relative pose. Consecutive nodes are grouped into submaps that are frozen
  once complete (their scans rendered at the poses of that moment; the
  first submap is the first scan alone). Each new node's scan is matched,
  correlatively and coarse to fine, against older frozen submaps about the
  pose the graph predicts there; a match above ``loop_min_response`` is a
  loop-closure edge to the submap's anchor node. The graph is then optimised
  (sparse Levenberg-Marquardt on SE(2), Huber kernel on loop edges), the
  map -> odom correction follows the newest node, and every
  ``map_rebuild_every`` nodes the map is rebuilt from the nodes' scans at
  their optimised poses. A map that slowly crept (turned, stretched) under
  scan-to-map matching alone is pulled back to the frozen submaps.
* **Range scale calibration** (optional, ``range_calibration``): a LiDAR
  that reads every range 1 % long builds a consistent map 1 % too large,
  which scans alone cannot tell; every ``map_rebuild_every`` nodes the
  graph's travel is compared with the odometry's (windows of about a metre,
  outlying windows dropped) and the ranges are rescaled to agree, the graph,
  submaps and map with them. The map then takes the odometry's scale.

The pose estimate is kept as slam_toolbox's map -> odom correction: between
two accepted scans the pose follows the odometry; each match updates the
correction. No-return beams (inf, NaN, out of range) are not obstacles and are
not traced (sensor_msgs semantics): a scan without enough valid beams updates
nothing but the odometry.

The hot loops (ray traversal, lookup building, the search) are numba kernels
(``cache=True``); all randomness-free and deterministic.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from scipy import ndimage

from . import map_io
from .config import ConfigError, require_finite, require_non_negative, require_positive, require_range
from .geometry import Pose2D, wrap_angle
from .grid import UNKNOWN, MapMetaData, OccupancyGrid
from .laser import LaserScan
from .pose_graph import PoseGraph, information_matrix
from .traversal import grid_ray_cells, ray_buffer_size, walk_ray_clipped

__all__ = [
    "SlamConfig",
    "OccupancyGridSlam",
    "ScanMatch",
    "occupancy_iou",
    "visible_obstacle_mask",
    "grid_ray_cells",
]

_log = logging.getLogger(__name__)


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def check_occupancy_model(cfg) -> None:
    """The checks of an occupancy grid's log-odds model and hit depth, for any config with the fields
    ``resolution``, ``hit_log_odds``, ``miss_log_odds``, ``min_log_odds``, ``max_log_odds``,
    ``occupied_threshold`` and ``hit_depth`` (:class:`SlamConfig`, the submap SLAM's config)."""
    require_positive("hit_log_odds", cfg.hit_log_odds)
    require_finite("miss_log_odds", cfg.miss_log_odds)
    if not cfg.miss_log_odds < 0:
        raise ConfigError("miss_log_odds", f"must be < 0 (got {cfg.miss_log_odds!r})")
    require_finite("min_log_odds", cfg.min_log_odds)
    if not cfg.min_log_odds < 0:
        raise ConfigError("min_log_odds", f"must be < 0 (got {cfg.min_log_odds!r})")
    require_positive("max_log_odds", cfg.max_log_odds)
    require_range("occupied_threshold", cfg.occupied_threshold, 51, 100)
    if _logit(cfg.occupied_threshold / 100.0 - 1e-9) > cfg.max_log_odds:
        raise ConfigError("max_log_odds", "is too low for a cell to ever reach occupied_threshold")
    require_non_negative("hit_depth", cfg.hit_depth)
    if cfg.hit_depth >= cfg.resolution:
        raise ConfigError("hit_depth", f"must be below one cell ({cfg.resolution} m)")


MAX_MAP_CELLS = 4_000_000
"""Most cells of a SLAM map [-] (4 x 3 m at 2 mm is 3 million; the arrays take about 73 bytes a cell)."""

MAX_SIGMA_CELLS = 25
"""Widest blur of the scan-matching lookups, in cells [-] (a 151 x 151 cell stencil)."""

MAX_SEARCH_POSES = 100_000
"""Most poses of the coarse scan-matching search [-] (the default searches 2541)."""

MAX_MAP_COORD_CELLS = 2**32
"""Farthest a map's edge may lie from its frame's origin, in cells [-]: there float64
positions resolve about a millionth of a cell (at 2 cm cells, 86 000 km)."""


@dataclass(frozen=True)
class SlamConfig:
    """Parameters of :class:`OccupancyGridSlam` (the slam_toolbox parameter file's role).

    Map geometry (the default covers the 3 x 2 m table with a 0.5 m margin,
    cell-aligned with ``table_occupancy_grid(0.02, 0.5)``):

    resolution: cell edge [m/cell].
    origin_x, origin_y: map-frame position of the lower-left corner of the map [m];
        finite, and the map within MAX_MAP_COORD_CELLS cells of the frame's origin.
    size_x, size_y: extent of the map along x and y [m].

    Log-odds occupancy:

    hit_log_odds: added to a cell a beam ended in [-] (0.85: p = 0.70).
    miss_log_odds: added to a cell beams crossed [-] (-0.4: p = 0.40).
    min_log_odds, max_log_odds: clamping bounds, so a cell can change its mind [-].
    occupied_threshold: occupancy (0..100) from which a cell counts as occupied,
        for matching and in the output map.
    hit_depth: a hit is recorded this far behind the measured end point, along
        the beam [m]. The end point lies on an obstacle's face; a face often
        runs along a cell boundary, and some depth puts the hit in the
        obstacle's cell instead of the free cell in front of it. More than half
        a cell (the default, 1.25 cm) also keeps the returns that the range
        noise put short of a face out of the cell in front of it, unless they
        are short by more than that (11 % of them at 1 cm sigma; 1 cm let 16 %
        through), which the free-space margin below keeps the beams that end
        at the face from clearing again; too deep (1.5 cm) and a map a little
        too large (a LiDAR reading long) loses faces to the cells behind them.

    Scan matching (slam_toolbox's correlation_search_space_* and
    coarse/fine_search_angle_* roles):

    use_scan_matching: match scans; False maps at the odometry poses (a baseline).
    coarse_linear_window: half-width of the exhaustive search in x and y [m].
    coarse_linear_step: its translation step [m].
    coarse_angular_window: half-width of the exhaustive search in yaw [rad].
    coarse_angular_step: its yaw step [rad].
    fine_linear_resolution: refinement stops halving its translation step here [m].
    fine_angular_resolution: refinement stops halving its yaw step here [rad].
    coarse_sigma: blur of the coarse lookup (about the coarse step) [m].
    fine_sigma: blur of the fine lookup [m].
    prior_linear_sigma: odometry prior's standard deviation in x and y [m].
    prior_angular_sigma: odometry prior's standard deviation in yaw [rad].
    odometry_prior_weight: score lost per unit of squared Mahalanobis distance
        (halved) from the odometry prediction; the match score itself is the
        mean lookup value over the beams, in [0, 1] [-].
    minimum_match_response: a match scoring below this is rejected and the
        odometry prediction kept [-].
    max_match_beams: beams used for the exhaustive coarse search, evenly sub-sampled (all valid
        beams are used for mapping).
    max_refine_beams: beams used for the refinement, evenly sub-sampled: more
        than the coarse search, as a young map's likelihood field is bumpy
        between sparse hits, and few beams let the pose slide along the bumps.
    min_scan_points: fewer valid beams than this and the scan is ignored
        (neither matched nor mapped).
    min_map_cells: fewer occupied cells than this and the scan is mapped at the
        odometry pose without matching (the first scans).

    Gating (slam_toolbox's minimum_travel_distance / heading):

    minimum_travel_distance: travel since the last accepted scan before the
        next one is processed [m].
    minimum_travel_heading: rotation since the last accepted scan before the
        next one is processed [rad].

    Mapping against range noise and range scale error:

    free_space_margin, free_space_margin_per_m: a beam clears the cells it
        crosses only up to this far short of its hit [m], plus this share of its
        range [m/m]: a return the noise (or a range scale error, which grows
        with the range) put beyond a face must not clear the face's cell.

    The pose-graph back end (slam_toolbox's loop closure role; needs
    use_scan_matching):

    use_loop_closure: keep a pose graph and close loops; False is the
        scan-to-map front end alone.
    node_every: accepted scans per pose-graph node.
    first_submap_nodes: nodes of the first frozen submap (1: the first scan
        alone, taken at the initial pose, so the map frame stays where the
        first scan put it).
    submap_nodes: nodes of every later frozen submap.
    max_submaps: submaps frozen at most (memory: about 16 bytes a map cell each).
    loop_linear_window, loop_linear_step, loop_angular_window, loop_angular_step:
        the exhaustive search of a node's scan in a frozen submap about the
        pose the graph predicts there [m, rad].
    loop_min_response: a loop-closure match scoring below this is dropped [-].
    loop_submaps_per_node: submaps each node is matched against (the first,
        then the others in turn).
    loop_skip_newest: the newest frozen submaps left out (they share the
        node's own drift).
    sequential_sigma_linear, sequential_sigma_angular: the uncertainty of the
        front end's pose between consecutive nodes [m, rad].
    loop_sigma_linear, loop_sigma_angular: that of a loop-closure match [m, rad]
        (robust: under a Huber kernel).
    map_rebuild_every: nodes between rebuilds of the map from the nodes' scans
        at their optimised poses (once loops have closed), and between range
        calibrations.

    Range scale calibration against the odometry (needs the pose graph): the
    scans alone cannot tell a LiDAR that reads 1 % long from a world 1 % larger,
    but the wheels can. Every map_rebuild_every nodes the graph's travel is
    compared with the odometry's, and the ranges are multiplied by the factor
    that makes them agree (the map, the graph and the submaps rescaled with it).
    The map then takes the odometry's scale, calibration errors included; an
    odometry fault that lasts (a wheel-diameter error) is indistinguishable
    from a LiDAR scale error, and range_calibration_limit bounds what it can do.

    range_calibration: calibrate; False keeps the ranges as measured.
    range_calibration_window: odometry travel per comparison window [m].
    range_calibration_min_windows: windows needed (after the outliers are
        dropped) before a correction is made.
    range_calibration_tolerance: a window whose travel ratio is off the median
        window's by more than this share is dropped (slip, kidnapping) [-].
    range_calibration_limit: the correction stays within 1 +- this [-].
    range_calibration_step: the map is rescaled only when the correction moved
        by more than this share since the last time [-].
    """

    resolution: float = 0.02
    origin_x: float = -0.5
    origin_y: float = -0.5
    size_x: float = 4.0
    size_y: float = 3.0
    hit_log_odds: float = 0.85
    miss_log_odds: float = -0.4
    min_log_odds: float = -2.0
    max_log_odds: float = 3.5
    occupied_threshold: int = 65
    hit_depth: float = 0.0125
    free_space_margin: float = 0.01
    free_space_margin_per_m: float = 0.0075
    use_scan_matching: bool = True
    coarse_linear_window: float = 0.25
    coarse_linear_step: float = 0.05
    coarse_angular_window: float = math.radians(20.0)
    coarse_angular_step: float = math.radians(2.0)
    fine_linear_resolution: float = 0.0025
    fine_angular_resolution: float = math.radians(0.1)
    coarse_sigma: float = 0.05
    fine_sigma: float = 0.02
    prior_linear_sigma: float = 0.10
    prior_angular_sigma: float = math.radians(10.0)
    odometry_prior_weight: float = 0.05
    minimum_match_response: float = 0.25
    max_match_beams: int = 120
    max_refine_beams: int = 400
    min_scan_points: int = 20
    min_map_cells: int = 20
    minimum_travel_distance: float = 0.02
    minimum_travel_heading: float = math.radians(2.0)
    use_loop_closure: bool = True
    node_every: int = 5
    submap_nodes: int = 10
    first_submap_nodes: int = 1
    max_submaps: int = 40
    loop_linear_window: float = 0.10
    loop_linear_step: float = 0.02
    loop_angular_window: float = math.radians(4.0)
    loop_angular_step: float = math.radians(1.0)
    loop_min_response: float = 0.45
    loop_submaps_per_node: int = 2
    loop_skip_newest: int = 1
    sequential_sigma_linear: float = 0.02
    sequential_sigma_angular: float = math.radians(1.0)
    loop_sigma_linear: float = 0.01
    loop_sigma_angular: float = math.radians(0.5)
    map_rebuild_every: int = 10
    range_calibration: bool = False
    range_calibration_window: float = 1.0
    range_calibration_min_windows: int = 3
    range_calibration_tolerance: float = 0.03
    range_calibration_limit: float = 0.02
    range_calibration_step: float = 0.001

    def __post_init__(self) -> None:
        require_range("resolution", self.resolution, 1e-3, 1.0, "m per cell")
        require_finite("origin_x", self.origin_x)
        require_finite("origin_y", self.origin_y)
        require_positive("size_x", self.size_x)
        require_positive("size_y", self.size_y)
        for key in ("size_x", "size_y"):
            if getattr(self, key) < 2 * self.resolution:
                raise ConfigError(key, f"must span at least two cells of {self.resolution} m")
        # positions are turned into cells as (x - origin) / resolution in float64: a map farther
        # than MAX_MAP_COORD_CELLS cells from the frame's origin no longer resolves its own cells
        for key, origin, size in (("origin_x", self.origin_x, self.size_x), ("origin_y", self.origin_y, self.size_y)):
            reach = abs(origin) + size
            if reach > MAX_MAP_COORD_CELLS * self.resolution:
                raise ConfigError(key, f"the map must lie within {MAX_MAP_COORD_CELLS:.4g} cells of "
                                       f"{self.resolution} m ({MAX_MAP_COORD_CELLS * self.resolution:.4g} m) of the "
                                       f"frame's origin, where float64 positions still resolve a cell "
                                       f"(got {key}={origin!r}, size {size!r})")
        # the map's arrays take about 73 bytes a cell, and every accepted scan rebuilds its lookups
        cells = round(self.size_x / self.resolution) * round(self.size_y / self.resolution)
        if cells > MAX_MAP_CELLS:
            raise ConfigError("size_x", f"size_x x size_y at resolution {self.resolution} m makes {cells} cells, "
                                        f"more than the {MAX_MAP_CELLS} a SLAM map may have")
        check_occupancy_model(self)
        require_non_negative("coarse_linear_window", self.coarse_linear_window)
        require_positive("coarse_linear_step", self.coarse_linear_step)
        require_non_negative("coarse_angular_window", self.coarse_angular_window)
        require_range("coarse_angular_window", self.coarse_angular_window, 0.0, math.pi)
        require_positive("coarse_angular_step", self.coarse_angular_step)
        require_positive("fine_linear_resolution", self.fine_linear_resolution)
        require_positive("fine_angular_resolution", self.fine_angular_resolution)
        if self.fine_linear_resolution > self.coarse_linear_step:
            raise ConfigError("fine_linear_resolution", "must not exceed coarse_linear_step")
        if self.fine_angular_resolution > self.coarse_angular_step:
            raise ConfigError("fine_angular_resolution", "must not exceed coarse_angular_step")
        # the refinement halves its steps down to these: 1e-5 is at most a dozen halvings
        if self.fine_linear_resolution < 1e-5:
            raise ConfigError("fine_linear_resolution", f"must be >= 1e-05 m (got {self.fine_linear_resolution!r})")
        if self.fine_angular_resolution < 1e-5:
            raise ConfigError("fine_angular_resolution", f"must be >= 1e-05 rad (got {self.fine_angular_resolution!r})")
        # the exhaustive coarse search scores every pose of its window, at every accepted scan
        n_lin = round(self.coarse_linear_window / self.coarse_linear_step)
        n_ang = round(self.coarse_angular_window / self.coarse_angular_step)
        poses = (2 * n_lin + 1) ** 2 * (2 * n_ang + 1)
        if poses > MAX_SEARCH_POSES:
            key = "coarse_angular_window" if 2 * n_ang + 1 > (2 * n_lin + 1) ** 2 else "coarse_linear_window"
            raise ConfigError(key, f"the coarse search window holds {poses} poses "
                              f"((2 x {n_lin} + 1)^2 x (2 x {n_ang} + 1)), more than {MAX_SEARCH_POSES}: "
                              f"narrow the windows or widen the steps")
        # the blur stencils span 3 sigma each way, for every occupied cell at every scan; below
        # 1 micrometre 1 / sigma^2 overflows (and a blur of a millionth of a cell is none)
        for key in ("coarse_sigma", "fine_sigma"):
            require_positive(key, getattr(self, key))
            if getattr(self, key) < 1e-6:
                raise ConfigError(key, f"must be >= 1e-06 m (got {getattr(self, key)!r})")
            if getattr(self, key) > MAX_SIGMA_CELLS * self.resolution:
                raise ConfigError(key, f"must be <= {MAX_SIGMA_CELLS} cells of {self.resolution} m "
                                       f"({MAX_SIGMA_CELLS * self.resolution:g} m) (got {getattr(self, key)!r})")
        require_positive("prior_linear_sigma", self.prior_linear_sigma)
        require_positive("prior_angular_sigma", self.prior_angular_sigma)
        require_non_negative("odometry_prior_weight", self.odometry_prior_weight)
        require_range("minimum_match_response", self.minimum_match_response, 0.0, 1.0)
        require_range("max_match_beams", self.max_match_beams, 3, 100_000)
        require_range("max_refine_beams", self.max_refine_beams, 3, 100_000)
        require_range("min_scan_points", self.min_scan_points, 1, 100_000)
        require_range("min_map_cells", self.min_map_cells, 1, 10_000_000)
        require_non_negative("minimum_travel_distance", self.minimum_travel_distance)
        require_non_negative("minimum_travel_heading", self.minimum_travel_heading)
        require_non_negative("free_space_margin", self.free_space_margin)
        require_range("free_space_margin_per_m", self.free_space_margin_per_m, 0.0, 0.5)
        require_range("node_every", self.node_every, 1, 100_000)
        require_range("submap_nodes", self.submap_nodes, 1, 100_000)
        require_range("first_submap_nodes", self.first_submap_nodes, 1, 100_000)
        require_range("max_submaps", self.max_submaps, 1, 10_000)
        require_non_negative("loop_linear_window", self.loop_linear_window)
        require_positive("loop_linear_step", self.loop_linear_step)
        require_range("loop_angular_window", self.loop_angular_window, 0.0, math.pi)
        require_positive("loop_angular_step", self.loop_angular_step)
        n_lin = round(self.loop_linear_window / self.loop_linear_step)
        n_ang = round(self.loop_angular_window / self.loop_angular_step)
        if (2 * n_lin + 1) ** 2 * (2 * n_ang + 1) > MAX_SEARCH_POSES:
            raise ConfigError("loop_linear_window", f"the loop-closure search window holds more than "
                                                    f"{MAX_SEARCH_POSES} poses: narrow it or widen its steps")
        require_range("loop_min_response", self.loop_min_response, 0.0, 1.0)
        require_range("loop_submaps_per_node", self.loop_submaps_per_node, 0, 1000)
        require_range("loop_skip_newest", self.loop_skip_newest, 0, 10_000)
        for key in ("sequential_sigma_linear", "sequential_sigma_angular", "loop_sigma_linear", "loop_sigma_angular"):
            require_positive(key, getattr(self, key))
        require_range("map_rebuild_every", self.map_rebuild_every, 1, 100_000)
        require_positive("range_calibration_window", self.range_calibration_window)
        require_range("range_calibration_min_windows", self.range_calibration_min_windows, 1, 100_000)
        require_range("range_calibration_tolerance", self.range_calibration_tolerance, 0.0, 1.0)
        require_range("range_calibration_limit", self.range_calibration_limit, 0.0, 0.5)
        require_non_negative("range_calibration_step", self.range_calibration_step)

    def map_info(self) -> MapMetaData:
        """The map's geometry, derived from resolution, origin and size."""
        return MapMetaData(
            self.resolution,
            int(round(self.size_x / self.resolution)),
            int(round(self.size_y / self.resolution)),
            Pose2D(self.origin_x, self.origin_y, 0.0),
        )


@dataclass(frozen=True)
class ScanMatch:
    """Outcome of processing one scan.

    pose: the robot's pose estimate in the map frame [m, rad];
    response: mean lookup value of the matched scan, in [0, 1] (NaN when not matched);
    matched: whether scan matching ran and its result was accepted;
    integrated: whether the scan was added to the map;
    n_points: valid beams in the scan.
    """

    pose: Pose2D
    response: float
    matched: bool
    integrated: bool
    n_points: int


# --- numba kernels -------------------------------------------------------------


@numba.njit(cache=True)
def _integrate_scan(
    log_odds, observed, hits, misses, touched, hit_sum_x, hit_sum_y, hit_count, sx, sy, ex, ey,
    ox, oy, res, l_hit, l_miss, l_min, l_max, depth, free_margin, free_margin_per_m,
):
    """Add one scan to the log-odds grid: rays from sensor (sx, sy) to end points (ex, ey) [m].

    Per cell one update per scan: a hit if at least as many beams ended in it
    as crossed it, else a miss. A beam's hit goes to the cell ``depth`` [m]
    behind its end point (the hit depth), and it clears the cells it crosses
    up to ``free_margin`` [m] plus ``free_margin_per_m`` [m/m] of its range
    short of that point (the cell where that stretch begins excluded, as the
    end cell of any walk), so that a return the noise or a range scale error
    put beyond a face does not clear the face's cell. The end point itself (not
    pushed) is added to the hit cell's running sum of hit positions [cell
    units], whose mean is where the obstacle's face lies: the matcher scores
    unpushed end points against those means. Returns the number of cells
    updated.
    """
    height, width = log_odds.shape
    gx0 = (sx - ox) / res
    gy0 = (sy - oy) / res
    # every ray is clipped to the grid (plus a margin) before it is walked, so one buffer
    # of the clipped walk's size serves a sensor anywhere, however far off the grid
    cap = ray_buffer_size(width, height)
    buf_x = np.empty(cap, dtype=np.int64)
    buf_y = np.empty(cap, dtype=np.int64)
    n_touched = 0
    if not (math.isfinite(gx0) and math.isfinite(gy0)):
        return 0
    for b in range(ex.shape[0]):
        rx = (ex[b] - ox) / res
        ry = (ey[b] - oy) / res
        if not (math.isfinite(rx) and math.isfinite(ry)):
            continue
        length = math.hypot(rx - gx0, ry - gy0)
        # the hit's cell lies hit_depth behind the end point; the beam clears up to free_margin short of that
        f_hit = 1.0 + depth / (res * length) if length > 0.0 else 1.0
        gx1 = gx0 + f_hit * (rx - gx0)
        gy1 = gy0 + f_hit * (ry - gy0)
        # the beam is walked up to its margin short of the hit [cells along the beam]
        reach = length + (depth - free_margin) / res - free_margin_per_m * length
        n = 0
        if reach > 0.0 and length > 0.0:
            f = reach / length
            n = walk_ray_clipped(gx0, gy0, gx0 + f * (rx - gx0), gy0 + f * (ry - gy0), width, height, buf_x, buf_y)
        for k in range(n):
            cx = buf_x[k]
            cy = buf_y[k]
            if 0 <= cx < width and 0 <= cy < height:
                idx = cy * width + cx
                if hits[idx] == 0 and misses[idx] == 0:
                    touched[n_touched] = idx
                    n_touched += 1
                misses[idx] += 1
        # the end point's cell, range-checked before its index is taken (int() of a
        # coordinate far off the grid would overflow); int() is floor() here, as gx1 >= 0
        if 0.0 <= gx1 < width and 0.0 <= gy1 < height:
            cx = int(gx1)
            cy = int(gy1)
            idx = cy * width + cx
            if hits[idx] == 0 and misses[idx] == 0:
                touched[n_touched] = idx
                n_touched += 1
            hits[idx] += 1
            hit_sum_x[idx] += rx
            hit_sum_y[idx] += ry
            hit_count[idx] += 1
    flat = log_odds.reshape(-1)
    seen = observed.reshape(-1)
    for k in range(n_touched):
        idx = touched[k]
        if hits[idx] >= misses[idx]:
            v = flat[idx] + l_hit
        else:
            v = flat[idx] + l_miss
        flat[idx] = min(max(v, l_min), l_max)
        seen[idx] = 1
        hits[idx] = 0
        misses[idx] = 0
    return n_touched


@numba.njit(cache=True)
def _build_lookup(log_odds, l_occupied, kernel, out):
    """``out`` = the sum of the kernel over occupied cells, clipped to 1 (a blurred hit map).

    Returns the number of occupied cells.
    """
    height, width = log_odds.shape
    r = kernel.shape[0] // 2
    out[:, :] = 0.0
    count = 0
    for iy in range(height):
        for ix in range(width):
            if log_odds[iy, ix] < l_occupied:
                continue
            count += 1
            for ky in range(-r, r + 1):
                y = iy + ky
                if y < 0 or y >= height:
                    continue
                for kx in range(-r, r + 1):
                    x = ix + kx
                    if x < 0 or x >= width:
                        continue
                    out[y, x] += kernel[ky + r, kx + r]
    for iy in range(height):
        for ix in range(width):
            if out[iy, ix] > 1.0:
                out[iy, ix] = 1.0
    return count


@numba.njit(cache=True)
def _build_centroid_field(log_odds, l_occupied, hit_sum_x, hit_sum_y, hit_count, inv_two_var, r, out):
    """``out`` = max over occupied cells of a exp(-d^2 / 2 sigma^2), d from the cell's mean hit.

    A likelihood field whose peaks sit where the beams actually ended, to
    within a fraction of a cell, rather than at cell centres; an occupied cell
    without recorded hits (inside a loaded map's walls) adds nothing. The
    amplitude ``a`` is the cell's hit count over the largest hit count of the
    occupied cells of its 3 x 3 neighbourhood (itself included): range noise
    spreads a face's hits over the cells in front of and behind it, and at
    full amplitude the fainter cells beside the face would widen its peak into
    a plateau reaching towards them (behind the face, where the hit depth puts
    the long returns), and the matcher would settle in the middle of it,
    drawing the robot towards the walls and the map larger than it is.
    ``inv_two_var`` is 1 / (2 sigma^2) in cell units, ``r`` the stencil radius
    [cells].
    """
    height, width = log_odds.shape
    out[:, :] = 0.0
    for iy in range(height):
        for ix in range(width):
            if log_odds[iy, ix] < l_occupied:
                continue
            idx = iy * width + ix
            count = hit_count[idx]
            if count <= 0:
                continue  # no face recorded (inside a loaded map's walls)
            peak = count
            for y in range(max(iy - 1, 0), min(iy + 2, height)):
                for x in range(max(ix - 1, 0), min(ix + 2, width)):
                    other = hit_count[y * width + x]
                    if other > peak and log_odds[y, x] >= l_occupied:
                        peak = other
            amplitude = count / peak
            mx = hit_sum_x[idx] / count
            my = hit_sum_y[idx] / count
            for y in range(max(iy - r, 0), min(iy + r + 1, height)):
                dy = y + 0.5 - my
                for x in range(max(ix - r, 0), min(ix + r + 1, width)):
                    dx = x + 0.5 - mx
                    v = amplitude * math.exp(-(dx * dx + dy * dy) * inv_two_var)
                    if v > out[y, x]:
                        out[y, x] = v


@numba.njit(cache=True)
def _prior_penalty(dx, dy, dth, inv_var_lin, inv_var_ang, weight):
    return 0.5 * weight * ((dx * dx + dy * dy) * inv_var_lin + dth * dth * inv_var_ang)


@numba.njit(cache=True)
def _coarse_search(
    lookup, ox, oy, res, px, py, x0, y0, th0, n_lin, lin_step, n_ang, ang_step,
    inv_var_lin, inv_var_ang, weight,
):
    """Exhaustive search of the window about (x0, y0, th0), nearest-cell lookups.

    Returns (x, y, theta, score, response) of the best candidate.
    """
    height, width = lookup.shape
    n = px.shape[0]
    inv_res = 1.0 / res
    gx = np.empty(n)
    gy = np.empty(n)
    best = -np.inf
    bx, by, bth, bresp = x0, y0, th0, 0.0
    for a in range(-n_ang, n_ang + 1):
        th = th0 + a * ang_step
        c = math.cos(th)
        s = math.sin(th)
        for k in range(n):
            gx[k] = (c * px[k] - s * py[k] - ox) * inv_res
            gy[k] = (s * px[k] + c * py[k] - oy) * inv_res
        for i in range(-n_lin, n_lin + 1):
            x = x0 + i * lin_step
            sx = x * inv_res
            for j in range(-n_lin, n_lin + 1):
                y = y0 + j * lin_step
                sy = y * inv_res
                total = 0.0
                for k in range(n):
                    # range-checked before the index is taken: int() of a point far off the
                    # grid would overflow; on the grid int() is floor()
                    u = gx[k] + sx
                    v = gy[k] + sy
                    if 0.0 <= u < width and 0.0 <= v < height:
                        total += lookup[int(v), int(u)]
                resp = total / n
                score = resp - _prior_penalty(
                    i * lin_step, j * lin_step, a * ang_step, inv_var_lin, inv_var_ang, weight
                )
                if score > best:
                    best = score
                    bx, by, bth, bresp = x, y, th, resp
    return bx, by, bth, best, bresp


@numba.njit(cache=True)
def _bilinear_response(lookup, ox, oy, res, px, py, x, y, th):
    """Mean bilinear lookup value of the robot-frame points placed at pose (x, y, th)."""
    height, width = lookup.shape
    c = math.cos(th)
    s = math.sin(th)
    inv_res = 1.0 / res
    total = 0.0
    n = px.shape[0]
    for k in range(n):
        u = (x + c * px[k] - s * py[k] - ox) * inv_res - 0.5
        v = (y + s * px[k] + c * py[k] - oy) * inv_res - 0.5
        if not (-1.0 <= u < width and -1.0 <= v < height):
            continue  # no lookup cell within reach (and floor() of such a u could overflow)
        i0 = int(math.floor(u))
        j0 = int(math.floor(v))
        fu = u - i0
        fv = v - j0
        acc = 0.0
        if 0 <= j0 < height:
            if 0 <= i0 < width:
                acc += (1.0 - fu) * (1.0 - fv) * lookup[j0, i0]
            if 0 <= i0 + 1 < width:
                acc += fu * (1.0 - fv) * lookup[j0, i0 + 1]
        if 0 <= j0 + 1 < height:
            if 0 <= i0 < width:
                acc += (1.0 - fu) * fv * lookup[j0 + 1, i0]
            if 0 <= i0 + 1 < width:
                acc += fu * fv * lookup[j0 + 1, i0 + 1]
        total += acc
    return total / n


@numba.njit(cache=True)
def _refine(
    lookup, ox, oy, res, px, py, x, y, th, xp, yp, thp, lin_step, ang_step,
    lin_min, ang_min, inv_var_lin, inv_var_ang, weight, max_iter,
):
    """Hill-climb over the 27 neighbours of the pose, halving the steps down to the minimum.

    (xp, yp, thp) is the odometry prediction the prior is centred on.
    Returns (x, y, theta, score, response).
    """
    resp = _bilinear_response(lookup, ox, oy, res, px, py, x, y, th)
    best = resp - _prior_penalty(x - xp, y - yp, th - thp, inv_var_lin, inv_var_ang, weight)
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
                        r = _bilinear_response(lookup, ox, oy, res, px, py, u, v, t)
                        sc = r - _prior_penalty(u - xp, v - yp, t - thp, inv_var_lin, inv_var_ang, weight)
                        if sc > best:
                            best = sc
                            resp = r
                            x, y, th = u, v, t
                            moved = True
            if not moved:
                break
        if lin_step <= lin_min and ang_step <= ang_min:
            break
    return x, y, th, best, resp


# --- the SLAM node -------------------------------------------------------------


class OccupancyGridSlam:
    """Online 2D SLAM: a log-odds occupancy grid and scan-matched poses in the map frame.

    ``update(odom_pose, scan)`` takes the odometry pose (odom frame) and the
    scan taken there and returns the pose estimate in the map frame. The map
    frame is fixed by ``initial_pose``: the first odometry pose is taken to be
    at ``initial_pose`` in the map (by default the map and odom frames
    coincide at the start). An ``initial_map`` continues mapping on a saved
    map; its geometry replaces the config's resolution, origin and size.
    """

    def __init__(
        self,
        config: SlamConfig | None = None,
        initial_pose: Pose2D | None = None,
        initial_map: OccupancyGrid | None = None,
    ) -> None:
        if initial_pose is not None and not _is_finite_pose(initial_pose):
            raise ValueError(f"initial pose must be finite (got {initial_pose!r})")
        self.config = config or SlamConfig()
        cfg = self.config
        self.info = initial_map.info if initial_map is not None else cfg.map_info()
        h, w = self.info.height, self.info.width
        self._log_odds = np.zeros((h, w), dtype=np.float64)
        self._observed = np.zeros((h, w), dtype=np.uint8)
        self._hits = np.zeros(h * w, dtype=np.int32)
        self._misses = np.zeros(h * w, dtype=np.int32)
        self._touched = np.empty(h * w, dtype=np.int64)
        self._hit_sum_x = np.zeros(h * w, dtype=np.float64)
        self._hit_sum_y = np.zeros(h * w, dtype=np.float64)
        self._hit_count = np.zeros(h * w, dtype=np.float64)
        self._lookup_coarse = np.zeros((h, w), dtype=np.float64)
        self._lookup_fine = np.zeros((h, w), dtype=np.float64)
        self._kernel_coarse = _gaussian_kernel(cfg.coarse_sigma, self.info.resolution)
        self._l_occupied = _logit(cfg.occupied_threshold / 100.0)
        self._occupied_cells = 0
        if initial_map is not None:
            self._load_grid(initial_map)
        self._initial_pose = initial_pose
        self._map_from_odom: Pose2D | None = None
        self._pose = Pose2D() if initial_pose is None else initial_pose
        self._last_accepted_odom: Pose2D | None = None
        self.last_match: ScanMatch | None = None
        self.n_integrated = 0
        # the back end: pose-graph nodes (every node_every accepted scans), frozen submaps
        self.graph = PoseGraph()
        self._nodes: list[_Node] = []
        self._submaps: list[_Submap] = []
        self._since_node = 0
        self._submap_start = 0
        self._seq_info = information_matrix(cfg.sequential_sigma_linear, cfg.sequential_sigma_angular)
        self._loop_info = information_matrix(cfg.loop_sigma_linear, cfg.loop_sigma_angular)
        self.n_loop_closures = 0
        self.n_map_rebuilds = 0
        self._range_correction = 1.0
        self.n_range_calibrations = 0

    # --- outputs ---
    @property
    def pose(self) -> Pose2D:
        """The latest pose estimate of the robot in the map frame [m, rad]."""
        return self._pose

    @property
    def map_to_odom(self) -> Pose2D:
        """The odom frame's pose in the map frame (the map -> odom transform) [m, rad]."""
        return self._map_from_odom or Pose2D()

    def occupancy_grid(self) -> OccupancyGrid:
        """The current map: -1 never observed, else round(100 p) of the cell's occupancy."""
        with np.errstate(over="ignore"):
            p = 1.0 / (1.0 + np.exp(-self._log_odds))
        data = np.round(100.0 * p).astype(np.int8)
        data[self._observed == 0] = UNKNOWN
        return OccupancyGrid(self.info, data)

    def log_odds(self) -> np.ndarray:
        """A copy of the log-odds grid [-], indexed ``[iy, ix]``."""
        return self._log_odds.copy()

    def save_map(self, yaml_path: str | Path) -> Path:
        """Write the map in the map_server format (the /slam_toolbox/save_map role); returns the YAML path.

        Cells at or above occupied_threshold are written occupied, cells below
        map_io's free threshold free, the rest unknown.
        """
        return map_io.save_map(
            self.occupancy_grid(), yaml_path, occupied_thresh=self.config.occupied_threshold / 100.0
        )

    @classmethod
    def from_map_file(
        cls, yaml_path: str | Path, config: SlamConfig | None = None, initial_pose: Pose2D | None = None
    ) -> "OccupancyGridSlam":
        """A SLAM instance that continues mapping on a map_server map (YAML + PGM)."""
        return cls(config, initial_pose, initial_map=map_io.load_map(yaml_path))

    # --- processing ---
    def update(self, odom_pose: Pose2D, scan: LaserScan) -> Pose2D:
        """Process one scan taken at ``odom_pose`` (odom frame); returns the map-frame pose estimate."""
        return self.process(odom_pose, scan).pose

    def process(self, odom_pose: Pose2D, scan: LaserScan) -> ScanMatch:
        """As :meth:`update`, but reports whether the scan was matched and mapped."""
        if not _is_finite_pose(odom_pose):
            raise ValueError(f"odometry pose must be finite (got {odom_pose!r})")
        if not _is_finite_pose(scan.sensor_pose):
            raise ValueError(f"the scan's sensor pose must be finite (got {scan.sensor_pose!r})")
        cfg = self.config
        map_from_odom = self._map_from_odom
        if map_from_odom is None:
            start = odom_pose if self._initial_pose is None else self._initial_pose
            map_from_odom = start.compose(odom_pose.inverse())
        predicted = map_from_odom.compose(odom_pose)
        if not (_is_finite_pose(map_from_odom) and _is_finite_pose(predicted)):
            raise ValueError(f"the map-frame pose of odometry pose {odom_pose!r} overflows (got {predicted!r})")
        self._map_from_odom = map_from_odom
        self._pose = predicted
        raw_points = scan.points_robot()
        n_points = len(raw_points)
        points = _scale_ranges(raw_points, scan.sensor_pose, self._range_correction)
        skipped = ScanMatch(predicted, math.nan, False, False, n_points)
        if self._last_accepted_odom is not None:
            moved = odom_pose.relative_to(self._last_accepted_odom)
            if (
                math.hypot(moved.x, moved.y) < cfg.minimum_travel_distance
                and abs(moved.theta) < cfg.minimum_travel_heading
            ):
                self.last_match = skipped
                return skipped
        if n_points < cfg.min_scan_points:
            _log.debug("scan with %d valid beams ignored (min_scan_points=%d)", n_points, cfg.min_scan_points)
            self.last_match = skipped
            return skipped
        pose, response, matched = predicted, math.nan, False
        if cfg.use_scan_matching and self._occupied_cells >= cfg.min_map_cells:
            pose, response = self._match(points, predicted)
            if response >= cfg.minimum_match_response:
                matched = True
            else:
                _log.debug("match rejected: response %.3f below %.3f", response, cfg.minimum_match_response)
                pose = predicted
        self._integrate(points, pose, scan.sensor_pose)
        self._map_from_odom = pose.compose(odom_pose.inverse())
        self._pose = pose
        self._last_accepted_odom = odom_pose
        self.n_integrated += 1
        if cfg.use_loop_closure and cfg.use_scan_matching:
            self._since_node += 1
            if not self._nodes or self._since_node >= cfg.node_every:
                self._since_node = 0
                pose = self._add_node(raw_points, pose, odom_pose, scan.sensor_pose)
        result = ScanMatch(pose, response, matched, True, n_points)
        self.last_match = result
        return result

    # --- the back end: pose graph, frozen submaps, loop closure ---
    def _add_node(self, raw_points: np.ndarray, pose: Pose2D, odom_pose: Pose2D, sensor_pose: Pose2D) -> Pose2D:
        """A pose-graph node at ``pose`` (``raw_points``: the scan's end points as measured, before the
        range correction), its loop closures, the optimisation, the range calibration; returns the
        corrected pose."""
        cfg = self.config
        graph = self.graph
        n = graph.add_node(pose)
        self._nodes.append(_Node(np.ascontiguousarray(raw_points), sensor_pose, odom_pose))
        points_robot = self._node_points(n)
        if n > 0:
            graph.add_edge(n - 1, n, pose.relative_to(graph.pose(n - 1)), self._seq_info)
        closed = 0
        for submap in self._loop_candidates(n):
            # where the node lies in the frozen submap's own map, from its anchor's current pose
            predicted = submap.anchor_pose.compose(pose.relative_to(graph.pose(submap.anchor)))
            matched, response = self._match_submap(points_robot, predicted, submap)
            if response >= cfg.loop_min_response:
                graph.add_edge(submap.anchor, n, matched.relative_to(submap.anchor_pose), self._loop_info,
                               robust=True)
                closed += 1
        if closed:
            self.n_loop_closures += closed
            graph.optimize(max_iterations=10)
            pose = graph.pose(n)
            self._map_from_odom = pose.compose(odom_pose.inverse())
            self._pose = pose
        start = self._submap_start
        if n + 1 - start >= (cfg.first_submap_nodes if start == 0 else cfg.submap_nodes) \
                and len(self._submaps) < cfg.max_submaps:
            self._submaps.append(self._freeze_submap(range(start, n + 1)))
            self._submap_start = n + 1
        if (n + 1) % cfg.map_rebuild_every == 0:
            correction = self._calibrated_range_correction() if cfg.range_calibration else None
            if correction is not None and abs(correction / self._range_correction - 1.0) > cfg.range_calibration_step:
                pose = self._apply_range_correction(correction, odom_pose)
            elif self.n_loop_closures:
                self.rebuild_map()
        return pose

    # --- range scale calibration against the odometry ---
    @property
    def range_correction(self) -> float:
        """The factor every range is multiplied by before matching and mapping [-]: 1 / the LiDAR's range
        scale as measured against the odometry (1.0 until calibrated, or with range_calibration off)."""
        return self._range_correction

    def _node_points(self, k: int) -> np.ndarray:
        """Node ``k``'s end points in the robot frame with the current range correction [m]."""
        node = self._nodes[k]
        return _scale_ranges(node.points_robot, node.sensor_pose, self._range_correction)

    def _calibrated_range_correction(self) -> float | None:
        """The range correction that makes the graph's travel agree with the odometry's, or None while
        there is too little travel to tell.

        The nodes' steps are grouped into windows of at least range_calibration_window of odometry
        travel; a window's ratio is the graph's travel over the odometry's. Windows off the median ratio
        by more than range_calibration_tolerance (wheel slip, a kidnapping, a bad match) are dropped;
        the kept windows' total graph travel over their total odometry travel is the map's scale in
        odometry metres, and the correction that undoes it is bounded by range_calibration_limit.
        """
        cfg = self.config
        n = len(self._nodes)
        if n < 3:
            return None
        odo = np.array([(nd.odom_pose.x, nd.odom_pose.y) for nd in self._nodes])
        xy = self.graph.poses()[:, :2]
        d_odo = np.hypot(*np.diff(odo, axis=0).T)
        d_map = np.hypot(*np.diff(xy, axis=0).T)
        # windows of consecutive steps, each with at least range_calibration_window of odometry travel
        ends = np.searchsorted(np.cumsum(d_odo), cfg.range_calibration_window * np.arange(1, n))
        ends = np.unique(ends[ends < len(d_odo)]) + 1
        if len(ends) < cfg.range_calibration_min_windows:
            return None
        starts = np.concatenate(([0], ends[:-1]))
        c_odo, c_map = np.concatenate(([0.0], np.cumsum(d_odo))), np.concatenate(([0.0], np.cumsum(d_map)))
        w_odo, w_map = c_odo[ends] - c_odo[starts], c_map[ends] - c_map[starts]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = w_map / w_odo
        finite = np.isfinite(ratio) & (ratio > 0)
        if np.count_nonzero(finite) < cfg.range_calibration_min_windows:
            return None
        keep = finite & (np.abs(ratio / np.median(ratio[finite]) - 1.0) <= cfg.range_calibration_tolerance)
        if np.count_nonzero(keep) < cfg.range_calibration_min_windows:
            return None
        scale = float(w_map[keep].sum() / w_odo[keep].sum())
        limit = cfg.range_calibration_limit
        return min(max(self._range_correction / scale, 1.0 - limit), 1.0 + limit)

    def _apply_range_correction(self, correction: float, odom_pose: Pose2D) -> Pose2D:
        """Scale the whole estimate to a new range correction: the graph (its node positions about the
        first node, its edges' translations), the frozen submaps (rendered again at the scaled poses)
        and the map (rebuilt); returns the latest pose, scaled likewise."""
        factor = correction / self._range_correction
        self._range_correction = correction
        anchor = self.graph.pose(0)
        self.graph.scale(factor, anchor.x, anchor.y)
        self._submaps = [self._freeze_submap(sm.node_ids) for sm in self._submaps]
        self.rebuild_map()
        p = self._pose
        pose = Pose2D(anchor.x + factor * (p.x - anchor.x), anchor.y + factor * (p.y - anchor.y), p.theta)
        self._pose = pose
        self._map_from_odom = pose.compose(odom_pose.inverse())
        self.n_range_calibrations += 1
        return pose

    def _loop_candidates(self, n: int) -> list["_Submap"]:
        """The frozen submaps node ``n`` is matched against: the oldest, then the others in turn."""
        cfg = self.config
        usable = self._submaps[: max(0, len(self._submaps) - cfg.loop_skip_newest)]
        if not usable or cfg.loop_submaps_per_node == 0:
            return []
        picked = [usable[0]]
        rest = usable[1:]
        for k in range(min(len(rest), cfg.loop_submaps_per_node - 1)):
            picked.append(rest[(n * (cfg.loop_submaps_per_node - 1) + k) % len(rest)])
        return picked

    def _match_submap(self, points_robot: np.ndarray, predicted: Pose2D, submap: "_Submap") -> tuple[Pose2D, float]:
        """Correlative match of the scan against a frozen submap, about ``predicted`` (its map coordinates)."""
        cfg = self.config
        return _correlative_match(cfg, points_robot, predicted, submap.lookup_coarse, submap.lookup_fine, self.info,
                                  cfg.loop_linear_window, cfg.loop_linear_step,
                                  cfg.loop_angular_window, cfg.loop_angular_step)

    def _render(self, node_ids) -> tuple[np.ndarray, ...]:
        """The nodes' scans integrated at their graph poses into fresh layers:
        (log_odds, observed, hit_sum_x, hit_sum_y, hit_count)."""
        cfg = self.config
        h, w = self.info.height, self.info.width
        log_odds = np.zeros((h, w))
        observed = np.zeros((h, w), dtype=np.uint8)
        hit_sum_x, hit_sum_y, hit_count = np.zeros(h * w), np.zeros(h * w), np.zeros(h * w)
        o = self.info.origin
        for k in node_ids:
            node = self._nodes[k]
            pose = self.graph.pose(k)
            sensor = pose.compose(node.sensor_pose)
            ends = _points_to_map(self._node_points(k), pose)
            _integrate_scan(
                log_odds, observed, self._hits, self._misses, self._touched, hit_sum_x, hit_sum_y, hit_count,
                sensor.x, sensor.y, np.ascontiguousarray(ends[:, 0]), np.ascontiguousarray(ends[:, 1]),
                o.x, o.y, self.info.resolution,
                cfg.hit_log_odds, cfg.miss_log_odds, cfg.min_log_odds, cfg.max_log_odds, cfg.hit_depth,
                cfg.free_space_margin, cfg.free_space_margin_per_m,
            )
        return log_odds, observed, hit_sum_x, hit_sum_y, hit_count

    def _freeze_submap(self, node_ids) -> "_Submap":
        cfg = self.config
        node_ids = list(node_ids)
        log_odds, _, hx, hy, hc = self._render(node_ids)
        coarse = np.zeros_like(log_odds)
        fine = np.zeros_like(log_odds)
        _build_lookup(log_odds, self._l_occupied, self._kernel_coarse, coarse)
        res = self.info.resolution
        _build_centroid_field(log_odds, self._l_occupied, hx, hy, hc, 0.5 * (res / cfg.fine_sigma) ** 2,
                              max(1, int(math.ceil(3.0 * cfg.fine_sigma / res))), fine)
        return _Submap(node_ids[0], self.graph.pose(node_ids[0]), coarse, fine, tuple(node_ids))

    def rebuild_map(self) -> None:
        """Replace the map by the pose-graph nodes' scans integrated at their optimised poses."""
        if not self._nodes:
            return
        log_odds, observed, hx, hy, hc = self._render(range(len(self._nodes)))
        self._log_odds[:] = log_odds
        self._observed[:] = observed
        self._hit_sum_x[:] = hx
        self._hit_sum_y[:] = hy
        self._hit_count[:] = hc
        self._rebuild_lookups()
        self.n_map_rebuilds += 1

    # --- steps (overridable, e.g. by a reference implementation) ---
    def _match(self, points_robot: np.ndarray, predicted: Pose2D) -> tuple[Pose2D, float]:
        """Coarse-to-fine correlative match about ``predicted``; returns (pose, response)."""
        cfg = self.config
        return _correlative_match(cfg, points_robot, predicted, self._lookup_coarse, self._lookup_fine, self.info,
                                  cfg.coarse_linear_window, cfg.coarse_linear_step,
                                  cfg.coarse_angular_window, cfg.coarse_angular_step)

    def _integrate(self, points_robot: np.ndarray, pose: Pose2D, sensor_pose: Pose2D) -> None:
        """Trace beams from the sensor at ``pose`` to the (hit-depth pushed) end points; rebuild lookups."""
        cfg = self.config
        sensor = pose.compose(sensor_pose)
        if not _is_finite_pose(sensor):
            raise ValueError(f"sensor pose must be finite (got {sensor!r} from robot pose {pose!r})")
        ends = _points_to_map(points_robot, pose)
        o = self.info.origin
        _integrate_scan(
            self._log_odds, self._observed, self._hits, self._misses, self._touched,
            self._hit_sum_x, self._hit_sum_y, self._hit_count, sensor.x, sensor.y, np.ascontiguousarray(ends[:, 0]), np.ascontiguousarray(ends[:, 1]),
            o.x, o.y, self.info.resolution,
            cfg.hit_log_odds, cfg.miss_log_odds, cfg.min_log_odds, cfg.max_log_odds, cfg.hit_depth,
            cfg.free_space_margin, cfg.free_space_margin_per_m,
        )
        self._rebuild_lookups()

    def _rebuild_lookups(self) -> None:
        self._occupied_cells = _build_lookup(
            self._log_odds, self._l_occupied, self._kernel_coarse, self._lookup_coarse
        )
        res = self.info.resolution
        _build_centroid_field(
            self._log_odds, self._l_occupied, self._hit_sum_x, self._hit_sum_y, self._hit_count,
            0.5 * (res / self.config.fine_sigma) ** 2, max(1, int(math.ceil(3.0 * self.config.fine_sigma / res))),
            self._lookup_fine,
        )

    def _load_grid(self, grid: OccupancyGrid) -> None:
        cfg = self.config
        data = grid.data.astype(np.float64)
        known = grid.data >= 0
        p = np.clip(data / 100.0, 1e-6, 1.0 - 1e-6)
        lo = np.log(p / (1.0 - p))
        self._log_odds[:] = np.where(known, np.clip(lo, cfg.min_log_odds, cfg.max_log_odds), 0.0)
        self._observed[:] = known
        # a loaded map keeps no hits: an occupied cell next to a free one gets one on its edges
        # towards its free neighbours, where the measured end points the matcher scores lie
        occupied = self._log_odds >= self._l_occupied
        free = known & ~occupied
        pad = np.pad(free, 1)
        toward_x = pad[1:-1, 2:].astype(np.float64) - pad[1:-1, :-2]
        toward_y = pad[2:, 1:-1].astype(np.float64) - pad[:-2, 1:-1]
        face = occupied & (pad[1:-1, 2:] | pad[1:-1, :-2] | pad[2:, 1:-1] | pad[:-2, 1:-1])
        iy, ix = np.nonzero(face)
        idx = iy * self.info.width + ix
        self._hit_sum_x[idx] = ix + 0.5 + 0.5 * toward_x[iy, ix]
        self._hit_sum_y[idx] = iy + 0.5 + 0.5 * toward_y[iy, ix]
        self._hit_count[idx] = 1.0
        self._rebuild_lookups()


# --- helpers and metrics ---------------------------------------------------------


@dataclass(frozen=True)
class _Node:
    """What a pose-graph node keeps of its scan: the end points in the robot frame as measured
    (before the range correction) [m], the sensor's pose on the robot and the odometry pose it was
    taken at."""

    points_robot: np.ndarray
    sensor_pose: Pose2D
    odom_pose: Pose2D


@dataclass(frozen=True)
class _Submap:
    """A frozen stretch of the map: the scans of consecutive nodes integrated at the poses they had
    when it was frozen, its matching lookups, and its anchor node and that node's pose then."""

    anchor: int
    anchor_pose: Pose2D
    lookup_coarse: np.ndarray
    lookup_fine: np.ndarray
    node_ids: tuple[int, ...]


def _is_finite_pose(p: Pose2D) -> bool:
    return math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.theta)


def _gaussian_kernel(sigma: float, resolution: float) -> np.ndarray:
    """exp(-d^2 / 2 sigma^2) on a (2r+1)^2 cell stencil, r = ceil(3 sigma / resolution)."""
    r = max(1, int(math.ceil(3.0 * sigma / resolution)))
    k = np.arange(-r, r + 1) * resolution
    g = np.exp(-0.5 * k**2 / sigma**2)
    # scaled so that a straight wall one cell thick peaks at 1 along its centre line
    return np.outer(g, g) / g.sum()


def _subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``points``, evenly spaced in scan order."""
    n = len(points)
    if n <= max_points:
        return points
    idx = np.floor(np.arange(max_points) * (n / max_points)).astype(np.int64)
    return points[idx]


def _push_away(points_robot: np.ndarray, sensor_pose: Pose2D, depth: float) -> np.ndarray:
    """The points moved ``depth`` [m] further from the sensor along their beams."""
    if depth <= 0 or len(points_robot) == 0:
        return points_robot
    d = points_robot - (sensor_pose.x, sensor_pose.y)
    norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    return points_robot + d * (depth / norm)[:, None]


def _scale_ranges(points_robot: np.ndarray, sensor_pose: Pose2D, factor: float) -> np.ndarray:
    """The points with their ranges from the sensor multiplied by ``factor``."""
    if factor == 1.0 or len(points_robot) == 0:
        return points_robot
    out = np.empty_like(points_robot)
    out[:, 0] = sensor_pose.x + factor * (points_robot[:, 0] - sensor_pose.x)
    out[:, 1] = sensor_pose.y + factor * (points_robot[:, 1] - sensor_pose.y)
    return out


def _points_to_map(points_robot: np.ndarray, pose: Pose2D) -> np.ndarray:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = np.empty_like(points_robot)
    out[:, 0] = pose.x + c * points_robot[:, 0] - s * points_robot[:, 1]
    out[:, 1] = pose.y + s * points_robot[:, 0] + c * points_robot[:, 1]
    return out


def visible_obstacle_mask(reference: OccupancyGrid, occupied_threshold: int = 65) -> np.ndarray:
    """Occupied cells of ``reference`` that touch (4-neighbourhood) a free cell: the faces a LiDAR can see."""
    occupied = reference.occupied_mask(occupied_threshold)
    free = ~occupied & (reference.data >= 0)
    touches = ndimage.binary_dilation(free, structure=ndimage.generate_binary_structure(2, 1))
    return occupied & touches


def occupancy_iou(
    estimate: OccupancyGrid,
    reference: OccupancyGrid,
    occupied_threshold: int = 65,
    observable_only: bool = True,
) -> float:
    """Intersection over union of the occupied cells of two maps on the same grid [-].

    With ``observable_only`` the reference's occupied cells count only where a
    sensor could reveal them: its visible faces (:func:`visible_obstacle_mask`)
    and any other truly occupied cell the estimate has observed (the inside of
    a wall a beam reached). Interiors no beam reached are left out, so a
    perfect map of what the LiDAR can see scores 1. Two maps without any
    occupied cell agree (1.0).
    """
    if estimate.info != reference.info:
        raise ValueError(
            f"maps must share resolution, size and origin (got {estimate.info} and {reference.info})"
        )
    est = estimate.occupied_mask(occupied_threshold)
    ref = reference.occupied_mask(occupied_threshold)
    if observable_only:
        ref = visible_obstacle_mask(reference, occupied_threshold) | (ref & (estimate.data >= 0))
    union = int(np.count_nonzero(est | ref))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(est & ref)) / union


def _correlative_match(cfg: "SlamConfig", points_robot: np.ndarray, predicted: Pose2D, lookup_coarse: np.ndarray,
                       lookup_fine: np.ndarray, info, linear_window: float, linear_step: float,
                       angular_window: float, angular_step: float) -> tuple[Pose2D, float]:
    """Coarse-to-fine correlative match of the scan's points (robot frame) against a map's lookup grids
    about ``predicted``: an exhaustive search of the coarse grid over the window, then a refinement
    on the fine grid, both weighted by the odometry prior; returns (pose, response)."""
    pts = _subsample(points_robot, cfg.max_match_beams)
    px = np.ascontiguousarray(pts[:, 0])
    py = np.ascontiguousarray(pts[:, 1])
    o = info.origin
    res = info.resolution
    inv_var_lin = 1.0 / cfg.prior_linear_sigma**2
    inv_var_ang = 1.0 / cfg.prior_angular_sigma**2
    n_lin = int(round(linear_window / linear_step))
    n_ang = int(round(angular_window / angular_step))
    x, y, th, _, _ = _coarse_search(
        lookup_coarse, o.x, o.y, res, px, py, predicted.x, predicted.y, predicted.theta,
        n_lin, linear_step, n_ang, angular_step,
        inv_var_lin, inv_var_ang, cfg.odometry_prior_weight,
    )
    fine_pts = _subsample(points_robot, cfg.max_refine_beams)
    px = np.ascontiguousarray(fine_pts[:, 0])
    py = np.ascontiguousarray(fine_pts[:, 1])
    x, y, th, _, response = _refine(
        lookup_fine, o.x, o.y, res, px, py, x, y, th,
        predicted.x, predicted.y, predicted.theta,
        linear_step, angular_step,
        cfg.fine_linear_resolution, cfg.fine_angular_resolution,
        inv_var_lin, inv_var_ang, cfg.odometry_prior_weight, 8,
    )
    return Pose2D(x, y, wrap_angle(th)), float(response)
