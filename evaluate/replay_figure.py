"""``python -m evaluate.replay_figure DIR --out PNG``: a picture of a replayed map and trajectory.

DIR is a folder ``python -m nav_core.replay --slam`` wrote (map.yaml + map.pgm,
trajectory.tum or .csv, replay.json); the PNG shows the map (free white,
occupied black, unknown grey) cropped to its observed cells, and the
trajectory on it. Optionally ``--reference FILE`` (a trajectory file in the
same formats) is drawn too, e.g. the log's own corrected poses.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["draw_replay", "main"]


def draw_replay(folder: Path, out: Path, title: str | None = None, reference: Path | None = None,
                dpi: int = 110) -> Path:
    """Draw ``folder``'s map and trajectory into the PNG ``out``; returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nav_core.map_io import load_map
    from nav_core.replay import read_trajectory

    grid = load_map(folder / "map.yaml")
    traj_file = next(p for p in (folder / "trajectory.tum", folder / "trajectory.csv") if p.is_file())
    traj = read_trajectory(traj_file)
    img = np.full(grid.data.shape, 0.78)
    img[grid.free_mask()] = 1.0
    img[grid.occupied_mask()] = 0.0
    info = grid.info
    ys, xs = np.nonzero(grid.data >= 0)
    pad = 10
    r0, r1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, info.height)
    c0, c1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, info.width)
    res, ox, oy = info.resolution, info.origin.x, info.origin.y
    extent = (ox + c0 * res, ox + c1 * res, oy + r0 * res, oy + r1 * res)
    fig, ax = plt.subplots(figsize=(6.0, 6.0 * (r1 - r0) / max(c1 - c0, 1) + 0.4))
    ax.imshow(img[r0:r1, c0:c1], origin="lower", cmap="gray", vmin=0, vmax=1, extent=extent, interpolation="nearest")
    if reference is not None:
        ref = read_trajectory(reference)
        ax.plot(ref[:, 1], ref[:, 2], color="#1f77b4", lw=0.6, alpha=0.8, label="reference")
    ax.plot(traj[:, 1], traj[:, 2], color="#d62728", lw=0.7, label="replayed trajectory")
    summary_file = folder / "replay.json"
    if title is None and summary_file.is_file():
        s = json.loads(summary_file.read_text())
        title = (f"{Path(s['log']).name}: {s['scans']} scans, {s['map_cells'][0]} x {s['map_cells'][1]} cells "
                 f"at {s['resolution_m']} m, {s['time_per_scan_ms']['median']:.0f} ms a scan")
    if title:
        ax.set_title(title, fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_aspect("equal")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluate.replay_figure", description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path, help="a folder written by python -m nav_core.replay --slam")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    p.add_argument("--reference", type=Path, default=None, help="a reference trajectory (TUM or CSV) to draw too")
    p.add_argument("--title", default=None, help="the title (default: the log's figures from replay.json)")
    args = p.parse_args(argv)
    if not (args.folder / "map.yaml").is_file():
        print(f"error: {args.folder} holds no map.yaml (write it with python -m nav_core.replay --slam)",
              file=sys.stderr)
        return 2
    print(draw_replay(args.folder, args.out, args.title, args.reference))
    return 0


if __name__ == "__main__":
    sys.exit(main())
