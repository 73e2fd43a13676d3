"""Registration of the mission env's variants with Gymnasium (idempotent)."""

from __future__ import annotations

import gymnasium as gym



__all__ = ["register_envs", "ENV_IDS"]

ENV_IDS = {
    "EurobotMission-v0": "full",
    "EurobotMissionSLAM-v0": "slam",
    "EurobotMissionFast-v0": "fast",
}


def register_envs() -> None:
    """Register every variant once; calling again changes nothing."""
    for env_id, preset in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="eurobot_gym.env:EurobotMissionEnv",
            kwargs={"preset": preset},
            # a safety net only: a match ends at 100 s of sim time, terminated
            max_episode_steps=None,
            disable_env_checker=False,
        )



