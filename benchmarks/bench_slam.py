"""Occupancy-grid SLAM benchmark: the 100 s scripted tour of the table, seed fixed.

Run from the project root:  .venv/bin/python -m benchmarks.bench_slam

The tour (benchmarks.support.table_sim) drives the robot around the table
with its realistic odometry drift and LiDAR noise (360 beams, 10 Hz, 1 cm
sigma, 3.5 m range). Printed, not asserted:

* map agreement: IoU of occupied cells against the true occupancy.
  The truth is ``table_occupancy_grid(0.02, margin=0.5)``: the 3 x 2 m playing
  area free, the borders and everything beyond them and the granary occupied,
  on exactly the SLAM map's grid (same 2 cm cells, same origin (-0.5, -0.5) m,
  200 x 150 cells). A true obstacle cell counts when a LiDAR can reveal it:
  every visible face cell, plus any deeper obstacle cell the SLAM map has
  observed (``occupancy_iou(observable_only=True)``). Also printed: the share
  of mapped walls within one cell of a true obstacle and of true faces with a
  mapped wall within one cell.
* trajectory RMSE of the map-frame pose against the true pose, every scan.
* time per scan update, median over the scans that were matched and mapped;
  the first update (numba JIT or cache load) is printed on its own.

References computed in the same run: odometry-only mapping (no scan
matching) for the map and trajectory, and a plain-numpy implementation of the
same steps (vectorised numpy, dense ray sampling instead of the exact cell
walk) for the update time, timed on the first scans of the tour.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from benchmarks.support.report import Figure
from benchmarks.support.table_sim import LidarModel, OdometryNoise, scripted_tour
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.geometry import Pose2D, wrap_angle
from nav_core.slam import OccupancyGridSlam, SlamConfig, occupancy_iou, visible_obstacle_mask

SEED = 2026
NUMPY_SCANS = 150  # the numpy reference is timed on this many scans of the tour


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
        gx1 = (ex - info.origin.x) / res
        gy1 = (ey - info.origin.y) / res
        # dense samples along every ray, a quarter cell apart
        length = np.hypot(gx1 - g0[0], gy1 - g0[1])
        n = int(np.ceil(length.max() * 4)) + 1
        t = np.linspace(0.0, 1.0, n)[None, :]
        sx = np.floor(g0[0] + t * (gx1 - g0[0])[:, None]).astype(np.int64)
        sy = np.floor(g0[1] + t * (gy1 - g0[1])[:, None]).astype(np.int64)
        ecx, ecy = np.floor(gx1).astype(np.int64), np.floor(gy1).astype(np.int64)
        crossed = ~((sx == ecx[:, None]) & (sy == ecy[:, None]))
        inside = crossed & (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
        ray_idx = np.broadcast_to(np.arange(len(ex))[:, None], sx.shape)[inside]
        cell_idx = sy[inside] * w + sx[inside]
        # one miss per ray and cell, however many samples fell in it
        pairs = np.unique(ray_idx * (h * w) + cell_idx)
        misses = np.bincount(pairs % (h * w), minlength=h * w)
        ok = (ecx >= 0) & (ecx < w) & (ecy >= 0) & (ecy < h)
        end_idx = ecy[ok] * w + ecx[ok]
        hits = np.bincount(end_idx, minlength=h * w)
        self._hit_sum_x += np.bincount(end_idx, weights=gx1[ok], minlength=h * w)
        self._hit_sum_y += np.bincount(end_idx, weights=gy1[ok], minlength=h * w)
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
        # the fine field: max over occupied cells of a Gaussian about the cell's mean hit
        h, w = occupied.shape
        iy, ix = np.nonzero(occupied)
        idx = iy * w + ix
        count = self._hit_count[idx]
        safe = np.maximum(count, 1.0)
        mx = np.where(count > 0, self._hit_sum_x[idx] / safe, ix + 0.5)
        my = np.where(count > 0, self._hit_sum_y[idx] / safe, iy + 0.5)
        r = max(1, int(math.ceil(3.0 * cfg.fine_sigma / res)))
        off = np.arange(-r, r + 1)
        ox, oy = np.meshgrid(off, off)
        cx = ix[:, None] + ox.reshape(1, -1)
        cy = iy[:, None] + oy.reshape(1, -1)
        v = np.exp(-((cx + 0.5 - mx[:, None]) ** 2 + (cy + 0.5 - my[:, None]) ** 2) * 0.5 * (res / cfg.fine_sigma) ** 2)
        on = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        fine = np.zeros(h * w)
        np.maximum.at(fine, (cy[on] * w + cx[on]), v[on])
        self._lookup_fine = fine.reshape(h, w)

    def _match(self, points_robot: np.ndarray, predicted: Pose2D) -> tuple[Pose2D, float]:
        cfg = self.config
        n = len(points_robot)
        m = min(n, cfg.max_match_beams)
        pts = points_robot[np.floor(np.arange(m) * (n / m)).astype(np.int64)] if n > m else points_robot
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
class Measurements:
    """Everything the benchmark measures, printed by main() and turned into Figures by run()."""

    lidar: LidarModel
    samples: list
    odo_drift: float  # [m] largest odometry error over the tour
    results: list[RunResult]  # SLAM, odometry-only mapping
    numba_short: RunResult  # SLAM on the first NUMPY_SCANS scans
    numpy_short: RunResult  # the plain-numpy reference on the same scans


def measure() -> Measurements:
    """Run the tour through SLAM, odometry-only mapping and the numpy reference, seed fixed."""
    lidar, odometry = LidarModel(), OdometryNoise()
    samples = scripted_tour(np.random.default_rng(SEED), lidar=lidar, odometry=odometry)
    truth = table_occupancy_grid(0.02, 0.5)
    config = SlamConfig()
    assert config.map_info() == truth.info  # the truth is on the SLAM map's own grid
    start = samples[0].true_pose
    odo_drift = max(s.odom_pose.distance_to(s.true_pose) for s in samples)

    results = [
        run_slam("SLAM (numba)", OccupancyGridSlam(config, start), samples, truth),
        run_slam("odometry-only mapping", OccupancyGridSlam(SlamConfig(use_scan_matching=False), start),
                 samples, truth),
    ]
    short = samples[:NUMPY_SCANS]
    numba_short = run_slam(f"SLAM (numba), first {NUMPY_SCANS} scans", OccupancyGridSlam(config, start),
                           short, truth)
    numpy_short = run_slam(f"SLAM (plain numpy), first {NUMPY_SCANS} scans", NumpyOccupancyGridSlam(config, start),
                           short, truth)
    return Measurements(lidar, samples, odo_drift, results, numba_short, numpy_short)


def run() -> list[Figure]:
    """The benchmark's figures and targets (the same measurements main() prints)."""
    m = measure()
    slam, odo = m.results
    return [
        Figure("SLAM map IoU (observable cells)", slam.iou, "", 0.90, higher_is_better=True,
               note=f"odometry-only mapping {odo.iou:.3f}"),
        Figure("SLAM trajectory RMSE", slam.rmse_xy * 100, "cm", 2.0,
               note=f"odometry-only {odo.rmse_xy * 100:.2f} cm; max {slam.max_xy * 100:.2f} cm"),
        Figure("SLAM trajectory RMSE yaw", math.degrees(slam.rmse_yaw), "deg"),
        Figure("SLAM update, median", slam.median_ms, "ms", 5.0, note=f"p95 {slam.p95_ms:.2f} ms"),
        Figure(f"SLAM update, plain numpy reference, first {NUMPY_SCANS} scans", m.numpy_short.median_ms, "ms",
               note=f"{m.numpy_short.median_ms / m.numba_short.median_ms:.1f}x the numba update on the same scans"),
        Figure("SLAM first update (numba compile or cache load)", slam.first_ms, "ms", note="one-off"),
    ]


def main() -> None:
    t_start = time.perf_counter()
    m = measure()
    lidar, samples, odo_drift = m.lidar, m.samples, m.odo_drift
    results, numba_short, numpy_short = m.results, m.numba_short, m.numpy_short

    print(f"SLAM benchmark: seed {SEED}, {samples[-1].t:.0f} s tour, {len(samples)} scans at 10 Hz, "
          f"{lidar.n_beams} beams, sigma {lidar.sigma * 100:.0f} cm, range {lidar.range_max} m; "
          f"odometry drifts up to {odo_drift * 100:.1f} cm")
    print("truth: table_occupancy_grid(0.02, margin=0.5), the SLAM map's grid (2 cm, origin (-0.5, -0.5), 200 x 150); "
          "IoU counts visible faces + observed deeper obstacle cells")
    print()
    header = (f"{'run':<38} {'IoU':>6} {'walls<=1c':>10} {'faces<=1c':>10} {'RMSE xy':>9} {'max xy':>8} "
              f"{'RMSE yaw':>9} {'median':>8} {'p95':>8} {'first':>9} {'updates':>8}")
    print(header)
    print("-" * len(header))
    for r in results + [numba_short, numpy_short]:
        print(f"{r.name:<38} {r.iou:6.3f} {r.wall_precision:10.3f} {r.wall_recall:10.3f} "
              f"{r.rmse_xy * 100:7.2f}cm {r.max_xy * 100:6.2f}cm {math.degrees(r.rmse_yaw):7.2f}deg "
              f"{r.median_ms:6.2f}ms {r.p95_ms:6.2f}ms {r.first_ms:7.1f}ms {r.n_updates:8d}")
    print()
    slam = results[0]
    print(f"targets: IoU >= 0.90 -> {slam.iou:.3f}; trajectory RMSE <= 2 cm -> {slam.rmse_xy * 100:.2f} cm; "
          f"update <= 5 ms -> {slam.median_ms:.2f} ms median")
    print(f"scan matching vs odometry only: RMSE {slam.rmse_xy * 100:.2f} vs {results[1].rmse_xy * 100:.2f} cm, "
          f"IoU {slam.iou:.3f} vs {results[1].iou:.3f}")
    print(f"numba vs plain numpy (same {NUMPY_SCANS} scans): {numba_short.median_ms:.2f} vs "
          f"{numpy_short.median_ms:.2f} ms median, {numpy_short.median_ms / numba_short.median_ms:.1f}x faster")
    print(f"first update (numba JIT compile or on-disk cache load): {slam.first_ms:.0f} ms, "
          f"excluded from the medians; total run {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
