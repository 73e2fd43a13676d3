"""The option search: the best sequence of fetches, deliveries and the final park on a table of
known crates and pantries, under the executor's option time model.

A :class:`Table` is what the search knows (the robot's position and load, the clock, the crates
still to collect, what each pantry holds, our nest); :class:`OptionTimes` what each option costs
(``duration = a + b * straight-line distance`` per option kind, the fit that
``benchmarks.bench_executor --write`` stores in ``policies/data/option_times.json``).
:func:`search` runs a beam search over single options and returns the :class:`Plan` whose end
state scores most, in points gained from now (RULES.md, as :mod:`eurobot_gym.scoring` counts them):

* a crate delivered to a pantry is 3, plus 5 when it gives us the strict majority there (a
  lead of one counting a pantry's ``hold`` of the 5, where the opponent may come and take it);
* a crate put in our nest is 2 while fewer than 6 lie there;
* ending fully in the nest is 10 (a plan may end with PARK, reached before the end of the match
  by ``margin_s``); a crate still held at the end is worth nothing;
* the gripper holds ``capacity`` crates; a pantry takes ``pantry_capacity`` crates in all.

Where the robot stands after an option: a fetch stops ``fetch_stop`` short of the crate and a
delivery ``deliver_stop`` short of the pantry's centre (approach pose and back-off), on the side
the robot came from. Each beam layer adds one option to every plan in the beam and keeps the
``beam_width`` best by ``score now (parking if it still can) + carried_value * crates held -
rate * time used``; plans reaching the same state (crates left, pantry counts, load, last
option) keep the quickest. With a beam wider than the number of plans the search is exhaustive.
With ``batch_radius``, a plan holding a crate with room for more fetches a crate that near before
anything else. The search stops at ``budget_s`` of wall time or ``max_generated`` plans with the
best plan so far.
"""

from __future__ import annotations

import enum
import heapq
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from eurobot_gym.rules import POINTS

__all__ = [
    "DEFAULT_TIMES_PATH",
    "OptionTimes",
    "CrateSpot",
    "PantrySpot",
    "Table",
    "SearchConfig",
    "StepKind",
    "Step",
    "Plan",
    "search",
    "delivery_gain",
]

DEFAULT_TIMES_PATH = Path(__file__).resolve().parent / "data" / "option_times.json"


@dataclass(frozen=True)
class OptionTimes:
    """Option durations [s] as ``a + b * d``, d the straight-line distance [m] from where the
    option starts to its target.

    park: there is no fit of its own (PARK holds the robot until the end of the match, so its
    drive cannot be timed from the option's duration); a park is a delivery's drive to a
    facing pose without the place and the back-off: the delivery's fit less ``park_saving_s``,
    at ``park_per_m`` [s/m] if given (a park that comes too late loses 10 points: a caller
    may want it slower than the delivery's fit, fitted mostly on short drives).
    """

    fetch_s: float = 0.067
    fetch_per_m: float = 4.25
    deliver_s: float = 2.51
    deliver_per_m: float = 1.46
    park_saving_s: float = 1.0
    park_per_m: float | None = None
    near_m: float = 0.0
    fetch_near_s: float | None = None
    deliver_near_s: float | None = None

    @classmethod
    def load(cls, path: str | Path | None = None, two_part: bool = True) -> "OptionTimes":
        """The model of an option-times JSON file (default: the package's calibrated one).

        two_part: use the file's two-part fits where it has them (a target within ``near_m``
        takes the median time of such options, farther ones the line fitted on those alone);
        else, or in a file without them, the single line per kind.
        """
        p = Path(path) if path is not None else DEFAULT_TIMES_PATH
        doc = json.loads(p.read_text(encoding="utf-8"))
        if doc.get("format") != "eurobot-gym option times":
            raise ValueError(f"{p} is not an option-times file (format {doc.get('format')!r})")
        kinds = doc["kinds"]
        try:
            f, d = kinds["fetch"], kinds["deliver"]
            if two_part and all("far_intercept_s" in k for k in (f, d)):
                return cls(float(f["far_intercept_s"]), float(f["far_per_metre_s"]), float(d["far_intercept_s"]),
                           float(d["far_per_metre_s"]), near_m=float(f["near_m"]),
                           fetch_near_s=float(f["near_median_s"]), deliver_near_s=float(d["near_median_s"]))
            return cls(float(f["intercept_s"]), float(f["per_metre_s"]), float(d["intercept_s"]),
                       float(d["per_metre_s"]))
        except KeyError as err:
            raise ValueError(f"{p}: kinds.{err.args[0]} missing (need fetch and deliver fits)") from None

    def scaled(self, factor: float, park_per_m: float | None = None) -> "OptionTimes":
        """Every time of this model multiplied by ``factor``; the park at ``park_per_m`` [s/m] (scaled too) if given."""
        def mul(v: float | None) -> float | None:
            return None if v is None else v * factor

        per_m = self.park_per_m if park_per_m is None else park_per_m
        return OptionTimes(self.fetch_s * factor, self.fetch_per_m * factor, self.deliver_s * factor,
                           self.deliver_per_m * factor, self.park_saving_s * factor, mul(per_m), self.near_m,
                           mul(self.fetch_near_s), mul(self.deliver_near_s))

    def fetch(self, d: float) -> float:
        """Seconds to drive ``d`` [m] to a crate and pick it."""
        if self.fetch_near_s is not None and d <= self.near_m:
            return self.fetch_near_s
        return self.fetch_s + self.fetch_per_m * d

    def deliver(self, d: float) -> float:
        """Seconds to drive ``d`` [m] to a pantry (or the nest), place a crate and back off."""
        if self.deliver_near_s is not None and d <= self.near_m:
            return self.deliver_near_s
        return self.deliver_s + self.deliver_per_m * d

    def park(self, d: float) -> float:
        """Seconds to drive ``d`` [m] into the nest and face the audience."""
        per_m = self.deliver_per_m if self.park_per_m is None else self.park_per_m
        return max(0.0, self.deliver_s + per_m * d - self.park_saving_s)


@dataclass(frozen=True)
class CrateSpot:
    """A crate to collect: ``target`` names it to the caller (an observation slot), (x, y) [m];
    extra_s: time a fetch of it takes beyond the model (the opponent in the way, say) [s]."""

    target: int
    x: float
    y: float
    extra_s: float = 0.0


@dataclass(frozen=True)
class PantrySpot:
    """A pantry we may deliver to: id, centre (x, y) [m], crates of our and their colour in it;
    extra_s: time a delivery to it takes beyond the model [s]; now: whether the first option of
    a plan may deliver to it (False: only later ones, e.g. a pantry the robot has not seen yet
    but will have by then); hold: the share of the majority's points a lead of one crate is
    worth (1: it holds to the end; less where the opponent may come and tie or take it; a lead
    of two always counts in full)."""

    id: int
    x: float
    y: float
    ours: int = 0
    theirs: int = 0
    extra_s: float = 0.0
    now: bool = True
    hold: float = 1.0


@dataclass(frozen=True)
class Table:
    """What the search plans on (map frame, metres, seconds).

    robot: the robot's position; time_left: match time left; carried: crates held;
    capacity: crates the gripper holds; nest: where nest deliveries and the park go;
    nest_crates: crates already in our nest.
    """

    robot: tuple[float, float]
    time_left: float
    crates: tuple[CrateSpot, ...]
    pantries: tuple[PantrySpot, ...]
    nest: tuple[float, float]
    carried: int = 0
    capacity: int = 4
    nest_crates: int = 0


@dataclass(frozen=True)
class SearchConfig:
    """How the search runs.

    beam_width: plans kept per layer [-]; fetch_branching: the nearest crates tried as the next
    fetch [-]; pantry_capacity: crates a pantry holds in all [-]; margin_s: slack a plan keeps
    before the end of the match when it parks [s]; rate: the worth of a second saved when plans
    are ranked [points/s]; carried_value: the worth of a crate held when plans are ranked
    [points]; fetch_stop, deliver_stop: how far short of its target an option leaves the robot
    [m]; park: whether plans may end with PARK; nest: whether nest deliveries are tried;
    budget_s: wall time after which the search returns its best plan so far [s] (None: no limit;
    the first layer runs whatever the budget); max_generated: plans generated after which it
    does so [-] (None: no limit; unlike the wall time, the same on every machine);
    batch_radius: while the gripper holds a crate and has room, a crate within this distance of
    the robot is fetched before anything else (0: off) [m] (each trip between crates and
    pantries risks a failed option or the opponent in the way, which the time model averages out).
    """

    beam_width: int = 64
    fetch_branching: int = 6
    pantry_capacity: int = 4
    margin_s: float = 1.0
    rate: float = 1.0
    carried_value: float = 4.0
    fetch_stop: float = 0.215
    deliver_stop: float = 0.31
    park: bool = True
    nest: bool = True
    budget_s: float | None = None
    max_generated: int | None = None
    batch_radius: float = 0.0

    def __post_init__(self) -> None:
        if self.beam_width < 1:
            raise ValueError(f"beam_width must be >= 1 (got {self.beam_width})")
        if self.fetch_branching < 1:
            raise ValueError(f"fetch_branching must be >= 1 (got {self.fetch_branching})")
        if self.pantry_capacity < 1:
            raise ValueError(f"pantry_capacity must be >= 1 (got {self.pantry_capacity})")


class StepKind(enum.Enum):
    """The options a plan is made of."""

    FETCH = "fetch"
    DELIVER = "deliver"
    NEST = "nest"
    PARK = "park"


@dataclass(frozen=True)
class Step:
    """One option of a plan: kind, target (crate target or pantry id; -1 for nest and park),
    when it starts and ends [s from now], and the points gained once it is done."""

    kind: StepKind
    target: int
    start_s: float
    end_s: float
    points: float


@dataclass(frozen=True)
class Plan:
    """The best plan found: its steps, the points its end state gains [-] (whole points unless a
    pantry's ``hold`` is below 1), when its last step
    ends [s from now], the plans the search generated [-], and whether the search ran to its end
    (False: stopped by ``budget_s``)."""

    steps: tuple[Step, ...]
    points: float
    time_s: float
    generated: int = 0
    complete: bool = True

    @property
    def first(self) -> Step | None:
        """The step to take now, if any."""
        return self.steps[0] if self.steps else None


def delivery_gain(ours: int, theirs: int, hold: float = 1.0) -> float:
    """Points one more crate of ours brings a pantry holding ``ours`` and ``theirs``: 3, plus 5 if
    it gives us the strict majority (a lead of one counting ``hold`` of the 5, see PantrySpot)."""
    def majority(lead: int) -> float:
        return POINTS.pantry_majority if lead >= 2 else POINTS.pantry_majority * hold if lead == 1 else 0.0

    if hold == 1.0:
        return POINTS.crate_in_pantry + (POINTS.pantry_majority if ours + 1 > theirs and not ours > theirs else 0)
    return POINTS.crate_in_pantry + majority(ours + 1 - theirs) - majority(ours - theirs)


class _Node:
    __slots__ = ("points", "t", "x", "y", "carried", "left", "ours", "total", "nest", "parent", "kind", "target",
                 "start", "final", "key")

    def __init__(self, points, t, x, y, carried, left, ours, total, nest, parent, kind, target, start):
        self.points = points
        self.t = t
        self.x = x
        self.y = y
        self.carried = carried
        self.left = left  # bit i set: crate i of the table is still to collect
        self.ours = ours
        self.total = total
        self.nest = nest
        self.parent = parent
        self.kind = kind
        self.target = target
        self.start = start
        self.final = 0  # points if the plan ended here (parking if it can)
        self.key = 0.0


def _stop_short(sx: float, sy: float, tx: float, ty: float, stop: float) -> tuple[float, float]:
    """Where a robot driving from (sx, sy) stops ``stop`` short of (tx, ty)."""
    dx, dy = sx - tx, sy - ty
    d = math.hypot(dx, dy)
    if d <= stop:
        return sx, sy
    return tx + dx * stop / d, ty + dy * stop / d


def search(table: Table, times: OptionTimes, config: SearchConfig = SearchConfig()) -> Plan:
    """The plan whose end state gains most points, found by beam search (see the module's notes)."""
    t_start = time.perf_counter()
    cfg = config
    crates = table.crates
    pantries = table.pantries
    nx, ny = table.nest
    horizon = table.time_left
    park_points = POINTS.robot_fully_in_nest if cfg.park else 0
    cap = table.capacity
    fetch = times.fetch
    deliver = times.deliver

    def finish(node: _Node) -> None:
        final = node.points
        if park_points and node.t + times.park(math.hypot(node.x - nx, node.y - ny)) + cfg.margin_s <= horizon:
            final += park_points
        node.final = final
        node.key = final + cfg.carried_value * node.carried - cfg.rate * node.t

    root = _Node(0, 0.0, table.robot[0], table.robot[1], table.carried, (1 << len(crates)) - 1,
                 tuple(p.ours for p in pantries), tuple(p.ours + p.theirs for p in pantries), table.nest_crates,
                 None, None, -1, 0.0)
    finish(root)
    best = root
    beam = [root]
    generated = 1
    complete = True
    while beam:
        # the first layer always runs: a plan that can take an option has a first step
        if generated > 1 and ((cfg.max_generated is not None and generated >= cfg.max_generated)
                              or (cfg.budget_s is not None and time.perf_counter() - t_start > cfg.budget_s)):
            complete = False
            break
        children: dict[tuple, _Node] = {}

        def add(child: _Node) -> None:
            finish(child)
            sig = (child.left, child.ours, child.nest, child.carried, child.kind, child.target)
            old = children.get(sig)
            if old is None or child.t < old.t:
                children[sig] = child

        for node in beam:
            x, y, t = node.x, node.y, node.t
            if node.carried < cap and node.left:
                near = []
                left = node.left
                i = 0
                while left:
                    if left & 1:
                        c = crates[i]
                        near.append((math.hypot(c.x - x, c.y - y), i))
                    left >>= 1
                    i += 1
                nearest = heapq.nsmallest(cfg.fetch_branching, near)
                batching = cfg.batch_radius > 0.0 and node.carried > 0 and bool(nearest) and nearest[0][0] <= cfg.batch_radius
                if batching:
                    nearest = [n for n in nearest if n[0] <= cfg.batch_radius]
                fetched = 0
                for d, i in nearest:
                    c = crates[i]
                    end = t + fetch(d) + c.extra_s
                    if end > horizon:
                        continue
                    fetched += 1
                    px, py = _stop_short(x, y, c.x, c.y, cfg.fetch_stop)
                    add(_Node(node.points, end, px, py, node.carried + 1, node.left & ~(1 << i), node.ours,
                              node.total, node.nest, node, StepKind.FETCH, c.target, t))
                batching = batching and fetched > 0  # no time left for the near crate: deliver instead
            else:
                batching = False
            if node.carried > 0 and not batching:
                for j, p in enumerate(pantries):
                    if node.total[j] >= cfg.pantry_capacity or (node is root and not p.now):
                        continue
                    end = t + deliver(math.hypot(p.x - x, p.y - y)) + p.extra_s
                    if end > horizon:
                        continue
                    ours = node.ours[j]
                    gain = delivery_gain(ours, node.total[j] - ours, p.hold)
                    px, py = _stop_short(x, y, p.x, p.y, cfg.deliver_stop)
                    add(_Node(node.points + gain, end, px, py, node.carried - 1, node.left,
                              node.ours[:j] + (ours + 1,) + node.ours[j + 1:],
                              node.total[:j] + (node.total[j] + 1,) + node.total[j + 1:], node.nest, node,
                              StepKind.DELIVER, p.id, t))
                if cfg.nest and node.nest < POINTS.max_nest_crates:
                    end = t + deliver(math.hypot(nx - x, ny - y))
                    if end <= horizon:
                        px, py = _stop_short(x, y, nx, ny, cfg.deliver_stop)
                        add(_Node(node.points + POINTS.crate_in_nest, end, px, py, node.carried - 1, node.left,
                                  node.ours, node.total, node.nest + 1, node, StepKind.NEST, -1, t))
        generated += len(children)
        if not children:
            break
        for n in children.values():
            if n.final > best.final or (n.final == best.final and n.t < best.t):
                best = n
        beam = heapq.nlargest(cfg.beam_width, children.values(), key=lambda n: n.key)
    return _plan_of(best, table, times, cfg, park_points, generated, complete)


def _plan_of(node: _Node, table: Table, times: OptionTimes, cfg: SearchConfig, park_points: int, generated: int,
             complete: bool) -> Plan:
    steps: list[Step] = []
    n = node
    while n.parent is not None:
        steps.append(Step(n.kind, n.target, n.start, n.t, n.points))
        n = n.parent
    steps.reverse()
    end = node.t
    if park_points and node.final > node.points:
        nx, ny = table.nest
        end = node.t + times.park(math.hypot(node.x - nx, node.y - ny))
        steps.append(Step(StepKind.PARK, -1, node.t, end, node.final))
    return Plan(tuple(steps), node.final, end, generated, complete)
