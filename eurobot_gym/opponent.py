"""The opponent: a scripted driver on ground truth, or a policy choosing options for a full robot stack.

Two kinds of opponent exist (``config.opponent``, see
:func:`resolve_opponent`):

* scripted ("greedy", "none"): a strategy is any callable
  ``strategy(view) -> DriveTask | None``: given what the opponent knows (an
  :class:`OpponentView`, ground truth is fine for it), it names where to
  drive and what to do there. :class:`OpponentDriver` plans with A* on the
  table costmap (with our robot's footprint as an obstacle), follows with
  regulated pure pursuit and, on arrival, asks the world's gripper for the
  task's manipulation. ``None`` as the strategy leaves it parked.
* a policy (:class:`OpponentPolicy`, anything with an SB3-style
  ``predict``): the opponent is then a second full robot stack of the same
  env variant (its own sensors, localizer, world model, navigator and option
  executor), whose options the policy chooses from its own observation and
  action mask (:class:`eurobot_gym.match.Match`). eurobot_gym does not
  build policies itself: a policy spec ("heuristic", "ppo:PATH", ...) is
  turned into one by the factory that :func:`register_policy_factory`
  installed (``import policies`` installs ``policies.make``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from nav_core.config import ConfigError
from nav_core.geometry import Pose2D, Twist2D
from nav_core.params import NavConfig

from . import rules
from .config import EnvConfig, ExecutorConfig
from .messages import CrateManipulation, ManipulationCommand, PoseStamped
from .mission import _moved_and_centre
from .navigator import NavGoal, Navigator, NavStatus, approach_pose
from .rules import Team
from .spaces import ActionLayout, ObservationLayout
from .world.physics import CrateState, TableWorld

__all__ = [
    "OpponentView",
    "DriveTask",
    "Strategy",
    "OpponentDriver",
    "greedy_strategy",
    "blocking_strategy",
    "ramming_strategy",
    "OpponentPolicy",
    "PolicyFactory",
    "AgentView",
    "SCRIPTED_OPPONENTS",
    "register_policy_factory",
    "resolve_opponent",
]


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
    other_path: np.ndarray | None = None  # the other robot's planned path (N, 2) [m], if known


@dataclass(frozen=True)
class DriveTask:
    """Drive to ``goal`` (within ``tolerance`` [m]), then perform ``manipulation`` if any.

    ``expires_after`` [s]: the task is dropped and the strategy asked again
    (a moving target); ``ignore_other``: our robot is not an obstacle to it.
    """

    goal: Pose2D
    manipulation: CrateManipulation | None = None
    tolerance: float = 0.2
    expires_after: float | None = None  # ask the strategy again after this long [s]
    ignore_other: bool = False  # plan straight through the other robot (a rammer)


Strategy = Callable[[OpponentView], "DriveTask | None"]


def greedy_strategy(view: OpponentView, max_crates_per_pantry: int = 3) -> DriveTask | None:
    """The seed's greedy task manager on ground truth: the nearest free crate while the
    gripper has room, else the nearest pantry holding fewer than ``max_crates_per_pantry``
    crates; nothing to do means no task. Crates already in a pantry are not fetched."""
    here = (view.pose.x, view.pose.y)
    free = [c for c in view.crates if c.holder is None and not _in_any_pantry(c)]
    if free and len(view.carried) < view.capacity:
        crate = min(free, key=lambda c: math.hypot(c.x - here[0], c.y - here[1]))
        return DriveTask(Pose2D(crate.x, crate.y), CrateManipulation(crate.id, ManipulationCommand.PICK), 0.18)
    if view.carried:
        counts = {p.id: 0 for p in rules.PANTRIES}
        for c in view.crates:
            if c.holder is None:
                for p, rect in _PANTRY_RECTS:
                    if rect.contains(c.x, c.y):
                        counts[p.id] += 1
        room = [p for p in rules.PANTRIES if counts[p.id] < max_crates_per_pantry]
        if room:
            pantry = min(room, key=lambda p: math.dist(p.centre, here))
            return DriveTask(Pose2D(*pantry.centre), CrateManipulation(-1, ManipulationCommand.PLACE), 0.25)
    return None


def blocking_strategy(view: OpponentView, refresh: float = 2.0, ahead: float = 0.6) -> DriveTask | None:
    """A fault: park on the other robot's planned path, ``ahead`` [m] in front of it."""
    path = view.other_path
    if path is None or len(path) < 2:
        target = (view.other_pose.x, view.other_pose.y)
    else:
        d = np.hypot(path[:, 0] - view.other_pose.x, path[:, 1] - view.other_pose.y)
        seg = np.hypot(*np.diff(path, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(seg)))
        k = int(np.argmin(d))
        j = int(np.searchsorted(s, s[k] + ahead))
        target = tuple(path[min(j, len(path) - 1)])
    return DriveTask(Pose2D(*target), None, 0.1, expires_after=refresh)


def ramming_strategy(view: OpponentView, refresh: float = 1.0) -> DriveTask | None:
    """A fault: drive at the other robot, through it."""
    return DriveTask(Pose2D(view.other_pose.x, view.other_pose.y), None, 0.05, expires_after=refresh, ignore_other=True)


FOLLOW_RADIUS = 1.0
"""Centre distance [m] within which the scripted driver follows the other robot's footprint
between replans (two robots at cruise speed close less than this in a replan period)."""


def _no_path() -> None:
    return None


_PANTRY_RECTS = tuple((p, p.rect) for p in rules.PANTRIES)


_PANTRY_BOUNDS = tuple((r.x_min, r.y_min, r.x_max, r.y_max) for _, r in _PANTRY_RECTS)


def _in_any_pantry(crate: CrateState) -> bool:
    """Whether the crate lies in a pantry (edges included, Rect.contains written out)."""
    x, y = crate.x, crate.y
    for x0, y0, x1, y1 in _PANTRY_BOUNDS:
        if x0 <= x <= x1 and y0 <= y <= y1:
            return True
    return False


class OpponentDriver:
    """Runs the opponent: call :meth:`tick` once per control period before stepping the world.

    It uses the same :class:`~eurobot_gym.navigator.Navigator` as our robot,
    on its true pose, with our robot's true footprint as its obstacle; a
    PLACE task is driven to an approach pose facing the target, so the crate
    lands on it.
    """

    def __init__(
        self,
        world: TableWorld,
        team: Team,
        strategy: Strategy | None,
        nav: NavConfig | None = None,
        executor: ExecutorConfig | None = None,
    ) -> None:
        self.world = world
        self.team = team
        self.strategy = strategy
        self.nav = nav or NavConfig()
        self.executor = executor or ExecutorConfig()
        self.navigator = Navigator(self.nav, self.executor, lidar_obstacles=False)
        self.task: DriveTask | None = None
        self.other_path: Callable[[], np.ndarray | None] = _no_path
        self._deadline = math.inf
        self._expires = math.inf
        self._idle_until = -math.inf
        self._marked: np.ndarray | None = None  # the other robot's footprint as last marked
        self.tasks_done = 0
        self.tasks_failed = 0

    def _view(self) -> OpponentView:
        w = self.world
        return OpponentView(w.time, self.team, w.robot_pose(self.team), w.carried(self.team),
                            tuple(w.crates()), w.robot_pose(self.team.opponent), w.config.gripper.carry_capacity,
                            self.other_path())

    def _begin(self, task: DriveTask, pose: Pose2D) -> None:
        w = self.world
        self._mark_other(task)
        goal = NavGoal(PoseStamped(task.goal, w.time), task.tolerance)
        m = task.manipulation
        if m is not None and m.command is ManipulationCommand.PLACE:
            approach = approach_pose(self.navigator.costmap, (task.goal.x, task.goal.y),
                                     w.config.gripper.place_offset, pose)
            if approach is not None:
                goal = NavGoal(PoseStamped(approach, w.time), 0.04, face=True, yaw_tolerance=0.12)
        self.task = task
        self._deadline = w.time + self.executor.option_timeout
        self._expires = w.time + task.expires_after if task.expires_after is not None else math.inf
        self.navigator.start(goal, pose, w.time)

    def tick(self, dt: float) -> None:
        """Choose and send the opponent's velocity command for the next ``dt`` [s]."""
        w = self.world
        if self.strategy is None or w.is_busy(self.team) or w.time < self._idle_until:
            w.set_command(self.team, Twist2D(0.0, 0.0))
            return
        pose = w.robot_pose(self.team)
        if self.task is None:
            task = self.strategy(self._view())
            if task is None:
                self._idle_until = w.time + 0.5  # nothing to do: ask again in a moment
                w.set_command(self.team, Twist2D(0.0, 0.0))
                return
            self._begin(task, pose)
        if w.time >= self._expires:
            self._finish(failed=False)
            w.set_command(self.team, Twist2D(0.0, 0.0))
            return
        nav = self.navigator
        if nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING):
            if w.time - nav.last_plan_time >= self.executor.replan_period:
                self._mark_other(self.task)
            elif not self.task.ignore_other:
                self._follow_other()
            cmd = nav.tick(pose, w.robot_twist(self.team), w.time)
        else:
            cmd = Twist2D(0.0, 0.0)
        if nav.status is NavStatus.ARRIVED:
            self._arrive()
            cmd = Twist2D(0.0, 0.0)
        elif nav.status is NavStatus.FAILED or w.time > self._deadline:
            self._finish(failed=True)
            cmd = Twist2D(0.0, 0.0)
        w.set_command(self.team, cmd)

    def _mark_other(self, task: DriveTask) -> None:
        if task.ignore_other:
            self.navigator.forget_known_obstacle()
            self._marked = None
        else:
            self._marked = self.world.robot_footprint(self.team.opponent)
            self.navigator.set_known_obstacle(self._marked, self._other_velocity())

    def _other_velocity(self) -> tuple[float, float]:
        """The other robot's true velocity [m/s], map frame (for the collision monitor)."""
        other = self.team.opponent
        v = self.world.robot_twist(other)[0]
        theta = self.world.robot_pose(other).theta
        return v * math.cos(theta), v * math.sin(theta)

    def _follow_other(self) -> None:
        """Between replans, the other robot's footprint marked again once it has moved (a corner
        more than 5 mm) while it is within :data:`FOLLOW_RADIUS` of this one, as our robot's stack
        marks the opponent: the controller's check and the back-up see where it is, not where it
        was at the last plan (farther away, neither can reach it before the next plan)."""
        w = self.world
        me, other = w.robot_pose(self.team), w.robot_pose(self.team.opponent)
        if (me.x - other.x) ** 2 + (me.y - other.y) ** 2 > FOLLOW_RADIUS ** 2:
            return
        now = w.robot_footprint(self.team.opponent)
        last = self._marked
        if last is None or _moved_and_centre(now, last, 0.005)[0]:
            self._marked = now
            self.navigator.set_known_obstacle(now, self._other_velocity())
        else:
            self.navigator.set_obstacle_velocity(self._other_velocity())

    def _arrive(self) -> None:
        m = self.task.manipulation
        ok = True
        if m is not None:
            ok = self.world.manipulate(self.team, m).accepted
        self._finish(failed=not ok)

    def _finish(self, failed: bool) -> None:
        if failed:
            self.tasks_failed += 1
            self._idle_until = self.world.time + 0.5
        else:
            self.tasks_done += 1
        self.task = None
        self.navigator.cancel()


# --- a policy as the opponent ---

SCRIPTED_OPPONENTS = ("greedy", "none")  # config.opponent values that mean the scripted driver


@runtime_checkable
class OpponentPolicy(Protocol):
    """What plays a robot stack's options: an SB3-style ``predict`` (``policies.Policy`` has this shape).

    ``predict(observation, state=None, episode_start=None, deterministic=True,
    action_masks=None) -> (action, state)``, called with one observation (the
    env's observation of that team) and its action mask. Optionally
    ``seed(seed: int)``: the single-agent env calls it at every reset with a
    seed drawn from its np_random's spawned Generator, so a random opponent
    plays the same episode for the same seed.
    """

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True, action_masks: np.ndarray | None = None) -> tuple[np.ndarray, Any]: ...


@dataclass(frozen=True)
class AgentView:
    """One team's seat at the table, shaped like the env for policy builders (``unwrapped`` is itself).

    config: the env's config with ``world.team`` set to this team; layout and
    actions: the observation and action layouts; observation_space and
    action_space: the spaces (the same for both teams).
    """

    config: EnvConfig
    layout: ObservationLayout
    actions: ActionLayout
    observation_space: spaces.Box
    action_space: spaces.Discrete

    @classmethod
    def of(cls, config: EnvConfig, team: Team) -> AgentView:
        """The seat of ``team`` in a match configured by ``config``."""
        layout = ObservationLayout(config.task_manager.crate_slots, config.world.gripper.carry_capacity)
        actions = ActionLayout(config.task_manager.crate_slots)
        seat = replace(config, world=replace(config.world, team=team))
        return cls(seat, layout, actions, spaces.Box(-1.0, 1.0, shape=(layout.size,), dtype=np.float32),
                   spaces.Discrete(actions.n))

    @property
    def team(self) -> Team:
        return self.config.world.team

    @property
    def unwrapped(self) -> AgentView:
        return self


# spec, seat -> policy; raises ValueError (or OSError, ImportError) for a spec it cannot build
PolicyFactory = Callable[[str, AgentView], OpponentPolicy]
_factory: list[PolicyFactory] = []  # the one registered factory, if any


def register_policy_factory(factory: PolicyFactory) -> None:
    """Install the function that turns a policy spec into an :class:`OpponentPolicy` (the last one wins).

    The ``policies`` package installs ``policies.make`` when imported, so
    ``config={"opponent": "heuristic"}`` works once it is imported; eurobot_gym
    never imports it (the layering: policies -> eurobot_gym).
    """
    if not callable(factory):
        raise TypeError(f"a policy factory must be callable (got {type(factory).__name__})")
    _factory[:] = [factory]


def resolve_opponent(spec: str, seat: AgentView) -> OpponentPolicy | None:
    """The opponent policy ``config.opponent`` names, or None for a scripted opponent ("greedy", "none").

    Anything else is a policy spec for the registered factory
    (:func:`register_policy_factory`), built for ``seat`` (the opponent's
    team); a ``policy:`` prefix is dropped, so "policy:greedy" is the
    factory's "greedy" (the seed's task manager deciding on the second
    stack's belief) where plain "greedy" is the scripted driver. An unknown or unloadable spec, or a policy spec with no factory
    installed, is a ``ConfigError`` naming the key ``opponent``.
    """
    if spec in SCRIPTED_OPPONENTS:
        return None
    # "policy:greedy" is the seed's task manager as a policy on the second stack (plain "greedy" is the driver)
    name = spec.removeprefix("policy:")
    if not _factory:
        raise ConfigError("opponent", f"{spec!r} is neither {' nor '.join(map(repr, SCRIPTED_OPPONENTS))} nor a "
                                      f"policy that can be built here: policy opponents ('heuristic', 'planner', "
                                      f"'random', 'ppo:PATH', ...) are built by the policies package; import "
                                      f"policies first, or pass opponent_policy= to the env")
    try:
        policy = _factory[0](name, seat)
    except (ValueError, OSError, ImportError) as err:
        raise ConfigError("opponent", f"{spec!r} is neither a scripted opponent ('greedy', 'none') nor a policy "
                                      f"the factory builds: {err}") from None
    if not isinstance(policy, OpponentPolicy):
        raise ConfigError("opponent", f"{spec!r} built a {type(policy).__name__}, which has no predict()")
    return policy
