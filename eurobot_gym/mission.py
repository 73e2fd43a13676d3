"""One robot's mission stack: sensors, localizer, world model, navigator, and its option executor.

This is the seed's task manager's execution half (send_goal,
check_goal_reached, trigger_manipulation) over the whole stack. It knows
nothing of Gymnasium: the env turns actions into :class:`Option` s and
reads the results. A :class:`MissionSimulation` is one team's robot on a
:class:`~eurobot_gym.world.physics.TableWorld` that a
:class:`~eurobot_gym.match.Match` owns and ticks (with the other team's
robot: a second stack, or the scripted opponent driver). An option is a
generator (:meth:`MissionSimulation.option_steps`) that yields the robot's
velocity command for each control period and returns its report, so the
match can run two robots' options side by side. One control period
(:meth:`eurobot_gym.match.Match.tick`):

1. each robot's navigator turns its estimated pose into a velocity command
   (first team first; the scripted opponent driver chooses after them);
2. the world advances by one control period at its physics rate;
3. for each robot: odometry is read every period, the LiDAR and the camera
   at their rates; the localizer takes odometry and scan; the obstacle
   layer takes the scan; the world model takes the camera's detections at
   the estimated pose.

Each period ends, once every robot has sensed, by handing each robot's
:class:`~eurobot_gym.messages.TickMessages` of that period (odometry, scan,
estimate, detections, manipulation, plan, true pose) to every callable in
its :attr:`MissionSimulation.tick_observers` (the seam a ROS 2 bag recorder
plugs into; the match calls :meth:`MissionSimulation.notify_tick_observers`).
Observers only read: an episode is the same with and without them; with
none registered, no record is built.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numba
import numpy as np

from nav_core.geometry import Pose2D, Twist2D
from nav_core.laser import LaserScan, LikelihoodField

from . import rules
from .config import EnvConfig
from .localizers import GroundTruthLocalizer, Localizer, ParticleFilterLocalizer, SlamLocalizer
from .messages import CrateManipulation, ManipulationCommand, PoseStamped, TickMessages
from .navigator import Drive, NavGoal, Navigator, NavStatus, approach_direction, approach_pose
from .faults import FaultInjector
from .rules import Team
from .scoring import crate_pantry
from .table_map import table_occupancy_grid
from .world.physics import ContactKind, TableWorld
from .world.sensors import Camera, Lidar, WheelOdometry
from .world_model import WorldModel, in_scoring_zone

if TYPE_CHECKING:
    from .match import Match

__all__ = ["OptionKind", "Option", "OptionOutcome", "OptionReport", "OptionSteps", "MissionSimulation"]


class OptionKind(enum.Enum):
    """The high-level choices of the task manager."""

    FETCH = "fetch"  # drive to a known crate and PICK it
    DELIVER = "deliver"  # drive to a pantry and PLACE one carried crate
    DELIVER_NEST = "deliver_nest"  # PLACE one carried crate in our nest
    PARK = "park"  # go to our nest and stay there until the end of the match
    SCAN = "scan"  # turn in place to look around


@dataclass(frozen=True)
class Option:
    """A chosen option; ``target`` is the world-model crate id (FETCH) or the pantry id (DELIVER)."""

    kind: OptionKind
    target: int = -1


class OptionOutcome(enum.Enum):
    """How an option ended."""

    REACHED = "reached"
    FAILED = "failed"
    TIMEOUT = "timeout"
    INVALID = "invalid"


@dataclass
class OptionReport:
    """What an option did: outcome, sim time taken [s], why, the manipulation sent, and the
    navigator's recovery behaviours that ran during it (by name, in order)."""

    outcome: OptionOutcome
    duration: float
    reason: str = ""
    manipulation: CrateManipulation | None = None
    recoveries: tuple[str, ...] = ()


# an option being executed: yields a velocity command per control period, returns the report
OptionSteps = Generator[Twist2D, None, OptionReport]


@dataclass
class MissionStats:
    """Counters over a match, for info and evaluation."""

    crates_delivered: int = 0
    options: int = 0
    options_failed: int = 0
    invalid_actions: int = 0
    recoveries: dict[str, int] = field(default_factory=dict)  # recovery behaviour name -> runs
    localization_errors: list[float] = field(default_factory=list)
    trajectory: list[tuple[float, float]] = field(default_factory=list)


@numba.njit(cache=True)
def _moved_and_centre(corners, last, tolerance):
    """Whether a corner of the (4, 2) footprint moved more than ``tolerance`` [m] in x or y from
    ``last``, and the corners' mean (summed in numpy's order)."""
    moved = False
    for k in range(corners.shape[0]):
        if abs(corners[k, 0] - last[k, 0]) > tolerance or abs(corners[k, 1] - last[k, 1]) > tolerance:
            moved = True
    cx = (((corners[0, 0] + corners[1, 0]) + corners[2, 0]) + corners[3, 0]) / 4
    cy = (((corners[0, 1] + corners[1, 1]) + corners[2, 1]) + corners[3, 1]) / 4
    return moved, cx, cy


_OPPONENT_SPAN = 0.45
"""What the LiDAR sees of the opponent lies within this [m] of any point of it (the diagonal of
its 0.3 m square body, and a little)."""


def _opponent_points(points: np.ndarray) -> np.ndarray:
    """Of the scan's points off the static map (N, 2) [m], those of the opponent: the points within
    :data:`_OPPONENT_SPAN` of the one with the most such neighbours (the first of equals, in scan
    order); the array itself when that is all of them (spurious returns, mixed pixels elsewhere
    are left out)."""
    if len(points) < 2:
        return points
    k, count = _densest_point_k(points, _OPPONENT_SPAN * _OPPONENT_SPAN)
    if count == len(points):
        return points
    dx, dy = points[:, 0] - points[k, 0], points[:, 1] - points[k, 1]
    return points[dx * dx + dy * dy <= _OPPONENT_SPAN * _OPPONENT_SPAN]


@numba.njit(cache=True)
def _densest_point_k(points, r2):
    """The index of the point (N, 2) with the most points (itself included) within squared
    distance ``r2`` (the first of equals) and that count."""
    n = points.shape[0]
    best, best_count = 0, -1
    for i in range(n):
        count = 0
        for j in range(n):
            dx = points[i, 0] - points[j, 0]
            dy = points[i, 1] - points[j, 1]
            if dx * dx + dy * dy <= r2:
                count += 1
        if count > best_count:
            best, best_count = i, count
    return best, best_count


@functools.cache
def _static_field() -> LikelihoodField:
    """Distances to the table's static map (read only, shared): what the LiDAR hits off it is the opponent."""
    field = LikelihoodField(table_occupancy_grid(0.02, margin=0.1), max_distance=0.3)
    field.distance.flags.writeable = False
    return field


class MissionSimulation:
    """One team's robot in a match: its sensors, localizer, world model, navigator and option executor.

    Built by a :class:`~eurobot_gym.match.Match`, which owns ``world`` and
    ticks it. ``rngs``: five Generators spawned from the env's np_random,
    for the LiDAR, the camera, the odometry, the localizer and the fault
    injector, so each draws an independent stream. The robot looks around
    its nest once when built (before the first decision).
    """

    def __init__(self, config: EnvConfig, team: Team, world: TableWorld, rngs: Sequence[np.random.Generator],
                 match: Match) -> None:
        self.config = config
        self.team = team
        self.match = match
        lidar_rng, camera_rng, odom_rng, loc_rng, fault_rng = rngs
        self.world = world
        s = config.sensors
        self.lidar = Lidar(s.lidar, lidar_rng)
        self.camera = Camera(s.camera, camera_rng)
        start = self.world.robot_pose(self.team)
        self.odometry = WheelOdometry(s.odometry, config.world.robot.wheel_base, odom_rng, start)
        self.localizer = self._make_localizer(start, loc_rng)
        self._true_localizer = isinstance(self.localizer, GroundTruthLocalizer)
        tm = config.task_manager
        self.world_model = WorldModel(self.team, tm.crate_association, tm.association_gate,
                                      camera=s.camera, robot=config.world.robot,
                                      steal_from_pantries=tm.steal_from_pantries)
        self.navigator = Navigator(config.nav, config.executor, lidar_obstacles=config.obstacles == "lidar",
                                   recovery=config.executor.recovery)
        self.faults = FaultInjector(config.faults, fault_rng)
        self.stats = MissionStats()
        self._option_recoveries: list[str] = []  # the recovery behaviours run during the current option
        self._dt = config.executor.control_period
        self._sense_while_parked = config.executor.sense_while_parked
        self._scan_period = 1.0 / s.lidar.rate
        self._camera_period = 1.0 / s.camera.rate
        self._next_scan = 0.0
        self._next_camera = 0.0
        self.last_scan: LaserScan | None = None
        # the LiDAR matters only to a localizer or the obstacle layer (and to pictures)
        self._known_opponent: np.ndarray | None = None  # the footprint last marked
        self._needs_scans = config.localization != "ground_truth" or config.obstacles == "lidar"
        # called after every control period (the match calls it); with a hook, the LiDAR always scans
        self.frame_hook: Callable[[], None] | None = None
        # called with each control period's TickMessages (after sensing); see tick_messages()
        self.tick_observers: list[Callable[[TickMessages], None]] = []
        self._tick_scan: LaserScan | None = None  # this period's sweep, the camera's frame, the request sent
        self._tick_detections: tuple | None = None
        self._tick_manipulation: CrateManipulation | None = None
        self._estimate_of: Localizer | None = None  # the localizer _estimate came from, after its last update
        self._deliverable_key: tuple | None = None  # can_deliver_to's answers, for the state of this key
        self._deliverable: dict[int, bool] = {}
        self._deliverable_keepouts: dict[int | None, np.ndarray] = {}  # the keep-out layers asked with
        self._estimate = start
        self.parked = False
        self._robot_contacts = 0  # the contact sensor: robot-robot contacts felt so far
        self._carried_map: dict[int, int] = {}  # world-model crate id -> world crate id, in the gripper
        # pantry id -> approach directions from which a PLACE found no free spot: not tried again
        self.failed_approaches: dict[int, set[int]] = {}
        self.sense()  # the robot looks around its nest before the first decision

    def _make_localizer(self, start: Pose2D, rng: np.random.Generator) -> Localizer:
        kind = self.config.localization
        if kind == "ground_truth":
            return GroundTruthLocalizer(self.world, self.team)
        if kind == "slam":
            return SlamLocalizer(self.config.nav.slam, start)
        return ParticleFilterLocalizer(self.config.nav.amcl, start, rng)

    # --- the clock ---
    @property
    def time(self) -> float:
        """The match clock [s]."""
        return self.world.time

    @property
    def time_left(self) -> float:
        """Match time left [s]."""
        return max(0.0, rules.MATCH_DURATION - self.world.time)

    @property
    def over(self) -> bool:
        """Whether the match clock has run out."""
        return self.world.time >= rules.MATCH_DURATION - 1e-9

    def estimate(self) -> Pose2D:
        """The robot's estimated pose (map frame)."""
        if self._estimate_of is self.localizer:  # nothing moved since the localizer's last update
            return self._estimate
        return self.localizer.estimate.pose

    def tick(self, cmd: Twist2D) -> None:
        """One control period of the match with this robot's base commanded ``cmd`` (see
        :meth:`eurobot_gym.match.Match.tick`; another robot keeps its command)."""
        self.match.tick({self.team: cmd})

    def notify_tick_observers(self) -> None:
        """Hand this control period's :meth:`tick_messages` to every tick observer (the match calls
        it after every robot has sensed, only when ``tick_observers`` is not empty)."""
        messages = self.tick_messages()
        for observer in self.tick_observers:
            observer(messages)

    def tick_messages(self) -> TickMessages:
        """The topics' messages of the latest control period (after the last sensing), as
        :attr:`tick_observers` get them; read-only (the localizer's estimate is its cached one)."""
        seen = self._tick_detections
        crates, pantries = (None, None) if seen is None else (tuple(seen[0]), tuple(seen[1]))
        path = self.navigator.path
        return TickMessages(self.world.time, self._odometry_reading, self._tick_scan, self.localizer.estimate,
                            crates, pantries, self._tick_manipulation, None if path is None else path.poses,
                            self.world.robot_pose(self.team))

    def sense(self) -> None:
        """Read this robot's sensors after a control period (the match calls it) and update its
        localizer, obstacle layer and world model."""
        w = self.world
        now = w.time
        if self.faults.kidnap_due(now):
            self._kidnap()
        true_pose = w.robot_pose(self.team)
        if self.parked and not self._sense_while_parked:
            # parked for the rest of the match: nothing it senses could change a decision
            self._tick_scan = self._tick_detections = None
            if self._true_localizer:  # its estimate is the true pose, whatever it senses
                self._estimate = true_pose
            self._log_pose(self._estimate, true_pose)
            return
        odom = self._odometry_reading = self.odometry.update(true_pose, now, self.faults.wheel_scale(now, self._dt))
        scan = None
        if now >= self._next_scan - 1e-9:
            self._next_scan += self._scan_period
            if self._needs_scans or self.frame_hook is not None:
                scan = self.faults.scan(self.lidar.scan(w, self.team))
                if scan is not None:
                    self.last_scan = scan
            if self.config.obstacles == "truth":
                self._track_known_opponent(now)
        self.localizer.update(odom, scan)
        self._tick_scan = scan
        self._tick_detections = None
        # the ground truth's estimate is the true pose itself (its covariance is built when asked)
        est = self._estimate = true_pose if self._true_localizer else self.localizer.estimate.pose
        self._estimate_of = self.localizer
        if scan is not None and self.config.obstacles == "lidar":
            self.navigator.update_obstacles(est, scan)
            self._spot_opponent(est, scan, now)
        if now >= self._next_camera - 1e-9:
            self._next_camera += self._camera_period
            crates, pantries = self.camera.detect(w, self.team)
            cam = self.config.sensors.camera
            crates = self.faults.detections(crates, cam.fov, cam.max_range, cam.offset)
            self.world_model.add_pantry_detections(pantries, est, now)
            self.world_model.add_crate_detections(crates, est, now)
            self._tick_detections = (crates, pantries)
        self._log_pose(est, true_pose)

    def _log_pose(self, est: Pose2D, true_pose: Pose2D) -> None:
        """This period's localization error and true position, into the match statistics."""
        self.stats.localization_errors.append(math.hypot(est.x - true_pose.x, est.y - true_pose.y))
        self.stats.trajectory.append((true_pose.x, true_pose.y))

    def planned_path(self) -> np.ndarray | None:
        """Our navigator's current global plan, (N, 2) [m], if any."""
        return None if self.navigator.path is None else self.navigator.path.xy

    def _kidnap(self) -> None:
        """Carry the robot elsewhere without its odometry knowing (an injected fault)."""
        w = self.world
        costmap = self.navigator.costmap
        _, crate_xy, _ = w.crate_positions()
        opp = w.robot_pose(self.team.opponent)

        def free(x: float, y: float) -> bool:
            if costmap.cost_at(x, y) >= costmap.circumscribed_cost or math.hypot(x - opp.x, y - opp.y) < 0.5:
                return False
            return len(crate_xy) == 0 or float(np.min(np.hypot(crate_xy[:, 0] - x, crate_xy[:, 1] - y))) > 0.25

        target = self.faults.kidnap_target(w.robot_pose(self.team), free)
        w.teleport(self.team, target)
        self.odometry.skip_to(target)
        self.faults.kidnapped_at.append(w.time)

    def _track_known_opponent(self, now: float) -> None:
        """The fast variant: the opponent's true footprint is the obstacle, and it is always seen."""
        opp = self.world.robot_footprint(self.team.opponent)
        last = self._known_opponent
        moved, cx, cy = _moved_and_centre(opp, opp if last is None else last, 0.005)
        if moved or last is None:
            self.navigator.set_known_obstacle(opp)  # re-mark only when it moved
            self._known_opponent = opp  # read-only: the world hands out a new array each step
        self.world_model.observe_opponent(cx, cy, now)
        self.navigator.note_opponent(cx, cy, now)

    def _spot_opponent(self, est: Pose2D, scan: LaserScan, now: float) -> None:
        """The opponent is what the scan hits off the static map: centre of those points, the
        densest cluster of them (:func:`_opponent_points`: a stray return is left out)."""
        pts = scan.points_map(est)
        off_map = _opponent_points(pts[_static_field().distance_at(pts) > 0.06]) if len(pts) else pts
        if len(off_map) < 4:
            self.navigator.note_obstacle_points(None)
            return
        self.navigator.note_obstacle_points(off_map)  # the collision monitor's points
        centre = off_map.mean(axis=0)
        away = centre - (est.x, est.y)
        n = float(np.hypot(*away))
        if n > 1e-6:  # the box's centre lies behind the faces the LiDAR sees
            centre = centre + away / n * 0.1
        self.world_model.observe_opponent(float(centre[0]), float(centre[1]), now)
        self.navigator.note_opponent(float(centre[0]), float(centre[1]), now)

    # --- options ---
    def run(self, option: Option) -> OptionReport:
        """Execute one option until it ends (done, failed, timeout or match over).

        The other robot goes on meanwhile as its match drives it (see
        :meth:`eurobot_gym.match.Match.finish`).
        """
        match = self.match
        match.start_option(self.team, option)
        return match.finish(self.team)

    def waste_time(self, seconds: float, reason: str) -> OptionReport:
        """An invalid action: stand still for ``seconds`` of sim time."""
        match = self.match
        match.start_wait(self.team, seconds, reason)
        return match.finish(self.team)

    def __reduce_ex__(self, protocol: object) -> object:
        # while an option runs, the match is copied by replaying it: this robot is then the replay's
        if self.match.option_running():
            return (_stack_of, (self.match, self.team))
        return super().__reduce_ex__(protocol)

    def option_steps(self, option: Option) -> OptionSteps:
        """The option as a generator: it yields this robot's velocity command for each control
        period (the match ticks the world between two yields) and returns its report."""
        t0 = self.world.time
        self.stats.options += 1
        self._option_recoveries = []
        if self.parked and option.kind is not OptionKind.PARK:
            self.parked = False
        handler = {
            OptionKind.FETCH: self._fetch,
            OptionKind.DELIVER: self._deliver,
            OptionKind.DELIVER_NEST: self._deliver_nest,
            OptionKind.PARK: self._park,
            OptionKind.SCAN: self._scan,
        }[option.kind]
        self._protect_placed_crates(
            except_pantry=option.target if option.kind is OptionKind.DELIVER else None,
            except_nest=option.kind in (OptionKind.DELIVER_NEST, OptionKind.PARK),
        )
        report = yield from handler(option)
        if report.outcome is OptionOutcome.FAILED:
            # deciding that a goal cannot be reached takes a moment too (and keeps a
            # policy that retries the impossible from spinning through its decisions)
            yield from self._hold(t0 + self.config.executor.failure_time)
        report.duration = self.world.time - t0
        report.recoveries = tuple(self._option_recoveries)
        for name in report.recoveries:
            self.stats.recoveries[name] = self.stats.recoveries.get(name, 0) + 1
        if report.outcome in (OptionOutcome.FAILED, OptionOutcome.TIMEOUT):
            self.stats.options_failed += 1
        return report

    def invalid_steps(self, seconds: float, reason: str) -> OptionSteps:
        """An invalid action as a generator (as :meth:`option_steps`): stand still for ``seconds`` of sim time."""
        t0 = self.world.time
        self.stats.invalid_actions += 1
        yield from self._hold(t0 + seconds)
        return OptionReport(OptionOutcome.INVALID, self.world.time - t0, reason)

    def _hold(self, until: float, cmd: Twist2D = Twist2D(0.0, 0.0)) -> Generator[Twist2D, None, None]:
        """Keep commanding ``cmd`` until ``until`` [s] of match time (never past the match's end)."""
        end = min(rules.MATCH_DURATION, until)
        while self.world.time < end - 1e-9:
            yield cmd

    def _drive(self, goal: NavGoal) -> Generator[Twist2D, None, OptionReport | None]:
        """Navigate to ``goal``; None on arrival, else the failure/timeout report."""
        try:
            return (yield from self._navigate(goal))
        finally:  # the recoveries the navigator ran for this goal, however it ended
            self._option_recoveries.extend(self.navigator.recoveries)

    def _navigate(self, goal: NavGoal) -> Generator[Twist2D, None, OptionReport | None]:
        nav = self.navigator
        nav.start(goal, self.estimate(), self.world.time)
        deadline = self.world.time + self.config.executor.option_timeout
        while nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING):
            if self.over:
                nav.cancel()
                return OptionReport(OptionOutcome.TIMEOUT, 0.0, "match over")
            if self.world.time >= deadline:
                nav.cancel()
                return OptionReport(OptionOutcome.TIMEOUT, 0.0, "option timeout")
            contacts = self.world.contacts[ContactKind.ROBOT_ROBOT]
            if contacts != self._robot_contacts:  # the opponent touched the robot
                self._robot_contacts = contacts
                nav.note_contact()
            cmd = nav.tick(self.estimate(), self.odometry_twist(), self.world.time)
            if nav.status is NavStatus.ARRIVED:
                break
            yield cmd
        if nav.status is NavStatus.FAILED:
            reason = nav.failure or "navigation failed"
            nav.cancel()
            yield Twist2D(0.0, 0.0)  # a failed plan still costs a control period
            return OptionReport(OptionOutcome.FAILED, 0.0, reason)
        nav.cancel()
        return None

    def odometry_twist(self) -> Twist2D:
        """The latest odometry twist (body frame)."""
        return self.odometry.twist

    def _wait_gripper(self) -> Generator[Twist2D, None, None]:
        while self.world.is_busy(self.team) and not self.over:
            yield Twist2D(0.0, 0.0)

    def _fetch(self, option: Option) -> OptionSteps:
        crate = self.world_model.crate(option.target)
        if crate is None:
            return OptionReport(OptionOutcome.FAILED, 0.0, f"crate {option.target} unknown")
        tm = self.config.task_manager
        reach = self.config.world.gripper.reach
        # stop short of the crate, within reach (0.25 m): a 0.30 m robot's front touches a crate lying
        # across its way at 0.175 m and one lying along it at 0.225 m, and pushes it on while it
        # brakes; 0.215 m (less the braking) touches few, and leaves the camera's position error room
        tolerance = min(tm.goal_threshold, 0.86 * reach)
        # pushing a crate that does not give way (against a wall), within reach: take it from there
        stall = max(tolerance, reach - 0.01) if self.config.executor.pick_when_stalled else 0.0
        goal = NavGoal(PoseStamped(Pose2D(crate.x, crate.y), self.world.time), tolerance, stall_tolerance=stall)
        failed = yield from self._drive(goal)
        if failed is not None:
            if failed.reason != "match over":  # unreachable or too slow: do not offer it again for a while
                self.world_model.forget(crate.id, self.world.time, self.config.executor.unreachable_memory)
            return failed
        request = CrateManipulation(crate.id, ManipulationCommand.PICK)
        target = self._crate_to_grab(crate.x, crate.y)
        if target is None:
            self.world_model.forget(crate.id, self.world.time, self.config.executor.unreachable_memory)
            yield Twist2D(0.0, 0.0)
            return OptionReport(OptionOutcome.FAILED, 0.0, "no crate within reach", request)
        self._tick_manipulation = request
        result = self.world.manipulate(self.team, CrateManipulation(target, ManipulationCommand.PICK))
        if not result.accepted:
            yield Twist2D(0.0, 0.0)
            return OptionReport(OptionOutcome.FAILED, 0.0, result.reason, request)
        self.world_model.mark_picked(crate.id)
        self._carried_map[crate.id] = target
        yield from self._wait_gripper()
        return OptionReport(OptionOutcome.REACHED, 0.0, "picked", request)

    def _crate_to_grab(self, x: float, y: float, tolerance: float = 0.12) -> int | None:
        """World id of the crate the gripper grabs when aimed at the believed crate (x, y) [m].

        Among the crates within reach of the robot, the one nearest to where
        the robot believes its target is, if that is within ``tolerance`` [m]
        of the belief: the gripper does not grab a crate it was not aimed at
        (a crate it just placed, say).
        """
        ids, xy, colours = self.world.crate_positions()
        if len(ids) == 0:
            return None
        p = self.world.robot_pose(self.team)
        reach = np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y) <= self.config.world.gripper.reach
        # nor one already scoring in a pantry or our nest; one of theirs in a pantry only when stealing one
        # (aimed at a crate believed in a pantry: a fetch of a loose crate never takes one out of a pantry)
        steal = self.world_model.steal_from_pantries and crate_pantry(x, y) is not None
        reach &= np.array([not in_scoring_zone(float(cx), float(cy), self.team)
                           or (steal and colour is not self.team and crate_pantry(float(cx), float(cy)) is not None)
                           for (cx, cy), colour in zip(xy, colours)], dtype=bool)
        if not reach.any():
            return None
        d = np.where(reach, np.hypot(xy[:, 0] - x, xy[:, 1] - y), np.inf)
        k = int(np.argmin(d))
        return int(ids[k]) if d[k] <= tolerance else None

    def _protect_placed_crates(self, except_pantry: int | None = None, except_nest: bool = False) -> None:
        """Keep the navigator off the crates we placed (it would push them out of their zones)."""
        self.navigator.costmap.set_keepout(self._placed_crate_polygons(except_pantry, except_nest))

    def _placed_crate_polygons(self, except_pantry: int | None, except_nest: bool) -> list[np.ndarray]:
        polygons = []
        h = 0.5 * rules.CRATE_LENGTH
        for c in self.world_model.crates:
            if c.placed_in is None:
                continue
            if (except_pantry is not None and c.placed_in == except_pantry) or (except_nest and c.placed_in == -1):
                continue
            polygons.append(np.array([[c.x - h, c.y - h], [c.x + h, c.y - h], [c.x + h, c.y + h], [c.x - h, c.y + h]]))
        return polygons

    def can_deliver_to(self, pantry_id: int) -> bool:
        """Whether DELIVER to this pantry, chosen now, would find a free approach pose.

        The same question :meth:`_deliver` asks when the option starts (the
        keep-out layer then spares the crates already in that pantry), asked
        of the costmap without changing it; answers are kept until the clock
        moves.
        """
        pantry = self.world_model.pantries.get(pantry_id)
        if pantry is None:
            return False
        key = (self.world.time, self.stats.options, self.stats.invalid_actions)
        if self._deliverable_key != key:
            self._deliverable_key, self._deliverable, self._deliverable_keepouts = key, {}, {}
        known = self._deliverable.get(pantry_id)
        if known is None:
            costmap = self.navigator.costmap
            # the keep-out layer the option would set: our placed crates but those in this pantry
            spared = any(c.placed_in == pantry_id for c in self.world_model.crates)
            which = pantry_id if spared else None  # None: every placed crate, the same for all such pantries
            keepout = self._deliverable_keepouts.get(which)
            if keepout is None:
                keepout = np.zeros(costmap.shape, dtype=bool)
                for poly in self._placed_crate_polygons(pantry_id, False):
                    costmap.info.mark_polygon(keepout, poly)
                self._deliverable_keepouts[which] = keepout
            if np.array_equal(keepout, costmap.keepout_mask):  # the costmap has it already
                cost_at = costmap.cost_at
            else:
                def cost_at(x: float, y: float) -> int:
                    return costmap.cost_at_with_keepout(x, y, keepout)
            approach = approach_pose(costmap, (pantry.x, pantry.y), self.config.world.gripper.place_offset,
                                     self.estimate(), cost_at=cost_at, skip=self.failed_approaches.get(pantry_id, ()))
            known = self._deliverable[pantry_id] = approach is not None
        return known

    def _place(self, approach: Pose2D, pantry_id: int | None) -> OptionSteps:
        carried = self.world_model.carried()
        if not carried:
            return OptionReport(OptionOutcome.FAILED, 0.0, "carrying no crate")
        goal = NavGoal(PoseStamped(approach, self.world.time), 0.04, face=True, yaw_tolerance=0.12)
        failed = yield from self._drive(goal)
        if failed is not None:
            return failed
        belief = carried[0]
        world_id = self._carried_map.get(belief.id, -1)
        request = self._tick_manipulation = CrateManipulation(belief.id, ManipulationCommand.PLACE)
        result = self.world.manipulate(self.team, CrateManipulation(world_id, ManipulationCommand.PLACE))
        if not result.accepted:
            if pantry_id is not None and result.reason.startswith("no free spot"):
                # that side of the pantry is full: the next delivery there comes from another side
                self.failed_approaches.setdefault(pantry_id, set()).add(approach_direction(approach))
            yield Twist2D(0.0, 0.0)
            return OptionReport(OptionOutcome.FAILED, 0.0, result.reason, request)
        self._carried_map.pop(belief.id, None)
        est = self.estimate()
        offset = self.config.world.gripper.place_offset
        self.world_model.mark_placed(belief.id, pantry_id, est.x + offset * math.cos(est.theta),
                                     est.y + offset * math.sin(est.theta))
        self.stats.crates_delivered += 1
        yield from self._wait_gripper()
        yield from self._back_off()
        return OptionReport(OptionOutcome.REACHED, 0.0, "placed", request)

    def _back_off(self) -> Generator[Twist2D, None, None]:
        """Back away from the crate just placed by ``executor.place_backoff`` (where the costmap shows
        the way behind free; the move stops early when something turns up, the collision monitor
        refuses it or the robot stalls)."""
        cfg = self.config.executor
        if cfg.place_backoff <= 0.0:
            return
        move = Drive(-cfg.place_backoff, cfg.place_backoff_speed)
        while not self.over:
            pose = self.estimate()
            cmd = move.command(self.navigator, pose, self.world.time)
            if cmd is None or not self.navigator.monitor_allows(pose, cmd):
                break
            yield cmd

    def _deliver(self, option: Option) -> OptionSteps:
        pantry = self.world_model.pantries.get(option.target)
        if pantry is None:
            return OptionReport(OptionOutcome.FAILED, 0.0, f"pantry {option.target} unknown")
        approach = approach_pose(self.navigator.costmap, (pantry.x, pantry.y),
                                 self.config.world.gripper.place_offset, self.estimate(),
                                 skip=self.failed_approaches.get(pantry.id, ()))
        if approach is None:
            return OptionReport(OptionOutcome.FAILED, 0.0, f"no free approach to pantry {pantry.id}")
        return (yield from self._place(approach, pantry.id))

    def _deliver_nest(self, option: Option) -> OptionSteps:
        nest = rules.NESTS[self.team]
        cx, _ = nest.centre
        offsets = (0.0, -0.16, 0.16)
        x = cx + offsets[(self.world_model.nest_crates // 4) % 3]
        y = nest.y_max - 0.05 - self.config.world.gripper.place_offset
        return (yield from self._place(Pose2D(x, y, math.pi / 2), None))

    def _park(self, option: Option) -> OptionSteps:
        nest = rules.NESTS[self.team]
        goal = NavGoal(PoseStamped(Pose2D(*nest.centre, -math.pi / 2), self.world.time), 0.04, face=True)
        if not self.parked:
            failed = yield from self._drive(goal)
            if failed is not None:
                return failed
            self.parked = True
        yield from self._hold(rules.MATCH_DURATION)
        return OptionReport(OptionOutcome.REACHED, 0.0, "parked")

    def _scan(self, option: Option) -> OptionSteps:
        """Turn in place ``scan_angle`` at ``scan_rate``, each period only while the rest of the
        turn (the forward check's horizon of it) keeps the footprint off the costmap's lethal cells
        and the collision monitor and the opponent guard allow it: a robot beside another no
        longer sweeps a corner into it. A blocked turn ends the scan as failed, with the angle
        turned in the reason."""
        cfg = self.config.executor
        nav = self.navigator
        cmd = Twist2D(0.0, cfg.scan_rate)
        t0 = self.world.time
        end = min(rules.MATCH_DURATION, t0 + cfg.scan_angle / cfg.scan_rate)
        while self.world.time < end - 1e-9:
            now = self.world.time
            if not nav.turn_allowed(self.estimate(), cmd, cmd.omega * (end - now), now):
                turned = math.degrees(cfg.scan_rate * (now - t0))
                return OptionReport(OptionOutcome.FAILED, 0.0,
                                    f"scan blocked after {turned:.0f} deg: the turn would sweep into an obstacle")
            yield cmd
        return OptionReport(OptionOutcome.REACHED, 0.0, "scanned")

    # --- reporting ---
    def collisions(self) -> int:
        """Contacts of our robot with the other robot and with the walls so far (the other robot's
        wall contacts are its own)."""
        return self.world.contacts[ContactKind.ROBOT_ROBOT] + self.world.wall_contacts[self.team]

    def localization_error(self) -> float:
        """Distance between the true and the estimated position now [m]."""
        t = self.world.robot_pose(self.team)
        e = self.estimate()
        return math.hypot(t.x - e.x, t.y - e.y)

    def scores(self) -> tuple[int, int]:
        """(ours, theirs) if the match ended now."""
        s = self.world.score()
        return s[self.team].total, s[self.team.opponent].total


def _stack_of(match: Match, team: Team) -> MissionSimulation:
    """``team``'s robot in ``match`` (how a robot is copied with a match that is replayed)."""
    return match.stacks[team]
