"""The LiDAR obstacle layer in the mission: spurious returns do not box the robot in, and the
opponent is marked in every scan that sees it near (EurobotMission-v0, greedy policy)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from nav_core.geometry import points_in_polygon

NEAR_ROBOT = 0.25  # a new obstacle cell this close to the robot's centre can box it in [m]
ON_OPPONENT = 0.03  # a return or cell within this of the opponent's outline is on it [m]


def outline_distance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance [m] of each (N, 2) point to the polygon's outline."""
    d = np.full(len(points), np.inf)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        e = b - a
        u = np.clip(((points - a) @ e) / (e @ e), 0.0, 1.0)
        d = np.minimum(d, np.hypot(*(points - a - u[:, None] * e).T))
    return d


def play(seed: int, faults: dict, until: float) -> dict:
    """Play greedy until ``until`` [s] of match time, watching every obstacle-layer update."""
    env = gym.make("EurobotMission-v0", config={"faults": faults})
    policy = policies.make("greedy", env)
    obs, _ = env.reset(seed=seed)
    sim = env.unwrapped.sim
    nav = sim.navigator
    costmap = nav.costmap
    info = costmap.info
    max_range = nav.obstacle_layer.config.obstacle_max_range
    stats = {"scans": 0, "boxed": 0, "opponent_near": 0, "opponent_marked": 0}
    update = nav.update_obstacles

    def watched(pose, scan):
        before = costmap.obstacle_mask.copy()
        update(pose, scan)
        stats["scans"] += 1
        robot = sim.world.robot_pose(sim.team)
        opponent = np.asarray(sim.world.robot_footprint(sim.team.opponent), dtype=float)
        rows, cols = np.nonzero(costmap.obstacle_mask)
        cells = info.grid_to_world_array(np.column_stack((cols, rows)))
        on = np.zeros(len(cells), dtype=bool)
        if len(cells):
            near = outline_distance(cells, opponent) < info.resolution + ON_OPPONENT
            on = points_in_polygon(cells, opponent) | near
        new = ~before[rows, cols] & ~on
        if np.any(new & (np.hypot(cells[:, 0] - robot.x, cells[:, 1] - robot.y) < NEAR_ROBOT)):
            stats["boxed"] += 1
        seen = outline_distance(scan.points_map(pose), opponent) < ON_OPPONENT
        seen &= scan.ranges[scan.valid_mask()] <= max_range
        centre = opponent.mean(axis=0)
        if np.count_nonzero(seen) >= 3 and math.hypot(centre[0] - robot.x, centre[1] - robot.y) < 1.5:
            stats["opponent_near"] += 1
            stats["opponent_marked"] += bool(on.any())

    nav.update_obstacles = watched
    while sim.time < until:
        action, _ = policy.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return stats


def test_spurious_returns_do_not_put_new_obstacles_next_to_the_robot():
    """3% spurious returns: without evidence a new obstacle cell appeared within 0.25 m of the
    robot in 92% of scans (20 matches); now in a few percent, none on most scans."""
    stats = play(3001, {"lidar": {"spurious": 0.03}}, until=40.0)
    assert stats["scans"] > 300
    assert stats["boxed"] / stats["scans"] < 0.10, stats


RAM = {"opponent": {"behaviour": "ram"}}  # the opponent drives at our robot: it comes near


@pytest.mark.parametrize("seed, faults", [(3000, RAM), (3001, RAM | {"lidar": {"spurious": 0.03, "beam_dropout": 0.3}})],
                         ids=["fault-free", "spurious + dropout"])
def test_the_opponent_near_the_robot_is_marked_in_every_scan_that_sees_it(seed, faults):
    """Within 1.5 m and seen by three returns or more, the opponent has a lethal cell on its outline
    after every such scan: its returns are a cluster, confirmed at once, as before evidence."""
    stats = play(seed, faults, until=30.0)
    assert stats["opponent_near"] > 20, stats
    assert stats["opponent_marked"] == stats["opponent_near"], stats
