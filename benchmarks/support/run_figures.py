"""Run one benchmark module's ``run()`` and write its Figures as JSON: the worker behind evaluate.benchmark.

Usage: ``python -m benchmarks.support.run_figures benchmarks.bench_planning --json out.json``.
The module's own output (if any) goes to this process's stdout and stderr;
the figures go only to the JSON file, so nothing the benchmark prints can
corrupt them. Without ``--json`` the JSON goes to stdout.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import tempfile
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from benchmarks.support.report import Figure

_FIELDS = {f.name for f in fields(Figure)}


def figures_to_json(figures: list[Figure]) -> list[dict[str, Any]]:
    """Plain dicts of the figures (NaN values stay NaN: both ends are Python's json)."""
    return [asdict(f) for f in figures]


def figures_from_json(data: Any) -> list[Figure]:
    """Figures back from ``figures_to_json`` output; ValueError on anything else."""
    if not isinstance(data, list):
        raise ValueError(f"expected a list of figures, got {type(data).__name__}")
    out = []
    for i, item in enumerate(data):
        if not isinstance(item, dict) or not {"name", "value", "unit"} <= set(item) or not set(item) <= _FIELDS:
            raise ValueError(f"figure {i} is not a Figure record: {item!r}")
        out.append(Figure(**item))
    return out


def collect(module_name: str) -> list[Figure]:
    """Import ``module_name`` and return its ``run()``'s figures, checking their type."""
    module = importlib.import_module(module_name)
    run = getattr(module, "run", None)
    if not callable(run):
        raise TypeError(f"{module_name} has no run() returning list[Figure]")
    figures = run()
    if not isinstance(figures, list) or not all(isinstance(f, Figure) for f in figures):
        raise TypeError(f"{module_name}.run() must return list[Figure], got {figures!r:.200}")
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("module", help="benchmark module, e.g. benchmarks.bench_planning")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here (default: stdout)")
    args = parser.parse_args(argv)
    text = json.dumps(figures_to_json(collect(args.module)), indent=1)
    if args.json is None:
        print(text)
        return 0
    args.json.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=args.json.parent, suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
