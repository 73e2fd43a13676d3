"""Matplotlib drawings of the Eurobot table for reports: zones, granary, pantries, crates."""

from __future__ import annotations

from typing import TYPE_CHECKING

from eurobot_gym import rules

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

TEAM_COLOURS = {rules.Team.BLUE: "#1f5fbf", rules.Team.YELLOW: "#f2c500"}


def draw_table(ax: "Axes", crates: bool = True) -> None:
    """Draw the 3 x 2 m table in map coordinates [m] on ``ax`` (x right, y up)."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((0, 0), rules.TABLE_LENGTH, rules.TABLE_WIDTH, facecolor="#e9e4d4", edgecolor="black", lw=2, zorder=0))
    for team, nest in rules.NESTS.items():
        w, h = nest.size
        ax.add_patch(Rectangle((nest.x_min, nest.y_min), w, h, facecolor=TEAM_COLOURS[team], alpha=0.35, zorder=1))
        ax.text(*nest.centre, f"{team.value} nest", ha="center", va="center", fontsize=8)
    g = rules.GRANARY
    ax.add_patch(Rectangle((g.x_min, g.y_min), *g.size, facecolor="#8a6d3b", alpha=0.8, zorder=1))
    ax.text(*g.centre, "granary", ha="center", va="center", color="white", fontsize=8)
    for pantry in rules.PANTRIES:
        r = pantry.rect
        ax.add_patch(Rectangle((r.x_min, r.y_min), *r.size, facecolor="none", edgecolor="#5b4a2f", lw=1.2, ls="--", zorder=2))
        ax.text(r.x_min + 0.01, r.y_max - 0.035, f"P{pantry.id}", fontsize=6, color="#5b4a2f")
    if crates:
        for area in rules.COLLECTION_AREAS:
            for (x, y, yaw), team in zip(area.crate_poses(), area.crate_colours()):
                horizontal = abs(yaw) < 0.1
                w, h = (rules.CRATE_LENGTH, rules.CRATE_WIDTH) if horizontal else (rules.CRATE_WIDTH, rules.CRATE_LENGTH)
                ax.add_patch(Rectangle((x - w / 2, y - h / 2), w, h, facecolor=TEAM_COLOURS[team], edgecolor="black", lw=0.4, zorder=3))
    ax.set_xlim(-0.05, rules.TABLE_LENGTH + 0.05)
    ax.set_ylim(-0.05, rules.TABLE_WIDTH + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
