"""EurobotMissionEnv: the Eurobot 2026 match as a semi-MDP whose action is the task manager's choice."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nav_core.config import ConfigError

from .config import EnvConfig, make_config
from .match import Match
from .mission import MissionSimulation, OptionOutcome, OptionReport
from .opponent import AgentView, OpponentPolicy, Strategy, greedy_strategy, resolve_opponent
from .spaces import ActionLayout, ObservationLayout

__all__ = ["EurobotMissionEnv", "PRESETS"]

# the registered variants, as overrides of the defaults
PRESETS: dict[str, dict[str, Any]] = {
    "full": {"localization": "amcl", "obstacles": "lidar"},
    "slam": {"localization": "slam", "obstacles": "lidar"},
    "fast": {"localization": "ground_truth", "obstacles": "truth", "executor": {"sense_while_parked": False}},
}

INFO_KEYS = (
    "score",
    "opponent_score",
    "crates_delivered",
    "option_duration_s",
    "sim_time_s",
    "option_outcome",
    "action_valid",
    "collisions",
    "localization_error_m",
    "action_mask",
    "is_success",
    "recoveries",
    "recoveries_total",
)


_POOL_STREAM = 0x0770  # the spawn key of the opponent pool's draws


class EurobotMissionEnv(gym.Env):
    """
    ## Description

    A 100 s Eurobot 2026 match ("Winter is coming") on the 3 x 2 m table, seen
    by the robot of the seed's ``eurobot_navigation`` package. Each step is
    one decision of its task manager: which crate to fetch, which pantry to
    deliver a crate to, or to deliver to the nest, park, or scan. Underneath,
    the whole navigation stack runs at 20 Hz on a pymunk physics world:
    particle-filter localization (or SLAM, or ground truth), a costmap with a
    LiDAR obstacle layer, A*, regulated pure pursuit and recovery, camera
    detections feeding a world model, and the gripper. An option ends when
    its goal is reached and the manipulation done, when it fails or times
    out, or when the match ends, so steps last a variable amount of sim time
    (a semi-MDP; ``info["option_duration_s"]`` says how long). An opponent
    robot plays the other colour.

    ## Opponent

    ``config.opponent`` (or the ``opponent_strategy`` / ``opponent_policy``
    arguments) chooses it, or ``config.opponent_pool`` draws it from several
    for each episode (from the episode's seed, on a stream of its own:
    :attr:`opponent_spec` names the draw, :meth:`set_opponent_pool` changes
    the pool between episodes):

    * "greedy" (the default): the scripted seed task manager on ground
      truth (:class:`eurobot_gym.opponent.OpponentDriver`); "none": parked
      in its nest; the ``faults.opponent.behaviour`` faults (block, ram)
      replace either.
    * a policy spec ("heuristic", "planner", "random", "policy:greedy",
      "ppo:PATH", "rllib:PATH": whatever ``policies.make`` builds, once
      ``policies`` is imported; see :func:`eurobot_gym.opponent.resolve_opponent`):
      the opponent is then a second full robot stack of this same variant
      (its own sensors, localizer, world model, navigator and option
      executor), and the policy chooses its options from its own
      observation and action mask (the same spaces as ours, its colour
      being "ours" to it). This env is then exactly the two-team
      :class:`eurobot_gym.parallel.EurobotParallelEnv` (both on
      :class:`eurobot_gym.match.Match`) with that policy fixed on the other
      agent. A step still lasts until OUR option ends: the world advances
      at the control rate with both robots' options running; whenever the
      opponent's option ends first, its policy chooses the next one at that
      instant (``deterministic=True``, ``episode_start`` on its first
      decision; a policy with a ``seed(int)`` method is reseeded at every
      reset from this env's np_random) and the world goes on. In each
      control period our robot's executor computes its command first.

    ## Action Space

    ``Discrete(S + 13)`` with S crate slots (32 by default): ``0..S-1`` fetch
    the crate of world-model id ``i + 1``; ``S..S+9`` deliver one carried
    crate to pantry ``i - S``; ``S+10`` deliver one carried crate to our nest;
    ``S+11`` go to our nest and park there until the end; ``S+12`` scan (turn
    in place once, always valid). ``action_masks()`` (and
    ``info["action_mask"]``) gives the valid ones (once the opponent has
    rammed our robot, not the fetches and deliveries near it:
    ``executor.recovery.evade_mask_radius``). A masked-out action is a
    no-op costing ``executor.invalid_action_time`` (0.25 s) of sim time,
    reported with ``info["action_valid"] = False``. An action outside the
    space, a non-integer or NaN is a ``ValueError``.

    ## Observation Space

    ``Box(-1, 1, (8 + 5 S + 55,), float32)``, the robot's belief only (no
    ground truth), laid out as :class:`eurobot_gym.spaces.ObservationLayout`
    documents and decodes:

    | slice | content | scale |
    |---|---|---|
    | 0-3 | estimated x, y, cos yaw, sin yaw | x/3 m, y/2 m |
    | 4-5 | position and yaw standard deviation | /0.5 m, /pi rad |
    | 6 | crates carried | /capacity (4) |
    | 7 | time left | /100 s |
    | per crate slot (5 each) | known, x, y, colour up (+1 ours, -1 theirs), collected | x/3, y/2 |
    | per pantry (5 each, 10) | known, x, y, our crates, their crates | x/3, y/2, counts/4 |
    | next | crates we put in our nest | /6 |
    | last 4 | opponent seen, x, y, age of the sighting | x/3, y/2, /100 s |

    ## Rewards

    The change of our game score (RULES.md: 3 per crate of our colour in a
    pantry, +5 per pantry where we hold the strict majority, 2 per crate in
    our nest up to 6, 5 or 10 for ending partly or fully in the nest) since
    the previous step, the score being evaluated as if the match ended now;
    the episode's return is therefore its final score. With
    ``reward="score_difference"``: our score minus the opponent's.

    ## Starting State

    Both robots in the centre of their nests facing the audience; the 32
    crates in their 8 collection areas. Optional jitter of crates and start
    poses: ``world.randomisation``. The robot has looked once from its nest.

    ## Episode End

    ``terminated`` when the match clock reaches 100 s (time left is
    observed); ``truncated`` only at the safety cap of ``max_steps``
    decisions (400).

    ## Arguments

    ``gymnasium.make("EurobotMission-v0", config={...}, render_mode=None,
    opponent_strategy=None, opponent_policy=None)``. ``config``: a nested
    mapping, a YAML file path or an :class:`eurobot_gym.config.EnvConfig`;
    unknown keys and bad values raise ``ConfigError`` naming the key path
    (an opponent spec that names no opponent or does not load: the key
    ``opponent``). ``opponent_strategy``: a callable taking an
    :class:`eurobot_gym.opponent.OpponentView` and returning a
    :class:`~eurobot_gym.opponent.DriveTask` or None, for the scripted
    driver; ``opponent_policy``: an object with an SB3-style ``predict``
    (:class:`eurobot_gym.opponent.OpponentPolicy`; build one for
    ``AgentView.of(config, team)``) choosing a second robot stack's options;
    either replaces ``config.opponent`` (giving both is a ``ValueError``).
    ``render_mode``: "rgb_array" (frames at 10 Hz of sim time during each
    option are kept in ``option_frames``) or "human".

    ``info`` has the same keys every step: score, opponent_score,
    crates_delivered, option_duration_s, sim_time_s, option_outcome
    (reached, failed, timeout, invalid), action_valid, collisions,
    localization_error_m (true vs estimated, for diagnostics), action_mask,
    is_success (our score above the opponent's), recoveries (the navigator's
    recovery behaviours that ran during this step's option, by name, in
    order: reapproach, escape, clear, backup, spin, wait, then evade for each flight
    from an opponent that touched the robot; see ``executor.recovery`` and
    :mod:`eurobot_gym.navigator`) and recoveries_total (runs of each
    configured behaviour over the match so far, every name present, zeros
    included, evade with ``executor.recovery.evade``; ``{"backup_turn": n}``
    with ``executor.recovery.enabled: false``), plus option (the action's name)
    and option_reason (for a navigation failure after recovery, the last
    failure, which behaviours ran and why the recovery gave up).

    ## Notes

    Same seed and same actions give the same episode, bit for bit. So does a
    copy (``copy.deepcopy`` or pickle) at any point of an episode: given the
    same actions, it steps on exactly as the original would (observations,
    rewards, infos, frames). pymunk's own copy of the physics drops Chipmunk's
    solver state (the joints' accumulated impulses, which bodies sleep), so
    the physics world is rebuilt and replays its inputs since the reset
    instead: a copy takes some 40 ms mid-match and 80 ms at its end (a few
    ms before the first step). Changes made to ``env.unwrapped.sim``
    objects by hand are copied as they are, except to the pymunk bodies
    (the copy warns when its replayed bodies differ from the original's).
    With a policy opponent, the opponent's option is usually under way
    between two steps, a generator that cannot be copied: the copy is then
    the match replayed from its seed through the same decisions (the
    opponent policy copied as it is, not asked again), about as long as
    playing the match so far; it steps on bit for bit all the same.

    ## Version History

    * v0: initial version. Variants: EurobotMission-v0 (particle filter on
      the known map, LiDAR obstacle layer), EurobotMissionSLAM-v0 (SLAM, no
      map), EurobotMissionFast-v0 (ground-truth pose, the opponent's true
      footprint as obstacle; same physics, planner and controller).
    * v0, changed in place (episodes differ from earlier v0 runs of the same
      seed): our robot's navigator recovers before an option fails. A
      failed plan, the first one of an option included, no longer fails the
      option at once, and a blocked or stuck robot no longer only backs up
      and turns: Nav2-style behaviours (escape when pushed or pinned by the
      opponent or against an obstacle, clear the LiDAR obstacle layer
      around the robot, back up, spin away from the nearest obstacle, wait)
      run in turn between replans, bounded per
      option by ``executor.recovery.max_attempts`` and ``max_time``; info
      gained ``recoveries`` and ``recoveries_total``. The opponent's driver
      keeps the previous recovery, and ``executor.recovery.enabled: false``
      gives our robot the previous behaviour again, episode for episode.
    * v0, extended (episodes of every existing configuration unchanged, bit
      for bit): the match runs on the two-team core
      (:class:`eurobot_gym.match.Match`); ``config.opponent`` also takes a
      policy spec, and ``opponent_policy=`` a policy, playing a second full
      robot stack; ``env.unwrapped.match`` is the core and
      ``env.unwrapped.sim`` our robot's stack in it.
    * v0, changed in place (EurobotMission-v0 episodes differ from earlier
      v0 runs of the same seed; EurobotMissionFast-v0 and EurobotMissionSLAM-v0
      unchanged): the particle filter, once a drop of the scan's fit has
      outlasted its local draws, draws a quarter of its random particles
      around the half-turn twin of its estimate (``amcl.recovery_twin_fraction``,
      ``recovery_twin_min_drop``, ``twin_min_overlap``; 0 gives the previous
      filter again), so a robot kidnapped next to the twin of its pose no
      longer stays lost.
    * v0, changed in place (episodes in which the two robots touch differ
      from earlier v0 runs of the same seed; the others are the same step
      for step, but for info's new zero count): once the opponent has
      touched our robot, it keeps away from it (``executor.recovery.evade``:
      it drives off at up to 1 m/s whenever the opponent comes within 0.6
      m, until 1.3 m lie between them; false gives the previous behaviour
      again); info's ``recoveries_total`` and the evaluate CSV gained
      ``evade``.
    * v0, changed in place (again only episodes in which our robot flies
      from the opponent differ): a flight keeps off the crates the robot
      placed (the keep-out layer), its prediction of the opponent never
      lands beyond the robot, and a flight under way when a goal ends is
      not carried into the next goal; ``executor.recovery.evade_speed``
      above ``world.robot.max_linear_vel`` is refused.
    * v0, changed in place (again only episodes in which the robots touch
      differ): once the opponent has touched our robot, the action mask
      leaves out the fetches and deliveries whose target lies within 1.2 m
      of its last sighting (``executor.recovery.evade_mask_radius``; 0 gives
      the previous mask again), so the work is chosen away from a rammer.
    * v0, changed in place (EurobotMission-v0 episodes differ from earlier
      v0 runs of the same seed; EurobotMissionFast-v0 and EurobotMissionSLAM-v0
      unchanged): the particle filter keeps at least 300 particles, not 500
      (``nav.amcl.min_particles``; 500 gives the previous filter again), so
      a full-stack match costs about 15 % less.
    * v0, changed in place (most episodes of every variant differ from
      earlier v0 runs of the same seed: 28 of 40 fast ones): three recoveries
      are on by default. A fetch held short of its crate but within the
      gripper's reach picks it there (``executor.pick_when_stalled``); a
      delivery whose last turn onto the pantry is held comes in again along
      its heading (the ``reapproach`` behaviour, first in
      ``executor.recovery.behaviours``); a robot on a wall first drives the
      arc that frees its footprint (``executor.recovery.escape_release``).
      ``pick_when_stalled: false``, ``escape_release: false`` and the
      behaviours without ``reapproach`` give the previous episodes again;
      info's ``recoveries_total`` and the evaluate CSV gained ``reapproach``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | str | Path | None = None,
        render_mode: str | None = None,
        opponent_strategy: Strategy | None = None,
        preset: str = "full",
        opponent_policy: OpponentPolicy | None = None,
    ) -> None:
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)} (got {preset!r})")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None (got {render_mode!r})")
        base = make_config(PRESETS[preset])
        self.config = make_config(config, base=base)
        self.preset = preset
        self.render_mode = render_mode
        cfg = self.config
        self.team = cfg.world.team
        if opponent_strategy is not None and opponent_policy is not None:
            raise ValueError("give opponent_strategy (a scripted opponent) or opponent_policy (a policy "
                             "opponent), not both")
        if opponent_policy is not None and not callable(getattr(opponent_policy, "predict", None)):
            raise TypeError(f"opponent_policy must have a predict() method (got {type(opponent_policy).__name__})")
        pool = cfg.opponent_pool
        if pool.specs and (opponent_strategy is not None or opponent_policy is not None):
            raise ValueError("config opponent_pool draws the opponent of every episode: give it, or "
                             "opponent_strategy / opponent_policy, not both")
        self._pool_specs: tuple[str, ...] = ()
        self._pool_odds: tuple[float, ...] = ()
        self._pool_opponents: dict[str, tuple[Strategy | None, OpponentPolicy | None]] = {}
        self._pool_rng: np.random.Generator | None = None
        self.opponent_spec: str | None = None  # the spec of this episode's opponent (None: passed as an object)
        if pool.specs:
            self.set_opponent_pool(pool.specs, pool.weights)
            opponent_strategy, opponent_policy = self._pool_opponents[pool.specs[0]]
            self.opponent_spec = pool.specs[0]
        elif opponent_strategy is None and opponent_policy is None:
            opponent_strategy, opponent_policy = self._opponent(cfg.opponent)
            self.opponent_spec = cfg.opponent
        self._check_fault(opponent_policy)
        self.opponent_strategy = opponent_strategy
        self.opponent_policy = opponent_policy
        self.actions = ActionLayout(cfg.task_manager.crate_slots)
        self.layout = ObservationLayout(cfg.task_manager.crate_slots, cfg.world.gripper.carry_capacity)
        self.action_space = spaces.Discrete(self.actions.n)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.layout.size,), dtype=np.float32)
        self.match: Match | None = None
        self.sim: MissionSimulation | None = None  # our robot's stack in the match
        self._renderer = None
        self.option_frames: list[np.ndarray] = []
        self._frame_every = max(1, int(round(cfg.executor.control_rate / self.metadata["render_fps"])))
        self._ticks = 0
        self._prev_reward_score = 0
        self._steps = 0

    def _check_fault(self, policy: OpponentPolicy | None) -> None:
        """A policy opponent with an opponent fault configured is a ConfigError."""
        behaviour = self.config.faults.opponent.behaviour
        if policy is not None and behaviour != "normal":
            raise ConfigError("faults.opponent.behaviour",
                              f"{behaviour!r} is a scripted opponent's fault: it needs "
                              f"opponent 'greedy' or 'none', not a policy opponent")

    def _opponent(self, spec: str) -> tuple[Strategy | None, OpponentPolicy | None]:
        """The scripted strategy or the policy an opponent spec names (one of them, or neither for
        "none")."""
        cfg = self.config
        policy = resolve_opponent(spec, AgentView.of(cfg, self.team.opponent))
        self._check_fault(policy)
        if policy is None and spec == "greedy":
            strategy = functools.partial(greedy_strategy, max_crates_per_pantry=cfg.task_manager.max_crates_per_pantry)
            return strategy, None
        return None, policy

    def set_opponent_pool(self, specs: "tuple[str, ...] | list[str]",
                          weights: "tuple[float, ...] | list[float]" = ()) -> None:
        """Draw the opponent of each coming episode from ``specs`` (opponent specs, as
        ``config.opponent_pool``), with ``weights`` as their odds (empty: equal): how a training
        run adds snapshots of its own policy (``ppo:PATH``) to the pool. Each spec is loaded once
        (a bad spec is a ConfigError naming ``opponent_pool``); the next reset draws from the new
        pool, a seeded reset from the seed's own stream."""
        from .config import OpponentPoolConfig

        try:
            pool = OpponentPoolConfig(tuple(specs), tuple(float(w) for w in weights))
        except ConfigError as err:
            raise err.under("opponent_pool") from None
        if not pool.specs:
            raise ConfigError("opponent_pool.specs", "must name at least one opponent")
        for spec in pool.specs:
            if spec not in self._pool_opponents:
                try:
                    self._pool_opponents[spec] = self._opponent(spec)
                except ConfigError as err:
                    if err.key != "opponent":
                        raise
                    raise ConfigError("opponent_pool.specs", err.reason) from None
        self._pool_specs, self._pool_odds = pool.specs, pool.probabilities()

    @property
    def opponent_pool(self) -> tuple[tuple[str, float], ...]:
        """The pool's (spec, odds) pairs; empty when one opponent plays every episode."""
        return tuple(zip(self._pool_specs, self._pool_odds))

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self._pool_specs:
            if seed is not None or self._pool_rng is None:  # the draws' own stream: the match's stay the seed's
                entropy = self.np_random_seed if self.np_random_seed >= 0 else None  # -1: a Generator set by hand
                self._pool_rng = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(_POOL_STREAM,)))
            k = int(self._pool_rng.choice(len(self._pool_specs), p=self._pool_odds))
            self.opponent_spec = self._pool_specs[k]
            self.opponent_strategy, self.opponent_policy = self._pool_opponents[self.opponent_spec]
        policy = self.opponent_policy
        if self.match is not None:
            self.match.close()
        if policy is None:
            self.match = Match(self.config, self.np_random, driver_strategy=self.opponent_strategy)
        else:
            opponent = self.team.opponent
            self.match = Match(self.config, self.np_random, agents=(self.team, opponent), policies={opponent: policy})
            reseed = getattr(policy, "seed", None)
            if callable(reseed):  # a random opponent: the same episode for the same seed
                reseed(int(self.np_random.spawn(1)[0].integers(2**63)))
        self.sim = self.match.stacks[self.team]
        self.option_frames = []
        if self.render_mode is not None:
            self.sim.frame_hook = self._on_tick
        self._prev_reward_score = 0
        self._steps = 0
        info = self._info(None, True)
        return self._observe(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        sim, match = self.sim, self.match
        if sim.over:
            report = OptionReport(OptionOutcome.INVALID, 0.0, "match over")
            valid = False
        else:
            self.option_frames = []
            valid = match.act(self.team, a)
            report = match.finish(self.team)
        self._steps += 1
        scores = match.scores()
        reward_score = match.reward_score(self.team, scores)
        reward = float(reward_score - self._prev_reward_score)
        self._prev_reward_score = reward_score
        terminated = sim.over
        truncated = (not terminated) and self._steps >= self.config.max_steps
        info = self._info(report, valid, scores)
        info["option"] = self.actions.describe(a)
        if self.render_mode == "human":
            self.render()
        return self._observe(), reward, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """Valid actions now (True = valid); never all False (scan is always valid)."""
        if self.match is None:
            raise RuntimeError("call reset() before action_masks()")
        return self.match.action_mask(self.team)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        frame = self._frame()
        if self.render_mode == "human":
            self._renderer_obj().show(frame, self.config.render_fps)
            return None
        return frame

    def close(self) -> None:
        if self.match is not None:
            self.match.close()
            self.match = self.sim = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- internals ---
    def _check_action(self, action: Any) -> int:
        return self.actions.check(action)

    def _observe(self) -> np.ndarray:
        return self.match.observe(self.team)

    def _info(self, report: OptionReport | None, valid: bool, scores: Mapping | None = None) -> dict[str, Any]:
        return self.match.info(self.team, report, valid, scores)

    def _renderer_obj(self):
        if self._renderer is None:
            from .render import TableRenderer

            self._renderer = TableRenderer(self.config.render_px_per_m)
        return self._renderer

    def _frame(self) -> np.ndarray:
        from .overlays import belief_overlays

        sim = self.sim
        scans = {t: s.last_scan for t, s in self.match.stacks.items() if s.last_scan is not None} or None
        return self._renderer_obj().render(sim.world, scans=scans, overlays=belief_overlays(sim))

    def _on_tick(self) -> None:
        self._ticks += 1
        if self.render_mode == "rgb_array" and self._ticks % self._frame_every == 0:
            self.option_frames.append(self._frame())

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle; rebuilt on demand
        return state
