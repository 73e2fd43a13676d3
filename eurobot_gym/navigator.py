"""The robot's navigator: costmap with LiDAR obstacles, A*, regulated pure pursuit, recovery.

The seed's Nav2 stack behind ``send_goal``: :meth:`Navigator.start` takes a
PoseStamped-shaped goal and :meth:`Navigator.tick` returns the velocity
command for one control period, replanning on a period and when the path
is blocked.

When a plan fails (the first one of a goal included) or the robot is
blocked or makes no progress, a recovery runs before the goal is given up,
as Nav2's behaviour tree runs its recoveries between replans:

* :class:`RecoverySequence` (our robot): behaviours tried in turn, each
  followed by a replan, each only where it applies (:data:`RECOVERY_BEHAVIOURS`:
  ``reapproach`` when the last turn onto a faced goal does not go, ``escape``
  when pushed or pinned by the opponent or against an obstacle,
  ``clear`` the LiDAR obstacle layer around the robot, ``backup``, ``spin``
  away from the nearest obstacle, ``wait``), bounded per goal in behaviours
  run and in sim time;
* :class:`BackUpAndTurn` (the opponent's driver, and ours with
  ``executor.recovery.enabled: false``): the previous recovery, back up and
  turn when blocked, a bounded number of times; a failed plan fails at once.

Every behaviour moves the robot only by velocity commands within the
controller's limits (the physics resolves every contact), checks the
costmap before it moves (a spin with no free way turns as far as the
physics lets it, as the previous recovery did), and is bounded in time;
none draws a random number. A move ends early when it stalls. With the
sequence, the :class:`OpponentGuard` also keeps every move, and the path
following, off the opponent as the robot knows it (its tracked disc), but for
moves that leave the robot no closer to it than standing still.

Once the opponent has touched our robot (:meth:`Navigator.note_contact`, the
contact sensor), :class:`Evasion` keeps it away: whenever the opponent comes
close, the robot drives off along the straight line that leads furthest from
it and from the walls, faster than it cruises, before its option's
navigation goes on (an opponent that rams it wins every pushing contest
against a border).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Collection
from dataclasses import dataclass, replace
from typing import Protocol

import numba
import numpy as np

from nav_core.collision_monitor import CollisionMonitor
from nav_core.control import ControlStatus, RegulatedPurePursuit
from nav_core.costmap import INSCRIBED_INFLATED_OBSTACLE, LETHAL_OBSTACLE, Costmap
from nav_core.geometry import Pose2D, Twist2D, outline_points, pad_convex_polygon, wrap_angle
from nav_core.kernels import cell_values, inside_polygon_k
from nav_core.laser import LaserScan
from nav_core.obstacle_layer import ObstacleLayer
from nav_core.params import NavConfig
from nav_core.planning import GridPlanner, Path, PlanFailure, PlannerConfig

from .config import ExecutorConfig, RecoveryConfig
from .messages import PoseStamped
from .table_map import table_occupancy_grid

__all__ = [
    "NavStatus",
    "NavGoal",
    "Navigator",
    "Recovery",
    "RecoveryBehaviour",
    "RecoverySequence",
    "BackUpAndTurn",
    "RECOVERY_BEHAVIOURS",
    "RECOVERY_NAMES",
    "Escape",
    "ClearCostmapAroundRobot",
    "BackUp",
    "SpinAway",
    "Wait",
    "Evasion",
    "OpponentGuard",
    "Arc",
    "arc_poses",
    "move_poses",
    "release_arc",
    "opponent_allows",
    "clear_around",
    "straight_move_free",
    "touching",
    "turn_free",
    "approach_direction",
    "approach_pose",
]


class NavStatus(enum.Enum):
    """Where the navigation to the current goal stands."""

    IDLE = "idle"
    DRIVING = "driving"
    RECOVERING = "recovering"
    ARRIVED = "arrived"
    FAILED = "failed"


@dataclass(frozen=True)
class NavGoal:
    """A goal: the PoseStamped, the arrival distance [m], and whether the goal's yaw matters.

    stall_tolerance: a robot that makes no progress (stuck, or blocked for the
    blocked patience) within this distance of the goal [m] has arrived instead
    of recovering (a crate to pick lying against a wall, which the robot pushes
    and cannot come nearer, but which is within the gripper's reach); 0: never.
    """

    target: PoseStamped
    tolerance: float
    face: bool = False
    yaw_tolerance: float = 0.15
    stall_tolerance: float = 0.0


# --- recovery: the robot's footprint against the costmap ---

def _lethal_at(costmap: Costmap, points_map: np.ndarray) -> np.ndarray:
    """Flat indices of the lethal (or unknown) cells holding map points [m] ((N, 2)); -1 for a
    point off the grid, which counts as lethal."""
    info = costmap.info
    cells = info.world_to_grid_array(points_map)
    on = (cells[:, 0] >= 0) & (cells[:, 0] < info.width) & (cells[:, 1] >= 0) & (cells[:, 1] < info.height)
    flat = np.where(on, cells[:, 1] * info.width + cells[:, 0], -1)
    costs = costmap.costs.ravel()
    lethal = np.ones(len(flat), dtype=bool)
    lethal[on] = costs[flat[on]] >= LETHAL_OBSTACLE
    return np.unique(flat[lethal])


def _any_lethal(costmap: Costmap, pose: Pose2D, points_robot: np.ndarray) -> bool:
    """Whether a robot-frame point [m] ((N, 2)) placed at ``pose`` lies on a lethal (or unknown)
    cell or off the grid: ``len(_lethal_at(costmap, _to_map(pose, points_robot))) > 0``, compiled
    (the same arithmetic per point, stopping at the first)."""
    info = costmap.info
    return _any_lethal_k(costmap.costs, points_robot, pose.x, pose.y, math.cos(pose.theta), math.sin(pose.theta),
                         info.origin.x, info.origin.y, info.resolution, LETHAL_OBSTACLE)


@numba.njit(cache=True)
def _any_lethal_k(costs, pts, px, py, c, s, ox, oy, res, lethal):
    """:func:`_any_lethal` on the costs (H, W): each point to the map frame as :func:`_to_map` moves it,
    to its cell as ``world_to_grid_array`` (floor of the offset over the resolution)."""
    for k in range(pts.shape[0]):
        if _lethal_at_k(costs, pts[k, 0], pts[k, 1], px, py, c, s, ox, oy, res, lethal):
            return True
    return False


@numba.njit(cache=True, inline="always")
def _lethal_at_k(costs, x, y, px, py, c, s, ox, oy, res, lethal):
    """Whether the robot-frame point (x, y) [m], the robot at (px, py) heading (c, s), lies on a
    lethal (or unknown) cell of ``costs`` or off the grid: to the map frame as :func:`_to_map`
    moves it, to its cell as ``world_to_grid_array`` (floor of the offset over the resolution)."""
    h, w = costs.shape
    mx = px + c * x - s * y
    my = py + s * x + c * y
    fx = math.floor((mx - ox) / res)
    fy = math.floor((my - oy) / res)
    if not (0 <= fx < w and 0 <= fy < h):
        return True
    return costs[int(fy), int(fx)] >= lethal


def _to_map(pose: Pose2D, points_robot: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    x, y = points_robot[:, 0], points_robot[:, 1]
    return np.column_stack((pose.x + c * x - s * y, pose.y + s * x + c * y))


_EXTENTS: dict[tuple, tuple[float, float]] = {}  # _half_extent's answers, by footprint
_GROWN: dict[tuple, np.ndarray] = {}  # _grown_footprint's answers (read-only), by footprint and resolution


def _half_extent(costmap: Costmap) -> tuple[float, float]:
    """Half the footprint's length (along x) and width (along y) [m] (worked out once a footprint)."""
    key = _footprint_key(costmap)
    out = _EXTENTS.get(key)
    if out is None:
        fp = np.asarray(costmap.config.footprint, dtype=np.float64)
        out = _EXTENTS[key] = (float(np.max(np.abs(fp[:, 0]))), float(np.max(np.abs(fp[:, 1]))))
    return out


def _footprint_key(costmap: Costmap) -> tuple:
    fp = costmap.config.footprint
    if type(fp) is tuple and all(type(v) is tuple for v in fp):
        return fp
    return tuple(tuple(map(float, v)) for v in fp)  # a footprint given as lists


def _grown_footprint(costmap: Costmap) -> np.ndarray:
    """The footprint's vertices scaled out so that its length grows by :data:`_TOUCH_CELLS` cells
    on each end (read-only: kept for the next ask)."""
    key = (_footprint_key(costmap), costmap.resolution)
    grown = _GROWN.get(key)
    if grown is None:
        hl, _ = _half_extent(costmap)
        grown = np.asarray(costmap.config.footprint, dtype=np.float64) * ((hl + _TOUCH_CELLS * costmap.resolution) / hl)
        grown = _GROWN[key] = np.ascontiguousarray(grown)
        grown.flags.writeable = False
    return grown


_TOUCH_CELLS = 2
"""What lies this many cells or less outside the footprint (or inside it) touches the robot
already: a move that slides along it is free (the costmap's border ring lies inside the real
border, and a pressed robot touches what presses it)."""


_STRIPS: dict[tuple, np.ndarray] = {}  # _strip's answers (read-only), by resolution, half extents and distance


def _strip(costmap: Costmap, distance: float) -> np.ndarray:
    """Robot-frame points [m] covering what the footprint's leading face sweeps over a straight move
    of ``distance`` (negative: backwards), from one cell inside the face, :data:`_TOUCH_CELLS` in
    from the sides (read-only: kept for the next ask)."""
    res = costmap.resolution
    hl, hw = _half_extent(costmap)
    key = (res, hl, hw, distance)
    pts = _STRIPS.get(key)
    if pts is None:
        if len(_STRIPS) > 256:  # a few distances recur; others are not kept for ever
            _STRIPS.clear()
        pts = _STRIPS[key] = _make_strip(res, hl, hw, distance)
        pts.flags.writeable = False
    return pts


def _make_strip(res: float, hl: float, hw: float, distance: float) -> np.ndarray:
    side = _TOUCH_CELLS * res
    xs = np.arange(hl - res, hl + abs(distance) + 0.5 * res, 0.5 * res)
    ys = np.arange(-hw + side, hw - side + 1e-9, 0.5 * res)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack((gx.ravel(), gy.ravel()))
    if distance < 0:
        pts[:, 0] = -pts[:, 0]
    return pts


def straight_move_free(costmap: Costmap, pose: Pose2D, distance: float) -> bool:
    """Whether the robot at ``pose`` can drive ``distance`` [m] straight ahead (negative: back)
    without its leading face meeting a lethal cell of the costmap."""
    return not _any_lethal(costmap, pose, _strip(costmap, distance))


def turn_free(costmap: Costmap, pose: Pose2D, angle: float, step: float = 0.1) -> bool:
    """Whether the robot at ``pose`` can turn in place by ``angle`` [rad] without its footprint
    sweeping over a lethal cell outside where it stands (a corner swinging into a wall, say);
    what touches the footprint already (:data:`_TOUCH_CELLS` or less outside it) does not count."""
    n = max(1, int(math.ceil(abs(angle) / step)))
    rel = angle * np.arange(1, n + 1) / n
    info = costmap.info
    return not _turn_hits_k(costmap.costs, costmap.footprint_samples, np.cos(rel), np.sin(rel),
                            _grown_footprint(costmap), pose.x, pose.y, math.cos(pose.theta), math.sin(pose.theta),
                            info.origin.x, info.origin.y, info.resolution, LETHAL_OBSTACLE)


@numba.njit(cache=True)
def _turn_hits_k(costs, samples, rc, rs, grown, px, py, c, s, ox, oy, res, lethal):
    """:func:`turn_free`'s sweep, compiled: each footprint sample turned by each of the angles
    (cosines ``rc``, sines ``rs``) in the robot's frame now; one inside the ``grown`` outline
    (:func:`nav_core.geometry.points_in_polygon`'s even-odd rule and arithmetic) touches the
    robot already and is left out; any other on a lethal cell or off the grid (as
    :func:`_any_lethal_k` places it) is a hit."""
    for i in range(rc.shape[0]):
        ci, si = rc[i], rs[i]
        for j in range(samples.shape[0]):
            x = ci * samples[j, 0] - si * samples[j, 1]
            y = si * samples[j, 0] + ci * samples[j, 1]
            if not inside_polygon_k(grown, x, y) and _lethal_at_k(costs, x, y, px, py, c, s, ox, oy, res, lethal):
                return True
    return False


def touching(costmap: Costmap, pose: Pose2D) -> bool:
    """Whether a lethal cell lies under the footprint at ``pose`` or :data:`_TOUCH_CELLS` or less
    outside it: the robot touches something (the controller's forward check then refuses most
    moves)."""
    samples = costmap.footprint_samples
    hl, _ = _half_extent(costmap)
    grown = samples * ((hl + _TOUCH_CELLS * costmap.resolution) / hl)
    return _any_lethal(costmap, pose, np.vstack((samples, grown)))


def _nearest_lethal_bearing(costmap: Costmap, pose: Pose2D, radius: float) -> float | None:
    """Bearing [rad, robot frame] of the nearest lethal cell within ``radius`` [m] of the robot, if any."""
    info = costmap.info
    res = info.resolution
    ix, iy = info.world_to_grid(pose.x, pose.y)
    r = int(math.ceil(radius / res))
    r0, r1 = max(0, iy - r), min(info.height, iy + r + 1)
    c0, c1 = max(0, ix - r), min(info.width, ix + r + 1)
    if r1 <= r0 or c1 <= c0:
        return None
    rows, cols = np.nonzero(costmap.costs[r0:r1, c0:c1] >= LETHAL_OBSTACLE)
    if len(rows) == 0:
        return None
    x = info.origin.x + (cols + c0 + 0.5) * res - pose.x
    y = info.origin.y + (rows + r0 + 0.5) * res - pose.y
    d = np.hypot(x, y)
    k = int(np.argmin(d))  # the first of equals, in row-major order: deterministic
    if d[k] > radius:
        return None
    return wrap_angle(math.atan2(y[k], x[k]) - pose.theta)


# --- the opponent as the robot knows it: keeping the footprint off it ---

def arc_poses(pose: Pose2D, v: float, omega: float, times: np.ndarray) -> np.ndarray:
    """The poses (K, 3) [m, m, rad] of a robot at ``pose`` driving (v [m/s], omega [rad/s]) for
    each of ``times`` [s] (exact arcs)."""
    th = pose.theta + omega * times
    if abs(omega) < 1e-9:
        x = pose.x + v * times * math.cos(pose.theta)
        y = pose.y + v * times * math.sin(pose.theta)
    else:
        r = v / omega
        x = pose.x + r * (np.sin(th) - math.sin(pose.theta))
        y = pose.y - r * (np.cos(th) - math.cos(pose.theta))
    return np.column_stack((x, y, th))


def move_poses(pose: Pose2D, turn: float = 0.0, distance: float = 0.0, step: float = 0.02) -> np.ndarray:
    """The poses (K, 3) a turn in place by ``turn`` [rad] then a straight move of ``distance`` [m]
    pass through, about ``step`` [m or rad] apart, the start included."""
    nt = max(1, int(math.ceil(abs(turn) / (2.5 * step))))
    th = pose.theta + turn * np.arange(nt + 1) / nt
    turned = np.column_stack((np.full(nt + 1, pose.x), np.full(nt + 1, pose.y), th))
    nd = max(1, int(math.ceil(abs(distance) / step)))
    s = distance * np.arange(1, nd + 1) / nd
    heading = pose.theta + turn
    driven = np.column_stack((pose.x + s * math.cos(heading), pose.y + s * math.sin(heading), np.full(nd, heading)))
    return np.vstack((turned, driven))


def _outline_distances(outline: np.ndarray, poses: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """For each pose (K, 3), the least distance [m] from the outline (N, 2) placed there to the
    matching centre (K, 2)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x = poses[:, 0:1] + c * outline[None, :, 0] - s * outline[None, :, 1] - centres[:, 0:1]
    y = poses[:, 1:2] + s * outline[None, :, 0] + c * outline[None, :, 1] - centres[:, 1:2]
    return np.sqrt(np.min(x * x + y * y, axis=1))


class OpponentGuard:
    """Keeps our footprint off the opponent as the robot knows it: a disc of the footprint's
    circumscribed radius (the robots are alike) plus ``clearance`` [m] about its last sighted
    centre (at most ``memory`` [s] old), carried on at the velocity its sightings show. A move is
    allowed when, at each instant along it, the outline lies outside that disc or no closer to
    the opponent than it would standing still (a robot pinned or pushed may always get away; a
    turn that swings a corner towards an opponent coming on may not). No random numbers; the same sightings give the same answers."""

    SLACK = 0.005
    """How much closer [m] than standing still a move may come (rounding of sampled poses)."""
    MAX_SPEED = 0.8
    """The opponent's tracked speed is clipped to this [m/s] (a jump of its sighted centre)."""

    def __init__(self, costmap: Costmap, clearance: float, memory: float, horizon: float,
                 recent_window: float) -> None:
        self.outline = outline_points(np.asarray(costmap.config.footprint), 0.01)
        self.radius = costmap.circumscribed_radius + clearance
        self.reach = costmap.circumscribed_radius + self.radius  # centre distance for any overlap
        self.memory, self.horizon, self.recent_window = memory, horizon, recent_window
        self._sightings: list[tuple[float, float, float]] = []  # x, y [m], stamp [s], oldest first
        # from the sightings, worked out once per sighting: over all of them, and over the recent ones
        self._velocity = (0.0, 0.0)
        self._recent_velocity = (0.0, 0.0)

    def note(self, x: float, y: float, stamp: float) -> None:
        """A sighting of the opponent's centre (kept 0.5 s; a jump of 0.3 m starts the track anew)."""
        s = self._sightings
        if s and (stamp < s[-1][2] or math.hypot(x - s[-1][0], y - s[-1][1]) > 0.3):
            s.clear()
        s.append((x, y, stamp))
        while s[0][2] < stamp - 0.5 - 1e-9:
            s.pop(0)
        self._velocity = self._track_velocity(s[0], 0.15)
        first = len(s) - 1
        while first > 0 and s[first - 1][2] >= stamp - self.recent_window - 1e-9:
            first -= 1
        recent = self._track_velocity(s[first], 0.09)
        self._recent_velocity = recent if math.hypot(*recent) >= self.MOVING else (0.0, 0.0)

    def _track_velocity(self, first: tuple[float, float, float], least_span: float) -> tuple[float, float]:
        """The mean velocity from sighting ``first`` to the last (0 over less than ``least_span`` [s])."""
        last = self._sightings[-1]
        dt = last[2] - first[2]
        if dt < least_span - 1e-9:
            return 0.0, 0.0
        vx, vy = (last[0] - first[0]) / dt, (last[1] - first[1]) / dt
        n = math.hypot(vx, vy)
        if n > self.MAX_SPEED:
            vx, vy = vx * self.MAX_SPEED / n, vy * self.MAX_SPEED / n
        return vx, vy

    def velocity(self) -> tuple[float, float]:
        """The opponent's velocity [m/s] from its sightings over the last 0.5 s (0 with less than
        0.15 s of them), clipped to :data:`MAX_SPEED`."""
        return self._velocity

    def recent_velocity(self) -> tuple[float, float]:
        """The opponent's velocity [m/s] from its sightings over the last ``recent_window`` [s] only
        (0 with less than 0.09 s of them, or under :data:`MOVING`), clipped to :data:`MAX_SPEED`:
        it follows an opponent setting off or stopping sooner than :meth:`velocity`, and wanders
        more; the collision monitor's (its horizon is half the guard's)."""
        return self._recent_velocity

    MOVING = 0.08
    """The tracked speed [m/s] from which the opponent counts as moving (a standing opponent's
    sighted centre wanders by a few centimetres as the side the LiDAR sees changes)."""

    def moving(self) -> bool:
        """Whether the opponent's tracked speed is :data:`MOVING` or more."""
        return math.hypot(*self.velocity()) >= self.MOVING

    def centres(self, now: float, times: np.ndarray) -> np.ndarray | None:
        """Where the opponent will be [m] at ``now`` + each of ``times`` [s] (K, 2); None without a
        sighting at most ``memory`` old."""
        s = self._sightings
        if not s or now - s[-1][2] > self.memory + 1e-9:
            return None
        x, y, stamp = s[-1]
        vx, vy = self.velocity()
        ahead = np.minimum(times + (now - stamp), 1.0)  # an old sighting is not carried on for ever
        return np.column_stack((x + vx * ahead, y + vy * ahead))

    def allows(self, pose: Pose2D, poses: np.ndarray, times: np.ndarray, now: float) -> bool:
        """Whether the robot, now at ``pose``, may pass through ``poses`` (K, 3) at ``times`` [s]
        from now: see the class."""
        centres = self.centres(now, times)
        if centres is None:
            return True
        d0 = math.hypot(pose.x - centres[0, 0], pose.y - centres[0, 1])
        span = float(np.max(np.hypot(poses[:, 0] - pose.x, poses[:, 1] - pose.y)))
        drift = float(np.max(np.hypot(centres[:, 0] - centres[0, 0], centres[:, 1] - centres[0, 1])))
        if d0 - span - drift > self.reach + 1e-3:
            return True  # far off: nothing can come near
        moving = _outline_distances(self.outline, poses, centres)
        if float(np.min(moving)) >= self.radius:
            return True
        # at each instant, outside the disc or no closer than standing still would be then
        still = np.repeat([[pose.x, pose.y, pose.theta]], len(times), axis=0)
        held = _outline_distances(self.outline, still, centres)
        return bool(np.all(moving >= np.minimum(held, self.radius) - self.SLACK))

    def allows_command(self, pose: Pose2D, cmd: Twist2D, now: float, horizon: float | None = None) -> bool:
        """Whether the command (v, omega), held for ``horizon`` [s] (default: the guard's), is allowed."""
        if cmd.v == 0.0 and cmd.omega == 0.0:
            return True
        horizon = self.horizon if horizon is None else horizon
        s = self._sightings
        if not s or now - s[-1][2] > self.memory + 1e-9:
            return True
        # far off (the robot's travel and the opponent's, carried on at most 1 s, cannot close the
        # gap): allowed without sampling the arc
        d0 = math.hypot(pose.x - s[-1][0], pose.y - s[-1][1])
        if d0 - abs(cmd.v) * horizon - self.MAX_SPEED * min(1.0, horizon + now - s[-1][2]) > self.reach + 1e-3:
            return True
        n = max(4, int(math.ceil(max(abs(cmd.v) * horizon / 0.02, abs(cmd.omega) * horizon / 0.05))))
        times = horizon * np.arange(n + 1) / n
        return self.allows(pose, arc_poses(pose, cmd.v, cmd.omega, times), times, now)

    def allows_move(self, pose: Pose2D, now: float, turn: float = 0.0, distance: float = 0.0) -> bool:
        """Whether a turn in place by ``turn`` [rad] then a straight move of ``distance`` [m] from
        ``pose`` is allowed against the opponent where it is now."""
        poses = move_poses(pose, turn, distance)
        return self.allows(pose, poses, np.zeros(len(poses)), now)


def opponent_allows(nav: "Navigator", pose: Pose2D, now: float, turn: float = 0.0, distance: float = 0.0) -> bool:
    """:meth:`OpponentGuard.allows_move` with the navigator's guard (True without one)."""
    guard = nav.opponent_guard
    return guard is None or guard.allows_move(pose, now, turn, distance)


# --- recovery: motions (each a velocity command per control period, bounded in time) ---

class Motion(Protocol):
    """One move of a recovery behaviour: a command per control period until it is done."""

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        """This period's command; None when the move is done."""


class Stall:
    """A move's own progress checker: stalled when the estimated pose has moved less than 1 cm and
    0.03 rad in the last ``patience`` [s] (something holds the robot that the costmap missed)."""

    def __init__(self, patience: float = 0.6) -> None:
        self.patience = patience
        self._ref: tuple[Pose2D, float] | None = None

    def stalled(self, pose: Pose2D, now: float) -> bool:
        ref = self._ref
        if ref is None or ref[0].distance_to(pose) > 0.01 or abs(wrap_angle(pose.theta - ref[0].theta)) > 0.03:
            self._ref = (pose, now)
            return False
        return now - ref[1] >= self.patience - 1e-9


class _Move:
    """A move of ``distance`` [m] at ``speed`` [m/s]: where and when it began, and its stall check."""

    def __init__(self, distance: float, speed: float) -> None:
        self.distance, self.speed = distance, speed
        self._start: tuple[Pose2D, float] | None = None
        self._stall = Stall()

    def _moved(self, pose: Pose2D, now: float) -> float | None:
        """How far the robot got since the move's first command [m]; None once it is over by time
        (|distance| / speed + 1 s) or stalled (:class:`Stall`)."""
        if self._start is None:
            self._start = (pose, now)
        p0, t0 = self._start
        if now - t0 >= abs(self.distance) / self.speed + 1.0 or self._stall.stalled(pose, now):
            return None
        return p0.distance_to(pose)


class Drive(_Move):
    """Straight ahead by ``distance`` [m] (negative: backwards) at ``speed`` [m/s], measured on the
    estimated pose; stops early where the costmap shows a lethal cell just ahead of the leading
    face, when it stalls (:class:`Stall`), and after |distance| / speed + 1 s at most."""

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        moved = self._moved(pose, now)
        left = 0.0 if moved is None else abs(self.distance) - moved
        if left <= 0.005:
            return None
        ahead = math.copysign(min(left, 0.04) + nav.costmap.resolution, self.distance)
        if not straight_move_free(nav.costmap, pose, ahead):
            return None
        return Twist2D(math.copysign(self.speed, self.distance), 0.0)


class Turn:
    """In place by ``angle`` [rad] (positive: counter-clockwise) at up to ``rate`` [rad/s], slowing
    down near the end, measured on the estimated heading; stops when it stalls (:class:`Stall`),
    and after |angle| / rate + 1 s at most."""

    def __init__(self, angle: float, rate: float) -> None:
        self.angle, self.rate = angle, rate
        self._turned = 0.0
        self._last: float | None = None
        self._t0 = 0.0
        self._stall = Stall()

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        if self._last is None:
            self._last, self._t0 = pose.theta, now
        self._turned += wrap_angle(pose.theta - self._last)
        self._last = pose.theta
        left = abs(self.angle) - math.copysign(1.0, self.angle) * self._turned
        if left <= 0.03 or now - self._t0 >= abs(self.angle) / self.rate + 1.0 or self._stall.stalled(pose, now):
            return None
        return Twist2D(0.0, math.copysign(min(self.rate, max(0.4, 3.0 * left)), self.angle))


class Hold:
    """Stand still for ``duration`` [s]; with ``poll`` [s], when the navigator has no path (its plan
    failed), try one that often and end as soon as one is found (the way opened)."""

    def __init__(self, duration: float, poll: float | None = None) -> None:
        self.duration, self.poll = duration, poll
        self._t0: float | None = None
        self._next_poll = math.inf

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        if self._t0 is None:
            self._t0 = now
            self._next_poll = now + self.poll if self.poll is not None else math.inf
        if now - self._t0 >= self.duration - 1e-9:
            return None
        if now >= self._next_poll - 1e-9:
            self._next_poll += self.poll
            if nav.path is None and nav.plan_exists(pose, now):
                return None
        return Twist2D(0.0, 0.0)


class FollowPath(_Move):
    """Along the navigator's current path at ``speed`` [m/s] (a carrot 0.15 m ahead, turning in
    place first when it lies more than 0.5 rad off the heading), checking only what the leading
    face sweeps: a robot pressed from behind or from the side drives out along its plan, which the
    controller refuses while the footprint touches the obstacle. Done once 0.1 m out where the
    robot touches nothing (:func:`touching`), after ``distance`` [m], at the path's end,
    where the way ahead is not free, when it stalls (:class:`Stall`), or after distance / speed
    + 1 s."""

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        path = nav.path
        moved = None if path is None else self._moved(pose, now)
        if moved is None or moved >= self.distance:
            return None
        if moved >= 0.1 and not touching(nav.costmap, pose):
            return None
        xy = path.xy
        d = np.hypot(xy[:, 0] - pose.x, xy[:, 1] - pose.y)
        k = int(np.argmin(d))
        step = np.hypot(*np.diff(xy[k:], axis=0).T) if len(xy) - k > 1 else np.zeros(0)
        ahead = np.concatenate(([0.0], np.cumsum(step)))
        j = k + int(np.searchsorted(ahead, 0.15))
        if j >= len(xy):
            if d[-1] < 0.05:
                return None
            j = len(xy) - 1
        alpha = wrap_angle(math.atan2(xy[j, 1] - pose.y, xy[j, 0] - pose.x) - pose.theta)
        if abs(alpha) > 0.5:
            turn = math.copysign(min(abs(alpha), 0.15), alpha)
            if not turn_free(nav.costmap, pose, turn):
                return None
            return Twist2D(0.0, math.copysign(min(nav.turn_rate, max(0.4, 3.0 * abs(alpha))), alpha))
        if not straight_move_free(nav.costmap, pose, 0.04 + nav.costmap.resolution):
            return None
        return Twist2D(self.speed, max(-nav.turn_rate, min(nav.turn_rate, 2.5 * alpha)))


class Arc(_Move):
    """Along an arc: ``distance`` [m] of travel at ``speed`` [m/s] (negative: backwards) turning at
    ``omega`` [rad/s]; ends after the distance, when it stalls (:class:`Stall`), or after
    |distance| / |speed| + 1 s. The arc was checked when it was chosen (:func:`release_arc`)."""

    def __init__(self, distance: float, speed: float, omega: float) -> None:
        super().__init__(abs(distance), abs(speed))
        self.v, self.omega = float(speed), float(omega)

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        moved = self._moved(pose, now)
        if moved is None or self.distance - moved <= 0.005:
            return None
        return Twist2D(self.v, self.omega)


def _footprint_state(costmap: Costmap, pose: Pose2D) -> tuple[int, float]:
    """(footprint samples on a lethal cell or off the grid, least clearance of the others [m])."""
    info = costmap.info
    cells = info.world_to_grid_array(_to_map(pose, costmap.footprint_samples))
    ix, iy = cells[:, 0], cells[:, 1]
    inside = (ix >= 0) & (iy >= 0) & (ix < info.width) & (iy < info.height)
    clear = np.zeros(len(cells))
    clear[inside] = costmap.clearance[iy[inside], ix[inside]]
    on = int(np.count_nonzero(clear <= 0.0))
    free = clear[clear > 0.0]
    return on, float(free.min()) if len(free) else 0.0


RELEASE_TURN_RATES = (0.0, 0.3, -0.3, 0.6, -0.6)
"""The turn rates [rad/s] of the arcs :func:`release_arc` tries, forward and back."""


def release_arc(costmap: Costmap, pose: Pose2D, distance: float, speed: float) -> tuple[float, float] | None:
    """(signed speed [m/s], turn rate [rad/s]) of the arc of ``distance`` [m] that best frees a
    footprint lying on lethal cells (a robot on a wall), or None when the footprint is on none or
    no arc frees it: along the arc (every centimetre) the footprint is never on more lethal cells
    than it is now; at its end on fewer, or on as many with its free samples at least a centimetre
    farther out; the best end wins (fewest samples on lethal cells, then the most clearance), the
    least turn and forward first among equals."""
    on0, clear0 = _footprint_state(costmap, pose)
    if on0 == 0:
        return None
    n = max(1, int(math.ceil(distance / 0.01)))
    times = distance / speed * np.arange(1, n + 1) / n
    best: tuple[tuple[int, float], float, float] | None = None
    for sign in (1.0, -1.0):
        v = sign * speed
        for omega in RELEASE_TURN_RATES:
            states = [_footprint_state(costmap, Pose2D(float(x), float(y), float(th)))
                      for x, y, th in arc_poses(pose, v, omega, times)]
            end = states[-1]
            if any(on > on0 for on, _ in states) or not (end[0] < on0 or end[1] >= clear0 + 0.01):
                continue  # onto more of the wall on the way, or no freer at its end
            key = (-end[0], end[1])
            if best is None or key > best[0]:
                best = (key, v, omega)
    return None if best is None else (best[1], best[2])


class TurnAway:
    """Turn away from a point [m] that lies ahead (within 60 degrees of the heading), by up to
    ``angle`` [rad], the side that puts it farther off the heading, if the footprint can swing
    there; nothing otherwise. Decided from the pose it starts at."""

    def __init__(self, point: tuple[float, float], angle: float, rate: float) -> None:
        self.point, self.angle, self.rate = point, angle, rate
        self._turn: Turn | None = None
        self._done = False

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        if self._done:
            return None
        if self._turn is None:
            bearing = wrap_angle(math.atan2(self.point[1] - pose.y, self.point[0] - pose.x) - pose.theta)
            if abs(bearing) > math.pi / 3:
                self._done = True
                return None
            turn = math.copysign(min(self.angle, math.pi / 2), -bearing if bearing else 1.0)
            if not turn_free(nav.costmap, pose, turn) or not opponent_allows(nav, pose, now, turn):
                self._done = True
                return None
            self._turn = Turn(turn, self.rate)
        cmd = self._turn.command(nav, pose, now)
        self._done = cmd is None
        return cmd


# --- recovery: behaviours (strategy objects; each says where it applies) ---

class RecoveryBehaviour(Protocol):
    """One recovery behaviour: ``name`` (as logged in info) and what it does from here."""

    name: str

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        """The moves to run from ``pose``, ``[]`` when it acted at once (cleared the costmap), or
        None where it does not apply (nothing to clear, no room to move)."""


class Escape:
    """Escape from a pinned position: the opponent close (its last sighting within
    ``escape_radius`` [m], at most ``opponent_memory`` [s] old), pushing or pinning the robot, or
    the footprint touching an obstacle (:func:`touching`: a wall the corner would sweep into):

    * with ``escape_release`` (on by default), no opponent close and the footprint on a lethal
      cell (a robot on a wall, which stops any turn): the arc of :func:`release_arc` first;
    * go round: with a plan to the goal (the current one, a new one, or, the opponent close, one
      made once the LiDAR's marks around the robot are cleared but for the opponent's core,
      :func:`clear_around`), drive out along it (:class:`FollowPath`, checking only what the
      leading face sweeps, 4 ``escape_distance`` at most), which the controller refuses while
      the footprint touches the opponent or the wall;
    * else, the opponent close, back off: drive ``escape_distance`` [m] (or half of it) forward
      or back, after a turn of 45 or 90 degrees if that does better, the way free in the
      costmap, whichever gains most in distance from the opponent plus half its progress
      towards the goal (at least 3 cm, never 2 cm closer to the opponent; the least turn among
      equals), then turn away from the opponent if it is still ahead (:class:`TurnAway`). A
      robot pressed against a wall so slips along it, towards its goal if it can.

    The replan that follows plans around the opponent as the costmap shows it."""

    name = "escape"
    _TURNS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2, -math.pi / 2)

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg

    def _moves(self, distance: float) -> list[tuple[float, float, float]]:
        """The candidate (turn [rad], distance [m], direction) moves, in order of preference."""
        return [(turn, d, sign) for turn in self._TURNS for d in (distance, 0.5 * distance) for sign in (1.0, -1.0)]

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        cfg = self.cfg
        opp = nav.opponent_near(pose, now, cfg.escape_radius, cfg.opponent_memory)
        if opp is None and not touching(nav.costmap, pose):
            return None
        speed = nav.linear_speed(cfg.escape_speed)
        if opp is None and cfg.escape_release:  # on a wall: first the arc that frees the footprint
            arc = release_arc(nav.costmap, pose, cfg.escape_distance, speed)
            if arc is not None:
                return [Arc(cfg.escape_distance, arc[0], arc[1])]
        # out along a plan: the current one, a new one, or one made round the opponent's core
        # once the LiDAR's marks around the robot are cleared (the next scans mark them again)
        if nav.path is not None or nav.plan_exists(pose, now) or (
                opp is not None and clear_around(nav, pose, now, cfg.clear_radius, cfg.opponent_memory)
                and nav.plan_exists(pose, now)):
            first = FollowPath(4 * cfg.escape_distance, speed).command(nav, pose, now)
            guard = nav.opponent_guard
            if first is not None and (guard is None or guard.allows_command(pose, first, now, 0.5 * guard.horizon)):
                return [FollowPath(4 * cfg.escape_distance, speed)]
        if opp is None:  # against the static map: out along the plan or not at all
            return None
        here = math.hypot(pose.x - opp[0], pose.y - opp[1])
        goal = nav.goal.target.pose
        to_goal = math.hypot(pose.x - goal.x, pose.y - goal.y)
        best: tuple[float, float, float] | None = None  # (score, turn, signed distance)
        for turn, d, sign in self._moves(cfg.escape_distance):
            heading = pose.theta + turn
            x = pose.x + sign * d * math.cos(heading)
            y = pose.y + sign * d * math.sin(heading)
            away = math.hypot(x - opp[0], y - opp[1]) - here
            gain = away + 0.5 * (to_goal - math.hypot(x - goal.x, y - goal.y))
            score = gain - 0.01 * abs(turn)  # the least turn among equally good ways
            if gain < 0.03 or away < -0.02 or (best is not None and score <= best[0]):
                continue
            if turn and not turn_free(nav.costmap, pose, turn):
                continue
            if not straight_move_free(nav.costmap, Pose2D(pose.x, pose.y, heading), sign * d):
                continue
            if not opponent_allows(nav, pose, now, turn, sign * d):
                continue
            best = (score, turn, sign * d)
        if best is None:
            return None
        _, turn, distance = best
        moves: list[Motion] = [Turn(turn, nav.turn_rate)] if turn else []
        moves.append(Drive(distance, speed))
        moves.append(TurnAway(opp, cfg.spin_angle, nav.turn_rate))
        return moves


def clear_around(nav: "Navigator", pose: Pose2D, now: float, radius: float, memory: float) -> bool:
    """Clear the LiDAR obstacle layer within ``radius`` [m] of ``pose`` but for the core of the
    opponent where it was seen at most ``memory`` [s] ago (a disc of half the footprint's width
    and a cell about its sighted centre); whether anything was cleared. Nothing to clear when the
    obstacle layer is ground truth (the fast variant)."""
    if nav.obstacle_layer is None:
        return False
    costmap = nav.costmap
    info = costmap.info
    r0, r1, c0, c1 = costmap.obstacle_bounds
    if r1 <= r0 or c1 <= c0:
        return False
    cx = info.origin.x + (np.arange(c0, c1) + 0.5) * info.resolution
    cy = info.origin.y + (np.arange(r0, r1) + 0.5) * info.resolution
    window = (cx[None, :] - pose.x) ** 2 + (cy[:, None] - pose.y) ** 2 <= radius * radius
    opp = nav.opponent_near(pose, now, radius + 0.3, memory)
    if opp is not None:
        core = _half_extent(costmap)[1] + info.resolution
        window &= (cx[None, :] - opp[0]) ** 2 + (cy[:, None] - opp[1]) ** 2 > core * core
    window &= costmap.obstacle_mask[r0:r1, c0:c1]
    if not window.any():
        return False
    mask = np.zeros(costmap.shape, dtype=bool)
    mask[r0:r1, c0:c1] = window
    costmap.clear_cells(mask)
    return True


class ClearCostmapAroundRobot:
    """Nav2's ClearCostmapAroundRobot: forget the obstacle layer within ``clear_radius`` [m] of the
    robot (what the LiDAR marked there: a spurious return, the trail the opponent left), but for
    the opponent's core where it was just seen (:func:`clear_around`); the replan follows at once
    and the next scans mark what is really there. Applies only to a LiDAR obstacle layer with
    something marked in that disc."""

    name = "clear"

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        return [] if clear_around(nav, pose, now, self.cfg.clear_radius, self.cfg.opponent_memory) else None


class BackUp:
    """Nav2's BackUp: drive ``backup_distance`` [m] backwards at ``backup_speed`` [m/s], where the
    costmap shows the way behind free (or its first few centimetres free and the robot's centre
    below the inscribed cost where it would end, the previous recovery's test); the move stops
    where something turns up just behind."""

    name = "backup"

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        d = self.cfg.backup_distance
        costmap = nav.costmap
        back = pose.compose(Pose2D(-d, 0.0, 0.0))
        if not (straight_move_free(costmap, pose, -d) or (
                straight_move_free(costmap, pose, -0.04 - costmap.resolution)
                and costmap.cost_at(back.x, back.y) < INSCRIBED_INFLATED_OBSTACLE)):
            return None
        if not opponent_allows(nav, pose, now, distance=-d):
            return None
        return [Drive(-d, nav.linear_speed(self.cfg.backup_speed))]


class SpinAway:
    """Nav2's Spin, aimed: turn ``spin_angle`` [rad] away from the close opponent or else the
    nearest lethal cell within 0.5 m (either way when there is none, alternating), the other way
    if that one would swing the footprint into something. If both would (a square robot's
    corner against a wall), first make room: drive 1, 2 or 3 ``backup_distance`` [m] forward
    or back, the least that will do, where the way is free and the turn then is (of two
    equal, to where the clearance is larger). If nothing
    does, turn the first way all the same, as far as the physics lets it (a corner on the
    costmap's border ring, which lies inside the real border, turns free; a robot held fast
    stalls and the turn ends), unless that turn would swing the footprint into the opponent
    (:class:`OpponentGuard`): then it does not apply. Every turn and move is also one the
    opponent guard allows."""

    name = "spin"

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg
        self._turns = 0

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        cfg = self.cfg
        opp = nav.opponent_near(pose, now, cfg.escape_radius, cfg.opponent_memory)
        if opp is not None:
            bearing: float | None = wrap_angle(math.atan2(opp[1] - pose.y, opp[0] - pose.x) - pose.theta)
        else:
            bearing = _nearest_lethal_bearing(nav.costmap, pose, 0.5)
        self._turns += 1
        if bearing is None:
            sign = 1.0 if self._turns % 2 else -1.0
        else:  # the obstacle on the left: turn right, and the other way round
            sign = -1.0 if bearing > 0 else 1.0
        costmap = nav.costmap
        for s in (sign, -sign):
            if turn_free(costmap, pose, s * cfg.spin_angle) and opponent_allows(nav, pose, now, s * cfg.spin_angle):
                return [Turn(s * cfg.spin_angle, nav.turn_rate)]
        for k in (1, 2, 3):
            best: tuple[float, float, float] | None = None  # (clearance there, signed distance, turn)
            for d in (k * cfg.backup_distance, -k * cfg.backup_distance):
                moved = pose.compose(Pose2D(d, 0.0, 0.0))
                clearance = costmap.clearance_at(moved.x, moved.y)
                if (best is not None and clearance <= best[0]) or not straight_move_free(costmap, pose, d) \
                        or not opponent_allows(nav, pose, now, distance=d):
                    continue
                for s in (sign, -sign):
                    if turn_free(costmap, moved, s * cfg.spin_angle) and opponent_allows(nav, moved, now, s * cfg.spin_angle):
                        best = (clearance, d, s * cfg.spin_angle)
                        break
            if best is not None:
                return [Drive(best[1], nav.linear_speed(cfg.backup_speed)), Turn(best[2], nav.turn_rate)]
        if not opponent_allows(nav, pose, now, sign * cfg.spin_angle):
            return None  # the turn as far as the physics lets it would swing into the opponent
        return [Turn(sign * cfg.spin_angle, nav.turn_rate)]


class Wait:
    """Nav2's Wait: stand still ``wait_time`` [s] (the opponent may move on, the LiDAR clears what
    it marked wrongly), trying a plan every 0.25 s and ending when one is found; always applies."""

    name = "wait"

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        return [Hold(self.cfg.wait_time, poll=0.25)]


class Reapproach:
    """A faced goal whose last turn on the spot does not go (its corners would sweep, or do sweep,
    into something beside the goal: a crate already in the pantry, which the costmap spares while
    the robot delivers there): come in again along the goal's heading, so as to arrive facing it
    with nothing left to turn. Back off straight (``backup_distance`` [m], or half or one and a
    half times it, the first that does), turn towards the point ``backup_distance`` behind the
    goal on its heading, drive there, turn to the goal's heading and drive in; every move free in
    the costmap and allowed by the opponent guard where it is planned, or the behaviour does not
    apply. Applies only to a faced goal, within its tolerance (and 2 cm) but off its heading: at
    the turn that ends the approach."""

    name = "reapproach"

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg

    def plan(self, nav: "Navigator", pose: Pose2D, now: float) -> list[Motion] | None:
        goal = nav.goal
        if goal is None or not goal.face:
            return None
        g = goal.target.pose
        if math.hypot(pose.x - g.x, pose.y - g.y) > goal.tolerance + 0.02 or \
                abs(wrap_angle(g.theta - pose.theta)) <= goal.yaw_tolerance:
            return None
        d = self.cfg.backup_distance
        cg, sg = math.cos(g.theta), math.sin(g.theta)
        sx, sy = g.x - d * cg, g.y - d * sg  # where the straight way in starts
        costmap = nav.costmap
        back_speed, speed = nav.linear_speed(self.cfg.backup_speed), nav.linear_speed(self.cfg.escape_speed)
        for k in (1.0, 0.5, 1.5):
            back = -k * d
            if not straight_move_free(costmap, pose, back) or not opponent_allows(nav, pose, now, distance=back):
                continue
            b = pose.compose(Pose2D(back, 0.0, 0.0))
            run = math.hypot(sx - b.x, sy - b.y)
            heading = math.atan2(sy - b.y, sx - b.x) if run > 0.01 else pose.theta
            turn1 = wrap_angle(heading - pose.theta)
            at_b = Pose2D(b.x, b.y, pose.theta)
            if not turn_free(costmap, at_b, turn1) or not opponent_allows(nav, at_b, now, turn1):
                continue
            to_s = Pose2D(b.x, b.y, heading)
            if run > 0.01 and (not straight_move_free(costmap, to_s, run)
                               or not opponent_allows(nav, to_s, now, distance=run)):
                continue
            turn2 = wrap_angle(g.theta - heading)
            at_s = Pose2D(sx, sy, heading)
            if not turn_free(costmap, at_s, turn2) or not opponent_allows(nav, at_s, now, turn2):
                continue
            moves: list[Motion] = [Drive(back, back_speed)]
            if abs(turn1) > 0.03:
                moves.append(Turn(turn1, nav.turn_rate))
            if run > 0.01:
                moves.append(Drive(run, speed))
            moves += [Turn(turn2, nav.turn_rate), Drive(d, speed)]
            return moves
        return None


RECOVERY_BEHAVIOURS: dict[str, Callable[[RecoveryConfig], RecoveryBehaviour]] = {
    "reapproach": Reapproach,
    "escape": Escape,
    "clear": ClearCostmapAroundRobot,
    "backup": BackUp,
    "spin": SpinAway,
    "wait": Wait,
}
"""The behaviours ``executor.recovery.behaviours`` can name, by name."""

RECOVERY_NAMES: tuple[str, ...] = tuple(RECOVERY_BEHAVIOURS)
"""Their names, in the default order."""


# --- recovery: who runs the behaviours, and how far ---

class Recovery(Protocol):
    """What the navigator runs when a plan fails or the robot is blocked, until it gives up.

    cause: "plan" (the plan failed), "blocked" (the controller would collide)
    or "stuck" (no progress, Nav2's progress checker).
    """

    ran: list[str]

    def reset(self) -> None:
        """A new goal: the budget is whole again, nothing has run."""

    def begin(self, nav: "Navigator", pose: Pose2D, now: float, cause: str) -> bool:
        """Start the next recovery; False: give up (budget spent, nothing applies)."""

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        """This period's command; None when the recovery is done (the navigator replans)."""

    def end_move(self) -> None:
        """The last command was refused (the collision monitor): end the move it belonged to."""

    def interrupt(self, pose: Pose2D, now: float) -> None:
        """The recovery under way stops here (the robot evades the opponent); the navigator replans."""

    def give_up(self, failure: str) -> str:
        """The reason the goal fails with, from the last failure."""


class RecoverySequence:
    """Nav2's recovery round: the configured behaviours in turn, one per recovery, skipping those
    that do not apply, until ``max_attempts`` have run or ``max_time`` [s] of sim time was spent
    in them for this goal (a behaviour still running then is cut short). A recovery that comes
    after the robot got on (0.15 m from where the last behaviour left it) starts the round from
    the first behaviour again: that one helped, the next trouble is a new one."""

    PROGRESS = 0.15
    """How far [m] the robot must get from where the last behaviour ended for the round to start over."""

    def __init__(self, cfg: RecoveryConfig) -> None:
        self.cfg = cfg
        self.behaviours = [RECOVERY_BEHAVIOURS[name](cfg) for name in cfg.behaviours]
        self.reset()

    def reset(self) -> None:
        self.ran: list[str] = []
        self.time_used = 0.0
        self._next = 0
        self._moves: list[Motion] = []
        self._started = 0.0
        self._nothing_applies = False
        self._left_at: Pose2D | None = None  # where the last behaviour ended

    def begin(self, nav: "Navigator", pose: Pose2D, now: float, cause: str) -> bool:
        cfg = self.cfg
        if len(self.ran) >= cfg.max_attempts or self.time_used >= cfg.max_time - 1e-9:
            return False
        if self._left_at is not None and self._left_at.distance_to(pose) >= self.PROGRESS:
            self._next = 0
        for _ in range(len(self.behaviours)):
            behaviour = self.behaviours[self._next % len(self.behaviours)]
            self._next += 1
            moves = behaviour.plan(nav, pose, now)
            if moves is not None:
                self.ran.append(behaviour.name)
                self._moves, self._started = list(moves), now
                return True
        self._nothing_applies = True
        return False

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        if self.time_used + (now - self._started) < self.cfg.max_time - 1e-9:
            guard = nav.opponent_guard
            while self._moves:
                cmd = self._moves[0].command(nav, pose, now)
                # a move that would now bring the footprint onto the opponent ends there
                if cmd is not None and (guard is None or guard.allows_command(pose, cmd, now, 0.5 * guard.horizon)):
                    return cmd
                self._moves.pop(0)
        self._moves = []
        self.time_used += now - self._started
        self._started = now
        self._left_at = pose
        return None

    def end_move(self) -> None:
        """The current move's command was refused (the collision monitor): the move ends here."""
        if self._moves:
            self._moves.pop(0)

    def interrupt(self, pose: Pose2D, now: float) -> None:
        """The behaviour under way ends here, its time counted, as if it had finished."""
        self._moves = []
        self.time_used += now - self._started
        self._started = now
        self._left_at = pose

    def give_up(self, failure: str) -> str:
        cfg = self.cfg
        if self._nothing_applies:
            why = "no recovery behaviour applies"
        elif len(self.ran) >= cfg.max_attempts:
            why = f"max_attempts={cfg.max_attempts} reached"
        else:
            why = f"max_time={cfg.max_time:g} s reached"
        ran = ", ".join(self.ran) if self.ran else "none"
        return f"{failure} (recovery gave up: {why}; ran {ran} in {self.time_used:.1f} s)"


class BackUpAndTurn:
    """The previous recovery (the opponent's driver keeps it): when blocked or stuck, back up
    ``recovery_backup_time`` [s] at ``recovery_backup_speed`` [m/s] where the cell behind is free,
    then turn ``recovery_rotate_angle`` [rad], alternating sides, at most ``max_recoveries`` times
    per goal; a failed plan fails the goal at once."""

    name = "backup_turn"

    def __init__(self, executor: ExecutorConfig, turn_rate: float) -> None:
        self.cfg = executor
        self.turn_rate = turn_rate
        self.reset()

    def reset(self) -> None:
        self.ran: list[str] = []
        self._segments: list[tuple[float, Twist2D]] = []  # (end time, command)
        self._fresh = False
        self._cause = ""

    def begin(self, nav: "Navigator", pose: Pose2D, now: float, cause: str) -> bool:
        cfg = self.cfg
        self._cause = cause
        if cause == "plan" or len(self.ran) >= cfg.max_recoveries:
            return False
        self.ran.append(self.name)
        segments: list[tuple[float, Twist2D]] = []
        t = now
        distance = cfg.recovery_backup_speed * cfg.recovery_backup_time
        back = pose.compose(Pose2D(-distance, 0.0, 0.0))
        # as Nav2's BackUp and Spin check their motion on the costmap: the footprint's rear face
        # over the whole move (the other robot's footprint is on the costmap), not only where the
        # centre ends up
        if nav.costmap.cost_at(back.x, back.y) < INSCRIBED_INFLATED_OBSTACLE and \
                straight_move_free(nav.costmap, pose, -distance):
            t += cfg.recovery_backup_time
            segments.append((t, Twist2D(-cfg.recovery_backup_speed, 0.0)))
            turn_from = back
        else:
            turn_from = pose
        if cfg.recovery_rotate_angle > 0:
            sign = 1.0 if len(self.ran) % 2 else -1.0
            if turn_free(nav.costmap, turn_from, sign * cfg.recovery_rotate_angle):
                t += cfg.recovery_rotate_angle / self.turn_rate
                segments.append((t, Twist2D(0.0, sign * self.turn_rate)))
        self._segments = segments
        self._fresh = True
        return True

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        if self._fresh:  # the first period of a recovery: its first segment (or a standstill)
            self._fresh = False
            return self._segments[0][1] if self._segments else Twist2D(0.0, 0.0)
        while self._segments and now >= self._segments[0][0]:
            self._segments.pop(0)
        if not self._segments:
            return None
        end, cmd = self._segments[0]
        # the rest of the move checked again every period, as at its start: the other robot moves
        # too (its footprint is re-marked on the costmap as it does), and backing or turning into
        # it ends the recovery here (the navigator replans)
        if cmd.v != 0.0:
            free = straight_move_free(nav.costmap, pose, cmd.v * (end - now))
        else:
            free = cmd.omega == 0.0 or turn_free(nav.costmap, pose, cmd.omega * (end - now))
        if not free:
            self._segments = []
            return None
        return cmd

    def end_move(self) -> None:
        """The current segment's command was refused (the collision monitor): the recovery ends here."""
        self._segments = []

    def interrupt(self, pose: Pose2D, now: float) -> None:
        """The recovery ends here."""
        self._segments = []

    def give_up(self, failure: str) -> str:
        if self._cause != "plan":
            return f"blocked or stuck after {len(self.ran)} recoveries"
        return failure


# --- keeping away from an opponent that rams ---

AVOID_MEMORY = 5.0
"""How old [s] a sighting of an opponent that rammed may be for the options near it to stay
masked (``executor.recovery.evade_mask_radius``; :meth:`Navigator.avoid_zone`)."""


class Evasion:
    """Keep away from an opponent that has touched our robot (``executor.recovery.evade``).

    Until :attr:`hostile` (the navigator's :meth:`~Navigator.note_contact`) it does nothing, so a
    match in which the robots never touch runs as without it. From then on, whenever the
    opponent's last sighting (at most :data:`SIGHTING_AGE` old) is closer than ``evade_radius``,
    :meth:`command` drives the robot off until it is ``evade_until`` away: every control period
    it scores :data:`DIRECTIONS` straight lines ``evade_step`` long from the robot and steers
    along the best at ``evade_speed``, forwards unless the line lies more than
    :data:`REVERSE_ANGLE` off the robot's heading. A line qualifies when it keeps the robot's
    centre :data:`MIN_CLEARANCE` (or, pressed closer, no less than it is now, down to
    :data:`PRESSED_CLEARANCE`) from the static map's walls and the keep-out layer (the crates it
    placed: a flight must not push them out of their zones), and its points stay as far from the
    opponent as the robot is now (less :data:`KEEP_SLACK`), or :data:`KEEP_OFF` when that is less.
    Its score: the end's distance from the opponent, as sighted or where it will be by then
    (coming at us at our cruise speed, at most as far as where the robot is now), whichever is
    nearer, plus that clearance along it and beyond it (each up to :data:`CLEARANCE_CAP`), plus a little of the way it
    makes towards the goal, less a little for the turn. No line qualifies: None, and the
    navigator's own path following and recovery go on.
    """

    name = "evade"
    DIRECTIONS = 24
    SAMPLES = (0.25, 0.5, 0.75, 1.0)  # points along a line checked, as fractions of evade_step
    SIGHTING_AGE = 0.5  # [s]
    MIN_CLEARANCE = 0.2  # [m], the footprint's half-diagonal with a few millimetres
    PRESSED_CLEARANCE = 0.15  # [m]: the lowest clearance a line may keep when the robot is closer
    KEEP_OFF = 0.45  # [m] centre distance: farther than this, a line may pass the opponent closer
    KEEP_SLACK = 0.01  # [m] that a line's points may come nearer the opponent than that
    CLEARANCE_CAP = 0.5  # [m]
    GOAL_WEIGHT = 0.3
    TURN_WEIGHT = 0.1  # per radian
    STEER_GAIN = 4.0  # yaw rate per radian of heading error [1/s]
    REVERSE_ANGLE = 0.5 * math.pi + 0.2  # a line farther than this off the heading is driven backwards [rad]

    def __init__(self, cfg: RecoveryConfig, costmap: Costmap, pursuit_speed: float, max_yaw_rate: float) -> None:
        self.cfg = cfg
        self.costmap = costmap
        self.pursuit_speed = pursuit_speed
        self.max_yaw_rate = max_yaw_rate
        self.hostile = False
        self.fleeing = False
        self.ran: list[str] = []  # one "evade" per flight, for the current goal
        step = cfg.evade_step
        angles = 2.0 * math.pi * np.arange(self.DIRECTIONS) / self.DIRECTIONS
        self._angles = angles.tolist()
        self._unit = [(math.cos(a), math.sin(a)) for a in self._angles]
        self._offsets = [[(f * step * c, f * step * s) for f in self.SAMPLES] for c, s in self._unit]

    def command(self, nav: "Navigator", pose: Pose2D, now: float) -> Twist2D | None:
        """The flight's command this period, or None (the opponent far enough, or no way off)."""
        near = nav.opponent_near(pose, now, self.cfg.evade_until if self.fleeing else self.cfg.evade_radius,
                                 self.SIGHTING_AGE)
        if near is None:
            self.fleeing = False
            return None
        ox, oy = near
        heading = self._direction(nav, pose, ox, oy, math.hypot(ox - pose.x, oy - pose.y))
        if heading is None:
            self.fleeing = False
            return None
        if not self.fleeing:
            self.fleeing = True
            self.ran.append(self.name)
        return self._steer(pose, heading)

    def _direction(self, nav: "Navigator", pose: Pose2D, ox: float, oy: float, d: float) -> float | None:
        cfg = self.cfg
        step = cfg.evade_step
        clearance = self.costmap.fixed_clearance_at  # the walls, and the crates we placed (keep-out)
        least = max(self.PRESSED_CLEARANCE, min(self.MIN_CLEARANCE, clearance(pose.x, pose.y) - 0.01))
        keep = min(d, self.KEEP_OFF) - self.KEEP_SLACK
        # where the opponent will be when the robot is at a line's end: coming at it, at most as far
        # as the robot's centre (closer than the distance it covers, it would land beyond the robot);
        # a line is scored by the nearer of that and the sighting, so that one leading back past
        # the sighting (all ends alike from the robot's centre) gains nothing
        reach = min(1.0, self.pursuit_speed * step / cfg.evade_speed / max(d, 1e-6))
        px, py = ox + reach * (pose.x - ox), oy + reach * (pose.y - oy)
        goal = nav.goal.target.pose if nav.goal is not None else None
        to_goal = math.hypot(goal.x - pose.x, goal.y - pose.y) if goal is not None else 0.0
        cap = self.CLEARANCE_CAP
        best_score, best = -math.inf, None
        for angle, (c, s), offsets in zip(self._angles, self._unit, self._offsets):
            lowest = math.inf
            for dx, dy in offsets:
                x, y = pose.x + dx, pose.y + dy
                lowest = min(lowest, clearance(x, y))
                if lowest < least or math.hypot(x - ox, y - oy) < keep:
                    lowest = -1.0
                    break
            if lowest < 0.0:
                continue
            ex, ey = pose.x + step * c, pose.y + step * s
            beyond = clearance(pose.x + 2.0 * step * c, pose.y + 2.0 * step * s)
            turn = abs(wrap_angle(angle - pose.theta))
            score = (min(math.hypot(ex - px, ey - py), math.hypot(ex - ox, ey - oy)) + min(lowest, cap)
                     + min(beyond, cap)
                     - self.TURN_WEIGHT * min(turn, math.pi - turn))
            if goal is not None:
                score += self.GOAL_WEIGHT * (to_goal - math.hypot(goal.x - ex, goal.y - ey))
            if score > best_score:
                best_score, best = score, angle
        return best

    def _steer(self, pose: Pose2D, heading: float) -> Twist2D:
        """Along ``heading``: forwards when it lies within :data:`REVERSE_ANGLE` of the robot's
        heading, else backwards, chosen afresh every period (pressed in a pocket, the robot wiggles
        out); slower the more it must turn."""
        error = wrap_angle(heading - pose.theta)
        speed = self.cfg.evade_speed
        if abs(error) > self.REVERSE_ANGLE:
            error = wrap_angle(heading - pose.theta + math.pi)
            speed = -speed
        omega = max(-self.max_yaw_rate, min(self.max_yaw_rate, self.STEER_GAIN * error))
        return Twist2D(speed * max(0.0, math.cos(error)), omega)


# --- the navigator ---

class Navigator:
    """Costmap (static table + obstacle layer), global planner, controller and recovery.

    recovery: our robot's recovery behaviours (:class:`RecoverySequence`);
    None or ``enabled: false`` keeps :class:`BackUpAndTurn`, as the opponent's
    driver does.
    """

    def __init__(self, nav: NavConfig, executor: ExecutorConfig, lidar_obstacles: bool,
                 recovery: RecoveryConfig | None = None) -> None:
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
        sequence = recovery is not None and recovery.enabled
        self.recovery: Recovery = (RecoverySequence(recovery) if sequence
                                   else BackUpAndTurn(executor, ctl.rotate_to_heading_angular_vel))
        # with the recovery sequence, every move keeps off the opponent as the robot knows it
        self.opponent_guard: OpponentGuard | None = (
            OpponentGuard(self.costmap, recovery.opponent_clearance, recovery.opponent_memory,
                          recovery.opponent_horizon, recovery.monitor_velocity_window) if sequence else None)
        # the opponent is taken to come at the robot as fast as the robot cruises
        self.evasion: Evasion | None = (
            Evasion(recovery, self.costmap, ctl.desired_linear_vel, ctl.max_angular_vel)
            if sequence and recovery.evade else None)
        # the last check of every command: against what is known of the other robot as it is (a
        # scan's returns on it, its known outline), not as the costmap's cells show it
        self.monitor: CollisionMonitor | None = (
            CollisionMonitor(np.asarray(nav.costmap.footprint), nav.collision_monitor)
            if nav.collision_monitor.enabled else None)
        self._known_velocity = (0.0, 0.0)  # of the known obstacle [m/s], without a guard
        self.goal: NavGoal | None = None
        self.status = NavStatus.IDLE
        self.failure = ""
        self.path: Path | None = None
        self._stops_short = False  # the controller follows a plan shortened by _stopping_path
        self._last_plan = -math.inf
        self._blocked_since: float | None = None
        self._progress_ref: tuple[Pose2D, float] | None = None
        self._opponent: tuple[float, float, float] | None = None  # last sighting: x, y [m], stamp [s]
        self.replans = 0
        self._planner_configs: dict[float, PlannerConfig] = {}  # by goal tolerance, for _planner_base
        self._planner_base = nav.planner

    @property
    def last_plan_time(self) -> float:
        """When the current path was planned [s of match time]."""
        return self._last_plan

    @property
    def recoveries(self) -> list[str]:
        """The recovery behaviours run for the current (or last) goal, in order, by name (then one
        "evade" per flight from the opponent)."""
        if self.evasion is None or not self.evasion.ran:
            return list(self.recovery.ran)
        return list(self.recovery.ran) + self.evasion.ran

    @property
    def turn_rate(self) -> float:
        """The yaw rate of turns in place [rad/s] (the controller's rotate-to-heading rate)."""
        return self.nav.controller.rotate_to_heading_angular_vel

    def linear_speed(self, speed: float) -> float:
        """``speed`` [m/s] within the controller's cruise speed."""
        return min(speed, self.nav.controller.desired_linear_vel)

    # --- obstacles ---
    def update_obstacles(self, pose_estimate: Pose2D, scan: LaserScan) -> None:
        """Mark and clear the obstacle layer from a scan taken at the estimated pose."""
        if self.obstacle_layer is not None:
            self.obstacle_layer.update(pose_estimate, scan)

    KNOWN_OBSTACLE_PADDING = 0.03
    """How far beyond a known footprint [m] :meth:`set_known_obstacle` marks it (Nav2's
    ``footprint_padding``): the costmap marks the cells whose centres lie inside a polygon, and
    the controller reads its own footprint's samples a cell apart, so an unpadded mark let two
    footprints meet (2 cm cells) before any check saw it."""

    def set_known_obstacle(self, footprint: np.ndarray, velocity: tuple[float, float] | None = None) -> None:
        """Replace the obstacle layer with one known footprint (map frame convex polygon [m]),
        marked :attr:`KNOWN_OBSTACLE_PADDING` beyond it; the collision monitor checks commands
        against its outline as it is, moving at ``velocity`` [m/s] (see :meth:`set_obstacle_velocity`)."""
        self.costmap.set_obstacle_polygon(pad_convex_polygon(footprint, self.KNOWN_OBSTACLE_PADDING))
        if self.monitor is not None:
            self.monitor.set_polygon(footprint)
        if velocity is not None:
            self._known_velocity = velocity

    def set_obstacle_velocity(self, velocity: tuple[float, float]) -> None:
        """The known obstacle's velocity [m/s] (map frame), for the collision monitor; without an
        opponent guard only (with one, the monitor takes the guard's tracked velocity)."""
        self._known_velocity = velocity

    def monitor_allows(self, pose: Pose2D, cmd: Twist2D) -> bool:
        """Whether the collision monitor allows ``cmd`` from ``pose`` (True without one)."""
        monitor = self.monitor
        return monitor is None or monitor.allows(pose, cmd, self._obstacle_velocity())

    def _obstacle_velocity(self) -> tuple[float, float]:
        guard = self.opponent_guard
        if guard is None:
            return self._known_velocity
        return guard.recent_velocity()

    def forget_known_obstacle(self) -> None:
        """No obstacle on the obstacle layer and nothing for the collision monitor."""
        self.costmap.clear_obstacles()
        if self.monitor is not None:
            self.monitor.set_points(None)

    def note_obstacle_points(self, points: np.ndarray | None) -> None:
        """The returns of the latest scan on the other robot (map frame (N, 2) [m]; None: it was not
        seen), for the collision monitor: those the obstacle layer holds as confirmed (a lethal
        cell of its own), so that a stray return or a mixed pixel stops nothing."""
        if self.monitor is None:
            return
        if points is not None and len(points) and self.obstacle_layer is not None:
            info = self.costmap.info
            points = points[cell_values(np.ascontiguousarray(points, dtype=np.float64), self.costmap.obstacle_mask,
                                        info.origin.x, info.origin.y, info.resolution, False)]
        self.monitor.set_points(points)

    def note_opponent(self, x: float, y: float, stamp: float) -> None:
        """A sighting of the opponent's centre at map (x, y) [m] at ``stamp`` [s] (for recovery)."""
        self._opponent = (x, y, stamp)
        if self.opponent_guard is not None:
            self.opponent_guard.note(x, y, stamp)

    def note_contact(self) -> None:
        """The contact sensor felt the opponent touch the robot: from now on it evades it (when
        ``executor.recovery.evade``)."""
        if self.evasion is not None:
            self.evasion.hostile = True

    def avoid_zone(self, now: float) -> tuple[float, float, float] | None:
        """Where options should not lead: (x, y, radius) [m] about the opponent's last sighting
        (at most :data:`AVOID_MEMORY` old) once it has touched the robot
        (``executor.recovery.evade_mask_radius``), else None."""
        ev, o = self.evasion, self._opponent
        if ev is None or not ev.hostile or o is None or now - o[2] > AVOID_MEMORY:
            return None
        radius = ev.cfg.evade_mask_radius
        return (o[0], o[1], radius) if radius > 0 else None

    def opponent_near(self, pose: Pose2D, now: float, radius: float, memory: float) -> tuple[float, float] | None:
        """The opponent's last sighted centre [m] if within ``radius`` [m] of ``pose`` and at most
        ``memory`` [s] old, else None."""
        o = self._opponent
        if o is None or now - o[2] > memory or math.hypot(o[0] - pose.x, o[1] - pose.y) > radius:
            return None
        return o[0], o[1]

    def plan_exists(self, pose: Pose2D, now: float) -> bool:
        """Whether a plan to the goal can be made from ``pose`` now (it becomes the current path)."""
        return self._plan(pose, now)

    # --- goals ---
    def start(self, goal: NavGoal, pose: Pose2D, now: float) -> None:
        """Navigate to ``goal`` from ``pose`` (the seed's send_goal); a failed first plan starts a
        recovery (or fails the goal, when there is none to run)."""
        self.goal = goal
        self.status = NavStatus.DRIVING
        self.failure = ""
        self.recovery.reset()
        if self.evasion is not None:
            self.evasion.ran = []
            self.evasion.fleeing = False  # a flight cut short by the last goal's end is not this one's
        self._blocked_since = None
        self._progress_ref = (pose, now)
        if not self._plan(pose, now):
            self._recover(pose, now, "plan")

    def cancel(self) -> None:
        """Drop the goal (and any flight from the opponent with it)."""
        self.goal = None
        self.status = NavStatus.IDLE
        self.controller.reset()
        if self.evasion is not None:
            self.evasion.fleeing = False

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
        stopping = self._stopping_path(path)
        self._stops_short = stopping is not path
        self.controller.set_plan(stopping)
        return True

    # how far inside the goal's tolerance the controller's plan ends [m]
    _STOP_MARGIN = 0.01

    def _stopping_path(self, path: Path) -> Path:
        """The plan as the controller follows it: ending where the robot first comes within the goal's
        tolerance (less :data:`_STOP_MARGIN`), not at the goal itself, for a goal reached at a distance
        (a crate to pick: 0.185 m), so that the controller slows down for where the robot stops and
        its collision check looks no farther (the goal may lie against a wall). Unchanged for a goal
        of a few centimetres, or a plan that never comes that close. Should the controller reach
        that end still outside the tolerance (its own goal check allows 2 cm), it follows the whole
        plan from there (:meth:`tick`)."""
        stop = self.goal.tolerance - self._STOP_MARGIN
        if stop <= 0.02 or len(path) < 2:
            return path
        g = self.goal.target.pose
        d = np.hypot(path.poses[:, 0] - g.x, path.poses[:, 1] - g.y)
        inside = np.flatnonzero(d <= stop)
        if len(inside) == 0 or inside[0] == 0:
            return path
        k = int(inside[0])
        # where the segment (k-1, k) crosses the circle of radius ``stop`` about the goal
        a, b = path.poses[k - 1, :2], path.poses[k, :2]
        ab, ag = b - a, np.array([g.x, g.y]) - a
        aa = float(ab @ ab)
        t = 1.0
        if aa > 1e-12:
            # |a + t ab - g|^2 = stop^2, the root in [0, 1] where the segment enters the circle
            bq = -2.0 * float(ab @ ag)
            cq = float(ag @ ag) - stop * stop
            disc = max(0.0, bq * bq - 4.0 * aa * cq)
            t = min(1.0, max(0.0, (-bq - math.sqrt(disc)) / (2.0 * aa)))
        end = a + t * ab
        poses = np.vstack((path.poses[:k], [[end[0], end[1], path.poses[k - 1, 2]]]))
        return Path(poses, path.cost, path.frame_id)

    def arrived(self, pose: Pose2D) -> bool:
        """The seed's check_goal_reached: within the goal's tolerance (and facing it if asked)."""
        g = self.goal
        p = g.target.pose
        if math.hypot(pose.x - p.x, pose.y - p.y) > g.tolerance:
            return False
        return not g.face or abs(wrap_angle(p.theta - pose.theta)) <= g.yaw_tolerance

    def tick(self, pose: Pose2D, velocity: Twist2D, now: float) -> Twist2D:
        """The command for the next control period, from the estimated pose and odometry twist.

        Every command passes the collision monitor last: one it refuses (nor at a half or a
        quarter of its speed) becomes a stop; on the path or the turn onto a faced goal that
        counts as blocked (a recovery after ``blocked_patience``), in a recovery it ends the
        move. Fleeing the opponent (:class:`Evasion`) comes first and passes neither the
        controller nor the monitor: its line keeps off the walls and leads away from the opponent."""
        evasion = self.evasion
        if evasion is not None and evasion.hostile and self.goal is not None and \
                self.status in (NavStatus.DRIVING, NavStatus.RECOVERING):
            cmd = evasion.command(self, pose, now)
            if cmd is not None:
                self._evading(pose, now)
                return cmd
        blocked_since = self._blocked_since
        cmd = self._tick(pose, velocity, now)
        monitor = self.monitor
        if monitor is None or monitor.empty or (cmd.v == 0.0 and cmd.omega == 0.0):
            return cmd
        velocity = self._obstacle_velocity()
        safe = monitor.limit(pose, cmd, velocity)
        if safe is not None:
            return safe
        if self.status is NavStatus.DRIVING:
            self._blocked_since = blocked_since
            cmd = self._blocked(pose, now)
            if self.status is not NavStatus.RECOVERING or monitor.allows(pose, cmd, velocity):
                return cmd
        if self.status is NavStatus.RECOVERING:
            self.recovery.end_move()
        return Twist2D(0.0, 0.0)

    def _tick(self, pose: Pose2D, velocity: Twist2D, now: float) -> Twist2D:
        if self.goal is None or self.status in (NavStatus.ARRIVED, NavStatus.FAILED, NavStatus.IDLE):
            return Twist2D(0.0, 0.0)
        if self.arrived(pose):
            self.status = NavStatus.ARRIVED
            return Twist2D(0.0, 0.0)
        dt = self.cfg.control_period
        if self.status is NavStatus.DRIVING and self._stuck(pose, now):
            if self._close_enough(pose):
                return self._arrive()
            return self._recover(pose, now, "stuck")
        if self.status is NavStatus.RECOVERING:
            cmd = self.recovery.command(self, pose, now)
            if cmd is not None:
                return cmd
            self.status = NavStatus.DRIVING
            self._progress_ref = (pose, now)
            if not self._plan(pose, now):
                return self._recover(pose, now, "plan")
        g = self.goal.target.pose
        if self.goal.face and math.hypot(pose.x - g.x, pose.y - g.y) <= self.goal.tolerance:
            # there but not facing the goal's heading: turn on the spot (RPP's rotate to goal heading;
            # the controller would aim at the path's end, a point a centimetre or two away)
            cmd = self._turn_to(pose, g.theta, velocity)
            if self.turn_allowed(pose, cmd, wrap_angle(g.theta - pose.theta), now):
                self._blocked_since = None
                return cmd
            # the turn would sweep into an obstacle (the other robot, standing where the approach
            # was free when planned): blocked, as on the path, so a recovery follows
            return self._blocked(pose, now)
        if now - self._last_plan >= self.cfg.replan_period and not self._plan(pose, now):
            return self._recover(pose, now, "plan")
        result = self.controller.compute(pose, velocity, dt)
        if result.status is ControlStatus.GOAL_REACHED and self._stops_short:
            self._stops_short = False  # at the shortened plan's end, not there yet: the whole plan
            self.controller.set_plan(self.path)
            result = self.controller.compute(pose, velocity, dt)
        if result.status is ControlStatus.GOAL_REACHED:
            # at the path's end but not within tolerance (a substitute goal): as close as it gets
            self.status = NavStatus.FAILED
            self.failure = "goal not reachable within tolerance"
            return Twist2D(0.0, 0.0)
        cmd = result.cmd
        if result.status is not ControlStatus.BLOCKED and self.opponent_guard is not None:
            cmd = self._keep_off_opponent(pose, cmd, now)
        if result.status is ControlStatus.BLOCKED or cmd is None:
            return self._blocked(pose, now)
        self._blocked_since = None
        return cmd

    def _evading(self, pose: Pose2D, now: float) -> None:
        """A period of flight: a recovery under way ends, and the path is planned again afterwards
        from wherever the robot got to (progress counted from there)."""
        if self.status is NavStatus.RECOVERING:
            self.recovery.interrupt(pose, now)
            self.status = NavStatus.DRIVING
        self._progress_ref = (pose, now)
        self._blocked_since = None
        self._last_plan = -math.inf

    def _blocked(self, pose: Pose2D, now: float) -> Twist2D:
        """The way on is blocked this period: stand, and recover once it has been for blocked_patience."""
        if self._blocked_since is None:
            self._blocked_since = now
        if now - self._blocked_since >= self.cfg.blocked_patience:
            if self._close_enough(pose):
                return self._arrive()
            return self._recover(pose, now, "blocked")
        return Twist2D(0.0, 0.0)

    def _close_enough(self, pose: Pose2D) -> bool:
        """Whether a robot that makes no progress here counts as arrived: within the goal's
        ``stall_tolerance`` (a goal without one never does)."""
        g = self.goal
        if g is None or g.stall_tolerance <= 0.0:
            return False
        p = g.target.pose
        return math.hypot(pose.x - p.x, pose.y - p.y) <= g.stall_tolerance

    def _arrive(self) -> Twist2D:
        self._blocked_since = None
        self.status = NavStatus.ARRIVED
        return Twist2D(0.0, 0.0)

    def turn_allowed(self, pose: Pose2D, cmd: Twist2D, angle: float, now: float) -> bool:
        """Whether a turn in place at ``cmd`` with ``angle`` [rad] left to turn may go on this period:
        it sweeps no lethal cell of the costmap (the controller's :meth:`turn_collides`), the
        collision monitor allows it and, while the opponent moves, so does the opponent guard."""
        if self.controller.turn_collides(pose, cmd.omega, angle) or not self.monitor_allows(pose, cmd):
            return False
        guard = self.opponent_guard
        return guard is None or not guard.moving() or guard.allows_command(pose, cmd, now)

    def _keep_off_opponent(self, pose: Pose2D, cmd: Twist2D, now: float) -> Twist2D | None:
        """The controller's command, or the same arc slower (a half, a quarter), the first the
        opponent guard allows over its horizon (a time to contact); None when none is (the path
        counts as blocked: the robot stops, and recovers if it stays so). Only against an
        opponent that moves (:meth:`OpponentGuard.moving`): the controller's own check keeps off
        one that stands, as the costmap shows it (checking its turns in place against a standing
        opponent too cost a third of the score against the blocking opponent)."""
        guard = self.opponent_guard
        if not guard.moving():
            return cmd
        for scale in (1.0, 0.5, 0.25):
            scaled = cmd if scale == 1.0 else Twist2D(cmd.v * scale, cmd.omega * scale)
            if guard.allows_command(pose, scaled, now):
                return scaled
        return None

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

    def _turn_to(self, pose: Pose2D, yaw: float, velocity: Twist2D) -> Twist2D:
        """Turn on the spot towards ``yaw`` as the controller's rotate-to-heading turns: at up to
        rotate_to_heading_angular_vel, slowing so as to stop there at max_angular_accel."""
        err = wrap_angle(yaw - pose.theta)
        c = self.nav.controller
        target = math.copysign(min(c.rotate_to_heading_angular_vel, math.sqrt(2.0 * c.max_angular_accel * abs(err))), err)
        step = c.max_angular_accel * self.cfg.control_period
        return Twist2D(0.0, min(max(target, velocity.omega - step), velocity.omega + step))

    _CAUSES = {"plan": None, "blocked": "blocked: the path ahead would collide",
               "stuck": "stuck: no progress"}

    def _recover(self, pose: Pose2D, now: float, cause: str) -> Twist2D:
        """Start the next recovery (``cause``: plan, blocked, stuck) and return its first command;
        a recovery that acted at once (cleared the costmap) is followed by a replan at once. When
        the recovery gives up, the goal fails with the reason."""
        self._blocked_since = None
        if self._CAUSES[cause] is not None:
            self.failure = self._CAUSES[cause]
        while self.recovery.begin(self, pose, now, cause):
            self.status = NavStatus.RECOVERING
            cmd = self.recovery.command(self, pose, now)
            if cmd is not None:
                return cmd
            self.status = NavStatus.DRIVING
            self._progress_ref = (pose, now)
            if self._plan(pose, now):
                return Twist2D(0.0, 0.0)
            cause = "plan"
        self.failure = self.recovery.give_up(self.failure)
        return self._fail()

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
