"""The two-team match core: one table world, each team's robot, the clock, and how options interleave.

A :class:`Match` owns the :class:`~eurobot_gym.world.physics.TableWorld`
and, per team, either a full robot stack (a
:class:`~eurobot_gym.mission.MissionSimulation`: sensors, localizer, world
model, navigator, option executor) or, for the team that is not an agent,
the scripted :class:`~eurobot_gym.opponent.OpponentDriver`. Both Gymnasium
faces sit on it: :class:`~eurobot_gym.env.EurobotMissionEnv` (one agent; the
other team is the scripted driver or a fixed policy's stack) and
:class:`~eurobot_gym.parallel.EurobotParallelEnv` (both teams are agents).

How options interleave (:meth:`Match.advance`): each agent has at most one
running option, a generator that yields one velocity command per control
period (:meth:`~eurobot_gym.mission.MissionSimulation.option_steps`). At
each period the running options are stepped in agent order (the first team,
``config.world.team``, first): each computes its command from its own
belief, or ends. As soon as at least one option has ended, the match stops
before ticking, at that instant, and reports the options that ended; the
others keep the command they computed for the coming period and go on with
it when the match advances again, once every agent whose option ended has
been given a new one (:meth:`Match.act`). So an agent whose option ends
starts its next one at the same sim time, and only agents whose option
ended ever choose. An agent with a fixed policy (``policies``) is given its
next option by that policy at the start of :meth:`Match.advance`.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Mapping
from typing import Any

import numpy as np

from nav_core.config import ConfigError
from nav_core.geometry import Twist2D

from . import rules
from .config import EnvConfig
from .mission import MissionSimulation, Option, OptionOutcome, OptionReport, OptionSteps
from .opponent import OpponentDriver, OpponentPolicy, Strategy, blocking_strategy, ramming_strategy
from .rules import Team
from .spaces import ActionLayout, ObservationLayout
from .world.physics import TableWorld

__all__ = ["Match"]


class Match:
    """One match of two teams on one table world; the match logic shared by every env face.

    config: the env's config (``config.world.team`` is the first team, whose
    robot's Generators are spawned first). rng: the env's np_random: the
    world and the first agent's robot draw from ``rng.spawn(6)`` (the world,
    LiDAR, camera, odometry, localizer, faults), a second agent's robot from
    a later ``rng.spawn(5)``. agents: the teams whose robots run the full
    stack and choose options, the first team first; with one agent the other
    team is the :class:`~eurobot_gym.opponent.OpponentDriver` following
    ``driver_strategy`` (None: parked; a faulty ``faults.opponent.behaviour``
    replaces it), whose view of the other robot's plan is the first agent's.
    policies: fixed policies for some agents (team -> anything with an
    SB3-style ``predict``): the match asks such an agent's policy for its next
    action whenever its option has ended (``episode_start`` True on its first
    decision, ``deterministic=True``, the agent's action mask passed).
    """

    def __init__(
        self,
        config: EnvConfig,
        rng: np.random.Generator,
        agents: tuple[Team, ...] | None = None,
        driver_strategy: Strategy | None = None,
        policies: Mapping[Team, OpponentPolicy] | None = None,
    ) -> None:
        first = config.world.team
        agents = (first,) if agents is None else tuple(agents)
        if not agents or agents[0] is not first or len(set(agents)) != len(agents) or len(agents) > 2:
            raise ValueError(f"agents must be ({first.value},) or ({first.value}, {first.opponent.value}) "
                             f"(got {tuple(getattr(t, 'value', t) for t in agents)})")
        policies = dict(policies or {})
        for team in policies:
            if team not in agents:
                raise ValueError(f"a fixed policy for {getattr(team, 'value', team)}, which is not an agent")
        behaviour = config.faults.opponent.behaviour
        if len(agents) == 2 and behaviour != "normal":
            raise ConfigError("faults.opponent.behaviour",
                              f"{behaviour!r} is a scripted opponent's fault: it needs the scripted opponent "
                              f"(opponent 'greedy' or 'none'), and the other team is an agent here")
        self.config = config
        self.agents = agents
        self.policies = policies
        self._rng0 = copy.deepcopy(rng)  # the Generator before the match's draws: a copy mid-option replays from it
        self._driver_strategy = driver_strategy
        # what drove the match since it was built: ("begin", team, how) and ("advance",), replayed by a copy
        self._log: list[tuple] = []
        self.actions = ActionLayout(config.task_manager.crate_slots)
        self.layout = ObservationLayout(config.task_manager.crate_slots, config.world.gripper.carry_capacity)
        world_rng, *robot_rngs = rng.spawn(6)
        self.world = TableWorld(config.world, world_rng)
        self.stacks: dict[Team, MissionSimulation] = {}
        for k, team in enumerate(agents):
            rngs = robot_rngs if k == 0 else rng.spawn(5)
            self.stacks[team] = MissionSimulation(config, team, self.world, rngs, self)
        self._stack_list = tuple(self.stacks[t] for t in agents)  # agent order, on the hot path
        self.driver: OpponentDriver | None = None
        if len(agents) == 1:
            if behaviour != "normal":  # a faulty opponent replaces the configured strategy
                driver_strategy = functools.partial(
                    blocking_strategy if behaviour == "block" else ramming_strategy,
                    refresh=config.faults.opponent.refresh)
            self.driver = OpponentDriver(self.world, first.opponent, driver_strategy, config.nav, config.executor)
            self.driver.other_path = self.stacks[first].planned_path
        self._dt = config.executor.control_period
        self._running: dict[Team, OptionSteps | None] = dict.fromkeys(agents)
        self._pending: dict[Team, Twist2D] = {}  # commands computed for the coming period
        self._started_at: dict[Team, float] = {}  # when each agent's current option began [s]
        self._decided: set[Team] = set()  # fixed-policy agents that decided once this match

    # --- the clock ---
    @property
    def time(self) -> float:
        """The match clock [s]."""
        return self.world.time

    @property
    def over(self) -> bool:
        """Whether the match clock has run out."""
        return self.world.time >= rules.MATCH_DURATION - 1e-9

    # --- one control period ---
    def tick(self, cmds: Mapping[Team, Twist2D]) -> None:
        """One control period: the agents' base commands ``cmds`` (an agent left out keeps its
        command), the scripted driver's choice, the world's step, then each robot senses, then
        for each robot its tick observers get the period's messages (only when it has some) and
        its ``frame_hook`` runs."""
        w = self.world
        for team in self.agents:
            cmd = cmds.get(team)
            if cmd is not None:
                w.set_command(team, cmd)
        if self.driver is not None:
            self.driver.tick(self._dt)
        w.step(self._dt)
        stacks = self._stack_list
        for stack in stacks:
            stack.sense()
        for stack in stacks:
            if stack.tick_observers:
                stack.notify_tick_observers()
            stack._tick_manipulation = None  # the request went out with this period's messages
            if stack.frame_hook is not None:
                stack.frame_hook()

    # --- options ---
    def needs_action(self, team: Team) -> bool:
        """Whether ``team`` is an agent whose option has ended (or not begun): it must act next."""
        return team in self.stacks and self._running[team] is None

    def running_since(self, team: Team) -> float | None:
        """When ``team``'s running option began [s], or None when it has none."""
        return self._started_at.get(team) if self._running.get(team) is not None else None

    def act(self, team: Team, action: int) -> bool:
        """Start the option of action index ``action`` for ``team``; whether the action was valid.

        The action mask is taken now: a masked-out action starts a no-op of
        ``executor.invalid_action_time`` instead (reported INVALID).
        """
        return self._begin(team, ("act", int(action)))

    def start_option(self, team: Team, option: Option) -> None:
        """Start ``option`` for ``team`` (no mask asked: the executor reports what it could not do)."""
        self._begin(team, ("option", option))

    def start_wait(self, team: Team, seconds: float, reason: str) -> None:
        """Start an invalid action's no-op for ``team``: stand still for ``seconds`` [s] (reported INVALID)."""
        self._begin(team, ("invalid", float(seconds), reason))

    def _begin(self, team: Team, how: tuple) -> bool:
        if team not in self.stacks:
            raise ValueError(f"{getattr(team, 'value', team)} is not an agent of this match")
        if self._running[team] is not None:
            raise RuntimeError(f"{team.value}'s option is still running: only an agent whose option ended acts")
        stack = self.stacks[team]
        if how[0] == "act":
            action = how[1]
            valid = bool(self.action_mask(team)[action])
            if valid:
                steps = stack.option_steps(self.actions.option(action))
            else:
                steps = stack.invalid_steps(self.config.executor.invalid_action_time,
                                            f"action {action} ({self.actions.describe(action)}) is masked out")
        elif how[0] == "option":
            valid, steps = True, stack.option_steps(how[1])
        else:
            valid, steps = False, stack.invalid_steps(how[1], how[2])
        self._log.append(("begin", team, how))
        self._running[team] = steps
        self._started_at[team] = self.world.time
        return valid

    def advance(self) -> dict[Team, OptionReport]:
        """Tick until at least one agent's option ends; the reports of those that ended (agent order).

        First, each agent with a fixed policy and no option gets its next one
        from its policy (not once the match is over). Every other agent must
        have a running option (else RuntimeError). See the module docstring
        for the order of events within a control period.
        """
        for team in self.agents:
            if self._running[team] is None and team in self.policies and not self.over:
                self._decide(team)
        for team in self.agents:
            if self._running[team] is None and team not in self.policies:
                raise RuntimeError(f"{team.value} must act before the match advances (its option has ended)")
        self._log.append(("advance",))
        return self._run_until_an_option_ends()

    def _run_until_an_option_ends(self) -> dict[Team, OptionReport]:
        running = [(t, self._running[t]) for t in self.agents if self._running[t] is not None]
        if not running:
            return {}
        pending = self._pending
        while True:
            ended: dict[Team, OptionReport] = {}
            for team, steps in running:
                if team in pending:
                    continue
                try:
                    pending[team] = next(steps)
                except StopIteration as stop:
                    ended[team] = stop.value
                    self._running[team] = None
            if ended:
                return ended
            self._pending = {}
            self.tick(pending)
            pending = self._pending

    def finish(self, team: Team) -> OptionReport:
        """Advance until ``team``'s running option ends (fixed-policy agents choosing meanwhile); its report."""
        if self._running.get(team) is None:
            raise RuntimeError(f"{getattr(team, 'value', team)} has no running option")
        while True:
            ended = self.advance()
            if team in ended:
                return ended[team]

    def _decide(self, team: Team) -> None:
        policy = self.policies[team]
        start = team not in self._decided
        self._decided.add(team)
        action, _ = policy.predict(self.observe(team), episode_start=np.array([start]), deterministic=True,
                                   action_masks=self.action_mask(team))
        self.act(team, self.actions.check(action))

    # --- what each agent knows ---
    def observe(self, team: Team) -> np.ndarray:
        """``team``'s observation now (its robot's belief, as :class:`ObservationLayout` encodes it)."""
        sim = self.stacks[team]
        est = sim.localizer.estimate
        p = est.pose
        return self.layout.encode((p.x, p.y, p.theta), est.covariance, len(sim.world_model.carried()),
                                  sim.time_left, sim.world_model, sim.time)

    def action_mask(self, team: Team) -> np.ndarray:
        """``team``'s valid actions now (True = valid); never all False (scan is always valid)."""
        sim = self.stacks[team]
        carried = len(sim.world_model.carried())
        return self.actions.mask(sim.world_model, carried, self.config.world.gripper.carry_capacity, sim.time_left,
                                 deliverable=sim.can_deliver_to, avoid=sim.navigator.avoid_zone(sim.time))

    def scores(self) -> dict[Team, int]:
        """Both teams' scores if the match ended now."""
        s = self.world.score()
        return {team: s[team].total for team in (Team.BLUE, Team.YELLOW)}

    def reward_score(self, team: Team, scores: Mapping[Team, int] | None = None) -> int:
        """What ``team``'s reward is the change of (``config.reward``): its score, or its lead."""
        scores = self.scores() if scores is None else scores
        ours, theirs = scores[team], scores[team.opponent]
        return ours - theirs if self.config.reward == "score_difference" else ours

    def info(self, team: Team, report: OptionReport | None, valid: bool,
             scores: Mapping[Team, int] | None = None) -> dict[str, Any]:
        """``team``'s info dict (the keys :class:`~eurobot_gym.env.EurobotMissionEnv` documents)."""
        sim = self.stacks[team]
        scores = self.scores() if scores is None else scores
        ours, theirs = scores[team], scores[team.opponent]
        return {
            "score": int(ours),
            "opponent_score": int(theirs),
            "crates_delivered": int(sim.stats.crates_delivered),
            "option_duration_s": float(report.duration) if report else 0.0,
            "sim_time_s": float(sim.time),
            "option_outcome": report.outcome.value if report else OptionOutcome.REACHED.value,
            "action_valid": bool(valid),
            "collisions": int(sim.collisions()),
            "localization_error_m": float(sim.localization_error()),
            "action_mask": self.action_mask(team),
            "is_success": bool(ours > theirs),
            "option": "reset" if report is None else "",
            "option_reason": report.reason if report else "",
            "recoveries": list(report.recoveries) if report else [],
            "recoveries_total": self.recoveries_total(team),
        }

    def recoveries_total(self, team: Team) -> dict[str, int]:
        """Runs of each recovery behaviour of ``team``'s robot over the match so far, every configured name present
        (and "evade", the flights from an opponent that touched it, with ``executor.recovery.evade``)."""
        rec = self.config.executor.recovery
        if not rec.enabled:
            names = dict.fromkeys(("backup_turn",))
        else:
            names = dict.fromkeys((*rec.behaviours, "evade") if rec.evade else rec.behaviours)
        counts = self.stacks[team].stats.recoveries
        return {name: int(counts.get(name, 0)) for name in names}

    # --- the end ---
    def close(self) -> None:
        """Let the match go (the env does on its next reset and on close): its robots' stacks refer
        back to it, the scripted driver to our robot's plan, and a suspended option to both, so
        without this the match and everything it holds (costmaps, particle sets, maps) would wait in
        those cycles for the garbage collector's next full pass, which may be several matches away.
        It drops the match's own references to its stacks, options and driver (no cycle is left);
        the match cannot be played on after."""
        self.driver = None
        self._running = {}
        self._pending = {}
        self.stacks = {}
        self._stack_list = ()

    # --- copies ---
    def option_running(self) -> bool:
        """Whether some agent's option is under way (a copy then replays the match; see __reduce_ex__)."""
        return any(steps is not None for steps in self._running.values())

    def __reduce_ex__(self, protocol: Any) -> Any:
        """A copy (``copy.deepcopy``, pickle) goes on exactly as the original would.

        With no option running, the match's state is copied as it is (the
        world rebuilds its physics and replays its inputs). While an option
        runs, it is a generator suspended mid-way, which cannot be copied:
        the copy is then a new match built from the same Generator and
        replayed through the same decisions (``_log``) to the same instant,
        the fixed policies copied as they are now and not asked again for the
        decisions they made; each robot's ``frame_hook`` is left out of the
        replay (its presence is kept, so the sensors draw alike) and set after,
        and so are its ``tick_observers`` (copied with the match, as the rest
        of its state; they are not handed the replayed periods).
        Changes made by hand to the match's objects are not replayed.
        """
        if not self.option_running():
            return super().__reduce_ex__(protocol)
        hooks = {team: stack.frame_hook for team, stack in self.stacks.items()}
        observers = {team: list(stack.tick_observers) for team, stack in self.stacks.items()}
        return (_replayed_match, (self.config, self._rng0, self.agents, self._driver_strategy, self.policies,
                                  list(self._log), hooks, set(self._decided), observers))


def _no_frame() -> None:
    """A frame hook that draws nothing (a replay's stand-in for the real one)."""


def _replayed_match(config: EnvConfig, rng0: np.random.Generator, agents: tuple[Team, ...],
                    driver_strategy: Strategy | None, policies: Mapping[Team, OpponentPolicy], log: list[tuple],
                    hooks: Mapping[Team, Any], decided: set[Team],
                    observers: Mapping[Team, list] | None = None) -> Match:
    """A match replayed from its first Generator through ``log`` (see :meth:`Match.__reduce_ex__`)."""
    match = Match(config, copy.deepcopy(rng0), agents, driver_strategy, policies)
    for team, hook in hooks.items():
        if hook is not None:
            match.stacks[team].frame_hook = _no_frame
    for event in log:
        if event[0] == "begin":
            match._begin(event[1], event[2])
        else:
            match._log.append(event)
            match._run_until_an_option_ends()
    for team, hook in hooks.items():
        match.stacks[team].frame_hook = hook
    for team, callbacks in (observers or {}).items():
        match.stacks[team].tick_observers[:] = callbacks
    match._decided = set(decided)
    return match
