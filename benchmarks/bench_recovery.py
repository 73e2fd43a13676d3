"""Recovery benchmark: the navigator's recovery behaviours against the previous recovery, same seeds.

Run: ``python -m benchmarks.bench_recovery [--episodes 20] [--seed 3000] [--workers 2]
[--policies greedy heuristic] [--only ram]`` (``--only``: the conditions whose name contains
one of the given words, plus the fault-free one; ``--verbose``: one line per episode).

Each policy plays EurobotMission-v0 fault-free, against a ramming opponent and with 3 %
spurious LiDAR returns, once with ``executor.recovery`` as configured by default (the
behaviour sequence) and once with ``executor.recovery.enabled: false`` (the previous recovery:
back up and turn when blocked, a failed plan fails at once; the same episodes, bit for bit, as
before the sequence existed). Per condition, policy and recovery: mean score, the worst seed,
the share of the fault-free mean score, contacts with the opponent (robot-robot contact starts)
and ``info["collisions"]`` (robot-robot and robot-wall contacts of both robots), failed options
and recovery behaviours run per match (by behaviour). Targets (ramming opponent, behaviour
sequence): mean score at least half the fault-free one; no more opponent contacts than
fault-free; and the fault-free score not below the previous recovery's.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from collections import Counter
from typing import Any

import numpy as np

from benchmarks.support.report import Figure, format_table

CONDITIONS: dict[str, dict[str, Any]] = {
    "fault-free": {},
    "ramming opponent": {"faults": {"opponent": {"behaviour": "ram"}}},
    "3% spurious returns": {"faults": {"lidar": {"spurious": 0.03}}},
}
RECOVERIES: dict[str, dict[str, Any]] = {
    "previous": {"executor": {"recovery": {"enabled": False}}},
    "sequence": {},
}


def env_config(condition: str, recovery: str) -> dict[str, Any]:
    """The env config of one condition with one recovery."""
    return {**CONDITIONS[condition], **RECOVERIES[recovery]}


def episode(job: tuple[str, str, str, int]) -> dict[str, Any]:
    """One match: score, contacts, failed options and recoveries."""
    condition, recovery, policy, seed = job
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from eurobot_gym.world import ContactKind

    env = gym.make("EurobotMission-v0", config=env_config(condition, recovery))
    pol = policies.make(policy, env)
    obs, info = env.reset(seed=seed)
    failed = 0
    done = False
    while not done:
        a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
        obs, _, term, trunc, info = env.step(a)
        failed += int(info["option_outcome"] in ("failed", "timeout"))
        done = term or trunc
    sim = env.unwrapped.sim
    return {"condition": condition, "recovery": recovery, "policy": policy, "seed": seed,
            "score": int(info["score"]), "opponent_contacts": int(sim.world.contacts[ContactKind.ROBOT_ROBOT]),
            "collisions": int(info["collisions"]), "failed": failed, "recoveries": dict(info["recoveries_total"])}


def table(results: list[dict[str, Any]], policies: list[str], conditions: list[str]) -> str:
    """A Markdown table, one row per condition, policy and recovery."""
    lines = ["| condition | policy | recovery | mean score | worst (seed) | share of fault-free | "
             "opponent contacts | collisions | failed options | recoveries per match |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    by = {}
    for r in results:
        by.setdefault((r["condition"], r["policy"], r["recovery"]), []).append(r)
    for policy in policies:
        for condition in conditions:
            for recovery in RECOVERIES:
                rs = sorted(by.get((condition, policy, recovery), []), key=lambda r: r["seed"])
                if not rs:
                    continue
                ref = by.get(("fault-free", policy, recovery), [])
                ref_mean = float(np.mean([r["score"] for r in ref])) if ref else float("nan")
                scores = [r["score"] for r in rs]
                worst = min(rs, key=lambda r: r["score"])
                counts: Counter[str] = Counter()
                for r in rs:
                    counts.update(r["recoveries"])
                per_match = ", ".join(f"{k} {v / len(rs):.1f}" for k, v in counts.items()) or "-"
                share = np.mean(scores) / ref_mean if ref_mean > 0 else float("nan")
                lines.append(
                    f"| {condition} | {policy} | {recovery} | {np.mean(scores):.1f} | {worst['score']} ({worst['seed']}) | "
                    f"{share:.0%} | {np.mean([r['opponent_contacts'] for r in rs]):.1f} | "
                    f"{np.mean([r['collisions'] for r in rs]):.1f} | {np.mean([r['failed'] for r in rs]):.1f} | "
                    f"{per_match} |")
    return "\n".join(lines)


def run_episodes(episodes: int = 20, workers: int = 2, seed: int = 3000,
                 policies: tuple[str, ...] = ("greedy", "heuristic"), only: list[str] | None = None,
                 verbose: bool = False) -> tuple[list[dict[str, Any]], list[str]]:
    """Every (condition, recovery, policy, seed) match; the results and the conditions run."""
    conditions = [c for c in CONDITIONS if c == "fault-free" or not only
                  or any(w.lower() in c.lower() for w in only)]
    jobs = [(c, rec, p, s) for c in conditions for rec in RECOVERIES for p in policies
            for s in range(seed, seed + episodes)]
    results = []
    with mp.get_context("spawn").Pool(workers) as pool:
        for r in pool.imap_unordered(episode, jobs):
            results.append(r)
            if verbose:
                print(f"{r['condition']:<20} {r['recovery']:<8} {r['policy']:<9} seed {r['seed']}: score {r['score']}, "
                      f"opponent contacts {r['opponent_contacts']}, failed {r['failed']}, {r['recoveries']}", flush=True)
    return results, conditions


def figures(results: list[dict[str, Any]], policies: tuple[str, ...]) -> list[Figure]:
    """The targets as figures: per policy, the fault-free score against the previous recovery's,
    the ramming opponent's share of the fault-free score and its opponent contacts."""
    def of(condition: str, policy: str, recovery: str, key: str) -> float:
        vals = [r[key] for r in results if (r["condition"], r["policy"], r["recovery"]) == (condition, policy, recovery)]
        return float(np.mean(vals)) if vals else float("nan")

    out = []
    for p in policies:
        ff, ff_prev = of("fault-free", p, "sequence", "score"), of("fault-free", p, "previous", "score")
        out.append(Figure(f"{p} fault-free: mean score", ff, "points", ff_prev, higher_is_better=True,
                          note="target: the previous recovery's"))
        ram = of("ramming opponent", p, "sequence", "score")
        if not np.isnan(ram):
            out.append(Figure(f"{p} ramming opponent: share of the fault-free score", ram / ff if ff > 0 else float("nan"),
                              "", 0.5, higher_is_better=True,
                              note=f"previous recovery {of('ramming opponent', p, 'previous', 'score'):.1f} points"))
            out.append(Figure(f"{p} ramming opponent: opponent contacts per match",
                              of("ramming opponent", p, "sequence", "opponent_contacts"), "",
                              of("fault-free", p, "sequence", "opponent_contacts"), note="target: fault-free"))
        spur = of("3% spurious returns", p, "sequence", "score")
        if not np.isnan(spur):
            out.append(Figure(f"{p} 3% spurious returns: mean score", spur, "points",
                              note=f"previous recovery {of('3% spurious returns', p, 'previous', 'score'):.1f}"))
    return out


def run(episodes: int = 20, workers: int = 2, seed: int = 3000,
        policies: tuple[str, ...] = ("greedy", "heuristic"), only: list[str] | None = None) -> list[Figure]:
    """The benchmark's figures (for ``python -m evaluate.benchmark``)."""
    results, _ = run_episodes(episodes, workers, seed, policies, only)
    return figures(results, policies)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=3000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policies", nargs="+", default=["greedy", "heuristic"])
    parser.add_argument("--only", nargs="+", metavar="WORD",
                        help="run only the conditions whose name contains one of these words (and fault-free)")
    parser.add_argument("--verbose", action="store_true", help="print one line per episode")
    args = parser.parse_args()
    policies = tuple(args.policies)
    results, conditions = run_episodes(args.episodes, args.workers, args.seed, policies, args.only, args.verbose)
    print(f"### Recovery (EurobotMission-v0, seeds {args.seed}-{args.seed + args.episodes - 1})\n")
    print(table(results, list(policies), conditions))
    print()
    print(format_table("Recovery targets", figures(results, policies)))


if __name__ == "__main__":
    main()
