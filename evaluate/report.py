"""The evaluation report: the per-policy table and the paired comparisons, as Markdown and for the terminal.

A policy's row is a plain dict, filled by the episode runner from its results.
Expected keys (every key but ``policy`` may be missing; the cell then shows "-"):

=====================  ==================================================================
key                    value
=====================  ==================================================================
``policy``             the policy's name (str)
``episodes``           finished episodes (int)
``score``              final score [points]: a ``SampleSummary`` (mean, 95% CI, median)
                       or a plain number (mean only)
``win_rate``           matches won against the opponent: a ``WinRate`` (with its Wilson
                       interval) or a share in [0, 1]
``crates_delivered``   crates delivered to pantries, mean per match
``pantries_majority``  pantries held with a majority at the end, mean per match
``nest_share``         share of matches ending in the nest, in [0, 1]
``invalid_options``    invalid (masked-out) actions, mean per match
``failed_options``     options that failed (no path, blocked, timeout), mean per match
``collisions``         collisions, mean per match
``localization_error`` mean localization error [m] (shown in cm)
``decisions``          decisions (env steps), mean per match
=====================  ==================================================================

Comparisons are ``PairedComparison`` objects keyed by the candidate's name,
all against one baseline (by default the first row's policy).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evaluate.stats import PairedComparison, SampleSummary, WinRate

MISSING = "-"


def _number(value: Any, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{float(value):.{digits}f}"


def format_score(value: Any) -> str:
    """``mean [low, high]`` for a SampleSummary, the number for a plain mean [points]."""
    if isinstance(value, SampleSummary):
        return f"{value.mean:.1f} [{value.ci_low:.1f}, {value.ci_high:.1f}]"
    return _number(value, 1)


def format_median(row: Mapping[str, Any]) -> str:
    """The median of the ``score`` summary [points], or ``median`` if given directly."""
    score = row.get("score")
    if isinstance(score, SampleSummary):
        return f"{score.median:.1f}"
    return _number(row.get("median"), 1)


def format_win_rate(value: Any) -> str:
    """``rate% [low, high]`` for a WinRate, a percentage for a plain share."""
    if isinstance(value, WinRate):
        if value.n == 0:
            return MISSING
        return f"{100 * value.rate:.0f}% [{100 * value.low:.0f}, {100 * value.high:.0f}]"
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{100 * float(value):.0f}%"


def format_share(value: Any) -> str:
    """A share in [0, 1] as a percentage."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{100 * float(value):.0f}%"


def format_metres_as_cm(value: Any) -> str:
    """A length [m] shown in centimetres."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{100 * float(value):.1f}"


@dataclass(frozen=True)
class Column:
    """One column of the policy table: its header and how a row's value becomes text."""

    header: str
    render: Callable[[Mapping[str, Any]], str]


def _key(key: str, fmt: Callable[[Any], str]) -> Callable[[Mapping[str, Any]], str]:
    return lambda row: fmt(row.get(key))


def _int(value: Any) -> str:
    return MISSING if value is None else f"{int(value)}"


POLICY_COLUMNS: tuple[Column, ...] = (
    Column("policy", lambda row: str(row["policy"])),
    Column("episodes", _key("episodes", _int)),
    Column("mean score [95% CI]", _key("score", format_score)),
    Column("median", format_median),
    Column("win rate [95% CI]", _key("win_rate", format_win_rate)),
    Column("crates delivered", _key("crates_delivered", lambda v: _number(v, 1))),
    Column("pantries w/ majority", _key("pantries_majority", lambda v: _number(v, 1))),
    Column("ends in nest", _key("nest_share", format_share)),
    Column("invalid options", _key("invalid_options", lambda v: _number(v, 2))),
    Column("failed options", _key("failed_options", lambda v: _number(v, 2))),
    Column("collisions", _key("collisions", lambda v: _number(v, 2))),
    Column("loc. error [cm]", _key("localization_error", format_metres_as_cm)),
    Column("decisions", _key("decisions", lambda v: _number(v, 1))),
)

COMPARISON_HEADERS = ("policy", "vs", "pairs", "mean difference [95% CI]", "better / worse / equal",
                      "sign test p", "Wilcoxon p")


def policy_table(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Headers and text cells of the per-policy table, one row per policy."""
    for i, row in enumerate(rows):
        if "policy" not in row:
            raise ValueError(f"policy row {i} has no 'policy' key: {sorted(row)}")
    return [c.header for c in POLICY_COLUMNS], [[c.render(row) for c in POLICY_COLUMNS] for row in rows]


def _p_value(p: float) -> str:
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def comparison_table(
    comparisons: Mapping[str, PairedComparison], baseline: str
) -> tuple[list[str], list[list[str]]]:
    """Headers and text cells of the paired comparisons (candidate minus ``baseline``) [points]."""
    cells = []
    for name, c in comparisons.items():
        cells.append([
            name,
            baseline,
            str(c.n),
            f"{c.mean_difference:+.1f} [{c.ci_low:+.1f}, {c.ci_high:+.1f}]",
            f"{c.n_positive} / {c.n_negative} / {c.n_zero}",
            _p_value(c.sign_test_p),
            _p_value(c.wilcoxon_p),
        ])
    return list(COMPARISON_HEADERS), cells


def _alignment(n: int, align: str | None) -> str:
    spec = align if align is not None else "l" + "r" * (n - 1)
    if len(spec) != n or set(spec) - {"l", "r"}:
        raise ValueError(f"align must be {n} letters 'l' or 'r', got {spec!r}")
    return spec


def markdown_table(headers: Sequence[str], cells: Sequence[Sequence[str]], align: str | None = None) -> str:
    """A GitHub-flavoured Markdown table.

    ``align`` has one letter per column, ``l`` (left) or ``r`` (right);
    default: the first column left, the others right.
    """
    spec = _alignment(len(headers), align)

    def line(values: Sequence[str]) -> str:
        return "| " + " | ".join(v.replace("|", "\\|") for v in values) + " |"

    rule = "| " + " | ".join(":---" if a == "l" else "---:" for a in spec) + " |"
    return "\n".join([line(headers), rule] + [line(r) for r in cells])


def text_table(headers: Sequence[str], cells: Sequence[Sequence[str]], align: str | None = None) -> str:
    """A plain-text table with aligned columns, for the terminal (``align`` as in ``markdown_table``)."""
    spec = _alignment(len(headers), align)
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]

    def line(values: Sequence[str]) -> str:
        padded = [v.ljust(w) if a == "l" else v.rjust(w) for v, w, a in zip(values, widths, spec)]
        return "  ".join(padded).rstrip()

    return "\n".join([line(headers), "  ".join("-" * w for w in widths)] + [line(r) for r in cells])


def _baseline(rows: Sequence[Mapping[str, Any]], baseline: str | None) -> str:
    if baseline is not None:
        return baseline
    return str(rows[0]["policy"]) if rows else ""


def format_terminal_report(
    rows: Sequence[Mapping[str, Any]],
    comparisons: Mapping[str, PairedComparison] | None = None,
    baseline: str | None = None,
) -> str:
    """The policy table and (if any) the paired comparisons as plain text for a terminal."""
    parts = [text_table(*policy_table(rows))]
    if comparisons:
        base = _baseline(rows, baseline)
        parts += ["", f"Paired comparisons against {base} (same seeds; difference = policy - {base}):",
                  text_table(*comparison_table(comparisons, base))]
    return "\n".join(parts)


def write_report(
    path: str | os.PathLike[str],
    rows: Sequence[Mapping[str, Any]],
    comparisons: Mapping[str, PairedComparison] | None = None,
    plot_paths: Sequence[str | os.PathLike[str]] = (),
    title: str = "Policy evaluation",
    baseline: str | None = None,
    notes: Sequence[str] = (),
) -> Path:
    """Write the Markdown report to ``path`` (usually ``<out>/report.md``) and return its path.

    Args:
        rows: one dict per policy (keys: see the module docstring).
        comparisons: paired comparisons keyed by candidate name, against ``baseline``.
        plot_paths: PNGs to embed; linked relative to the report's folder.
        title: the report's heading.
        baseline: the comparisons' baseline policy; default the first row's.
        notes: lines written under the title (seeds, opponent, versions...).
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}", ""]
    if notes:
        parts += [f"- {n}" for n in notes] + [""]
    parts += ["## Per policy", "", markdown_table(*policy_table(rows)), "",
              "Mean score with its 95% percentile-bootstrap interval; win rate with its 95% Wilson interval "
              "(a draw counts half); other columns are means per match.", ""]
    if comparisons:
        base = _baseline(rows, baseline)
        parts += [f"## Paired comparisons against {base}", "",
                  f"Same seeds for every policy; difference = policy - {base} in final score [points], "
                  "95% bootstrap interval; two-sided exact sign test and Wilcoxon signed-rank test.", "",
                  markdown_table(*comparison_table(comparisons, base)), ""]
    if plot_paths:
        parts += ["## Plots", ""]
        for p in plot_paths:
            rel = Path(os.path.relpath(Path(p).resolve(), out.parent.resolve())).as_posix()
            parts += [f"![{Path(p).stem}]({rel})", ""]
    out.write_text("\n".join(parts), encoding="utf-8")
    return out
