"""The Policy protocol (stable-baselines3's ``predict`` shape) and the scripted-policy base class."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from eurobot_gym.rules import Team
from eurobot_gym.spaces import ActionLayout, DecodedObservation, ObservationLayout
from eurobot_gym.world_model import in_scoring_zone

__all__ = ["Policy", "ScriptedPolicy", "layouts_for", "mask_from_observation"]


@runtime_checkable
class Policy(Protocol):
    """Anything that maps observations (and action masks) to actions, as SB3 models do.

    ``predict(observation, state=None, episode_start=None, deterministic=True,
    action_masks=None) -> (action, state)``: a single observation gives a
    0-d action array, a batch (N, D) gives (N,) actions.
    """

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]: ...


def layouts_for(env: Any = None, crate_slots: int = 32, capacity: int = 4) -> tuple[ObservationLayout, ActionLayout]:
    """The observation and action layouts of ``env`` (any wrapper of EurobotMissionEnv), or the defaults."""
    if env is not None:
        base = getattr(env, "unwrapped", env)
        return base.layout, base.actions
    return ObservationLayout(crate_slots, capacity), ActionLayout(crate_slots)


def mask_from_observation(obs: DecodedObservation, actions: ActionLayout, capacity: int,
                          team: Team = Team.BLUE) -> np.ndarray:
    """The env's action mask as far as the observation tells it (ActionLayout.mask's rules).

    One thing the observation cannot tell: whether every approach pose of a
    pantry is blocked (the env then masks DELIVER to it). So this mask may
    allow a delivery that the env's forbids, never the reverse; pass the
    env's ``action_masks()`` when there is an env.
    """
    m = np.zeros(actions.n, dtype=bool)
    if obs.time_left > 0:
        if obs.carried < capacity:
            in_zone = np.array([in_scoring_zone(x, y, team) for x, y in obs.crate_xy], dtype=bool)
            m[: actions.crate_slots] = obs.crate_known & ~obs.crate_collected & ~in_zone
        if obs.carried > 0:
            m[actions.deliver0 : actions.deliver0 + len(obs.pantry_known)] = obs.pantry_known
            m[actions.deliver_nest] = True
        m[actions.park] = True
    m[actions.scan] = True
    return m


class ScriptedPolicy:
    """Base of the hand-written policies: decode each observation, call :meth:`choose`.

    Subclasses implement ``choose(obs, mask) -> int``; the base handles single
    observations and batches, and falls back to the observation-derived mask
    when none is given. Whatever ``choose`` returns, an invalid action is
    replaced by SCAN, so a scripted policy only ever returns valid actions.
    """

    def __init__(self, env: Any = None, crate_slots: int = 32, capacity: int = 4) -> None:
        self.layout, self.actions = layouts_for(env, crate_slots, capacity)
        self.capacity = self.layout.capacity
        base = getattr(env, "unwrapped", env)
        self.team = base.config.world.team if base is not None else Team.BLUE

    def choose(self, obs: DecodedObservation, mask: np.ndarray) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self) -> None:
        """Forget any per-episode memory (called at episode starts)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.shape[1] != self.layout.size:
            raise ValueError(
                f"observation has {batch.shape[1]} entries; {type(self).__name__} expects {self.layout.size} "
                f"(crate_slots={self.layout.crate_slots})"
            )
        masks = None if action_masks is None else np.asarray(action_masks, dtype=bool).reshape(len(batch), -1)
        if episode_start is not None and np.any(episode_start):
            self.reset()
        out = np.empty(len(batch), dtype=np.int64)
        for i, row in enumerate(batch):
            decoded = self.layout.decode(row)
            mask = masks[i] if masks is not None else mask_from_observation(decoded, self.actions, self.capacity, self.team)
            a = int(self.choose(decoded, mask))
            out[i] = a if 0 <= a < len(mask) and mask[a] else self.actions.scan
        return (out[0] if single else out), state
