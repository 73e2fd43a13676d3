"""Benchmark figures as rows of one table: name, measured value, unit, target, and a verdict."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Figure:
    """One measured figure. ``target`` is an upper bound unless ``higher_is_better``."""

    name: str
    value: float
    unit: str
    target: float | None = None
    higher_is_better: bool = False
    note: str = ""

    @property
    def meets_target(self) -> bool | None:
        """Whether the target holds (None without a target)."""
        if self.target is None:
            return None
        return self.value >= self.target if self.higher_is_better else self.value <= self.target


def median_time(fn: Callable[[], object], repeats: int = 50, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` calls [s]."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def format_table(title: str, figures: list[Figure]) -> str:
    """A Markdown table of the figures."""
    lines = [f"### {title}", "", "| figure | value | target | met | note |", "|---|---:|---:|:---:|---|"]
    for f in figures:
        target = "" if f.target is None else f"{'>=' if f.higher_is_better else '<='} {f.target:g} {f.unit}"
        met = {True: "yes", False: "NO", None: ""}[f.meets_target]
        lines.append(f"| {f.name} | {f.value:.4g} {f.unit} | {target} | {met} | {f.note} |")
    return "\n".join(lines)
