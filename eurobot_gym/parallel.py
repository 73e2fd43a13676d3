"""EurobotParallelEnv: both teams of the match as PettingZoo agents on the two-team core (needs the ``multi`` extra)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
try:
    from pettingzoo import ParallelEnv
except ImportError as err:  # pragma: no cover - depends on the install
    raise ImportError(f"eurobot_gym.parallel needs PettingZoo: pip install -e '.[multi]' ({err})") from None

from .config import EnvConfig, make_config
from .env import PRESETS
from .match import Match
from .mission import OptionReport
from .registration import ENV_IDS
from .rules import Team
from .spaces import ActionLayout, ObservationLayout

__all__ = ["EurobotParallelEnv", "parallel_env", "AGENTS"]

AGENTS = ("blue", "yellow")
_TEAMS = {"blue": Team.BLUE, "yellow": Team.YELLOW}


class EurobotParallelEnv(ParallelEnv):
    """
    ## Description

    The Eurobot 2026 match of :class:`~eurobot_gym.env.EurobotMissionEnv`
    with both teams as agents: two full robot stacks of the same variant
    (each its own sensors, localizer, world model, navigator and option
    executor) on one physics world, the match logic of
    :class:`eurobot_gym.match.Match` (the same as the single-agent env's,
    whose policy opponent is this env with a fixed policy on the other
    agent). Agents ``"blue"`` and ``"yellow"``. The config applies to both
    robots alike (``faults``' sensor, odometry, camera and kidnap faults
    included, each robot drawing its own).

    ## Action and Observation Spaces

    Per agent, exactly the single-agent env's: ``Discrete(S + 13)`` options
    (fetch crate slot i, deliver to pantry j, deliver to the nest, park,
    scan) and the ``Box(-1, 1, (8 + 5 S + 55,), float32)`` belief
    observation, each agent's from its own robot's belief, its own colour
    being "ours". :meth:`action_mask` (and ``infos[agent]["action_mask"]``)
    gives each agent's valid actions; a masked-out action is a no-op of
    ``executor.invalid_action_time`` (0.25 s), reported invalid.

    ## Stepping

    Options last different amounts of sim time, so a step is the match
    advancing until at least one agent's option ends:

    1. ``step(actions)`` starts a new option for each agent that must act
       (``infos[agent]["must_act"]``; all of them after ``reset``). The
       action of an agent whose option is still running is checked to be
       in its space and otherwise ignored; one missing for an agent that
       must act is a ``ValueError``.
    2. The world then ticks at the control rate (20 Hz; in each period the
       running options compute their commands in a fixed order, the first
       team ``config.world.team`` first) until at least one option ends.
       The match stops at that instant: the agents whose option ended have
       ``must_act`` True (and their option's outcome in ``infos``); the
       others' options carry on through the next step.

    ``infos[agent]`` has the single-agent env's keys (score, opponent_score,
    option_duration_s, option_outcome, action_valid, action_mask, ...) for
    the option that ended, plus ``must_act`` and ``agents_to_act`` (the
    agents that must act next, in agent order). For an agent whose option
    is still running, option_outcome is "running", option names it and
    option_duration_s is its time so far.

    ## Rewards

    Per agent, the change of its team's score since the previous step (the
    score as if the match ended now; with ``reward="score_difference"`` its
    score minus the other's), so each agent's return is its final score.

    ## Starting State, Episode End

    As the single-agent env's (both robots in their nests; each looks
    around once). Both agents terminate together when the match clock
    reaches 100 s; both are truncated at ``max_steps`` steps of this env.

    ## Arguments

    ``eurobot_gym.parallel_env("EurobotMissionFast-v0", config={...},
    render_mode=None)`` (or ``EurobotParallelEnv(config, render_mode,
    preset)``): the variant by its single-agent id, ``config`` as for
    ``gymnasium.make``. ``config.opponent`` does not apply (both teams are
    agents) and ``faults.opponent.behaviour`` must stay "normal".
    ``render_mode="rgb_array"``: :meth:`render` draws the table now.

    ## Notes

    Same seed and same actions give the same episode, bit for bit, and so
    does a copy (``copy.deepcopy``, pickle) at any point: the match is
    replayed from its seed through the same decisions (see
    :meth:`eurobot_gym.match.Match.__reduce_ex__`). The single-agent
    env with ``opponent="heuristic"`` plays the same episode as this env
    with a HeuristicPolicy on the other agent and the same actions on ours.
    """

    metadata = {"name": "eurobot_mission_v0", "render_modes": ["rgb_array"], "render_fps": 10,
                "is_parallelizable": True}

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | str | Path | None = None,
        render_mode: str | None = None,
        preset: str = "full",
    ) -> None:
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)} (got {preset!r})")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None (got {render_mode!r})")
        self.config = make_config(config, base=make_config(PRESETS[preset]))
        self.preset = preset
        self.render_mode = render_mode
        first = self.config.world.team
        # the tick order of the match: the first team first
        self._order = (first, first.opponent)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        cfg = self.config
        self.actions = ActionLayout(cfg.task_manager.crate_slots)
        self.layout = ObservationLayout(cfg.task_manager.crate_slots, cfg.world.gripper.carry_capacity)
        self._observation_spaces = {a: spaces.Box(-1.0, 1.0, shape=(self.layout.size,), dtype=np.float32)
                                    for a in AGENTS}
        self._action_spaces = {a: spaces.Discrete(self.actions.n) for a in AGENTS}
        self.match: Match | None = None
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._renderer = None
        self._prev: dict[str, int] = {}
        self._valid: dict[str, bool] = {}
        self._option: dict[str, str] = {}
        self._steps = 0

    # --- PettingZoo API ---
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None or self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        if self.match is not None:
            self.match.close()
        self.match = Match(self.config, self._np_random, agents=self._order)
        self.agents = list(AGENTS)
        self._prev = dict.fromkeys(AGENTS, 0)
        self._valid = dict.fromkeys(AGENTS, True)
        self._option = dict.fromkeys(AGENTS, "reset")
        self._steps = 0
        scores = self.match.scores()
        infos = {a: self._info(a, None, scores) for a in AGENTS}
        return self._observations(), infos

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        match = self.match
        if match is None or not self.agents:
            raise RuntimeError("call reset() before step() (and again once the episode has ended)")
        for agent in actions:
            if agent not in self.agents:
                raise ValueError(f"actions names {agent!r}, which is not a live agent ({', '.join(self.agents)})")
        for agent in self.agents:
            team = _TEAMS[agent]
            a = actions.get(agent)
            if not match.needs_action(team):
                if a is not None:
                    self.actions.check(a)
                continue
            if a is None:
                raise ValueError(f"{agent} must act (infos[{agent!r}]['must_act']) but actions has none for it")
            a = self.actions.check(a)
            self._valid[agent] = match.act(team, a)
            self._option[agent] = self.actions.describe(a)
        reports = match.advance()
        self._steps += 1
        scores = match.scores()
        rewards = {}
        for agent in self.agents:
            now = match.reward_score(_TEAMS[agent], scores)
            rewards[agent] = float(now - self._prev[agent])
            self._prev[agent] = now
        over = match.over
        truncate = (not over) and self._steps >= self.config.max_steps
        terminations = {a: over for a in self.agents}
        truncations = {a: truncate for a in self.agents}
        infos = {a: self._info(a, reports.get(_TEAMS[a]), scores) for a in self.agents}
        observations = self._observations()
        if over or truncate:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def action_mask(self, agent: str) -> np.ndarray:
        """``agent``'s valid actions now (True = valid); never all False (scan is always valid)."""
        if self.match is None:
            raise RuntimeError("call reset() before action_mask()")
        return self.match.action_mask(_TEAMS[agent])

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from .render import TableRenderer

            self._renderer = TableRenderer(self.config.render_px_per_m)
        match = self.match
        scans = {t: s.last_scan for t, s in match.stacks.items() if s.last_scan is not None} or None
        return self._renderer.render(match.world, scans=scans)

    def close(self) -> None:
        if self.match is not None:
            self.match.close()
            self.match = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- internals ---
    def _observations(self) -> dict[str, np.ndarray]:
        return {a: self.match.observe(_TEAMS[a]) for a in self.agents}

    def _info(self, agent: str, report: OptionReport | None, scores: Mapping[Team, int]) -> dict[str, Any]:
        match = self.match
        team = _TEAMS[agent]
        info = match.info(team, report, self._valid[agent], scores)
        must_act = match.needs_action(team)
        info["option"] = self._option[agent]
        since = match.running_since(team)
        if report is None and since is not None:  # still running
            info["option_outcome"] = "running"
            info["option_duration_s"] = float(match.time - since)
        info["must_act"] = must_act
        info["agents_to_act"] = [a for a in AGENTS if match.needs_action(_TEAMS[a])]
        return info


def parallel_env(env_id: str = "EurobotMission-v0", config: EnvConfig | Mapping[str, Any] | str | Path | None = None,
                 render_mode: str | None = None) -> EurobotParallelEnv:
    """The two-team PettingZoo env of a registered variant (``EurobotMission-v0``, ``EurobotMissionFast-v0``,
    ``EurobotMissionSLAM-v0``)."""
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id must be one of {', '.join(ENV_IDS)} (got {env_id!r})")
    return EurobotParallelEnv(config, render_mode=render_mode, preset=ENV_IDS[env_id])
