"""HeuristicPolicy: what a strong Eurobot team would script: points per second from the rules."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eurobot_gym import rules
from eurobot_gym.rules import POINTS, Team
from eurobot_gym.scoring import crate_pantry
from eurobot_gym.spaces import DecodedObservation
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.costmap import INSCRIBED_INFLATED_OBSTACLE, Costmap
from nav_core.planning import distance_field

from .base import ScriptedPolicy

__all__ = ["HeuristicPolicy"]


class HeuristicPolicy(ScriptedPolicy):
    """Chooses the option with the most points per second, from the rules and planned path lengths.

    * Values from RULES.md: a crate delivered to a pantry is 3, plus 5 when it
      gives us the strict majority there (so an empty pantry is worth 8 and a
      third crate in a pantry we already lead only 3: spreading pays); a crate
      in our nest is 2 while fewer than 6 are there; ending fully in the nest
      is 10; a crate still held at 100 s is worth nothing.
    * Times from the planner: path lengths over the inflated table costmap
      (a Dijkstra distance field from the estimated pose, one per decision)
      at ``speed`` [m/s] (an effective speed, below the 0.5 m/s cruise: it
      covers acceleration, slowing near obstacles and replanning) plus 1 s
      of turning and approach, and ``manipulation_time`` [s] per pick or place;
      a fetch is costed as the trip to the crate and on to the best pantry.
    * Every option must leave time to reach the nest (``park_margin`` [s] of
      slack); when only that time is left, park.
    * Targets within 0.4 m of the opponent's last position (seen in the last
      5 s) cost ``opponent_penalty`` [s] more: it is probably in the way.
    * Batching: while the gripper holds crates and has room, the nearest
      fetchable crate within ``batch_radius`` [m] of the robot is picked
      before anything else, so a row of crates is collected in one visit
      and delivered in one trip (each option pays a fixed cost of several
      seconds in the executor, so a second trip for a neighbour costs far
      more than the pick). On 20 held-out seeds of EurobotMissionFast-v0 this
      rule alone raised the mean score from 56.5 to 76.8 (0.2 m: 72.3,
      0.4 m: 72.8 on the tuning seeds; 0 turns it off).
    * Stealing and flipping (``steal``): a crate of the opponent's colour
      lying in a pantry (the mask offers no other crate lying in one) is
      worth what its removal does to our majority there (+5 when the pantry
      is tied) plus what it brings where it goes, its own pantry included
      with one crate of theirs fewer: picked up and put back flipped, it
      scores 3 for us (and the majority where that tips it) at the cost of
      one short trip. Off by default: on the full stack (EurobotMission-v0,
      greedy opponent, seeds 3000-3019) it cost our score 1.3 points (93.1
      without, 91.7 with; 91.1 stealing only where it wins a majority) and
      took 1.3 from the opponent's; on the fast variant it gained 2.7 on
      those seeds and 0.1 on 30 others. Crates lying in a pantry are then
      not fetched.
    * With nothing worth doing the robot scans.
    """

    def __init__(
        self,
        env: Any = None,
        team: Team | None = None,
        speed: float = 0.25,
        manipulation_time: float = 1.5,
        park_margin: float = 4.0,
        opponent_penalty: float = 3.0,
        batch_radius: float = 0.3,
        steal: bool = False,
        **layout: Any,
    ) -> None:
        super().__init__(env, **layout)
        base = getattr(env, "unwrapped", env)
        self.team = team or (base.config.world.team if base is not None else Team.BLUE)
        self.speed = speed
        self.manipulation_time = manipulation_time
        self.park_margin = park_margin
        self.opponent_penalty = opponent_penalty
        self.batch_radius = batch_radius
        self.steal = steal
        self.costmap = Costmap(table_occupancy_grid(0.02))
        self._costs = self.costmap.costs
        self._res = self.costmap.resolution
        self._passable = self._costs < INSCRIBED_INFLATED_OBSTACLE
        nest = rules.NESTS[self.team]
        self.nest_xy = nest.centre

    # --- travel times ---
    def _field(self, x: float, y: float) -> np.ndarray:
        info = self.costmap.info
        ix, iy = info.world_to_grid(x, y)
        ix = min(max(ix, 0), info.width - 1)
        iy = min(max(iy, 0), info.height - 1)
        if not self._passable[iy, ix]:  # start in the inflation: from the nearest passable cell
            ys, xs = np.nonzero(self._passable)
            k = int(np.argmin((xs - ix) ** 2 + (ys - iy) ** 2))
            ix, iy = int(xs[k]), int(ys[k])
        return distance_field(self._costs, (ix, iy)) * self._res

    def _distance(self, field: np.ndarray, x: float, y: float, radius: float = 0.25) -> float:
        """Path length [m] to within ``radius`` of (x, y) (targets by a border lie in the inflation)."""
        info = self.costmap.info
        lo = info.world_to_grid(x - radius, y - radius)
        hi = info.world_to_grid(x + radius, y + radius)
        window = field[max(0, lo[1]) : hi[1] + 1, max(0, lo[0]) : hi[0] + 1]
        return float(window.min()) if window.size else math.inf

    def _seconds(self, metres: float) -> float:
        return metres / self.speed + 1.0  # 1 s for turning towards the target and the final approach

    # --- the decision ---
    def choose(self, obs: DecodedObservation, mask: np.ndarray) -> int:
        a = self.actions
        field = self._field(obs.x, obs.y)
        to_nest = self._seconds(self._distance(field, *self.nest_xy, radius=0.05))
        in_nest = rules.NESTS[self.team].contains(obs.x, obs.y)
        if obs.time_left <= to_nest + self.park_margin and mask[a.park]:
            return a.park
        pantry_value = self._pantry_values(obs)
        known_pantries = [j for j in range(len(obs.pantry_known)) if obs.pantry_known[j]]
        best_gain_new = max((pantry_value[j] for j in known_pantries), default=POINTS.crate_in_pantry)
        opp_near = self._opponent_filter(obs)
        candidates: list[tuple[float, int]] = []
        if obs.carried > 0:
            for j in known_pantries:
                if not mask[a.deliver0 + j]:
                    continue
                px, py = obs.pantry_xy[j]
                t = self._seconds(self._distance(field, px, py)) + self.manipulation_time + opp_near(px, py)
                back = self._seconds(math.dist((px, py), self.nest_xy) * 1.2)
                if t + back + self.park_margin <= obs.time_left:
                    candidates.append((pantry_value[j] / t, a.deliver0 + j))
            if mask[a.deliver_nest] and obs.nest_crates < POINTS.max_nest_crates:
                t = to_nest + self.manipulation_time
                if t + self.park_margin <= obs.time_left:
                    candidates.append((POINTS.crate_in_nest / t, a.deliver_nest))
        if obs.carried < self.capacity:
            for i in range(a.crate_slots):
                if not mask[i]:
                    continue
                cx, cy = obs.crate_xy[i]
                source = crate_pantry(cx, cy)
                if source is not None and not (self.steal and obs.crate_colour[i] < 0 and obs.pantry_ours[source] == 0):
                    continue
                t1 = self._seconds(self._distance(field, cx, cy)) + self.manipulation_time + opp_near(cx, cy)
                if known_pantries:
                    def trip(j: int) -> float:
                        return self._seconds(1.2 * math.dist((cx, cy), obs.pantry_xy[j])) + self.manipulation_time

                    values, taken = pantry_value, 0.0
                    if source is not None:  # one of theirs leaves its pantry: its majority, and its value there
                        values, taken = self._after_steal(obs, source, pantry_value)
                    j = max(known_pantries, key=lambda j: (values[j] / trip(j), -j))
                    t2 = trip(j)
                    back = self._seconds(1.2 * math.dist(obs.pantry_xy[j], self.nest_xy))
                    gain = values[j] + taken
                elif source is not None:
                    continue
                else:  # no pantry seen yet: assume one a metre away
                    t2, back, gain = self._seconds(1.0) + self.manipulation_time, to_nest, best_gain_new
                if t1 + t2 + back + self.park_margin <= obs.time_left:
                    candidates.append((gain / (t1 + t2), i))
        if 0 < obs.carried < self.capacity and self.batch_radius > 0:
            # batching: a crate within reach of the one just picked comes first (its candidate passed the
            # time checks above, so it still leaves time to deliver and park)
            near = [(math.hypot(obs.crate_xy[i][0] - obs.x, obs.crate_xy[i][1] - obs.y), i)
                    for _, i in candidates if i < a.crate_slots]
            near = [c for c in near if c[0] <= self.batch_radius]
            if near:
                return min(near)[1]
        if candidates:
            return max(candidates)[1]
        if obs.time_left <= to_nest + self.park_margin + 6.0 and not in_nest and mask[a.park]:
            return a.park
        return a.scan

    def _pantry_values(self, obs: DecodedObservation) -> np.ndarray:
        """Points one more crate of ours brings in each pantry: 3, plus 5 if it wins the majority."""
        ours, theirs = obs.pantry_ours, obs.pantry_theirs
        gains_majority = (ours + 1 > theirs) & ~(ours > theirs)
        return POINTS.crate_in_pantry + POINTS.pantry_majority * gains_majority.astype(float)

    def _after_steal(self, obs: DecodedObservation, source: int, values: np.ndarray) -> tuple[np.ndarray, float]:
        """Pantry values once a crate of theirs has left pantry ``source``, and what its leaving gains us."""
        ours, theirs = int(obs.pantry_ours[source]), int(obs.pantry_theirs[source])
        after = max(theirs - 1, 0)
        taken = POINTS.pantry_majority * float(ours > after and not ours > theirs)
        values = values.copy()
        values[source] = POINTS.crate_in_pantry + POINTS.pantry_majority * float(ours + 1 > after and not ours > after)
        return values, taken

    def _opponent_filter(self, obs: DecodedObservation):
        if obs.opponent_seen and obs.opponent_age < 5.0:
            ox, oy = obs.opponent_xy
            penalty = self.opponent_penalty
            return lambda x, y: penalty if math.hypot(x - ox, y - oy) < 0.4 else 0.0
        return lambda x, y: 0.0
