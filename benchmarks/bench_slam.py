"""Occupancy-grid SLAM benchmark: five 100 s tours of the table under three LiDAR noise models, seeds fixed.

Run from the project root:  .venv/bin/python -m benchmarks.bench_slam

Each tour (benchmarks.support.table_sim.benchmark_tours: the original loop,
the loop reversed at 0.6 m/s, a figure-eight, lawnmower rows, seeded random
waypoints) drives the robot about the table with its realistic odometry
drift (10-50 cm over a tour), a scan every 0.1 s, under each LiDAR model:

* ``1 cm``: the project's sensor, 360 beams, 1 cm sigma, 3.5 m range;
* ``1.5 cm + 1% scale``: the same with 1.5 cm sigma and every range read 1 % long;
* ``RPLIDAR A2``: the env's ``realistic`` preset (400 beams, 2 mm + 1 % of
  the range, grazing-angle dropouts, spurious short returns, mixed pixels at
  depth steps) with the unit's range scale at the edge of its +-1 % spread
  (1.01).

Printed, not asserted, for every (tour, noise model):

* map agreement: IoU of occupied cells against the true occupancy.
  The truth is ``table_occupancy_grid(0.02, margin=0.5)``: the 3 x 2 m playing
  area free, the borders and everything beyond them and the granary occupied,
  on exactly the SLAM map's grid (same 2 cm cells, same origin (-0.5, -0.5) m,
  200 x 150 cells). A true obstacle cell counts when a LiDAR can reveal it:
  every visible face cell, plus any deeper obstacle cell the SLAM map has
  observed (``occupancy_iou(observable_only=True)``).
* trajectory RMSE and largest error of the map-frame pose against the true
  pose, every scan.
* time per scan update, median over the scans that were matched and mapped;
  the first update (numba JIT or cache load) is printed on its own.

and, per noise model, the worst over the tours, which carries the targets
(IoU >= 0.90, RMSE <= 2 cm, max <= 5 cm). SLAM runs with SlamConfig's
defaults and the range scale calibration against the odometry on
(BENCH_CONFIG; off by default). Five more random-waypoint tours
(HELD_OUT_SEEDS, their own LiDAR and odometry draws), not tuned on, are run
through SLAM and their worst reported apart; ``--held-out-seeds`` runs any
others instead (``--held-out-only`` without the fixed tours), so that the
worst case can be looked for on tours nothing was chosen on. References computed in the same
run: odometry-only mapping (no scan matching) on every tour, and a
plain-numpy implementation of the scan-to-map steps (vectorised numpy, dense
ray sampling instead of the exact cell walk) for the update time, timed on
the first scans of the first tour.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from benchmarks.support.cli import seed_list
from benchmarks.support.report import Figure
from benchmarks.support.table_sim import LIDAR_MODELS, benchmark_tours, random_waypoint_tour, tour_samples
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.geometry import Pose2D, wrap_angle
from nav_core.slam import OccupancyGridSlam, SlamConfig, occupancy_iou, visible_obstacle_mask

SEED = 2026
TOUR_SEED = 7  # the random-waypoint tour's draw
# random-waypoint tours reported on their own: 11-13 were looked at once when the hit depth was chosen
# (1.5 cm lost faces on 11), 14-15 only after every default was fixed
HELD_OUT_SEEDS = (11, 12, 13, 14, 15)
HELD_OUT_SEED = 5000  # their LiDAR and odometry draws: HELD_OUT_SEED + 100 * (seed - 11) + noise model's index
NUMPY_SCANS = 150  # the numpy reference is timed on this many scans of the first tour
NOISE_MODELS = LIDAR_MODELS
# the defaults, with the LiDAR's range scale calibrated against the odometry (off by default)
BENCH_CONFIG = SlamConfig(range_calibration=True)
IOU_TARGET = 0.90
RMSE_TARGET = 2.0  # [cm]
MAX_TARGET = 5.0  # [cm]
UPDATE_TARGET = 5.0  # [ms]


@dataclass
class RunResult:
    name: str
    rmse_xy: float
    max_xy: float
    rmse_yaw: float
    iou: float
    wall_precision: float
    wall_recall: float
    median_ms: float
    p95_ms: float
    first_ms: float
    n_updates: int


class NumpyOccupancyGridSlam(OccupancyGridSlam):
    """The same SLAM steps written with vectorised numpy only: the speed reference."""

    def _integrate(self, points_robot: np.ndarray, pose: Pose2D, sensor_pose: Pose2D) -> None:
        cfg = self.config
        info = self.info
        res = info.resolution
        h, w = info.height, info.width
        sensor = pose.compose(sensor_pose)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        ex = pose.x + c * points_robot[:, 0] - s * points_robot[:, 1]
        ey = pose.y + s * points_robot[:, 0] + c * points_robot[:, 1]
        g0 = np.array([(sensor.x - info.origin.x) / res, (sensor.y - info.origin.y) / res])
        rx = (ex - info.origin.x) / res
        ry = (ey - info.origin.y) / res
        length = np.maximum(np.hypot(rx - g0[0], ry - g0[1]), 1e-12)
        # the hit's cell hit_depth behind the end point; cleared up to the free-space margin short of it
        f_hit = 1.0 + cfg.hit_depth / (res * length)
        gx1, gy1 = g0[0] + f_hit * (rx - g0[0]), g0[1] + f_hit * (ry - g0[1])
        f_free = np.maximum(length + (cfg.hit_depth - cfg.free_space_margin) / res
                            - cfg.free_space_margin_per_m * length, 0.0) / length
        fx, fy = g0[0] + f_free * (rx - g0[0]), g0[1] + f_free * (ry - g0[1])
        # dense samples along every ray, a quarter cell apart
        n = int(np.ceil(length.max() * 4)) + 1
        t = np.linspace(0.0, 1.0, n)[None, :]
        sx = np.floor(g0[0] + t * (fx - g0[0])[:, None]).astype(np.int64)
        sy = np.floor(g0[1] + t * (fy - g0[1])[:, None]).astype(np.int64)
        fcx, fcy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
        ecx, ecy = np.floor(gx1).astype(np.int64), np.floor(gy1).astype(np.int64)
        crossed = ~((sx == fcx[:, None]) & (sy == fcy[:, None])) & (f_free > 0)[:, None]
        inside = crossed & (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
        ray_idx = np.broadcast_to(np.arange(len(ex))[:, None], sx.shape)[inside]
        cell_idx = sy[inside] * w + sx[inside]
        # one miss per ray and cell, however many samples fell in it
        pairs = np.unique(ray_idx * (h * w) + cell_idx)
        misses = np.bincount(pairs % (h * w), minlength=h * w)
        ok = (ecx >= 0) & (ecx < w) & (ecy >= 0) & (ecy < h)
        end_idx = ecy[ok] * w + ecx[ok]
        hits = np.bincount(end_idx, minlength=h * w)
        self._hit_sum_x += np.bincount(end_idx, weights=rx[ok], minlength=h * w)
        self._hit_sum_y += np.bincount(end_idx, weights=ry[ok], minlength=h * w)
        self._hit_count += hits
        touched = (hits + misses) > 0
        delta = np.where(hits >= misses, cfg.hit_log_odds, cfg.miss_log_odds)
        flat = self._log_odds.reshape(-1)
        flat[touched] = np.clip(flat[touched] + delta[touched], cfg.min_log_odds, cfg.max_log_odds)
        self._observed.reshape(-1)[touched] = 1
        self._rebuild_lookups()

    def _rebuild_lookups(self) -> None:
        cfg = self.config
        res = self.info.resolution
        occupied = self._log_odds >= self._l_occupied
        self._occupied_cells = int(occupied.sum())
        k = self._kernel_coarse
        self._lookup_coarse = np.minimum(ndimage.convolve(occupied.astype(np.float64), k, mode="constant"), 1.0)
        # the fine field: max over occupied cells of a Gaussian about the cell's mean hit, its amplitude
        # the cell's hit count over the largest of the occupied cells in its 3 x 3 neighbourhood
        h, w = occupied.shape
        counts = np.where(occupied, self._hit_count.reshape(h, w), 0.0)
        peak = ndimage.maximum_filter(counts, size=3, mode="constant")
        iy, ix = np.nonzero(occupied)
        idx = iy * w + ix
        count = self._hit_count[idx]
        keep = count > 0  # an occupied cell without hits (inside a loaded map's walls) adds nothing
        iy, ix, idx, count = iy[keep], ix[keep], idx[keep], count[keep]
        amplitude = count / peak[iy, ix]
        mx = self._hit_sum_x[idx] / count
        my = self._hit_sum_y[idx] / count
        r = max(1, int(math.ceil(3.0 * cfg.fine_sigma / res)))
        off = np.arange(-r, r + 1)
        ox, oy = np.meshgrid(off, off)
        cx = ix[:, None] + ox.reshape(1, -1)
        cy = iy[:, None] + oy.reshape(1, -1)
        v = amplitude[:, None] * np.exp(-((cx + 0.5 - mx[:, None]) ** 2 + (cy + 0.5 - my[:, None]) ** 2)
                                        * 0.5 * (res / cfg.fine_sigma) ** 2)
        on = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        fine = np.zeros(h * w)
        np.maximum.at(fine, (cy[on] * w + cx[on]), v[on])
        self._lookup_fine = fine.reshape(h, w)

    def _match(self, points_robot: np.ndarray, predicted: Pose2D) -> tuple[Pose2D, float]:
        cfg = self.config

        def subsample(limit):
            n = len(points_robot)
            m = min(n, limit)
            return points_robot[np.floor(np.arange(m) * (n / m)).astype(np.int64)] if n > m else points_robot

        pts = subsample(cfg.max_match_beams)
        res = self.info.resolution
        o = self.info.origin
        ivl, iva = 1.0 / cfg.prior_linear_sigma**2, 1.0 / cfg.prior_angular_sigma**2
        wgt = cfg.odometry_prior_weight

        def penalty(dx, dy, dth):
            return 0.5 * wgt * ((dx * dx + dy * dy) * ivl + dth * dth * iva)

        # coarse: all angles x all offsets at once, nearest-cell lookups
        n_lin = int(round(cfg.coarse_linear_window / cfg.coarse_linear_step))
        n_ang = int(round(cfg.coarse_angular_window / cfg.coarse_angular_step))
        lin = np.arange(-n_lin, n_lin + 1) * cfg.coarse_linear_step
        ang = np.arange(-n_ang, n_ang + 1) * cfg.coarse_angular_step
        th = predicted.theta + ang
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        rx = c * pts[:, 0] - s * pts[:, 1]  # (A, P)
        ry = s * pts[:, 0] + c * pts[:, 1]
        dx, dy = np.meshgrid(lin, lin, indexing="ij")
        dx, dy = dx.reshape(-1), dy.reshape(-1)
        lut = self._lookup_coarse
        hgt, wid = lut.shape
        gx = np.floor((predicted.x + dx[None, :, None] + rx[:, None, :] - o.x) / res).astype(np.int64)
        gy = np.floor((predicted.y + dy[None, :, None] + ry[:, None, :] - o.y) / res).astype(np.int64)
        ok = (gx >= 0) & (gx < wid) & (gy >= 0) & (gy < hgt)
        vals = np.where(ok, lut[np.clip(gy, 0, hgt - 1), np.clip(gx, 0, wid - 1)], 0.0)
        score = vals.mean(axis=2) - penalty(dx[None, :], dy[None, :], ang[:, None])
        a, j = np.unravel_index(int(np.argmax(score)), score.shape)
        x, y, t = predicted.x + dx[j], predicted.y + dy[j], th[a]

        # fine: hill-climb over the 27 neighbours with bilinear lookups, halving steps
        fine = self._lookup_fine
        pts = subsample(cfg.max_refine_beams)

        def responses(xs, ys, ts):
            cc, ss = np.cos(ts)[:, None], np.sin(ts)[:, None]
            u = (xs[:, None] + cc * pts[:, 0] - ss * pts[:, 1] - o.x) / res - 0.5
            v = (ys[:, None] + ss * pts[:, 0] + cc * pts[:, 1] - o.y) / res - 0.5
            i0, j0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
            fu, fv = u - i0, v - j0
            total = np.zeros(u.shape)
            for di, dj, wt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
                ii, jj = i0 + di, j0 + dj
                good = (ii >= 0) & (ii < wid) & (jj >= 0) & (jj < hgt)
                total += np.where(good, wt * fine[np.clip(jj, 0, hgt - 1), np.clip(ii, 0, wid - 1)], 0.0)
            return total.mean(axis=1)

        grid3 = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")).reshape(3, -1).T
        grid3 = grid3[np.any(grid3 != 0, axis=1)]
        resp = float(responses(np.array([x]), np.array([y]), np.array([t]))[0])
        best = resp - penalty(x - predicted.x, y - predicted.y, t - predicted.theta)
        lstep, astep = cfg.coarse_linear_step, cfg.coarse_angular_step
        while True:
            lstep = max(0.5 * lstep, cfg.fine_linear_resolution)
            astep = max(0.5 * astep, cfg.fine_angular_resolution)
            for _ in range(8):
                xs = x + grid3[:, 1] * lstep
                ys = y + grid3[:, 2] * lstep
                ts = t + grid3[:, 0] * astep
                r = responses(xs, ys, ts)
                sc = r - penalty(xs - predicted.x, ys - predicted.y, ts - predicted.theta)
                k = int(np.argmax(sc))
                if sc[k] <= best:
                    break
                best, resp, x, y, t = float(sc[k]), float(r[k]), float(xs[k]), float(ys[k]), float(ts[k])
            if lstep <= cfg.fine_linear_resolution and astep <= cfg.fine_angular_resolution:
                break
        return Pose2D(x, y, wrap_angle(t)), resp


def walls_within_one_cell(estimate, truth) -> tuple[float, float]:
    """(mapped walls within one cell of a true obstacle, true faces with a mapped wall within one cell)."""
    square = np.ones((3, 3), dtype=bool)
    est = estimate.occupied_mask()
    faces = visible_obstacle_mask(truth)
    precision = np.count_nonzero(est & ndimage.binary_dilation(truth.occupied_mask(), square))
    recall = np.count_nonzero(faces & ndimage.binary_dilation(est, square))
    return precision / max(1, np.count_nonzero(est)), recall / max(1, np.count_nonzero(faces))


def run_slam(name: str, slam: OccupancyGridSlam, samples, truth) -> RunResult:
    """Feed the tour to ``slam`` and score its trajectory, map and update time."""
    times, errs, yaws = [], [], []
    first_ms = math.nan
    for i, s in enumerate(samples):
        t0 = time.perf_counter()
        result = slam.process(s.odom_pose, s.scan)
        dt = time.perf_counter() - t0
        if i == 0:
            first_ms = 1e3 * dt
        elif result.integrated:
            times.append(dt)
        errs.append(result.pose.distance_to(s.true_pose))
        yaws.append(wrap_angle(result.pose.theta - s.true_pose.theta))
    grid = slam.occupancy_grid()
    errs_a, yaws_a, times_a = np.array(errs), np.array(yaws), np.array(times) * 1e3
    precision, recall = walls_within_one_cell(grid, truth)
    return RunResult(
        name,
        float(np.sqrt(np.mean(errs_a**2))),
        float(errs_a.max()),
        float(np.sqrt(np.mean(yaws_a**2))),
        occupancy_iou(grid, truth),
        precision,
        recall,
        float(np.median(times_a)) if len(times_a) else math.nan,
        float(np.percentile(times_a, 95)) if len(times_a) else math.nan,
        first_ms,
        slam.n_integrated,
    )


@dataclass
class Case:
    """One (tour, noise model) pair: SLAM and odometry-only mapping on the same samples."""

    tour: str
    noise: str
    odo_drift: float  # [m] largest odometry error over the tour
    n_scans: int
    slam: RunResult
    odometry_only: RunResult | None


@dataclass
class Measurements:
    """Everything the benchmark measures, printed by main() and turned into Figures by run()."""

    cases: list[Case]
    held_out: list[Case]  # random-waypoint tours of HELD_OUT_SEEDS, SLAM only (odometry_only is None)
    numba_short: RunResult | None  # SLAM on the first NUMPY_SCANS scans of the first tour, 1 cm noise
    numpy_short: RunResult | None  # the plain-numpy reference on the same scans (None without the fixed tours)
    first_ms: float  # the very first update of the run (numba compile or cache load)
    wall_s: float


def held_out_draw(seed: int, noise_index: int) -> int:
    """The LiDAR and odometry draw of held-out random tour ``seed`` under the ``noise_index``-th model."""
    return HELD_OUT_SEED + 100 * (seed - HELD_OUT_SEEDS[0]) + noise_index


def measure(config: SlamConfig | None = None, duration: float = 100.0, n_tours: int | None = None,
            held_out: bool | tuple[int, ...] = True, fixed: bool = True) -> Measurements:
    """Every tour under every noise model through SLAM and odometry-only mapping, seeds fixed (not
    without ``fixed``); then the held-out random tours under every noise model through SLAM: those of
    HELD_OUT_SEEDS (``held_out`` True), none (False) or those of the seeds given."""
    seeds = HELD_OUT_SEEDS if held_out is True else tuple(held_out or ())
    bad = [s for s in seeds if int(s) != s or s < 0]
    if bad:
        raise ValueError(f"held-out tour seeds must be whole numbers >= 0 (got {bad})")
    t_start = time.perf_counter()
    truth = table_occupancy_grid(0.02, 0.5)
    config = config or BENCH_CONFIG
    assert config.map_info() == truth.info  # the truth is on the SLAM map's own grid
    odometry_only = replace(config, use_scan_matching=False)
    tours = benchmark_tours(TOUR_SEED)[:n_tours] if fixed else []
    cases = []
    first_ms = math.nan
    short = None
    for ti, tour in enumerate(tours):
        for ni, (noise, lidar) in enumerate(NOISE_MODELS.items()):
            samples = tour_samples(tour, lidar, SEED + 100 * ti + ni, duration)
            if short is None:
                short = samples[:NUMPY_SCANS]
            start = samples[0].true_pose
            slam = run_slam("SLAM", OccupancyGridSlam(config, start), samples, truth)
            if math.isnan(first_ms):
                first_ms = slam.first_ms
            odo = run_slam("odometry only", OccupancyGridSlam(odometry_only, start), samples, truth)
            drift = max(s.odom_pose.distance_to(s.true_pose) for s in samples)
            cases.append(Case(tour.name, noise, drift, len(samples), slam, odo))
    held = []
    for seed in seeds:
        tour = random_waypoint_tour(np.random.default_rng(int(seed)))
        for ni, (noise, lidar) in enumerate(NOISE_MODELS.items()):
            samples = tour_samples(tour, lidar, held_out_draw(int(seed), ni), duration)
            slam = run_slam("SLAM", OccupancyGridSlam(config, samples[0].true_pose), samples, truth)
            if math.isnan(first_ms):
                first_ms = slam.first_ms
            drift = max(s.odom_pose.distance_to(s.true_pose) for s in samples)
            held.append(Case(f"random-{seed}", noise, drift, len(samples), slam, None))
    if short is None:
        return Measurements(cases, held, None, None, first_ms, time.perf_counter() - t_start)
    start = short[0].true_pose
    # the reference covers the scan-to-map steps only: both run without the pose-graph back end
    front_end = replace(config, use_loop_closure=False)
    numba_short = run_slam(f"SLAM (numba), first {NUMPY_SCANS} scans", OccupancyGridSlam(front_end, start),
                           short, truth)
    numpy_short = run_slam(f"SLAM (plain numpy), first {NUMPY_SCANS} scans",
                           NumpyOccupancyGridSlam(front_end, start), short, truth)
    return Measurements(cases, held, numba_short, numpy_short, first_ms, time.perf_counter() - t_start)


def worst_by_noise(cases: list[Case]) -> dict[str, dict[str, tuple[float, str]]]:
    """Per noise model: the worst IoU, RMSE and max error over the tours, each with its tour."""
    out: dict[str, dict[str, tuple[float, str]]] = {}
    for noise in dict.fromkeys(c.noise for c in cases):
        group = [c for c in cases if c.noise == noise]
        iou = min(group, key=lambda c: c.slam.iou)
        rmse = max(group, key=lambda c: c.slam.rmse_xy)
        mx = max(group, key=lambda c: c.slam.max_xy)
        odo = [c.odometry_only for c in group if c.odometry_only is not None]
        odo_iou = max((o.iou for o in odo), default=math.nan)
        odo_rmse = min((o.rmse_xy for o in odo), default=math.nan)
        out[noise] = {
            "iou": (iou.slam.iou, iou.tour),
            "rmse": (rmse.slam.rmse_xy * 100, rmse.tour),
            "max": (mx.slam.max_xy * 100, mx.tour),
            "odo_iou": (odo_iou, ""),
            "odo_rmse": (odo_rmse * 100, ""),
        }
    return out


def update_times(cases: list[Case]) -> tuple[float, float]:
    """(median, worst p95) of the per-case median update times [ms]."""
    medians = [c.slam.median_ms for c in cases]
    return float(np.median(medians)), float(max(c.slam.p95_ms for c in cases))


def run() -> list[Figure]:
    """The benchmark's figures and targets (the same measurements main() prints)."""
    m = measure()
    figures = []
    for noise, w in worst_by_noise(m.cases).items():
        figures += [
            Figure(f"SLAM map IoU, worst of {len(m.cases) // len(NOISE_MODELS)} tours, {noise}", w["iou"][0], "",
                   IOU_TARGET, higher_is_better=True,
                   note=f"{w['iou'][1]}; odometry-only mapping at best {w['odo_iou'][0]:.3f}"),
            Figure(f"SLAM trajectory RMSE, worst tour, {noise}", w["rmse"][0], "cm", RMSE_TARGET,
                   note=f"{w['rmse'][1]}; odometry-only at best {w['odo_rmse'][0]:.2f} cm"),
            Figure(f"SLAM trajectory max error, worst tour, {noise}", w["max"][0], "cm", MAX_TARGET,
                   note=w["max"][1]),
        ]
    for noise, w in worst_by_noise(m.held_out).items():
        figures.append(Figure(f"SLAM map IoU, worst of {len(HELD_OUT_SEEDS)} held-out tours, {noise}", w["iou"][0], "",
                              IOU_TARGET, higher_is_better=True,
                              note=f"{w['iou'][1]}; RMSE {w['rmse'][0]:.2f} cm, max {w['max'][0]:.2f} cm at worst"))
    median, p95 = update_times(m.cases)
    figures += [
        Figure("SLAM update, median", median, "ms", UPDATE_TARGET,
               note=f"median of the {len(m.cases)} runs' medians; worst run's p95 {p95:.2f} ms"),
        Figure(f"SLAM scan-to-map update, plain numpy reference, first {NUMPY_SCANS} scans",
               m.numpy_short.median_ms, "ms",
               note=f"{m.numpy_short.median_ms / m.numba_short.median_ms:.1f}x the numba update on the same scans"),
        Figure("SLAM first update (numba compile or cache load)", m.first_ms, "ms", note="one-off"),
    ]
    return figures


def print_report(m: Measurements) -> None:
    """The per-(tour, noise model) table, the worst cases against the targets, the update times."""
    header = (f"{'tour':<15} {'noise model':<18} {'odo drift':>9} {'IoU':>6} {'RMSE':>8} {'max':>8} {'RMSE yaw':>9} "
              f"{'median':>8} {'p95':>8} {'| odo-only IoU':>14} {'RMSE':>8}")
    print(header)
    print("-" * len(header))
    for c in m.cases + m.held_out:
        r, o = c.slam, c.odometry_only
        odo = f"| {o.iou:12.3f} {o.rmse_xy * 100:6.2f}cm" if o is not None else "|"
        print(f"{c.tour:<15} {c.noise:<18} {c.odo_drift * 100:7.1f}cm {r.iou:6.3f} {r.rmse_xy * 100:6.2f}cm "
              f"{r.max_xy * 100:6.2f}cm {math.degrees(r.rmse_yaw):7.2f}deg {r.median_ms:6.2f}ms {r.p95_ms:6.2f}ms "
              f"{odo}")
    print()
    targets = f"targets: IoU >= {IOU_TARGET}, RMSE <= {RMSE_TARGET} cm, max <= {MAX_TARGET} cm"
    if m.cases:
        print(f"worst over the tours ({targets}):")
        for noise, w in worst_by_noise(m.cases).items():
            iou, rmse, mx = w["iou"], w["rmse"], w["max"]
            met = [iou[0] >= IOU_TARGET, rmse[0] <= RMSE_TARGET, mx[0] <= MAX_TARGET]
            print(f"  {noise:<18} IoU {iou[0]:.3f} ({iou[1]}), RMSE {rmse[0]:.2f} cm ({rmse[1]}), "
                  f"max {mx[0]:.2f} cm ({mx[1]}); targets met {sum(met)}/3; "
                  f"odometry-only: IoU at best {w['odo_iou'][0]:.3f}, RMSE at best {w['odo_rmse'][0]:.2f} cm")
    if m.held_out:
        names = list(dict.fromkeys(c.tour for c in m.held_out))
        shown = ", ".join(names) if len(names) <= 6 else f"{names[0]} ... {names[-1]}"
        print(f"worst over the {len(names)} held-out random tours ({shown}; {targets}):")
        for noise, w in worst_by_noise(m.held_out).items():
            iou, rmse, mx = w["iou"], w["rmse"], w["max"]
            met = [iou[0] >= IOU_TARGET, rmse[0] <= RMSE_TARGET, mx[0] <= MAX_TARGET]
            print(f"  {noise:<18} IoU {iou[0]:.3f} ({iou[1]}), RMSE {rmse[0]:.2f} cm ({rmse[1]}), "
                  f"max {mx[0]:.2f} cm ({mx[1]}); targets met {sum(met)}/3")
    median, p95 = update_times(m.cases or m.held_out)  # the fixed tours' (the held-out ones' without them)
    print(f"update: median of the runs' medians {median:.2f} ms (target <= {UPDATE_TARGET} ms), "
          f"worst run's p95 {p95:.2f} ms")
    if m.numba_short is not None and m.numpy_short is not None:
        print(f"numba vs plain numpy (same {NUMPY_SCANS} scans): {m.numba_short.median_ms:.2f} vs "
              f"{m.numpy_short.median_ms:.2f} ms median, {m.numpy_short.median_ms / m.numba_short.median_ms:.1f}x faster")
    print(f"first update (numba JIT compile or on-disk cache load): {m.first_ms:.0f} ms, excluded from the medians; "
          f"total run {m.wall_s:.0f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="40 s tours instead of 100 s (the same 5 tours x 3 noise models)")
    parser.add_argument("--held-out-seeds", type=seed_list, default=list(HELD_OUT_SEEDS), metavar="SEEDS",
                        help="the random-waypoint tours held out, as seeds: 100-119 or 11,12,40 (default: "
                             f"{','.join(map(str, HELD_OUT_SEEDS))})")
    parser.add_argument("--held-out-only", action="store_true",
                        help="only the held-out tours (not the five fixed ones, nor the numpy reference)")
    args = parser.parse_args()
    duration = 40.0 if args.quick else 100.0
    fixed = "" if args.held_out_only else f"{len(benchmark_tours(TOUR_SEED))} tours + "
    print(f"SLAM benchmark: seed {SEED}, {fixed}{len(args.held_out_seeds)} held-out random tours of {duration:.0f} s "
          f"x {len(NOISE_MODELS)} LiDAR models ({', '.join(NOISE_MODELS)}), a scan every 0.1 s; "
          "SlamConfig defaults with range_calibration=True")
    print("truth: table_occupancy_grid(0.02, margin=0.5), the SLAM map's grid (2 cm, origin (-0.5, -0.5), 200 x 150); "
          "IoU counts visible faces + observed deeper obstacle cells")
    print()
    print_report(measure(duration=duration, held_out=tuple(args.held_out_seeds), fixed=not args.held_out_only))


if __name__ == "__main__":
    main()
