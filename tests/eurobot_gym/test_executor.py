"""The option executor's fixed costs: turning to face a goal, braking for where the robot stops,
backing off a placed crate.

Kinematic cases (the navigator on the empty table's costmap, each command applied for one control
period to a unicycle, the velocity taken as commanded) checked by hand, and one full-stack delivery.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
from eurobot_gym.config import ENV_NAV, ExecutorConfig, make_config
from eurobot_gym.messages import PoseStamped
from eurobot_gym.navigator import NavGoal, Navigator, NavStatus
from nav_core.geometry import Pose2D, Twist2D, integrate_unicycle, wrap_angle
from nav_core.params import NavConfig


def _drive(nav: Navigator, pose: Pose2D, goal: NavGoal, max_time: float = 10.0):
    """Run ``goal`` from ``pose``: the final pose, the commands and the time taken [s]."""
    dt = ExecutorConfig().control_period
    nav.start(goal, pose, 0.0)
    vel, t, cmds = Twist2D(0.0, 0.0), 0.0, []
    while nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING) and t < max_time:
        cmd = nav.tick(pose, vel, t)
        if nav.status is NavStatus.ARRIVED:
            break
        cmds.append(cmd)
        pose = integrate_unicycle(pose, cmd.v, cmd.omega, dt)
        vel, t = cmd, t + dt
    return pose, cmds, t


@pytest.mark.parametrize("turn", [1.5, -2.5, 3.0])
def test_a_facing_goal_reached_turns_once_towards_its_heading(turn):
    """Already within the goal's 4 cm: the robot turns on the spot the short way round to the
    heading, never back, as fast as the turn rate and the braking allow (the controller, aiming
    at a path end a centimetre away, used to swing the robot to and fro for seconds)."""
    nav = Navigator(ENV_NAV, ExecutorConfig(), lidar_obstacles=False)
    start = Pose2D(1.5, 1.0, 0.0)
    goal = NavGoal(PoseStamped(Pose2D(1.51, 1.0, turn), 0.0), 0.04, face=True, yaw_tolerance=0.12)
    pose, cmds, t = _drive(nav, start, goal)
    assert nav.status is NavStatus.ARRIVED
    assert abs(wrap_angle(turn - pose.theta)) <= 0.12
    assert all(c.v == 0.0 for c in cmds)
    assert all(c.omega * math.copysign(1.0, turn) >= 0.0 for c in cmds)  # one way only
    rate = ENV_NAV.controller.rotate_to_heading_angular_vel
    assert t <= abs(turn) / rate + 0.6  # ramping up and braking within 0.6 s more than the bare turn


def test_a_goal_reached_at_a_distance_is_braked_for_where_the_robot_stops():
    """A crate against the right border (lethal from x = 2.98 m) fetched from 0.65 m away with the
    fetch's 0.215 m tolerance: the controller follows the plan cut 1 cm inside the tolerance, so
    its collision check never looks at the border beyond where the robot stops, and it arrives
    braking, not at cruise speed."""
    nav = Navigator(ENV_NAV, ExecutorConfig(), lidar_obstacles=False)
    crate = Pose2D(2.95, 1.0)
    goal = NavGoal(PoseStamped(crate, 0.0), 0.215)
    pose, cmds, t = _drive(nav, Pose2D(2.30, 1.0, 0.0), goal)
    assert nav.status is NavStatus.ARRIVED
    d = math.hypot(pose.x - crate.x, pose.y - crate.y)
    assert 0.19 <= d <= 0.215
    moving = [c.v for c in cmds]
    first_stop = next((i for i, v in enumerate(moving) if v == 0.0 and i > 0), None)
    assert first_stop is None, f"stopped on the way at tick {first_stop}"  # never blocked
    # the last command, a control period before arrival (within 5 cm of the plan's end): braking at
    # 1 m/s^2, sqrt(2 * 1 * 0.05) = 0.32 m/s at most, not cruising at 0.5 m/s
    assert moving[-1] <= math.sqrt(2 * 1.0 * 0.05)
    assert t <= 0.44 / 0.5 + 0.9  # 0.44 m at cruise, plus starting and braking


def test_nav2s_linear_approach_is_still_there_for_a_library_user():
    """nav_core's own default keeps Nav2's linear slow-down: the same fetch takes longer."""
    crate = Pose2D(2.95, 1.0)
    times = {}
    for name, nav_cfg in (("env", ENV_NAV), ("nav2", NavConfig())):
        nav = Navigator(nav_cfg, ExecutorConfig(), lidar_obstacles=False)
        _, _, times[name] = _drive(nav, Pose2D(2.30, 1.0, 0.0), NavGoal(PoseStamped(crate, 0.0), 0.215))
    assert times["env"] < times["nav2"]


@pytest.mark.parametrize("backoff", [0.0, 0.06])
def test_the_robot_backs_off_the_crate_it_has_placed(backoff):
    """After a successful delivery the robot stands place_offset + place_backoff behind the crate
    it placed (within a centimetre and a half of braking and odometry), facing it."""
    config = make_config({"opponent": "none", "executor": {"place_backoff": backoff}})
    env = gym.make("EurobotMission-v0", config=config)
    obs, info = env.reset(seed=11)
    import policies

    pol = policies.make("heuristic", env)
    sim = env.unwrapped.sim
    for _ in range(40):
        a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
        held = set(sim.world.carried(sim.team))
        delivered = sim.stats.crates_delivered
        obs, _, term, trunc, info = env.step(int(a))
        if sim.stats.crates_delivered > delivered:
            break
        assert not (term or trunc)
    else:
        pytest.fail("no delivery in 40 decisions")
    (placed,) = held - set(sim.world.carried(sim.team))
    crate = next(c for c in sim.world.crates() if c.id == placed)
    p = sim.world.robot_pose(sim.team)
    ahead = (crate.x - p.x) * math.cos(p.theta) + (crate.y - p.y) * math.sin(p.theta)
    aside = -(crate.x - p.x) * math.sin(p.theta) + (crate.y - p.y) * math.cos(p.theta)
    assert ahead == pytest.approx(config.world.gripper.place_offset + backoff, abs=0.015)
    assert abs(aside) < 0.08  # the gripper may set it down beside the centre line, where there is room
