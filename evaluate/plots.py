"""PNG plots of an evaluation: score distributions, score over match time, where each policy drives.

Each function takes the data and an output path, writes one PNG and returns
its path. Figures are drawn on matplotlib's Agg canvas directly (no pyplot, so
no global figure state and no display needed); matplotlib is imported inside
the functions so that importing this module stays cheap.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from eurobot_gym import rules
from evaluate.stats import SampleSummary, summarize

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure as MplFigure

MATCH_DURATION = 100.0  # [s] a Eurobot match
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


def _new_figure(width: float, height: float) -> "MplFigure":
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: "MplFigure", path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out


def _non_empty(data: Mapping[str, Any], what: str) -> list[str]:
    names = [name for name, values in data.items() if len(values) > 0]
    if not names:
        raise ValueError(f"no {what} to plot: every policy is empty")
    return names


def plot_score_distributions(
    scores: Mapping[str, Sequence[float]],
    path: str | os.PathLike[str],
    rng: np.random.Generator | None = None,
    summaries: Mapping[str, SampleSummary] | None = None,
    n_resamples: int = 2000,
) -> Path:
    """Box plot of the final scores [points] per policy, each episode as a jittered dot,
    and the mean with its 95% bootstrap interval as a diamond with whiskers.

    Args:
        scores: per policy name, its episodes' final scores, in the order to plot.
        path: the PNG to write.
        rng: for the horizontal jitter and (without ``summaries``) the bootstrap;
            default ``np.random.default_rng(0)`` so the picture is reproducible.
        summaries: per policy, an already computed SampleSummary to draw the mean
            and interval from (e.g. the report's); computed here if missing.
        n_resamples: bootstrap resamples when a summary has to be computed.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    names = _non_empty(scores, "scores")
    samples = [np.asarray(scores[n], dtype=float) for n in names]
    fig = _new_figure(max(4.0, 1.4 * len(names) + 2.0), 4.2)
    ax = fig.add_subplot(1, 1, 1)
    positions = np.arange(1, len(names) + 1)
    ax.boxplot(samples, positions=positions, widths=0.5, showfliers=False,
               medianprops={"color": "black"}, boxprops={"color": "0.4"},
               whiskerprops={"color": "0.4"}, capprops={"color": "0.4"})
    for i, (name, values) in enumerate(zip(names, samples)):
        colour = _COLOURS[i % len(_COLOURS)]
        jitter = rng.uniform(-0.15, 0.15, size=values.size)
        ax.scatter(positions[i] + jitter, values, s=14, alpha=0.55, color=colour, zorder=3)
        s = summaries[name] if summaries and name in summaries else summarize(values, rng, n_resamples)
        ax.errorbar([positions[i] + 0.3], [s.mean], yerr=[[s.mean - s.ci_low], [s.ci_high - s.mean]],
                    fmt="D", color=colour, markeredgecolor="black", capsize=4, zorder=4)
    ax.set_xticks(positions, [f"{n}\n(n={v.size})" for n, v in zip(names, samples)])
    ax.set_ylabel("final score [points]")
    ax.set_title("Final score per policy\n(box: quartiles; diamond: mean with 95% CI)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def step_curve_on_grid(times: Sequence[float], scores: Sequence[float], grid: np.ndarray) -> np.ndarray:
    """Sample a step curve (score ``scores[i]`` from ``times[i]`` [s] until the next time) on ``grid`` [s].

    Before the first time the score is 0. Times must be non-decreasing.
    """
    t = np.asarray(times, dtype=float)
    s = np.asarray(scores, dtype=float)
    if t.shape != s.shape or t.ndim != 1:
        raise ValueError(f"times and scores must be 1-D and of equal length, got {t.shape} and {s.shape}")
    if t.size and np.any(np.diff(t) < 0):
        raise ValueError("times must be non-decreasing")
    idx = np.searchsorted(t, grid, side="right") - 1
    return np.where(idx >= 0, s[np.clip(idx, 0, None)] if s.size else 0.0, 0.0)


def plot_score_over_time(
    curves: Mapping[str, Sequence[tuple[Sequence[float], Sequence[float]]]],
    path: str | os.PathLike[str],
    match_duration: float = MATCH_DURATION,
    time_step: float = 0.5,
) -> Path:
    """Score [points] against match time [s] per policy: the mean over episodes as a line,
    mean +- one standard deviation across episodes as a band.

    Args:
        curves: per policy name, one (times [s], scores [points]) step curve per
            episode: the score reached at each time it changed (see ``step_curve_on_grid``).
        path: the PNG to write.
        match_duration: the time axis ends here [s].
        time_step: resolution of the common time grid [s].
    """
    names = _non_empty(curves, "score curves")
    grid = np.arange(0.0, match_duration + 0.5 * time_step, time_step)
    fig = _new_figure(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    for i, name in enumerate(names):
        colour = _COLOURS[i % len(_COLOURS)]
        sampled = np.array([step_curve_on_grid(t, s, grid) for t, s in curves[name]])
        mean = sampled.mean(axis=0)
        std = sampled.std(axis=0)
        ax.step(grid, mean, where="post", color=colour, lw=2, label=f"{name} (n={len(sampled)})")
        ax.fill_between(grid, mean - std, mean + std, step="post", color=colour, alpha=0.2, lw=0)
    ax.set_xlim(0.0, match_duration)
    ax.set_xlabel("match time [s]")
    ax.set_ylabel("score [points]")
    ax.set_title("Score over the match (line: mean; band: +-1 std across episodes)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    return _save(fig, path)


def position_histogram(positions: np.ndarray, bin_size: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Share of the (N, 2) map positions [m] in each bin of the 3 x 2 m table.

    Returns (share, x_edges, y_edges), ``share`` of shape (ny, nx), summing to 1
    over the positions on the table (positions off the table are not counted).
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    x_edges = np.linspace(0.0, rules.TABLE_LENGTH, int(round(rules.TABLE_LENGTH / bin_size)) + 1)
    y_edges = np.linspace(0.0, rules.TABLE_WIDTH, int(round(rules.TABLE_WIDTH / bin_size)) + 1)
    counts, _, _ = np.histogram2d(p[:, 1], p[:, 0], bins=(y_edges, x_edges))
    total = counts.sum()
    return (counts / total if total else counts), x_edges, y_edges


def plot_position_heatmaps(
    positions: Mapping[str, np.ndarray],
    path: str | os.PathLike[str],
    bin_size: float = 0.05,
) -> Path:
    """One table map per policy, shaded by the share of samples spent in each cell.

    Args:
        positions: per policy name, an (N, 2) array of robot positions (x, y) in
            the map frame [m], pooled over its episodes. With samples taken at a
            fixed period the shading is the share of match time.
        path: the PNG to write.
        bin_size: cell edge of the histogram [m].
    """
    from evaluate.table_figure import draw_table

    names = _non_empty(positions, "positions")
    cols = min(2, len(names))
    rows = math.ceil(len(names) / cols)
    fig = _new_figure(5.2 * cols, 3.8 * rows)
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1)
        draw_table(ax, crates=False)
        share, x_edges, y_edges = position_histogram(positions[name], bin_size)
        masked = np.ma.masked_equal(share * 100.0, 0.0)
        image = ax.pcolormesh(x_edges, y_edges, masked, cmap="magma_r", alpha=0.8, zorder=1.5, shading="flat")
        fig.colorbar(image, ax=ax, shrink=0.8, label="share of samples [%]")
        n = np.asarray(positions[name]).reshape(-1, 2).shape[0]
        ax.set_title(f"{name} ({n} samples)")
    fig.tight_layout()
    return _save(fig, path)
