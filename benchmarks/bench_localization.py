"""Benchmark of the particle-filter localizer on scripted 100 s table tours.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_localization

Prints, with the seeds fixed: tracking RMSE over the main tour and over five
more noise draws of it; the worst tracking RMSE of five different tours
(those of ``bench_slam``: loop, reverse-fast, figure-eight, back-and-forth,
random) under each of the three LiDAR models of
:data:`~benchmarks.support.table_sim.LIDAR_MODELS` (the project's 1 cm
sensor, 1.5 cm with a 1 % range scale error, an RPLIDAR A2-class unit
reading 1 % long), the filter's configuration as the env uses it (``ENV_NAV.amcl``:
nav_core's defaults with a floor of 300 particles; no range calibration); kidnapped-robot recovery times over 10 seeded trials on each
model (``--kidnap-seeds`` plays others); and the time of one filter update at 500 particles and 60 beams next
to a plain-numpy implementation of the same update. Prints figures; asserts
nothing.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.support.cli import seed_list
from benchmarks.support.report import Figure
from benchmarks.support.table_sim import (LIDAR_MODELS, LidarModel, OdometryNoise, TourSample, benchmark_tours,
                                          scripted_tour, tour_samples)
from eurobot_gym.config import ENV_NAV
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.geometry import Pose2D, angle_diff
from nav_core.grid import OccupancyGrid
from nav_core.laser import LaserScan
from nav_core.localization import (
    AmclConfig,
    ParticleFilter,
    kld_sample_limit,
    low_variance_resample,
    odometry_increment,
    select_beams,
)

TOUR_SEED = 2026
FILTER_SEED = 7
KIDNAP_SEEDS = tuple(range(100, 110))
EXTRA_TOUR_SEEDS = tuple(range(1, 6))  # tracking on other odometry/LiDAR noise draws
MATRIX_TOUR_SEED = 7  # benchmark_tours' random tour (bench_slam's)
MATRIX_SEED = 4000  # the odometry and LiDAR draws of tour k under model m: MATRIX_SEED + 100 k + m
MAP_RESOLUTION = 0.01  # [m]: cell edges fall on the table's walls and the granary
MAP_MARGIN = 0.05  # [m]: the borders are rasterised where they stand
RECOVERY_ERROR = 0.05  # [m]
RECOVERY_HOLD = 1.0  # [s] the error must stay below RECOVERY_ERROR this long
RECOVERY_WINDOW = 10.0  # [s] simulated after each kidnapping
ENV_AMCL = ENV_NAV.amcl  # the filter as EurobotMission-v0 runs it


def table_grid() -> OccupancyGrid:
    """The static table map the filter localizes against."""
    return table_occupancy_grid(MAP_RESOLUTION, margin=MAP_MARGIN)


# --- tracking -------------------------------------------------------------------


@dataclass
class TrackingResult:
    rmse_xy: float  # [m]
    rmse_yaw: float  # [rad]
    max_xy: float  # [m]
    odom_drift_xy: float  # [m] largest odometry error over the tour
    odom_drift_yaw: float  # [rad]
    updates: int
    samples: int


def run_tracking(grid: OccupancyGrid, samples: list[TourSample], seed: int) -> TrackingResult:
    """Track the tour from /initialpose drawn around the true start (2 cm, 2 degrees)."""
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(grid, ENV_AMCL, rng)
    cov = np.diag([0.02**2, 0.02**2, math.radians(2.0) ** 2])
    start = samples[0].true_pose
    guess = rng.multivariate_normal(start.as_array(), cov)
    pf.initialize(Pose2D.from_array(guess), cov)
    err_xy, err_yaw = [], []
    updates = 0
    for s in samples:
        updates += pf.update(s.odom_pose, s.scan)
        p = pf.pose_in_map(s.odom_pose)
        err_xy.append(p.distance_to(s.true_pose))
        err_yaw.append(angle_diff(p.theta, s.true_pose.theta))
    exy, eyaw = np.array(err_xy), np.array(err_yaw)
    drift_xy = max(s.odom_pose.distance_to(s.true_pose) for s in samples)
    drift_yaw = max(abs(angle_diff(s.odom_pose.theta, s.true_pose.theta)) for s in samples)
    return TrackingResult(
        float(np.sqrt(np.mean(exy**2))), float(np.sqrt(np.mean(eyaw**2))), float(exy.max()),
        drift_xy, drift_yaw, updates, len(samples),
    )


# --- kidnapping -----------------------------------------------------------------


@dataclass
class KidnapResult:
    seed: int
    t_kidnap: float  # [s]
    jump: float  # [m]
    turn: float  # [rad]
    recovery: float  # [s] after the kidnapping; inf if not within the window


def kidnap_destination(pose: Pose2D, rng: np.random.Generator) -> Pose2D:
    """A pose 0.5-1.0 m from ``pose``, at least 0.2 m from the borders and below the granary, any yaw."""
    while True:
        dist = rng.uniform(0.5, 1.0)
        bearing = rng.uniform(-math.pi, math.pi)
        x, y = pose.x + dist * math.cos(bearing), pose.y + dist * math.sin(bearing)
        if 0.2 <= x <= 2.8 and 0.2 <= y <= 1.35:
            return Pose2D(x, y, rng.uniform(-math.pi, math.pi))


def run_kidnap(grid: OccupancyGrid, seed: int, lidar: LidarModel | None = None) -> KidnapResult:
    """Track from the start, get carried away unseen, and time the recovery (``lidar``: the
    scans' model, by default the project's 1 cm sensor)."""
    rng = np.random.default_rng(seed)
    t_kidnap = float(np.round(rng.uniform(15.0, 60.0), 1))
    before = scripted_tour(np.random.default_rng(0), duration=t_kidnap)[-1].true_pose
    target = kidnap_destination(before, rng)
    samples = scripted_tour(rng, duration=t_kidnap + RECOVERY_WINDOW, kidnap=(t_kidnap, target), lidar=lidar)
    pf = ParticleFilter(grid, ENV_AMCL, rng)
    pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-3]))
    below_since = None
    recovery = math.inf
    for s in samples:
        pf.update(s.odom_pose, s.scan)
        if s.t < t_kidnap:
            continue
        err = pf.pose_in_map(s.odom_pose).distance_to(s.true_pose)
        if err < RECOVERY_ERROR:
            below_since = s.t if below_since is None else below_since
            if s.t - below_since >= RECOVERY_HOLD - 1e-9:
                recovery = below_since - t_kidnap
                break
        else:
            below_since = None
    return KidnapResult(seed, t_kidnap, before.distance_to(target),
                        abs(angle_diff(target.theta, before.theta)), recovery)


# --- update time ----------------------------------------------------------------


class NumpyReferenceFilter:
    """The same update (motion, likelihood field, KLD low-variance resampling) in plain numpy.

    Independent of the numba kernels; shares only the map's signed distance
    values and the odometry decomposition, so the ratio measures the kernels.
    """

    def __init__(self, pf: ParticleFilter, rng: np.random.Generator) -> None:
        self.cfg = pf.config
        self.field = pf.field
        self.rng = rng
        self.poses = pf.particles.poses.copy()
        self.weights = np.full(len(self.poses), 1.0 / len(self.poses))

    def _distance(self, pts: np.ndarray) -> np.ndarray:
        info, vals, cap = self.field.info, self.field.values, self.field.max_distance
        gx = (pts[..., 0] - info.origin.x) / info.resolution - 0.5
        gy = (pts[..., 1] - info.origin.y) / info.resolution - 0.5
        h, w = vals.shape
        ok = (gx >= 0) & (gy >= 0) & (gx < w - 1) & (gy < h - 1)
        ix = np.where(ok, gx, 0).astype(np.int64)
        iy = np.where(ok, gy, 0).astype(np.int64)
        fx, fy = gx - ix, gy - iy
        bottom = vals[iy, ix] + fx * (vals[iy, ix + 1] - vals[iy, ix])
        top = vals[iy + 1, ix] + fx * (vals[iy + 1, ix + 1] - vals[iy + 1, ix])
        d = np.abs(bottom + fy * (top - bottom))
        return np.where(ok, np.minimum(d, cap), cap)

    def update(self, odom_from: Pose2D, odom_to: Pose2D, scan: LaserScan) -> None:
        cfg, rng = self.cfg, self.rng
        inc = odometry_increment(odom_from, odom_to)
        n = len(self.poses)
        sd1 = math.sqrt(cfg.alpha1 * inc.rot1_noise**2 + cfg.alpha2 * inc.trans**2)
        sdt = math.sqrt(cfg.alpha3 * inc.trans**2 + cfg.alpha4 * (inc.rot1_noise**2 + inc.rot2_noise**2))
        sd2 = math.sqrt(cfg.alpha1 * inc.rot2_noise**2 + cfg.alpha2 * inc.trans**2)
        rot1 = inc.rot1 + sd1 * rng.standard_normal(n)
        trans = inc.trans + sdt * rng.standard_normal(n)
        rot2 = inc.rot2 + sd2 * rng.standard_normal(n)
        p = self.poses
        heading = p[:, 2] + rot1
        p = np.column_stack((p[:, 0] + trans * np.cos(heading), p[:, 1] + trans * np.sin(heading),
                             np.mod(heading + rot2 + math.pi, 2 * math.pi) - math.pi))
        beams = select_beams(scan, cfg.max_beams)
        c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
        pts = np.stack((p[:, 0:1] + c * beams[:, 0] - s * beams[:, 1],
                        p[:, 1:2] + s * beams[:, 0] + c * beams[:, 1]), axis=-1)
        d = self._distance(pts)
        log_p = np.log(cfg.z_hit * np.exp(-0.5 * (d / cfg.sigma_hit) ** 2) + cfg.z_rand / scan.range_max)
        log_w = np.log(self.weights) + log_p.sum(axis=1)
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        # KLD: multinomial probe draws, distinct bins of every prefix, first prefix meeting the bound
        probe = np.searchsorted(np.cumsum(w), rng.random(cfg.max_particles) * w.sum(), side="right")
        probe = np.minimum(probe, n - 1)
        q = p[probe]
        keys = np.column_stack((np.floor(q[:, 0] / cfg.kld_bin_x), np.floor(q[:, 1] / cfg.kld_bin_y),
                                np.floor(q[:, 2] / cfg.kld_bin_theta)))
        _, first = np.unique(keys, axis=0, return_index=True)
        new_bin = np.zeros(cfg.max_particles, dtype=np.int64)
        new_bin[first] = 1
        k = np.cumsum(new_bin)
        limits = np.array([kld_sample_limit(int(kk), cfg.pf_err, cfg.pf_z, cfg.min_particles,
                                            cfg.max_particles) for kk in np.unique(k)])
        limit_of_k = dict(zip(np.unique(k).tolist(), limits.tolist()))
        needed = np.array([limit_of_k[kk] for kk in k.tolist()])
        meets = np.nonzero(np.arange(1, cfg.max_particles + 1) >= needed)[0]
        count = int(meets[0]) + 1 if len(meets) else cfg.max_particles
        idx = low_variance_resample(w, count, float(rng.random()))
        self.poses = p[idx]
        self.weights = np.full(count, 1.0 / count)


def time_updates(grid: OccupancyGrid, repeats: int) -> dict[str, float]:
    """Median time of one update at 500 particles / 60 beams, numba filter and numpy reference [s]."""
    cfg = AmclConfig(min_particles=500, max_particles=5000, max_beams=60)
    samples = scripted_tour(np.random.default_rng(TOUR_SEED), duration=repeats / 10.0 + 1.0,
                            lidar=LidarModel(n_beams=360, sigma=0.01, range_max=3.5))
    rng = np.random.default_rng(FILTER_SEED)
    pf = ParticleFilter(grid, cfg, rng)
    pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-4]))
    t0 = time.perf_counter()
    pf.update(samples[0].odom_pose, samples[0].scan)  # first call: numba compile or cache load
    first_call = time.perf_counter() - t0
    pf.update(samples[1].odom_pose, samples[1].scan)  # to 500 particles
    times, counts = [], []
    for s in samples[2:]:
        t0 = time.perf_counter()
        ran = pf.update(s.odom_pose, s.scan)
        dt = time.perf_counter() - t0
        if ran and pf.last_measurement_used:
            times.append(dt)
            counts.append(pf.particle_count)
    ref = NumpyReferenceFilter(pf, np.random.default_rng(FILTER_SEED))
    ref_times = []
    for a, b in zip(samples[1:], samples[2:]):
        t0 = time.perf_counter()
        ref.update(a.odom_pose, b.odom_pose, b.scan)
        ref_times.append(time.perf_counter() - t0)
    return {
        "first_call": first_call,
        "median": float(np.median(times)),
        "p90": float(np.percentile(times, 90)),
        "reference": float(np.median(ref_times)),
        "particles": float(np.median(counts)),
        "n": float(len(times)),
    }


_COLD_START = """
import time, numpy as np
from benchmarks.bench_localization import table_grid
from benchmarks.support.table_sim import scripted_tour
from nav_core.localization import AmclConfig, ParticleFilter
samples = scripted_tour(np.random.default_rng(0), duration=0.2)
pf = ParticleFilter(table_grid(), AmclConfig(), np.random.default_rng(0))
pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-4]))
t0 = time.perf_counter()
pf.update(samples[0].odom_pose, samples[0].scan)
pf.update(samples[1].odom_pose, samples[1].scan)
print(time.perf_counter() - t0)
"""


def cold_compile_time() -> float:
    """First two updates in a fresh process with an empty numba cache: the JIT compile time [s]."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", _COLD_START], env=env, check=True,
                             capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent)
    return float(out.stdout.strip().splitlines()[-1])


@dataclass
class Measurements:
    """Everything the benchmark measures, printed by main() and turned into Figures by run()."""

    compile_s: float  # [s] numba compile of the first two updates, empty cache
    timing: dict[str, float]  # see time_updates
    track: TrackingResult  # the main tour
    others: list[TrackingResult]  # the tours of EXTRA_TOUR_SEEDS
    kidnaps: list[KidnapResult]
    # per LiDAR model of LIDAR_MODELS: (tour name, tracking) for each of benchmark_tours, and the kidnaps
    matrix: dict[str, list[tuple[str, TrackingResult]]]
    model_kidnaps: dict[str, list[KidnapResult]]


def measure(repeats: int = 300, kidnap_seeds: tuple[int, ...] = KIDNAP_SEEDS) -> Measurements:
    """Run every measurement of the benchmark, seeds fixed (the kidnapped-robot trials' ``kidnap_seeds``)."""
    grid = table_grid()
    compile_s = cold_compile_time()
    timing = time_updates(grid, repeats)
    samples = scripted_tour(np.random.default_rng(TOUR_SEED), duration=100.0,
                            lidar=LidarModel(n_beams=360, sigma=0.01, range_max=3.5),
                            odometry=OdometryNoise())
    track = run_tracking(grid, samples, FILTER_SEED)
    others = [run_tracking(grid, scripted_tour(np.random.default_rng(seed)), FILTER_SEED + seed)
              for seed in EXTRA_TOUR_SEEDS]
    kidnaps = [run_kidnap(grid, seed) for seed in kidnap_seeds]
    matrix: dict[str, list[tuple[str, TrackingResult]]] = {}
    model_kidnaps: dict[str, list[KidnapResult]] = {}
    for m, (name, lidar) in enumerate(LIDAR_MODELS.items()):
        matrix[name] = [(tour.name, run_tracking(grid, tour_samples(tour, lidar, MATRIX_SEED + 100 * k + m),
                                                 FILTER_SEED + 100 * k + m))
                        for k, tour in enumerate(benchmark_tours(MATRIX_TOUR_SEED))]
        # the 1 cm model's scans are the default's, draw for draw: its trials are the main ones
        model_kidnaps[name] = kidnaps if lidar == LidarModel() else [run_kidnap(grid, seed, lidar)
                                                                     for seed in kidnap_seeds]
    return Measurements(compile_s, timing, track, others, kidnaps, matrix, model_kidnaps)


def worst_tracking(runs: list[tuple[str, TrackingResult]]) -> tuple[tuple[str, TrackingResult], float, float]:
    """The run of the worst position RMSE (tour name, result), the worst yaw RMSE [rad] and the
    largest position error [m] over ``runs``."""
    worst = max(runs, key=lambda r: r[1].rmse_xy)
    return worst, max(r.rmse_yaw for _, r in runs), max(r.max_xy for _, r in runs)


def run() -> list[Figure]:
    """The benchmark's figures and targets (the same measurements main() prints)."""
    m = measure()
    track, timing = m.track, m.timing
    ok = sum(k.recovery <= 5.0 for k in m.kidnaps)
    rec = [k.recovery for k in m.kidnaps if math.isfinite(k.recovery)]
    seeds = f"{EXTRA_TOUR_SEEDS[0]}-{EXTRA_TOUR_SEEDS[-1]}"
    figures = [
        Figure("PF tracking RMSE position", track.rmse_xy * 100, "cm", 1.5,
               note=f"tour seed {TOUR_SEED}; max {track.max_xy * 100:.2f} cm"),
        Figure("PF tracking RMSE yaw", math.degrees(track.rmse_yaw), "deg", 1.0),
        Figure(f"PF tracking RMSE position, worst of tour seeds {seeds}",
               max(r.rmse_xy for r in m.others) * 100, "cm", 1.5),
        Figure(f"PF tracking RMSE yaw, worst of tour seeds {seeds}",
               math.degrees(max(r.rmse_yaw for r in m.others)), "deg", 1.0),
        Figure("PF kidnap recovered within 5 s", float(ok), "trials", 9.0, higher_is_better=True,
               note=f"of {len(m.kidnaps)}"),
    ]
    if rec:
        figures.append(Figure("PF kidnap recovery, max", max(rec), "s", 5.0, note=f"median {np.median(rec):.1f} s"))
    for name, runs in m.matrix.items():
        (tour, worst), yaw, largest = worst_tracking(runs)
        figures += [
            Figure(f"PF tracking RMSE position, worst of {len(runs)} tours, {name}", worst.rmse_xy * 100, "cm", 1.5,
                   note=f"{tour}; mean of the tours {np.mean([r.rmse_xy for _, r in runs]) * 100:.2f} cm; "
                        f"largest error {largest * 100:.2f} cm"),
            Figure(f"PF tracking RMSE yaw, worst of {len(runs)} tours, {name}", math.degrees(yaw), "deg", 1.0),
        ]
        trials = m.model_kidnaps[name]
        times = [k.recovery for k in trials]
        figures.append(Figure(f"PF kidnap recovered within 5 s, {name}", float(sum(t <= 5.0 for t in times)),
                              "trials", 9.0, higher_is_better=True,
                              note=f"of {len(trials)}; median {np.median(times):.1f} s, max {max(times):.1f} s"))
    figures += [
        Figure("PF update, 500 particles, 60 beams", timing["median"] * 1e3, "ms", 1.0,
               note=f"p90 {timing['p90'] * 1e3:.3f} ms; {timing['reference'] / timing['median']:.1f}x "
                    "the numpy reference"),
        Figure("PF update, numpy reference", timing["reference"] * 1e3, "ms"),
        Figure("PF numba compile, empty cache (2 updates)", m.compile_s * 1e3, "ms", note="one-off"),
    ]
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300, help="timed updates (default 300)")
    parser.add_argument("--kidnap-seeds", type=seed_list, default=list(KIDNAP_SEEDS), metavar="SEEDS",
                        help=f"the kidnapped-robot trials' seeds, as 200-229 or 100,105 (default: "
                             f"{KIDNAP_SEEDS[0]}-{KIDNAP_SEEDS[-1]}); the target is 90 %% of them within 5 s")
    args = parser.parse_args()
    t_start = time.perf_counter()
    m = measure(args.repeats, tuple(args.kidnap_seeds))
    compile_s, timing, track, others, kidnaps = m.compile_s, m.timing, m.track, m.others, m.kidnaps
    ok = [k for k in kidnaps if k.recovery <= 5.0]

    print("Particle filter (nav_core.localization) on the Eurobot table")
    print(f"map {MAP_RESOLUTION * 100:.0f} cm cells; LiDAR 360 beams, 10 Hz, sigma 1 cm, range 3.5 m; "
          f"tour seed {TOUR_SEED}, filter seed {FILTER_SEED}")
    print(f"odometry alone over the tour: up to {track.odom_drift_xy * 100:.1f} cm and "
          f"{math.degrees(track.odom_drift_yaw):.1f} deg off")
    print()
    print(f"{'metric':<56} {'value':>12} {'target':>10}")
    print("-" * 80)
    print(f"{'tracking RMSE position [cm]':<56} {track.rmse_xy * 100:>12.2f} {'<= 1.5':>10}")
    print(f"{'tracking RMSE yaw [deg]':<56} {math.degrees(track.rmse_yaw):>12.2f} {'<= 1.0':>10}")
    print(f"{'tracking max position error [cm]':<56} {track.max_xy * 100:>12.2f} {'':>10}")
    worst = max(others, key=lambda r: r.rmse_xy)
    seeds = f"{EXTRA_TOUR_SEEDS[0]}-{EXTRA_TOUR_SEEDS[-1]}"
    print(f"{f'  worst of tour seeds {seeds}: position [cm]':<56} {worst.rmse_xy * 100:>12.2f} {'<= 1.5':>10}")
    print(f"{f'  worst of tour seeds {seeds}: yaw [deg]':<56} "
          f"{math.degrees(max(r.rmse_yaw for r in others)):>12.2f} {'<= 1.0':>10}")
    print(f"{'filter updates / scans':<56} {f'{track.updates} / {track.samples}':>12} {'':>10}")
    for name, runs in m.matrix.items():
        (tour, worst), yaw, largest = worst_tracking(runs)
        print(f"{f'  {name}, worst of {len(runs)} tours: position [cm]':<56} {worst.rmse_xy * 100:>12.2f} "
              f"{'<= 1.5':>10}  {tour}; largest error {largest * 100:.2f} cm")
        print(f"{f'  {name}, worst of {len(runs)} tours: yaw [deg]':<56} {math.degrees(yaw):>12.2f} {'<= 1.0':>10}")
    need = f">= {math.ceil(0.9 * len(kidnaps) - 1e-9)} / {len(kidnaps)}"
    print(f"{'kidnap recovered within 5 s [trials]':<56} {f'{len(ok)} / {len(kidnaps)}':>12} {need:>10}")
    for name, trials in m.model_kidnaps.items():
        times = [k.recovery for k in trials]
        print(f"{f'  {name}: recovered [trials], max [s]':<56} "
              f"{f'{sum(t <= 5.0 for t in times)} / {len(trials)}':>12} {need:>10}  max {max(times):.1f} s")
    rec = [k.recovery for k in kidnaps if math.isfinite(k.recovery)]
    if rec:
        print(f"{'kidnap recovery median / max [s]':<56} "
              f"{f'{np.median(rec):.1f} / {max(rec):.1f}':>12} {'<= 5':>10}")
    print(f"{'update time, 500 particles, 60 beams [ms]':<56} {timing['median'] * 1e3:>12.3f} {'<= 1.0':>10}")
    print(f"{'  90th percentile [ms]':<56} {timing['p90'] * 1e3:>12.3f} {'':>10}")
    print(f"{'  numpy reference, same update [ms]':<56} {timing['reference'] * 1e3:>12.3f} {'':>10}")
    print(f"{'  speed-up over the reference [x]':<56} {timing['reference'] / timing['median']:>12.1f} {'':>10}")
    print(f"{'  numba compile, empty cache (2 updates) [ms]':<56} {compile_s * 1e3:>12.0f} {'':>10}")
    print(f"{'  first update, numba cache loaded [ms]':<56} {timing['first_call'] * 1e3:>12.1f} {'':>10}")
    counts = f"{timing['n']:.0f} / {timing['particles']:.0f}"
    print(f"{'  timed updates / median particles':<56} {counts:>12} {'':>10}")
    print()
    print("kidnapped-robot trials (teleport unseen by odometry, new random yaw; "
          f"recovered = error < {RECOVERY_ERROR * 100:.0f} cm held {RECOVERY_HOLD:.0f} s)")
    print(f"{'seed':>6} {'t [s]':>7} {'jump [m]':>9} {'turn [deg]':>11} {'recovery [s]':>13}")
    for k in kidnaps:
        r = f"{k.recovery:.1f}" if math.isfinite(k.recovery) else f"> {RECOVERY_WINDOW:.0f}"
        print(f"{k.seed:>6} {k.t_kidnap:>7.1f} {k.jump:>9.2f} {math.degrees(k.turn):>11.0f} {r:>13}")
    print()
    print(f"benchmark wall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
