"""Physics world benchmark: real-time factor of a match, one LiDAR scan, one rendered frame.

Run: ``python -m benchmarks.bench_world``. Both robots drive a scripted
waypoint tour (a plain steering law, no navigation stack) for a 100 s match
with the physics at 100 Hz, both robots' wheel odometry at 20 Hz, and our
robot's LiDAR and camera at 10 Hz (the opponent's driver uses ground truth,
as in the env). The reference for the LiDAR is a 1 cm ray-marching cast over the
table's occupancy grid in numpy, computed in the same run.
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchmarks.support.report import Figure, format_table, median_time
from eurobot_gym.render import TableRenderer
from eurobot_gym.rules import Team
from eurobot_gym.table_map import table_occupancy_grid
from eurobot_gym.world import Camera, CameraConfig, Lidar, LidarConfig, OdometryConfig, TableWorld, WheelOdometry
from nav_core.geometry import Twist2D, wrap_angle

TOURS = {
    Team.BLUE: [(2.6, 1.2), (2.4, 0.4), (1.6, 0.45), (2.0, 1.1)],
    Team.YELLOW: [(0.4, 1.2), (0.6, 0.4), (1.4, 0.45), (1.0, 1.1)],
}


def steer(world: TableWorld, team: Team, target: list[int]) -> Twist2D:
    pose = world.robot_pose(team)
    wx, wy = TOURS[team][target[0]]
    if math.hypot(wx - pose.x, wy - pose.y) < 0.1:
        target[0] = (target[0] + 1) % len(TOURS[team])
        wx, wy = TOURS[team][target[0]]
    err = wrap_angle(math.atan2(wy - pose.y, wx - pose.x) - pose.theta)
    return Twist2D(0.0 if abs(err) > 1.0 else 0.5 * math.cos(err), max(-3.0, min(3.0, 4.0 * err)))


def run_match(seed: int = 0) -> tuple[float, TableWorld]:
    rng = np.random.default_rng(seed)
    world = TableWorld(rng=rng)
    lidar = Lidar(LidarConfig(), np.random.default_rng(seed + 1))
    camera = Camera(CameraConfig(), np.random.default_rng(seed + 2))
    odom = {t: WheelOdometry(OdometryConfig(), 0.25, np.random.default_rng(seed + 3), world.robot_pose(t)) for t in Team}
    targets = {t: [0] for t in Team}
    t0 = time.perf_counter()
    for k in range(2000):  # 20 Hz control for 100 s
        for team in Team:
            world.set_command(team, steer(world, team, targets[team]))
        world.step(0.05)
        for team in Team:
            odom[team].update(world.robot_pose(team), world.time)
        if k % 2 == 1:  # our robot's LiDAR and camera at 10 Hz (the opponent runs on ground truth)
            lidar.scan(world, Team.BLUE)
            camera.detect(world, Team.BLUE)
    return time.perf_counter() - t0, world


def raymarch_reference(occupied: np.ndarray, res: float, x: float, y: float, angles: np.ndarray, rmax: float) -> np.ndarray:
    """Reference: march every beam in 1 cm steps over the occupancy grid (numpy, vectorised)."""
    steps = np.arange(0.0, rmax, 0.01)
    xs = x + np.cos(angles)[:, None] * steps[None, :]
    ys = y + np.sin(angles)[:, None] * steps[None, :]
    ix = np.clip((xs / res).astype(np.int64), 0, occupied.shape[1] - 1)
    iy = np.clip((ys / res).astype(np.int64), 0, occupied.shape[0] - 1)
    hit = occupied[iy, ix]
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), steps[first], np.inf)


def run() -> list[Figure]:
    run_match(0)  # warm-up (numba caches, imports)
    walls = [run_match(s)[0] for s in range(3)]
    wall = float(np.median(walls))
    world = TableWorld()
    lidar = Lidar(LidarConfig(noise_sigma=0.0), np.random.default_rng(0))
    t_scan = median_time(lambda: lidar.scan(world, Team.BLUE, noisy=False), repeats=200)
    grid = table_occupancy_grid(0.01)
    occ = grid.occupied_mask()
    pose = world.robot_pose(Team.BLUE)
    angles = -math.pi + 2 * math.pi / 360 * np.arange(360) + pose.theta
    t_ref = median_time(lambda: raymarch_reference(occ, 0.01, pose.x, pose.y, angles, 3.5), repeats=30)
    camera = Camera(CameraConfig(), np.random.default_rng(0))
    t_cam = median_time(lambda: camera.detect(world, Team.BLUE), repeats=200)
    t_phys = median_time(lambda: world.step(0.01), repeats=500)
    renderer = TableRenderer()
    scan = lidar.scan(world, Team.BLUE)
    t_frame = median_time(lambda: renderer.render(world, scans={Team.BLUE: scan}), repeats=30)
    return [
        Figure("100 s match, 2 robots touring, LiDAR + camera + odometry", wall, "s",
               note=f"median of 3; real-time factor {100.0 / wall:.0f}x"),
        Figure("real-time factor (one core, navigation stack excluded)", 100.0 / wall, "x", 200.0, higher_is_better=True),
        Figure("one physics step (100 Hz, 32 crates)", t_phys * 1e6, "us"),
        Figure("one 360-beam LiDAR scan (exact)", t_scan * 1e3, "ms", 0.3),
        Figure("1 cm ray-marching numpy scan (reference)", t_ref * 1e3, "ms",
               note=f"ratio reference / ours = {t_ref / t_scan:.0f}x"),
        Figure("one camera detection pass", t_cam * 1e6, "us"),
        Figure("rgb_array frame 912 x 612 with LiDAR rays", t_frame * 1e3, "ms"),
    ]


def main() -> None:
    print(format_table("Physics world (pymunk), sensors and rendering", run()))


if __name__ == "__main__":
    main()
