"""Regulated pure pursuit benchmark: compute() time and tracking of an S-shaped path across the table.

Run: ``python -m benchmarks.bench_control``. A kinematic unicycle follows an
S-curve (amplitude 0.35 m over 2.2 m) at 0.5 m/s on the table costmap with
the collision check on; prints the median compute() time (target <= 100 us),
with a bare pure pursuit (no regulation, no collision check) in the same run
as the reference, and the cross-track RMS error (target <= 2 cm).
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.support.report import Figure, format_table
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.control import ControlStatus, RegulatedPurePursuit
from nav_core.costmap import Costmap
from nav_core.geometry import Pose2D, Twist2D, integrate_unicycle
from nav_core.planning import Path


def s_curve(n: int) -> np.ndarray:
    x = np.linspace(0.4, 2.6, n)
    return np.column_stack((x, 1.0 + 0.35 * np.sin((x - 0.4) / 2.2 * 2 * np.pi)))


def bare_pure_pursuit(xy: np.ndarray, pose: Pose2D, lookahead: float, v: float) -> Twist2D:
    """Reference: textbook pure pursuit (nearest point, carrot, curvature), nothing else."""
    d = np.hypot(xy[:, 0] - pose.x, xy[:, 1] - pose.y)
    i = int(np.argmin(d))
    j = i + int(np.argmax(d[i:] >= lookahead)) if np.any(d[i:] >= lookahead) else len(xy) - 1
    dx, dy = xy[j, 0] - pose.x, xy[j, 1] - pose.y
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    y = -s * dx + c * dy
    return Twist2D(v, v * 2.0 * y / max(dx * dx + dy * dy, 1e-9))


def run() -> list[Figure]:
    costmap = Costmap(table_occupancy_grid(0.02))
    path = Path.from_xy(s_curve(120))
    truth = cKDTree(s_curve(40000))
    ctl = RegulatedPurePursuit(costmap)
    ctl.set_plan(path)
    pose = Pose2D(float(path.poses[0, 0]), float(path.poses[0, 1]), float(path.poses[0, 2]))
    vel = Twist2D(0.0, 0.0)
    dt = 1.0 / ctl.config.control_frequency
    compute_times, errors, poses = [], [], []
    t = 0.0
    while t < 30.0:
        t0 = time.perf_counter()
        result = ctl.compute(pose, vel, dt)
        compute_times.append(time.perf_counter() - t0)
        if result.status is ControlStatus.GOAL_REACHED:
            break
        vel = result.cmd
        for _ in range(5):
            pose = integrate_unicycle(pose, vel.v, vel.omega, dt / 5)
            errors.append(truth.query((pose.x, pose.y))[0])
        poses.append(pose)
        t += dt
    # time the compute call again on the recorded poses (steady state, warm caches)
    ctl.set_plan(path)
    repeat = []
    for p in poses:
        t0 = time.perf_counter()
        ctl.compute(p, Twist2D(0.5, 0.0), dt)
        repeat.append(time.perf_counter() - t0)
    xy = np.asarray(path.xy)
    ref = []
    for p in poses:
        t0 = time.perf_counter()
        bare_pure_pursuit(xy, p, 0.25, 0.5)
        ref.append(time.perf_counter() - t0)
    ours = statistics.median(repeat)
    theirs = statistics.median(ref)
    rms = math.sqrt(float(np.mean(np.square(errors))))
    return [
        Figure("RPP compute() per call, table costmap, collision check on", ours * 1e6, "us", 100.0,
               note=f"median of {len(repeat)} calls"),
        Figure("bare pure pursuit per call (reference)", theirs * 1e6, "us",
               note=f"ours / reference = {ours / theirs:.2f}"),
        Figure("S-path cross-track RMS at 0.5 m/s", rms * 100, "cm", 2.0,
               note=f"max {max(errors) * 100:.2f} cm; {t:.2f} s for {path.length:.2f} m; {result.status.value}"),
        Figure("final distance to goal", result.distance_to_goal, "m", ctl.config.goal_checker.xy_goal_tolerance),
    ]


def main() -> None:
    print(format_table("Control (regulated pure pursuit, kinematic unicycle)", run()))


if __name__ == "__main__":
    main()
