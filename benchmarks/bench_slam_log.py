"""SLAM on building-scale LiDAR logs: relation error and time per scan, seeded odometry noise.

Run from the project root:  .venv/bin/python -m benchmarks.bench_slam_log

Logs (shipped under tests/nav_core/data/, sources in its README): the Intel
Research Lab (910 scans, about 500 m of driving) and the ACES building of
the University of Texas at Austin (440 scans, about 320 m), both 180-beam
SICK scans in their "corrected" CARMEN versions, on which the replay's
building configuration was chosen; and two held-out logs of buildings with
published relations, nothing chosen on them, 360-beam scans: MIT's CSAIL
building (406 scans, about 380 m) and Freiburg's building 079 (4 791 scans,
about 420 m). For the held-out logs ``run()`` also prints the relation error
with the reference's own increments as odometry (``--noise-scale 0``): the
two scan matchers' disagreement alone, when the loops it closes are true ones.

What the figures are measured against, and what they are not. Kümmerle et
al. (2009) published ground-truth *relations* for these buildings (relative
poses between pairs of scans, checked by hand) and the figures the issue
quotes (ACES: scan matching 0.173 m, a particle-filter SLAM 0.060 m, graph
mapping 0.044 m of mean translational relation error) are on those
relations and on the raw logs. Neither the relation files nor the raw logs
are shipped here. The evaluation instead takes:

* **reference**: the corrected log's poses (every scan's pose is an earlier
  SLAM's estimate, GMapping's for the Intel log): good to a few centimetres,
  not ground truth;
* **odometry**: the reference's increments corrupted by a seeded noise model
  (:class:`OdometryNoise`: per step 3 % translational and 3 % rotational
  noise, 0.5 degree of heading noise per metre, 1 % too long and 0.2 degree
  of heading bias per metre), one odometry per noise seed;
* **relations**: drawn as Kümmerle et al. did, from the reference
  (:func:`nav_core.relations.sample_relations`): for every scan one scan 1 to
  9 scans later (local), and up to 1000 pairs of scans within 1 m and 45
  degrees of each other with 10 m or more of driving between them (revisits);
* **metric**: mean translational [m] and rotational [deg] relation error, of
  every SLAM's final trajectory (after its last pose-graph optimisation).

So the figures say how far each method's trajectory bends away from the
corrected one; 0.044 m is printed only as context, it is not the same
reference. Three methods run on the same relations: plain odometry,
nav_core.slam (the table SLAM with the replay's building-scale configuration:
one map rectangle sized from the odometry, lookups rebuilt over it after
every scan) and nav_core.submap_slam (growing submaps, lookups updated about
the changed cells, branch-and-bound loop closure; :func:`submap_config_for`).
Part of every figure is the disagreement between two scan matchers: the
reference's own poses came from one, so even a SLAM fed perfect odometry
(``--noise-scale 0``) scores about 3.5 cm on the local relations here. Time per scan is the wall time of each scan's
update (median, 95th percentile and mean over all scans, the first one
(numba JIT or cache load) left out), and the process's CPU time of it (median and 95th
percentile; time.process_time, less swayed by other work than the wall time), on this
machine, shared with other work: compare the methods of one run, not runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.support.report import Figure

from nav_core.config import ConfigError
from nav_core.geometry import Pose2D
from nav_core.logs import LogScan, SensorLog, read_log
from nav_core.relations import Relations, relation_errors, sample_relations
from nav_core.replay import replay_slam, replay_submap_slam, slam_config_for, submap_config_for

DATA = Path(__file__).resolve().parent.parent / "tests" / "nav_core" / "data"
LOGS = {
    "intel": DATA / "intel-lab-corrected-flaser.log.gz",
    "aces": DATA / "aces-corrected-flaser.log.gz",
    "csail": DATA / "csail-corrected-flaser.log.gz",
    "fr079": DATA / "freiburg-079-corrected-flaser.log.gz",
}
TUNED_LOGS = ("intel", "aces")  # the replay's building configuration was chosen on these
HELD_OUT_LOGS = ("csail", "fr079")  # nothing was chosen on these: 361 / 360 beams, other buildings
RELATION_SEED = 2009
PUBLISHED_GRAPH_MAPPING_M = 0.044  # Kümmerle et al. 2009, ACES, graph mapping, on their own relations
RELATION_TARGET_M = PUBLISHED_GRAPH_MAPPING_M
TIME_TARGET_MS = 10.0
HARSH_NOISE = 3.0  # the harsher odometry of the benchmark's second row: every noise and bias term three times as large


@dataclass(frozen=True)
class OdometryNoise:
    """Seeded wheel-odometry noise on a trajectory's increments.

    Per step of length d [m] and turn a [rad] (in the previous pose's frame):
    the translation scaled by (1 + scale_bias + N(0, trans_sigma)) and moved
    sideways by N(0, lateral_sigma) x d, the turn by (1 + N(0, rot_sigma))
    plus N(0, rot_sigma_per_m x d) plus rot_bias_per_m x d.
    """

    trans_sigma: float = 0.03
    lateral_sigma: float = 0.01
    scale_bias: float = 0.01
    rot_sigma: float = 0.03
    rot_sigma_per_m: float = math.radians(0.5)
    rot_bias_per_m: float = math.radians(0.2)

    def scaled(self, factor: float) -> "OdometryNoise":
        """This noise model with every term (noise and bias) ``factor`` times as large."""
        return OdometryNoise(*(factor * getattr(self, f.name) for f in dataclasses.fields(self)))

    def corrupt(self, poses: np.ndarray, seed: int) -> np.ndarray:
        """(N, 3) odometry poses from (N, 3) reference poses, starting at the first reference pose."""
        rng = np.random.default_rng(seed)
        out = np.empty_like(poses)
        out[0] = poses[0]
        cur = Pose2D(*poses[0])
        for k in range(1, len(poses)):
            inc = Pose2D(*poses[k]).relative_to(Pose2D(*poses[k - 1]))
            d = math.hypot(inc.x, inc.y)
            scale = 1.0 + self.scale_bias + self.trans_sigma * rng.standard_normal()
            side = self.lateral_sigma * d * rng.standard_normal()
            # sideways: perpendicular to the step's own direction
            ux, uy = (inc.x / d, inc.y / d) if d > 1e-9 else (1.0, 0.0)
            turn = inc.theta * (1.0 + self.rot_sigma * rng.standard_normal()) \
                + self.rot_sigma_per_m * d * rng.standard_normal() + self.rot_bias_per_m * d
            cur = cur.compose(Pose2D(inc.x * scale - uy * side, inc.y * scale + ux * side, turn))
            out[k] = (cur.x, cur.y, cur.theta)
        return out


def with_odometry(log: SensorLog, odometry: np.ndarray) -> SensorLog:
    """The log with every scan's odometry pose replaced (rows of (x, y, theta))."""
    scans = [LogScan(s.stamp, Pose2D(*odometry[k]), s.scan) for k, s in enumerate(log.scans)]
    return SensorLog(scans, log.source, log.format, list(log.notes))


def log_poses(log: SensorLog) -> np.ndarray:
    return np.array([(s.odom.x, s.odom.y, s.odom.theta) for s in log.scans], dtype=np.float64)


@dataclass
class Run:
    """One method on one noisy odometry: the final trajectory (N, 3), the time of every scan [s]."""

    trajectory: np.ndarray
    times: np.ndarray
    note: str = ""
    cpu_times: np.ndarray | None = None  # the process's CPU time of every scan [s], where measured


def run_odometry(log: SensorLog) -> Run:
    return Run(log_poses(log), np.zeros(len(log)))


def run_nav_core_slam(log: SensorLog) -> Run:
    """nav_core.slam with the replay's building-scale configuration, at the finest resolution whose
    map (the odometry's extent plus the LiDAR's reach) fits its cell limit."""
    for res in (0.05, 0.06, 0.08, 0.1):
        try:
            config = slam_config_for(log, resolution=res)
            break
        except ConfigError:
            continue
    else:
        raise ConfigError("resolution", "no resolution up to 0.1 m fits the map")
    result = replay_slam(log, config)
    return Run(result.final_trajectory[:, 1:], result.times,
               f"{res} m, {config.size_x:.0f} x {config.size_y:.0f} m map, {result.loop_closures} loop edges",
               result.cpu_times)


def run_submap_slam(log: SensorLog) -> Run:
    """nav_core.submap_slam with the replay's configuration for the log (:func:`submap_config_for`)."""
    config = submap_config_for(log)
    result = replay_submap_slam(log, config)
    w, h = result.grid.info.size_m
    return Run(result.final_trajectory[:, 1:], result.times,
               f"{config.resolution} m, map grown to {w:.0f} x {h:.0f} m, {result.loop_closures} loop edges",
               result.cpu_times)


METHODS = {
    "odometry": run_odometry,
    "nav_core.slam": run_nav_core_slam,
    "submap_slam": run_submap_slam,
}


@dataclass
class Row:
    method: str
    log: str
    errors: list[tuple[float, float, float, float]]  # per seed: all, local, revisit [m], all rotation [rad]
    median_ms: list[float]
    p95_ms: list[float]
    mean_ms: list[float]
    note: str
    cpu_median_ms: list[float]  # the same over CPU time (time.process_time), NaN where not measured
    cpu_p95_ms: list[float]


def measure(log_name: str, methods: list[str], seeds: list[int], noise: OdometryNoise,
            max_scans: int | None = None) -> tuple[list[Row], Relations]:
    log = read_log(LOGS[log_name])
    if max_scans:
        log.scans = log.scans[:max_scans]
    reference = log_poses(log)
    relations = sample_relations(reference, seed=RELATION_SEED)
    rows = []
    for method in methods:
        errors, medians, p95s, means, note = [], [], [], [], ""
        cpu_medians, cpu_p95s = [], []
        for seed in seeds:
            noisy = with_odometry(log, noise.corrupt(reference, seed))
            run = METHODS[method](noisy)
            e = relation_errors(run.trajectory, reference, relations)
            errors.append((e.mean()[0], e.mean("local")[0], e.mean("revisit")[0], e.mean()[1]))
            t = run.times[1:] * 1e3
            medians.append(float(np.median(t)) if len(t) else 0.0)
            p95s.append(float(np.quantile(t, 0.95)) if len(t) else 0.0)
            means.append(float(np.mean(t)) if len(t) else 0.0)
            c = run.cpu_times[1:] * 1e3 if run.cpu_times is not None else np.array([])
            cpu_medians.append(float(np.median(c)) if len(c) else math.nan)
            cpu_p95s.append(float(np.quantile(c, 0.95)) if len(c) else math.nan)
            note = run.note
        rows.append(Row(method, log_name, errors, medians, p95s, means, note, cpu_medians, cpu_p95s))
    return rows, relations


def print_rows(rows: list[Row]) -> None:
    header = (f"{'log':<6} {'method':<16} {'rel. err mean':>13} {'worst seed':>10} {'local':>8} {'revisit':>8} "
              f"{'rot mean':>9} {'ms/scan med':>11} {'p95':>8} {'mean':>8} {'cpu med':>8} {'cpu p95':>8}  note")
    print(header)
    print("-" * len(header))
    for r in rows:
        e = np.array(r.errors)
        print(f"{r.log:<6} {r.method:<16} {e[:, 0].mean():11.3f} m {e[:, 0].max():8.3f} m {e[:, 1].mean():6.3f} m "
              f"{e[:, 2].mean():6.3f} m {math.degrees(e[:, 3].mean()):6.2f}deg {np.median(r.median_ms):9.2f}ms "
              f"{max(r.p95_ms):6.2f}ms {np.mean(r.mean_ms):6.2f}ms {_ms(np.median(r.cpu_median_ms))} "
              f"{_ms(max(r.cpu_p95_ms))}  {r.note}")


def _ms(v: float) -> str:
    return f"{v:6.2f}ms" if math.isfinite(v) else f"{'':8}"


def run(seeds: int = 3) -> list[Figure]:
    """The benchmark as figures (``python -m evaluate.benchmark``): per log, the submap SLAM's relation
    error (mean over ``seeds`` noise seeds, with the worst seed, odometry's and nav_core.slam's in
    the note) and its time per scan (median, against the 10 ms target; p95 in the note); for the
    held-out logs, the submap SLAM alone, with its error on the reference's own increments in the note."""
    noise = OdometryNoise()
    figures = []
    for name in TUNED_LOGS + HELD_OUT_LOGS:
        held_out = name in HELD_OUT_LOGS
        methods = ["odometry", "submap_slam"] if held_out else list(METHODS)
        rows, _ = measure(name, methods, list(range(seeds)), noise)
        by = {r.method: np.array(r.errors)[:, 0] for r in rows}
        sub = next(r for r in rows if r.method == "submap_slam")
        if held_out:
            floor_rows, _ = measure(name, ["submap_slam"], [0], noise.scaled(0.0))
            context = f"with the reference's increments as odometry {floor_rows[0].errors[0][0]:.3f} m"
        else:
            context = f"nav_core.slam {by['nav_core.slam'].mean():.3f} m"
        label = f"{name} (held out)" if held_out else name
        figures.append(Figure(f"{label}: submap SLAM relation error (corrected poses as reference)",
                              float(by["submap_slam"].mean()), "m", PUBLISHED_GRAPH_MAPPING_M,
                              note=f"worst seed {by['submap_slam'].max():.3f} m; odometry {by['odometry'].mean():.3f} m, "
                                   f"{context}; {seeds} noise seeds"))
        figures.append(Figure(f"{label}: submap SLAM time per scan, median", float(np.median(sub.median_ms)), "ms",
                              TIME_TARGET_MS, note=f"p95 {max(sub.p95_ms):.1f} ms, mean {np.mean(sub.mean_ms):.1f} ms; "
                                                   f"CPU median {np.median(sub.cpu_median_ms):.1f} ms, "
                                                   f"p95 {max(sub.cpu_p95_ms):.1f} ms"))
        figures.append(Figure(f"{label}: submap SLAM time per scan, p95 (worst seed)", float(max(sub.p95_ms)), "ms",
                              TIME_TARGET_MS, note=f"CPU time p95 {max(sub.cpu_p95_ms):.1f} ms"))
        if held_out:
            continue
        harsh, _ = measure(name, ["odometry", "submap_slam"], list(range(seeds)), noise.scaled(HARSH_NOISE))
        hby = {r.method: np.array(r.errors)[:, 0] for r in harsh}
        figures.append(Figure(f"{name}: submap SLAM relation error, odometry noise x{HARSH_NOISE:g}",
                              float(hby["submap_slam"].mean()), "m",
                              note=f"worst seed {hby['submap_slam'].max():.3f} m; odometry "
                                   f"{hby['odometry'].mean():.3f} m; {seeds} noise seeds"))
    return figures


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", nargs="+", choices=list(LOGS), default=list(TUNED_LOGS),
                        help=f"which logs (default: {' '.join(TUNED_LOGS)}; held out: {' '.join(HELD_OUT_LOGS)})")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS))
    parser.add_argument("--seeds", type=int, default=3, help="how many noise seeds (default: 3)")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="the first noise seed: seeds F .. F+N-1 (default: 0; e.g. 3 to check figures "
                             "chosen on seeds 0-2 on seeds they were not chosen on)")
    parser.add_argument("--max-scans", type=int, default=None, help="only the first N scans of each log")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="every odometry noise and bias term times this (default: 1; run() adds 3)")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.noise_scale) and args.noise_scale >= 0):
        parser.error(f"--noise-scale must be a finite number >= 0 (got {args.noise_scale})")
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1 (got {args.seeds})")
    if args.first_seed < 0:
        parser.error(f"--first-seed must be >= 0 (got {args.first_seed})")
    noise = OdometryNoise().scaled(args.noise_scale)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    print(f"SLAM on building-scale logs: noise seeds {seeds}, relations seed {RELATION_SEED}; reference = the "
          f"corrected logs' poses (not Kümmerle et al.'s relations); {noise}")
    t0 = time.perf_counter()
    rows = []
    for name in args.logs:
        log_rows, relations = measure(name, args.methods, seeds, noise, args.max_scans)
        print(f"{name}: {len(relations)} relations ({int((~relations.revisit).sum())} local, "
              f"{int(relations.revisit.sum())} revisits)")
        rows += log_rows
    print()
    print_rows(rows)
    print()
    print(f"relation error: mean over all relations, averaged over the seeds; worst seed: the largest seed's mean; "
          f"ms/scan: wall time, median over the seeds' medians, the worst seed's p95, the mean over all scans; "
          f"cpu med / cpu p95: the same over the process's CPU time (time.process_time). "
          f"Context only: graph mapping's published {PUBLISHED_GRAPH_MAPPING_M} m (ACES, on Kümmerle et al.'s "
          f"relations); time target <= {TIME_TARGET_MS} ms per scan. Total run {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
