"""Log replay: a recorded robot's scans and odometry through nav_core's SLAM or particle filter.

``python -m nav_core.replay LOG --slam --out DIR`` maps a log (a CARMEN log or
a ROS 2 bag, see :mod:`nav_core.logs`) with :class:`~nav_core.slam.OccupancyGridSlam`
and writes ``DIR/map.yaml`` + ``DIR/map.pgm`` (map_server format), the
trajectory (``DIR/trajectory.tum``, or ``.csv`` with ``--format csv``) and
``DIR/replay.json`` (scans, time per scan, map size, what the readers noted).
``--backend submap`` maps with :class:`~nav_core.submap_slam.SubmapSlam` instead
(growing submaps, no map rectangle, per-scan cost bounded by the LiDAR's reach,
branch-and-bound loop closure): for building-scale logs.
``--amcl MAP.yaml`` localizes the same log on a map instead (a map written
by ``--slam`` from the same log shares its frame: the first scan's odometry
pose), and writes the trajectory and the summary.

Nothing here assumes the Eurobot table: the map's extent is the log's
odometry extent plus the LiDAR's reach (its range limit, or the 99th
percentile of its valid readings when that is shorter) plus ``--margin``;
the resolution is ``--resolution``; the range limits are the log's own.
The SLAM and filter parameters tuned for the 3 x 2 m table are scaled to a
building-sized log here (:func:`slam_config_for`, :func:`amcl_config_for`),
leaving nav_core's defaults alone. The map frame is the odometry frame
(the SLAM starts at the first scan's odometry pose).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import map_io
from .config import ConfigError
from .geometry import Pose2D, yaw_to_quaternion
from .grid import OccupancyGrid
from .localization import AmclConfig, ParticleFilter
from .logs import LogFormatError, SensorLog, read_log
from .slam import MAX_MAP_CELLS, OccupancyGridSlam, SlamConfig
from .submap_slam import SubmapSlam, SubmapSlamConfig

__all__ = [
    "ReplayResult",
    "slam_config_for",
    "submap_config_for",
    "SUBMAP_FINE_SIGMA",
    "SUBMAP_FINE_REACH",
    "SUBMAP_ODOMETRY_PRIOR_WEIGHT",
    "replay_submap_slam",
    "amcl_config_for",
    "replay_slam",
    "replay_amcl",
    "write_trajectory",
    "read_trajectory",
    "map_fractions",
    "main",
]

_log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    """What a replay produced.

    trajectory: (N, 4) [stamp s, x m, y m, yaw rad] map-frame pose after each scan (the online
        estimate, as the robot had it then);
    times: (N,) wall time of each scan's update [s]; cpu_times: (N,) the process's CPU time in it [s]
        (time.process_time: less sensitive than wall time to other work on a shared machine);
    grid: the map (SLAM), else None;
    integrated: scans added to the map (SLAM); matched: scans whose match was accepted (SLAM);
    loop_closures: loop-closure edges (SLAM);
    final_trajectory: (N, 4) the same scans' poses after the last pose-graph optimisation (SLAM: every
        scan follows the graph node it was last tied to; None where there is no graph).
    """

    trajectory: np.ndarray
    times: np.ndarray
    grid: OccupancyGrid | None = None
    integrated: int = 0
    matched: int = 0
    loop_closures: int = 0
    final_trajectory: np.ndarray | None = None
    cpu_times: np.ndarray | None = None


def _reach(log: SensorLog) -> float:
    """How far the LiDAR sees in this log [m]: its range limit, or the 99th percentile of its
    valid readings if shorter (a few far returns would otherwise set a far larger map)."""
    return float(min(log.range_max(), max(log.valid_range_quantile(0.99), 0.0)))


def slam_config_for(log: SensorLog, resolution: float = 0.05, margin: float = 1.0, **overrides) -> SlamConfig:
    """A :class:`SlamConfig` for a building-sized log: the map spans the odometry's extent plus the
    LiDAR's reach plus ``margin`` [m] each way, at ``resolution`` [m/cell]; the blurs, the hit depth,
    the scan gates and the loop-closure window scaled from the table's to a robot that drives tens
    of metres between loops. ``overrides`` replace any field. ConfigError names the field at fault
    (a map too large for its resolution among them)."""
    if not len(log):
        raise ConfigError("log", "holds no scan")
    xy = log.odometry_xy()
    pad = _reach(log) + margin
    x0, y0 = xy.min(axis=0) - pad
    x1, y1 = xy.max(axis=0) + pad
    # cell-aligned on the odometry frame's origin, so maps of one log at one resolution share a grid
    x0, y0 = math.floor(x0 / resolution) * resolution, math.floor(y0 / resolution) * resolution
    size_x = math.ceil((x1 - x0) / resolution) * resolution
    size_y = math.ceil((y1 - y0) / resolution) * resolution
    cells = round(size_x / resolution) * round(size_y / resolution)
    if cells > MAX_MAP_CELLS:
        need = math.sqrt(size_x * size_y / MAX_MAP_CELLS)
        raise ConfigError("resolution", f"a {size_x:.1f} x {size_y:.1f} m map at {resolution} m makes {cells} cells, "
                                        f"more than the {MAX_MAP_CELLS} a SLAM map may have: use a resolution of "
                                        f"at least {math.ceil(need * 1000) / 1000} m or a smaller --margin")
    fields = dict(
        resolution=resolution, origin_x=x0, origin_y=y0, size_x=size_x, size_y=size_y,
        hit_depth=min(0.01, 0.5 * resolution),
        coarse_sigma=max(0.05, resolution), fine_sigma=max(0.02, 0.5 * resolution),
        coarse_linear_step=max(0.05, resolution), coarse_linear_window=0.3,
        minimum_travel_distance=0.05, minimum_travel_heading=math.radians(3.0),
        prior_linear_sigma=0.2, prior_angular_sigma=math.radians(10.0),
        loop_linear_window=0.4, loop_linear_step=max(0.04, resolution), loop_angular_window=math.radians(6.0),
        loop_angular_step=math.radians(1.0), loop_submaps_per_node=3, max_submaps=60,
    )
    fields.update(overrides)
    return SlamConfig(**fields)


SUBMAP_ODOMETRY_PRIOR_WEIGHT = 0.2
"""The replay's odometry prior weight for the submap SLAM (the library's default is 0.05): the front end
alone wanders by centimetres between sparse hits, and this prior holds it to the odometry's short-range
shape. It is chosen to hold on poor odometry as well as on good: on bench_slam_log's noise model a
stronger one (0.7) gives a smaller relation error, but at three times that noise it loses the ACES
building's loops, where 0.2 keeps them (``--odometry-prior-weight`` sets it per replay)."""


SUBMAP_FINE_SIGMA = 0.1
"""The replay's likelihood-field blur for the submap SLAM [m] (the library's default is 0.025; kept
within two and eight cells): 1-degree beams hit a wall centimetres apart, and a narrow field about each
cell's mean hit is bumpy between them, so that the front end's refinement stops on its bumps and wanders
by centimetres; a field as wide as two cells is smooth between the hits, and the refinement lands where
the wall lies. On bench_slam_log (seeds 0-2) it took the relation error from 0.046 to 0.037 m (ACES)
and from 0.040 to 0.035 m (Intel), and at three times the noise from 0.074 to 0.062 m (ACES)."""

SUBMAP_FINE_REACH = 2.0
"""How far the replay's likelihood field reaches about each hit, in :data:`SUBMAP_FINE_SIGMA` [-] (the
library's default is 3): at 0.1 m, 4 cells instead of 7, so that its updates cost about half as much, for
the same relation errors (bench_slam_log, ACES, within 0.001 m)."""


def submap_config_for(log: SensorLog, resolution: float = 0.05, **overrides) -> SubmapSlamConfig:
    """A :class:`SubmapSlamConfig` for a log: no map rectangle (the submaps and the map grow with what is
    seen), returns used up to the LiDAR's reach in this log (:func:`_reach`, at most 30 m), no-return
    beams traced free for 5 m (at most the reach), the odometry prior weighted
    :data:`SUBMAP_ODOMETRY_PRIOR_WEIGHT`, the likelihood field blurred :data:`SUBMAP_FINE_SIGMA` (within
    two and eight cells) and reaching :data:`SUBMAP_FINE_REACH` of it, at ``resolution`` [m/cell];
    ``overrides`` replace any field."""
    if not len(log):
        raise ConfigError("log", "holds no scan")
    reach = min(max(_reach(log), 1.0), 30.0)
    fields = dict(resolution=resolution, max_range=reach, no_return_range=min(5.0, reach),
                  hit_depth=min(0.01, 0.5 * resolution), coarse_sigma=max(0.05, resolution),
                  fine_sigma=min(max(SUBMAP_FINE_SIGMA, 2.0 * resolution), 8.0 * resolution),
                  fine_reach=SUBMAP_FINE_REACH,
                  coarse_linear_step=max(0.05, resolution),
                  odometry_prior_weight=SUBMAP_ODOMETRY_PRIOR_WEIGHT)
    fields.update(overrides)
    return SubmapSlamConfig(**fields)


def replay_submap_slam(log: SensorLog, config: SubmapSlamConfig, max_scans: int | None = None) -> ReplayResult:
    """Map ``log`` with :class:`~nav_core.submap_slam.SubmapSlam` from its first odometry pose: the online
    pose after every scan, and every scan's pose after the last optimisation (it follows the node it was
    last tied to)."""
    slam = SubmapSlam(config)
    run = _GraphReplay(slam, log, max_scans)
    slam.finish()
    return ReplayResult(run.trajectory, run.times, slam.occupancy_grid(), slam.n_integrated, slam.n_matched,
                        slam.n_loop_closures, run.final_trajectory(slam.graph), run.cpu_times)


def amcl_config_for(grid: OccupancyGrid, **overrides) -> AmclConfig:
    """An :class:`AmclConfig` for a building-sized map (Nav2's motion noise and gates, a likelihood
    field as wide as a few cells of ``grid``, coarser KLD bins); ``overrides`` replace any field."""
    res = grid.info.resolution
    fields = dict(
        min_particles=300, max_particles=2000, kld_bin_x=0.2, kld_bin_y=0.2, kld_bin_theta=math.radians(10.0),
        alpha1=0.1, alpha2=0.1, alpha3=0.1, alpha4=0.05,
        z_hit=0.8, z_rand=0.2, sigma_hit=max(0.05, 2.0 * res), laser_likelihood_max_dist=max(0.5, 10.0 * res),
        update_min_d=0.1, update_min_a=0.1, update_max_interval=math.inf,
        recovery_alpha_slow=0.0, recovery_alpha_fast=0.0,
    )
    fields.update(overrides)
    return AmclConfig(**fields)


def replay_slam(log: SensorLog, config: SlamConfig, max_scans: int | None = None) -> ReplayResult:
    """Map ``log`` with SLAM from its first odometry pose; the pose after every scan."""
    slam = OccupancyGridSlam(config)
    run = _GraphReplay(slam, log, max_scans)
    if slam.n_loop_closures:
        slam.rebuild_map()
    return ReplayResult(run.trajectory, run.times, slam.occupancy_grid(), slam.n_integrated, run.matched,
                        slam.n_loop_closures, run.final_trajectory(slam.graph), run.cpu_times)


class _GraphReplay:
    """Feeds a log's scans to a pose-graph SLAM (``process(odom, scan)``, ``map_to_odom``, ``graph``):
    the online trajectory (stamp, x, y, yaw) after every scan, the wall and CPU time of each ``process``, the scans
    it matched, and each scan's pose relative to the newest graph node when it was processed, so that
    :meth:`final_trajectory` can follow the nodes after the last optimisation."""

    def __init__(self, slam, log: SensorLog, max_scans: int | None) -> None:
        scans = log.scans[:max_scans] if max_scans else log.scans
        self.trajectory = np.zeros((len(scans), 4))
        self.times = np.zeros(len(scans))
        self.cpu_times = np.zeros(len(scans))
        self.matched = 0
        self._node_of = np.full(len(scans), -1, dtype=np.int64)
        self._offsets: list[Pose2D] = []
        for k, item in enumerate(scans):
            c0 = time.process_time()
            t0 = time.perf_counter()
            result = slam.process(item.odom, item.scan)
            self.times[k] = time.perf_counter() - t0
            self.cpu_times[k] = time.process_time() - c0
            self.matched += int(result.matched)
            # the pose after any loop closure of this scan: the odometry through the map -> odom correction
            p = slam.map_to_odom.compose(item.odom)
            self.trajectory[k] = (item.stamp, p.x, p.y, p.theta)
            n = slam.graph.n_nodes - 1
            self._node_of[k] = n
            self._offsets.append(p.relative_to(slam.graph.pose(n)) if n >= 0 else p)

    def final_trajectory(self, graph) -> np.ndarray:
        """The trajectory with every scan tied to a node moved with that node's pose in ``graph`` now."""
        final = self.trajectory.copy()
        for k, n in enumerate(self._node_of):
            if n >= 0:
                q = graph.pose(int(n)).compose(self._offsets[k])
                final[k, 1:] = (q.x, q.y, q.theta)
        return final


def replay_amcl(log: SensorLog, grid: OccupancyGrid, config: AmclConfig, initial_pose: Pose2D | None = None,
                initial_sigma: tuple[float, float] = (0.3, math.radians(10.0)), seed: int = 0,
                max_scans: int | None = None) -> ReplayResult:
    """Localize ``log`` on ``grid`` with the particle filter, started about ``initial_pose`` (default:
    the first scan's odometry pose, the frame of a map that SLAM built from the same log) with
    standard deviations ``initial_sigma`` ([m], [rad]); the map-frame pose after every scan."""
    if not len(log):
        raise ConfigError("log", "holds no scan")
    pf = ParticleFilter(grid, config, np.random.default_rng(seed))
    start = log.scans[0].odom if initial_pose is None else initial_pose
    pf.initialize(start, np.diag([initial_sigma[0] ** 2, initial_sigma[0] ** 2, initial_sigma[1] ** 2]))
    scans = log.scans[:max_scans] if max_scans else log.scans
    traj = np.zeros((len(scans), 4))
    times = np.zeros(len(scans))
    for k, item in enumerate(scans):
        t0 = time.perf_counter()
        pf.update(item.odom, item.scan)
        p = pf.pose_in_map(item.odom)
        times[k] = time.perf_counter() - t0
        traj[k] = (item.stamp, p.x, p.y, p.theta)
    return ReplayResult(traj, times)


def write_trajectory(path: str | Path, trajectory: np.ndarray, fmt: str = "tum") -> Path:
    """Write (N, 4) [stamp, x, y, yaw] poses: ``tum`` (``stamp x y z qx qy qz qw`` lines, the TUM RGB-D
    benchmark's format) or ``csv`` (a ``stamp,x,y,yaw`` header, then one pose a row)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    if fmt == "tum":
        lines.append("# timestamp x y z qx qy qz qw")
        for t, x, y, th in trajectory:
            q = yaw_to_quaternion(th)
            lines.append(f"{t:.6f} {x:.6f} {y:.6f} 0 {q.x:.9f} {q.y:.9f} {q.z:.9f} {q.w:.9f}")
    elif fmt == "csv":
        lines.append("stamp,x,y,yaw")
        lines.extend(f"{t:.6f},{x:.6f},{y:.6f},{th:.9f}" for t, x, y, th in trajectory)
    else:
        raise ValueError(f"trajectory format must be 'tum' or 'csv' (got {fmt!r})")
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def read_trajectory(path: str | Path) -> np.ndarray:
    """(N, 4) [stamp, x, y, yaw] poses of a file :func:`write_trajectory` wrote (either format)."""
    path = Path(path)
    rows = []
    for line in path.read_text(encoding="ascii").splitlines():
        if not line or line.startswith("#") or line.startswith("stamp"):
            continue
        v = [float(x) for x in line.replace(",", " ").split()]
        if len(v) == 8:
            yaw = 2.0 * math.atan2(v[6], v[7])
            rows.append((v[0], v[1], v[2], math.remainder(yaw, 2 * math.pi)))
        elif len(v) == 4:
            rows.append(tuple(v))
        else:
            raise ValueError(f"{path.name}: a row of {len(v)} values (TUM has 8, CSV 4)")
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def map_fractions(grid: OccupancyGrid) -> dict[str, float]:
    """Shares of the map's cells that are free, occupied and unknown [-]."""
    n = grid.data.size
    return {"free": float(np.count_nonzero(grid.free_mask())) / n,
            "occupied": float(np.count_nonzero(grid.occupied_mask())) / n,
            "unknown": float(np.count_nonzero(grid.unknown_mask())) / n}


# --- command line ----------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m nav_core.replay",
        description="Replay a CARMEN log or a ROS 2 bag through nav_core's SLAM (--slam) or particle filter "
                    "(--amcl MAP.yaml); writes the map (PGM + YAML), the trajectory and replay.json.")
    p.add_argument("log", type=Path, help="a CARMEN log (.log, .clf, plain or gzipped) or a ROS 2 bag (folder, .db3, .mcap)")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--slam", action="store_true", help="build a map with SLAM")
    mode.add_argument("--amcl", type=Path, metavar="MAP.yaml", help="localize on this map_server map")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--scan-topic", default=None, help="bag: the LaserScan topic (default: the only one, else /scan)")
    p.add_argument("--odom-topic", default=None, help="bag: the Odometry topic (default: the only one, else /odom)")
    p.add_argument("--range-max", type=float, default=None,
                   help="CARMEN FLASER: the LiDAR's range limit [m] (default: a PARAM line's, else the largest reading)")
    p.add_argument("--resolution", type=float, default=0.05, help="SLAM map cell size [m] (default: 0.05)")
    p.add_argument("--margin", type=float, default=1.0,
                   help="SLAM map: extra room beyond the odometry extent plus the LiDAR's reach [m] (default: 1)")
    p.add_argument("--backend", choices=["grid", "submap"], default="grid",
                   help="--slam: 'grid', nav_core.slam on one map rectangle sized from the log (the default), or "
                        "'submap', nav_core.submap_slam: growing submaps, per-scan cost bounded by the LiDAR's "
                        "reach, loop closure by branch and bound (--margin does not apply)")
    p.add_argument("--odometry-prior-weight", type=float, default=None,
                   help=f"--backend submap: the front end's odometry prior weight (default: "
                        f"{SUBMAP_ODOMETRY_PRIOR_WEIGHT}, for odometry good to a few percent; lower it for "
                        f"worse odometry)")
    p.add_argument("--max-scans", type=int, default=None, help="replay only the first N scans")
    p.add_argument("--format", choices=["tum", "csv"], default="tum", help="trajectory file format (default: tum)")
    p.add_argument("--initial-pose", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"),
                   help="--amcl: the start pose on the map [m, m, rad] (default: the first odometry pose)")
    p.add_argument("--seed", type=int, default=0, help="--amcl: the particle filter's random seed (default: 0)")
    return p


def main(argv: list[str] | None = None) -> int:
    """The command line; exit code 2 and one ``error:`` line on a bad input."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        log = read_log(args.log, scan_topic=args.scan_topic, odom_topic=args.odom_topic, range_max=args.range_max)
        if not len(log):
            raise LogFormatError(f"{args.log}: no scan in the log")
        summary: dict = {"log": str(args.log), "format": log.format, "scans_in_log": len(log),
                         "range_max_m": log.range_max(), "odometry_path_m": round(log.travelled(), 3),
                         "notes": log.notes}
        if args.max_scans:  # the map spans the scans replayed, not the whole log
            log.scans = log.scans[:args.max_scans]
        if args.slam:
            if args.backend == "submap":
                extra = {} if args.odometry_prior_weight is None else \
                    {"odometry_prior_weight": args.odometry_prior_weight}
                config = submap_config_for(log, args.resolution, **extra)
                result = replay_submap_slam(log, config)
            else:
                config = slam_config_for(log, args.resolution, args.margin)
                result = replay_slam(log, config)
            grid = result.grid
            yaml_path = map_io.save_map(grid, args.out / "map.yaml", occupied_thresh=config.occupied_threshold / 100.0)
            summary.update(mode="slam", backend=args.backend, map=str(yaml_path), map_cells=[grid.info.width, grid.info.height],
                           map_size_m=[round(v, 3) for v in grid.info.size_m], resolution_m=grid.info.resolution,
                           map_origin_m=[grid.info.origin.x, grid.info.origin.y],
                           map_fractions={k: round(v, 4) for k, v in map_fractions(grid).items()},
                           scans_integrated=result.integrated, scans_matched=result.matched,
                           loop_closures=result.loop_closures,
                           slam_config={k: v for k, v in dataclasses.asdict(config).items()})
        else:
            grid = map_io.load_map(args.amcl)
            start = Pose2D(*args.initial_pose) if args.initial_pose else None
            result = replay_amcl(log, grid, amcl_config_for(grid), start, seed=args.seed)
            summary.update(mode="amcl", map=str(args.amcl))
    except (LogFormatError, ConfigError, map_io.MapFormatError, ImportError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    traj_path = write_trajectory(args.out / f"trajectory.{args.format}", result.trajectory, args.format)
    times = result.times
    summary.update(scans=len(result.trajectory), trajectory=str(traj_path),
                   time_per_scan_ms={"median": round(1e3 * float(np.median(times)), 3),
                                     "mean": round(1e3 * float(np.mean(times)), 3),
                                     "first": round(1e3 * float(times[0]), 1)},
                   wall_time_s=round(float(times.sum()), 2))
    (args.out / "replay.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    _log.info("%s: %d scans, %.1f ms a scan (median), %s", args.log.name, len(result.trajectory),
              1e3 * float(np.median(times)),
              f"map {summary['map_cells'][0]} x {summary['map_cells'][1]} cells at {summary['resolution_m']} m "
              f"-> {summary['map']}" if args.slam else f"trajectory -> {traj_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
