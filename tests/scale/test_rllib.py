"""The scale-out path on a local Ray instance started here (loopback, 2 CPUs): RLlib training, Ray evaluation.

Skipped when Ray RLlib is not installed (the default install); ``make
test-scale`` runs the whole suite in an environment with the ``scale``
extra, where these run too.
"""

import csv
import json
import os

import numpy as np
import pytest

if os.environ.get("EUROBOT_REQUIRE_RAY"):  # make test-scale: a missing Ray is a failure, not a skip
    import ray.rllib  # noqa: F401
pytest.importorskip("ray.rllib")

import gymnasium as gym  # noqa: E402
import ray  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

import eurobot_gym  # noqa: E402,F401
import policies  # noqa: E402
from eurobot_gym.rllib import make_rllib_env  # noqa: E402
from policies import PolicyLoadError  # noqa: E402
from policies.rllib import MaskedPPOTorchRLModule  # noqa: E402

# one Ray instance for this module: every test of it runs on one xdist worker (make test-scale: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def local_ray():
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    yield
    ray.shutdown()


def rllib_config(tmp_path, steps):
    return {
        "backend": "rllib",
        "env_id": "EurobotMissionFast-v0",
        "eval_env_id": "EurobotMissionFast-v0",
        "total_timesteps": steps,
        "seed": 4,
        "eval_freq": 64,
        "eval_episodes": 1,
        "checkpoint_freq": 64,
        "final_eval_env_id": "EurobotMissionFast-v0",
        "final_eval_episodes": 1,
        "out_dir": str(tmp_path / "run"),
        "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1, "net_arch": [32, 32]},
        "rllib": {"num_env_runners": 1},
    }


def test_masked_module_gives_masked_actions_zero_probability():
    env = make_rllib_env({"env_id": "EurobotMissionFast-v0"})
    module = MaskedPPOTorchRLModule(observation_space=env.observation_space, action_space=env.action_space,
                                    model_config={"fcnet_hiddens": [16], "vf_share_layers": False})
    n = env.action_space.n
    obs = torch.zeros((3, env.observation_space["observations"].shape[0]))
    mask = torch.zeros((3, n))
    mask[0, 5] = mask[1, [0, n - 1]] = mask[2, :] = 1.0
    batch = {"obs": {"observations": obs, "action_mask": mask}}
    for out in (module.forward_exploration(batch), module.forward_inference(batch), module.forward_train(batch)):
        logits = out["action_dist_inputs"]
        p = torch.softmax(logits, dim=-1)
        assert torch.isfinite(logits).all()
        assert float(p[mask == 0].max().detach()) < 1e-12
        assert torch.allclose(p.sum(-1), torch.ones(3))
    values = module.compute_values(batch)
    assert values.shape == (3,)
    # the caller's batch is not altered (RLlib reuses it)
    assert set(batch["obs"]) == {"observations", "action_mask"}
    with pytest.raises(ValueError, match="action_mask"):
        MaskedPPOTorchRLModule(observation_space=env.observation_space["observations"], action_space=env.action_space)


def test_rllib_ppo_trains_checkpoints_resumes_and_its_policy_evaluates(tmp_path, local_ray):
    from evaluate.cli import main as evaluate_main
    from train.run import main as train_main

    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(rllib_config(tmp_path, 128)))
    assert train_main(["--config", str(cfg_path), "--no-progress"]) == 0
    run = tmp_path / "run"
    first = json.loads((run / "final_eval.json").read_text())
    assert first["backend"] == "rllib" and first["num_timesteps"] == 128 and first["final_eval"]["episodes"] == 1
    assert sorted(p.name for p in (run / "checkpoints").glob("rllib_*_steps")) == ["rllib_128_steps", "rllib_64_steps"]
    assert list((run / "tb").rglob("events.out.tfevents.*")), "no TensorBoard log"
    assert (run / "eval" / "evaluations.jsonl").read_text().strip()

    # a damaged newest checkpoint: --resume falls back to the one before
    for f in (run / "checkpoints" / "rllib_128_steps").rglob("module_state*"):
        f.write_bytes(b"truncated")
    assert train_main(["--config", str(cfg_path), "--no-progress", "--resume", "--total-timesteps", "192"]) == 0
    resumed = json.loads((run / "final_eval.json").read_text())
    assert resumed["num_timesteps"] == 192
    assert resumed["decisions_this_run"] == 128  # from the 64-step checkpoint, not from zero
    assert (run / "checkpoints" / "rllib_192_steps").is_dir()

    env = gym.make("EurobotMissionFast-v0")
    pol = policies.make(f"rllib:{run / 'model'}", env)
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        mask = env.unwrapped.action_masks()
        a, _ = pol.predict(obs, action_masks=mask)
        assert np.ndim(a) == 0 and mask[int(a)]
        obs, *_ = env.step(a)
    batch, _ = pol.predict(np.stack([obs, obs]), action_masks=np.stack([mask, mask]), deterministic=False)
    assert batch.shape == (2,) and mask[batch].all()

    out = tmp_path / "eval"
    assert evaluate_main(["--policies", "greedy", f"rllib:{run / 'model'}", "--env", "EurobotMissionFast-v0",
                          "--episodes", "1", "--seed", "3", "--out", str(out), "--workers", "1", "--no-progress",
                          "--bootstrap", "200"]) == 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert {r["policy"] for r in rows} == {"greedy", "rllib:run"}


def test_ray_evaluation_gives_the_local_results(tmp_path, local_ray):
    from evaluate.cli import main as evaluate_main

    common = ["--policies", "greedy", "--env", "EurobotMissionFast-v0", "--seed", "21", "--no-progress",
              "--bootstrap", "200"]
    # an interrupted sweep: 2 episodes, then resumed to 4; the first two are kept, not run again
    assert evaluate_main(common + ["--episodes", "2", "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    first = (tmp_path / "ray" / "episodes.csv").read_text().splitlines()
    assert evaluate_main(common + ["--episodes", "4", "--out", str(tmp_path / "ray"), "--backend", "ray",
                                   "--resume"]) == 0
    assert (tmp_path / "ray" / "episodes.csv").read_text().splitlines()[:3] == first
    assert evaluate_main(common + ["--episodes", "4", "--out", str(tmp_path / "local"), "--workers", "1"]) == 0

    def rows(name):
        with open(tmp_path / name / "episodes.csv") as fh:
            out = {(r["policy"], r["seed"]): r for r in csv.DictReader(fh)}
        for r in out.values():
            r.pop("wall_time_s")
        return out

    ray_rows, local_rows = rows("ray"), rows("local")
    assert len(ray_rows) == 4 and len((tmp_path / "ray" / "episodes.csv").read_text().splitlines()) == 5
    assert ray_rows == local_rows


def test_loading_a_non_checkpoint_is_a_clear_error(tmp_path):
    env = gym.make("EurobotMissionFast-v0")
    with pytest.raises(PolicyLoadError, match="does not exist"):
        policies.make(f"rllib:{tmp_path / 'nothing'}", env)
    (tmp_path / "file").write_text("x")
    with pytest.raises(PolicyLoadError, match="not a folder"):
        policies.make(f"rllib:{tmp_path / 'file'}", env)
    with pytest.raises(PolicyLoadError, match="no RLlib RL module"):
        policies.make(f"rllib:{tmp_path}", env)
    bad = tmp_path / "bad" / "learner_group" / "learner" / "rl_module" / "default_policy"
    bad.mkdir(parents=True)
    (bad / "class_and_ctor_args.pkl").write_bytes(b"not a pickle")
    (bad / "module_state.pkl").write_bytes(b"not a pickle")
    with pytest.raises(PolicyLoadError, match="could not be loaded"):
        policies.make(f"rllib:{tmp_path / 'bad'}", env)
