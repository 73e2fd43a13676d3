"""The opponent robot: its own navigator on ground truth, driven by a strategy from outside.

A strategy is any callable ``strategy(view) -> DriveTask | None``: given what
the opponent knows (an :class:`OpponentView`, ground truth is fine for it), it
names where to drive and what to do there. :class:`OpponentDriver` plans
with A* on the table costmap (with our robot's footprint as an obstacle),
follows with regulated pure pursuit and, on arrival, asks the world's gripper
for the task's manipulation. ``None`` as the strategy leaves it parked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from nav_core.control import ControlStatus, RegulatedPurePursuit
from nav_core.costmap import Costmap
from nav_core.geometry import Pose2D, Twist2D
from nav_core.params import NavConfig
from nav_core.planning import GridPlanner, PlanFailure

from . import rules
from .messages import CrateManipulation, ManipulationCommand
from .rules import Team
from .table_map import table_occupancy_grid
from .world.physics import CrateState, TableWorld

__all__ = ["OpponentView", "DriveTask", "Strategy", "OpponentDriver", "nearest_crate_strategy"]


@dataclass(frozen=True)
class OpponentView:
    """What the opponent's strategy sees (ground truth): clock [s], own state, crates, the other robot."""

    time: float
    team: Team
    pose: Pose2D
    carried: tuple[int, ...]
    crates: tuple[CrateState, ...]
    other_pose: Pose2D
    capacity: int


@dataclass(frozen=True)
class DriveTask:
    """Drive to ``goal`` (within ``tolerance`` [m]), then perform ``manipulation`` if any."""

    goal: Pose2D
    manipulation: CrateManipulation | None = None
    tolerance: float = 0.2


Strategy = Callable[[OpponentView], "DriveTask | None"]


def nearest_crate_strategy(view: OpponentView) -> DriveTask | None:
    """A simple scripted opponent: fetch the nearest free crate until carrying two (or
    none is left), then place them in the nearest pantry; head home for the last 12 s."""
    nest = rules.NESTS[view.team]
    if view.time > rules.MATCH_DURATION - 12.0:
        return DriveTask(Pose2D(*nest.centre), None, 0.1)
    free = [c for c in view.crates if c.holder is None and not _in_any_pantry(c)]
    if view.carried and (len(view.carried) >= min(2, view.capacity) or not free):
        pantry = min(rules.PANTRIES, key=lambda p: math.dist(p.centre, (view.pose.x, view.pose.y)))
        return DriveTask(Pose2D(*pantry.centre), CrateManipulation(-1, ManipulationCommand.PLACE), 0.25)
    if free:
        crate = min(free, key=lambda c: math.hypot(c.x - view.pose.x, c.y - view.pose.y))
        return DriveTask(Pose2D(crate.x, crate.y), CrateManipulation(crate.id, ManipulationCommand.PICK), 0.2)
    return None


def _in_any_pantry(crate: CrateState) -> bool:
    return any(p.rect.contains(crate.x, crate.y) for p in rules.PANTRIES)


class OpponentDriver:
    """Runs the opponent: call :meth:`tick` once per control period before stepping the world."""

    def __init__(
        self,
        world: TableWorld,
        team: Team,
        strategy: Strategy | None,
        nav: NavConfig | None = None,
        replan_period: float = 1.0,
    ) -> None:
        self.world = world
        self.team = team
        self.strategy = strategy
        self.nav = nav or NavConfig()
        self.costmap = Costmap(table_occupancy_grid(0.02), self.nav.costmap)
        self.planner = GridPlanner(self.costmap, self.nav.planner)
        # drive to the path's end; arrival is the task's own tolerance around its goal
        ctl = self.nav.controller
        self.controller = RegulatedPurePursuit(
            self.costmap, replace(ctl, goal_checker=replace(ctl.goal_checker, xy_goal_tolerance=0.03))
        )
        self.replan_period = replan_period
        self.task: DriveTask | None = None
        self._last_plan = -math.inf
        self._blocked_since: float | None = None
        self.tasks_done = 0
        self.tasks_failed = 0

    def _view(self) -> OpponentView:
        w = self.world
        return OpponentView(w.time, self.team, w.robot_pose(self.team), w.carried(self.team),
                            tuple(w.crates()), w.robot_pose(self.team.opponent), w.config.gripper.carry_capacity)

    def _replan(self, pose: Pose2D) -> bool:
        self.costmap.clear_obstacles()
        self.costmap.mark_polygon(self.world.robot_footprint(self.team.opponent))
        # a goal next to a border lies in the inflation: accept a cell within the task's tolerance
        self.planner.config = replace(
            self.nav.planner, goal_tolerance=max(self.nav.planner.goal_tolerance, self.task.tolerance)
        )
        path = self.planner.plan(pose, self.task.goal)
        self._last_plan = self.world.time
        if isinstance(path, PlanFailure):
            return False
        self.controller.set_plan(path)
        return True

    def tick(self, dt: float) -> None:
        """Choose and send the opponent's velocity command for the next ``dt`` [s]."""
        w = self.world
        if self.strategy is None or w.is_busy(self.team):
            w.set_command(self.team, Twist2D(0.0, 0.0))
            return
        pose = w.robot_pose(self.team)
        if self.task is None:
            self.task = self.strategy(self._view())
            if self.task is None or not self._replan(pose):
                self.task = None
                w.set_command(self.team, Twist2D(0.0, 0.0))
                return
        if math.hypot(pose.x - self.task.goal.x, pose.y - self.task.goal.y) <= self.task.tolerance:
            self._arrive()
            return
        if w.time - self._last_plan >= self.replan_period and not self._replan(pose):
            self._fail()
            return
        result = self.controller.compute(pose, w.robot_twist(self.team), dt)
        if result.status is ControlStatus.GOAL_REACHED:
            self._arrive()
            return
        if result.status is ControlStatus.BLOCKED:
            self._blocked_since = w.time if self._blocked_since is None else self._blocked_since
            if w.time - self._blocked_since > 2.0:
                self._fail()
                return
        else:
            self._blocked_since = None
        w.set_command(self.team, result.cmd)

    def _arrive(self) -> None:
        self.world.set_command(self.team, Twist2D(0.0, 0.0))
        if self.task.manipulation is not None:
            outcome = self.world.manipulate(self.team, self.task.manipulation)
            if outcome.accepted:
                self.tasks_done += 1
            else:
                self.tasks_failed += 1
        else:
            self.tasks_done += 1
        self.task = None
        self._blocked_since = None

    def _fail(self) -> None:
        self.world.set_command(self.team, Twist2D(0.0, 0.0))
        self.tasks_failed += 1
        self.task = None
        self._blocked_since = None
