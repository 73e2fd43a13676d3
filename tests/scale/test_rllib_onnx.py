"""ONNX selectors of RLlib modules: the exported actor gives the module's logits and the RLlib policy's choices.

Needs Ray RLlib and onnxruntime (``make test-scale`` installs both); no Ray
instance is started: the modules are built and saved here, as a training
run's ``model/`` folder holds them.
"""

import os

import gymnasium as gym
import numpy as np
import pytest
import yaml

if os.environ.get("EUROBOT_REQUIRE_RAY"):  # make test-scale: a missing Ray is a failure, not a skip
    import ray.rllib  # noqa: F401
pytest.importorskip("ray.rllib")
pytest.importorskip("onnxruntime")

import torch  # noqa: E402
from ray.rllib.core.columns import Columns  # noqa: E402

import eurobot_gym  # noqa: E402,F401
import policies  # noqa: E402
from eurobot_gym.rllib import make_rllib_env  # noqa: E402
from policies.export import main as export_main  # noqa: E402
from policies.rllib import MaskedPPOTorchRLModule  # noqa: E402

ENV_ID = "EurobotMissionFast-v0"


def saved_module(folder, model_config):
    torch.manual_seed(0)
    env = make_rllib_env({"env_id": ENV_ID})
    module = MaskedPPOTorchRLModule(observation_space=env.observation_space, action_space=env.action_space,
                                    model_config=model_config)
    module.save_to_path(folder)
    return folder


def module_logits(policy, obs):
    with torch.no_grad():
        out = policy.module.forward_inference({Columns.OBS: {
            "observations": torch.from_numpy(obs), "action_mask": torch.ones((len(obs), policy.action_space.n))}})
    return out[Columns.ACTION_DIST_INPUTS].numpy()


@pytest.mark.parametrize("model_config", [
    {"fcnet_hiddens": [32, 16], "vf_share_layers": False},
    {"fcnet_hiddens": [24], "vf_share_layers": True, "fcnet_activation": "relu"},
], ids=["own-encoder-tanh", "shared-encoder-relu"])
def test_rllib_module_exports_with_its_logits_and_choices(tmp_path, model_config):
    run = tmp_path / "run"
    model = saved_module(run / "model", model_config)
    (run / "config.yaml").write_text(yaml.safe_dump({"backend": "rllib", "env_id": ENV_ID, "env_config": {}}))
    out = tmp_path / "rl.onnx"
    assert export_main([f"rllib:{model}", "--out", str(out)]) == 0
    env = gym.make(ENV_ID)
    rl = policies.make(f"rllib:{model}", env)
    selector = policies.make(f"onnx:{out}", env)
    assert selector.metadata["env_id"] == ENV_ID  # from the run's config.yaml
    assert "module_state.pkl" in selector.metadata["source_files"]

    obs_list, masks = [], []
    obs, _ = env.reset(seed=11)
    for _ in range(30):
        mask = env.unwrapped.action_masks()
        obs_list.append(obs)
        masks.append(mask)
        a, _ = selector.predict(obs, action_masks=mask)
        assert int(a) == int(rl.predict(obs, action_masks=mask)[0])
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset(seed=12)
    rng = np.random.default_rng(3)
    random_obs = rng.uniform(-1.0, 1.0, (470, len(obs))).astype(np.float32)
    random_masks = rng.random((470, env.action_space.n)) < 0.3
    random_masks[:, env.unwrapped.actions.scan] = True
    all_obs = np.concatenate([np.array(obs_list, dtype=np.float32), random_obs])
    all_masks = np.concatenate([np.array(masks), random_masks])
    assert np.abs(selector.logits(all_obs) - module_logits(rl, all_obs)).max() < 1e-5
    np.testing.assert_array_equal(selector.predict(all_obs, action_masks=all_masks)[0],
                                  rl.predict(all_obs, action_masks=all_masks)[0])
    env.close()


def test_rllib_export_without_a_run_config_and_of_a_missing_checkpoint(tmp_path, capsys):
    model = saved_module(tmp_path / "model", {"fcnet_hiddens": [8]})
    assert export_main([f"rllib:{model}", "--out", str(tmp_path / "x.onnx")]) == 0
    assert policies.make(f"onnx:{tmp_path / 'x.onnx'}").metadata["env_id"] == "EurobotMission-v0"  # the default
    assert export_main([f"rllib:{tmp_path / 'nothing'}", "--out", str(tmp_path / "y.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "y.onnx").exists()
