"""The env as RLlib builds it: one config dict, the action mask inside a Dict observation (no Ray needed)."""

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from eurobot_gym.rllib import make_rllib_env
from eurobot_gym.wrappers import ActionMaskObservation
from nav_core.config import ConfigError


class FakeEnvContext(dict):
    """RLlib's EnvContext is a dict with worker attributes; the creator must read only its keys."""

    worker_index = 3
    num_workers = 4
    vector_index = 0


def test_dict_observation_carries_the_mask_of_the_env():
    env = make_rllib_env(FakeEnvContext(env_id="EurobotMissionFast-v0"))
    assert isinstance(env, ActionMaskObservation)
    assert isinstance(env.observation_space, spaces.Dict)
    n = env.action_space.n
    assert env.observation_space["action_mask"].shape == (n,)
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    for _ in range(4):
        mask = obs["action_mask"]
        assert mask.dtype == np.float32 and set(np.unique(mask)) <= {0.0, 1.0}
        np.testing.assert_array_equal(mask.astype(bool), env.unwrapped.action_masks())
        np.testing.assert_array_equal(mask.astype(bool), info["action_mask"])
        valid = np.flatnonzero(mask)
        obs, _, term, trunc, info = env.step(int(valid[-1]))
        if term or trunc:
            break


def test_config_overrides_reach_the_env_and_the_flat_form_is_available():
    env = make_rllib_env({"env_id": "EurobotMissionFast-v0", "config": {"task_manager": {"crate_slots": 8}},
                          "mask_in_observation": False})
    assert isinstance(env.observation_space, spaces.Box)
    assert env.action_space.n == 8 + 13
    assert env.unwrapped.config.task_manager.crate_slots == 8


def test_passes_gymnasium_check_env():
    env = make_rllib_env({"env_id": "EurobotMissionFast-v0"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # the only remark allowed: that a wrapped env is being checked
    assert [str(w.message) for w in caught if "different from the unwrapped" not in str(w.message)] == []


def test_same_seed_same_actions_same_dict_observations():
    def run():
        env = make_rllib_env({"env_id": "EurobotMissionFast-v0"})
        obs, _ = env.reset(seed=11)
        out = [obs]
        for _ in range(3):
            obs, *_ = env.step(int(np.flatnonzero(obs["action_mask"])[0]))
            out.append(obs)
        return out

    for a, b in zip(run(), run()):
        np.testing.assert_array_equal(a["observations"], b["observations"])
        np.testing.assert_array_equal(a["action_mask"], b["action_mask"])


@pytest.mark.parametrize("bad,key", [
    ({"env_idd": "EurobotMission-v0"}, "env_idd"),
    ({"env_id": "CartPole-v1"}, "env_id"),
    ({"config": 3}, "config"),
    ({"mask_in_observation": "yes"}, "mask_in_observation"),
    ({"num_envs": 2}, "num_envs"),
])
def test_bad_env_config_names_the_key(bad, key):
    with pytest.raises(ConfigError, match=key):
        make_rllib_env(bad)


def test_bad_nested_env_override_names_its_path():
    with pytest.raises(ConfigError, match="task_manager.goal_threshold"):
        make_rllib_env({"config": {"task_manager": {"goal_threshold": -1.0}}})
