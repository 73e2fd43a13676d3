"""``python -m evaluate``: compare policies on the same seeds; tables, plots, videos, resumable.

Example::

    python -m evaluate --policies greedy heuristic ppo:models/ppo_fast.zip \\
        --env EurobotMission-v0 --episodes 100 --seed 1000 --opponent greedy --out reports/compare

Every policy plays seeds seed .. seed+episodes-1 (a paired design). Episodes
run in worker processes (default: one per core); each finished episode is
appended to ``<out>/episodes.csv`` at once, with its detail in
``<out>/episodes_detail.jsonl``, so an interrupted run keeps what it did and
``--resume`` runs only what is missing. At the end: the table on the
terminal, ``summary.json`` (versions, config, statistics), ``report.md`` and
the PNG plots.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from .results import ResultsStore, parse_bool, write_json_atomic
from .runner import RESULT_FIELDS, EpisodeSpec, policy_label, run_episode

LOG = logging.getLogger("evaluate")

CONVERTERS = {
    "seed": int,
    "score": float,
    "opponent_score": float,
    "won": parse_bool,
    "draw": parse_bool,
    "crates_delivered": float,
    "pantries_majority": float,
    "in_nest": parse_bool,
    "fully_in_nest": parse_bool,
    "invalid_options": float,
    "failed_options": float,
    "collisions": float,
    "mean_localization_error_m": float,
    "max_localization_error_m": float,
    "decisions": float,
    "sim_time_s": float,
    "wall_time_s": float,
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m evaluate", description="Compare policies on the same seeds.")
    p.add_argument("--policies", nargs="+", default=["greedy", "heuristic"],
                   help="greedy, heuristic, random, ppo:PATH (first = baseline of the comparisons)")
    p.add_argument("--env", default="EurobotMission-v0", help="registered env id")
    p.add_argument("--episodes", type=int, default=20, help="episodes (seeds) per policy")
    p.add_argument("--seed", type=int, default=1000, help="first seed")
    p.add_argument("--opponent", choices=["greedy", "none"], default="greedy", help="the opponent's strategy")
    p.add_argument("--config", default=None, help="YAML file of env config overrides")
    p.add_argument("--out", type=Path, default=Path("reports/evaluate"), help="output folder")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: cores)")
    p.add_argument("--resume", action="store_true", help="keep the episodes already in <out>/episodes.csv")
    p.add_argument("--video", type=int, default=0, metavar="N", help="record N episodes per policy as GIF")
    p.add_argument("--bootstrap", type=int, default=10000, help="bootstrap resamples for the intervals")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: worker processes on this machine; ray: Ray tasks (pip install -e '.[scale]')")
    p.add_argument("--address", default=None,
                   help="--backend ray: the cluster (auto, or ray://HOST:10001); default: a local Ray instance")
    args = p.parse_args(argv)
    if args.address and args.backend != "ray":
        p.error("--address needs --backend ray")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1 (got {args.episodes})")
    if args.workers < 1:
        p.error(f"--workers must be >= 1 (got {args.workers})")
    if args.video < 0:
        p.error(f"--video must be >= 0 (got {args.video})")
    labels = [policy_label(s) for s in args.policies]
    if len(set(labels)) != len(labels):
        p.error(f"--policies names a policy twice: {args.policies}")
    return args


def check_inputs(args: argparse.Namespace) -> dict[str, Any]:
    """Fail early, in the parent, on a bad env id, config or policy; returns the env config."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from eurobot_gym.config import make_config
    from nav_core.config import read_yaml_mapping, to_mapping

    if args.env not in gym.registry:
        raise SystemExit(f"error: unknown env {args.env!r}; registered: {', '.join(sorted(eurobot_gym.ENV_IDS))}")
    env_config: dict[str, Any] = read_yaml_mapping(args.config) if args.config else {}
    env_config["opponent"] = args.opponent
    env = gym.make(args.env, config=env_config)
    for spec in args.policies:
        try:
            policies.make(spec, env)
        except (ValueError, OSError) as err:
            raise SystemExit(f"error: policy {spec!r}: {err}") from None
    resolved = to_mapping(make_config(env_config, base=env.unwrapped.config))
    env.close()
    return {"overrides": env_config, "resolved": resolved}


def summarise(rows: list[dict[str, Any]], labels: list[str], n_resamples: int, seed: int):
    from .stats import align_pairs, paired_comparison, summarize, win_rate

    by_policy: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_policy[r["policy"]].append(r)
    table, comparisons, stats = [], {}, {}
    rng = np.random.default_rng(seed)
    for label in labels:
        rs = sorted(by_policy.get(label, []), key=lambda r: r["seed"])
        if not rs:
            continue
        scores = [r["score"] for r in rs]
        summary = summarize(scores, rng, n_resamples=n_resamples)
        wins = sum(r["won"] for r in rs)
        draws = sum(r["draw"] for r in rs)
        wr = win_rate(wins, len(rs), draws)

        def mean(key: str) -> float:
            return float(np.mean([float(r[key]) for r in rs]))

        row = {
            "policy": label,
            "episodes": len(rs),
            "score": summary,
            "win_rate": wr,
            "crates_delivered": mean("crates_delivered"),
            "pantries_majority": mean("pantries_majority"),
            "nest_share": mean("in_nest"),
            "invalid_options": mean("invalid_options"),
            "failed_options": mean("failed_options"),
            "collisions": mean("collisions"),
            "localization_error": mean("mean_localization_error_m"),
            "decisions": mean("decisions"),
        }
        table.append(row)
        stats[label] = {"score": summary, "win_rate": wr, **{k: v for k, v in row.items() if isinstance(v, float)}}
    if table:
        base = table[0]["policy"]
        base_by_seed = {r["seed"]: r["score"] for r in by_policy[base]}
        for row in table[1:]:
            cand = {r["seed"]: r["score"] for r in by_policy[row["policy"]]}
            seeds, a, b = align_pairs(base_by_seed, cand)
            if len(seeds):
                comparisons[row["policy"]] = paired_comparison(a, b, rng, n_resamples=n_resamples)
    return table, comparisons, stats


def make_plots(out: Path, labels: list[str], details: list[dict[str, Any]], rows: list[dict[str, Any]],
               summaries: dict[str, Any]) -> list[Path]:
    from .plots import plot_position_heatmaps, plot_score_distributions, plot_score_over_time

    scores = {lab: [r["score"] for r in rows if r["policy"] == lab] for lab in labels}
    scores = {k: v for k, v in scores.items() if v}
    curves = {lab: [(d["times"], d["scores"]) for d in details if d["policy"] == lab] for lab in labels}
    curves = {k: v for k, v in curves.items() if v}
    positions = {}
    for lab in labels:
        pts = [np.asarray(d["positions"]).reshape(-1, 2) for d in details if d["policy"] == lab]
        if pts:
            positions[lab] = np.vstack(pts)
    paths = []
    if scores:
        paths.append(plot_score_distributions(scores, out / "scores.png",
                                              summaries={k: v["score"] for k, v in summaries.items()}))
    if curves:
        paths.append(plot_score_over_time(curves, out / "score_over_time.png"))
    if positions:
        paths.append(plot_position_heatmaps(positions, out / "heatmap.png"))
    return paths


def load_details(path: Path, keys: set[tuple[str, int]]) -> list[dict[str, Any]]:
    """Episode details of the kept episodes (a truncated last line from a kill is skipped)."""
    out, seen = [], set()
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        key = (d["policy"], int(d["seed"]))
        if key in keys and key not in seen:
            seen.add(key)
            out.append(d)
    return out


def append_detail(path: Path, detail: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(detail) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _init_worker() -> None:
    """One thread per worker process: the workers already use the cores."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def _worker(spec: EpisodeSpec):
    try:
        return spec, run_episode(spec), None
    except Exception as err:  # reported in the parent, which keeps going
        import traceback

        return spec, None, f"{type(err).__name__}: {err}\n{traceback.format_exc()}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    env_config = check_inputs(args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "episodes.csv"
    detail_path = out / "episodes_detail.jsonl"
    if not args.resume:
        for p in (csv_path, detail_path):
            if p.exists():
                p.unlink()
    store = ResultsStore(csv_path, RESULT_FIELDS, converters=CONVERTERS)
    done = store.done_keys()
    labels = [policy_label(s) for s in args.policies]
    specs = []
    for spec in args.policies:
        for k in range(args.episodes):
            seed = args.seed + k
            if (policy_label(spec), seed) in done:
                continue
            video = str((out / "videos" / f"{policy_label(spec).replace(':', '_')}_seed{seed}.gif").resolve()) if k < args.video else None
            specs.append(EpisodeSpec(_absolute(spec), seed, args.env, env_config["overrides"], video))
    failures = []
    if specs:
        from tqdm import tqdm

        # no bar with --no-progress, nor when stderr is not a terminal (logs stay readable)
        bar = tqdm(total=len(specs), desc="episodes", unit="ep", disable=True if args.no_progress else None,
                   file=sys.stderr)
        with _pool(args, len(specs)) as pool:
            for spec, result, error in pool.imap_unordered(_worker, specs):
                if error is not None:
                    failures.append((spec, error))
                    LOG.error("episode %s seed %d failed: %s", spec.policy, spec.seed, error.splitlines()[0])
                else:
                    row, detail = result
                    append_detail(detail_path, detail)
                    store.append(row)
                bar.update(1)
        bar.close()
    rows = store.load()
    keys = {(r["policy"], r["seed"]) for r in rows}
    details = load_details(detail_path, keys)
    table, comparisons, stats = summarise(rows, labels, args.bootstrap, args.seed)
    plots = make_plots(out, labels, details, rows, stats)
    from .report import format_terminal_report, write_report
    from train.run import versions

    notes = [
        f"env {args.env}, opponent {args.opponent}, seeds {args.seed}..{args.seed + args.episodes - 1}",
        f"{len(rows)} episodes; policies: {', '.join(args.policies)}",
    ]
    report = write_report(out / "report.md", table, comparisons, plots, title="Policy evaluation", notes=notes)
    write_json_atomic(out / "summary.json", {
        "env_id": args.env,
        "policies": args.policies,
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "opponent": args.opponent,
        "versions": versions(),
        "env_config": env_config,
        "statistics": stats,
        "comparisons": comparisons,
        "failures": [{"policy": s.policy, "seed": s.seed, "error": e} for s, e in failures],
    })
    print(format_terminal_report(table, comparisons))
    print(f"\nreport: {report}")
    return 1 if failures else 0


def _absolute(spec: str) -> str:
    """A model policy's path made absolute (workers, Ray's among them, may run in another folder)."""
    for prefix in ("ppo:", "rllib:"):
        if spec.startswith(prefix):
            return prefix + str(Path(spec[len(prefix):]).resolve())
    return spec


def _pool(args: argparse.Namespace, n_specs: int):
    """Where the episodes run: Ray tasks, worker processes, or this process (one worker)."""
    if args.backend == "ray":
        try:
            from .ray_backend import RayPool
        except ImportError as err:  # pragma: no cover - depends on the install
            raise SystemExit(f"error: --backend ray needs Ray: pip install -e '.[scale]' ({err})") from None
        try:
            return RayPool(args.address)
        except RuntimeError as err:
            raise SystemExit(f"error: --backend ray: {err}") from None
    workers = min(args.workers, n_specs)
    if workers <= 1:
        return _InlinePool()
    # not fork: the parent has loaded torch (to check the models), and a forked
    # child can deadlock on the threads torch started
    ctx = mp.get_context("forkserver" if sys.platform.startswith("linux") else "spawn")
    return ctx.Pool(workers, initializer=_init_worker, maxtasksperchild=20)


class _InlinePool:
    """The Pool interface, run in this process (one worker: no forking, easier debugging)."""

    def __enter__(self) -> "_InlinePool":
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def imap_unordered(self, fn, items):
        for item in items:
            yield fn(item)
