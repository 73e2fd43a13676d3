"""Round-robin tournament: every pair of policies on paired seeds, both colours, with Bradley-Terry ratings.

``python -m evaluate.tournament --policies greedy heuristic planner ppo:PATH --episodes 20 --seed 7000
--out reports/tournament [--resume | --overwrite]``

For every pair (A, B) of the listed policies and each colour of A (blue,
yellow), one ``python -m evaluate`` run plays A against B as its opponent
(``--opponent B``, the env's ``world.team`` set to A's colour) on the same
seeds, in ``<out>/runs/<A>__vs__<B>__<colour>/`` with that run's own
manifest: resuming, refusals and the output-folder rules are evaluate's,
run by run. Every pairing therefore plays the same seeds as every other.

The summary (``tournament.json``, ``tournament.md``, and the table printed):

* per pair: mean score difference A - B with a 95% bootstrap interval over
  the matches, A's win rate (a draw counts half) with a Wilson interval;
* per policy: a Bradley-Terry rating on the Elo scale (400 log10 odds;
  the mean rating is 1500) fitted to the win counts of all pairs (draws
  half), with a 95% interval from refitting on matches resampled within
  each pairing, and its mean score difference over all its matches.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bradley_terry", "main", "pairings", "summarise"]

COLOURS = ("blue", "yellow")


def _label(spec: str) -> str:
    from .runner import policy_label

    return policy_label(spec)


def _folder_name(a: str, b: str, colour: str) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in f"{_label(a)}__vs__{_label(b)}__{colour}")
    return safe


def pairings(policies: list[str]) -> list[tuple[str, str, str]]:
    """(A, B, A's colour) for every unordered pair, A before B in the list, both colours."""
    return [(a, b, c) for a, b in itertools.combinations(policies, 2) for c in COLOURS]


def bradley_terry(wins: np.ndarray, iterations: int = 2000, tol: float = 1e-10) -> np.ndarray:
    """Bradley-Terry strengths from a matrix of wins (``wins[i, j]``: i's wins over j, draws counted half).

    Minorisation-maximisation (Hunter 2004), with half a win added each way
    between every pair that met so that a policy that never lost keeps a
    finite strength; returns ratings on the Elo scale, mean 1500.
    """
    w = np.asarray(wins, dtype=float)
    n = w.shape[0]
    games = w + w.T
    met = games > 0
    w = w + 0.5 * met
    games = w + w.T
    p = np.ones(n)
    total_wins = w.sum(1)
    np.fill_diagonal(games, 0.0)
    for _ in range(iterations):
        denom = (games / (p[:, None] + p[None, :])).sum(1)
        new = np.where(denom > 0, total_wins / np.where(denom > 0, denom, 1.0), p)
        new /= math.exp(np.mean(np.log(new)))
        if np.max(np.abs(new - p)) < tol:
            p = new
            break
        p = new
    ratings = 400.0 * np.log10(p)
    return ratings - ratings.mean() + 1500.0


def _read_matches(run: Path, label: str) -> dict[int, tuple[float, float]]:
    """seed -> (A's score, B's score) of one run's episodes.csv."""
    out: dict[int, tuple[float, float]] = {}
    with open(run / "episodes.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["policy"] == label:
                out[int(row["seed"])] = (float(row["score"]), float(row["opponent_score"]))
    return out


def summarise(policies: list[str], matches: dict[tuple[str, str, str], dict[int, tuple[float, float]]],
              n_resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The pair table and the ratings from every pairing's matches (see the module docstring)."""
    from .stats import bootstrap_mean_ci, wilson_interval

    rng = np.random.default_rng(seed)
    index = {p: i for i, p in enumerate(policies)}
    n = len(policies)

    def win_matrix(samples: dict[tuple[str, str, str], np.ndarray]) -> np.ndarray:
        w = np.zeros((n, n))
        for (a, b, _), m in samples.items():
            diff = m[:, 0] - m[:, 1]
            w[index[a], index[b]] += float((diff > 0).sum() + 0.5 * (diff == 0).sum())
            w[index[b], index[a]] += float((diff < 0).sum() + 0.5 * (diff == 0).sum())
        return w

    arrays = {k: np.array([v[s] for s in sorted(v)], dtype=float) for k, v in matches.items() if v}
    pairs = []
    for a, b in itertools.combinations(policies, 2):
        both = [arrays[(a, b, c)] for c in COLOURS if (a, b, c) in arrays]
        if not both:
            continue
        m = np.concatenate(both)
        diff = m[:, 0] - m[:, 1]
        wins = float((diff > 0).sum() + 0.5 * (diff == 0).sum())
        ci = bootstrap_mean_ci(diff, rng, n_resamples)
        lo, hi = wilson_interval(wins, len(diff))
        pairs.append({"a": _label(a), "b": _label(b), "matches": int(len(diff)), "mean_difference": ci.mean,
                      "difference_ci": [ci.low, ci.high], "a_win_rate": wins / len(diff), "a_win_rate_ci": [lo, hi],
                      "a_mean_score": float(m[:, 0].mean()), "b_mean_score": float(m[:, 1].mean())})
    ratings = bradley_terry(win_matrix(arrays))
    boots = np.empty((n_resamples, n))
    for k in range(n_resamples):
        sample = {key: m[rng.integers(0, len(m), len(m))] for key, m in arrays.items()}
        boots[k] = bradley_terry(win_matrix(sample), iterations=300, tol=1e-8)
    table = []
    for p in policies:
        i = index[p]
        diffs = [m[:, 0] - m[:, 1] for (a, _, _), m in arrays.items() if a == p]
        diffs += [m[:, 1] - m[:, 0] for (_, b, _), m in arrays.items() if b == p]
        all_diffs = np.concatenate(diffs) if diffs else np.zeros(0)
        table.append({"policy": _label(p), "rating": float(ratings[i]),
                      "rating_ci": [float(np.quantile(boots[:, i], 0.025)), float(np.quantile(boots[:, i], 0.975))],
                      "matches": int(all_diffs.size),
                      "mean_difference": float(all_diffs.mean()) if all_diffs.size else math.nan})
    table.sort(key=lambda r: -r["rating"])
    return {"ratings": table, "pairs": pairs}


def _format(summary: dict[str, Any], header: str) -> str:
    lines = [header, "", "| policy | rating [95% CI] | matches | mean score difference |", "|---|---:|---:|---:|"]
    for r in summary["ratings"]:
        lo, hi = r["rating_ci"]
        lines.append(f"| {r['policy']} | {r['rating']:.0f} [{lo:.0f}, {hi:.0f}] | {r['matches']} | "
                     f"{r['mean_difference']:+.1f} |")
    lines += ["", "| A | B | matches | A - B [95% CI] | A's win rate [95% CI] | A / B mean score |",
              "|---|---|---:|---:|---:|---:|"]
    for p in summary["pairs"]:
        lo, hi = p["difference_ci"]
        wl, wh = p["a_win_rate_ci"]
        lines.append(f"| {p['a']} | {p['b']} | {p['matches']} | {p['mean_difference']:+.1f} [{lo:+.1f}, {hi:+.1f}] | "
                     f"{100 * p['a_win_rate']:.0f}% [{100 * wl:.0f}, {100 * wh:.0f}] | "
                     f"{p['a_mean_score']:.1f} / {p['b_mean_score']:.1f} |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m evaluate.tournament", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--policies", nargs="+", required=True, metavar="POLICY",
                   help="two or more policies (as evaluate takes them); each plays every other as its opponent")
    p.add_argument("--env", default="EurobotMission-v0")
    p.add_argument("--episodes", type=int, default=20, help="seeds per pairing and colour")
    p.add_argument("--seed", type=int, default=7000, help="first seed")
    p.add_argument("--out", type=Path, default=Path("reports/tournament"))
    p.add_argument("--config", type=Path, default=None, metavar="YAML",
                   help="env config overrides for every run (its world.team and opponent are set per run)")
    p.add_argument("--workers", type=int, default=None, help="evaluate's worker processes (default: its own)")
    p.add_argument("--resume", action="store_true", help="continue every run in --out (evaluate --resume)")
    p.add_argument("--overwrite", action="store_true", help="start every run in --out again (evaluate --overwrite)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples for the intervals")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    import yaml

    from . import cli

    args = build_parser().parse_args(argv)
    if len(args.policies) < 2 or len(set(args.policies)) != len(args.policies):
        print("error: --policies needs two or more different policies", file=sys.stderr)
        return 2
    if args.resume and args.overwrite:
        print("error: --resume and --overwrite exclude each other", file=sys.stderr)
        return 2
    base: dict[str, Any] = {}
    if args.config is not None:
        try:
            base = yaml.safe_load(args.config.read_text()) or {}
        except (OSError, yaml.YAMLError) as err:
            print(f"error: --config {args.config}: {err}", file=sys.stderr)
            return 2
        if not isinstance(base, dict):
            print(f"error: --config {args.config}: expected a mapping", file=sys.stderr)
            return 2
    out: Path = args.out
    record = {"policies": args.policies, "env": args.env, "episodes": args.episodes, "seed": args.seed,
              "config": base}
    manifest = out / "tournament.json"
    if args.resume and manifest.is_file():
        old = json.loads(manifest.read_text()).get("tournament", {})
        for key in ("policies", "env", "seed", "config"):
            if old.get(key) != record[key]:
                print(f"error: --resume: {out} is a tournament with {key} = {old.get(key)!r}, not {record[key]!r}",
                      file=sys.stderr)
                return 2
    elif not args.resume and not args.overwrite and out.exists() and any(out.iterdir()):
        print(f"error: {out} holds files: give --resume to continue that tournament or --overwrite to start again",
              file=sys.stderr)
        return 2
    (out / "runs").mkdir(parents=True, exist_ok=True)
    manifest.write_text(json.dumps({"tournament": record}, indent=2))
    matches: dict[tuple[str, str, str], dict[int, tuple[float, float]]] = {}
    jobs = pairings(args.policies)
    with tempfile.TemporaryDirectory() as tmp:
        for k, (a, b, colour) in enumerate(jobs, start=1):
            run = out / "runs" / _folder_name(a, b, colour)
            config = Path(tmp) / f"config_{k}.yaml"
            overrides = json.loads(json.dumps(base))
            overrides.setdefault("world", {})["team"] = colour
            overrides.pop("opponent", None)
            config.write_text(yaml.safe_dump(overrides))
            argv_run = ["--policies", a, "--opponent", b, "--env", args.env, "--episodes", str(args.episodes),
                        "--seed", str(args.seed), "--config", str(config), "--out", str(run),
                        "--bootstrap", str(min(args.bootstrap, 2000))]
            if args.workers is not None:
                argv_run += ["--workers", str(args.workers)]
            if args.no_progress:
                argv_run.append("--no-progress")
            if run.exists() and any(run.iterdir()):
                argv_run.append("--overwrite" if args.overwrite else "--resume")
            print(f"tournament: run {k}/{len(jobs)}: {_label(a)} ({colour}) against {_label(b)}", file=sys.stderr)
            code = cli.main(argv_run)
            if code != 0:
                print(f"error: the run {run} ended with exit code {code} (--resume continues it)", file=sys.stderr)
                return code
            matches[(a, b, colour)] = _read_matches(run, _label(a))
    summary = summarise(args.policies, matches, n_resamples=args.bootstrap, seed=args.seed)
    header = (f"Tournament on {args.env}: {len(args.policies)} policies, every pair on seeds {args.seed}.."
              f"{args.seed + args.episodes - 1} in both colours ({2 * args.episodes} matches a pair)")
    text = _format(summary, header)
    manifest.write_text(json.dumps({"tournament": record, **summary}, indent=2))
    (out / "tournament.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
