import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nav_core.control import ControllerConfig, ControlStatus, GoalCheckerConfig, RegulatedPurePursuit
from nav_core.costmap import Costmap
from nav_core.geometry import Pose2D, Twist2D, integrate_unicycle
from nav_core.planning import GridPlanner, Path


def drive(controller, pose, max_time=30.0, dt=0.05, substeps=5, on_step=None):
    """Kinematic unicycle: apply each command for one control period."""
    vel = Twist2D(0.0, 0.0)
    log = []
    t = 0.0
    while t < max_time:
        result = controller.compute(pose, vel, dt)
        log.append((t, pose, result))
        if result.status in (ControlStatus.GOAL_REACHED, ControlStatus.BLOCKED):
            break
        vel = result.cmd
        for _ in range(substeps):
            pose = integrate_unicycle(pose, vel.v, vel.omega, dt / substeps)
        if on_step is not None:
            on_step(pose)
        t += dt
    return pose, log


def s_curve(n=2000):
    x = np.linspace(0.4, 2.6, n)
    y = 1.0 + 0.35 * np.sin((x - 0.4) / 2.2 * 2 * np.pi)
    return np.column_stack((x, y))


def test_follows_s_path_through_table_within_2cm(table_costmap):
    sparse = s_curve(120)
    path = Path.from_xy(sparse)
    ctl = RegulatedPurePursuit(table_costmap)
    ctl.set_plan(path)
    truth = cKDTree(s_curve(40000))
    start = Pose2D(sparse[0, 0], sparse[0, 1], float(path.poses[0, 2]))
    errors = []
    final, log = drive(ctl, start, on_step=lambda p: errors.append(truth.query((p.x, p.y))[0]))
    speeds = [r.cmd.v for _, _, r in log]
    rms = math.sqrt(np.mean(np.square(errors)))
    assert log[-1][2].status is ControlStatus.GOAL_REACHED
    assert max(speeds) == pytest.approx(0.5)  # cruises at the desired 0.5 m/s
    assert rms <= 0.02, f"cross-track RMS {rms * 100:.2f} cm"
    assert final.distance_to(path.goal) <= ctl.config.goal_checker.xy_goal_tolerance


def test_stops_within_tight_tolerance_and_does_not_oscillate(table_costmap):
    cfg = ControllerConfig(goal_checker=GoalCheckerConfig(xy_goal_tolerance=0.02, check_yaw=True, yaw_goal_tolerance=0.05))
    ctl = RegulatedPurePursuit(table_costmap, cfg)
    path = Path.from_xy(np.array([[0.5, 0.5], [1.5, 0.5]]), goal_yaw=math.pi / 2)
    ctl.set_plan(path)
    final, log = drive(ctl, Pose2D(0.5, 0.5, 0.0))
    assert log[-1][2].status is ControlStatus.GOAL_REACHED
    assert final.distance_to(path.goal) <= 0.02
    assert abs(final.theta - math.pi / 2) <= 0.05
    # turning to the goal yaw: the rate never changes sign (no swinging past the heading)
    omegas = [r.cmd.omega for _, _, r in log if r.status is ControlStatus.ROTATING]
    assert omegas and all(w >= 0 for w in omegas)
    # once reached, it stays reached with a zero command
    for _ in range(20):
        r = ctl.compute(final, Twist2D(0.0, 0.0))
        assert r.status is ControlStatus.GOAL_REACHED and r.cmd == (0.0, 0.0)


def test_refuses_to_drive_into_obstacle_on_path(table_costmap):
    planner = GridPlanner(table_costmap)
    path = planner.plan(Pose2D(0.5, 1.0), Pose2D(2.5, 1.0))
    ctl = RegulatedPurePursuit(table_costmap)
    ctl.set_plan(path)
    # an opponent box dropped on the path after planning
    table_costmap.mark_polygon(np.array([[1.4, 0.85], [1.6, 0.85], [1.6, 1.15], [1.4, 1.15]]))
    poses = []
    final, log = drive(ctl, Pose2D(0.5, 1.0, 0.0), on_step=poses.append)
    assert log[-1][2].status is ControlStatus.BLOCKED
    assert log[-1][2].cmd == (0.0, 0.0)
    assert not any(table_costmap.in_collision(p) for p in poses)
    assert 1.0 < final.x < 1.4 - 0.15


def test_rotates_in_place_towards_a_path_behind():
    ctl = RegulatedPurePursuit(None)
    ctl.set_plan(Path.from_xy(np.array([[1.0, 1.0], [0.0, 1.0]])))
    r = ctl.compute(Pose2D(1.0, 1.0, 0.0), Twist2D(0.0, 0.0))
    assert r.status is ControlStatus.ROTATING and r.cmd.v == 0.0 and r.cmd.omega != 0.0


def test_acceleration_and_speed_limits(table_costmap):
    cfg = ControllerConfig()
    ctl = RegulatedPurePursuit(table_costmap, cfg)
    ctl.set_plan(Path.from_xy(s_curve(100)))
    start = Pose2D(0.4, 1.0, float(ctl.path.poses[0, 2]))
    _, log = drive(ctl, start)
    cmds = [r.cmd for _, _, r in log]
    dt = 0.05
    for a, b in zip(cmds[:-1], cmds[1:]):
        assert b.v - a.v <= cfg.max_linear_accel * dt + 1e-9
        assert a.v - b.v <= cfg.max_linear_decel * dt + 1e-9 or b == (0.0, 0.0)
        assert abs(b.omega) <= cfg.max_angular_vel + 1e-9
        assert b.v <= cfg.desired_linear_vel + 1e-9


def test_curvature_and_proximity_regulation(table_costmap):
    ctl = RegulatedPurePursuit(table_costmap)
    # a tight arc of radius 0.25 m (below regulated_linear_scaling_min_radius): slower than cruise
    th = np.linspace(0, math.pi, 60)
    arc = np.column_stack((1.5 + 0.25 * np.sin(th), 0.8 + 0.25 * (1 - np.cos(th))))
    ctl.set_plan(Path.from_xy(arc))
    r = ctl.compute(Pose2D(1.5, 0.8, 0.0), Twist2D(0.5, 0.0))
    assert r.status is ControlStatus.TRACKING and r.cmd.v < 0.5
    # along the front border at 0.18 m clearance: slower than in the open
    ctl.set_plan(Path.from_xy(np.array([[0.5, 0.19], [2.0, 0.19]])))
    near = ctl.compute(Pose2D(0.6, 0.19, 0.0), Twist2D(0.5, 0.0))
    ctl.set_plan(Path.from_xy(np.array([[0.5, 1.0], [2.0, 1.0]])))
    far = ctl.compute(Pose2D(0.6, 1.0, 0.0), Twist2D(0.5, 0.0))
    assert near.cmd.v < far.cmd.v == pytest.approx(0.5)


def test_velocity_scaled_lookahead_is_clamped():
    cfg = ControllerConfig(use_velocity_scaled_lookahead_dist=True, min_lookahead_dist=0.2, max_lookahead_dist=0.4)
    ctl = RegulatedPurePursuit(None, cfg)
    ctl.set_plan(Path.from_xy(np.array([[0.0, 0.0], [3.0, 0.0]])))
    slow = ctl.compute(Pose2D(0.0, 0.0, 0.0), Twist2D(0.0, 0.0))
    fast = ctl.compute(Pose2D(0.0, 0.0, 0.0), Twist2D(5.0, 0.0))
    assert slow.carrot[0] == pytest.approx(0.2) and fast.carrot[0] == pytest.approx(0.4)


def test_no_plan_gives_zero_command():
    r = RegulatedPurePursuit(None).compute(Pose2D(), Twist2D(0.3, 0.1))
    assert r.status is ControlStatus.NO_PLAN and r.cmd == (0.0, 0.0)
