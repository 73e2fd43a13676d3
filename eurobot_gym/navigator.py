"""The robot's navigator: costmap with LiDAR obstacles, A*, regulated pure pursuit, recovery.

The seed's Nav2 stack behind ``send_goal``: :meth:`Navigator.start` takes a
PoseStamped-shaped goal and :meth:`Navigator.tick` returns the velocity
command for one control period, replanning on a period and when the path
is blocked, and recovering from a blocked path by backing up, turning and
replanning, a bounded number of times.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Collection
from dataclasses import dataclass, replace

import numpy as np

from nav_core.control import ControlStatus, RegulatedPurePursuit
from nav_core.costmap import INSCRIBED_INFLATED_OBSTACLE, Costmap
from nav_core.geometry import Pose2D, Twist2D, wrap_angle
from nav_core.laser import LaserScan
from nav_core.obstacle_layer import ObstacleLayer
from nav_core.params import NavConfig
from nav_core.planning import GridPlanner, Path, PlanFailure, PlannerConfig

from .config import ExecutorConfig
from .messages import PoseStamped
from .table_map import table_occupancy_grid

__all__ = ["NavStatus", "NavGoal", "Navigator", "approach_direction", "approach_pose"]


class NavStatus(enum.Enum):
    """Where the navigation to the current goal stands."""

    IDLE = "idle"
    DRIVING = "driving"
    RECOVERING = "recovering"
    ARRIVED = "arrived"
    FAILED = "failed"


@dataclass(frozen=True)
class NavGoal:
    """A goal: the PoseStamped, the arrival distance [m], and whether the goal's yaw matters."""

    target: PoseStamped
    tolerance: float
    face: bool = False
    yaw_tolerance: float = 0.15


class Navigator:
    """Costmap (static table + obstacle layer), global planner, controller and recovery."""

    def __init__(self, nav: NavConfig, executor: ExecutorConfig, lidar_obstacles: bool) -> None:
        self.nav = nav
        self.cfg = executor
        self.costmap = Costmap(table_occupancy_grid(0.02), nav.costmap)
        self.obstacle_layer = ObstacleLayer(self.costmap, nav.obstacle_layer) if lidar_obstacles else None
        self.planner = GridPlanner(self.costmap, nav.planner)
        ctl = nav.controller
        # the controller drives to the path's end; arrival is judged here, on the goal's tolerance
        self.controller = RegulatedPurePursuit(
            self.costmap, replace(ctl, goal_checker=replace(ctl.goal_checker, xy_goal_tolerance=0.02))
        )
        self.goal: NavGoal | None = None
        self.status = NavStatus.IDLE
        self.failure = ""
        self.path: Path | None = None
        self._last_plan = -math.inf
        self._blocked_since: float | None = None
        self._recoveries = 0
        self._recovery: list[tuple[float, Twist2D]] = []  # (end time, command) segments
        self._progress_ref: tuple[Pose2D, float] | None = None
        self.replans = 0
        self._planner_configs: dict[float, PlannerConfig] = {}  # by goal tolerance, for _planner_base
        self._planner_base = nav.planner

    @property
    def last_plan_time(self) -> float:
        """When the current path was planned [s of match time]."""
        return self._last_plan

    # --- obstacles ---
    def update_obstacles(self, pose_estimate: Pose2D, scan: LaserScan) -> None:
        """Mark and clear the obstacle layer from a scan taken at the estimated pose."""
        if self.obstacle_layer is not None:
            self.obstacle_layer.update(pose_estimate, scan)

    def set_known_obstacle(self, footprint: np.ndarray) -> None:
        """Replace the obstacle layer with one known footprint (map frame polygon [m])."""
        self.costmap.set_obstacle_polygon(footprint)

    # --- goals ---
    def start(self, goal: NavGoal, pose: Pose2D, now: float) -> None:
        """Navigate to ``goal`` from ``pose`` (the seed's send_goal)."""
        self.goal = goal
        self.status = NavStatus.DRIVING
        self.failure = ""
        self._recoveries = 0
        self._recovery = []
        self._blocked_since = None
        self._progress_ref = (pose, now)
        if not self._plan(pose, now):
            self.status = NavStatus.FAILED

    def cancel(self) -> None:
        """Drop the goal."""
        self.goal = None
        self.status = NavStatus.IDLE
        self.controller.reset()

    def _plan(self, pose: Pose2D, now: float) -> bool:
        g = self.goal.target.pose
        tolerance = max(self.nav.planner.goal_tolerance, self.goal.tolerance)
        if self._planner_base is not self.nav.planner:
            self._planner_configs, self._planner_base = {}, self.nav.planner
        config = self._planner_configs.get(tolerance)
        if config is None:  # one per goal tolerance (a few), not a new one per plan
            config = self._planner_configs[tolerance] = replace(self.nav.planner, goal_tolerance=tolerance)
        self.planner.config = config
        path = self.planner.plan(pose, g)
        self._last_plan = now
        self.replans += 1
        if isinstance(path, PlanFailure):
            self.failure = str(path)
            self.path = None
            return False
        self.path = path
        self.controller.set_plan(path)
        return True

    def arrived(self, pose: Pose2D) -> bool:
        """The seed's check_goal_reached: within the goal's tolerance (and facing it if asked)."""
        g = self.goal
        p = g.target.pose
        if math.hypot(pose.x - p.x, pose.y - p.y) > g.tolerance:
            return False
        return not g.face or abs(wrap_angle(p.theta - pose.theta)) <= g.yaw_tolerance

    def tick(self, pose: Pose2D, velocity: Twist2D, now: float) -> Twist2D:
        """The command for the next control period, from the estimated pose and odometry twist."""
        if self.goal is None or self.status in (NavStatus.ARRIVED, NavStatus.FAILED, NavStatus.IDLE):
            return Twist2D(0.0, 0.0)
        if self.arrived(pose):
            self.status = NavStatus.ARRIVED
            return Twist2D(0.0, 0.0)
        dt = self.cfg.control_period
        if self.status is NavStatus.DRIVING and self._stuck(pose, now):
            return self._start_recovery(pose, now)
        if self.status is NavStatus.RECOVERING:
            while self._recovery and now >= self._recovery[0][0]:
                self._recovery.pop(0)
            if self._recovery:
                return self._recovery[0][1]
            self.status = NavStatus.DRIVING
            self._progress_ref = (pose, now)
            if not self._plan(pose, now):
                return self._fail()
        if now - self._last_plan >= self.cfg.replan_period and not self._plan(pose, now):
            return self._fail()
        result = self.controller.compute(pose, velocity, dt)
        if result.status is ControlStatus.GOAL_REACHED:
            g = self.goal.target.pose
            if self.goal.face and math.hypot(pose.x - g.x, pose.y - g.y) <= self.goal.tolerance:
                return self._turn_to(pose, g.theta)
            # at the path's end but not within tolerance (a substitute goal): as close as it gets
            self.status = NavStatus.FAILED
            self.failure = "goal not reachable within tolerance"
            return Twist2D(0.0, 0.0)
        if result.status is ControlStatus.BLOCKED:
            if self._blocked_since is None:
                self._blocked_since = now
            if now - self._blocked_since >= self.cfg.blocked_patience:
                return self._start_recovery(pose, now)
            return Twist2D(0.0, 0.0)
        self._blocked_since = None
        return result.cmd

    def _stuck(self, pose: Pose2D, now: float) -> bool:
        """Nav2's progress checker: no 3 cm or 0.15 rad of progress in ``progress_timeout``."""
        ref = self._progress_ref
        if ref is None or math.hypot(pose.x - ref[0].x, pose.y - ref[0].y) > 0.03 or \
                abs(wrap_angle(pose.theta - ref[0].theta)) > 0.15:
            self._progress_ref = (pose, now)
            return False
        if now - ref[1] >= self.cfg.progress_timeout:
            self._progress_ref = (pose, now)
            return True
        return False

    def _turn_to(self, pose: Pose2D, yaw: float) -> Twist2D:
        err = wrap_angle(yaw - pose.theta)
        rate = self.nav.controller.rotate_to_heading_angular_vel
        return Twist2D(0.0, max(-rate, min(rate, 3.0 * err)))

    def _start_recovery(self, pose: Pose2D, now: float) -> Twist2D:
        self._blocked_since = None
        if self._recoveries >= self.cfg.max_recoveries:
            self.failure = f"blocked or stuck after {self._recoveries} recoveries"
            return self._fail()
        self._recoveries += 1
        cfg = self.cfg
        segments: list[tuple[float, Twist2D]] = []
        t = now
        back = pose.compose(Pose2D(-cfg.recovery_backup_speed * cfg.recovery_backup_time, 0.0, 0.0))
        if self.costmap.cost_at(back.x, back.y) < INSCRIBED_INFLATED_OBSTACLE:
            t += cfg.recovery_backup_time
            segments.append((t, Twist2D(-cfg.recovery_backup_speed, 0.0)))
        if cfg.recovery_rotate_angle > 0:
            sign = 1.0 if self._recoveries % 2 else -1.0
            rate = self.nav.controller.rotate_to_heading_angular_vel
            t += cfg.recovery_rotate_angle / rate
            segments.append((t, Twist2D(0.0, sign * rate)))
        self._recovery = segments
        self.status = NavStatus.RECOVERING
        return segments[0][1] if segments else Twist2D(0.0, 0.0)

    def _fail(self) -> Twist2D:
        self.status = NavStatus.FAILED
        return Twist2D(0.0, 0.0)


def approach_pose(costmap: Costmap, target: tuple[float, float], distance: float, here: Pose2D,
                  directions: int = 16, cost_at: Callable[[float, float], int] | None = None,
                  skip: Collection[int] = ()) -> Pose2D | None:
    """A pose ``distance`` [m] from ``target`` facing it, collision-free for the footprint in any
    heading, the nearest such to ``here``; None when every direction is blocked.

    The candidates lie in ``directions`` directions around the target, the
    k-th at angle ``2 pi k / directions`` (see :func:`approach_direction`);
    those in ``skip`` are left out. cost_at: the cost of a map point
    (default: the costmap's :meth:`~Costmap.cost_at`).
    """
    cost_at = costmap.cost_at if cost_at is None else cost_at
    best, best_d = None, math.inf
    for k in range(directions):
        if k in skip:
            continue
        a = 2 * math.pi * k / directions
        x, y = target[0] - distance * math.cos(a), target[1] - distance * math.sin(a)
        if cost_at(x, y) >= costmap.circumscribed_cost:
            continue
        d = math.hypot(x - here.x, y - here.y)
        if d < best_d:
            best, best_d = Pose2D(x, y, wrap_angle(a)), d
    return best


def approach_direction(pose: Pose2D, directions: int = 16) -> int:
    """The index k of the direction an :func:`approach_pose` result was taken from (its heading)."""
    return int(round(pose.theta * directions / (2 * math.pi))) % directions
