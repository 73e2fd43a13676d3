"""GreedyTaskManager: the seed's task manager's decision logic, acting on the observation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eurobot_gym.scoring import crate_pantry
from eurobot_gym.spaces import DecodedObservation

from .base import ScriptedPolicy

__all__ = ["GreedyTaskManager"]


class GreedyTaskManager(ScriptedPolicy):
    """The seed's ``process_task``, reading only the decoded observation.

    The seed's words and the reading implemented here:

    * "Priority 1: Pick nearest uncollected crate" (``select_nearest_crate``:
      ``min(uncollected, key=hypot(robot - crate))``): the nearest known crate
      not collected, by Euclidean distance from the estimated pose, *while
      the gripper has room* (the seed never checks room: taken literally it
      always prefers a crate and never delivers while one is known), and
      not lying in a pantry (the mask offers crates of the opponent's colour
      lying in one, for stealing; the seed's manager fetches none there).
    * "Priority 2: Drop at nearest available pantry" (``select_nearest_pantry``:
      pantries with ``len(p.crates) < max_crates_per_pantry``): when carrying,
      the nearest known pantry holding fewer than ``max_crates_per_pantry``
      (3) of our crates (placed there or seen there).
    * "carried_crate = first crate where collected == True" can name a crate
      already placed; the env's PLACE always puts down the first crate
      still held, which is what the seed means to do.
    * With no crate to fetch and nothing to deliver (or no known pantry with
      room), the seed does nothing; here that is SCAN, which looks around
      and lets time pass. The seed never parks, so neither does this policy.
    """

    def __init__(self, env: Any = None, max_crates_per_pantry: int = 3, **layout: Any) -> None:
        super().__init__(env, **layout)
        self.max_crates_per_pantry = max_crates_per_pantry

    def choose(self, obs: DecodedObservation, mask: np.ndarray) -> int:
        a = self.actions
        here = (obs.x, obs.y)
        if obs.carried < self.capacity:
            crates = [i for i in range(a.crate_slots) if mask[i] and crate_pantry(*obs.crate_xy[i]) is None]
            if crates:
                return min(crates, key=lambda i: (math.dist(here, obs.crate_xy[i]), i))
        if obs.carried > 0:
            pantries = [
                j for j in range(len(obs.pantry_known))
                if mask[a.deliver0 + j] and obs.pantry_ours[j] < self.max_crates_per_pantry
            ]
            if pantries:
                return a.deliver0 + min(pantries, key=lambda j: (math.dist(here, obs.pantry_xy[j]), j))
        return a.scan
