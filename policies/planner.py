"""PlannerPolicy: at every decision, the option search on the robot's belief; the plan's first option is played."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from eurobot_gym import rules
from eurobot_gym.rules import POINTS, Team
from eurobot_gym.scoring import crate_pantry
from eurobot_gym.spaces import DecodedObservation
from eurobot_gym.world_model import in_scoring_zone

from .base import ScriptedPolicy
from .search import CrateSpot, OptionTimes, PantrySpot, Plan, SearchConfig, StepKind, Table, search

__all__ = ["PlannerConfig", "PlannerPolicy"]


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner searches at each decision (times in seconds of match time unless said).

    * max_generated: plans one search generates at most [-] (the same on every machine, so the
      same observations give the same decisions anywhere: about 20 ms a decision, some 40 a
      match, on the project's machine); budget_s: an optional cap on one decision's search in
      wall time [s] (None, the default: no cap; with one, a loaded machine may cut a search
      short and change a decision);
    * beam_width, fetch_branching, rate, carried_value, batch_radius: the search's (see
      :class:`policies.search.SearchConfig`);
    * time_scale: the model's option times are multiplied by this [-] (the model is fitted on
      successful options; failed ones cost a match some 16 s more); park_per_m: the park's
      drive [s/m] (slower than the delivery's fit: a late park loses 10 points);
    * park_margin: slack a plan keeps before the end of the match when it parks [s];
      park_slack: how long before the last moment to park the robot drives home anyway when
      the plan holds nothing but the park [s]; last_park_slack: when the plan no longer parks
      in time but the model's own (unscaled) park time still fits, the robot parks unless the
      plan gains at least 10 + this many points [points];
    * opponent_radius [m], opponent_memory [s], opponent_penalty [s]: a target within
      opponent_radius of the opponent's sighting of the last opponent_memory seconds costs
      opponent_penalty more (it is probably in the way);
    * contested_hold, centre_hold: what a lead of one crate is worth (share of the majority's
      5 points) in a pantry on the opponent's half of the table and on the centre line, where
      the opponent delivers too (our half: 1) [-];
    * unseen_pantries: plans may deliver to pantries not seen yet after their first option
      (where the rules put them, assumed empty: the robot will have seen them by then);
    * wall_clearance: crates believed nearer than this to the table's border are left alone
      (pushed there, they lie in the costmap's inflation: fetches of them fail after many
      seconds) [m]; zone_clearance: so are crates believed within this distance of a pantry or
      our nest (mostly crates placed there seen again, which the gripper does not take out of a
      scoring zone; 0.08 scored 2.4 points less over seeds 3000-3019 and 4000-4019, so 0: off) [m];
    * failed_radius [m], failed_penalty [s]: a crate within failed_radius of where a fetch of
      this match did not pick a crate costs failed_penalty more per such fetch;
      failed_delivery_penalty: a pantry costs this much more per delivery to it that placed
      nothing [s];
    * stuck_time [s], stuck_per_m [s/m]: after an option that took stuck_time or more and
      changed nothing the robot holds (a navigation timeout: it is probably boxed in), the next
      decision's targets cost stuck_per_m more per metre away (a short way out is likelier to
      exist than a long one).
    """

    budget_s: float | None = None
    max_generated: int | None = 12_000
    beam_width: int = 24
    fetch_branching: int = 5
    rate: float = 2.0
    carried_value: float = 2.0
    park_margin: float = 4.0
    park_slack: float = 4.0
    opponent_radius: float = 0.4
    opponent_memory: float = 5.0
    opponent_penalty: float = 3.0
    unseen_pantries: bool = True
    wall_clearance: float = 0.11
    zone_clearance: float = 0.0
    failed_radius: float = 0.06
    failed_penalty: float = 30.0
    failed_delivery_penalty: float = 10.0
    park_per_m: float = 4.0
    contested_hold: float = 0.6
    centre_hold: float = 0.8
    batch_radius: float = 0.3
    time_scale: float = 1.2
    last_park_slack: float = 2.0
    stuck_time: float = 12.0
    stuck_per_m: float = 10.0

    def __post_init__(self) -> None:
        if self.budget_s is not None and self.budget_s < 0:
            raise ValueError(f"planner config: budget_s must be >= 0 or None (got {self.budget_s})")
        if self.max_generated is not None and self.max_generated < 1:
            raise ValueError(f"planner config: max_generated must be >= 1 or None (got {self.max_generated})")
        for name in ("beam_width", "fetch_branching"):
            if getattr(self, name) < 1:
                raise ValueError(f"planner config: {name} must be >= 1 (got {getattr(self, name)})")
        for name in ("contested_hold", "centre_hold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"planner config: {name} must be in [0, 1] (got {getattr(self, name)})")
        if self.time_scale <= 0:
            raise ValueError(f"planner config: time_scale must be > 0 (got {self.time_scale})")

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> "PlannerConfig":
        """A config from keyword values; an unknown key is a ValueError naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"planner config: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**values)

    @classmethod
    def from_spec(cls, text: str) -> "PlannerConfig":
        """A config from a policy spec's settings, ``KEY=VALUE[,KEY=VALUE ...]`` (the part after
        ``planner:``, e.g. ``beam_width=96,max_generated=100000``): each value read as its field's
        type (int, float, true/false; none where the field may be None). A malformed item, an unknown
        key or a value of the wrong type is a ValueError naming it."""
        types = {f.name: str(f.type) for f in fields(cls)}
        values: dict[str, Any] = {}
        for item in text.split(","):
            key, sep, raw = (part.strip() for part in item.partition("="))
            if not sep or not key or not raw:
                raise ValueError(f"planner settings: {item!r} is not KEY=VALUE (e.g. planner:beam_width=96)")
            if key in values:
                raise ValueError(f"planner settings: {key!r} given twice")
            values[key] = _setting(key, raw, types[key]) if key in types else raw  # from_mapping names it
        return cls.from_mapping(values)


def _setting(key: str, raw: str, kind: str) -> Any:
    """``raw`` as a value of a field annotated ``kind`` ("int", "float | None", "bool", ...)."""
    word = raw.lower()
    if word == "none" and "None" in kind:
        return None
    if kind.startswith("bool"):
        if word in ("true", "false"):
            return word == "true"
    elif kind.startswith(("int", "float")):
        try:
            return (int if kind.startswith("int") else float)(raw)
        except ValueError:
            pass
    else:
        raise ValueError(f"planner config: {key!r} has a type settings cannot give ({kind})")
    expected = kind.split(" ")[0] + (" or none" if "None" in kind else "")
    raise ValueError(f"planner config: {key}={raw!r} is not a valid {expected}")


class PlannerPolicy(ScriptedPolicy):
    """Plays the first option of the best plan the option search finds on the decoded observation.

    The search (:func:`policies.search.search`) sees what the observation holds and nothing
    else: the estimated pose, the crates the world model knows (not collected, not already
    scoring), the pantries it has seen with the crates of each colour it saw or put there, our
    nest's count, the clock. Option times come from the executor's calibrated model. Each
    decision replans from scratch, so a crate that vanishes or a pantry the opponent takes
    changes the plan at the next decision. The action is valid by construction: crates are
    taken from the mask while the gripper has room, pantries from the mask while a crate is
    held. When the best plan is only the park, the robot scans (to find crates) until parking
    is due. ``planning_time_s`` adds up the wall time of the searches since the last reset.
    """

    def __init__(self, env: Any = None, config: PlannerConfig | None = None, times: OptionTimes | None = None,
                 team: Team | None = None, **layout: Any) -> None:
        super().__init__(env, **layout)
        base = getattr(env, "unwrapped", env)
        self.team = team or (base.config.world.team if base is not None else Team.BLUE)
        self.config = config or PlannerConfig()
        c = self.config
        model = times or OptionTimes.load()
        self.times = model.scaled(c.time_scale, park_per_m=c.park_per_m)
        self._fast_times = model
        self.search_config = SearchConfig(beam_width=c.beam_width, fetch_branching=c.fetch_branching, rate=c.rate,
                                          carried_value=c.carried_value, margin_s=c.park_margin,
                                          budget_s=c.budget_s, max_generated=c.max_generated,
                                          batch_radius=c.batch_radius)
        self.nest_xy = rules.NESTS[self.team].centre
        self._our_side = 1.0 if self.nest_xy[0] > 0.5 * rules.TABLE_LENGTH else -1.0
        self.planning_time_s = 0.0
        self.decisions = 0
        self.last_plan: Plan | None = None
        self._pending_fetch: tuple[float, float, int] | None = None  # target of the last fetch, crates held then
        self._pending_delivery: tuple[int, int] | None = None  # pantry of the last delivery, crates held then
        self.failed_fetches: list[tuple[float, float]] = []
        self.failed_deliveries: dict[int, int] = {}  # pantry id -> deliveries there that placed nothing
        self._last: tuple[float, int] | None = None  # time left and crates held at the last decision
        self._stuck = False

    def reset(self) -> None:
        self.planning_time_s = 0.0
        self.decisions = 0
        self.last_plan = None
        self._pending_fetch = None
        self._pending_delivery = None
        self.failed_fetches = []
        self.failed_deliveries = {}
        self._last = None
        self._stuck = False

    # --- the belief as a table ---
    def table(self, obs: DecodedObservation, mask: np.ndarray) -> Table:
        """The search's table from the observation (and the env's mask, for what it forbids)."""
        a = self.actions
        c = self.config
        opp = (obs.opponent_xy[0], obs.opponent_xy[1]) if obs.opponent_seen and obs.opponent_age < c.opponent_memory \
            else None

        def extra(x: float, y: float) -> float:
            e = c.opponent_penalty if opp is not None and math.hypot(x - opp[0], y - opp[1]) < c.opponent_radius else 0.0
            if self._stuck:
                e += c.stuck_per_m * math.hypot(x - obs.x, y - obs.y)
            return e

        def failed(x: float, y: float) -> float:
            return c.failed_penalty * sum(math.hypot(x - fx, y - fy) < c.failed_radius for fx, fy in self.failed_fetches)

        w = c.wall_clearance

        def hold(x: float) -> float:
            side = (x - 0.5 * rules.TABLE_LENGTH) * self._our_side
            return 1.0 if side > 0.05 else c.centre_hold if side > -0.05 else c.contested_hold

        crates = []
        for i in range(a.crate_slots):
            if obs.carried < self.capacity:
                ok = bool(mask[i])
            else:  # the mask forbids every fetch while the gripper is full: the plan still needs them
                ok = bool(obs.crate_known[i] and not obs.crate_collected[i])
            if not ok:
                continue
            x, y = float(obs.crate_xy[i][0]), float(obs.crate_xy[i][1])
            if in_scoring_zone(x, y, self.team) or crate_pantry(x, y) is not None or self._near_zone(x, y):
                continue
            if not (w <= x <= rules.TABLE_LENGTH - w and w <= y <= rules.TABLE_WIDTH - w):
                continue
            crates.append(CrateSpot(i, x, y, extra(x, y) + failed(x, y)))
        pantries = []
        for j in range(len(obs.pantry_known)):
            if not obs.pantry_known[j]:
                if c.unseen_pantries:  # where the rules put it, empty as far as we know; not deliverable yet
                    x, y = rules.PANTRIES[j].centre
                    pantries.append(PantrySpot(j, x, y, 0, 0, extra(x, y), now=False, hold=hold(x)))
                continue
            if obs.carried > 0 and not mask[a.deliver0 + j]:
                continue
            x, y = float(obs.pantry_xy[j][0]), float(obs.pantry_xy[j][1])
            penalty = extra(x, y) + c.failed_delivery_penalty * self.failed_deliveries.get(j, 0)
            pantries.append(PantrySpot(j, x, y, int(obs.pantry_ours[j]), int(obs.pantry_theirs[j]), penalty,
                                       hold=hold(x)))
        return Table((float(obs.x), float(obs.y)), float(obs.time_left), tuple(crates), tuple(pantries),
                     self.nest_xy, carried=int(obs.carried), capacity=self.capacity, nest_crates=int(obs.nest_crates))

    def _near_zone(self, x: float, y: float) -> bool:
        m = self.config.zone_clearance
        zones = [p.rect for p in rules.PANTRIES] + [rules.NESTS[self.team]]
        return any(z.x_min - m <= x <= z.x_max + m and z.y_min - m <= y <= z.y_max + m for z in zones)

    # --- the decision ---
    def choose(self, obs: DecodedObservation, mask: np.ndarray) -> int:
        a = self.actions
        if self._pending_fetch is not None:  # the last option was a fetch: did it pick a crate?
            fx, fy, held = self._pending_fetch
            if obs.carried <= held:
                self.failed_fetches.append((fx, fy))
            self._pending_fetch = None
        if self._pending_delivery is not None:  # the last option was a delivery: did it place a crate?
            pid, held = self._pending_delivery
            if obs.carried >= held:
                self.failed_deliveries[pid] = self.failed_deliveries.get(pid, 0) + 1
            self._pending_delivery = None
        self._stuck = (self._last is not None and self._last[0] - obs.time_left >= self.config.stuck_time
                       and self._last[1] == obs.carried)
        self._last = (float(obs.time_left), int(obs.carried))
        action = self._decide(obs, mask)
        if action < a.crate_slots:
            self._pending_fetch = (float(obs.crate_xy[action][0]), float(obs.crate_xy[action][1]), int(obs.carried))
        elif a.deliver0 <= action < a.deliver_nest:
            self._pending_delivery = (action - a.deliver0, int(obs.carried))
        return action

    def _decide(self, obs: DecodedObservation, mask: np.ndarray) -> int:
        a = self.actions
        t0 = time.perf_counter()
        plan = search(self.table(obs, mask), self.times, self.search_config)
        self.planning_time_s += time.perf_counter() - t0
        self.decisions += 1
        self.last_plan = plan
        step = plan.first
        parks = any(s.kind is StepKind.PARK for s in plan.steps)
        d_nest = math.hypot(obs.x - self.nest_xy[0], obs.y - self.nest_xy[1])
        if not parks and mask[a.park] and not rules.NESTS[self.team].contains(obs.x, obs.y):
            # the plan can no longer park in time by the cautious model; a park now may still make it
            # (full: 10, partly: 5), worth more than a plan of less than that
            if plan.points < POINTS.robot_partly_in_nest or (
                    plan.points < POINTS.robot_fully_in_nest + self.config.last_park_slack
                    and obs.time_left >= self._fast_times.park(d_nest)):
                return a.park
        if step is not None and step.kind is not StepKind.PARK:
            action = {StepKind.FETCH: lambda: step.target, StepKind.DELIVER: lambda: a.deliver0 + step.target,
                      StepKind.NEST: lambda: a.deliver_nest}[step.kind]()
            if mask[action]:
                return action
        to_nest = self.times.park(d_nest)
        # nothing fits before the end (step None): the park may still end partly in the nest
        if step is None or obs.time_left <= to_nest + self.config.park_margin + self.config.park_slack:
            return a.park
        return a.scan
