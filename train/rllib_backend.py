"""``python -m train --backend rllib``: Ray RLlib PPO with action masking over the same TrainConfig.

The PPO hyperparameters are the config's ``ppo`` section, mapped to RLlib's
names (``n_steps`` decisions per env per update, so ``train_batch_size =
n_steps x runners x envs per runner``; ``batch_size`` -> ``minibatch_size``,
``n_epochs`` -> ``num_epochs``, ``gae_lambda`` -> ``lambda_``, ``clip_range``
-> ``clip_param``, ``ent_coef`` -> ``entropy_coeff``, ``vf_coef`` ->
``vf_loss_coeff``, ``max_grad_norm`` -> ``grad_clip``, ``net_arch`` ->
separate tanh policy and value networks, as stable-baselines3's MlpPolicy;
no KL penalty and no value clipping, as there). ``rllib`` sets the env
runners. The env is :func:`eurobot_gym.rllib.make_rllib_env` (Dict
observations with the action mask) and the module
:class:`policies.rllib.MaskedPPOTorchRLModule`.

What a run writes under ``out_dir``:

* ``config.yaml``, ``versions.json`` as the sb3 backend;
* ``checkpoints/rllib_<steps>_steps/``: RLlib algorithm checkpoints (module,
  optimizer, connector and metrics state) every ``checkpoint_freq``
  decisions, each written to a temporary folder and renamed when complete,
  with ``rng_<steps>_steps.json`` (the driver's RNG states, :mod:`train.rng`);
* ``tb/rllib/``: TensorBoard scalars per training iteration;
  ``eval/evaluations.jsonl``: the periodic evaluations;
* ``model/``: the final checkpoint (``policies.make("rllib:<out_dir>/model")``)
  and ``final_eval.json``.

RLlib's checkpoints hold pickles (the module's class and constructor
arguments, connector and optimizer state): restoring one runs code from it,
so resume and load only checkpoints you wrote or trust.

``--resume`` restores the newest complete checkpoint (an unreadable one
falls back to the one before) with its step count; the envs restart on
seeds shifted by the steps done, so no opening episode repeats. The RNG
streams inside remote env runners are re-seeded, not restored.
"""

from __future__ import annotations

import json
import logging
import math
import random
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import TrainConfig

LOG = logging.getLogger("train.rllib")

__all__ = ["build_algorithm_config", "rllib_checkpoints", "train_rllib"]

_CKPT = re.compile(r"rllib_(\d+)_steps")


def make_training_env(env_config: Any):
    """The env runners' env: :func:`eurobot_gym.rllib.make_rllib_env`, with ``policies`` imported first so
    that a policy opponent (``opponent: heuristic``, ``ppo:PATH``, ...) can be built in the runner."""
    import policies  # noqa: F401  (registers the policy opponents)
    from eurobot_gym.rllib import make_rllib_env

    return make_rllib_env(env_config)


def build_algorithm_config(cfg: TrainConfig, seed: int):
    """The RLlib PPOConfig of a TrainConfig (see the module docstring for the mapping)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from eurobot_gym.rllib import register_rllib_env
    from policies.rllib import MaskedPPOTorchRLModule

    name = register_rllib_env(creator=make_training_env)
    p, r = cfg.ppo, cfg.rllib
    batch = p.n_steps * r.total_envs()
    return (
        PPOConfig()
        .environment(name, env_config={"env_id": cfg.env_id, "config": dict(cfg.env_config)})
        .env_runners(
            num_env_runners=r.num_env_runners,
            num_envs_per_env_runner=r.num_envs_per_env_runner,
            num_cpus_per_env_runner=r.num_cpus_per_env_runner,
            rollout_fragment_length="auto",
            sample_timeout_s=r.sample_timeout_s,
        )
        .learners(num_learners=0)  # the learner runs in the driver
        .training(
            lr=p.learning_rate,
            gamma=p.gamma,
            lambda_=p.gae_lambda,
            train_batch_size_per_learner=batch,
            minibatch_size=min(p.batch_size, batch),
            num_epochs=p.n_epochs,
            clip_param=p.clip_range,
            entropy_coeff=p.ent_coef,
            vf_loss_coeff=p.vf_coef,
            grad_clip=p.max_grad_norm,
            grad_clip_by="global_norm",
            use_kl_loss=False,
            vf_clip_param=math.inf,
        )
        .rl_module(rl_module_spec=RLModuleSpec(
            module_class=MaskedPPOTorchRLModule,
            model_config={"fcnet_hiddens": list(p.net_arch), "fcnet_activation": "tanh", "vf_share_layers": False},
        ))
        .debugging(seed=seed)
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


def rllib_checkpoints(ckpt_dir: Path) -> list[tuple[Path, int]]:
    """Every complete ``rllib_<steps>_steps`` checkpoint folder with its step count, newest first."""
    found = []
    for p in ckpt_dir.glob("rllib_*_steps"):
        m = _CKPT.fullmatch(p.name)
        if m and p.is_dir():
            found.append((p, int(m.group(1))))
    return sorted(found, key=lambda item: -item[1])


def _save(algo: Any, target: Path) -> None:
    """A checkpoint written next to ``target`` and renamed into place: never a half-written folder."""
    tmp = target.with_name(f".{target.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    algo.save_to_path(str(tmp.resolve()))
    if target.exists():
        shutil.rmtree(target)
    tmp.rename(target)


def _scalars(result: dict[str, Any], prefix: str = "") -> dict[str, float]:
    out = {}
    for k, v in result.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_scalars(v, key))
        elif isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v):
            out[key] = float(v)
    return out


def _steps(result: dict[str, Any]) -> int:
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    v = result.get(NUM_ENV_STEPS_SAMPLED_LIFETIME)
    if v is None:
        v = result.get(ENV_RUNNER_RESULTS, {}).get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0)
    return int(v)


def train_rllib(cfg: TrainConfig, resume: bool = False, progress: bool = True, address: str | None = None) -> int:
    import torch
    import yaml
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from nav_core.config import to_mapping
    from policies.rllib import RLlibPolicy

    from eurobot_gym.ray_cluster import connect
    from eurobot_gym.provenance import versions

    from .evaluation import evaluate_model
    from .rng import RNGFileError, read_rng_file, set_rng_state, write_rng_file

    out = Path(cfg.out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(to_mapping(cfg), sort_keys=False))
    (out / "versions.json").write_text(json.dumps({**versions(), "ray": _ray_version()}, indent=2))
    torch.set_num_threads(1)
    connect(address)

    start = None
    candidates = rllib_checkpoints(ckpt_dir) if resume else []
    if resume and not candidates:
        LOG.warning("no checkpoint in %s: starting from scratch", ckpt_dir)
    algo = None
    for path, steps in candidates:  # newest first; an unreadable one falls back to the one before
        try:
            algo = build_algorithm_config(cfg, seed=cfg.seed + steps).build_algo()
            algo.restore_from_path(str(path.resolve()))
            start = (path, steps)
            break
        except Exception as err:  # RLlib, pickle and pyarrow raise many kinds on damaged checkpoints
            LOG.warning("checkpoint %s is unreadable (%s: %s): trying the previous one", path, type(err).__name__, err)
            if algo is not None:
                algo.stop()
                algo = None
    if algo is None:
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        algo = build_algorithm_config(cfg, seed=cfg.seed).build_algo()
        steps = 0
    else:
        steps = start[1]
        try:
            set_rng_state(read_rng_file(ckpt_dir / f"rng_{steps}_steps.json"))
        except RNGFileError as err:  # the weights are whole: go on, with fresh global RNG streams
            LOG.warning("%s: resuming without the global RNG states of the checkpoint", err)
        LOG.info("resumed from %s at %d steps", start[0], steps)

    def checkpoint(at: int) -> None:
        _save(algo, ckpt_dir / f"rllib_{at}_steps")
        write_rng_file(ckpt_dir / f"rng_{at}_steps.json")

    writer = SummaryWriter(str(out / "tb" / "rllib"))
    eval_log = out / "eval" / "evaluations.jsonl"
    eval_log.parent.mkdir(parents=True, exist_ok=True)
    next_ckpt = (steps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq
    next_eval = (steps // cfg.eval_freq + 1) * cfg.eval_freq
    offset = steps - _steps_restored(algo, steps)  # the lifetime counter, made to continue from the checkpoint
    bar = tqdm(total=cfg.total_timesteps, initial=min(steps, cfg.total_timesteps), unit="decision",
               desc="training", disable=True if not progress else None)
    t0 = time.time()
    start_steps = steps
    iteration = 0
    try:
        while steps < cfg.total_timesteps:
            result = algo.train()
            iteration += 1
            new_steps = _steps(result) + offset
            bar.update(min(new_steps, cfg.total_timesteps) - min(steps, cfg.total_timesteps))
            steps = new_steps
            for key, value in _scalars({k: result.get(k, {}) for k in ("env_runners", "learners")}).items():
                writer.add_scalar(key, value, steps)
            writer.add_scalar("time/decisions_per_s", (steps - start_steps) / max(time.time() - t0, 1e-9), steps)
            if steps >= next_ckpt:
                checkpoint(steps)
                next_ckpt = (steps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq
            if cfg.eval_episodes > 0 and steps >= next_eval:
                ev = evaluate_model(RLlibPolicy(algo.get_module(), out), cfg.eval_env_id, cfg.env_config,
                                    cfg.eval_episodes, cfg.eval_seed)
                writer.add_scalar("eval/mean_score", ev["mean_score"], steps)
                with open(eval_log, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps({"steps": steps, **ev}) + "\n")
                next_eval = (steps // cfg.eval_freq + 1) * cfg.eval_freq
        wall = time.time() - t0
        checkpoint(steps)
        _save(algo, out / "model")
        report: dict[str, Any] = {"backend": "rllib", "train_wall_time_s": wall, "num_timesteps": steps,
                                  "decisions_this_run": steps - start_steps, "iterations_this_run": iteration,
                                  "decisions_per_s": (steps - start_steps) / max(wall, 1e-9), "seed": cfg.seed,
                                  "env_runners": cfg.rllib.num_env_runners,
                                  "envs_per_env_runner": cfg.rllib.num_envs_per_env_runner}
        if cfg.final_eval_episodes > 0:
            report["final_eval"] = evaluate_model(RLlibPolicy(algo.get_module(), out / "model"), cfg.final_eval_env_id,
                                                  cfg.env_config, cfg.final_eval_episodes, cfg.eval_seed + 10_000)
        (out / "final_eval.json").write_text(json.dumps(report, indent=2))
    finally:
        bar.close()
        writer.close()
        algo.stop()
    LOG.info("done: %d decisions in %.0f s; model %s", steps, wall, out / "model")
    return 0


def _steps_restored(algo: Any, expected: int) -> int:
    """The lifetime step counter the algorithm reports now (0 fresh; after a restore, its restored value)."""
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    try:
        v = algo.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0)
    except Exception:  # an older metrics API: trust the checkpoint's name
        return expected
    return int(v or 0)


def _ray_version() -> str:
    import ray

    return ray.__version__
