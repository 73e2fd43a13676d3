"""Building-scale SLAM over growing submaps: the map grows, the lookups kept up to date about the
changed cells equal lookups built from scratch, tiles are reused, no-return beams clear space, the
branch-and-bound loop search finds what an exhaustive search finds (in one go or spread over calls),
the back end's work per scan stays within its budget, loops close on a real log, runs repeat bit for
bit."""

import math
from pathlib import Path

import numpy as np
import pytest

from nav_core.config import ConfigError
from nav_core.geometry import Pose2D
from nav_core.laser import LaserScan
from nav_core.logs import LogScan, SensorLog, read_log
from nav_core.relations import relation_errors, sample_relations
from nav_core.replay import (SUBMAP_FINE_SIGMA, SUBMAP_ODOMETRY_PRIOR_WEIGHT, main, replay_submap_slam,
                             submap_config_for)
from nav_core.submap_slam import (FINISH_UNITS_PER_TILE, LOOP_STEP_UNITS, PYRAMID_CELLS_PER_UNIT, REFINE_UNITS,
                                  STEP_UNITS_FIXED, STEP_UNITS_PER_EDGE, SubmapSlam, SubmapSlamConfig, _beams,
                                  _bnb_advance, _bnb_result, _bnb_state, _branch_and_bound, _Grid, _level_score,
                                  _LoopJob, _pyramid, _range_quantile, _response_covariance, _rotated_cells,
                                  _TilePool, _transform, loop_angular_step)

DATA = Path(__file__).parent / "data"
INTEL = DATA / "intel-lab-corrected-flaser.log.gz"
ACES = DATA / "aces-corrected-flaser.log.gz"


# --- a synthetic corridor world ---------------------------------------------------------------

WALLS = [  # (x0, y0, x1, y1): a 30 x 4 m corridor with a pillar every 5 m on its north side
    (-1.0, -2.0, 29.0, -2.0), (-1.0, 2.0, 29.0, 2.0), (-1.0, -2.0, -1.0, 2.0), (29.0, -2.0, 29.0, 2.0),
] + [(x, 1.5, x + 0.5, 1.5) for x in range(2, 28, 5)] + [(x, 1.5, x, 2.0) for x in range(2, 28, 5)]


def ray_cast(pose: Pose2D, angles: np.ndarray, range_max: float) -> np.ndarray:
    """Ranges from ``pose`` along ``angles`` (robot frame) to the nearest wall; range_max where none."""
    out = np.full(len(angles), range_max)
    a = angles + pose.theta
    dx, dy = np.cos(a), np.sin(a)
    for x0, y0, x1, y1 in WALLS:
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x0 - pose.x) * ey - (y0 - pose.y) * ex) / den
            u = ((x0 - pose.x) * dy - (y0 - pose.y) * dx) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        out = np.where(hit & (t < out), t, out)
    return out


def corridor_log(n: int = 60, step: float = 0.4, range_max: float = 8.0) -> list[tuple[Pose2D, LaserScan]]:
    angles = np.radians(np.arange(-90, 90, 1.0))
    items = []
    for k in range(n):
        pose = Pose2D(k * step, 0.2 * math.sin(0.3 * k), 0.05 * math.sin(0.2 * k))
        items.append((pose, LaserScan(-0.5 * math.pi, math.radians(1.0), ray_cast(pose, angles, range_max),
                                      0.05, range_max)))
    return items


def test_bad_config_names_the_key():
    with pytest.raises(ConfigError, match="no_return_range"):
        SubmapSlamConfig(max_range=10.0, no_return_range=12.0)
    with pytest.raises(ConfigError, match="loop_min_score"):
        SubmapSlamConfig(loop_min_score=1.5)
    with pytest.raises(ConfigError, match="loop_window_recentres"):
        SubmapSlamConfig(loop_window_recentres=-1)
    with pytest.raises(ConfigError, match="loop_response_delta"):
        SubmapSlamConfig(loop_response_delta=2.0)
    with pytest.raises(ConfigError, match="fine_sigma"):
        SubmapSlamConfig(fine_sigma=1.0)
    with pytest.raises(ConfigError, match="fine_reach"):
        SubmapSlamConfig(fine_reach=0.5)
    with pytest.raises(ConfigError, match="fine_reach"):
        SubmapSlamConfig(fine_sigma=0.5, fine_reach=4.0)  # 40 cells: beyond what a tile's margin holds


def test_the_map_grows_with_the_robot_and_holds_the_corridor():
    slam = SubmapSlam(SubmapSlamConfig(max_range=8.0, no_return_range=2.0))
    for pose, scan in corridor_log():
        slam.update(pose, scan)
    grid = slam.occupancy_grid()
    w, h = grid.info.size_m
    # no rectangle was given: the map spans the 24 m driven plus what the LiDAR saw from there
    assert 28 < w < 40 and 4 < h < 12
    assert slam.n_submaps > 5
    # the corridor's walls are occupied and its middle free, all along
    for x in (1.0, 12.0, 24.0):
        ix, iy_wall = grid.info.world_to_grid(x, -2.02)
        _, iy_mid = grid.info.world_to_grid(x, 0.0)
        assert grid.data[iy_mid, ix] < 35
        assert grid.data[iy_wall - 1:iy_wall + 2, ix].max() >= 65
    # the pose stays near the true path (no noise; measured 7 cm at worst: 1-degree beams hit a wall
    # 3-14 cm apart, and the likelihood field about each cell's mean hit is bumpy between them)
    truth = np.array([p.as_array() for p, _ in corridor_log()])
    assert np.max(np.abs(slam.node_poses()[:, :2] - truth[:, :2])) < 0.1


def test_the_map_renders_in_bands_and_may_outgrow_a_submap(monkeypatch):
    import nav_core.submap_slam as submap_slam

    slam = SubmapSlam(SubmapSlamConfig(max_range=8.0, no_return_range=2.0))
    for pose, scan in corridor_log(n=30):
        slam.update(pose, scan)
    whole = slam.occupancy_grid()
    monkeypatch.setattr(submap_slam, "MAP_BAND_ROWS", 7)
    banded = slam.occupancy_grid()
    assert banded.info == whole.info and np.array_equal(banded.data, whole.data)
    # the map is not bound by a submap's size, only by its own limit, which the error names
    monkeypatch.setattr(submap_slam, "MAX_SUBMAP_CELLS", 1000)
    assert np.array_equal(slam.occupancy_grid().data, whole.data)
    monkeypatch.setattr(submap_slam, "MAX_MAP_CELLS", 1000)
    with pytest.raises(ConfigError, match="the map of .* exceeds 1000 cells"):
        slam.occupancy_grid()


@pytest.mark.parametrize("fine_sigma, fine_reach", [(0.025, 3.0), (0.05, 3.0), (0.1, 2.0)])
def test_lookups_kept_up_to_date_equal_lookups_built_from_scratch(fine_sigma, fine_reach):
    cfg = SubmapSlamConfig(max_range=8.0, no_return_range=2.0, fine_sigma=fine_sigma, fine_reach=fine_reach)
    grid = _Grid(cfg, lookups=True)
    for pose, scan in corridor_log(25):
        ends, has_hit = _beams(scan, cfg.max_range, cfg.no_return_range)
        grid.insert(pose.compose(scan.sensor_pose), _transform(ends, pose), has_hit)
    lo, coarse, fine_lookup = grid.dense("lo"), grid.dense("coarse"), grid.dense("fine")
    occupied = lo >= grid.l_occ
    # the coarse lookup: the kernel summed over the occupied cells
    k = grid.kernel
    r = k.shape[0] // 2
    expect = np.zeros(grid.shape)
    for iy, ix in zip(*np.nonzero(occupied)):
        y0, y1, x0, x1 = iy - r, iy + r + 1, ix - r, ix + r + 1
        expect[max(y0, 0):y1, max(x0, 0):x1] += k[max(0, -y0):k.shape[0] - max(0, y1 - grid.shape[0]),
                                                 max(0, -x0):k.shape[1] - max(0, x1 - grid.shape[1])]
    assert np.allclose(coarse, expect, atol=1e-4)
    # the likelihood field: the max over occupied cells of a Gaussian about each one's mean hit
    hc = grid.dense("hc")
    mx = np.where(hc > 0, grid.dense("hx") / np.maximum(hc, 1) - grid.off_x, 0)
    my = np.where(hc > 0, grid.dense("hy") / np.maximum(hc, 1) - grid.off_y, 0)
    fr = grid.fine_r
    assert fine_reach * fine_sigma / cfg.resolution - 1e-9 <= fr <= fine_reach * fine_sigma / cfg.resolution + 1
    fine = np.zeros(grid.shape)
    for iy, ix in zip(*np.nonzero(occupied & (hc > 0))):
        ys = np.arange(max(iy - fr, 0), min(iy + fr + 1, grid.shape[0]))
        xs = np.arange(max(ix - fr, 0), min(ix + fr + 1, grid.shape[1]))
        d2 = (xs[None, :] + 0.5 - mx[iy, ix]) ** 2 + (ys[:, None] + 0.5 - my[iy, ix]) ** 2
        fine[np.ix_(ys, xs)] = np.maximum(fine[np.ix_(ys, xs)], np.exp(-d2 * grid.inv_two_var))
    assert np.allclose(fine_lookup, fine, atol=1e-5)
    assert grid.n_occupied == int(occupied.sum())


def test_no_return_beams_clear_space_up_to_their_length():
    cfg = SubmapSlamConfig(max_range=20.0, no_return_range=3.0)
    slam = SubmapSlam(cfg)
    ranges = np.full(180, 50.0)  # nothing returns ...
    ranges[80:100] = 2.0  # ... but a wall 2 m ahead, straight on
    scan = LaserScan(-0.5 * math.pi, math.radians(1.0), ranges, 0.05, 50.0)
    slam.update(Pose2D(), scan)
    grid = slam.occupancy_grid()

    def cell(x, y):
        ix, iy = grid.info.world_to_grid(x, y)
        return grid.data[iy, ix]

    assert cell(0.0, 2.0) < 50 and cell(0.0, -2.5) < 50  # free to the sides, within 3 m
    assert cell(0.0, 3.5) == -1  # beyond the no-return length: unknown
    assert cell(2.02, 0.0) > 50  # the wall


def test_branch_and_bound_finds_the_exhaustive_optimum():
    rng = np.random.default_rng(4)
    level0 = (rng.random((120, 140)) ** 6 * 255).astype(np.uint8)
    pyr = _pyramid(level0, 5)
    # every level bounds the level below over its block
    for lev in range(1, 5):
        s = 1 << lev
        assert np.all(pyr[lev][:-s, :-s] >= level0[:-s, :-s])
        y, x = 17, 33
        assert pyr[lev][y, x] == level0[y:y + s, x:x + s].max()
    gx = rng.integers(20, 110, size=(7, 40))
    gy = rng.integers(20, 100, size=(7, 40))
    w = 15
    a, ix, iy, total = _branch_and_bound(pyr, gx, gy, w, 0, 0, 0, -1)
    brute = max((_level_score(level0, 1, gx, gy, aa, x, y), aa, x, y)
                for aa in range(7) for x in range(-w, w + 1) for y in range(-w, w + 1))
    assert total == brute[0]
    assert _level_score(level0, 1, gx, gy, a, ix, iy) == total
    # with the best's neighbourhood left out, the best found lies outside it and is the best there
    a2, ix2, iy2, total2 = _branch_and_bound(pyr, gx, gy, w, 0, ix, iy, 3)
    outside = max(_level_score(level0, 1, gx, gy, aa, x, y)
                  for aa in range(7) for x in range(-w, w + 1) for y in range(-w, w + 1)
                  if max(abs(x - ix), abs(y - iy)) > 3)
    assert total2 == outside and max(abs(ix2 - ix), abs(iy2 - iy)) > 3


def test_loop_angular_step_moves_the_far_points_one_cell():
    step = loop_angular_step(0.05, 10.0)
    assert 10.0 * step == pytest.approx(0.05, rel=1e-3)
    assert loop_angular_step(0.05, 1e6) == pytest.approx(math.radians(0.05))


@pytest.fixture(scope="module")
def intel_drifted():
    """The first 400 scans of the Intel log, odometry drifted 1 % long and 0.5 degree a metre."""
    log = read_log(INTEL)
    out, pose, prev = [], log.scans[0].odom, log.scans[0].odom
    for s in log.scans[:400]:
        inc = s.odom.relative_to(prev)
        pose = pose.compose(Pose2D(inc.x * 1.01, inc.y * 1.01, inc.theta + math.radians(0.5) * math.hypot(inc.x, inc.y)))
        prev = s.odom
        out.append(LogScan(s.stamp, pose, s.scan))
    truth = np.array([(s.odom.x, s.odom.y, s.odom.theta) for s in log.scans[:400]])
    return SensorLog(out, log.source, log.format), truth


def test_loops_close_on_the_intel_log_and_revisits_agree(intel_drifted):
    log, truth = intel_drifted
    result = replay_submap_slam(log, submap_config_for(log))
    assert result.loop_closures > 20
    rel = sample_relations(truth, seed=1)
    odo = relation_errors(np.array([s.odom.as_array() for s in log.scans]), truth, rel)
    slam = relation_errors(result.final_trajectory[:, 1:], truth, rel)
    assert odo.mean("revisit")[0] > 2.0  # metres apart without loop closure
    assert slam.mean("revisit")[0] < 0.1  # measured 0.049 m (odometry: 10.2 m)
    assert slam.mean("local")[0] < 0.08  # measured 0.053 m
    grid = result.grid
    w, h = grid.info.size_m
    assert 25 < w < 80 and 25 < h < 80


def test_the_replays_wide_likelihood_field_keeps_the_front_end_from_wandering():
    # the first 120 scans of the ACES log, on its own (corrected) odometry: no loop closes, so the local
    # relation error is the front end's; a field half a cell wide is bumpy between the beams' hits
    log = read_log(ACES)
    short = SensorLog(log.scans[:120], log.source, log.format)
    truth = np.array([s.odom.as_array() for s in short.scans])
    rel = sample_relations(truth, seed=1)
    wide = submap_config_for(short)
    assert wide.fine_sigma == SUBMAP_FINE_SIGMA
    errors = {}
    narrow = submap_config_for(short, fine_sigma=0.025, fine_reach=3.0)  # the replay's field before
    for name, config in (("wide", wide), ("narrow", narrow)):
        result = replay_submap_slam(short, config)
        assert result.loop_closures == 0
        errors[name] = relation_errors(result.final_trajectory[:, 1:], truth, rel).mean("local")[0]
    assert errors["wide"] < 0.85 * errors["narrow"]  # measured 0.032 m against 0.041 m
    # at any resolution the field stays within two and eight cells (the lookups' reach)
    for res in (0.005, 0.05, 0.1):
        sigma = submap_config_for(short, resolution=res).fine_sigma
        assert 2.0 * res - 1e-12 <= sigma <= 8.0 * res + 1e-12


def test_two_runs_are_identical(intel_drifted):
    log, _ = intel_drifted
    short = SensorLog(log.scans[:120], log.source, log.format)
    a = replay_submap_slam(short, submap_config_for(short))
    b = replay_submap_slam(short, submap_config_for(short))
    assert np.array_equal(a.final_trajectory, b.final_trajectory)
    assert np.array_equal(a.grid.data, b.grid.data)


def test_the_command_line_maps_with_submaps(tmp_path):
    import json

    out = tmp_path / "submap"
    assert main([str(INTEL), "--slam", "--backend", "submap", "--max-scans", "80", "--out", str(out)]) == 0
    summary = json.loads((out / "replay.json").read_text())
    assert summary["backend"] == "submap" and summary["scans"] == 80
    assert summary["slam_config"]["odometry_prior_weight"] == SUBMAP_ODOMETRY_PRIOR_WEIGHT
    assert (out / "map.pgm").is_file()
    # a weaker odometry prior for poorer odometry
    assert main([str(INTEL), "--slam", "--backend", "submap", "--max-scans", "20", "--odometry-prior-weight", "0.2",
                 "--out", str(out)]) == 0
    assert json.loads((out / "replay.json").read_text())["slam_config"]["odometry_prior_weight"] == 0.2


def test_a_loop_edge_the_graph_cannot_agree_with_is_dropped():
    from nav_core.pose_graph import information_matrix

    slam = SubmapSlam(SubmapSlamConfig())
    g = slam.graph
    seq = information_matrix(0.02, math.radians(0.5))
    loop = information_matrix(0.1, math.radians(2.0))
    for k in range(20):
        g.add_node(Pose2D(0.5 * k, 0.0, 0.0))
        if k:
            g.add_edge(k - 1, k, Pose2D(0.5, 0.0, 0.0), seq)
    g.add_edge(0, 19, Pose2D(9.5, 0.0, 0.0), loop, robust=True)  # agrees with the chain
    g.add_edge(2, 17, Pose2D(5.0, 2.0, 0.0), loop, robust=True)  # 2 m off: a wrong match
    slam.n_loop_closures = 2
    slam._optimize(20)
    assert slam.n_loop_rejected == 1 and slam.n_loop_closures == 1
    assert slam.graph.n_edges == 20
    assert np.allclose(slam.node_poses()[:, 0], 0.5 * np.arange(20), atol=1e-3)
    assert np.abs(slam.node_poses()[:, 1]).max() < 1e-3


def _wall_level(corner: bool) -> np.ndarray:
    """A loop lookup holding a wall along x at row 60 (and, with ``corner``, one along y at column 40),
    blurred over a cell either side."""
    level = np.zeros((120, 120), dtype=np.uint8)
    for d, v in ((0, 255), (1, 128)):
        level[60 - d, 10:110] = np.maximum(level[60 - d, 10:110], v)
        level[60 + d, 10:110] = np.maximum(level[60 + d, 10:110], v)
        if corner:
            level[10:110, 40 - d] = np.maximum(level[10:110, 40 - d], v)
            level[10:110, 40 + d] = np.maximum(level[10:110, 40 + d], v)
    return level


def test_a_corridor_match_is_uncertain_along_the_corridor_only():
    # points on the wall along x: every shift along it scores the same, a shift across it loses the wall
    wall_x = np.arange(30, 90)
    gx = wall_x[None, :]
    gy = np.full((1, len(wall_x)), 60)
    level = _wall_level(corner=False)
    total = _level_score(level, 1, gx, gy, 0, 0, 0)
    assert total == 255 * len(wall_x)
    min_total = total - int(0.1 * 255 * len(wall_x))
    cxx, cxy, cyy = _response_covariance(level, gx, gy, 0, 0, 0, 15, min_total)
    assert cxx == pytest.approx(np.mean(np.arange(-15, 16) ** 2.0))  # the whole patch along x counts
    assert cyy == 0.0 and cxy == 0.0
    # with a wall along y as well (a corner, points on both walls), no shift scores near the best
    level = _wall_level(corner=True)
    gx2 = np.concatenate((wall_x, np.full(40, 40)))[None, :]
    gy2 = np.concatenate((np.full(len(wall_x), 60), np.arange(70, 110)))[None, :]
    total2 = _level_score(level, 1, gx2, gy2, 0, 0, 0)
    min_total2 = total2 - int(0.1 * 255 * gx2.shape[1])
    cxx2, cxy2, cyy2 = _response_covariance(level, gx2, gy2, 0, 0, 0, 15, min_total2)
    assert cxx2 == 0.0 and cyy2 == 0.0


def test_a_loop_edge_along_a_corridor_is_weak_along_it():
    cfg = SubmapSlamConfig()
    slam = SubmapSlam(cfg)
    wall_x = np.arange(30, 90)
    job = _LoopJob(node=0, submap=None, predicted=Pose2D(), points=np.zeros((0, 2)))
    job.pyramid = _wall_level(corner=False)[None]
    job.gx = wall_x[None, :]
    job.gy = np.full((1, len(wall_x)), 60)
    job.best = (0, 0, 0, 255 * len(wall_x))
    fixed = 1.0 / cfg.loop_sigma_linear**2
    # z along the corridor: the edge's x (z's frame) is the corridor's
    info = slam._loop_information(job, Pose2D(1.0, 0.0, 0.0))
    assert info[1, 1] == pytest.approx(fixed)
    assert info[0, 0] < 0.1 * fixed
    assert info[2, 2] == pytest.approx(1.0 / cfg.loop_sigma_angular**2)
    # z turned a quarter: the corridor lies along z's y
    info = slam._loop_information(job, Pose2D(1.0, 0.0, 0.5 * math.pi))
    assert info[0, 0] == pytest.approx(fixed) and info[1, 1] < 0.1 * fixed
    # off: the fixed information
    assert SubmapSlam(SubmapSlamConfig(loop_response_delta=0.0))._loop_information(job, Pose2D()) is None


@pytest.mark.parametrize("recentres", [0, 1])
def test_a_loop_search_at_its_windows_edge_searches_again_about_it(recentres):
    # a corner (a long wall along x, a short one along y) and a scan of it from 4 m off the prediction
    # (along the long wall, past its end), beyond the 3 m window: the best pose in the window lies at
    # its edge, the nearest to the corner, where the scan still lies on the long wall but for its end
    import types

    res = 0.05
    level = np.zeros((300, 300), dtype=np.uint8)
    for d, v in ((0, 255), (1, 128)):
        for r in (100 - d, 100 + d):
            level[r, 10:171] = np.maximum(level[r, 10:171], v)
        for c in (30 - d, 30 + d):
            level[100:130, c] = np.maximum(level[100:130, c], v)
    true = Pose2D(6.0, 4.0, 0.0)
    wall = [((c + 0.5) * res, 100.5 * res) for c in range(30, 171)] + [(30.5 * res, (r + 0.5) * res) for r in range(105, 125)]
    points = np.array([(x - true.x, y - true.y) for x, y in wall])
    slam = SubmapSlam(SubmapSlamConfig(loop_window_recentres=recentres))
    sub = types.SimpleNamespace(coarse_u8=level, anchor=0, off_x=0, off_y=0)
    job = _LoopJob(node=1, submap=sub, predicted=Pose2D(true.x + 4.0, true.y, 0.0), points=points)
    done = False
    while not done and job.stage < 3:
        _, done, _ = slam._advance_loop_job(job, 10**9)
    if not recentres:
        assert done and job.stage == 1  # given up at the window's edge
        return
    assert not done and job.stage == 3 and job.recentres == 1
    a, ix, iy, total = job.best
    assert total == 255 * job.gx.shape[1]  # the whole corner matched (the points the search takes)
    assert job.predicted.x + ix * res == pytest.approx(true.x, abs=1e-9)
    assert job.predicted.y + iy * res == pytest.approx(true.y, abs=1e-9)
    assert job.angles[a] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("from_response", [False, True])
def test_false_loops_along_a_corridor_do_not_bend_the_chain(from_response):
    # six loop edges that put the robot 1.3 m further along a corridor (x) than the chain says, as a
    # corridor of doors alike can: with the fixed information they outvote the chain; weak along the
    # corridor, as their response says, they cannot, and are dropped
    from nav_core.pose_graph import information_matrix

    cfg = SubmapSlamConfig()
    slam = SubmapSlam(cfg)
    g = slam.graph
    seq = information_matrix(cfg.sequential_sigma_linear, cfg.sequential_sigma_angular)
    corridor = np.diag([1.0 / (0.43**2 + cfg.loop_sigma_linear**2), 1.0 / cfg.loop_sigma_linear**2,
                        1.0 / cfg.loop_sigma_angular**2])
    loop = corridor if from_response else information_matrix(cfg.loop_sigma_linear, cfg.loop_sigma_angular)
    for k in range(130):  # 0.1 m steps along x, then back along x, offset 0.5 m across
        if k < 65:
            g.add_node(Pose2D(0.1 * k, 0.0, 0.0))
        else:
            g.add_node(Pose2D(0.1 * (129 - k), 0.5, math.pi))
        if k:
            g.add_edge(k - 1, k, g.pose(k).relative_to(g.pose(k - 1)), seq)
    for i, j in ((5, 122), (6, 121), (7, 120), (8, 119), (9, 118), (10, 117)):
        true = g.pose(j).relative_to(g.pose(i))
        g.add_edge(i, j, Pose2D(true.x + 1.3, true.y, true.theta), loop, robust=True)
    slam.n_loop_closures = 6
    truth = slam.node_poses().copy()
    slam._optimize(130)
    moved = np.hypot(*(slam.node_poses()[:, :2] - truth[:, :2]).T).max()
    if from_response:
        assert slam.n_loop_rejected == 6 and moved < 1e-3
    else:
        assert slam.n_loop_rejected < 6 and moved > 0.1


def test_branch_and_bound_spread_over_calls_ends_as_in_one_go():
    rng = np.random.default_rng(7)
    level0 = (rng.random((90, 110)) ** 5 * 255).astype(np.uint8)
    pyr = _pyramid(level0, 4)
    gx = rng.integers(15, 90, size=(5, 30))
    gy = rng.integers(15, 70, size=(5, 30))
    w = 12
    for min_total, ex in ((0, (0, 0, -1)), (1500, (0, 0, -1)), (0, (3, -2, 2))):
        once = _branch_and_bound(pyr, gx, gy, w, min_total, *ex)
        st, stack, top = _bnb_state(pyr, gx, w)
        calls, total_used = 0, 0
        while st[0] != 2:
            used = _bnb_advance(pyr, gx, gy, w, min_total, *ex, st, stack, top, 7)
            assert used <= 7 + 4  # a call runs over its budget by one block's children at most
            total_used += used
            calls += 1
        assert calls > 10 and total_used == st[7]
        assert _bnb_result(st) == once
    # ``first``: stops at a pose beating the minimum, which the full search would accept too
    best = _branch_and_bound(pyr, gx, gy, w, 0, 0, 0, -1)
    st, stack, top = _bnb_state(pyr, gx, w)
    _bnb_advance(pyr, gx, gy, w, best[3] // 2, 0, 0, -1, st, stack, top, 1 << 30, True)
    a, ix, iy, total = _bnb_result(st)
    assert total > best[3] // 2 and _level_score(level0, 1, gx, gy, a, ix, iy) == total
    st, stack, top = _bnb_state(pyr, gx, w)
    _bnb_advance(pyr, gx, gy, w, best[3], 0, 0, -1, st, stack, top, 1 << 30, True)
    assert _bnb_result(st)[3] == -1  # nothing beats the best


def test_tiles_given_back_are_cleared_and_reused():
    cfg = SubmapSlamConfig(max_range=8.0, no_return_range=2.0)
    pool = _TilePool(True, 16)
    items = corridor_log(6)
    grids = []
    for _ in range(2):
        grid = _Grid(cfg, lookups=True, pool=pool)
        for pose, scan in items:
            ends, has_hit = _beams(scan, cfg.max_range, cfg.no_return_range)
            grid.insert(pose.compose(scan.sensor_pose), _transform(ends, pose), has_hit)
        grids.append((grid.n_tiles, grid.dense("lo"), grid.dense("fine"), grid.n_occupied))
        grid.release()
        while pool.clear(5):
            pass
    assert grids[0][0] > 16  # the pool grew to hold the first grid ...
    capacity = pool.capacity
    assert pool.n_in_use == 0
    # ... and the second, the same scans again, took the cleared tiles: no growth, the same grid
    assert pool.capacity == capacity
    assert grids[1][0] == grids[0][0] and grids[1][3] == grids[0][3]
    assert np.array_equal(grids[1][1], grids[0][1]) and np.array_equal(grids[1][2], grids[0][2])
    # the scratch counters are zero between insertions, cleared tiles hold nothing
    assert not pool.hits.any() and not pool.misses.any() and not pool.lo.any() and not pool.seen.any()


def test_the_back_end_stays_within_its_budget_per_scan(intel_drifted):
    log, truth = intel_drifted
    budget = 6000
    config = submap_config_for(log, back_end_work_per_scan=budget)
    slam = SubmapSlam(config)
    work = []
    for item in log.scans:
        slam.process(item.odom, item.scan)
        work.append(slam.last_back_end_work)
    work = np.array(work)
    # what one step may overshoot by: the refinement, a pyramid level, an optimisation step, a finish
    level = max(s.coarse_u8.size for s in slam._submaps if s.coarse_u8 is not None) // PYRAMID_CELLS_PER_UNIT + 1
    step = STEP_UNITS_FIXED + STEP_UNITS_PER_EDGE * slam._submap_graph.n_edges
    finish = FINISH_UNITS_PER_TILE * max(1, max(s.fine_u8.size // 1024 for s in slam._submaps if s.fine_u8 is not None))
    assert work.max() <= budget + max(REFINE_UNITS, level, step) + LOOP_STEP_UNITS + finish
    # overshoot is paid back by the next scans: on average the budget holds
    assert work.mean() <= budget * 1.02
    # and the searches were done, a little at a time, and closed loops
    assert slam.n_loop_searches > 50 and slam.n_loop_closures > 10
    assert slam.n_optimizations > 0 and slam.n_optimizer_iterations > 5
    # every node rides on its submap's anchor in the submap graph
    poses = slam.node_poses()
    anchors = slam._submap_graph.poses()
    for n in (0, 57, len(poses) - 1):
        a = Pose2D(*anchors[slam._block[n]])
        p = a.compose(Pose2D(*slam._rel[n]))
        assert np.allclose([p.x, p.y], poses[n, :2], atol=1e-9)
    # once the log is over, the searches still queued are run before the last optimisation
    slam.finish()
    assert not slam._loop_jobs
    # an optimisation step is charged its fixed cost and its edges' share
    slam._opt_job, slam._pending_loops, slam._since_optimize = None, 1, config.optimize_every
    assert slam._run_optimization() == STEP_UNITS_FIXED + STEP_UNITS_PER_EDGE * slam._submap_graph.n_edges


def test_the_loop_searchs_set_up_kernels_compute_what_numpy_does_bit_for_bit():
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(1, 150))
        pts = rng.normal(size=(n, 2)) * rng.uniform(0.1, 30.0)
        if trial % 5 == 0:
            pts[: n // 2] = pts[0]  # ties
        assert _range_quantile(pts, 0.9) == float(np.quantile(np.hypot(pts[:, 0], pts[:, 1]), 0.9))
        angles = rng.uniform(-4.0, 4.0) + 0.004 * np.arange(int(rng.integers(1, 120)))
        x0, y0, res = rng.uniform(-300.0, 300.0), rng.uniform(-300.0, 300.0), 0.05
        c, si = np.cos(angles)[:, None], np.sin(angles)[:, None]
        gx = np.empty((len(angles), n), dtype=np.int64)
        gy = np.empty_like(gx)
        _rotated_cells(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), np.cos(angles),
                       np.sin(angles), x0, y0, res, gx, gy)
        assert np.array_equal(gx, np.floor(x0 + (c * pts[None, :, 0] - si * pts[None, :, 1]) / res))
        assert np.array_equal(gy, np.floor(y0 + (si * pts[None, :, 0] + c * pts[None, :, 1]) / res))
