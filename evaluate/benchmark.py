"""Every benchmark of the project in one table: each module run in its own process, figures against targets.

Run from the project root::

    python -m evaluate.benchmark                      # all benchmarks/bench_*.py
    python -m evaluate.benchmark --only planning      # one (repeatable)
    python -m evaluate.benchmark --markdown reports/benchmarks.md --update-readme

Each benchmark module exposes ``run() -> list[benchmarks.support.report.Figure]``.
One subprocess per module (``benchmarks.support.run_figures``) keeps their
timings independent of each other (no shared JIT caches, heap or warm CPU
state within a process) and a crash in one from stopping the others; the
figures come back as JSON. ``--update-readme`` replaces the text between the
``<!-- benchmarks:start -->`` and ``<!-- benchmarks:end -->`` markers of the README.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from benchmarks.support.report import Figure
from benchmarks.support.run_figures import figures_from_json
from evaluate.report import markdown_table, text_table

logger = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
PREFERRED_ORDER = ("bench_planning", "bench_control", "bench_world", "bench_localization", "bench_slam")
START_MARKER = "<!-- benchmarks:start -->"
END_MARKER = "<!-- benchmarks:end -->"
DEFAULT_TIMEOUT = 1800.0  # [s] per module
_ERROR_TAIL = 2000  # characters of a failed module's stderr kept in the report


@dataclass(frozen=True)
class BenchmarkRun:
    """One module's outcome: its figures, its wall time [s], and an error message if it failed."""

    module: str
    figures: tuple[Figure, ...]
    wall_time: float
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def discover_modules(root: Path = ROOT) -> list[str]:
    """Dotted names of ``root/benchmarks/bench_*.py``: the known ones in PREFERRED_ORDER, then the rest by name."""
    found = sorted(p.stem for p in (root / "benchmarks").glob("bench_*.py"))
    ordered = [n for n in PREFERRED_ORDER if n in found] + [n for n in found if n not in PREFERRED_ORDER]
    return [f"benchmarks.{n}" for n in ordered]


def select_modules(modules: Sequence[str], only: Sequence[str]) -> list[str]:
    """The modules named in ``only`` (as ``benchmarks.bench_x``, ``bench_x`` or ``x``), in ``modules``' order.

    Raises ValueError naming an unknown name and the known ones.
    """
    if not only:
        return list(modules)

    def short(m: str) -> str:
        return m.rsplit(".", 1)[-1].removeprefix("bench_")

    wanted = set()
    for name in only:
        key = short(name)
        if not any(short(m) == key for m in modules):
            raise ValueError(f"unknown benchmark {name!r}; known: {', '.join(short(m) for m in modules)}")
        wanted.add(key)
    return [m for m in modules if short(m) in wanted]


def run_module(
    module: str,
    root: Path = ROOT,
    timeout: float = DEFAULT_TIMEOUT,
    python: str = sys.executable,
    extra_path: Sequence[Path] = (),
) -> BenchmarkRun:
    """Run ``module.run()`` in a fresh interpreter (cwd ``root``) and read its figures back.

    ``extra_path`` is prepended to PYTHONPATH (for modules outside ``root``).
    A crash, a timeout or malformed output is returned as ``error``, not raised.
    """
    env = dict(os.environ)
    paths = [str(p) for p in extra_path] + [str(root)]
    if env.get("PYTHONPATH"):
        paths.append(env["PYTHONPATH"])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        out = Path(tmp) / "figures.json"
        cmd = [python, "-m", "benchmarks.support.run_figures", module, "--json", str(out)]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return BenchmarkRun(module, (), time.perf_counter() - t0, f"timed out after {timeout:g} s")
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            tail = proc.stderr.strip()[-_ERROR_TAIL:] or proc.stdout.strip()[-_ERROR_TAIL:]
            return BenchmarkRun(module, (), wall, f"exit code {proc.returncode}: {tail}")
        try:
            figures = figures_from_json(json.loads(out.read_text(encoding="utf-8")))
        except (OSError, ValueError) as err:
            return BenchmarkRun(module, (), wall, f"unreadable figures: {err}")
    if not figures:
        logger.warning("%s returned no figures", module)
    return BenchmarkRun(module, tuple(figures), wall)


def run_benchmarks(
    modules: Sequence[str],
    root: Path = ROOT,
    timeout: float = DEFAULT_TIMEOUT,
    python: str = sys.executable,
    extra_path: Sequence[Path] = (),
) -> list[BenchmarkRun]:
    """``run_module`` for each module, one after the other (so they do not compete for the cores)."""
    runs = []
    for module in modules:
        logger.info("running %s", module)
        runs.append(run_module(module, root, timeout, python, extra_path))
    return runs


def _target_text(f: Figure) -> str:
    if f.target is None:
        return ""
    return f"{'>=' if f.higher_is_better else '<='} {f.target:g} {f.unit}".rstrip()


def _value_text(f: Figure) -> str:
    return "nan" if isinstance(f.value, float) and math.isnan(f.value) else f"{f.value:.4g} {f.unit}".rstrip()


_MET = {True: "yes", False: "NO", None: ""}


def figure_met(f: Figure) -> bool | None:
    """Whether ``f`` meets its target: None without one; a NaN value never meets it."""
    if f.target is None:
        return None
    if isinstance(f.value, float) and math.isnan(f.value):
        return False
    return f.meets_target
HEADERS = ("benchmark", "figure", "value", "target", "met", "note")
ALIGN = "llrrll"


def figure_cells(runs: Sequence[BenchmarkRun]) -> list[list[str]]:
    """One row per figure (and one per failed module), columns as HEADERS."""
    cells = []
    for run in runs:
        name = run.module.rsplit(".", 1)[-1]
        if not run.ok:
            first_line = (run.error or "").strip().splitlines()[-1:] or [""]
            cells.append([name, "FAILED", "", "", "NO", first_line[0][:160]])
            continue
        for f in run.figures:
            cells.append([name, f.name, _value_text(f), _target_text(f), _MET[figure_met(f)], f.note])
    return cells


def target_counts(runs: Sequence[BenchmarkRun]) -> tuple[int, int]:
    """(targets met, figures with a target); a failed module counts as one unmet target."""
    met = total = 0
    for run in runs:
        if not run.ok:
            total += 1
            continue
        for f in run.figures:
            if f.target is not None:
                total += 1
                met += bool(figure_met(f))
    return met, total


def _summary_line(runs: Sequence[BenchmarkRun]) -> str:
    met, total = target_counts(runs)
    failed = [r.module for r in runs if not r.ok]
    wall = sum(r.wall_time for r in runs)
    line = f"{met} of {total} targets met; {len(runs)} benchmark modules in {wall:.0f} s"
    return line + (f"; FAILED: {', '.join(failed)}" if failed else "")


def format_text(runs: Sequence[BenchmarkRun]) -> str:
    """The figures table as plain text for the terminal, with a summary line."""
    return text_table(HEADERS, figure_cells(runs), ALIGN) + "\n\n" + _summary_line(runs)


def format_markdown(runs: Sequence[BenchmarkRun]) -> str:
    """The figures table as Markdown, with a summary line."""
    return markdown_table(HEADERS, figure_cells(runs), ALIGN) + "\n\n" + _summary_line(runs) + "\n"


def replace_marked_section(text: str, body: str, start: str = START_MARKER, end: str = END_MARKER) -> str:
    """``text`` with everything between the ``start`` and ``end`` markers replaced by ``body``.

    The markers stay; raises ValueError if either is missing, repeated or out of order.
    """
    if text.count(start) != 1 or text.count(end) != 1:
        raise ValueError(f"expected exactly one {start} and one {end}, found "
                         f"{text.count(start)} and {text.count(end)}")
    i, j = text.index(start), text.index(end)
    if j < i:
        raise ValueError(f"{end} comes before {start}")
    return text[: i + len(start)] + "\n" + body.strip("\n") + "\n" + text[j:]


def update_readme(readme: Path, markdown: str) -> Path:
    """Replace the benchmarks section of ``readme`` with ``markdown`` (atomically); returns the path.

    Raises ValueError naming the file when its markers are missing or malformed.
    """
    text = readme.read_text(encoding="utf-8")
    try:
        new = replace_marked_section(text, markdown)
    except ValueError as err:
        raise ValueError(f"{readme}: {err}") from err
    fd, tmp = tempfile.mkstemp(dir=readme.parent, prefix=f".{readme.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.replace(tmp, readme)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return readme


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help="run only this benchmark (e.g. planning or bench_planning); repeatable")
    parser.add_argument("--markdown", type=Path, metavar="PATH", help="also write the table as Markdown here")
    parser.add_argument("--update-readme", action="store_true",
                        help="replace the README section between the benchmarks markers with the table")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md", help="the README to update")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT, help="per module [s]")
    parser.add_argument("--list", action="store_true", help="list the benchmark modules and exit")
    args = parser.parse_args(argv)

    modules = discover_modules(ROOT)
    if args.list:
        print("\n".join(modules))
        return 0
    try:
        modules = select_modules(modules, args.only)
    except ValueError as err:
        parser.error(str(err))
    if args.update_readme and args.only:
        parser.error("--update-readme needs every benchmark: drop --only")

    runs = []
    for module in modules:
        print(f"running {module} ...", file=sys.stderr, flush=True)
        run = run_module(module, ROOT, args.timeout)
        status = "ok" if run.ok else "FAILED"
        print(f"  {status} in {run.wall_time:.1f} s", file=sys.stderr, flush=True)
        runs.append(run)
    print(format_text(runs))
    markdown = format_markdown(runs)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown, encoding="utf-8")
        print(f"Markdown table: {args.markdown}")
    if args.update_readme:
        update_readme(args.readme, markdown)
        print(f"updated {args.readme}")
    return 0 if all(r.ok for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
