"""eurobot_gym: the Eurobot 2026 table, its physics world and the mission environment.

Importing the package registers ``EurobotMission-v0``, ``EurobotMissionSLAM-v0``
and ``EurobotMissionFast-v0`` with Gymnasium (also reachable as
``"eurobot_gym:EurobotMission-v0"``), and makes ``eurobot_gym.wrappers``
available (it needs only Gymnasium: RecordVideo imports moviepy when a
recorder is made, not at import). ``eurobot_gym.parallel_env(env_id, config=...)``
builds the two-team PettingZoo env (:mod:`eurobot_gym.parallel`; it imports
pettingzoo, the ``multi`` extra, when called).
"""

from . import wrappers
from .registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "parallel_env", "register_envs", "wrappers"]


def parallel_env(env_id: str = "EurobotMission-v0", config=None, render_mode: str | None = None):
    """Both teams as PettingZoo agents: :func:`eurobot_gym.parallel.parallel_env` (needs pettingzoo)."""
    from .parallel import parallel_env as make

    return make(env_id, config=config, render_mode=render_mode)
