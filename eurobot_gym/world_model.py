"""The robot's belief about the table: the seed task manager's world model.

Detections arrive in the robot frame and are moved to the map frame with the
ESTIMATED pose (the seed's ``robot_to_map``); nothing here sees ground truth.

Crate association, two strategies:

* ``seed`` (default, the seed's rule): a detection is a known crate when one
  lies within 0.05 m in both x and y (collected crates included); otherwise it
  is a new crate with id ``len(crates) + 1``. With localization noise and
  crates 5 cm apart this both merges neighbours and duplicates crates.
* ``gated_nn``: gated nearest neighbour: a detection is matched to the
  nearest crate not yet matched in this frame within ``association_gate``
  (Euclidean) and the crate's position is smoothed towards it; otherwise new.

Deviations from the seed, where its pseudo-code cannot be followed literally:

* crates are only marked collected when the gripper reports a successful
  PICK (the seed marks on arrival);
* a placed crate keeps its id and records where it was put down, so seeing
  it in the pantry later does not create a "new" crate at the pantry;
* a crate whose PICK failed (nothing within reach) is forgotten, so a fresh
  detection can re-add it where it really is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from nav_core.geometry import Pose2D, robot_to_map

from . import rules
from .messages import CrateDetection, PantryDetection
from .rules import Team

__all__ = ["CrateBelief", "PantryBelief", "OpponentBelief", "WorldModel", "in_scoring_zone"]


@dataclass
class CrateBelief:
    """A crate as the robot believes it: seed fields plus where it was placed, if placed."""

    id: int
    x: float
    y: float
    color: Team
    collected: bool = False
    placed_in: int | None = None  # pantry id, or -1 for our nest
    seen_count: int = 1
    last_seen: float = 0.0


@dataclass
class PantryBelief:
    """A pantry as the robot believes it: position, crates we placed there, crates last seen there."""

    id: int
    x: float
    y: float
    crates: list[int] = field(default_factory=list)  # the seed's list of placed crate ids
    seen_ours: int = 0
    seen_theirs: int = 0
    last_seen: float = -math.inf

    def ours(self) -> int:
        """Crates of our colour believed in it (the larger of placed and last seen)."""
        return max(len(self.crates), self.seen_ours)


@dataclass
class OpponentBelief:
    """Where the opponent was last seen (map frame) [m] and when [s]."""

    x: float = math.nan
    y: float = math.nan
    stamp: float = -math.inf

    @property
    def seen(self) -> bool:
        """Whether the opponent was ever seen."""
        return math.isfinite(self.stamp)


class WorldModel:
    """Crates, pantries and the opponent as the robot believes them.

    team: our colour; association: "seed" or "gated_nn"; association_gate:
    the gate of gated_nn [m]; dedup_tolerance: the seed's 0.05 m box.
    """

    def __init__(
        self,
        team: Team,
        association: str = "seed",
        association_gate: float = 0.06,
        dedup_tolerance: float = 0.05,
    ) -> None:
        if association not in ("seed", "gated_nn"):
            raise ValueError(f"association must be 'seed' or 'gated_nn' (got {association!r})")
        self.team = team
        self.association = association
        self.gate = association_gate
        self.dedup = dedup_tolerance
        self.crates: list[CrateBelief] = []
        self.pantries: dict[int, PantryBelief] = {}
        self.opponent = OpponentBelief()
        self.nest_crates = 0
        self._ignored: list[tuple[float, float, float]] = []  # (x, y, until) of crates given up

    # --- detections ---
    def add_crate_detections(self, detections: list[CrateDetection], pose: Pose2D, stamp: float) -> list[int]:
        """Integrate one camera frame (the seed's crate_cb); returns ids of crates created."""
        created = []
        matched: set[int] = set()
        if self._ignored:
            self._ignored = [spot for spot in self._ignored if spot[2] > stamp]
        # robot_to_map of each detection, its sine and cosine taken once for the frame
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        px, py = pose.x, pose.y
        in_map = [(px + c * det.x - s * det.y, py + s * det.x + c * det.y) for det in detections]
        dedup, ignored = self.dedup, self._ignored
        length, width = rules.TABLE_LENGTH, rules.TABLE_WIDTH
        seed = self.association == "seed"
        for det, (mx, my) in zip(detections, in_map):
            if ignored and any(abs(mx - x) < dedup and abs(my - y) < dedup for x, y, _ in ignored):
                continue
            if not (0.0 < mx < length and 0.0 < my < width) or rules.GRANARY.contains(mx, my):
                continue  # off the playing area: a false detection
            if seed:  # the seed's duplicate check, written out here: a call per detection costs ~1 % of a fast match
                crate = None
                for known in self.crates:  # the first in list order, as the seed's any()
                    if abs(known.x - mx) < dedup and abs(known.y - my) < dedup:
                        crate = known
                        break
            else:
                crate = self._associate_gated(mx, my, matched)
            if crate is None:
                crate = self._placed_here(mx, my)
            if crate is None:
                # the seed's id = len(crates) + 1, generalised: the smallest id not in use
                # (the same number while nothing is forgotten), so slots are reused
                crate = CrateBelief(self._free_id(), mx, my, det.color, last_seen=stamp)
                self.crates.append(crate)
                created.append(crate.id)
            else:
                matched.add(crate.id)
                crate.seen_count += 1
                crate.last_seen = stamp
                if not crate.collected or crate.placed_in is not None:
                    crate.color = det.color
                if self.association == "gated_nn" and not crate.collected:
                    a = 1.0 / min(crate.seen_count, 10)
                    crate.x += a * (mx - crate.x)
                    crate.y += a * (my - crate.y)
        self._count_pantry_contents(detections, in_map, stamp)
        return created

    def _free_id(self) -> int:
        used = {c.id for c in self.crates}
        k = len(self.crates) + 1
        if k not in used:
            return k
        return min(set(range(1, len(used) + 2)) - used)

    def _placed_here(self, mx: float, my: float) -> CrateBelief | None:
        """A crate we placed in the zone (pantry or nest) holding (mx, my), if any: the gripper puts
        crates in side-by-side slots, so a placed crate is seen up to a slot away from its record."""
        zone = _in_pantry(mx, my)
        in_nest = rules.NESTS[self.team].contains(mx, my)
        if zone is None and not in_nest:
            return None
        best, best_d = None, 0.15
        for c in self.crates:
            if c.placed_in is None or (c.placed_in != zone and not (in_nest and c.placed_in == -1)):
                continue
            d = math.hypot(c.x - mx, c.y - my)
            if d < best_d:
                best, best_d = c, d
        return best

    def _associate_gated(self, mx: float, my: float, matched: set[int]) -> CrateBelief | None:
        """gated_nn: the nearest crate within the gate not matched in this frame and not in the
        gripper (the seed's rule, in add_crate_detections, takes the first within dedup)."""
        best, best_d = None, self.gate
        for c in self.crates:
            if c.id in matched or (c.collected and c.placed_in is None):
                continue
            d = math.hypot(c.x - mx, c.y - my)
            if d < best_d:
                best, best_d = c, d
        return best

    def add_pantry_detections(self, detections: list[PantryDetection], pose: Pose2D, stamp: float) -> None:
        """Integrate pantry detections (the seed's pantry_cb: first sighting fixes the position)."""
        for det in detections:
            if det.id not in self.pantries:
                mx, my = robot_to_map(pose, det.x, det.y)
                self.pantries[det.id] = PantryBelief(det.id, mx, my)
            self.pantries[det.id].last_seen = stamp

    def _count_pantry_contents(self, detections: list[CrateDetection], in_map: list[tuple[float, float]],
                               stamp: float) -> None:
        """Crates seen inside a known pantry's square this frame, by colour.

        A pantry the camera saw in this frame (its detection came with the
        same stamp, before the crates') with no crate inside is seen empty:
        its counts go back to zero. A pantry not seen keeps its last counts.
        """
        counts: dict[int, list[int]] = {}
        for p in self.pantries.values():
            if p.last_seen == stamp:
                counts[p.id] = [0, 0]
        half = 0.5 * rules.PANTRY_SIZE
        squares = [(p.id, p.x, p.y) for p in self.pantries.values()]
        team = self.team
        for det, (mx, my) in zip(detections, in_map):
            for pid, px, py in squares:
                if abs(mx - px) <= half and abs(my - py) <= half:
                    c = counts.setdefault(pid, [0, 0])
                    c[0 if det.color is team else 1] += 1
        for pid, (ours, theirs) in counts.items():
            self.pantries[pid].seen_ours = ours
            self.pantries[pid].seen_theirs = theirs

    def observe_opponent(self, x: float, y: float, stamp: float) -> None:
        """Record a sighting of the opponent at map (x, y) [m]."""
        self.opponent = OpponentBelief(x, y, stamp)

    # --- manipulation outcomes ---
    def crate(self, crate_id: int) -> CrateBelief | None:
        """The crate with this id, if known."""
        for c in self.crates:
            if c.id == crate_id:
                return c
        return None

    def mark_picked(self, crate_id: int) -> None:
        """The gripper picked this crate."""
        c = self.crate(crate_id)
        if c is not None:
            c.collected = True
            c.placed_in = None

    def forget(self, crate_id: int, stamp: float = -math.inf, ignore_for: float = 0.0) -> None:
        """Drop a crate that was not where we believed it, or that cannot be reached.

        With ``ignore_for`` [s], detections within ``dedup_tolerance`` of its
        position are ignored until ``stamp + ignore_for``, so a crate that
        cannot be fetched is not offered again at once.
        """
        for c in self.crates:
            if c.id == crate_id and ignore_for > 0:
                self._ignored.append((c.x, c.y, stamp + ignore_for))
        self.crates = [c for c in self.crates if c.id != crate_id]

    def carried(self) -> list[CrateBelief]:
        """Crates picked and not yet placed, in pick order."""
        return [c for c in self.crates if c.collected and c.placed_in is None]

    def mark_placed(self, crate_id: int, pantry_id: int | None, x: float, y: float) -> None:
        """A crate was put down at map (x, y) [m], in a pantry (id), or in our nest (None)."""
        c = self.crate(crate_id)
        if c is None:
            return
        c.placed_in = -1 if pantry_id is None else pantry_id
        c.x, c.y = x, y
        c.color = self.team
        if pantry_id is None:
            self.nest_crates += 1
        elif pantry_id in self.pantries:
            self.pantries[pantry_id].crates.append(crate_id)

    def fetchable(self) -> list[CrateBelief]:
        """Crates known, not collected, and not lying in a pantry or our nest (where they score)."""
        return [c for c in self.crates if not c.collected and not in_scoring_zone(c.x, c.y, self.team)]


def in_scoring_zone(x: float, y: float, team: Team) -> bool:
    """Whether map point (x, y) [m] lies in a pantry or in ``team``'s nest."""
    return _in_pantry(x, y) is not None or rules.NESTS[team].contains(x, y)


_PANTRY_RECTS = tuple((p.id, p.rect) for p in rules.PANTRIES)


def _in_pantry(x: float, y: float) -> int | None:
    """The id of the pantry holding map point (x, y), if any."""
    for pid, rect in _PANTRY_RECTS:
        if rect.contains(x, y):
            return pid
    return None
