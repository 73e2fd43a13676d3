"""Executor calibration: what each option costs in match time, and where the time goes.

Run: ``python -m benchmarks.bench_executor [--quick] [--episodes 20] [--workers 2]
[--policies heuristic greedy] [--write PATH]``
(20 seeds from 5000 per policy; ``--quick``: 5; ``--write``: store the fitted
time model as JSON, the file the strategy tools read:
``policies/data/option_times.json`` with ``--write default``).

Every option of full matches (EurobotMission-v0, greedy opponent) is timed
tick by tick. Each control period of an option is put in one phase:

* ``gripper``: the gripper picks or places (the base stands still);
* ``recovery``: the navigator runs a recovery behaviour;
* ``turn``: turning on the spot (|v| < 2 cm/s, |w| > 0.05 rad/s);
* ``stand``: neither (a failed plan's hold, waiting, settling);
* ``slow``: driving below 90 % of the controller's cruise speed (starting,
  slowing near the goal, curves, the costmap's speed regulation);
* ``cruise``: driving at cruise speed.

The fixed cost of an option is its duration minus the time the path its
robot drove would take at cruise speed (``desired_linear_vel``): what a
robot spends besides covering the ground. Figures (successful options): the
median fixed cost of fetches and of deliveries, with the targets of 2 s and
2.5 s, the mean share of each phase, and a least-squares time model per
option kind: duration = a + b * (straight-line distance from the option's
start to its target), which ``--write`` stores with the residual spread and
the number of options behind it, and a two-part model: the median duration of
options whose target lay within 0.3 m (a crate beside the one just picked) and
a line fitted on the others (``near_*``, ``far_*`` keys).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.support.report import Figure, format_table

FIRST_SEED = 5000
PHASES = ("gripper", "recovery", "turn", "stand", "slow", "cruise")
KINDS = ("fetch", "deliver", "deliver_nest")
TARGETS = {"fetch": 2.0, "deliver": 2.5}
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "policies" / "data" / "option_times.json"


def _kind_and_target(sim: Any, option: Any) -> tuple[str | None, tuple[float, float] | None]:
    """The option's kind as this benchmark names it, and where its target lies as the robot
    believes it when the option starts."""
    from eurobot_gym import rules
    from eurobot_gym.mission import OptionKind

    if option.kind is OptionKind.FETCH:
        c = sim.world_model.crate(option.target)
        return "fetch", None if c is None else (c.x, c.y)
    if option.kind is OptionKind.DELIVER:
        p = sim.world_model.pantries.get(option.target)
        return "deliver", None if p is None else (p.x, p.y)
    if option.kind is OptionKind.DELIVER_NEST:
        return "deliver_nest", rules.NESTS[sim.team].centre
    return None, None


def episode(job: tuple[str, int]) -> list[dict[str, Any]]:
    """Every option of one match of ``policy`` on ``seed``: kind, outcome, duration, distances, phase times."""
    policy, seed = job
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from eurobot_gym.navigator import NavStatus
    from nav_core.geometry import Twist2D

    env = gym.make("EurobotMission-v0")
    pol = policies.make(policy, env)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    sim = base.sim
    dt = sim.config.executor.control_period
    cruise = sim.config.nav.controller.desired_linear_vel
    phases = dict.fromkeys(PHASES, 0.0)
    driven = [0.0, sim.world.robot_pose(sim.team)]  # this option's path length [m], the last pose
    match = base.match
    tick = match.tick

    def timed_tick(cmds: Any) -> None:  # observes each control period; the tick itself is unchanged
        cmd = cmds.get(sim.team, Twist2D(0.0, 0.0))
        if sim.world.is_busy(sim.team):
            phase = "gripper"
        elif sim.navigator.status is NavStatus.RECOVERING:
            phase = "recovery"
        elif abs(cmd.v) < 0.02:
            phase = "turn" if abs(cmd.omega) > 0.05 else "stand"
        else:
            phase = "cruise" if abs(cmd.v) >= 0.9 * cruise else "slow"
        phases[phase] += dt
        tick(cmds)
        p, b = driven[1], sim.world.robot_pose(sim.team)
        driven[0] += math.hypot(b.x - p.x, b.y - p.y)
        driven[1] = b

    match.tick = timed_tick
    rows: list[dict[str, Any]] = []
    done = False
    while not done:
        a, _ = pol.predict(obs, action_masks=base.action_masks())
        a = int(a)
        start = sim.world.robot_pose(sim.team)
        kind, target = _kind_and_target(sim, base.actions.option(a))
        for k in phases:
            phases[k] = 0.0
        driven[:] = [0.0, start]
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
        if kind is None or target is None or not info.get("action_valid", True):
            continue
        path = driven[0]
        duration = float(info["option_duration_s"])
        rows.append({
            "policy": policy, "seed": seed, "kind": kind, "outcome": info["option_outcome"],
            "duration": duration, "straight": math.hypot(target[0] - start.x, target[1] - start.y),
            "path": path, "fixed": duration - path / cruise, "match_over": info["sim_time_s"] >= 99.999,
            **{f"t_{k}": v for k, v in phases.items()},
        })
    env.close()
    return rows


NEAR_M = 0.3
"""Targets nearer than this [m] (a crate beside the one just picked, within the gripper's reach)
are timed apart from the others in the two-part model."""


def _line(d: np.ndarray, t: np.ndarray) -> tuple[float, float, float]:
    """Least squares t = a + b d: (a, b, residual sd)."""
    if len(d) < 3:
        return float(np.mean(t)) if len(t) else 0.0, 0.0, 0.0
    A = np.column_stack((np.ones_like(d), d))
    (a, b), *_ = np.linalg.lstsq(A, t, rcond=None)
    resid = t - (a + b * d)
    return float(a), float(b), float(resid.std(ddof=2))


def fit(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Least squares duration = a + b * straight-line distance, with the residual spread; and a
    two-part model: the median duration of options whose target lay within NEAR_M (``near_*``),
    a line fitted on the others (``far_*``)."""
    d = np.array([r["straight"] for r in rows])
    t = np.array([r["duration"] for r in rows])
    a, b, sd = _line(d, t)
    near = d <= NEAR_M
    fa, fb, fsd = _line(d[~near], t[~near])
    return {"intercept_s": a, "per_metre_s": b, "residual_sd_s": sd,
            "median_fixed_s": float(np.median([r["fixed"] for r in rows])), "n": len(rows),
            "near_m": NEAR_M, "near_median_s": float(np.median(t[near])) if near.any() else fa + fb * NEAR_M,
            "near_n": int(near.sum()), "far_intercept_s": fa, "far_per_metre_s": fb, "far_residual_sd_s": fsd}


def summarise(rows: list[dict[str, Any]], policies_run: list[str], seeds: list[int]) -> tuple[list[Figure], dict]:
    figures: list[Figure] = []
    model: dict[str, Any] = {}
    ok = [r for r in rows if r["outcome"] == "reached" and not r["match_over"]]
    by_kind: dict[str, list[dict]] = defaultdict(list)
    for r in ok:
        by_kind[r["kind"]].append(r)
    for kind in KINDS:
        rs = by_kind.get(kind, [])
        if len(rs) < 3:
            continue
        m = fit(rs)
        model[kind] = m
        total = sum(r["duration"] for r in rs)
        shares = ", ".join(f"{p} {100 * sum(r['t_' + p] for r in rs) / total:.0f}%" for p in PHASES)
        per_option = ", ".join(f"{p} {np.mean([r['t_' + p] for r in rs]):.2f}" for p in PHASES)
        figures.append(Figure(f"{kind}: median fixed cost (duration - path / cruise speed)", m["median_fixed_s"], "s",
                              TARGETS.get(kind), note=f"{m['n']} successful options; mean seconds per option: {per_option}"))
        figures.append(Figure(f"{kind}: time model a + b d (least squares, d straight-line)", m["intercept_s"], "s",
                              note=f"b = {m['per_metre_s']:.2f} s/m, residual sd {m['residual_sd_s']:.2f} s; "
                                   f"time shares {shares}"))
    failed = [r for r in rows if r["outcome"] in ("failed", "timeout")]
    figures.append(Figure("options failed or timed out per match", len(failed) / max(1, len(seeds) * len(policies_run)),
                          "", note=f"{sum(r['duration'] for r in failed) / max(1, len(seeds) * len(policies_run)):.1f} s "
                                   "of match time per match"))
    return figures, model


def run(episodes: int = 20, workers: int = 2, policies_run: tuple[str, ...] = ("heuristic", "greedy"),
        write: str | None = None) -> list[Figure]:
    """The figures over ``episodes`` seeds per policy; with ``write``, the time model stored there
    (``"default"``: :data:`DEFAULT_MODEL`)."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1 (got {episodes})")
    seeds = list(range(FIRST_SEED, FIRST_SEED + episodes))
    jobs = [(p, s) for p in policies_run for s in seeds]
    t0 = time.perf_counter()
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            results = pool.map(episode, jobs, chunksize=1)
    else:
        results = [episode(j) for j in jobs]
    rows = [r for rs in results for r in rs]
    figures, model = summarise(rows, list(policies_run), seeds)
    figures.append(Figure(f"wall time, {len(jobs)} matches on {workers} workers", time.perf_counter() - t0, "s"))
    if write:
        from eurobot_gym.files import write_atomic
        from eurobot_gym.provenance import code_fingerprint

        path = DEFAULT_MODEL if write == "default" else Path(write)
        doc = {"format": "eurobot-gym option times", "version": 1, "env_id": "EurobotMission-v0",
               "policies": list(policies_run), "seeds": [seeds[0], seeds[-1]], "code": code_fingerprint(),
               "kinds": model}
        write_atomic(path, (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
        print(f"time model written to {path}")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=None, help="seeds from 5000 per policy (default 20)")
    parser.add_argument("--quick", action="store_true", help="5 seeds")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policies", nargs="+", default=["heuristic", "greedy"])
    parser.add_argument("--write", default=None, metavar="PATH",
                        help="store the time model as JSON ('default': policies/data/option_times.json)")
    args = parser.parse_args()
    n = args.episodes or (5 if args.quick else 20)
    if n < 1:
        parser.error("--episodes must be at least 1")
    figures = run(n, args.workers, tuple(args.policies), args.write)
    print(format_table(f"Option times (EurobotMission-v0, {', '.join(args.policies)}, "
                       f"seeds {FIRST_SEED}-{FIRST_SEED + n - 1})", figures))


if __name__ == "__main__":
    main()
