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
    for name in ("model.safetensors", "config.yaml", "versions.json", "final_eval.json"):
        assert (run / name).is_file(), name
    assert not list(run.rglob("*.zip")) and not list(run.rglob("*.pkl")), "a run writes no pickles"
    report = json.loads((run / "final_eval.json").read_text())
    assert report["num_timesteps"] >= 192 and report["final_eval"]["episodes"] == 1
    env = gym.make("EurobotMissionFast-v0")
    pol = policies.make(f"ppo:{run / 'model.safetensors'}", env)
    assert pol.metadata["num_timesteps"] == report["num_timesteps"]
    assert pol.metadata["training"]["config"]["seed"] == 3
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
    assert env.unwrapped.action_masks()[int(a)]
    # a corrupt newest checkpoint: --resume falls back to the one before and nothing else is lost
    ckpts = sorted((run / "checkpoints").glob("model_*_steps.safetensors"), key=lambda p: int(p.stem.split("_")[1]))
    newest = ckpts[-1]
    newest.write_bytes(newest.read_bytes()[:100])
    assert main(["--config", str(cfg), "--no-progress", "--resume", "--total-timesteps", "320"]) == 0
    report = json.loads((run / "final_eval.json").read_text())
    assert report["num_timesteps"] >= 320
    # a model for other spaces is refused with a clear message
    small = gym.make("EurobotMissionFast-v0", config={"task_manager": {"crate_slots": 8}})
    with pytest.raises(policies.PolicyLoadError, match="shape"):
        policies.load(run / "model.safetensors", small)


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
    final = policies.load(tmp_path / "run" / "model.safetensors")
    assert final.metadata["num_timesteps"] == report["num_timesteps"]
    assert latest_checkpoint(ckpt)[1] > killed_at


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="ppo.n_stpes"):
        load_config(str(write_yaml(tmp_path, {"ppo": {"n_stpes": 5}})), {})
    with pytest.raises(ConfigError, match="n_envs"):
        load_config(str(write_yaml(tmp_path, {"n_envs": 0})), {})
    assert main(["--config", str(write_yaml(tmp_path, {"env_config": {"nav": {"bogus": 1}}}))]) == 2
    assert TrainConfig().n_envs == 2


def test_rng_state_round_trip_through_its_json_file(tmp_path):
    import random

    import torch

    from train.rng import read_rng_file, write_rng_file

    random.gauss(0, 1)
    np.random.normal()  # a cached Gaussian is part of the state
    path = write_rng_file(tmp_path / "rng.json")
    first = (random.random(), random.gauss(0, 1), np.random.random(), np.random.normal(), torch.rand(1).item())
    from train.rng import set_rng_state

    set_rng_state(read_rng_file(path))
    assert (random.random(), random.gauss(0, 1), np.random.random(), np.random.normal(), torch.rand(1).item()) == first
    assert json.loads(path.read_text())["format"] == "eurobot-gym/rng-state"


def test_damaged_rng_files_are_errors_naming_file_and_field(tmp_path):
    from train.rng import RNGFileError, read_rng_file, write_rng_file

    path = write_rng_file(tmp_path / "rng.json")
    good = json.loads(path.read_text())
    with pytest.raises(RNGFileError, match="does not exist"):
        read_rng_file(tmp_path / "none.json")
    path.write_text(path.read_text()[:300])
    with pytest.raises(RNGFileError, match="rng.json.*truncated"):
        read_rng_file(path)
    for field, value in (("numpy", {**good["numpy"], "keys": [1, 2]}), ("torch", "%%%"),
                         ("python", {**good["python"], "state": "x"})):
        path.write_text(json.dumps({**good, field: value}))
        with pytest.raises(RNGFileError, match=field):
            read_rng_file(path)


@pytest.mark.slow
def test_resume_falls_back_past_damaged_pairs_completes_a_finished_run_and_runs_no_pickle(tmp_path, caplog):
    import base64
    import os
    import pickle

    data = smoke_config(tmp_path, steps=192)
    data["eval_episodes"] = 0
    cfg = write_yaml(tmp_path, data)
    assert main(["--config", str(cfg), "--no-progress"]) == 0
    run = tmp_path / "run"
    ckpt = run / "checkpoints"
    # killed during its final evaluation: the model and final_eval.json are missing; --resume completes the run
    (run / "final_eval.json").unlink()
    (run / "model.safetensors").unlink()
    assert main(["--config", str(cfg), "--no-progress", "--resume"]) == 0
    assert json.loads((run / "final_eval.json").read_text())["num_timesteps"] == 192
    assert policies.load(run / "model.safetensors").metadata["num_timesteps"] == 192
    # the newest pair loses its RNG file, the one before has a truncated RNG file: both skipped with a warning
    (ckpt / "rng_192_steps.json").unlink()
    rng128 = ckpt / "rng_128_steps.json"
    rng128.write_text(rng128.read_text()[:100])
    # and a pickled RNG file of an older version, carrying a payload, is never loaded
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    (ckpt / "rng_64_steps.pkl").write_bytes(pickle.dumps(Payload()))
    (ckpt / "model_999_steps.zip").write_bytes(base64.b64decode(base64.b64encode(pickle.dumps(Payload()))))
    caplog.set_level("INFO", logger="train")
    assert main(["--config", str(cfg), "--no-progress", "--resume", "--total-timesteps", "256"]) == 0
    text = caplog.text
    assert "rng_192_steps.json' does not exist" in text and "rng_128_steps.json' is truncated" in text
    assert "rng_64_steps.pkl was written by an older version" in text
    assert "resumed from" in text and "model_64_steps.safetensors" in text
    assert not marker.exists()
    assert json.loads((run / "final_eval.json").read_text())["num_timesteps"] >= 256


@pytest.mark.slow
def test_resume_refuses_another_config_or_other_spaces(tmp_path, capsys):
    data = smoke_config(tmp_path, steps=64)
    data.update(eval_episodes=0, final_eval_episodes=0)
    cfg = write_yaml(tmp_path, data)
    assert main(["--config", str(cfg), "--no-progress"]) == 0
    other = write_yaml(tmp_path, {**data, "ppo": {**data["ppo"], "n_epochs": 3}})
    assert main(["--config", str(other), "--no-progress", "--resume"]) == 2
    assert "ppo.n_epochs" in capsys.readouterr().err
    # a checkpoint made for other spaces (its run's config gone): a clear error, not a traceback
    (tmp_path / "run" / "config.yaml").unlink()
    slots = write_yaml(tmp_path, {**data, "env_config": {"task_manager": {"crate_slots": 8}}})
    assert main(["--config", str(slots), "--no-progress", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "trained for observations [223] and 45 actions" in err and "Traceback" not in err


def test_train_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["--config", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    assert main(["--config", str(write_yaml(tmp_path, {"env_id": "CartPole-v1"}))]) == 2
    assert "env_id" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"seed: [1\n\xff")
    assert main(["--config", str(bad)]) == 2
    assert "bad.yaml" in capsys.readouterr().err


def test_train_help_shows_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "(default:" in capsys.readouterr().out


@pytest.mark.parametrize("path", sorted((ROOT / "train" / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = load_config(str(path), {})
    assert cfg.total_timesteps > 0 or cfg.imitation is not None  # the recipe's model is its cloned student
    if cfg.imitation is not None:
        assert cfg.ppo.policy == "slot" and cfg.imitation.teacher == "planner"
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


def test_the_opponent_key_sets_the_env_opponent():
    from train.config import TrainConfig

    assert TrainConfig().opponent == "greedy" and "opponent" not in TrainConfig().env_config
    cfg = TrainConfig(opponent="heuristic")
    assert cfg.env_config["opponent"] == "heuristic"
    assert TrainConfig(env_config={"opponent": "none"}).opponent == "none"
    with pytest.raises(ConfigError) as err:
        TrainConfig(opponent="heuristic", env_config={"opponent": "random"})
    assert err.value.key == "opponent"


@pytest.mark.slow
def test_self_play_snapshots_join_the_training_envs_opponents(tmp_path, caplog):
    import logging

    from train.run import opponent_pool, snapshots

    data = {**smoke_config(tmp_path, steps=256), "n_envs": 2, "eval_episodes": 0,
            "self_play": {"snapshot_freq": 128, "keep": 1, "share": 0.75}}
    cfg = write_yaml(tmp_path, data)
    with caplog.at_level(logging.INFO, logger="train"):
        assert main(["--config", str(cfg), "--no-progress"]) == 0
    snap_dir = tmp_path / "run" / "opponents"
    found = snapshots(snap_dir)
    assert [steps for _, steps in found] == [128, 256]
    # each a model file the policy loader takes, as the envs' "ppo:PATH" opponent does
    pol = policies.load(found[0][0])
    assert pol.metadata["num_timesteps"] == 128
    # the pool: the run's greedy opponent and the newest snapshot only (keep 1), at the odds asked
    specs, weights = opponent_pool(load_config(str(cfg), {}), snap_dir, 255)
    assert specs == ["greedy", f"ppo:{found[0][0].resolve()}"] and weights == pytest.approx([0.25, 0.75])
    assert any("self-play: 2 opponents in the pool (1 snapshots)" in r.getMessage() for r in caplog.records)


def test_self_play_config_is_checked(tmp_path):
    with pytest.raises(ConfigError, match="self_play.keep"):
        load_config(str(write_yaml(tmp_path, {"self_play": {"keep": 0}})), {})
    with pytest.raises(ConfigError, match="self_play"):
        load_config(str(write_yaml(tmp_path, {"backend": "rllib", "self_play": {}})), {})
