"""eurobot_gym: the Eurobot 2026 table, its physics world and the mission environment.

Importing the package registers ``EurobotMission-v0``, ``EurobotMissionSLAM-v0``
and ``EurobotMissionFast-v0`` with Gymnasium (also reachable as
``"eurobot_gym:EurobotMission-v0"``), and makes ``eurobot_gym.wrappers``
available (it needs only Gymnasium: RecordVideo imports moviepy when a
recorder is made, not at import).
"""

from . import wrappers
from .registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "register_envs", "wrappers"]
