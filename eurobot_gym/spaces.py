"""The mission env's action and observation layouts: fixed slots, encoded and decoded by name.

Actions (Discrete, ``n = crate_slots + 10 + 3``):

=====================  ==============================================
index                  option
=====================  ==============================================
0 .. S-1               FETCH the crate in world-model slot i (id i+1)
S .. S+9               DELIVER one carried crate to pantry j
S+10                   DELIVER_NEST: one carried crate to our nest
S+11                   PARK in our nest until the end of the match
S+12                   SCAN: turn in place to look around (always valid)
=====================  ==============================================

Observations: a flat float32 vector, every entry in [-1, 1], laid out as
:class:`ObservationLayout` describes; :meth:`ObservationLayout.decode` turns
one back into named fields, so scripted policies read exactly what learned
ones do. Only what the robot could know is in it: the estimated pose and
its uncertainty, the world model, the clock.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from typing import Any
from dataclasses import dataclass

import numpy as np

from . import rules
from .mission import Option, OptionKind
from .world_model import WorldModel

__all__ = ["ActionLayout", "ObservationLayout", "DecodedObservation"]

N_PANTRIES = len(rules.PANTRIES)
_X_SCALE = rules.TABLE_LENGTH
_Y_SCALE = rules.TABLE_WIDTH


class ActionLayout:
    """Maps action indices to options and back, and builds the validity mask."""

    def __init__(self, crate_slots: int) -> None:
        self.crate_slots = crate_slots
        self.deliver0 = crate_slots
        self.deliver_nest = crate_slots + N_PANTRIES
        self.park = self.deliver_nest + 1
        self.scan = self.park + 1
        self.n = self.scan + 1

    def check(self, action: Any) -> int:
        """``action`` as an index of this layout: an integer (a Python or numpy integer, a whole float, a
        one-element array) in ``0..n-1``; anything else (out of range, non-integer, NaN, a boolean) is a
        ``ValueError`` saying what was given."""
        a = action
        if isinstance(a, np.ndarray):
            if a.size != 1:
                raise ValueError(f"action must be a single integer in [0, {self.n - 1}] (got an array of shape {a.shape})")
            a = a.reshape(()).item()
        if isinstance(a, (bool, np.bool_)):
            raise ValueError(f"action must be an integer in [0, {self.n - 1}] (got the boolean {a!r})")
        if isinstance(a, numbers.Integral):
            a = int(a)
        elif isinstance(a, numbers.Real):
            if not math.isfinite(a) or not float(a).is_integer():
                raise ValueError(f"action must be an integer in [0, {self.n - 1}] (got {action!r})")
            a = int(a)
        else:
            raise ValueError(f"action must be an integer in [0, {self.n - 1}] (got {type(action).__name__} {action!r})")
        if not 0 <= a < self.n:
            raise ValueError(f"action {a} is outside the action space: valid actions are 0..{self.n - 1}")
        return a

    def option(self, action: int) -> Option:
        """The option an action index stands for (world-model crate id = slot + 1)."""
        if action < self.crate_slots:
            return Option(OptionKind.FETCH, action + 1)
        if action < self.deliver_nest:
            return Option(OptionKind.DELIVER, action - self.deliver0)
        if action == self.deliver_nest:
            return Option(OptionKind.DELIVER_NEST)
        if action == self.park:
            return Option(OptionKind.PARK)
        return Option(OptionKind.SCAN)

    def describe(self, action: int) -> str:
        """A short human name, e.g. ``fetch crate 3`` or ``deliver to pantry 5``."""
        o = self.option(action)
        if o.kind is OptionKind.FETCH:
            return f"fetch crate {o.target}"
        if o.kind is OptionKind.DELIVER:
            return f"deliver to pantry {o.target}"
        return o.kind.value.replace("_", " ")

    def mask(self, model: WorldModel, carried: int, capacity: int, time_left: float,
             deliverable: Callable[[int], bool] | None = None,
             avoid: tuple[float, float, float] | None = None) -> np.ndarray:
        """Validity per action (True = valid); SCAN is always valid.

        FETCH i: slot i holds a known crate, not collected, not lying in a
        pantry or our nest (where it already scores; but one of the
        opponent's colour lying in a pantry is fetchable when the world model
        steals, ``task_manager.steal_from_pantries``), and the gripper has
        room. DELIVER j: pantry j is known, a crate is carried and, given
        ``deliverable``, ``deliverable(j)`` (a free approach pose, say).
        DELIVER_NEST: a crate is carried. PARK: always, while time is left.
        ``avoid`` (x, y, radius) [m]: no FETCH of a crate and no DELIVER to a
        pantry whose centre lies within ``radius`` of (x, y) (an opponent that
        rams, :meth:`~eurobot_gym.navigator.Navigator.avoid_zone`).
        """
        m = np.zeros(self.n, dtype=bool)

        def clear(x: float, y: float) -> bool:
            return avoid is None or math.hypot(x - avoid[0], y - avoid[1]) >= avoid[2]

        if time_left > 0:
            if carried < capacity:
                for c in model.fetchable():
                    if 1 <= c.id <= self.crate_slots and clear(c.x, c.y):
                        m[c.id - 1] = True
            if carried > 0:
                for pid in model.pantries:
                    m[self.deliver0 + pid] = (deliverable is None or deliverable(pid)) and \
                        clear(*rules.PANTRIES[pid].centre)
                m[self.deliver_nest] = True
            m[self.park] = True
        m[self.scan] = True
        return m


@dataclass(frozen=True)
class DecodedObservation:
    """An observation by name (units restored: metres, radians, seconds, counts).

    crate_* and pantry_* arrays are per slot; ``crate_colour`` is +1 for our
    colour up, -1 for theirs, 0 for an unknown slot.
    """

    x: float
    y: float
    theta: float
    sigma_xy: float
    sigma_theta: float
    carried: int
    time_left: float
    crate_known: np.ndarray
    crate_xy: np.ndarray
    crate_colour: np.ndarray
    crate_collected: np.ndarray
    pantry_known: np.ndarray
    pantry_xy: np.ndarray
    pantry_ours: np.ndarray
    pantry_theirs: np.ndarray
    nest_crates: int
    opponent_seen: bool
    opponent_xy: np.ndarray
    opponent_age: float


class ObservationLayout:
    """The flat observation's slots, in order, with their scales.

    ====================  ======  =========================================
    field                 size    encoding (value / scale, clipped to [-1, 1])
    ====================  ======  =========================================
    pose                  4       x / 3 m, y / 2 m, cos theta, sin theta
    uncertainty           2       sqrt(max var xy) / 0.5 m, sigma yaw / pi
    carried               1       crates held / carry capacity
    time_left             1       seconds left / 100 s
    per crate slot        5 x S   known, x / 3, y / 2, colour (+1 ours, -1 theirs), collected
    per pantry            5 x 10  known, x / 3, y / 2, our crates / 4, their crates / 4
    nest_crates           1       crates we placed in our nest / 6
    opponent              4       seen, x / 3, y / 2, age / 100 s
    ====================  ======  =========================================
    """

    def __init__(self, crate_slots: int, capacity: int) -> None:
        self.crate_slots = crate_slots
        self.capacity = capacity
        self.pose = slice(0, 4)
        self.uncertainty = slice(4, 6)
        self.carried = 6
        self.time_left = 7
        self.crates = slice(8, 8 + 5 * crate_slots)
        p0 = 8 + 5 * crate_slots
        self.pantries = slice(p0, p0 + 5 * N_PANTRIES)
        self.nest = p0 + 5 * N_PANTRIES
        self.opponent = slice(self.nest + 1, self.nest + 5)
        self.size = self.nest + 5

    def encode(
        self,
        pose: tuple[float, float, float],
        covariance: np.ndarray,
        carried: int,
        time_left: float,
        model: WorldModel,
        now: float,
    ) -> np.ndarray:
        """The observation vector for this belief."""
        o = np.zeros(self.size, dtype=np.float32)
        x, y, th = pose
        o[self.pose] = (x / _X_SCALE, y / _Y_SCALE, math.cos(th), math.sin(th))
        cov = np.nan_to_num(np.asarray(covariance, dtype=np.float64), nan=1.0, posinf=1.0)
        o[self.uncertainty] = (math.sqrt(max(cov[0, 0], cov[1, 1], 0.0)) / 0.5, math.sqrt(max(cov[2, 2], 0.0)) / math.pi)
        o[self.carried] = carried / self.capacity
        o[self.time_left] = time_left / rules.MATCH_DURATION
        crates = o[self.crates].reshape(self.crate_slots, 5)
        for c in model.crates:
            if 1 <= c.id <= self.crate_slots:
                colour = 1.0 if c.color is model.team else -1.0
                crates[c.id - 1] = (1.0, c.x / _X_SCALE, c.y / _Y_SCALE, colour, float(c.collected))
        o[self.crates] = crates.ravel()
        pantries = o[self.pantries].reshape(N_PANTRIES, 5)
        for p in model.pantries.values():
            pantries[p.id] = (1.0, p.x / _X_SCALE, p.y / _Y_SCALE, p.ours() / 4.0, p.seen_theirs / 4.0)
        o[self.pantries] = pantries.ravel()
        o[self.nest] = model.nest_crates / 6.0
        opp = model.opponent
        if opp.seen:
            o[self.opponent] = (1.0, opp.x / _X_SCALE, opp.y / _Y_SCALE, (now - opp.stamp) / rules.MATCH_DURATION)
        return np.clip(np.nan_to_num(o, nan=0.0), -1.0, 1.0)

    def decode(self, obs: np.ndarray) -> DecodedObservation:
        """Named fields of one observation vector."""
        o = np.asarray(obs, dtype=np.float64).reshape(-1)
        if o.shape[0] != self.size:
            raise ValueError(f"observation has {o.shape[0]} entries; this layout expects {self.size}")
        crates = o[self.crates].reshape(self.crate_slots, 5)
        pantries = o[self.pantries].reshape(N_PANTRIES, 5)
        opp = o[self.opponent]
        return DecodedObservation(
            x=o[0] * _X_SCALE,
            y=o[1] * _Y_SCALE,
            theta=math.atan2(o[3], o[2]),
            sigma_xy=o[4] * 0.5,
            sigma_theta=o[5] * math.pi,
            carried=int(round(o[self.carried] * self.capacity)),
            time_left=o[self.time_left] * rules.MATCH_DURATION,
            crate_known=crates[:, 0] > 0.5,
            crate_xy=crates[:, 1:3] * (_X_SCALE, _Y_SCALE),
            crate_colour=np.rint(crates[:, 3]).astype(int),
            crate_collected=crates[:, 4] > 0.5,
            pantry_known=pantries[:, 0] > 0.5,
            pantry_xy=pantries[:, 1:3] * (_X_SCALE, _Y_SCALE),
            pantry_ours=np.rint(pantries[:, 3] * 4.0).astype(int),
            pantry_theirs=np.rint(pantries[:, 4] * 4.0).astype(int),
            nest_crates=int(round(o[self.nest] * 6.0)),
            opponent_seen=bool(opp[0] > 0.5),
            opponent_xy=opp[1:3] * (_X_SCALE, _Y_SCALE),
            opponent_age=opp[3] * rules.MATCH_DURATION,
        )
