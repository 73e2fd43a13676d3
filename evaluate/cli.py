"""``python -m evaluate``: compare policies on the same seeds; tables, plots, videos, resumable.

Example::

    python -m evaluate --policies greedy heuristic ppo:ppo_fast \\
        --env EurobotMission-v0 --episodes 100 --seed 1000 --opponent greedy --out reports/compare

Every policy plays seeds seed .. seed+episodes-1 (a paired design). Before
the first episode, ``<out>/manifest.json`` records what the episodes depend
on (env id, opponent, env config and its hash, the policies with their model
files' hashes, the seeds, package versions, the code's fingerprint; see
``evaluate.manifest``). Episodes run in worker processes (default: one per
core); each finished episode is appended to ``<out>/episodes.csv`` at once,
with its detail in ``<out>/episodes_detail.jsonl``, so an interrupted run
keeps what it did and ``--resume`` runs only what is missing. At the end: the
table on the terminal, ``summary.json`` (versions, config, statistics),
``report.md`` and the PNG plots, over exactly the requested policies and seeds.

The output folder:

- without ``--resume`` or ``--overwrite``, ``--out`` must be missing or empty:
  a folder holding any file is refused, and nothing is deleted;
- ``--overwrite`` deletes the files evaluate writes (:data:`OUTPUT_FILES`
  and the GIFs in ``videos/``), naming each, then starts afresh; any other
  file in the folder is left alone, with a warning listing them;
- ``--resume`` checks the run asked for against the manifest (the rules are
  in ``evaluate.manifest``: ``--episodes`` may grow, the rest that changes an
  episode may not) and reads ``episodes.csv`` strictly: a row seen twice
  ("duplicate episode") or a row of another policy, seed or env ("foreign
  row") is an error naming the line. An empty or missing ``--out`` starts a
  new run; a folder with files but no manifest is refused.

Input errors (an unknown env id, a missing or malformed ``--config`` file or
key, a policy that does not load, an output folder that does not fit) are one
line ``error: ...`` on stderr and exit code 2. Exit code 1: some episodes
failed (listed in ``summary.json``). Progress: a bar on a terminal; when
stderr is not a terminal, a line every max(1, total // 20) episodes or 30 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .manifest import (MANIFEST_NAME, ManifestError, build_manifest, check_resume, read_manifest, seed_range,
                       write_manifest)
from .results import ResultsFileError, ResultsStore, parse_bool, write_json_atomic
from .runner import RECOVERY_FIELDS, RESULT_FIELDS, EpisodeSpec, policy_label, run_episode

LOG = logging.getLogger("evaluate")

# every file evaluate writes into --out (and the GIFs under videos/): what --overwrite removes
PLOT_FILES = ("scores.png", "score_over_time.png", "heatmap.png")
OUTPUT_FILES = (MANIFEST_NAME, "episodes.csv", "episodes_detail.jsonl", "summary.json", "report.md") + PLOT_FILES
VIDEO_DIR = "videos"


class InputError(Exception):
    """The command line or the output folder does not fit: one line on stderr, exit code 2."""


CONVERTERS = {
    "seed": int,
    "score": float,
    "bound": float,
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
    "recoveries": float,
    **{field: float for field in RECOVERY_FIELDS},
    "mean_localization_error_m": float,
    "max_localization_error_m": float,
    "decisions": float,
    "sim_time_s": float,
    "wall_time_s": float,
}


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default (lists shown as on the command line, flags as off)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default:" in text or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        d = action.default
        if action.nargs == 0:
            shown = "on" if d else "off"
        elif isinstance(d, (list, tuple)):
            shown = " ".join(str(v) for v in d)
        else:
            shown = "none" if d is None else str(d)
        return f"{text} (default: {shown.replace('%', '%%')})"


def _env_ids() -> list[str]:
    from eurobot_gym.registration import ENV_IDS

    return sorted(ENV_IDS)


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m evaluate`` (every option's help shows its default)."""
    env_ids = _env_ids()
    p = argparse.ArgumentParser(
        prog="python -m evaluate", formatter_class=_HelpFormatter,
        description="Compare policies on the same seeds: a table, paired statistics, plots and videos.",
        epilog="Output folder: without --resume, --out must be missing or empty (or give --overwrite).\n"
               "--resume continues the run in --out: the env, opponent, config, policies and their model\n"
               "files, first seed, package versions and code must match its manifest.json; --episodes may\n"
               "grow, not shrink. Input errors exit with code 2, failed episodes with code 1.",
    )
    p.add_argument("--policies", nargs="+", default=["greedy", "heuristic"], metavar="POLICY",
                   help="the policies to compare, the first is the baseline of the paired comparisons: greedy, "
                        "heuristic, planner, random, ppo:PATH (a model file, or a shipped model's name, e.g. ppo:ppo_fast), "
                        "rllib:PATH (a model folder written by python -m train --backend rllib), "
                        "onnx:PATH (an ONNX selector written by python -m policies.export), "
                        "planner:KEY=VALUE,... (the planner with those PlannerConfig settings, e.g. "
                        "planner:beam_width=96,max_generated=100000)")
    p.add_argument("--env", default="EurobotMission-v0", help=f"env id, one of: {', '.join(env_ids)}")
    p.add_argument("--episodes", type=int, default=20, help="episodes (seeds) per policy")
    p.add_argument("--seed", type=int, default=1000, help="first seed")
    p.add_argument("--opponent", default="greedy", metavar="OPPONENT",
                   help="the opponent (replaces the --config file's opponent): greedy (the scripted seed task "
                        "manager on ground truth), none (parked in its nest), or a policy choosing the options "
                        "of a second full robot stack: heuristic, planner, planner:KEY=VALUE,..., random, policy:greedy, "
                        "ppo:PATH, onnx:PATH, "
                        "rllib:PATH")
    p.add_argument("--config", default=None, metavar="YAML",
                   help="YAML file of env config overrides (default: none, the env's defaults)")
    p.add_argument("--out", type=Path, default=Path("reports/evaluate"), help="output folder")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help=f"worker processes (default: one per core, {os.cpu_count() or 1} here)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out: keep its episodes, run the missing ones")
    p.add_argument("--overwrite", action="store_true",
                   help="delete the files an earlier evaluate wrote in --out, then start afresh")
    p.add_argument("--video", type=int, default=0, metavar="N", help="record N episodes per policy as GIF")
    p.add_argument("--bootstrap", type=int, default=10000, help="bootstrap resamples for the intervals")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress (a bar on a terminal, else a line every few episodes on stderr)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: worker processes on this machine; ray: Ray tasks (pip install -e '.[scale]')")
    p.add_argument("--address", default=None,
                   help="--backend ray: the cluster, auto or ray://HOST:10001 (default: a local Ray instance)")
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    if args.address and args.backend != "ray":
        p.error("--address needs --backend ray")
    if args.resume and args.overwrite:
        p.error("--resume keeps the results in --out, --overwrite deletes them: give one of them")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1 (got {args.episodes})")
    if args.workers < 1:
        p.error(f"--workers must be >= 1 (got {args.workers})")
    if args.video < 0:
        p.error(f"--video must be >= 0 (got {args.video})")
    if args.bootstrap < 1:
        p.error(f"--bootstrap must be >= 1 (got {args.bootstrap})")
    labels = [policy_label(s) for s in args.policies]
    if len(set(labels)) != len(labels):
        p.error(f"--policies names a policy twice: {args.policies}")
    return args


def check_inputs(args: argparse.Namespace) -> dict[str, Any]:
    """Fail early, in the parent, on a bad env id, config or policy (InputError); returns the env config."""
    if args.env not in _env_ids():
        raise InputError(f"--env {args.env!r} is not a Eurobot env; use one of: {', '.join(_env_ids())}")
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from nav_core.config import ConfigError, read_yaml_mapping, to_mapping

    env_config: dict[str, Any] = {}
    if args.config:
        try:
            env_config = read_yaml_mapping(args.config)
        except ConfigError as err:
            raise InputError(f"--config: {err}") from None
        if "opponent" in env_config and env_config["opponent"] != args.opponent:
            LOG.warning("--opponent %s replaces the opponent %r of %s", args.opponent, env_config["opponent"],
                        args.config)
    env_config["opponent"] = args.opponent
    try:
        env = gym.make(args.env, config=env_config)
    except ConfigError as err:
        if err.key == "opponent":
            raise InputError(f"--opponent {args.opponent}: {err.reason}") from None
        raise InputError(f"--config {args.config}: {err}" if args.config else f"env config: {err}") from None
    try:
        for spec in args.policies:
            try:
                policies.make(spec, env)
            except (ValueError, OSError, ImportError) as err:  # PolicyLoadError is a ValueError
                raise InputError(f"--policies {spec}: {err}") from None
        resolved = to_mapping(env.unwrapped.config)
    finally:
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
            "bound": mean("bound"),
            # the policy's mean score over the mean bound of its seeds
            "share_of_bound": float(np.mean(scores)) / mean("bound") if mean("bound") > 0 else float("nan"),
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


def bound_note(table: list[dict[str, Any]]) -> str:
    """One line: the mean strategy bound (evaluate.bound) and each policy's share of it."""
    shares = ", ".join(f"{row['policy']} {100 * row['share_of_bound']:.0f}%" for row in table)
    return (f"strategy bound (ground truth, no opponent, modelled option times; evaluate.bound): mean "
            f"{table[0]['bound']:.1f}; share of bound: {shares}")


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


def _entries(folder: Path) -> list[str]:
    return sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())


def _listing(names: list[str], limit: int = 6) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _say(message: str) -> None:
    print(f"evaluate: {message}", file=sys.stderr, flush=True)


def remove_outputs(out: Path) -> list[str]:
    """Delete the files evaluate writes in ``out`` (naming each on stderr); returns the other entries, left alone."""
    def remove(path: Path) -> None:
        path.unlink()
        _say(f"--overwrite: removed {path}")

    for name in OUTPUT_FILES:
        path = out / name
        if path.is_file() or path.is_symlink():
            remove(path)
    for tmp in out.glob(".*.tmp"):  # an atomic write cut short by a kill
        if any(tmp.name.startswith(f".{name}.") for name in OUTPUT_FILES) and tmp.is_file():
            remove(tmp)
    videos = out / VIDEO_DIR
    if videos.is_dir() and not videos.is_symlink():
        for gif in sorted(videos.iterdir()):
            if gif.is_file() and (gif.suffix == ".gif" or gif.name.endswith(".gif.tmp")):
                remove(gif)
        if not any(videos.iterdir()):
            videos.rmdir()
            _say(f"--overwrite: removed {videos}/")
    return _entries(out)


def prepare_out(args: argparse.Namespace, manifest: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """Check --out against the run asked for; returns (the manifest to run with, whether it must be written).

    Raises InputError or ManifestError (one line) when the folder does not fit.
    """
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder")
    entries = _entries(out) if out.is_dir() else []
    if args.resume:
        if not entries:
            _say(f"--resume: {out} holds no earlier run; starting one")
            return manifest, True
        path = out / MANIFEST_NAME
        if not path.exists():
            raise ManifestError(
                f"--resume: {out} has no {MANIFEST_NAME} (it holds {_listing(entries)}): its episodes cannot be "
                "checked against this run (an older evaluate, or not evaluate, wrote them); "
                "use another --out or --overwrite"
            )
        try:
            old = read_manifest(path)
        except ManifestError as err:
            raise ManifestError(f"--resume: {err}; use another --out or --overwrite") from None
        kept = check_resume(old, manifest, out)
        return kept, kept != old
    if entries:
        if not args.overwrite:
            raise InputError(
                f"--out {out} already holds {_listing(entries)}; use --resume to continue the run recorded there, "
                "or --overwrite to delete evaluate's files in it and start afresh (or choose another --out)"
            )
        others = remove_outputs(out)
        if others:
            LOG.warning("--overwrite: %s holds files evaluate did not write, left alone: %s", out, _listing(others, 20))
    return manifest, True


def checked_rows(store: ResultsStore, manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """The stored episodes, each checked to belong to the manifest's run (ResultsFileError naming the line).

    A (policy, seed) stored twice is refused by the store ("duplicate episode");
    a row of a policy, seed or env the manifest does not name is a "foreign row".
    """
    labels = [p["label"] for p in manifest["policies"]]
    seeds = seed_range(manifest)
    env_id = manifest["env_id"]
    rows = []
    for line, row in store.load_numbered():
        if row["policy"] not in labels:
            reason = f"policy {row['policy']} is not one of this run's policies ({', '.join(labels)})"
        elif row["seed"] not in seeds:
            reason = f"seed {row['seed']} is not one of this run's seeds {seeds.start}..{seeds.stop - 1}"
        elif row["env_id"] != env_id:
            reason = f"env {row['env_id']} is not this run's env {env_id}"
        else:
            rows.append(row)
            continue
        raise ResultsFileError(f"{store.path}, line {line}: foreign row: {reason}; "
                               "delete the line, or use another --out or --overwrite")
    return rows


class LineProgress:
    """Progress as plain lines on a stream that is not a terminal (CI logs, nohup).

    A line every ``every`` episodes (default max(1, total // 20)) or every
    ``interval_s`` seconds, whichever comes first (a background thread keeps
    the timer while no episode finishes), and one at the end::

        evaluate: 40/120 episodes, 95 s, about 190 s left
    """

    def __init__(self, total: int, stream: TextIO, every: int | None = None, interval_s: float = 30.0,
                 clock: Callable[[], float] = time.monotonic, timer: bool = True) -> None:
        self.total = total
        self.stream = stream
        self.every = every or max(1, total // 20)
        self.interval_s = interval_s
        self.clock = clock
        self.done = 0
        self._start = self._last = clock()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, daemon=True) if timer else None
        if self._thread is not None:
            self._thread.start()

    def line(self) -> str:
        elapsed = self.clock() - self._start
        text = f"evaluate: {self.done}/{self.total} episodes, {elapsed:.0f} s"
        if 0 < self.done < self.total:
            text += f", about {elapsed / self.done * (self.total - self.done):.0f} s left"
        return text

    def _emit(self) -> None:
        self._last = self.clock()
        print(self.line(), file=self.stream, flush=True)

    def update(self, n: int = 1) -> None:
        with self._lock:
            before = self.done
            self.done += n
            crossed = self.done // self.every > before // self.every
            if crossed or self.done >= self.total or self.clock() - self._last >= self.interval_s:
                self._emit()

    def _tick(self) -> None:
        while True:
            with self._lock:
                wait = self.interval_s - (self.clock() - self._last)
            if self._stop.wait(max(wait, 0.01)):
                return
            with self._lock:
                if self.done >= self.total:
                    return
                if self.clock() - self._last >= self.interval_s:
                    self._emit()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


class _NoProgress:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(args: argparse.Namespace, total: int):
    if args.no_progress:
        return _NoProgress()
    stream = sys.stderr
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc="episodes", unit="ep", file=stream)
    return LineProgress(total, stream)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return run(args)
    except (InputError, ManifestError, ResultsFileError) as err:
        print(f"error: {err}", file=sys.stderr, flush=True)
        return 2


def run(args: argparse.Namespace) -> int:
    """The evaluation of parsed arguments; InputError, ManifestError, ResultsFileError for inputs that do not fit."""
    env_config = check_inputs(args)
    manifest = build_manifest(env_id=args.env, opponent=args.opponent, overrides=env_config["overrides"],
                              resolved=env_config["resolved"], policy_specs=args.policies, first_seed=args.seed,
                              episodes=args.episodes, config_file=args.config)
    manifest, write = prepare_out(args, manifest)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "episodes.csv"
    detail_path = out / "episodes_detail.jsonl"
    store = ResultsStore(csv_path, RESULT_FIELDS, converters=CONVERTERS)
    done = {(r["policy"], r["seed"]) for r in checked_rows(store, manifest)}
    if write:  # before any episode runs
        write_manifest(out, manifest)
    labels = [p["label"] for p in manifest["policies"]]
    seeds = seed_range(manifest)
    specs = []
    # the opponent's model path made absolute for the workers (the manifest keeps the spec as given)
    worker_config = {**env_config["overrides"], "opponent": _absolute(args.opponent)}
    for spec in args.policies:
        label = policy_label(spec)
        worker_spec = _absolute(spec)
        for k, seed in enumerate(seeds):
            if (label, seed) in done:
                continue
            video = None
            if k < args.video:
                video = str((out / VIDEO_DIR / f"{label.replace(':', '_')}_seed{seed}.gif").resolve())
            specs.append(EpisodeSpec(worker_spec, seed, args.env, worker_config, video, label=label))
    if args.resume and done:
        _say(f"--resume: {len(done)} of {len(labels) * len(seeds)} episodes already in {csv_path}; "
             f"running {len(specs)}")
    failures = []
    if specs:
        progress = _progress(args, len(specs))
        try:
            with _pool(args, len(specs)) as pool:
                for spec, result, error in pool.imap_unordered(_worker, specs):
                    if error is not None:
                        failures.append((spec, error))
                        LOG.error("episode %s seed %d failed: %s", spec.label, spec.seed, error.splitlines()[0])
                    else:
                        row, detail = result
                        append_detail(detail_path, detail)
                        store.append(row)
                    progress.update(1)
        finally:
            progress.close()
    rows = checked_rows(store, manifest)
    keys = {(r["policy"], r["seed"]) for r in rows}
    missing = [{"policy": lab, "seed": seed} for lab in labels for seed in seeds if (lab, seed) not in keys]
    details = load_details(detail_path, keys)
    table, comparisons, stats = summarise(rows, labels, args.bootstrap, manifest["seeds"]["first"])
    plots = make_plots(out, labels, details, rows, stats)
    from eurobot_gym.provenance import versions

    from .report import format_terminal_report, write_report

    notes = [
        f"env {args.env}, opponent {args.opponent}, seeds {seeds.start}..{seeds.stop - 1}",
        f"{len(rows)} of {len(labels) * len(seeds)} episodes; policies: {', '.join(args.policies)}",
        f"env config sha256 {manifest['env_config']['overrides_sha256'][:12]} (resolved "
        f"{manifest['env_config']['resolved_sha256'][:12]}), code {manifest['code_fingerprint'][:12]}; "
        f"see {MANIFEST_NAME}",
    ]
    if table:
        notes.append(bound_note(table))
    if missing:
        notes.append(f"{len(missing)} episodes missing (failed): see summary.json")
    report = write_report(out / "report.md", table, comparisons, plots, title="Policy evaluation", notes=notes)
    write_json_atomic(out / "summary.json", {
        "env_id": args.env,
        "policies": args.policies,
        "seeds": [seeds.start, seeds.stop - 1],
        "opponent": args.opponent,
        "versions": versions(),
        "env_config": env_config,
        "episodes": len(rows),
        "missing": missing,
        "manifest": manifest,
        "statistics": stats,
        "comparisons": comparisons,
        "failures": [{"policy": s.label, "seed": s.seed, "error": e} for s, e in failures],
    })
    print(format_terminal_report(table, comparisons))
    if table:
        print(f"\n{bound_note(table)}")
    print(f"\nreport: {report}")
    return 1 if failures else 0


def _absolute(spec: str) -> str:
    """A model policy's spec with its path made absolute (workers, Ray's among them, may run in another folder).

    ``ppo:NAME`` is resolved as ``policies`` resolves it (a suffix added, a shipped model's name).
    """
    import policies

    if spec.startswith("ppo:"):
        return "ppo:" + str(Path(policies.resolve_model_path(spec[4:])).resolve())
    if spec.startswith("rllib:"):
        return "rllib:" + str(Path(spec[6:]).resolve())
    if spec.startswith("onnx:"):
        return "onnx:" + str(Path(spec[5:]).resolve())
    return spec


def _pool(args: argparse.Namespace, n_specs: int):
    """Where the episodes run: Ray tasks, worker processes, or this process (one worker)."""
    if args.backend == "ray":
        try:
            from .ray_backend import RayPool
        except ImportError as err:  # pragma: no cover - depends on the install
            raise InputError(f"--backend ray needs Ray: pip install -e '.[scale]' ({err})") from None
        try:
            return RayPool(args.address)
        except RuntimeError as err:
            raise InputError(f"--backend ray: {err}") from None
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
