"""Planning-and-control demo on the Eurobot table: blue nest to a far pantry.

Run: ``python -m evaluate.nav_demo [--pantry ID] [--out DIR]``. Plans with A*
on the inflated table costmap from the blue nest to a pantry (by default the
one farthest from the nest), follows the path with regulated pure pursuit on
a kinematic unicycle at the control rate, prints path length, driving time
and tracking error, and writes a PNG of the table with the path and the
driven trajectory, plus the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path as FilePath

import numpy as np

from eurobot_gym import rules
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.control import ControlStatus, RegulatedPurePursuit
from nav_core.costmap import Costmap
from nav_core.geometry import Pose2D, Twist2D, integrate_unicycle
from nav_core.params import NavConfig
from nav_core.planning import PlanFailure, PlannerConfig, GridPlanner


def distance_to_polyline(xy: np.ndarray, point: tuple[float, float]) -> float:
    """Distance [m] from ``point`` to the polyline ``xy`` ((N, 2))."""
    a, b = xy[:-1], xy[1:]
    d = b - a
    p = np.asarray(point) - a
    len2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    u = np.clip(np.einsum("ij,ij->i", p, d) / len2, 0.0, 1.0)
    return float(np.min(np.hypot(*(p - u[:, None] * d).T)))


def run_demo(pantry_id: int | None, resolution: float, max_time: float) -> dict:
    nest = rules.NESTS[rules.Team.BLUE]
    start = Pose2D(*nest.centre, math.pi)
    if pantry_id is None:
        pantry = max(rules.PANTRIES, key=lambda p: math.dist(p.centre, nest.centre))
    else:
        pantry = rules.PANTRIES[pantry_id]
    goal = Pose2D(*pantry.centre, 0.0)
    nav = NavConfig()
    goal_threshold = nav.controller.goal_checker.xy_goal_tolerance
    costmap = Costmap(table_occupancy_grid(resolution), nav.costmap)
    # pantries touch the borders: accept the nearest reachable cell within the seed's goal_threshold
    planner = GridPlanner(costmap, PlannerConfig(goal_tolerance=goal_threshold))
    planner.plan(start, goal)  # warm-up: the first call loads (or compiles) the numba kernels
    t0 = time.perf_counter()
    path = planner.plan(start, goal)
    plan_ms = (time.perf_counter() - t0) * 1e3
    if isinstance(path, PlanFailure):
        raise SystemExit(f"planning failed: {path}")
    # drive to the path's end if need be; the seed's check_goal_reached (distance to the
    # pantry centre < goal_threshold) ends the drive as soon as it holds
    tight = replace(nav.controller, goal_checker=replace(nav.controller.goal_checker, xy_goal_tolerance=0.03))
    controller = RegulatedPurePursuit(costmap, tight)
    controller.set_plan(path)
    dt = nav.controller.control_period
    pose, vel, t = start, Twist2D(0.0, 0.0), 0.0
    trajectory, errors, compute_us = [start], [], []
    status = ControlStatus.TRACKING
    while t < max_time:
        c0 = time.perf_counter()
        result = controller.compute(pose, vel, dt)
        compute_us.append((time.perf_counter() - c0) * 1e6)
        status = result.status
        if math.hypot(pose.x - goal.x, pose.y - goal.y) < goal_threshold:
            status = ControlStatus.GOAL_REACHED
            break
        if status in (ControlStatus.GOAL_REACHED, ControlStatus.BLOCKED):
            break
        vel = result.cmd
        for _ in range(5):
            pose = integrate_unicycle(pose, vel.v, vel.omega, dt / 5)
        trajectory.append(pose)
        errors.append(distance_to_polyline(path.xy, (pose.x, pose.y)))
        t += dt
    return {
        "start": [start.x, start.y, start.theta],
        "pantry_id": pantry.id,
        "goal": [goal.x, goal.y],
        "resolution_m": resolution,
        "plan_time_ms": plan_ms,
        "path_length_m": path.length,
        "path_poses": len(path),
        "drive_time_s": t,
        "status": status.value,
        "tracking_rms_m": float(np.sqrt(np.mean(np.square(errors)))) if errors else 0.0,
        "tracking_max_m": float(np.max(errors)) if errors else 0.0,
        "final_distance_to_pantry_m": math.hypot(pose.x - goal.x, pose.y - goal.y),
        "goal_threshold_m": goal_threshold,
        "controller_compute_median_us": float(np.median(compute_us)),
        "_path": path.xy.tolist(),
        "_trajectory": [[p.x, p.y] for p in trajectory],
        "_costs": costmap.costs,
    }


def write_figure(result: dict, png: FilePath) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evaluate.table_figure import draw_table

    fig, ax = plt.subplots(figsize=(9, 6.4))
    draw_table(ax)
    costs = result["_costs"].astype(float)
    costs[costs == 0] = np.nan
    res = result["resolution_m"]
    ax.imshow(costs, origin="lower", extent=(0, costs.shape[1] * res, 0, costs.shape[0] * res),
              cmap="Reds", alpha=0.35, vmin=0, vmax=254, zorder=1.5)
    path = np.asarray(result["_path"])
    traj = np.asarray(result["_trajectory"])
    ax.plot(path[:, 0], path[:, 1], "--", color="black", lw=1.5, label=f"A* path ({result['path_length_m']:.2f} m)", zorder=5)
    ax.plot(traj[:, 0], traj[:, 1], color="#d62728", lw=2, label=f"driven ({result['drive_time_s']:.1f} s, RMS {result['tracking_rms_m'] * 100:.1f} cm)", zorder=6)
    ax.plot(*result["start"][:2], "o", color="#1f5fbf", ms=8, zorder=7)
    ax.plot(*result["goal"], "*", color="black", ms=12, zorder=7, label=f"pantry P{result['pantry_id']}")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Blue nest to pantry: A* on the inflated costmap, regulated pure pursuit")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pantry", type=int, default=None, help=f"pantry id 0..{len(rules.PANTRIES) - 1} (default: the farthest)")
    parser.add_argument("--resolution", type=float, default=0.02, help="costmap resolution [m] (default 0.02)")
    parser.add_argument("--max-time", type=float, default=30.0, help="driving time limit [s]")
    parser.add_argument("--out", type=FilePath, default=FilePath("reports/nav_demo"), help="output folder")
    args = parser.parse_args(argv)
    if args.pantry is not None and not 0 <= args.pantry < len(rules.PANTRIES):
        parser.error(f"--pantry must be in 0..{len(rules.PANTRIES) - 1} (got {args.pantry})")
    if not (args.resolution > 0):
        parser.error(f"--resolution must be > 0 (got {args.resolution})")
    result = run_demo(args.pantry, args.resolution, args.max_time)
    png = args.out / "nav_demo.png"
    write_figure(result, png)
    public = {k: v for k, v in result.items() if not k.startswith("_")}
    (args.out / "nav_demo.json").write_text(json.dumps(public, indent=2))
    print(f"Blue nest ({result['start'][0]:.3f}, {result['start'][1]:.3f}) -> pantry P{result['pantry_id']} "
          f"({result['goal'][0]:.3f}, {result['goal'][1]:.3f}) on the {args.resolution * 100:g} cm table costmap")
    rows = [
        ("plan time", f"{result['plan_time_ms']:.2f} ms"),
        ("path length", f"{result['path_length_m']:.3f} m ({result['path_poses']} poses)"),
        ("driving time", f"{result['drive_time_s']:.2f} s (sim)"),
        ("outcome", result["status"]),
        ("tracking error RMS / max", f"{result['tracking_rms_m'] * 100:.2f} / {result['tracking_max_m'] * 100:.2f} cm"),
        ("final distance to pantry centre", f"{result['final_distance_to_pantry_m']:.3f} m (goal_threshold {result['goal_threshold_m']} m)"),
        ("controller compute (median)", f"{result['controller_compute_median_us']:.0f} us"),
    ]
    for name, value in rows:
        print(f"  {name:<32} {value}")
    print(f"wrote {png} and {args.out / 'nav_demo.json'}")
    reached = result["final_distance_to_pantry_m"] < result["goal_threshold_m"]
    return 0 if reached else 1


if __name__ == "__main__":
    sys.exit(main())
