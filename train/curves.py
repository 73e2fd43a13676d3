"""Learning curves: each run's periodic evaluation score against decisions and against wall time, as a PNG.

``python -m train.curves RUN_DIR [RUN_DIR ...] --out curves.png`` draws several
runs (training seeds) in one figure; ``train`` draws its own run's
``learning_curve.png`` at the end. The data is ``<run>/eval/curve.csv``
(``decisions,wall_s,mean_score,stage``: decisions played so far, imitation
rounds' data included; stage "imitation round K" is the student cloned
after round K, "ppo" a PPO evaluation).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

__all__ = ["read_curve", "plot_curves", "main"]


def read_curve(run: Path) -> list[tuple[int, float, float, str]]:
    """A run's evaluations (decisions, wall time [s], mean score, stage), in order; a later row for the same
    decisions (a resumed run evaluating again) replaces the earlier one."""
    path = Path(run) / "eval" / "curve.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no learning curve (the run has no periodic evaluation yet)")
    rows: dict[tuple[int, str], tuple[int, float, float, str]] = {}
    with open(path, newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            try:
                key = (int(row["decisions"]), row["stage"])
                rows[key] = (key[0], float(row["wall_s"]), float(row["mean_score"]), row["stage"])
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"{path}, line {line}: expected decisions,wall_s,mean_score,stage") from None
    return sorted(rows.values(), key=lambda r: r[0])


def _label(run: Path) -> str:
    try:
        import yaml

        seed = yaml.safe_load((run / "config.yaml").read_text()).get("seed")
        return f"{run.name} (seed {seed})"
    except (OSError, AttributeError, ValueError):
        return run.name


def plot_curves(runs: list[Path], out: Path, title: str | None = None) -> Path:
    """Score against decisions (left) and wall time (right) for every run; written to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_steps, ax_wall) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for run in runs:
        rows = read_curve(Path(run))
        decisions = [r[0] for r in rows]
        wall = [r[1] / 60.0 for r in rows]
        score = [r[2] for r in rows]
        (line,) = ax_steps.plot(decisions, score, marker="o", ms=3, label=_label(Path(run)))
        ax_wall.plot(wall, score, marker="o", ms=3, color=line.get_color())
        cloned = [k for k, r in enumerate(rows) if r[3].startswith("imitation")]
        ax_steps.plot([decisions[k] for k in cloned], [score[k] for k in cloned], "s", ms=7, color=line.get_color())
        ax_wall.plot([wall[k] for k in cloned], [score[k] for k in cloned], "s", ms=7, color=line.get_color())
    ax_steps.set_xlabel("decisions played (squares: students cloned after each imitation round)")
    ax_wall.set_xlabel("wall time since the run started [min]")
    ax_steps.set_ylabel("mean evaluation score")
    for ax in (ax_steps, ax_wall):
        ax.grid(alpha=0.3)
    ax_steps.legend(fontsize=8)
    fig.suptitle(title or "periodic evaluation (deterministic, held-out seeds)")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.curves", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (each with eval/curve.csv)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)
    try:
        print(plot_curves(args.runs, args.out, args.title))
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
