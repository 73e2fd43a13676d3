"""The mission env under Ray RLlib: built from one config dict, registered in RLlib's registry.

RLlib's env runners build their envs from a name in *RLlib's* registry and one
config dict (an ``EnvContext``); they do not look in Gymnasium's registry.
:func:`make_rllib_env` is that creator and :func:`register_rllib_env`
registers it (call it in the driver before building the algorithm; it
needs ``ray``, the ``scale`` extra). The config dict's keys:

* ``env_id``: a registered id (default ``EurobotMissionFast-v0``);
* ``config``: the env's config overrides, a mapping or a YAML path, as for
  ``gymnasium.make(id, config=...)``;
* ``mask_in_observation``: wrap in :class:`~eurobot_gym.wrappers.ActionMaskObservation`
  (default True), the Dict observation an action-masking RL module reads;
* ``render_mode``: as for ``gymnasium.make``.

Unknown keys are a ``ConfigError`` naming the key. The env is seeded by
RLlib (``reset(seed=...)`` on the first reset of each env runner).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym

from nav_core.config import ConfigError

from .registration import ENV_IDS, register_envs
from .wrappers import ActionMaskObservation

__all__ = ["RLLIB_ENV_NAME", "ENV_CONFIG_KEYS", "make_rllib_env", "register_rllib_env"]

RLLIB_ENV_NAME = "EurobotMission"
ENV_CONFIG_KEYS = ("env_id", "config", "mask_in_observation", "render_mode")


def make_rllib_env(env_config: Mapping[str, Any] | None = None) -> gym.Env:
    """One env from one config dict (RLlib's EnvContext or any mapping); see the module docstring."""
    cfg = dict(env_config or {})
    if "num_envs" in cfg:
        raise ConfigError("num_envs", "vector_entry_point vectorisation is not supported: use "
                                      "gym_env_vectorize_mode SYNC or ASYNC (one env per call)")
    unknown = sorted(set(cfg) - set(ENV_CONFIG_KEYS))
    if unknown:
        raise ConfigError(unknown[0], f"unknown key of the RLlib env config; known: {', '.join(ENV_CONFIG_KEYS)}")
    env_id = cfg.get("env_id", "EurobotMissionFast-v0")
    if env_id not in ENV_IDS:
        raise ConfigError("env_id", f"must be one of {', '.join(ENV_IDS)} (got {env_id!r})")
    overrides = cfg.get("config") or None
    if overrides is not None and not isinstance(overrides, (Mapping, str)):
        raise ConfigError("config", f"must be a mapping of env config overrides or a YAML path (got {type(overrides).__name__})")
    mask = cfg.get("mask_in_observation", True)
    if not isinstance(mask, bool):
        raise ConfigError("mask_in_observation", f"must be true or false (got {mask!r})")
    register_envs()  # a fresh worker process may not have imported the package's registration
    env = gym.make(env_id, config=dict(overrides) if isinstance(overrides, Mapping) else overrides,
                   render_mode=cfg.get("render_mode"))
    return ActionMaskObservation(env) if mask else env


def register_rllib_env(name: str = RLLIB_ENV_NAME,
                       creator: Callable[[Mapping[str, Any] | None], gym.Env] | None = None) -> str:
    """Register ``creator`` (default :func:`make_rllib_env`) under ``name`` in RLlib's registry; returns the name.

    A creator that imports ``policies`` before calling :func:`make_rllib_env`
    lets the env runners build policy opponents (``config.opponent``).
    """
    try:
        from ray.tune.registry import register_env
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("Ray RLlib is not installed: pip install -e '.[scale]'") from err
    register_env(name, creator or make_rllib_env)
    return name
