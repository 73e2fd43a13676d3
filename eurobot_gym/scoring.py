"""The game's end-state scoring (RULES.md), for both teams, on any state of the table.

``score_table`` is a pure function of crate positions, colours and holders
and of the robots' footprints, so it is unit-testable on hand-built states
and gives the score "if the match ended now" at any time (the env's reward
is its change). Conventions where the rules' text is not at hand:

* a crate is *in* a zone (pantry, nest) when its centre lies inside it;
* a pantry's majority is strict: more crates of one colour than of the other;
* a crate in its own nest counts whatever its colour, at most 6 per team;
* a robot is *fully* in its nest when all four corners are inside, *partly*
  when at least one is;
* crates held by a robot count nowhere; the thermometer is not modelled.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from . import rules
from .rules import POINTS, Team

__all__ = ["CrateOnTable", "ScoreBreakdown", "score_table", "pantry_contents", "crate_pantry"]


@dataclass(frozen=True)
class CrateOnTable:
    """What scoring needs of a crate: centre [m], colour up, holder (None when on the table)."""

    x: float
    y: float
    colour: Team
    holder: Team | None = None


@dataclass(frozen=True)
class ScoreBreakdown:
    """One team's points by rule; ``total`` is their sum."""

    pantry_crates: int = 0
    pantry_majorities: int = 0
    nest_crates: int = 0
    robot_in_nest: int = 0

    @property
    def total(self) -> int:
        """All points."""
        return self.pantry_crates + self.pantry_majorities + self.nest_crates + self.robot_in_nest


# (id, x_min, y_min, x_max, y_max) of each pantry: Rect.contains written out in crate_pantry
_PANTRY_BOUNDS = tuple((p.id, p.rect.x_min, p.rect.y_min, p.rect.x_max, p.rect.y_max) for p in rules.PANTRIES)


def crate_pantry(x: float, y: float) -> int | None:
    """Id of the pantry containing the point (x, y) [m] (edges included), or None."""
    for pid, x0, y0, x1, y1 in _PANTRY_BOUNDS:
        if x0 <= x <= x1 and y0 <= y <= y1:
            return pid
    return None


def pantry_contents(crates: Iterable[CrateOnTable]) -> dict[int, dict[Team, int]]:
    """Per pantry id: how many crates of each colour lie in it (crates on the table only)."""
    out = {p.id: {Team.BLUE: 0, Team.YELLOW: 0} for p in rules.PANTRIES}
    for c in crates:
        if c.holder is not None:
            continue
        pid = crate_pantry(c.x, c.y)
        if pid is not None:
            out[pid][c.colour] += 1
    return out


def _robot_nest_points(footprint: np.ndarray, team: Team) -> int:
    nest = rules.NESTS[team]
    inside = [nest.contains(float(x), float(y)) for x, y in np.asarray(footprint).reshape(-1, 2)]
    if all(inside):
        return POINTS.robot_fully_in_nest
    if any(inside):
        return POINTS.robot_partly_in_nest
    return 0


def score_table(
    crates: Iterable[CrateOnTable], footprints: Mapping[Team, np.ndarray] | None = None
) -> dict[Team, ScoreBreakdown]:
    """Both teams' scores for this state; ``footprints``: each robot's corners in the map frame [m]."""
    crates = list(crates)
    contents = pantry_contents(crates)
    out = {}
    for team in (Team.BLUE, Team.YELLOW):
        other = team.opponent
        in_pantries = sum(counts[team] for counts in contents.values())
        majorities = sum(1 for counts in contents.values() if counts[team] > counts[other])
        nest = rules.NESTS[team]
        in_nest = sum(1 for c in crates if c.holder is None and nest.contains(c.x, c.y))
        robot = _robot_nest_points(footprints[team], team) if footprints and team in footprints else 0
        out[team] = ScoreBreakdown(
            pantry_crates=POINTS.crate_in_pantry * in_pantries,
            pantry_majorities=POINTS.pantry_majority * majorities,
            nest_crates=POINTS.crate_in_nest * min(in_nest, POINTS.max_nest_crates),
            robot_in_nest=robot,
        )
    return out
