"""RandomPolicy: uniform over the valid actions."""

from __future__ import annotations

from typing import Any

import numpy as np

from eurobot_gym.spaces import DecodedObservation

from .base import ScriptedPolicy

__all__ = ["RandomPolicy"]


class RandomPolicy(ScriptedPolicy):
    """Picks uniformly among the valid actions; ``seed`` makes it reproducible."""

    def __init__(self, env: Any = None, seed: int | None = 0, **layout: Any) -> None:
        super().__init__(env, **layout)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None) -> None:
        """Start the draws again from ``seed`` (an env playing this policy as its opponent calls it
        at every reset, so the same env seed gives the same episode)."""
        self.rng = np.random.default_rng(seed)

    def choose(self, obs: DecodedObservation, mask: np.ndarray) -> int:
        return int(self.rng.choice(np.flatnonzero(mask)))
