import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nav_core.config import ConfigError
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


def test_approach_brakes_at_approach_decel_instead_of_the_linear_slow_down():
    """With approach_decel, the speed on approach is sqrt(2 a r) (r: path left), not below the
    least approach speed; without it, Nav2's linear scaling over approach_velocity_scaling_dist."""
    path = Path.from_xy(np.column_stack((np.linspace(0.5, 1.5, 101), np.full(101, 1.0))), goal_yaw=0.0)
    braking = ControllerConfig(approach_decel=1.0, max_linear_accel=100.0, max_linear_decel=100.0,
                               use_cost_regulated_linear_velocity_scaling=False)
    linear = ControllerConfig(max_linear_accel=100.0, max_linear_decel=100.0,
                              use_cost_regulated_linear_velocity_scaling=False)
    for remaining in (0.6, 0.125, 0.08, 0.02, 0.0005):
        pose = Pose2D(1.5 - remaining, 1.0, 0.0)
        for cfg in (braking, linear):
            ctl = RegulatedPurePursuit(None, replace(cfg, goal_checker=GoalCheckerConfig(xy_goal_tolerance=1e-4)))
            ctl.set_plan(path)
            v = ctl.compute(pose, Twist2D(0.5, 0.0), 0.05).cmd.v
            if cfg is braking:
                want = min(0.5, max(math.sqrt(2.0 * remaining), 0.05))
            else:
                want = 0.5 if remaining >= 0.4 else max(0.5 * remaining / 0.4, 0.05)
            assert v == pytest.approx(want, abs=1e-9), (remaining, cfg is braking)
    with pytest.raises(ConfigError, match="approach_decel"):
        ControllerConfig(approach_decel=3.0)  # beyond max_linear_decel 2.5
    with pytest.raises(ConfigError, match="approach_decel"):
        ControllerConfig(approach_decel=-1.0)


def test_no_plan_gives_zero_command():
    r = RegulatedPurePursuit(None).compute(Pose2D(), Twist2D(0.3, 0.1))
    assert r.status is ControlStatus.NO_PLAN and r.cmd == (0.0, 0.0)


class _Reference(RegulatedPurePursuit):
    """The controller's step in plain Python (as it was before the numba kernel): the oracle."""

    def compute(self, pose, velocity=Twist2D(0.0, 0.0), dt=None):
        from nav_core.control import ControlResult
        from nav_core.geometry import wrap_angle

        cfg = self.config
        if self._path is None:
            return ControlResult(Twist2D(0.0, 0.0), ControlStatus.NO_PLAN)
        dt = cfg.control_period if dt is None else dt
        goal = self._path.goal
        dist_goal = math.hypot(goal.x - pose.x, goal.y - pose.y)
        s_proj, cross = self._project(pose)
        remaining = max(0.0, self._s[-1] - s_proj)
        if self.goal_checker.xy_reached(pose, goal):
            if self.goal_checker.is_reached(pose, goal):
                return ControlResult(Twist2D(0.0, 0.0), ControlStatus.GOAL_REACHED, (goal.x, goal.y), dist_goal, cross)
            angle = wrap_angle(goal.theta - pose.theta)
            omega = self._rotate_towards(angle, velocity.omega, dt)
            # the turn onto the goal's heading is checked too, no farther than that heading
            if self.costmap is not None and omega != 0.0 and angle != 0.0 and self._collides(
                    pose, 0.0, omega, 0.0, min(cfg.max_allowed_time_to_collision_up_to_carrot, abs(angle) / abs(omega))):
                return ControlResult(Twist2D(0.0, 0.0), ControlStatus.BLOCKED, (goal.x, goal.y), dist_goal, cross)
            return ControlResult(Twist2D(0.0, omega), ControlStatus.ROTATING, (goal.x, goal.y), dist_goal, cross)
        lookahead = cfg.lookahead_dist
        if cfg.use_velocity_scaled_lookahead_dist:
            lookahead = min(max(abs(velocity.v) * cfg.lookahead_time, cfg.min_lookahead_dist), cfg.max_lookahead_dist)
        carrot = (goal.x, goal.y) if remaining <= 1e-6 else self._point_at(s_proj + lookahead)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        dx, dy = carrot[0] - pose.x, carrot[1] - pose.y
        cx, cy = c * dx + s * dy, -s * dx + c * dy
        l2 = cx * cx + cy * cy
        angle_to_carrot = math.atan2(cy, cx)
        if cfg.use_rotate_to_heading and abs(angle_to_carrot) > cfg.rotate_to_heading_min_angle:
            omega = self._rotate_towards(angle_to_carrot, velocity.omega, dt)
            v = self._limit_v(0.0, velocity.v, dt)
            return self._checked(pose, v, omega, carrot, dist_goal, cross, ControlStatus.ROTATING, l2, remaining)
        curvature = 2.0 * cy / l2 if l2 > 1e-12 else 0.0
        v = cfg.desired_linear_vel
        v_curve = v
        if cfg.use_regulated_linear_velocity_scaling and abs(curvature) > 1e-9:
            radius = 1.0 / abs(curvature)
            if radius < cfg.regulated_linear_scaling_min_radius:
                v_curve = v * radius / cfg.regulated_linear_scaling_min_radius
        v_cost = v
        if cfg.use_cost_regulated_linear_velocity_scaling and self.costmap is not None:
            clearance = self.costmap.clearance_at(pose.x, pose.y)
            if clearance < cfg.cost_scaling_dist:
                v_cost = v * cfg.cost_scaling_gain * clearance / cfg.cost_scaling_dist
        regulated = min(v_curve, v_cost)
        if regulated < v:
            v = max(regulated, min(cfg.regulated_linear_scaling_min_speed, v))
        if cfg.approach_decel > 0.0:
            v_stop = math.sqrt(2.0 * cfg.approach_decel * remaining)
            if v_stop < v:
                v = max(v_stop, min(cfg.min_approach_linear_velocity, v))
        elif remaining < cfg.approach_velocity_scaling_dist:
            v = max(v * remaining / cfg.approach_velocity_scaling_dist, min(cfg.min_approach_linear_velocity, v))
        v = self._limit_v(v, velocity.v, dt)
        omega = v * curvature
        if abs(omega) > cfg.max_angular_vel:
            omega = math.copysign(cfg.max_angular_vel, omega)
            v = abs(omega / curvature)
        return self._checked(pose, v, omega, carrot, dist_goal, cross, ControlStatus.TRACKING, l2, remaining)

    def _limit_v(self, v, v_now, dt):
        cfg = self.config
        return min(max(v, v_now - cfg.max_linear_decel * dt), v_now + cfg.max_linear_accel * dt)

    def _checked(self, pose, v, omega, carrot, dist_goal, cross, status, l2, remaining):
        from nav_core.control import ControlResult

        reach = min(math.sqrt(l2), max(remaining, self.costmap.resolution if self.costmap else 0.0))
        if self.costmap is not None and self._collides(pose, v, omega, reach):
            return ControlResult(Twist2D(0.0, 0.0), ControlStatus.BLOCKED, carrot, dist_goal, cross)
        return ControlResult(Twist2D(v, omega), status, carrot, dist_goal, cross)

    def _collides(self, pose, v, omega, reach, horizon=None):
        from nav_core.control import _first_costly_sample

        costmap = self.costmap
        res = costmap.resolution
        horizon = self.config.max_allowed_time_to_collision_up_to_carrot if horizon is None else horizon
        if abs(v) > 1e-6:
            horizon = min(horizon, reach / abs(v))
            step = res / abs(v)
        elif abs(omega) > 1e-6:
            step = min(res / (costmap.circumscribed_radius * abs(omega)), horizon)
        else:
            return False
        n = int(horizon / step)
        if n < 1:
            n, step = 1, horizon
        info = costmap.info
        k = 0
        while True:
            k, x, y, th, cost = _first_costly_sample(costmap.costs, info.origin.x, info.origin.y, res, pose.x, pose.y,
                                                     pose.theta, v, omega, step, k, n, costmap.circumscribed_cost)
            if k < 0:
                return False
            if cost >= 253:
                return True
            if costmap.footprint_cost(Pose2D(x, y, th)) >= 254:
                return True
            k += 1

    def _point_at(self, arc):
        xy, s = self._xy, self._s
        if len(xy) == 1:
            return float(xy[0, 0]), float(xy[0, 1])
        if arc >= s[-1]:
            d = xy[-1] - xy[-2]
            n = math.hypot(d[0], d[1])
            extra = arc - s[-1]
            if n < 1e-12:
                return float(xy[-1, 0]), float(xy[-1, 1])
            return float(xy[-1, 0] + d[0] / n * extra), float(xy[-1, 1] + d[1] / n * extra)
        j = int(np.searchsorted(s, arc, side="right")) - 1
        j = min(max(j, 0), len(xy) - 2)
        seg = s[j + 1] - s[j]
        u = (arc - s[j]) / seg if seg > 0 else 0.0
        return float(xy[j, 0] + u * (xy[j + 1, 0] - xy[j, 0])), float(xy[j, 1] + u * (xy[j + 1, 1] - xy[j, 1]))


@pytest.mark.parametrize("seed", range(4))
def test_kernel_step_is_bit_identical_to_the_python_step(table_grid, seed):
    """The numba step gives exactly the Python step's commands, statuses and carrots, on random
    paths, poses and velocities near obstacles (with and without a costmap, scaled lookahead)."""
    rng = np.random.default_rng(seed)
    cm = Costmap(table_grid)
    cm.mark_polygon(np.array([[1.3, 0.8], [1.6, 0.8], [1.6, 1.1], [1.3, 1.1]]))
    cfg = ControllerConfig(use_velocity_scaled_lookahead_dist=bool(seed % 2), approach_decel=1.0 * (seed >= 2),
                           goal_checker=GoalCheckerConfig(xy_goal_tolerance=0.05))
    for costmap in (cm, None):
        fast, slow = RegulatedPurePursuit(costmap, cfg), _Reference(costmap, cfg)
        for _ in range(60):
            pts = rng.uniform((0.2, 0.2), (2.8, 1.4), (int(rng.integers(1, 6)), 2))
            path = Path.from_xy(pts, goal_yaw=float(rng.uniform(-3, 3)))
            for k in range(25):
                if k % 5 == 0:  # a fresh plan forgets a reached goal; in between, the projection runs on
                    fast.set_plan(path)
                    slow.set_plan(path)
                base = pts[int(rng.integers(len(pts)))]
                pose = Pose2D(*(base + rng.normal(0, 0.15, 2)), float(rng.uniform(-math.pi, math.pi)))
                vel = Twist2D(float(rng.uniform(-0.2, 0.6)), float(rng.uniform(-2, 2)))
                a, b = fast.compute(pose, vel, 0.05), slow.compute(pose, vel, 0.05)
                assert a.status is b.status and a.cmd == b.cmd
                assert a.carrot == b.carrot and a.cross_track_error == b.cross_track_error
                assert a.distance_to_goal == b.distance_to_goal and fast._index == slow._index


@pytest.mark.parametrize("seed", range(3))
def test_commands_do_not_depend_on_far_obstacle_updates(table_grid, seed):
    """The controller reads its costmap only around the robot (layers_near): a tracked obstacle
    re-marked at every step gives the same commands whether or not its far moves are re-inflated."""
    rng = np.random.default_rng(seed)
    lazy_map, eager_map = Costmap(table_grid), Costmap(table_grid)
    planner = GridPlanner(eager_map)
    path = planner.plan(Pose2D(0.4, 0.4), Pose2D(2.6, 1.6))
    lazy, eager = RegulatedPurePursuit(lazy_map), RegulatedPurePursuit(eager_map)
    lazy.set_plan(path)
    eager.set_plan(path)
    pose, vel = Pose2D(0.4, 0.4, 0.0), Twist2D(0.0, 0.0)
    ox, oy = rng.uniform(2.0, 2.6), rng.uniform(0.3, 1.7)
    blocked = False
    for _ in range(400):
        # far at first, then walking towards the robot until it blocks it
        to_robot = np.array([pose.x - ox, pose.y - oy])
        ox, oy = np.clip((ox, oy) + 0.012 * to_robot / np.linalg.norm(to_robot) + rng.normal(0, 0.01, 2), 0.2, 2.8)
        box = np.array([[ox - 0.15, oy - 0.15], [ox + 0.15, oy - 0.15], [ox + 0.15, oy + 0.15], [ox - 0.15, oy + 0.15]])
        lazy_map.set_obstacle_polygon(box)
        eager_map.set_obstacle_polygon(box)
        eager_map.update()
        a, b = lazy.compute(pose, vel, 0.05), eager.compute(pose, vel, 0.05)
        assert a == b
        if a.status in (ControlStatus.GOAL_REACHED, ControlStatus.BLOCKED):
            blocked = a.status is ControlStatus.BLOCKED
            break
        vel = a.cmd
        pose = integrate_unicycle(pose, vel.v, vel.omega, 0.05)
    assert blocked and lazy_map.window_updates < eager_map.window_updates


def test_an_obstacle_appearing_just_within_the_forward_check_is_seen(table_grid):
    """An obstacle dropped ahead at the edge of the forward collision check: the lazy costmap
    re-inflates it for the controller exactly when the check could reach it."""
    path = Path.from_xy(np.array([[0.3, 1.0], [2.7, 1.0]]))
    pose, vel = Pose2D(0.8, 1.0, 0.0), Twist2D(0.5, 0.0)
    statuses = set()
    for ahead in np.arange(0.30, 1.2, 0.01):
        results = []
        for lazy in (True, False):
            cm = Costmap(table_grid)
            ctl = RegulatedPurePursuit(cm, ControllerConfig(lookahead_dist=0.6))  # the check then spans 0.5 m
            ctl.set_plan(path)
            ctl.compute(pose, vel, 0.05)  # the costmap is up to date, then the obstacle appears
            x = pose.x + ahead
            cm.set_obstacle_polygon(np.array([[x, 0.9], [x + 0.2, 0.9], [x + 0.2, 1.1], [x, 1.1]]))
            if not lazy:
                cm.update()
            results.append(ctl.compute(pose, vel, 0.05))
        assert results[0] == results[1], ahead
        statuses.add(results[0].status)
    assert statuses == {ControlStatus.BLOCKED, ControlStatus.TRACKING}


def test_the_turn_onto_the_goals_heading_is_checked(table_costmap):
    """At the goal's position but not its heading, the controller turns in place (rotate to goal
    heading) only where the footprint's corners stay off lethal cells over the turn it has left:
    another robot's footprint 0.33 m to the side blocks the turn; 0.45 m away, or with the
    heading nearly reached, it does not."""
    goal = Pose2D(1.5, 1.0, math.pi / 2)
    cfg = ControllerConfig(goal_checker=GoalCheckerConfig(xy_goal_tolerance=0.05, check_yaw=True,
                                                          yaw_goal_tolerance=0.05))
    here = Pose2D(1.5, 1.0, 0.0)
    for offset, blocked in ((0.33, True), (0.45, False)):
        cm = table_costmap
        cm.clear_obstacles()
        cx = 1.5 + offset
        cm.mark_polygon(np.array([[cx - 0.15, 0.85], [cx + 0.15, 0.85], [cx + 0.15, 1.15], [cx - 0.15, 1.15]]))
        ctl = RegulatedPurePursuit(cm, cfg)
        ctl.set_plan(Path.from_xy(np.array([[1.45, 1.0], [1.5, 1.0]]), goal_yaw=goal.theta))
        r = ctl.compute(here, Twist2D(0.0, 1.0), 0.05)
        assert r.status is (ControlStatus.BLOCKED if blocked else ControlStatus.ROTATING), offset
        assert (r.cmd == (0.0, 0.0)) is blocked
        assert ctl.turn_collides(here, 1.0, math.pi / 2) is blocked
        # a turn of a few degrees left: the corners move a centimetre, nowhere near it
        assert not ctl.turn_collides(Pose2D(1.5, 1.0, math.pi / 2 - 0.03), 1.0, 0.03)
    assert not RegulatedPurePursuit(None, cfg).turn_collides(here, 1.0, 1.0)  # no costmap: nothing to check
