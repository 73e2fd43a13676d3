"""The robot's belief about the table: the seed task manager's world model.

Detections arrive in the robot frame and are moved to the map frame with the
ESTIMATED pose (the seed's ``robot_to_map``); nothing here sees ground truth.

Crate association, two strategies:

* ``seed`` (default, the seed's rule): a detection is a known crate when one
  lies within 0.05 m in both x and y (collected crates included); otherwise it
  is a new crate with id ``len(crates) + 1``. With localization noise and
  crates 5 cm apart this both merges neighbours and duplicates crates.
* ``gated_nn``: global nearest neighbour per camera frame. Each detection may
  take one crate on the floor (not in the gripper, not placed) within
  ``association_gate`` (Euclidean); the frame's pairing minimises the total
  squared distance, an unpaired detection costing the gate squared
  (:func:`min_cost_assignment` on each group of detections that compete
  for a crate). A paired crate's position is the mean of its sightings (the
  last 10 weighted most); an unpaired detection is a placed crate seen
  again, or a new crate.

Negative evidence (``forget``), in each camera frame, from the estimated pose:

* every crate on the floor that lies inside the camera's field of view and
  range by ``NegativeEvidence.margin``, with the line of sight clear of the
  opponent's last sighting by ``occluder_radius``, and took no detection,
  counts a miss (a detection resets the count). At ``misses`` misses it is
  dropped, at ``opponent_misses`` when the opponent was seen within
  ``opponent_reach`` of it since it was last seen;
* every crate on the floor believed inside our robot's footprint is dropped
  at once: a crate cannot lie under the robot, it was pushed away.

A dropped crate leaves ``crates`` (its id, hence its observation slot, is
free for the next new crate; the other crates keep theirs) and is recorded
in ``dropped``. The counts come from the camera's miss probability
(:meth:`NegativeEvidence.for_camera`): with the default 5 % misses at
10 Hz, 6 and 2. A crate really there and in view for a whole 100 s match is
dropped with probability 950 x 0.05^6 = 1.5e-5 (5e-4 for all 32 crates),
one the opponent passed by with 0.05^2 = 0.25 %. ``forget`` needs the
camera's geometry and defaults to on for ``gated_nn`` with a camera and off
for ``seed``, whose behaviour stays the seed's exactly. Negative evidence
trusts the estimated pose and the camera's nominal miss probability: a
robot that is lost (a kidnap) drops crates it expects and does not see, and
a camera fault that misses more (``faults.camera.extra_miss``) drops real
crates more often (a run of 6 misses at 30 % starts in 5 of 10 000 frames);
such a crate comes back as a new one when it is seen again.

Deviations from the seed, where its pseudo-code cannot be followed literally:

* crates are only marked collected when the gripper reports a successful
  PICK (the seed marks on arrival);
* a placed crate keeps its id and records where it was put down, so seeing
  it in the pantry later does not create a "new" crate at the pantry;
* a crate whose PICK failed (nothing within reach) is forgotten, so a fresh
  detection can re-add it where it really is.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numba
import numpy as np

from nav_core.geometry import Pose2D, robot_to_map
from nav_core.kernels import py_hypot

from . import rules
from .messages import CrateDetection, PantryDetection
from .rules import Team

if TYPE_CHECKING:
    from .world.config import CameraConfig, RobotConfig

__all__ = [
    "CrateBelief",
    "PantryBelief",
    "OpponentBelief",
    "DropReason",
    "DroppedCrate",
    "NegativeEvidence",
    "WorldModel",
    "in_scoring_zone",
    "misses_to_drop",
    "min_cost_assignment",
]

ASSOCIATIONS = ("seed", "gated_nn")
SMOOTHING_SIGHTINGS = 10
"""A belief's position is the mean of its first sightings, then an exponential mean with weight 1/10."""


@dataclass
class CrateBelief:
    """A crate as the robot believes it: seed fields, where it was placed, if placed, and its negative evidence.

    misses: frames since it was last seen in which the camera should have
    seen it [-]; opponent_near: when the opponent was last seen within its
    reach of the crate [s].
    """

    id: int
    x: float
    y: float
    color: Team
    collected: bool = False
    placed_in: int | None = None  # pantry id, or -1 for our nest
    seen_count: int = 1
    last_seen: float = 0.0
    misses: int = 0
    opponent_near: float = -math.inf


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


class DropReason(enum.Enum):
    """Why negative evidence dropped a crate."""

    UNSEEN = "unseen"  # in view for NegativeEvidence.misses frames, not detected
    UNSEEN_AFTER_OPPONENT = "unseen after the opponent"  # the same, opponent_misses frames, the opponent near it
    UNDER_ROBOT = "under our robot"  # its believed position lies inside our robot's footprint


@dataclass(frozen=True)
class DroppedCrate:
    """A crate dropped by negative evidence: a copy of its belief as it was, when [s], and why."""

    belief: CrateBelief
    stamp: float
    reason: DropReason


def misses_to_drop(miss_probability: float, frames: float, false_drop: float) -> int:
    """The fewest consecutive misses k with ``frames * (1 - p) * p**k <= false_drop``.

    A real crate in view for ``frames`` camera frames, each missed with
    probability p independently, sees a run of k misses start about
    ``frames * (1 - p) * p**k`` times: k bounds its chance of being
    dropped by ``false_drop``. 0 (never drop) when p >= 1; at least 1.
    """
    p = miss_probability
    if p >= 1.0:
        return 0
    if p <= 0.0:
        return 1
    k = 1
    while frames * (1.0 - p) * p ** k > false_drop:
        k += 1
    return k


@dataclass(frozen=True)
class NegativeEvidence:
    """When the world model drops a crate the camera should see and does not.

    misses: expected-but-missed frames after which a crate is dropped [-];
    opponent_misses: the same for a crate the opponent was seen within
    ``opponent_reach`` of since the crate was last seen [-]; margin: how far
    inside the field of view and the range a belief must lie to count as in
    view, for its own error and the pose's (so nothing nearer to the camera
    than margin / sin(fov / 2) counts) [m]; occluder_radius: the opponent,
    as an occluder, is a disc of this radius around its last sighting (half
    the 0.42 m diagonal of a 0.30 m robot and the LiDAR sighting's error, 8
    cm at the 99th percentile) [m]; opponent_reach: the opponent's gripper
    reach (0.25 m) and the sighting's error [m].
    """

    misses: int = 6
    opponent_misses: int = 2
    margin: float = 0.03
    occluder_radius: float = 0.30
    opponent_reach: float = 0.30

    def __post_init__(self) -> None:
        if self.misses < 1 or self.opponent_misses < 1:
            raise ValueError(f"misses and opponent_misses must be >= 1 (got {self.misses}, {self.opponent_misses})")
        if self.margin < 0 or self.occluder_radius < 0 or self.opponent_reach < 0:
            raise ValueError("margin, occluder_radius and opponent_reach must be >= 0")

    @classmethod
    def for_camera(cls, camera: CameraConfig, false_drop: float = 1e-4,
                   opponent_false_drop: float = 1e-2) -> NegativeEvidence:
        """Counts from the camera's miss probability.

        ``misses``: a real crate in view for a whole match (the camera's rate
        times MATCH_DURATION frames) is dropped with probability at most
        ``false_drop``; ``opponent_misses``: a real crate the opponent drove
        past is dropped with probability at most ``opponent_false_drop``
        (both at least 1; the opponent's never more than the other).
        """
        p = camera.miss_probability
        k = misses_to_drop(p, camera.rate * rules.MATCH_DURATION, false_drop)
        if k == 0:  # a camera that reports nothing proves nothing: never drop
            return cls(misses=1 << 30, opponent_misses=1 << 30)
        k_opp = 1  # one sighting of the opponent there: the chance of k_opp misses in a row, p^k_opp
        while p ** k_opp > opponent_false_drop and k_opp < k:
            k_opp += 1
        return cls(misses=k, opponent_misses=k_opp)


class WorldModel:
    """Crates, pantries and the opponent as the robot believes them.

    team: our colour; association: "seed" or "gated_nn"; association_gate:
    the gate of gated_nn [m]; dedup_tolerance: the seed's 0.05 m box;
    camera: the camera's geometry (its fov, max_range, offset, rate,
    miss_probability), for negative evidence (None: none); forget: whether
    crates that should be seen and are not are dropped (None: on for
    gated_nn with a camera, off for seed; True needs a camera);
    negative_evidence: its counts and margins (None:
    :meth:`NegativeEvidence.for_camera`); robot: our robot's footprint (its
    length and width), so that, when forgetting, a crate believed under it
    is dropped (None: not); steal_from_pantries: whether crates of the
    opponent's colour lying in a pantry are fetchable (:meth:`fetchable`).
    """

    def __init__(
        self,
        team: Team,
        association: str = "seed",
        association_gate: float = 0.06,
        dedup_tolerance: float = 0.05,
        camera: CameraConfig | None = None,
        forget: bool | None = None,
        negative_evidence: NegativeEvidence | None = None,
        robot: RobotConfig | None = None,
        steal_from_pantries: bool = False,
    ) -> None:
        if association not in ASSOCIATIONS:
            raise ValueError(f"association must be 'seed' or 'gated_nn' (got {association!r})")
        if forget is None:
            forget = association == "gated_nn" and camera is not None
        if forget and camera is None:
            raise ValueError("forget needs the camera's geometry: pass camera=CameraConfig(...)")
        self.team = team
        self.steal_from_pantries = steal_from_pantries
        self.association = association
        self.gate = association_gate
        self.dedup = dedup_tolerance
        self.camera = camera
        self.forget_unseen = forget
        self.negative_evidence = (negative_evidence or NegativeEvidence.for_camera(camera)) if forget else None
        # our robot's half length and half width [m] (0: not known, no belief is dropped for lying under it)
        self._half_body = (0.5 * robot.length, 0.5 * robot.width) if robot is not None and forget else (0.0, 0.0)
        self.crates: list[CrateBelief] = []
        self.pantries: dict[int, PantryBelief] = {}
        self.opponent = OpponentBelief()
        self.nest_crates = 0
        self.dropped: list[DroppedCrate] = []  # crates dropped by negative evidence, in order
        self._ignored: list[tuple[float, float, float]] = []  # (x, y, until) of crates given up

    # --- detections ---
    def add_crate_detections(self, detections: list[CrateDetection], pose: Pose2D, stamp: float) -> list[int]:
        """Integrate one camera frame (the seed's crate_cb); returns ids of crates created."""
        if self._ignored:
            self._ignored = [spot for spot in self._ignored if spot[2] > stamp]
        # robot_to_map of each detection, its sine and cosine taken once for the frame (compiled: the
        # same two products and two sums per coordinate as the scalar expression, in the same order),
        # and which of them lie on the playing area, off the granary
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        if detections:
            mx, my, on_table = _to_map_k(np.array([(det.x, det.y) for det in detections]), pose.x, pose.y, c, s,
                                         *_PLAYABLE)
        else:
            mx = my = on_table = _NO_POINTS
        floor = None
        if self.association == "seed":
            created, seen = self._associate_seed(detections, list(zip(mx.tolist(), my.tolist())), stamp)
        else:
            created, seen, floor = self._associate_gated(detections, mx, my, on_table, stamp)
        if self.negative_evidence is not None:
            self._count_misses(seen, pose, stamp, floor)
        self._count_pantry_contents(detections, mx, my, stamp)
        return created

    def _associate_seed(self, detections: list[CrateDetection], in_map: list[tuple[float, float]],
                        stamp: float) -> tuple[list[int], set[int]]:
        """The seed's rule: the first crate (list order) within the dedup box, else a new one."""
        created: list[int] = []
        seen: set[int] = set()
        dedup, ignored = self.dedup, self._ignored
        length, width = rules.TABLE_LENGTH, rules.TABLE_WIDTH
        for det, (mx, my) in zip(detections, in_map):
            if ignored and any(abs(mx - x) < dedup and abs(my - y) < dedup for x, y, _ in ignored):
                continue
            if not (0.0 < mx < length and 0.0 < my < width) or rules.GRANARY.contains(mx, my):
                continue  # off the playing area: a false detection
            # the seed's duplicate check, written out here: a call per detection costs ~1 % of a fast match
            crate = None
            for known in self.crates:  # the first in list order, as the seed's any()
                if abs(known.x - mx) < dedup and abs(known.y - my) < dedup:
                    crate = known
                    break
            if crate is None:
                crate = self._placed_here(mx, my)
            if crate is None:
                # the seed's id = len(crates) + 1, generalised: the smallest id not in use
                # (the same number while nothing is forgotten), so slots are reused
                crate = CrateBelief(self._free_id(), mx, my, det.color, last_seen=stamp)
                self.crates.append(crate)
                created.append(crate.id)
            else:
                seen.add(id(crate))
                crate.seen_count += 1
                crate.last_seen = stamp
                crate.misses = 0
                if not crate.collected or crate.placed_in is not None:
                    crate.color = det.color
        return created, seen

    def _associate_gated(self, detections: list[CrateDetection], mxs: np.ndarray, mys: np.ndarray,
                         on_table: np.ndarray, stamp: float) -> tuple[list[int], set[int], tuple]:
        """gated_nn: the frame's detections (at map (mxs, mys); the rows ``on_table``: those on the
        playing area, off the granary) paired with the crates on the floor by one
        global nearest neighbour assignment within the gate (see the module docstring); an unpaired
        detection is a placed crate seen again, or a new crate. Also returns the crates on the floor
        after the frame, their positions and which were seen (as :meth:`_count_misses` takes them)."""
        created: list[int] = []
        seen: set[int] = set()
        floor = [b for b in self.crates if not b.collected]
        bx = np.array([b.x for b in floor], dtype=np.float64)
        by = np.array([b.y for b in floor], dtype=np.float64)
        seen_mask = np.zeros(len(floor), dtype=np.bool_)
        if not detections:
            return created, seen, (floor, bx, by, seen_mask)
        # usable: on the playing area, off the granary, and not where a crate given up lies
        rows = on_table
        ignored = self._ignored
        if ignored:
            dedup = self.dedup
            rows = np.array([i for i, mx, my in zip(rows.tolist(), mxs[rows].tolist(), mys[rows].tolist())
                             if not any(abs(mx - x) < dedup and abs(my - y) < dedup for x, y, _ in ignored)],
                            dtype=np.int64)
        if len(rows) == 0:
            return created, seen, (floor, bx, by, seen_mask)
        umx, umy = mxs[rows], mys[rows]
        if floor:
            # the pairs within the gate and the frame's least-cost pairing, compiled (tested against the
            # optimum of the whole frame's assignment)
            match = _match_in_gate_k(umx, umy, bx, by, self.gate).tolist()
        else:
            match = [-1] * len(rows)
        for i, mx, my, j in zip(rows.tolist(), umx.tolist(), umy.tolist(), match):
            det = detections[i]
            if j >= 0:
                b = floor[j]
                seen.add(id(b))
                b.seen_count += 1
                b.last_seen = stamp
                b.misses = 0
                b.color = det.color
                a = 1.0 / min(b.seen_count, SMOOTHING_SIGHTINGS)
                b.x += a * (mx - b.x)
                b.y += a * (my - b.y)
                bx[j], by[j], seen_mask[j] = b.x, b.y, True
                continue
            placed = self._placed_here(mx, my)
            if placed is not None:
                placed.seen_count += 1
                placed.last_seen = stamp
                placed.color = det.color
                continue
            fresh = CrateBelief(self._free_id(), mx, my, det.color, last_seen=stamp)
            self.crates.append(fresh)
            created.append(fresh.id)
            seen.add(id(fresh))
        if created:  # new crates come last in the list, on the floor and seen
            fresh_ones = self.crates[len(self.crates) - len(created):]
            floor = floor + fresh_ones
            bx = np.concatenate((bx, [b.x for b in fresh_ones]))
            by = np.concatenate((by, [b.y for b in fresh_ones]))
            seen_mask = np.concatenate((seen_mask, np.ones(len(fresh_ones), dtype=np.bool_)))
        return created, seen, (floor, bx, by, seen_mask)

    def _count_misses(self, seen: set[int], pose: Pose2D, stamp: float, floor: tuple | None = None) -> None:
        """Negative evidence: a crate on the floor under our robot is dropped; one the camera should have
        seen (``seen``: the ids of the beliefs detected in this frame) and did not counts a miss.
        ``floor``: (the crates on the floor in list order, their x and y, whether each was seen), as
        :meth:`_associate_gated` leaves them (None: worked out here)."""
        ne = self.negative_evidence
        cam = self.camera
        assert ne is not None and cam is not None
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        camx, camy = pose.x + cam.offset * c, pose.y + cam.offset * s
        reach = cam.max_range - ne.margin
        half_fov = 0.5 * cam.fov
        margin = ne.margin
        opp = self.opponent
        occluded = opp.seen
        ex, ey, r2 = opp.x - camx, opp.y - camy, ne.occluder_radius ** 2  # the opponent seen from the camera
        hl, hw = self._half_body
        if floor is None:
            crates = [b for b in self.crates if not b.collected]
            floor = (crates, np.array([b.x for b in crates], dtype=np.float64),
                     np.array([b.y for b in crates], dtype=np.float64),
                     np.array([id(b) in seen for b in crates], dtype=np.bool_))
        floor, bx, by, seen_mask = floor
        if not floor:
            return
        # which beliefs lie under the robot (1) or in view, unseen and not occluded (2), compiled
        # (tested against a vectorised reference)
        codes = _missed_k(bx, by, seen_mask, pose.x, pose.y, c, s, camx, camy, reach, half_fov, margin, occluded,
                          ex, ey, r2, hl, hw)
        gone = []
        for k in np.flatnonzero(codes).tolist():
            b = floor[k]
            if codes[k] == 1:
                gone.append(b)
                self.dropped.append(DroppedCrate(dataclasses.replace(b), stamp, DropReason.UNDER_ROBOT))
                continue
            b.misses += 1
            after_opponent = b.opponent_near > b.last_seen
            if b.misses >= (ne.opponent_misses if after_opponent else ne.misses):
                gone.append(b)
                reason = DropReason.UNSEEN_AFTER_OPPONENT if after_opponent else DropReason.UNSEEN
                self.dropped.append(DroppedCrate(dataclasses.replace(b), stamp, reason))
        if gone:
            dead = {id(b) for b in gone}
            self.crates = [b for b in self.crates if id(b) not in dead]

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

    def add_pantry_detections(self, detections: list[PantryDetection], pose: Pose2D, stamp: float) -> None:
        """Integrate pantry detections (the seed's pantry_cb: first sighting fixes the position)."""
        for det in detections:
            if det.id not in self.pantries:
                mx, my = robot_to_map(pose, det.x, det.y)
                self.pantries[det.id] = PantryBelief(det.id, mx, my)
            self.pantries[det.id].last_seen = stamp

    def _count_pantry_contents(self, detections: list[CrateDetection], mx: np.ndarray, my: np.ndarray,
                               stamp: float) -> None:
        """Crates seen inside a known pantry's square this frame, by colour (detections at map (mx, my)).

        A pantry the camera saw in this frame (its detection came with the
        same stamp, before the crates') with no crate inside is seen empty:
        its counts go back to zero. A pantry not seen keeps its last counts.
        """
        pantries = list(self.pantries.values())
        if not pantries:
            return
        if detections:
            team = self.team
            counts = _pantry_counts_k(mx, my, np.array([det.color is team for det in detections], dtype=np.bool_),
                                      np.array([p.x for p in pantries]), np.array([p.y for p in pantries]),
                                      0.5 * rules.PANTRY_SIZE).tolist()
        else:
            counts = [[0, 0, 0]] * len(pantries)
        for p, (ours, theirs, inside) in zip(pantries, counts):
            if inside or p.last_seen == stamp:
                p.seen_ours = ours
                p.seen_theirs = theirs

    def observe_opponent(self, x: float, y: float, stamp: float) -> None:
        """Record a sighting of the opponent at map (x, y) [m]."""
        self.opponent = OpponentBelief(x, y, stamp)
        ne = self.negative_evidence
        if ne is not None:
            r2 = ne.opponent_reach ** 2
            for b in self.crates:
                if not b.collected and (b.x - x) ** 2 + (b.y - y) ** 2 <= r2:
                    b.opponent_near = stamp

    # --- manipulation outcomes ---
    def crate(self, crate_id: int) -> CrateBelief | None:
        """The crate with this id, if known."""
        for c in self.crates:
            if c.id == crate_id:
                return c
        return None

    def mark_picked(self, crate_id: int) -> None:
        """The gripper picked this crate.

        A crate dropped by negative evidence whose id no other crate has
        taken since comes back, in the gripper: it was there after all.
        """
        c = self.crate(crate_id)
        if c is None:
            c = next((d.belief for d in reversed(self.dropped) if d.belief.id == crate_id), None)
            if c is None:
                return
            c = dataclasses.replace(c, misses=0)
            self.crates.append(c)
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
        """Crates known, not collected, and not lying in a pantry or our nest (where they score).

        With ``steal_from_pantries``, a crate lying in a pantry with the
        opponent's colour up (and not one we placed) is fetchable too: the
        pantries are shared, and the rules allow stealing and flipping there.
        """
        return [c for c in self.crates if not c.collected and
                (not in_scoring_zone(c.x, c.y, self.team) or (self.steal_from_pantries and self.stealable(c)))]

    def stealable(self, c: CrateBelief) -> bool:
        """Whether crate ``c`` lies in a pantry with the opponent's colour up, and was not placed by us."""
        return c.placed_in is None and c.color is not self.team and _in_pantry(c.x, c.y) is not None


def min_cost_assignment(cost: list[list[float]]) -> list[int]:
    """The column of each row in a minimum-total-cost assignment of an n x m cost matrix, n <= m.

    The Hungarian method with potentials (O(n^2 m)), compiled, for the
    few-by-few problems of one camera frame, where importing
    scipy.optimize (half a second) would cost more than every frame of a
    match; the same answers as scipy's ``linear_sum_assignment`` up to ties.
    """
    n = len(cost)
    if n == 0:
        return []
    m = len(cost[0])
    if m < n:
        raise ValueError(f"need at least as many columns as rows (got {n} x {m})")
    return _min_cost_assignment_k(np.asarray(cost, dtype=np.float64)).tolist()


def in_scoring_zone(x: float, y: float, team: Team) -> bool:
    """Whether map point (x, y) [m] lies in a pantry or in ``team``'s nest."""
    return _in_pantry(x, y) is not None or rules.NESTS[team].contains(x, y)


# (id, x_min, y_min, x_max, y_max) of each pantry, the comparisons of Rect.contains written out (a
# call per pantry and point cost ~2 % of a fast match)
_PANTRY_BOUNDS = tuple((p.id, p.rect.x_min, p.rect.y_min, p.rect.x_max, p.rect.y_max) for p in rules.PANTRIES)


def _in_pantry(x: float, y: float) -> int | None:
    """The id of the pantry holding map point (x, y), if any (edges included, as Rect.contains)."""
    for pid, x0, y0, x1, y1 in _PANTRY_BOUNDS:
        if x0 <= x <= x1 and y0 <= y <= y1:
            return pid
    return None


_NO_POINTS = np.empty(0)
_NO_POINTS.flags.writeable = False
# the playing area's length and width, and the granary's corners [m]
_PLAYABLE = (rules.TABLE_LENGTH, rules.TABLE_WIDTH, rules.GRANARY.x_min, rules.GRANARY.y_min, rules.GRANARY.x_max,
             rules.GRANARY.y_max)


@numba.njit(cache=True)
def _to_map_k(det, px, py, c, s, length, width, gx0, gy0, gx1, gy1):
    """Robot-frame points det (n, 2) in the map frame of the pose (px, py) with heading cosine c and
    sine s (robot_to_map's arithmetic: px + c x - s y, py + s x + c y), and the indices of those on
    the playing area (0 < x < length, 0 < y < width) and off the granary rectangle (edges included)."""
    n = det.shape[0]
    mx = np.empty(n)
    my = np.empty(n)
    rows = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        x = px + c * det[i, 0] - s * det[i, 1]
        y = py + s * det[i, 0] + c * det[i, 1]
        mx[i] = x
        my[i] = y
        if 0.0 < x < length and 0.0 < y < width and not (gx0 <= x <= gx1 and gy0 <= y <= gy1):
            rows[k] = i
            k += 1
    return mx, my, rows[:k]


@numba.njit(cache=True)
def _pantry_counts_k(mx, my, ours, sx, sy, half):
    """For each pantry square of centre (sx[k], sy[k]) and half side ``half``: (detections of our
    colour inside it, of theirs, any inside), a detection at map (mx[i], my[i]) lying inside when
    |mx - sx| <= half and |my - sy| <= half (edges included)."""
    out = np.zeros((sx.shape[0], 3), dtype=np.int64)
    for i in range(mx.shape[0]):
        for k in range(sx.shape[0]):
            if abs(mx[i] - sx[k]) <= half and abs(my[i] - sy[k]) <= half:
                out[k, 0 if ours[i] else 1] += 1
                out[k, 2] = 1
    return out


@numba.njit(cache=True)
def _min_cost_assignment_k(cost):
    """:func:`min_cost_assignment` on an (n, m) float64 array, n <= m: the same steps, the same answers."""
    n, m = cost.shape
    out = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return out
    inf = np.inf
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    row_of = np.zeros(m + 1, dtype=np.int64)
    way = np.zeros(m + 1, dtype=np.int64)
    minv = np.empty(m + 1)
    used = np.empty(m + 1, dtype=np.bool_)
    for i in range(1, n + 1):
        row_of[0] = i
        j0 = 0
        minv[:] = inf
        used[:] = False
        while True:
            used[j0] = True
            i0 = row_of[j0]
            delta = inf
            j1 = 0
            for j in range(1, m + 1):
                if not used[j]:
                    cur = cost[i0 - 1, j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j] = cur
                        way[j] = j0
                    if minv[j] < delta:
                        delta = minv[j]
                        j1 = j
            for j in range(m + 1):
                if used[j]:
                    u[row_of[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if row_of[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            row_of[j0] = row_of[j1]
            j0 = j1
    for j in range(1, m + 1):
        if row_of[j]:
            out[row_of[j] - 1] = j - 1
    return out


@numba.njit(cache=True)
def _match_in_gate_k(mx, my, bx, by, gate):
    """The belief index of each detection (-1: none) in the pairing of least total squared distance,
    where each detection may take a belief within ``gate`` (Euclidean, strictly) and leaving one
    unpaired costs gate squared. Detections that share no candidate are independent: each
    connected group (union-find over shared candidates) is solved on its own by
    :func:`_min_cost_assignment_k`, with one "new crate" column per detection, and a group of one
    detection with one candidate is that pair."""
    n = mx.shape[0]
    f = bx.shape[0]
    gate2 = gate * gate
    cand = np.empty((n, max(f, 1)), dtype=np.int64)
    dist = np.empty((n, max(f, 1)))
    count = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(f):
            dx = bx[j] - mx[i]
            if dx > gate or dx < -gate:
                continue
            dy = by[j] - my[i]
            if dy > gate or dy < -gate:
                continue
            d2 = dx * dx + dy * dy
            if d2 < gate2:
                cand[i, count[i]] = j
                dist[i, count[i]] = d2
                count[i] += 1
    match = np.full(n, -1, dtype=np.int64)
    # connected groups: detections sharing a candidate belief (union-find)
    parent = np.arange(n)
    owner = np.full(max(f, 1), -1, dtype=np.int64)
    for i in range(n):
        for q in range(count[i]):
            j = cand[i, q]
            k = owner[j]
            if k < 0:
                owner[j] = i
            elif k != i:
                a = i
                while parent[a] != a:
                    parent[a] = parent[parent[a]]
                    a = parent[a]
                b = k
                while parent[b] != b:
                    parent[b] = parent[parent[b]]
                    b = parent[b]
                parent[a] = b
    root = np.empty(n, dtype=np.int64)
    for i in range(n):
        a = i
        while parent[a] != a:
            a = parent[a]
        root[i] = a
    done = np.zeros(n, dtype=np.bool_)
    rows = np.empty(n, dtype=np.int64)
    col_of = np.full(max(f, 1), -1, dtype=np.int64)
    cols = np.empty(max(f, 1), dtype=np.int64)
    for i in range(n):
        if done[i] or count[i] == 0:
            continue
        nr = 0
        for i2 in range(i, n):
            if count[i2] > 0 and root[i2] == root[i]:
                rows[nr] = i2
                nr += 1
                done[i2] = True
        if nr == 1 and count[i] == 1:  # one detection, one candidate: inside its gate
            match[i] = cand[i, 0]
            continue
        for r in range(nr):
            for q in range(count[rows[r]]):
                col_of[cand[rows[r], q]] = 0
        nc = 0
        for j in range(f):  # the candidates in belief order
            if col_of[j] == 0:
                col_of[j] = nc + 1  # 1-based while marking
                cols[nc] = j
                nc += 1
        big = gate2 * (nr + 1)  # dearer than leaving every detection alone: never chosen
        cost = np.full((nr, nc + nr), big)
        for r in range(nr):
            i2 = rows[r]
            for q in range(count[i2]):
                cost[r, col_of[cand[i2, q]] - 1] = dist[i2, q]
            cost[r, nc + r] = gate2
        got = _min_cost_assignment_k(cost)
        for r in range(nr):
            if got[r] < nc:
                match[rows[r]] = cols[got[r]]
        for q in range(nc):
            col_of[cols[q]] = -1
    return match


@numba.njit(cache=True)
def _missed_k(bx, by, seen, px, py, c, s, camx, camy, reach, half_fov, margin, occluded, ex, ey, r2, hl, hw):
    """Negative evidence's geometry for the beliefs on the floor at (bx, by): 1 for one inside our
    robot's footprint (half length hl, half width hw about (px, py), heading (c, s); hl = 0: none),
    2 for one not ``seen`` in this frame that lies in the camera's view at (camx, camy) by the
    margin and whose line of sight clears the opponent's disc (centre (ex, ey) from the camera,
    radius squared r2, when ``occluded``), 0 otherwise (the arithmetic of the loop it replaced;
    Python's hypot)."""
    n = bx.shape[0]
    codes = np.zeros(n, dtype=np.int8)
    for k in range(n):
        if hl > 0:
            dx = bx[k] - px
            dy = by[k] - py
            if abs(c * dx + s * dy) < hl and abs(c * dy - s * dx) < hw:
                codes[k] = 1
                continue
        if seen[k]:
            continue
        dx = bx[k] - camx
        dy = by[k] - camy
        if dx > reach or dx < -reach or dy > reach or dy < -reach:
            continue
        cx = c * dx + s * dy
        cy = c * dy - s * dx
        r = py_hypot(cx, cy)
        if cx < margin or r > reach or abs(math.atan2(cy, cx)) + math.asin(margin / r) > half_fov:
            continue
        if occluded:
            t = (ex * dx + ey * dy) / (dx * dx + dy * dy)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            qx = ex - t * dx
            qy = ey - t * dy
            if qx * qx + qy * qy <= r2:
                continue
        codes[k] = 2
    return codes
