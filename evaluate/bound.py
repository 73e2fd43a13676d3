"""The strategy bound: the best score a plan reaches on a seed's table with ground truth and no opponent.

``python -m evaluate.bound --seeds 0 20`` prints the bound of seeds 0..19 and their mean.

The table is the seed's true start (every crate where it really lies, every pantry, the robot's
true pose, 100 s on the clock), the opponent left out; option times come from the executor's
calibrated model (``policies/data/option_times.json``: per option kind, the median duration
of options whose target lay within 0.3 m, and duration = a + b * straight-line distance for
the others). :func:`policies.search.search` plans fetches of up to
``carry_capacity`` crates, pantry and nest deliveries and the final park, once per ranking of a
small portfolio (the rate at which time is worth points, the worth of a crate held); the bound
is the best plan's predicted score. It is the score this executor could make if its options
took their modelled time and nothing stood in its way: a yardstick for the policies
(``evaluate`` reports each policy's ``share_of_bound``), not a guarantee, since the model's
residual spread is 1-1.5 s per option.

Tables are cached by content, so seeds whose start is the same (the default config has no
randomisation) cost one search per process.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from policies.search import CrateSpot, OptionTimes, PantrySpot, Plan, SearchConfig, Table, search

__all__ = ["BoundResult", "PORTFOLIO", "truth_table", "bound_of_table", "bound_for_env", "bound_for_seed", "main"]

PORTFOLIO: tuple[SearchConfig, ...] = tuple(
    SearchConfig(beam_width=128, rate=rate, carried_value=carried)
    for rate in (1.5, 2.0, 3.0) for carried in (1.0, 2.0, 3.0)
)
"""The search's rankings tried for the bound (the best plan of all counts)."""


@dataclass(frozen=True)
class BoundResult:
    """A seed's bound: predicted score [points], the plan, when it ends [s of match time]."""

    seed: int
    env_id: str
    score: int
    plan: Plan
    predicted_time_s: float


def truth_table(sim: Any) -> Table:
    """The search's table from a mission simulation's ground truth, opponent left out."""
    from eurobot_gym import rules
    from eurobot_gym.scoring import crate_pantry
    from eurobot_gym.world_model import in_scoring_zone

    team = sim.team
    ids, xy, _ = sim.world.crate_positions()
    crates = tuple(CrateSpot(int(i), round(float(x), 4), round(float(y), 4)) for i, (x, y) in zip(ids, xy.tolist())
                   if not in_scoring_zone(float(x), float(y), team) and crate_pantry(float(x), float(y)) is None)
    pose = sim.world.robot_pose(team)
    capacity = sim.config.world.gripper.carry_capacity
    return Table(
        robot=(round(pose.x, 4), round(pose.y, 4)),
        time_left=round(sim.time_left, 3),
        crates=crates,
        pantries=tuple(PantrySpot(p.id, *p.centre) for p in rules.PANTRIES),
        nest=rules.NESTS[team].centre,
        carried=len(sim.world.carried(team)),
        capacity=capacity,
    )


@functools.lru_cache(maxsize=64)
def bound_of_table(table: Table, times: OptionTimes | None = None) -> Plan:
    """The best plan of the portfolio's searches on ``table`` (cached by the table's content)."""
    times = times or OptionTimes.load()
    best: Plan | None = None
    for config in PORTFOLIO:
        plan = search(table, times, config)
        if best is None or plan.points > best.points or (plan.points == best.points and plan.time_s < best.time_s):
            best = plan
    assert best is not None
    return best


def bound_for_env(env: Any, seed: int) -> BoundResult:
    """The bound of an env just reset with ``seed`` (before its first step)."""
    base = env.unwrapped
    plan = bound_of_table(truth_table(base.sim))
    env_id = env.spec.id if env.spec else type(base).__name__
    return BoundResult(seed, env_id, int(round(plan.points)), plan, plan.time_s)


def bound_for_seed(seed: int, env_id: str = "EurobotMission-v0",
                   env_config: Mapping[str, Any] | None = None) -> BoundResult:
    """The bound of ``seed`` on ``env_id`` (with ``env_config`` overrides, e.g. randomisation)."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401

    env = gym.make(env_id, config=dict(env_config) if env_config else None)
    try:
        env.reset(seed=seed)
        return bound_for_env(env, seed)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluate.bound", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", nargs=2, type=int, default=[0, 20], metavar=("FIRST", "STOP"),
                   help="seeds FIRST .. STOP-1 (default: 0 20)")
    p.add_argument("--env", default="EurobotMission-v0", help="env id (default: EurobotMission-v0)")
    p.add_argument("--plan", action="store_true", help="print each seed's plan")
    args = p.parse_args(argv)
    first, stop = args.seeds
    if stop <= first:
        p.error(f"--seeds: STOP must be above FIRST (got {first} {stop})")
    scores = []
    t0 = time.perf_counter()
    for seed in range(first, stop):
        r = bound_for_seed(seed, args.env)
        scores.append(r.score)
        print(f"seed {seed}: bound {r.score} points, plan ends at {r.predicted_time_s:.1f} s, "
              f"{len(r.plan.steps)} options")
        if args.plan:
            for s in r.plan.steps:
                print(f"    {s.start_s:5.1f}-{s.end_s:5.1f} s  {s.kind.value:8s} {s.target:3d}  -> {s.points}")
    mean = sum(scores) / len(scores)
    print(f"mean bound over seeds {first}..{stop - 1} ({args.env}): {mean:.1f} points "
          f"(min {min(scores)}, max {max(scores)}; {time.perf_counter() - t0:.1f} s)")
    return 0 if math.isfinite(mean) else 1


if __name__ == "__main__":
    sys.exit(main())
