"""Occupancy-grid SLAM: ray traversal, log-odds updates, mapping a corridor and the table, tracking,
degenerate scans, sensors far off the map, map_server round trip, the map-quality metric and config
validation."""

import math
import subprocess
import sys
import textwrap
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from benchmarks.support.table_sim import LidarModel, OdometryNoise, TourSample, reverse_loop_tour, scripted_tour
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.config import ConfigError
from nav_core.geometry import Pose2D
from nav_core.grid import FREE, OCCUPIED, UNKNOWN, MapMetaData, OccupancyGrid
from nav_core.laser import LaserScan
from nav_core.map_io import load_map
from nav_core.raycast import raycast_segments, rectangle_segments
from nav_core.slam import (
    OccupancyGridSlam,
    _build_centroid_field,
    SlamConfig,
    grid_ray_cells,
    occupancy_iou,
    visible_obstacle_mask,
)
from nav_core.traversal import walk_ray

N_BEAMS = 360
INC = 2.0 * math.pi / N_BEAMS


def noisy_scan(pose: Pose2D, segments: np.ndarray, rng: np.random.Generator, sigma: float = 0.01) -> LaserScan:
    angles = -math.pi + INC * np.arange(N_BEAMS)
    ranges = raycast_segments(pose.x, pose.y, angles + pose.theta, segments, 3.5)
    ranges = ranges + rng.normal(0.0, sigma, N_BEAMS)
    ranges[ranges >= 3.5] = np.inf
    return LaserScan(-math.pi, INC, ranges, 0.12, 3.5)


def within_one_cell(estimate: OccupancyGrid, truth: OccupancyGrid) -> tuple[float, float]:
    """(share of estimated walls within one cell of a true obstacle cell,
    share of the true visible faces with an estimated wall within one cell)."""
    square = np.ones((3, 3), dtype=bool)
    est = estimate.occupied_mask()
    near_truth = ndimage.binary_dilation(truth.occupied_mask(), square)
    near_est = ndimage.binary_dilation(est, square)
    faces = visible_obstacle_mask(truth)
    precision = np.count_nonzero(est & near_truth) / max(1, np.count_nonzero(est))
    recall = np.count_nonzero(faces & near_est) / max(1, np.count_nonzero(faces))
    return precision, recall


# --- ray traversal ---------------------------------------------------------------

INFO = MapMetaData(1.0, 10, 10, Pose2D(0.0, 0.0, 0.0))


def test_ray_cells_axis_aligned_and_diagonal_by_hand():
    assert grid_ray_cells(INFO, 0.5, 0.5, 4.5, 0.5).tolist() == [[0, 0], [1, 0], [2, 0], [3, 0]]
    assert grid_ray_cells(INFO, 4.5, 2.5, 1.5, 2.5).tolist() == [[4, 2], [3, 2], [2, 2]]
    assert grid_ray_cells(INFO, 0.5, 0.5, 0.7, 0.9).tolist() == []  # same cell: nothing crossed
    # a shallow line crosses x = 1, 2 before it crosses y = 1 at x = 2.64
    assert grid_ray_cells(INFO, 0.5, 0.5, 3.5, 1.2).tolist() == [[0, 0], [1, 0], [2, 0], [2, 1]]
    # through a corner exactly (x = 2, y = 1 at once) the walk steps y first: still 4-connected
    assert grid_ray_cells(INFO, 0.5, 0.5, 3.5, 1.5).tolist() == [[0, 0], [1, 0], [1, 1], [2, 1]]
    # off-grid cells are left out; the walk continues onto the grid
    assert grid_ray_cells(INFO, -1.5, 0.5, 1.5, 0.5).tolist() == [[0, 0]]


@settings(max_examples=150, deadline=None)
@given(
    st.floats(0.01, 9.99), st.floats(0.01, 9.99), st.floats(0.01, 9.99), st.floats(0.01, 9.99)
)
def test_ray_cells_match_dense_sampling(x0, y0, x1, y1):
    cells = {tuple(c) for c in grid_ray_cells(INFO, x0, y0, x1, y1).tolist()}
    end = (math.floor(x1), math.floor(y1))
    t = np.linspace(0.0, 1.0, 20001)
    sampled = {(math.floor(x0 + s * (x1 - x0)), math.floor(y0 + s * (y1 - y0))) for s in t}
    sampled.discard(end)
    # dense sampling can miss a cell the line only clips at a corner, never invent one
    assert sampled <= cells | {end}
    assert end not in cells
    px, py = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    for cx, cy in cells - sampled:
        gap = np.hypot(np.clip(px, cx, cx + 1) - px, np.clip(py, cy, cy + 1) - py).min()
        assert gap < 1e-3
    n_expected = abs(end[0] - math.floor(x0)) + abs(end[1] - math.floor(y0))
    assert len(cells) == n_expected  # a 4-connected walk: one cell per boundary crossed


def reference_walk(gx0: float, gy0: float, gx1: float, gy1: float) -> list[tuple[int, int]]:
    """The cells the segment [cell units] crosses, end cell excluded, in order: the exact cell
    traversal in rational arithmetic (slow), of the whole segment, with no clipping, no bounds
    and no rounding. At an exact corner it steps y first, as the numba walk does."""
    x0, y0, x1, y1 = (Fraction(v) for v in (gx0, gy0, gx1, gy1))
    ix, iy, ex, ey = math.floor(x0), math.floor(y0), math.floor(x1), math.floor(y1)
    dx, dy = x1 - x0, y1 - y0
    sx, sy = (dx > 0) - (dx < 0), (dy > 0) - (dy < 0)
    # the parameter t of the next x (y) cell boundary along the segment; None: never
    tx = None if dx == 0 else ((ix + 1 - x0) if dx > 0 else (x0 - ix)) / abs(dx)
    ty = None if dy == 0 else ((iy + 1 - y0) if dy > 0 else (y0 - iy)) / abs(dy)
    cells = []
    for _ in range(abs(ex - ix) + abs(ey - iy)):
        cells.append((ix, iy))
        if iy == ey or (ix != ex and (ty is None or (tx is not None and tx < ty))):
            ix += sx
            tx += 1 / abs(dx)
        else:
            iy += sy
            ty += 1 / abs(dy)
    return cells


def on_grid(cells, width: int, height: int) -> list[tuple[int, int]]:
    return [(x, y) for x, y in cells if 0 <= x < width and 0 <= y < height]


def test_ray_cells_from_far_off_the_grid_are_the_cells_on_it():
    """The segment is clipped to the grid before it is walked: from 1e12 m away it costs one grid
    crossing (the whole walk is 1e12 cells) and gives the on-grid cells of the whole segment."""
    row = [[x, 0] for x in range(5)]
    assert grid_ray_cells(INFO, -1e12, 0.55, 5.5, 0.55).tolist() == row
    assert grid_ray_cells(INFO, -1e3, 0.55, 5.5, 0.55).tolist() == row
    assert grid_ray_cells(INFO, 5.5, 0.55, 1e12, 0.55).tolist() == [[x, 0] for x in range(5, 10)]
    assert grid_ray_cells(INFO, -1e12, 0.55, 1e12, 0.55).tolist() == [[x, 0] for x in range(10)]
    assert grid_ray_cells(INFO, 1e300, 0.55, -1e300, 0.55).tolist() == [[x, 0] for x in range(9, -1, -1)]
    # y = x + 0.25 from 1e12 m away (exact in floats; the line passes no cell corner)
    expected = on_grid(reference_walk(-3.0, -2.75, 5.5, 5.75), 10, 10)
    assert len(expected) == 10
    assert [tuple(c) for c in grid_ray_cells(INFO, -1e12, -1e12 + 0.25, 5.5, 5.75).tolist()] == expected
    # segments that miss the grid cross nothing, however long
    assert grid_ray_cells(INFO, -1e12, 20.5, 1e12, 20.5).tolist() == []
    assert grid_ray_cells(INFO, -1e12, -1e12, -1e12 + 3.0, -1e12 + 2.0).tolist() == []
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            grid_ray_cells(INFO, bad, 0.5, 5.5, 0.5)
        with pytest.raises(ValueError, match="finite"):
            grid_ray_cells(INFO, 0.5, 0.5, 5.5, bad)


def test_walk_ray_refuses_a_walk_longer_than_its_buffers():
    """A walk longer than its buffers is an IndexError, not a write past them (here into the rest
    of the arrays the buffers are views of); a cell index beyond int64 is one too."""
    bx, by = np.full(20, -7, dtype=np.int64), np.full(20, -7, dtype=np.int64)
    with pytest.raises(IndexError):
        walk_ray(0.5, 0.5, 10.5, 0.5, bx[:4], by[:4])
    assert np.all(bx[4:] == -7) and np.all(by[4:] == -7)
    with pytest.raises(IndexError):
        walk_ray(1e30, 0.5, 1e30, 1.5, bx, by)
    assert walk_ray(0.5, 0.5, 4.5, 0.5, bx[:4], by[:4]) == 4 and bx[:4].tolist() == [0, 1, 2, 3]
    for bad in (math.nan, math.inf, -math.inf):
        assert walk_ray(bad, 0.5, 4.5, 0.5, bx, by) == 0
        assert walk_ray(0.5, 0.5, 4.5, bad, bx, by) == 0


# --- log-odds updates --------------------------------------------------------------

ONE_CELL = dict(
    resolution=0.1, origin_x=0.0, origin_y=0.0, size_x=1.0, size_y=1.0, hit_depth=0.0,
    free_space_margin=0.0, free_space_margin_per_m=0.0, min_scan_points=1, use_scan_matching=False,
)


def test_one_beam_misses_the_cells_it_crosses_and_hits_its_end_cell():
    cfg = SlamConfig(**ONE_CELL)
    slam = OccupancyGridSlam(cfg, initial_pose=Pose2D(0.05, 0.55, 0.0))
    slam.update(Pose2D(0.05, 0.55, 0.0), LaserScan(0.0, 0.01, np.array([0.42]), 0.05, 3.5))
    lo = slam.log_odds()
    row = lo[5]
    assert row[:4].tolist() == pytest.approx([cfg.miss_log_odds] * 4)  # cells 0..3 crossed
    assert row[4] == pytest.approx(cfg.hit_log_odds)  # the end point x = 0.47 is in cell 4
    assert np.count_nonzero(lo) == 5
    grid = slam.occupancy_grid()
    assert grid.data[5, :5].tolist() == [40, 40, 40, 40, 70]
    assert np.count_nonzero(grid.data != UNKNOWN) == 5


def test_each_cell_takes_one_update_per_scan_majority_wins_ties_go_to_hits():
    cfg = SlamConfig(**ONE_CELL)
    pose = Pose2D(0.05, 0.55, 0.0)
    slam = OccupancyGridSlam(cfg, initial_pose=pose)
    # three nearly parallel beams: one ends in cell 4, two cross it
    slam.update(pose, LaserScan(0.0, 1e-4, np.array([0.42, 0.82, 0.82]), 0.05, 3.5))
    row = slam.log_odds()[5]
    assert row[0] == pytest.approx(cfg.miss_log_odds)  # crossed by three beams, one update
    assert row[4] == pytest.approx(cfg.miss_log_odds)  # 1 hit, 2 misses
    assert row[8] == pytest.approx(cfg.hit_log_odds)
    slam = OccupancyGridSlam(cfg, initial_pose=pose)
    slam.update(pose, LaserScan(0.0, 1e-4, np.array([0.42, 0.82]), 0.05, 3.5))
    assert slam.log_odds()[5, 4] == pytest.approx(cfg.hit_log_odds)  # 1 hit, 1 miss


def test_log_odds_are_clamped_so_cells_can_change_their_mind():
    cfg = SlamConfig(**ONE_CELL, minimum_travel_distance=0.0, minimum_travel_heading=0.0)
    pose = Pose2D(0.05, 0.55, 0.0)
    slam = OccupancyGridSlam(cfg, initial_pose=pose)
    wall = LaserScan(0.0, 0.01, np.array([0.42]), 0.05, 3.5)
    for _ in range(20):
        slam.update(pose, wall)
    assert slam.log_odds()[5, 4] == pytest.approx(cfg.max_log_odds)
    assert slam.log_odds()[5, 0] == pytest.approx(cfg.min_log_odds)
    gone = LaserScan(0.0, 0.01, np.array([0.82]), 0.05, 3.5)
    n = 0
    while slam.occupancy_grid().data[5, 4] >= cfg.occupied_threshold:
        slam.update(pose, gone)
        n += 1
    # from 3.5 down below logit(0.65) = 0.62 takes ceil((3.5 - 0.62) / 0.4) = 8 misses
    assert n == 8


def test_hit_depth_puts_a_face_on_a_cell_boundary_into_the_cell_behind_it():
    pose = Pose2D(0.05, 0.55, 0.0)
    face = LaserScan(0.0, 0.01, np.array([0.45 - 1e-9]), 0.05, 3.5)  # the face x = 0.5, a cell boundary
    flat = OccupancyGridSlam(SlamConfig(**ONE_CELL), initial_pose=pose)
    flat.update(pose, face)
    assert flat.log_odds()[5, 4] > 0  # lands in front of the face
    deep = OccupancyGridSlam(SlamConfig(**{**ONE_CELL, "hit_depth": 0.05}), initial_pose=pose)
    deep.update(pose, face)
    assert deep.log_odds()[5, 4] < 0 < deep.log_odds()[5, 5]


def test_the_free_space_margin_leaves_the_cells_just_short_of_a_hit_alone():
    pose = Pose2D(0.05, 0.55, 0.0)
    beam = LaserScan(0.0, 0.01, np.array([0.72]), 0.05, 3.5)  # ends at x = 0.77, cell 7
    # 0.15 m short of the hit is x = 0.62: cells 0..5 crossed, cell 6 left alone
    fixed = OccupancyGridSlam(SlamConfig(**{**ONE_CELL, "free_space_margin": 0.15}), initial_pose=pose)
    fixed.update(pose, beam)
    row = fixed.log_odds()[5]
    assert row[:6].tolist() == pytest.approx([fixed.config.miss_log_odds] * 6)
    assert row[6] == 0.0 and row[7] == pytest.approx(fixed.config.hit_log_odds)
    # 0.05 m plus 0.2 m per metre of the 0.72 m range (0.194 m) short: x = 0.576, cells 0..4
    scaled = OccupancyGridSlam(SlamConfig(**{**ONE_CELL, "free_space_margin": 0.05, "free_space_margin_per_m": 0.2}),
                               initial_pose=pose)
    scaled.update(pose, beam)
    row = scaled.log_odds()[5]
    assert np.count_nonzero(row[:5] < 0) == 5 and row[5] == 0.0 and row[6] == 0.0 and row[7] > 0
    # a beam shorter than its margin clears nothing and still hits
    short = OccupancyGridSlam(SlamConfig(**{**ONE_CELL, "free_space_margin": 0.9}), initial_pose=pose)
    short.update(pose, beam)
    assert nonzero_cells(short.log_odds()) == {(7, 5): pytest.approx(short.config.hit_log_odds)}


# beams with a sensor off the map, on a 20 x 15 cell map of 0.1 m cells: (sensor x, y [m], beam
# angle [rad], range [m]); the far ends of some lie beyond the map's far side
OUTSIDE_BEAMS = [
    (-0.73, 0.31, 0.23, 1.9),  # from the left, ends inside
    (-0.73, 0.41, 0.17, 3.4),  # from the left, across the map and out past its right side
    (0.87, -0.64, 1.31, 3.1),  # from below, across and out past the top
    (2.43, 1.87, -2.41, 1.3),  # from the upper right, ends inside
    (2.61, -0.37, 2.53, 4.3),  # from the lower right, out past the left side and the top
    (-2.93, 0.53, 0.05, 4.0),  # from 29 cells off, ends inside
    (1.03, 0.77, 2.9, 2.7),  # from inside, out past the left side
    (0.57, 0.44, -1.1, 5.7),  # from inside, out past the bottom, far
    (-0.5, -0.05, 0.0, 3.0),  # along the map, half a cell below it: nothing
    (-0.7, 2.0, 0.3, 1.0),  # misses the map: nothing
]
OUTSIDE_MAP = dict(ONE_CELL, size_x=2.0, size_y=1.5)


def single_beam_update(x: float, y: float, angle: float, r: float):
    """(log-odds after one beam from a sensor at (x, y), sensor cell coordinates, end cell coordinates)."""
    cfg = SlamConfig(**OUTSIDE_MAP)
    pose = Pose2D(x, y, 0.0)
    scan = LaserScan(angle, 0.01, np.array([r]), 0.05, 10.0)
    slam = OccupancyGridSlam(cfg, initial_pose=pose)
    assert slam.process(pose, scan).integrated
    end = scan.points_map(pose)[0]  # the end point as SLAM computes it
    return slam.log_odds(), (x / cfg.resolution, y / cfg.resolution), tuple(end / cfg.resolution)


def expected_single_beam(start, end, width=20, height=15) -> dict[tuple[int, int], float]:
    cfg = SlamConfig(**OUTSIDE_MAP)
    cells = {c: cfg.miss_log_odds for c in on_grid(reference_walk(*start, *end), width, height)}
    end_cell = (math.floor(end[0]), math.floor(end[1]))
    if 0 <= end_cell[0] < width and 0 <= end_cell[1] < height:
        cells[end_cell] = cfg.hit_log_odds
    return cells


def nonzero_cells(lo: np.ndarray) -> dict[tuple[int, int], float]:
    return {(int(ix), int(iy)): float(lo[iy, ix]) for iy, ix in np.argwhere(lo != 0.0)}


def test_beams_from_or_to_off_the_map_mark_exactly_the_cells_they_cross_on_it():
    """Each beam is clipped to the map before it is walked; the cells it marks are those the whole
    beam crosses on the map (the exact rational walk of the unclipped segment): a beam is not bent
    towards the map, and none of its cells off the map is written."""
    for beam in OUTSIDE_BEAMS:
        lo, start, end = single_beam_update(*beam)
        assert nonzero_cells(lo) == pytest.approx(expected_single_beam(start, end)), beam


def test_random_beams_across_the_map_edge_mark_exactly_the_cells_they_cross():
    rng = np.random.default_rng(11)
    crossing = 0
    for _ in range(150):
        # sensors up to 1 m (10 cells) off the map, beams up to 3.5 m in any direction
        x, y = rng.uniform(-1.0, 3.0), rng.uniform(-1.0, 2.5)
        if 0.0 <= x < 2.0 and 0.0 <= y < 1.5 and rng.random() < 0.7:
            continue  # mostly sensors off the map
        lo, start, end = single_beam_update(x, y, rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 3.5))
        expected = expected_single_beam(start, end)
        crossing += bool(expected)
        assert nonzero_cells(lo) == pytest.approx(expected), (x, y)
    assert crossing > 30


# --- mapping and tracking ------------------------------------------------------------

CORRIDOR = np.vstack(rectangle_segments(0.0, 0.0, 3.0, 0.5))


def corridor_truth(info: MapMetaData) -> OccupancyGrid:
    truth = OccupancyGrid(info, np.full((info.height, info.width), OCCUPIED, dtype=np.int8))
    truth.fill_rectangle(0.0, 0.0, 3.0, 0.5, FREE)
    return truth


def drive_corridor(rng: np.random.Generator, scale_error: float, heading_drift: float):
    """True and odometry poses along the corridor's centre line at 0.4 m/s, 10 Hz, and the scans."""
    xs = np.arange(0.3, 2.71, 0.04)
    true = [Pose2D(float(x), 0.25 + 0.03 * math.sin(2.0 * x), 0.06 * math.cos(2.0 * x)) for x in xs]
    odom = [true[0]]
    for a, b in zip(true, true[1:]):
        step = b.relative_to(a)
        travelled = math.hypot(step.x, step.y)
        odom.append(odom[-1].compose(
            Pose2D(step.x * (1 + scale_error), step.y * (1 + scale_error), step.theta + heading_drift * travelled)
        ))
    scans = [noisy_scan(p, CORRIDOR, rng) for p in true]
    return true, odom, scans


def test_corridor_walls_land_within_one_cell_and_drift_is_corrected():
    true, odom, scans = drive_corridor(np.random.default_rng(3), scale_error=0.05, heading_drift=0.05)
    assert odom[-1].distance_to(true[-1]) > 0.15  # the odometry alone is far off
    slam = OccupancyGridSlam(initial_pose=true[0])
    errors = np.array([slam.update(o, s).distance_to(t) for o, s, t in zip(odom, scans, true)])
    # along the corridor only its short end walls fix x, hence a centimetre-level jitter there
    assert np.sqrt(np.mean(errors**2)) < 0.015
    assert errors.max() < 0.03
    assert abs(slam.pose.theta - true[-1].theta) < math.radians(0.5)
    grid = slam.occupancy_grid()
    precision, recall = within_one_cell(grid, corridor_truth(grid.info))
    assert precision == 1.0
    assert recall > 0.97
    # the free-space margin (kept against range noise and scale errors) leaves a noise hit or two
    # just in front of the walls uncleared: 0.83 here, 0.90 without it
    assert occupancy_iou(grid, corridor_truth(grid.info)) > 0.80


def test_corridor_without_matching_is_worse_so_the_matcher_does_the_work():
    true, odom, scans = drive_corridor(np.random.default_rng(3), scale_error=0.05, heading_drift=0.05)
    slam = OccupancyGridSlam(SlamConfig(use_scan_matching=False), initial_pose=true[0])
    for o, s in zip(odom, scans):
        slam.update(o, s)
    assert slam.pose.distance_to(true[-1]) > 0.15
    grid = slam.occupancy_grid()
    assert occupancy_iou(grid, corridor_truth(grid.info)) < 0.6


@pytest.fixture(scope="module")
def table_run():
    samples = scripted_tour(np.random.default_rng(5), duration=40.0)
    slam = OccupancyGridSlam(initial_pose=samples[0].true_pose)
    errors = np.array([slam.update(s.odom_pose, s.scan).distance_to(s.true_pose) for s in samples])
    odom_errors = np.array([s.odom_pose.distance_to(s.true_pose) for s in samples])
    return slam, errors, odom_errors, samples


def test_table_walls_land_within_one_cell_of_the_truth(table_run):
    slam = table_run[0]
    grid = slam.occupancy_grid()
    truth = table_occupancy_grid(0.02, 0.5)
    precision, recall = within_one_cell(grid, truth)
    assert precision == 1.0
    assert recall > 0.97
    assert occupancy_iou(grid, truth) > 0.88  # 0.90 over 100 s tours (bench_slam); 40 s here


def test_table_pose_tracking_beats_odometry(table_run):
    _, errors, odom_errors, samples = table_run
    assert np.sqrt(np.mean(errors**2)) < 0.02
    assert errors.max() < 0.05
    assert odom_errors.max() > 0.05  # there was drift to correct


def test_matching_pulls_a_wrong_prediction_back_onto_a_known_map():
    truth = table_occupancy_grid(0.02, 0.5)
    rng = np.random.default_rng(8)
    lidar = LidarModel()
    true = Pose2D(1.2, 0.7, 0.4)
    for offset in (Pose2D(0.15, -0.1, math.radians(8)), Pose2D(-0.2, 0.2, math.radians(-15))):
        slam = OccupancyGridSlam(initial_pose=true.compose(offset), initial_map=truth)
        pose = slam.update(Pose2D(), lidar.scan(true, rng))
        assert pose.distance_to(true) < 0.01
        assert abs(pose.theta - true.theta) < math.radians(0.5)


def test_minimum_travel_gates_updates():
    rng = np.random.default_rng(0)
    lidar = LidarModel()
    slam = OccupancyGridSlam(SlamConfig(minimum_travel_distance=0.1, minimum_travel_heading=0.5))
    pose = Pose2D(1.0, 0.5, 0.0)
    assert slam.process(pose, lidar.scan(pose, rng)).integrated
    step = Pose2D(1.05, 0.5, 0.2)
    result = slam.process(step, lidar.scan(step, rng))
    assert not result.integrated
    assert result.pose.distance_to(step) < 1e-12  # the prediction: map and odom coincide
    further = Pose2D(1.12, 0.5, 0.2)
    assert slam.process(further, lidar.scan(further, rng)).integrated
    assert slam.n_integrated == 2


def test_runs_are_deterministic():
    samples = scripted_tour(np.random.default_rng(2), duration=5.0)
    poses = []
    for _ in range(2):
        slam = OccupancyGridSlam(initial_pose=samples[0].true_pose)
        poses.append([slam.update(s.odom_pose, s.scan) for s in samples])
        last = slam.occupancy_grid().data
    assert poses[0] == poses[1]
    assert np.array_equal(last, slam.occupancy_grid().data)


# --- degenerate scans ---------------------------------------------------------------------


def degenerate_scans() -> dict[str, LaserScan]:
    return {
        "empty": LaserScan(-math.pi, INC, np.array([]), 0.12, 3.5),
        "all NaN": LaserScan(-math.pi, INC, np.full(N_BEAMS, np.nan), 0.12, 3.5),
        "all inf": LaserScan(-math.pi, INC, np.full(N_BEAMS, np.inf), 0.12, 3.5),
        "all max range": LaserScan(-math.pi, INC, np.full(N_BEAMS, 3.5), 0.12, 3.5),
        "all too close": LaserScan(-math.pi, INC, np.full(N_BEAMS, 0.05), 0.12, 3.5),
        "-inf": LaserScan(-math.pi, INC, np.full(N_BEAMS, -np.inf), 0.12, 3.5),
        "five beams": LaserScan(-math.pi, INC, np.r_[np.full(5, 1.0), np.full(N_BEAMS - 5, np.nan)], 0.12, 3.5),
    }


@pytest.mark.parametrize("name", list(degenerate_scans()))
def test_degenerate_scans_update_only_the_odometry(name):
    scan = degenerate_scans()[name]
    samples = scripted_tour(np.random.default_rng(4), duration=3.0)
    slam = OccupancyGridSlam(initial_pose=samples[0].true_pose)
    for s in samples:
        slam.update(s.odom_pose, s.scan)
    before = slam.log_odds()
    correction = slam.map_to_odom
    odom = samples[-1].odom_pose.compose(Pose2D(0.3, 0.1, 0.5))
    result = slam.process(odom, scan)
    assert not result.integrated and not result.matched
    assert all(math.isfinite(v) for v in (result.pose.x, result.pose.y, result.pose.theta))
    expected = correction.compose(odom)
    assert result.pose.distance_to(expected) < 1e-12
    assert np.array_equal(slam.log_odds(), before)
    # and as the very first scan of a fresh instance
    fresh = OccupancyGridSlam()
    pose = fresh.update(Pose2D(1.0, 1.0, 0.3), scan)
    assert pose.distance_to(Pose2D(1.0, 1.0, 0.3)) < 1e-12 and abs(pose.theta - 0.3) < 1e-12
    assert np.all(fresh.occupancy_grid().data == UNKNOWN)


def test_non_finite_odometry_is_an_error():
    with pytest.raises(ValueError, match="odometry"):
        OccupancyGridSlam().update(Pose2D(math.nan, 0.0, 0.0), degenerate_scans()["empty"])


# --- sensors far off the map ---------------------------------------------------------------------
# run in a fresh interpreter: a walk writing past its buffer corrupts the heap (and kills the
# interpreter, maybe later), one that does not end hangs it

ROOT = Path(__file__).resolve().parents[2]


def run_isolated(code: str, timeout: float = 180.0) -> str:
    """stdout of ``code`` run by a fresh interpreter in the project root; fails on a crash or a hang."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running after {timeout} s")
    assert done.returncode == 0, f"exit status {done.returncode}\n{done.stdout}\n{done.stderr[-3000:]}"
    return done.stdout


@pytest.mark.parametrize("far", [1e3, 1e12, 1e300])
def test_scans_from_far_off_the_map_map_nothing_and_neither_crash_nor_hang(far):
    """A robot teleported far off a map with walls on it: its scans are matched (the map has walls)
    and integrated, each beam is walked at most across the map, and nothing is written."""
    out = run_isolated(f"""
        import numpy as np
        from benchmarks.support.table_sim import scripted_tour
        from nav_core.geometry import Pose2D
        from nav_core.slam import OccupancyGridSlam

        def state(slam):
            return [slam.log_odds(), slam.occupancy_grid().data, slam._hit_sum_x.copy(),
                    slam._hit_sum_y.copy(), slam._hit_count.copy(), slam._lookup_fine.copy()]

        samples = scripted_tour(np.random.default_rng(4), duration=3.0)
        slam = OccupancyGridSlam(initial_pose=samples[0].true_pose)
        for s in samples[:15]:
            slam.update(s.odom_pose, s.scan)
        assert slam._occupied_cells >= slam.config.min_map_cells  # so the far scans are matched
        before = state(slam)
        n = slam.n_integrated
        for k, s in enumerate(samples[15:25]):
            o = s.odom_pose
            for dx, dy in (({far!r}, 0.0), (-{far!r}, {far!r} * (k % 2)), (0.0, -{far!r})):
                r = slam.process(Pose2D(o.x + dx, o.y + dy, o.theta), s.scan)
                assert r.integrated and not r.matched, r
        assert slam.n_integrated == n + 30
        assert all(np.array_equal(a, b) for a, b in zip(before, state(slam)))
        if {far!r} < 1e15:  # back on the map, mapping goes on (from 1e300 m the correction is lost)
            s = samples[30]
            slam.process(s.odom_pose, s.scan)
            assert not np.array_equal(slam.log_odds(), before[0])
        print("nothing written")
    """)
    assert out.split() == ["nothing", "written"]


def test_a_map_far_from_the_sensor_maps_nothing():
    """The colleague's case: the map placed 1 km off the table (``origin_x: -1000``)."""
    out = run_isolated("""
        import numpy as np
        from benchmarks.support.table_sim import scripted_tour
        from nav_core.slam import OccupancyGridSlam, SlamConfig

        samples = scripted_tour(np.random.default_rng(4), duration=3.0)
        for origin in ((-1000.0, -0.5), (-0.5, 1000.0), (5e7, -5e7)):
            slam = OccupancyGridSlam(SlamConfig(origin_x=origin[0], origin_y=origin[1]), samples[0].true_pose)
            for s in samples:
                slam.update(s.odom_pose, s.scan)
            assert slam.n_integrated > 3 and np.all(slam.occupancy_grid().data == -1)
        print("nothing mapped")
    """)
    assert out.split() == ["nothing", "mapped"]


def test_the_env_with_its_slam_map_far_off_the_table_runs():
    out = run_isolated("""
        import gymnasium as gym
        import eurobot_gym
        from nav_core.config import ConfigError

        env = gym.make("EurobotMissionSLAM-v0", config={"nav": {"slam": {"origin_x": -1000}}})
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(20):
            env.step(env.action_space.sample())
        env.close()
        try:
            gym.make("EurobotMissionSLAM-v0", config={"nav": {"slam": {"origin_x": 1e12}}})
        except ConfigError as err:
            print("refused", err.key)
        print("ran")
    """)
    assert out.split() == ["refused", "nav.slam.origin_x", "ran"]


def test_non_finite_poses_are_a_value_error_and_change_nothing():
    out = run_isolated("""
        import math
        import numpy as np
        from benchmarks.support.table_sim import scripted_tour
        from nav_core.geometry import Pose2D
        from nav_core.laser import LaserScan
        from nav_core.slam import OccupancyGridSlam

        samples = scripted_tour(np.random.default_rng(4), duration=3.0)
        s0, s1 = samples[0], samples[10]

        def attempt(name, make, step=None):
            try:
                slam = make()
                if step is not None:
                    before = (slam.log_odds(), slam.map_to_odom, slam.pose, slam.n_integrated)
                    try:
                        step(slam)
                    finally:
                        after = (slam.log_odds(), slam.map_to_odom, slam.pose, slam.n_integrated)
                        assert np.array_equal(before[0], after[0]) and before[1:] == after[1:], name
            except ValueError as err:
                print(name, "ValueError", str(err).split(" (got")[0].replace(" ", "_"))
            else:
                print(name, "accepted")

        def mapped():
            slam = OccupancyGridSlam(initial_pose=s0.true_pose)
            slam.update(s0.odom_pose, s0.scan)
            return slam

        def with_sensor(scan, pose):
            return LaserScan(scan.angle_min, scan.angle_increment, scan.ranges, scan.range_min,
                             scan.range_max, scan.stamp, pose)

        for bad in (math.nan, math.inf, -math.inf):
            attempt("initial", lambda: OccupancyGridSlam(initial_pose=Pose2D(bad, 0.5, 0.0)))
            attempt("odom", mapped, lambda slam: slam.update(Pose2D(1.0, bad, 0.0), s1.scan))
            attempt("sensor", mapped,
                    lambda slam: slam.update(s1.odom_pose, with_sensor(s1.scan, Pose2D(bad, 0.0, 0.0))))
            attempt("first-sensor", OccupancyGridSlam,
                    lambda slam: slam.update(s0.odom_pose, with_sensor(s0.scan, Pose2D(0.0, 0.0, bad))))
        # finite poses whose map-frame pose overflows
        attempt("overflow", lambda: OccupancyGridSlam(initial_pose=Pose2D(-1e308, 0.0, 0.0)),
                lambda slam: slam.update(Pose2D(1e308, 0.0, 0.0), s0.scan))
    """)
    lines = out.splitlines()
    assert lines == [
        "initial ValueError initial_pose_must_be_finite",
        "odom ValueError odometry_pose_must_be_finite",
        "sensor ValueError the_scan's_sensor_pose_must_be_finite",
        "first-sensor ValueError the_scan's_sensor_pose_must_be_finite",
    ] * 3 + ["overflow ValueError the_map-frame_pose_of_odometry_pose_Pose2D(x=1e+308,_y=0.0,_theta=0.0)_overflows"]


# --- saving and loading ---------------------------------------------------------------------


def test_save_load_round_trip(table_run, tmp_path):
    slam = table_run[0]
    grid = slam.occupancy_grid()
    path = slam.save_map(tmp_path / "table_map")
    assert path.suffix == ".yaml" and path.with_suffix(".pgm").exists()
    loaded = load_map(path)
    assert loaded.info == grid.info
    assert np.array_equal(loaded.occupied_mask(), grid.occupied_mask(65))
    assert np.array_equal(loaded.data == FREE, (grid.data >= 0) & (grid.data < 19.6))
    assert np.array_equal(loaded.unknown_mask(), ~(loaded.occupied_mask() | (loaded.data == FREE)))
    # a SLAM instance continued on the saved map localises on it straight away
    samples = table_run[3]
    s = samples[200]
    offset = s.true_pose.compose(Pose2D(0.08, -0.05, math.radians(4)))
    resumed = OccupancyGridSlam.from_map_file(path, initial_pose=offset)
    assert np.array_equal(resumed.occupancy_grid().occupied_mask(), loaded.occupied_mask())
    pose = resumed.update(Pose2D(), s.scan)
    assert pose.distance_to(s.true_pose) < 0.015


# --- the map-quality metric -------------------------------------------------------------------


def small_grid(rows: list[str]) -> OccupancyGrid:
    """'#' occupied, '.' free, '?' unknown; the first string is the top row."""
    values = {"#": OCCUPIED, ".": FREE, "?": UNKNOWN}
    data = np.array([[values[c] for c in row] for row in reversed(rows)], dtype=np.int8)
    return OccupancyGrid(MapMetaData(0.1, data.shape[1], data.shape[0]), data)


def test_occupancy_iou_by_hand():
    truth = small_grid(["####", "#..#", "####"])
    assert occupancy_iou(truth, truth) == 1.0
    estimate = small_grid(["?##?", "#.##", "?##?"])
    # the corners are not visible faces and the estimate has not seen them: not counted;
    # reference faces: the 6 cells around the 2 free ones; estimated occupied: 7
    # intersection 6 (the extra (2,1) is free in the truth) -> 6 / 7
    assert occupancy_iou(estimate, truth) == pytest.approx(6 / 7)
    # strict: every true obstacle cell counts, so the 4 unseen corners are misses -> 6 / 11
    assert occupancy_iou(estimate, truth, observable_only=False) == pytest.approx(6 / 11)
    empty = small_grid(["....", "....", "...."])
    assert occupancy_iou(empty, empty) == 1.0
    assert occupancy_iou(empty, truth) == 0.0
    with pytest.raises(ValueError, match="share"):
        occupancy_iou(small_grid(["..."]), truth)


def test_visible_obstacle_mask_by_hand():
    truth = small_grid(["#####", "#...#", "#####"])
    faces = visible_obstacle_mask(truth)
    assert faces.sum() == 8  # 3 above, 3 below, 1 each end; no corners
    assert not faces[0, 0] and faces[0, 1] and faces[1, 0]


# --- configuration ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "key, value",
    [
        ("resolution", 0.0),
        ("size_x", -1.0),
        ("size_y", 0.01),
        ("hit_log_odds", -0.5),
        ("miss_log_odds", 0.4),
        ("min_log_odds", 1.0),
        ("max_log_odds", 0.2),
        ("occupied_threshold", 40),
        ("hit_depth", 0.05),
        ("coarse_linear_step", 0.0),
        ("coarse_angular_window", 4.0),
        ("fine_linear_resolution", 0.2),
        ("fine_angular_resolution", 0.5),
        ("fine_sigma", math.nan),
        ("prior_linear_sigma", 0.0),
        ("odometry_prior_weight", -1.0),
        ("minimum_match_response", 1.5),
        ("max_match_beams", 0),
        ("minimum_travel_distance", -0.1),
        ("origin_x", math.inf),
        # farther than 2^32 cells from the frame's origin float64 no longer resolves the cells
        ("origin_x", 1e12),
        ("origin_y", -9e7),
        ("range_calibration_window", 0.0),
        ("range_calibration_min_windows", 0),
        ("range_calibration_tolerance", -0.1),
        ("range_calibration_limit", 0.7),
        ("range_calibration_step", -1e-3),
    ],
)
def test_config_errors_name_the_key(key, value):
    with pytest.raises(ConfigError) as err:
        SlamConfig(**{key: value})
    assert err.value.key == key


def test_default_map_is_aligned_with_the_table_grid():
    assert SlamConfig().map_info() == table_occupancy_grid(0.02, 0.5).info


# --- the pose-graph back end: loop closure on noisy, biased sensors --------------------------------


def trajectory_rotation_deg(estimates: list[Pose2D], truth: list[Pose2D]) -> float:
    """The rotation [deg] of the least-squares rigid fit of the estimated positions onto the true ones:
    how far the map frame has turned against the world (the map is built at those poses)."""
    a = np.array([[p.x, p.y] for p in truth])
    b = np.array([[p.x, p.y] for p in estimates])
    u, _, vt = np.linalg.svd((b - b.mean(0)).T @ (a - a.mean(0)))
    r = u @ vt
    return math.degrees(math.atan2(r[1, 0], r[0, 0]))


@pytest.fixture(scope="module")
def biased_tour():
    """40 s of the reverse loop at 0.6 m/s, LiDAR 1.5 cm sigma and every range 1 % long."""
    tour = reverse_loop_tour()
    return scripted_tour(np.random.default_rng(11), duration=40.0, speed=tour.speed,
                         waypoints=tour.waypoints, lidar=LidarModel.biased())


CALIBRATED = SlamConfig(range_calibration=True)  # as benchmarks.bench_slam runs it


def run_tour(samples, config: SlamConfig) -> tuple[OccupancyGridSlam, list[Pose2D]]:
    slam = OccupancyGridSlam(config, initial_pose=samples[0].true_pose)
    return slam, [slam.update(s.odom_pose, s.scan) for s in samples]


def test_slam_on_a_noisy_tour_keeps_its_map_aligned(biased_tour):
    samples = biased_tour
    truth_poses = [s.true_pose for s in samples]
    slam, poses = run_tour(samples, CALIBRATED)
    assert slam.n_loop_closures > 50
    rotation = trajectory_rotation_deg(poses, truth_poses)
    errors = np.array([p.distance_to(t) for p, t in zip(poses, truth_poses)])
    truth = table_occupancy_grid(0.02, 0.5)
    assert abs(rotation) < 0.3
    rmse = np.sqrt(np.mean(errors**2))
    assert rmse < 0.015
    assert occupancy_iou(slam.occupancy_grid(), truth) > 0.9
    # the scan-to-map front end alone (no loop closure, hence no range calibration) tracks worse on the
    # same samples (it no longer lets this map turn: 0.1 degrees, it was 0.7 before the fine field
    # stopped drawing the robot towards the walls)
    _, alone = run_tour(samples, SlamConfig(use_loop_closure=False))
    alone_errors = np.array([p.distance_to(t) for p, t in zip(alone, truth_poses)])
    assert np.sqrt(np.mean(alone_errors**2)) > 1.5 * rmse


def shift_map(slam: OccupancyGridSlam, cells: int) -> None:
    """Move the tracking map ``cells`` cells along +x, as a map that crept would have moved."""
    h, w = slam.info.height, slam.info.width
    for name in ("_log_odds", "_observed"):
        layer = getattr(slam, name)
        layer[:] = np.roll(layer, cells, axis=1)
    for name in ("_hit_sum_x", "_hit_sum_y", "_hit_count"):
        flat = getattr(slam, name)
        flat[:] = np.roll(flat.reshape(h, w), cells, axis=1).reshape(-1)
    slam._hit_sum_x += cells * slam._hit_count  # the mean hits move with their cells [cell units]
    slam._rebuild_lookups()


@pytest.mark.parametrize("loop_closure", [True, False])
def test_loop_closure_fixes_a_drift_injected_into_the_map(loop_closure):
    samples = scripted_tour(np.random.default_rng(3), duration=30.0)
    slam = OccupancyGridSlam(SlamConfig(use_loop_closure=loop_closure), initial_pose=samples[0].true_pose)
    errors = []
    for k, s in enumerate(samples):
        if k == 150:
            shift_map(slam, 3)  # 6 cm: the scan-to-map matcher follows the map there
        errors.append(slam.update(s.odom_pose, s.scan).distance_to(s.true_pose))
    errors = np.array(errors)
    assert errors[:150].max() < 0.04
    assert errors[150:170].max() > 0.04  # the drift took hold
    if loop_closure:
        # matches against the frozen submaps pull the nodes back; the map is rebuilt at their poses
        assert errors[-50:].max() < 0.02
        assert slam.n_map_rebuilds > 0
    else:
        assert errors[-50:].min() > 0.04


# --- the fine likelihood field and the range calibration --------------------------------------------


def test_the_fine_field_peaks_at_the_cell_with_the_most_hits_its_fainter_neighbours_scaled_down():
    # a wall face in cell column 5 (mean hit x = 5.9 cells) hit 40 times, the cell behind it
    # (column 4, mean hit 4.2) 10 times: both occupied
    h, w = 10, 12
    log_odds = np.zeros((h, w))
    sx, sy, count = np.zeros(h * w), np.zeros(h * w), np.zeros(h * w)
    for ix, n, mx in ((5, 40, 5.9), (4, 10, 4.2)):
        log_odds[5, ix] = 3.0
        count[5 * w + ix] = n
        sx[5 * w + ix] = n * mx
        sy[5 * w + ix] = n * 5.5
    out = np.zeros((h, w))
    _build_centroid_field(log_odds, 1.0, sx, sy, count, 0.5, 3, out)
    row = out[5]
    assert int(np.argmax(row)) == 5
    assert row[5] == pytest.approx(math.exp(-0.5 * 0.4**2))  # the strong cell at full amplitude
    # the faint cell's Gaussian at a quarter amplitude: its own centre scores the strong cell's tail
    assert row[4] == pytest.approx(max(0.25 * math.exp(-0.5 * 0.3**2), math.exp(-0.5 * 1.4**2)))
    assert row[3] == pytest.approx(max(0.25 * math.exp(-0.5 * 0.7**2), math.exp(-0.5 * 2.4**2)))


def similarity_scale(estimates: list[Pose2D], truth: list[Pose2D]) -> float:
    """The scale of the least-squares similarity fit of the estimated positions onto the true ones."""
    a = np.array([[p.x, p.y] for p in truth])
    b = np.array([[p.x, p.y] for p in estimates])
    a, b = a - a.mean(0), b - b.mean(0)
    return float(np.linalg.svd(b.T @ a, compute_uv=False).sum() / (a**2).sum())


@pytest.fixture(scope="module")
def long_lidar_tour():
    """40 s of the reverse loop, ideal odometry, a LiDAR with 1.5 cm sigma reading every range 1 % long."""
    tour = reverse_loop_tour()
    return scripted_tour(np.random.default_rng(5), duration=40.0, speed=tour.speed, waypoints=tour.waypoints,
                         lidar=LidarModel.biased(), odometry=OdometryNoise.ideal())


def test_an_unbiased_noisy_lidar_gives_a_map_of_the_right_size():
    # range noise spreads the hits over the cells in front of and behind a face; a field that peaked
    # in the middle of them drew the robot towards the walls (the trajectory 0.6 % too large at 1.5 cm)
    tour = reverse_loop_tour()
    samples = scripted_tour(np.random.default_rng(6), duration=40.0, speed=tour.speed, waypoints=tour.waypoints,
                            lidar=LidarModel.biased(range_scale=1.0), odometry=OdometryNoise.ideal())
    slam, poses = run_tour(samples, SlamConfig(range_calibration=False))
    assert abs(similarity_scale(poses, [s.true_pose for s in samples]) - 1.0) < 0.002


def test_the_range_calibration_takes_the_odometry_scale(long_lidar_tour):
    samples = long_lidar_tour
    truth = [s.true_pose for s in samples]
    slam, poses = run_tour(samples, CALIBRATED)
    assert slam.n_range_calibrations >= 1
    assert slam.range_correction == pytest.approx(1.0 / 1.01, abs=0.002)
    # the latest poses (after the calibration has settled) on a map of the right size
    late = slice(len(samples) // 2, None)
    assert abs(similarity_scale(poses[late], truth[late]) - 1.0) < 0.003
    off, off_poses = run_tour(samples, SlamConfig())  # off by default
    assert off.range_correction == 1.0 and off.n_range_calibrations == 0
    assert similarity_scale(off_poses[late], truth[late]) > 1.007
    errors = np.array([p.distance_to(t) for p, t in zip(poses[late], truth[late])])
    off_errors = np.array([p.distance_to(t) for p, t in zip(off_poses[late], truth[late])])
    assert np.sqrt(np.mean(errors**2)) < 0.7 * np.sqrt(np.mean(off_errors**2))


def with_odometry(samples, odom_poses) -> list:
    return [TourSample(s.t, s.true_pose, o, s.scan) for s, o in zip(samples, odom_poses)]


def test_the_range_calibration_ignores_an_odometry_jump(long_lidar_tour):
    # the wheels slip: from scan 200 on, the odometry is 12 cm further along x than it should be
    samples = long_lidar_tour
    jumped = with_odometry(samples, [s.odom_pose if k < 200 else s.odom_pose.compose(Pose2D(0.12, 0.0, 0.0))
                                     for k, s in enumerate(samples)])
    slam, _ = run_tour(jumped, CALIBRATED)
    assert slam.range_correction == pytest.approx(1.0 / 1.01, abs=0.004)  # measured 0.9934 (0.9903 without the jump)
    # the window with the jump is dropped: kept, it drives the correction to its limit
    trusting, _ = run_tour(jumped, SlamConfig(range_calibration=True, range_calibration_tolerance=1.0))
    assert trusting.range_correction > 1.0 / 1.01 + 0.01


def test_a_lasting_odometry_scale_error_moves_the_correction_only_to_its_limit(long_lidar_tour):
    # wheels that read 10 % long: the LiDAR looks 8 % short against them, the correction stops at the limit
    samples = long_lidar_tour
    start = samples[0].odom_pose
    stretched = with_odometry(samples, [Pose2D(start.x + 1.1 * (s.odom_pose.x - start.x),
                                               start.y + 1.1 * (s.odom_pose.y - start.y), s.odom_pose.theta)
                                        for s in samples])
    slam, _ = run_tour(stretched, SlamConfig(range_calibration=True, range_calibration_limit=0.02))
    assert slam.range_correction == pytest.approx(1.02)
