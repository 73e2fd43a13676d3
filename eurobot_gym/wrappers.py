"""Wrappers for the mission env: a RecordVideo that keeps the motion inside each option, and the
action mask as part of the observation (the form RLlib's action-masking modules read)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import RecordVideo

__all__ = ["ActionMaskObservation", "RecordOptionVideo"]


class RecordOptionVideo(RecordVideo):
    """Gymnasium's RecordVideo, fed with every frame the env rendered during an option.

    RecordVideo takes one frame per ``step``; one step of this env is a whole
    option (seconds of driving). This subclass appends the env's
    ``option_frames`` (10 Hz of sim time, with the belief overlays) before the
    frame of the decision itself, so a video shows the robot move. Use with
    ``render_mode="rgb_array"``; every RecordVideo argument applies.
    """

    def _capture_frame(self) -> None:
        if self.recording:
            for frame in getattr(self.env.unwrapped, "option_frames", []):
                self.recorded_frames.append(frame)
        super()._capture_frame()


class ActionMaskObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """The flat observation and the action mask together, as a Dict observation.

    ``{"observations": <the env's Box observation>, "action_mask": Box(0, 1,
    (n,), float32)}`` with 1.0 for a valid action: the layout RLlib's
    action-masking RL modules (and ``policies.rllib``) read, for learners that
    cannot call ``action_masks()``. The mask is the env's ``action_masks()``
    at the moment the observation is made, the same as ``info["action_mask"]``.
    ``action_masks()`` stays available for the other learners.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.Discrete):
            raise TypeError(f"ActionMaskObservation needs a Discrete action space (got {env.action_space})")
        n = int(env.action_space.n)
        self.observation_space = spaces.Dict({
            "action_mask": spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32),
            "observations": env.observation_space,
        })

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        mask = np.asarray(self.env.unwrapped.action_masks(), dtype=np.float32)
        return {"action_mask": mask, "observations": observation}

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()
