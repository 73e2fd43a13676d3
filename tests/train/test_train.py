import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from nav_core.config import ConfigError
from train.config import TrainConfig
from train.run import latest_checkpoint, load_config, main

ROOT = Path(__file__).resolve().parents[2]


def smoke_config(tmp_path, steps=192):
    return {
        "env_id": "EurobotMissionFast-v0",
        "eval_env_id": "EurobotMissionFast-v0",
        "total_timesteps": steps,
        "n_envs": 1,
        "seed": 3,
        "eval_freq": 96,
        "eval_episodes": 1,
        "checkpoint_freq": 64,
        "final_eval_env_id": "EurobotMissionFast-v0",
        "final_eval_episodes": 1,
        "out_dir": str(tmp_path / "run"),
        "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    }


def write_yaml(tmp_path, data):
    import yaml

    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.slow
def test_maskable_ppo_smoke_run_saves_a_model_that_loads_and_predicts(tmp_path):
    cfg = write_yaml(tmp_path, smoke_config(tmp_path))
    assert main(["--config", str(cfg), "--no-progress"]) == 0
    run = tmp_path / "run"
    for name in ("model.zip", "config.yaml", "versions.json", "final_eval.json"):
        assert (run / name).is_file(), name
    report = json.loads((run / "final_eval.json").read_text())
    assert report["num_timesteps"] >= 192 and report["final_eval"]["episodes"] == 1
    env = gym.make("EurobotMissionFast-v0")
    pol = policies.make(f"ppo:{run / 'model.zip'}", env)
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
    assert env.unwrapped.action_masks()[int(a)]
    # a corrupt newest checkpoint: --resume falls back to the one before and nothing else is lost
    ckpts = sorted((run / "checkpoints").glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    newest = ckpts[-1]
    newest.write_bytes(newest.read_bytes()[:100])
    assert main(["--config", str(cfg), "--no-progress", "--resume", "--total-timesteps", "320"]) == 0
    report = json.loads((run / "final_eval.json").read_text())
    assert report["num_timesteps"] >= 320
    # a model for other spaces is refused with a clear message
    small = gym.make("EurobotMissionFast-v0", config={"task_manager": {"crate_slots": 8}})
    with pytest.raises(policies.PolicyLoadError, match="shape"):
        policies.load(run / "model.zip", small)


@pytest.mark.slow
def test_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    data = smoke_config(tmp_path, steps=448)
    data["eval_episodes"] = 0
    data["final_eval_episodes"] = 0
    cfg = write_yaml(tmp_path, data)
    proc = subprocess.Popen([sys.executable, "-m", "train", "--config", str(cfg), "--no-progress"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "run" / "checkpoints"
    import time

    deadline = time.time() + 240
    while time.time() < deadline:
        found = latest_checkpoint(ckpt) if ckpt.exists() else None
        if found and found[1] >= 128:
            break
        time.sleep(0.5)
    proc.kill()
    proc.wait()
    found = latest_checkpoint(ckpt)
    assert found is not None and found[1] < 448, "the run finished before it could be killed"
    killed_at = found[1]
    assert main(["--config", str(cfg), "--no-progress", "--resume"]) == 0
    report = json.loads((tmp_path / "run" / "final_eval.json").read_text())
    assert report["num_timesteps"] >= 448
    from sb3_contrib import MaskablePPO

    final = MaskablePPO.load(tmp_path / "run" / "model.zip")
    assert final.num_timesteps == report["num_timesteps"]
    assert latest_checkpoint(ckpt)[1] > killed_at


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="ppo.n_stpes"):
        load_config(str(write_yaml(tmp_path, {"ppo": {"n_stpes": 5}})), {})
    with pytest.raises(ConfigError, match="n_envs"):
        load_config(str(write_yaml(tmp_path, {"n_envs": 0})), {})
    assert main(["--config", str(write_yaml(tmp_path, {"env_config": {"nav": {"bogus": 1}}}))]) == 2
    assert TrainConfig().n_envs == 2


def test_rng_state_round_trip():
    import pickle
    import random

    import torch

    from train.run import rng_state, set_rng_state

    saved = pickle.loads(pickle.dumps(rng_state()))  # as written next to a checkpoint
    first = (random.random(), np.random.random(), torch.rand(1).item())
    set_rng_state(saved)
    assert (random.random(), np.random.random(), torch.rand(1).item()) == first


@pytest.mark.parametrize("path", sorted((ROOT / "train" / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = load_config(str(path), {})
    assert cfg.total_timesteps > 0
    if cfg.backend == "rllib":
        assert cfg.rllib.total_envs() >= 1


def test_backend_and_address_flags_are_checked(tmp_path, capsys):
    cfg = write_yaml(tmp_path, smoke_config(tmp_path))
    assert main(["--config", str(cfg), "--address", "auto", "--no-progress"]) == 2
    assert "--address is for --backend rllib" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="backend"):
        load_config(str(cfg), {"backend": "tf"})
    with pytest.raises(ConfigError, match="rllib.num_env_runners"):
        load_config(str(cfg), {"rllib": {"num_env_runners": -1}})


def test_rllib_backend_without_ray_is_a_clear_error(tmp_path, capsys):
    try:
        import ray  # noqa: F401
        pytest.skip("Ray is installed here: tests/scale cover the backend")
    except ImportError:
        pass
    cfg = write_yaml(tmp_path, smoke_config(tmp_path))
    assert main(["--config", str(cfg), "--backend", "rllib", "--no-progress"]) == 2
    assert "pip install -e '.[scale]'" in capsys.readouterr().err
