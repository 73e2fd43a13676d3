"""Path following for a differential-drive robot: regulated pure pursuit and a goal checker.

The seed's nav2_local_planner role. :class:`RegulatedPurePursuit` follows a
:class:`~nav_core.planning.Path` and returns a velocity command (v, omega)
with a :class:`ControlStatus` each control period:

1. project the robot onto the path (searching forward from the last
   projection, within ``max_robot_pose_search_dist``), so the path is pruned
   as it is driven;
2. check the goal (xy tolerance = the seed's goal_threshold, optional yaw);
3. pick the carrot at the lookahead distance along the path (fixed, or
   velocity-scaled and clamped), interpolated between poses and extended
   past the path's end so it never collapses onto the robot;
4. rotate in place towards the carrot when it is more than
   ``rotate_to_heading_min_angle`` off the heading, otherwise drive on the
   arc through the carrot (curvature 2 y / L^2);
5. regulate the speed: down on tight curves (radius below
   ``regulated_linear_scaling_min_radius``), near obstacles (clearance from
   the costmap below ``cost_scaling_dist``) and on approach to the goal;
6. apply speed and acceleration limits;
7. forward-simulate the command over ``max_allowed_time_to_collision_up_to_carrot``
   (at most up to the carrot) on the costmap and refuse to drive into a
   collision (status BLOCKED, zero command).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from .config import ConfigError, require_non_negative, require_positive, require_range
from .costmap import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, Costmap, max_cost_under
from .geometry import Pose2D, Twist2D, wrap_angle
from .kernels import py_hypot
from .planning import Path

__all__ = [
    "ControlStatus",
    "ControlResult",
    "ControllerConfig",
    "GoalCheckerConfig",
    "GoalChecker",
    "RegulatedPurePursuit",
]


class ControlStatus(enum.Enum):
    """What the controller is doing with the command it returns."""

    TRACKING = "tracking"  # driving along the path
    ROTATING = "rotating"  # turning in place towards the carrot or the goal yaw
    GOAL_REACHED = "goal_reached"  # within tolerance: command is zero
    BLOCKED = "blocked"  # the command would collide: command is zero
    NO_PLAN = "no_plan"  # no path set: command is zero


class ControlResult(NamedTuple):
    """One control step's output (a named tuple: two controllers make one every control period).

    cmd: the velocity command [m/s, rad/s]; status: see ControlStatus;
    carrot: map-frame lookahead point [m]; distance_to_goal: Euclidean [m];
    cross_track_error: distance from the robot to the path [m].
    """

    cmd: Twist2D
    status: ControlStatus
    carrot: tuple[float, float] = (math.nan, math.nan)
    distance_to_goal: float = math.nan
    cross_track_error: float = math.nan


@dataclass(frozen=True)
class GoalCheckerConfig:
    """When a goal counts as reached (Nav2's SimpleGoalChecker).

    xy_goal_tolerance: distance to the goal that counts as arrived [m] (the
        seed's goal_threshold, 0.25 m).
    check_yaw: also require the goal's heading.
    yaw_goal_tolerance: heading tolerance when check_yaw is set [rad].
    """

    xy_goal_tolerance: float = 0.25
    check_yaw: bool = False
    yaw_goal_tolerance: float = 0.15

    def __post_init__(self) -> None:
        require_positive("xy_goal_tolerance", self.xy_goal_tolerance)
        require_range("yaw_goal_tolerance", self.yaw_goal_tolerance, 0.0, math.pi)


class GoalChecker:
    """Stateful goal check: once the position is within tolerance it stays reached
    until :meth:`reset`, so a robot rotating to the goal yaw, or drifting a
    millimetre back over the threshold, does not restart its approach."""

    def __init__(self, config: GoalCheckerConfig | None = None) -> None:
        self.config = config or GoalCheckerConfig()
        self._xy_reached = False

    def reset(self) -> None:
        """Forget a reached position (call on a new goal)."""
        self._xy_reached = False

    def xy_reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        """Whether the position is (or was, since the last reset) within tolerance."""
        if not self._xy_reached:
            self._xy_reached = pose.distance_to(goal) <= self.config.xy_goal_tolerance
        return self._xy_reached

    def is_reached(self, pose: Pose2D, goal: Pose2D) -> bool:
        """Whether the goal is reached: position, and heading if check_yaw."""
        if not self.xy_reached(pose, goal):
            return False
        if not self.config.check_yaw:
            return True
        return abs(wrap_angle(goal.theta - pose.theta)) <= self.config.yaw_goal_tolerance


@dataclass(frozen=True)
class ControllerConfig:
    """Regulated pure pursuit parameters (Nav2 names; defaults sized for a 3 x 2 m table).

    control_frequency: rate of compute() calls [Hz] (the seed's ~20 Hz);
        sets the acceleration-limit step when no dt is given.
    desired_linear_vel: cruise speed [m/s].
    max_linear_accel, max_linear_decel: limits on |dv/dt| [m/s^2].
    max_angular_vel [rad/s], max_angular_accel [rad/s^2]: yaw rate limits.
    lookahead_dist: fixed lookahead [m]; with use_velocity_scaled_lookahead_dist
        the lookahead is |v| * lookahead_time [s] clamped to
        [min_lookahead_dist, max_lookahead_dist] [m].
    use_rotate_to_heading: turn in place when the carrot is more than
        rotate_to_heading_min_angle [rad] off the heading, at
        rotate_to_heading_angular_vel [rad/s].
    use_regulated_linear_velocity_scaling: slow down on arcs tighter than
        regulated_linear_scaling_min_radius [m], not below
        regulated_linear_scaling_min_speed [m/s].
    use_cost_regulated_linear_velocity_scaling: scale speed by
        cost_scaling_gain * clearance / cost_scaling_dist when the robot
        centre's clearance to the nearest obstacle is below cost_scaling_dist [m].
    approach_velocity_scaling_dist: remaining path length below which speed
        is scaled down linearly [m], not below min_approach_linear_velocity [m/s].
    approach_decel: when positive, the approach slows as a robot braking at
        this rate [m/s^2] would, speed sqrt(2 approach_decel remaining) (not
        below min_approach_linear_velocity), in place of the linear scaling;
        0 (the default) keeps Nav2's linear scaling.
    max_allowed_time_to_collision_up_to_carrot: horizon of the forward
        collision check [s] (never beyond the carrot).
    max_robot_pose_search_dist: how far along the path the projection of the
        robot is searched from the last one [m].
    """

    control_frequency: float = 20.0
    desired_linear_vel: float = 0.5
    max_linear_accel: float = 1.5
    max_linear_decel: float = 2.5
    max_angular_vel: float = 3.0
    max_angular_accel: float = 8.0
    lookahead_dist: float = 0.25
    min_lookahead_dist: float = 0.15
    max_lookahead_dist: float = 0.45
    lookahead_time: float = 0.6
    use_velocity_scaled_lookahead_dist: bool = False
    use_rotate_to_heading: bool = True
    rotate_to_heading_min_angle: float = 0.785
    rotate_to_heading_angular_vel: float = 2.0
    use_regulated_linear_velocity_scaling: bool = True
    regulated_linear_scaling_min_radius: float = 0.35
    regulated_linear_scaling_min_speed: float = 0.15
    use_cost_regulated_linear_velocity_scaling: bool = True
    cost_scaling_dist: float = 0.22
    cost_scaling_gain: float = 1.0
    approach_velocity_scaling_dist: float = 0.4
    min_approach_linear_velocity: float = 0.05
    approach_decel: float = 0.0
    max_allowed_time_to_collision_up_to_carrot: float = 1.0
    max_robot_pose_search_dist: float = 1.0
    goal_checker: GoalCheckerConfig = GoalCheckerConfig()

    def __post_init__(self) -> None:
        for name in (
            "control_frequency",
            "desired_linear_vel",
            "max_linear_accel",
            "max_linear_decel",
            "max_angular_vel",
            "max_angular_accel",
            "lookahead_dist",
            "min_lookahead_dist",
            "max_lookahead_dist",
            "lookahead_time",
            "rotate_to_heading_angular_vel",
            "regulated_linear_scaling_min_radius",
            "cost_scaling_dist",
            "cost_scaling_gain",
            "max_robot_pose_search_dist",
        ):
            require_positive(name, getattr(self, name))
        require_positive("control_frequency", self.control_frequency, 1000.0, "Hz")
        # the forward collision check samples a turn in place about once a cell of footprint arc
        # over its horizon: horizon x angular velocity bounds its samples per control step
        require_positive("max_allowed_time_to_collision_up_to_carrot",
                         self.max_allowed_time_to_collision_up_to_carrot, 10.0, "s")
        require_positive("max_angular_vel", self.max_angular_vel, 100.0, "rad/s")
        require_positive("rotate_to_heading_angular_vel", self.rotate_to_heading_angular_vel, 100.0, "rad/s")
        for name in (
            "regulated_linear_scaling_min_speed",
            "approach_velocity_scaling_dist",
            "min_approach_linear_velocity",
            "max_allowed_time_to_collision_up_to_carrot",
            "approach_decel",
        ):
            require_non_negative(name, getattr(self, name))
        if self.approach_decel > self.max_linear_decel:
            raise ConfigError("approach_decel", f"must not exceed max_linear_decel ({self.max_linear_decel:g} m/s^2), "
                                                f"got {self.approach_decel:g}")
        require_range("rotate_to_heading_min_angle", self.rotate_to_heading_min_angle, 0.0, math.pi)
        if self.min_lookahead_dist > self.max_lookahead_dist:
            raise ConfigError(
                "min_lookahead_dist",
                f"must not exceed max_lookahead_dist ({self.min_lookahead_dist} > {self.max_lookahead_dist})",
            )

    @property
    def control_period(self) -> float:
        """1 / control_frequency [s]."""
        return 1.0 / self.control_frequency


class RegulatedPurePursuit:
    """Regulated pure pursuit on a costmap (see the module docstring for the steps).

    Usage: ``set_plan(path)``, then each control period
    ``compute(pose, velocity)`` with the robot's map-frame pose and its
    current velocity (odometry twist); returns a :class:`ControlResult`.
    """

    def __init__(self, costmap: Costmap | None, config: ControllerConfig | None = None) -> None:
        self.costmap = costmap
        self.config = config or ControllerConfig()
        self.goal_checker = GoalChecker(self.config.goal_checker)
        self._path: Path | None = None
        self._xy = np.empty((0, 2))
        self._s = np.empty(0)
        self._index = 0
        self._goal = Pose2D()
        self._end_dir = (0.0, 0.0, 0.0)
        self._params_of: ControllerConfig | None = None
        self._grid: tuple | None = None  # the costmap's fixed arguments of _pursue, and the costmap
        self._params = np.empty(0)

    @property
    def path(self) -> Path | None:
        """The path being followed."""
        return self._path

    def set_plan(self, path: Path) -> None:
        """Follow ``path`` from now on (a replan keeps nothing of the previous one)."""
        self._path = path
        self._xy, self._s, ex, ey, en = _arc_lengths(path.xy)
        self._index = 0
        self._goal = path.goal
        if len(self._xy) > 1:  # the last segment's direction, for carrots past the end
            self._end_dir = (ex, ey, en)
        self.goal_checker.reset()

    def reset(self) -> None:
        """Drop the plan."""
        self._path = None
        self._xy = np.empty((0, 2))
        self._s = np.empty(0)
        self._index = 0
        self.goal_checker.reset()

    # --- the control step ---
    def compute(self, pose: Pose2D, velocity: Twist2D = Twist2D(0.0, 0.0), dt: float | None = None) -> ControlResult:
        """The velocity command for the robot at ``pose`` moving at ``velocity``.

        dt: time until the next call [s] for the acceleration limits
        (default: the control period).
        """
        cfg = self.config
        if self._path is None:
            return ControlResult(Twist2D(0.0, 0.0), ControlStatus.NO_PLAN)
        dt = cfg.control_period if dt is None else dt
        goal = self._goal
        dist_goal = math.hypot(goal.x - pose.x, goal.y - pose.y)

        if self.goal_checker.xy_reached(pose, goal):
            _, cross = self._project(pose)
            if self.goal_checker.is_reached(pose, goal):
                return ControlResult(Twist2D(0.0, 0.0), ControlStatus.GOAL_REACHED, (goal.x, goal.y), dist_goal, cross)
            angle = wrap_angle(goal.theta - pose.theta)
            omega = self._rotate_towards(angle, velocity.omega, dt)
            if self.turn_collides(pose, omega, angle):
                return ControlResult(Twist2D(0.0, 0.0), ControlStatus.BLOCKED, (goal.x, goal.y), dist_goal, cross)
            return ControlResult(Twist2D(0.0, omega), ControlStatus.ROTATING, (goal.x, goal.y), dist_goal, cross)

        # steps 1 and 3-7 in one kernel (numba), in plain float arithmetic
        if self._params_of is not cfg:
            self._params, self._params_of = _kernel_params(cfg), cfg
        costmap = self.costmap
        xy = self._xy
        single = len(xy) == 1
        cross0 = math.hypot(xy[0, 0] - pose.x, xy[0, 1] - pose.y) if single else 0.0
        if costmap is not None:
            # exact where this step reads: the forward check drives at most max(cruise, current) speed
            # for its horizon, and the footprint reaches the circumscribed radius around that
            radius = max(cfg.desired_linear_vel, abs(velocity.v)) * cfg.max_allowed_time_to_collision_up_to_carrot \
                + costmap.circumscribed_radius
            costs, clearance = costmap.layers_near(pose.x, pose.y, radius)
            grid = self._check_grid()
        else:
            clearance, costs, grid = _NO_CLEARANCE, _NO_COSTS, (None, _NO_SAMPLES, 0.0, 0.0, 1.0, 1.0, 0.0)
        ex, ey, en = self._end_dir
        code, v, omega, carrot_x, carrot_y, index, cross = _pursue(
            xy, self._s, self._index, single, cross0, goal.x, goal.y, ex, ey, en, pose.x, pose.y, pose.theta,
            velocity.v, velocity.omega, dt, self._params, costmap is not None, clearance, costs, *grid[1:])
        self._index = index
        if code == _BLOCKED:
            return ControlResult(Twist2D(0.0, 0.0), ControlStatus.BLOCKED, (carrot_x, carrot_y), dist_goal, cross)
        status = ControlStatus.ROTATING if code == _ROTATING else ControlStatus.TRACKING
        return ControlResult(Twist2D(v, omega), status, (carrot_x, carrot_y), dist_goal, cross)

    # --- helpers ---
    def _check_grid(self) -> tuple:
        """The costmap's fixed arguments of the collision check (cached with the costmap)."""
        costmap, grid = self.costmap, self._grid
        if grid is None or grid[0] is not costmap:
            info = costmap.info
            grid = self._grid = (costmap, costmap.footprint_samples, info.origin.x, info.origin.y,
                                 info.resolution, costmap.circumscribed_radius, float(costmap.circumscribed_cost))
        return grid

    def turn_collides(self, pose: Pose2D, omega: float, angle: float) -> bool:
        """Whether a turn in place at ``omega`` [rad/s] with ``angle`` [rad] to go sweeps the
        footprint into a lethal cell within the forward check's horizon (as Nav2's controller
        checks its rotate-to-goal-heading commands); False without a costmap or a turn."""
        costmap = self.costmap
        if costmap is None or omega == 0.0 or angle == 0.0:
            return False
        horizon = min(self.config.max_allowed_time_to_collision_up_to_carrot, abs(angle) / abs(omega))
        costs, _ = costmap.layers_near(pose.x, pose.y, costmap.circumscribed_radius + costmap.info.resolution)
        return bool(_collides_k(costs, *self._check_grid()[1:], pose.x, pose.y, pose.theta, 0.0, omega, 0.0, horizon))

    def _rotate_towards(self, angle: float, omega_now: float, dt: float) -> float:
        """Turn-in-place rate towards ``angle`` [rad], limited in speed and acceleration.

        The rate also never exceeds what stops the turn on the target:
        sqrt(2 a |angle|), so the robot does not swing past and oscillate.
        """
        cfg = self.config
        stop_rate = math.sqrt(2.0 * cfg.max_angular_accel * abs(angle))
        target = math.copysign(min(cfg.rotate_to_heading_angular_vel, stop_rate), angle)
        step = cfg.max_angular_accel * dt
        return min(max(target, omega_now - step), omega_now + step)

    def _project(self, pose: Pose2D) -> tuple[float, float]:
        """Arc length of the robot's projection on the path, and its distance to it [m]."""
        xy, s = self._xy, self._s
        if len(xy) == 1:
            return 0.0, math.hypot(xy[0, 0] - pose.x, xy[0, 1] - pose.y)
        k, arc, dist = _project_on_path(xy, s, self._index, self.config.max_robot_pose_search_dist, pose.x, pose.y)
        self._index = k
        return arc, dist


@numba.njit(cache=True)
def _first_costly_sample(costs, ox, oy, res, x0, y0, th0, v, omega, step, k0, n, threshold):
    """First of the samples k0+1..n of the arc (v, omega) from (x0, y0, th0), ``step`` [s] apart,
    whose cell costs at least ``threshold`` (or lies off the map, reported as cost 255).

    Returns (k, x, y, theta, cost), k = -1 when none does.
    """
    h, w = costs.shape
    for k in range(k0 + 1, n + 1):
        t = step * k
        th = th0 + omega * t
        if abs(omega) > 1e-9:
            x = x0 + (v / omega) * (math.sin(th) - math.sin(th0))
            y = y0 - (v / omega) * (math.cos(th) - math.cos(th0))
        else:
            x = x0 + v * t * math.cos(th0)
            y = y0 + v * t * math.sin(th0)
        ix = int(math.floor((x - ox) / res))
        iy = int(math.floor((y - oy) / res))
        if ix < 0 or iy < 0 or ix >= w or iy >= h:
            return k, x, y, th, 255
        c = costs[iy, ix]
        if c >= threshold:
            return k, x, y, th, int(c)
    return -1, 0.0, 0.0, 0.0, 0


@numba.njit(cache=True)
def _project_on_path(xy, s, i0, search_dist, px, py):
    """Closest point to (px, py) on the path segments from index i0 within ``search_dist`` of arc.

    Returns (segment index, arc length at the projection [m], distance [m]).
    """
    n = xy.shape[0]
    best_k = i0
    best_d2 = np.inf
    best_u = 0.0
    limit = s[i0] + search_dist
    k = i0
    while k < n - 1:
        ax = xy[k, 0]
        ay = xy[k, 1]
        dx = xy[k + 1, 0] - ax
        dy = xy[k + 1, 1] - ay
        len2 = dx * dx + dy * dy
        u = 0.0
        if len2 > 0.0:
            u = ((px - ax) * dx + (py - ay) * dy) / len2
            u = min(max(u, 0.0), 1.0)
        ex = px - ax - u * dx
        ey = py - ay - u * dy
        d2 = ex * ex + ey * ey
        if d2 < best_d2:
            best_d2, best_k, best_u = d2, k, u
        if s[k] > limit:
            break
        k += 1
    arc = s[best_k] + best_u * (s[best_k + 1] - s[best_k])
    return best_k, arc, math.sqrt(best_d2)


_TRACKING, _ROTATING, _BLOCKED = 0, 1, 2
_NO_CLEARANCE = np.zeros((1, 1))
_NO_COSTS = np.zeros((1, 1), dtype=np.uint8)
_NO_SAMPLES = np.zeros((0, 2))


def _kernel_params(cfg: ControllerConfig) -> np.ndarray:
    """The controller's parameters as the float64 vector :func:`_pursue` reads."""
    return np.array([
        cfg.lookahead_dist, float(cfg.use_velocity_scaled_lookahead_dist), cfg.lookahead_time,
        cfg.min_lookahead_dist, cfg.max_lookahead_dist, float(cfg.use_rotate_to_heading),
        cfg.rotate_to_heading_min_angle, cfg.rotate_to_heading_angular_vel, cfg.max_angular_accel,
        cfg.max_linear_decel, cfg.max_linear_accel, cfg.desired_linear_vel,
        float(cfg.use_regulated_linear_velocity_scaling), cfg.regulated_linear_scaling_min_radius,
        float(cfg.use_cost_regulated_linear_velocity_scaling), cfg.cost_scaling_dist, cfg.cost_scaling_gain,
        cfg.regulated_linear_scaling_min_speed, cfg.approach_velocity_scaling_dist,
        cfg.min_approach_linear_velocity, cfg.max_angular_vel, cfg.max_allowed_time_to_collision_up_to_carrot,
        cfg.max_robot_pose_search_dist, cfg.approach_decel,
    ], dtype=np.float64)


@numba.njit(cache=True)
def _arc_lengths(xy):
    """A contiguous copy of the (N, 2) path points, the arc length at each [m] (0 first: the
    running sum of np.hypot of the segments, as np.cumsum adds them), and the last segment's
    direction and length (Python's math.hypot; zeros for a single point)."""
    n = xy.shape[0]
    out = np.empty((n, 2))
    s = np.empty(n)
    for i in range(n):
        out[i, 0] = xy[i, 0]
        out[i, 1] = xy[i, 1]
        s[i] = 0.0 if i == 0 else s[i - 1] + math.hypot(xy[i, 0] - xy[i - 1, 0], xy[i, 1] - xy[i - 1, 1])
    if n < 2:
        return out, s, 0.0, 0.0, 0.0
    ex = xy[n - 1, 0] - xy[n - 2, 0]
    ey = xy[n - 1, 1] - xy[n - 2, 1]
    return out, s, ex, ey, py_hypot(ex, ey)


@numba.njit(cache=True)
def _limit_v_k(p, v, v_now, dt):
    return min(max(v, v_now - p[9] * dt), v_now + p[10] * dt)


@numba.njit(cache=True)
def _rotate_towards_k(p, angle, omega_now, dt):
    stop_rate = math.sqrt(2.0 * p[8] * abs(angle))
    target = math.copysign(min(p[7], stop_rate), angle)
    step = p[8] * dt
    return min(max(target, omega_now - step), omega_now + step)


@numba.njit(cache=True)
def _point_at_k(xy, s, arc, ex, ey, en):
    """The path point at arc length ``arc`` [m]; beyond the end, on the last segment's extension
    ((ex, ey): that segment, en: its length)."""
    n = xy.shape[0]
    if n == 1:
        return xy[0, 0], xy[0, 1]
    if arc >= s[n - 1]:
        extra = arc - s[n - 1]
        if en < 1e-12:
            return xy[n - 1, 0], xy[n - 1, 1]
        return xy[n - 1, 0] + ex / en * extra, xy[n - 1, 1] + ey / en * extra
    j = np.searchsorted(s, arc, side="right") - 1
    j = min(max(j, 0), n - 2)
    seg = s[j + 1] - s[j]
    u = (arc - s[j]) / seg if seg > 0 else 0.0
    return xy[j, 0] + u * (xy[j + 1, 0] - xy[j, 0]), xy[j, 1] + u * (xy[j + 1, 1] - xy[j, 1])


@numba.njit(cache=True)
def _collides_k(costs, samples, ox, oy, res, circ_radius, circ_cost, x0, y0, th0, v, omega, reach, horizon):
    """Forward-simulate (v, omega) from (x0, y0, th0) on the costmap up to ``horizon`` [s] or
    ``reach`` [m]: whether the footprint meets a lethal cell (samples a cell apart; the full
    footprint is checked only where the centre's cost reaches the circumscribed cost)."""
    if abs(v) > 1e-6:
        horizon = min(horizon, reach / abs(v))
        step = res / abs(v)
    elif abs(omega) > 1e-6:
        step = min(res / (circ_radius * abs(omega)), horizon)
    else:
        return False
    n = int(horizon / step)
    if n < 1:
        n, step = 1, horizon
    k = 0
    while True:
        k, x, y, th, cost = _first_costly_sample(costs, ox, oy, res, x0, y0, th0, v, omega, step, k, n, circ_cost)
        if k < 0:
            return False
        if cost >= 253:  # inscribed, lethal, unknown or off the map
            return True
        if max_cost_under(costs, samples, x, y, th, ox, oy, res) >= 254:
            return True
        k += 1


@numba.njit(cache=True)
def _pursue(xy, s, index, single, cross0, gx, gy, ex, ey, en, px, py, th, v_now, omega_now, dt, p,
            has_costmap, clearance, costs, samples, ox, oy, res, circ_radius, circ_cost):
    """RegulatedPurePursuit.compute past the goal check: project, carrot, rotate or regulate, check.

    Returns (code, v, omega, carrot x, carrot y, projection index, cross-track error); code
    _TRACKING, _ROTATING or _BLOCKED (then the command is zero).
    """
    if single:
        k, s_proj, cross = index, 0.0, cross0
    else:
        k, s_proj, cross = _project_on_path(xy, s, index, p[22], px, py)
    remaining = max(0.0, s[s.shape[0] - 1] - s_proj)
    lookahead = p[0]
    if p[1] != 0.0:
        lookahead = min(max(abs(v_now) * p[2], p[3]), p[4])
    if remaining <= 1e-6:
        carrot_x, carrot_y = gx, gy  # past the end: aim at the goal itself
    else:
        carrot_x, carrot_y = _point_at_k(xy, s, s_proj + lookahead, ex, ey, en)
    c = math.cos(th)
    sn = math.sin(th)
    dx = carrot_x - px
    dy = carrot_y - py
    cx = c * dx + sn * dy
    cy = -sn * dx + c * dy  # carrot in the robot frame
    l2 = cx * cx + cy * cy
    angle_to_carrot = math.atan2(cy, cx)
    if p[5] != 0.0 and abs(angle_to_carrot) > p[6]:
        omega = _rotate_towards_k(p, angle_to_carrot, omega_now, dt)
        v = _limit_v_k(p, 0.0, v_now, dt)
        code = _ROTATING
    else:
        curvature = 2.0 * cy / l2 if l2 > 1e-12 else 0.0
        v = p[11]
        v_curve = v
        if p[12] != 0.0 and abs(curvature) > 1e-9:
            radius = 1.0 / abs(curvature)
            if radius < p[13]:
                v_curve = v * radius / p[13]
        v_cost = v
        if p[14] != 0.0 and has_costmap:
            ix = int(math.floor((px - ox) / res))
            iy = int(math.floor((py - oy) / res))
            h, w = clearance.shape
            cl = clearance[iy, ix] if 0 <= ix < w and 0 <= iy < h else 0.0
            if cl < p[15]:
                v_cost = v * p[16] * cl / p[15]
        regulated = min(v_curve, v_cost)
        if regulated < v:
            v = max(regulated, min(p[17], v))
        if p[23] > 0.0:
            v_stop = math.sqrt(2.0 * p[23] * remaining)
            if v_stop < v:
                v = max(v_stop, min(p[19], v))
        elif remaining < p[18]:
            v = max(v * remaining / p[18], min(p[19], v))
        v = _limit_v_k(p, v, v_now, dt)
        omega = v * curvature
        if abs(omega) > p[20]:
            omega = math.copysign(p[20], omega)
            v = abs(omega / curvature)  # keep the arc: slow down rather than leave it
        code = _TRACKING
    # look no farther than the carrot, nor past the goal (the carrot may lie beyond it)
    reach = min(math.sqrt(l2), max(remaining, res if has_costmap else 0.0))
    if has_costmap and _collides_k(costs, samples, ox, oy, res, circ_radius, circ_cost, px, py, th, v, omega,
                                   reach, p[21]):
        return _BLOCKED, 0.0, 0.0, carrot_x, carrot_y, k, cross
    return code, v, omega, carrot_x, carrot_y, k, cross
