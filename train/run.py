"""Train a MaskablePPO agent on the mission env: one readable script over a TrainConfig.

``python -m train --config train/configs/<name>.yaml [--resume] [--total-timesteps N]
[--backend sb3|rllib] [--address auto|ray://HOST:10001]``

This page describes the default backend, stable-baselines3 (sb3); for
``--backend rllib`` (Ray RLlib, the ``scale`` extra) see
:mod:`train.rllib_backend`.

What a run writes under ``out_dir``:

* ``config.yaml``: the resolved TrainConfig; ``versions.json``: package versions;
* ``checkpoints/model_<steps>_steps.zip`` with ``rng_<steps>_steps.pkl``
  (numpy, torch and Python RNG states), every ``checkpoint_freq`` decisions;
* ``tb/``: TensorBoard logs; ``eval/``: the periodic evaluation's log and best model;
* ``model.zip``: the final model, and ``final_eval.json``: its evaluation on
  ``final_eval_env_id`` over ``final_eval_episodes`` held-out seeds.

``--resume`` continues from the newest checkpoint with its step count and
RNG states; an interrupted run loses at most ``checkpoint_freq`` decisions.
"""

from __future__ import annotations

import argparse
import json
import logging
import pickle
import platform
import random
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from nav_core.config import ConfigError, from_mapping, read_yaml_mapping, to_mapping

from .config import TrainConfig

LOG = logging.getLogger("train")


def make_env_fn(env_id: str, env_config: dict[str, Any], seed: int):
    """A picklable factory for SubprocVecEnv; each env is seeded once, then runs on its own stream."""

    def _make():
        import gymnasium as gym

        import eurobot_gym  # noqa: F401  (registers the ids in the worker)
        from stable_baselines3.common.monitor import Monitor

        env = gym.make(env_id, config=env_config or None)
        env = Monitor(env, info_keywords=("score", "opponent_score", "is_success"))
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return _make


def versions() -> dict[str, str]:
    """Versions of the packages a run depends on (from the installed metadata, nothing imported)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "machine": f"{platform.machine()} {platform.system()}"}
    for name in ("eurobot-gym", "numpy", "scipy", "numba", "torch", "gymnasium", "stable-baselines3",
                 "sb3-contrib", "pymunk"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def checkpoints(ckpt_dir: Path) -> list[tuple[Path, int]]:
    """Every ``model_<steps>_steps.zip`` in ``ckpt_dir`` with its step count, newest first."""
    found = []
    for p in ckpt_dir.glob("model_*_steps.zip"):
        m = re.fullmatch(r"model_(\d+)_steps\.zip", p.name)
        if m:
            found.append((p, int(m.group(1))))
    return sorted(found, key=lambda item: -item[1])


def latest_checkpoint(ckpt_dir: Path) -> tuple[Path, int] | None:
    """The newest ``model_<steps>_steps.zip`` in ``ckpt_dir`` and its step count."""
    found = checkpoints(ckpt_dir)
    return found[0] if found else None


def rng_state() -> dict[str, Any]:
    import torch

    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def evaluate_model(model: Any, env_id: str, env_config: dict[str, Any], episodes: int, seed: int) -> dict[str, Any]:
    """Deterministic, masked evaluation on seeds seed..seed+episodes-1; scores and win rate."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401

    env = gym.make(env_id, config=env_config or None)
    scores, opp, wins = [], [], 0
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True, action_masks=env.unwrapped.action_masks())
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        scores.append(info["score"])
        opp.append(info["opponent_score"])
        wins += int(info["is_success"])
    env.close()
    return {
        "env_id": env_id,
        "episodes": episodes,
        "seeds": [seed, seed + episodes - 1],
        "mean_score": float(np.mean(scores)) if scores else float("nan"),
        "std_score": float(np.std(scores)) if scores else float("nan"),
        "mean_opponent_score": float(np.mean(opp)) if opp else float("nan"),
        "win_rate": wins / episodes if episodes else float("nan"),
        "scores": [int(s) for s in scores],
    }


def load_config(path: str | None, overrides: dict[str, Any]) -> TrainConfig:
    data = read_yaml_mapping(path) if path else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_mapping(TrainConfig, data)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train", description="Train a MaskablePPO agent on the mission env.")
    parser.add_argument("--config", help="YAML file of a TrainConfig (see train/configs/)")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in out_dir")
    parser.add_argument("--total-timesteps", type=int, default=None, help="override total_timesteps")
    parser.add_argument("--out-dir", default=None, help="override out_dir")
    parser.add_argument("--seed", type=int, default=None, help="override seed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--backend", choices=["sb3", "rllib"], default=None,
                        help="sb3: stable-baselines3 MaskablePPO (default); rllib: Ray RLlib PPO (pip install -e '.[scale]')")
    parser.add_argument("--address", default=None,
                        help="rllib backend: the Ray cluster (auto, or ray://HOST:10001); default: a local Ray instance")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        cfg = load_config(args.config, {"total_timesteps": args.total_timesteps, "out_dir": args.out_dir, "seed": args.seed,
                                        "backend": args.backend})
        import eurobot_gym  # noqa: F401
        from eurobot_gym.config import make_config

        make_config(cfg.env_config)  # a bad env override fails here, naming the key
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if cfg.backend == "rllib":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            print("error: --backend rllib needs Ray RLlib, which is not installed: pip install -e '.[scale]'",
                  file=sys.stderr)
            return 2
        from .rllib_backend import train_rllib

        return train_rllib(cfg, resume=args.resume, progress=not args.no_progress, address=args.address)
    if args.address:
        print("error: --address is for --backend rllib (the sb3 backend runs on this machine)", file=sys.stderr)
        return 2
    return train(cfg, resume=args.resume, progress=not args.no_progress)


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> int:
    import torch
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import yaml

    out = Path(cfg.out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(to_mapping(cfg), sort_keys=False))
    (out / "versions.json").write_text(json.dumps(versions(), indent=2))
    torch.set_num_threads(1)

    start = None
    if resume:
        import zipfile

        for path, steps in checkpoints(ckpt_dir):  # newest first; a corrupt one falls back to the one before
            try:
                MaskablePPO.load(path, device=cfg.device)  # a probe: is it readable?
                start = (path, steps)
                break
            except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError, RuntimeError) as err:
                LOG.warning("checkpoint %s is unreadable (%s): trying the previous one", path, err)
        if start is None:
            LOG.warning("no readable checkpoint in %s: starting from scratch", ckpt_dir)
    done_steps = start[1] if start else 0
    # the envs of a resumed run start from seeds shifted by the steps done, so no episode repeats
    base_seed = cfg.seed + done_steps
    fns = [make_env_fn(cfg.env_id, cfg.env_config, base_seed + i) for i in range(cfg.n_envs)]
    vec = SubprocVecEnv(fns, start_method="fork") if cfg.n_envs > 1 else DummyVecEnv(fns)
    eval_env = DummyVecEnv([make_env_fn(cfg.eval_env_id, cfg.env_config, cfg.eval_seed)])

    p = cfg.ppo
    if start is not None:
        model = MaskablePPO.load(start[0], env=vec, device=cfg.device)  # readable: probed above
        rng_file = ckpt_dir / f"rng_{start[1]}_steps.pkl"
        if rng_file.exists():
            set_rng_state(pickle.loads(rng_file.read_bytes()))
        LOG.info("resumed from %s at %d steps", start[0], model.num_timesteps)
    else:
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        model = MaskablePPO(
            "MlpPolicy",
            vec,
            learning_rate=p.learning_rate,
            n_steps=p.n_steps,
            batch_size=p.batch_size,
            n_epochs=p.n_epochs,
            gamma=p.gamma,
            gae_lambda=p.gae_lambda,
            clip_range=p.clip_range,
            ent_coef=p.ent_coef,
            vf_coef=p.vf_coef,
            max_grad_norm=p.max_grad_norm,
            policy_kwargs={"net_arch": list(p.net_arch)},
            tensorboard_log=str(out / "tb"),
            seed=cfg.seed,
            device=cfg.device,
            verbose=0,
        )

    # SB3 seeds the vec env with cfg.seed + i when it sets up or loads a model; put our seeds back,
    # shifted by the steps done, so a resumed run does not replay the opening episodes
    vec.seed(base_seed)

    class Checkpoint(BaseCallback):
        """Model plus RNG states every checkpoint_freq decisions, written atomically."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = (model.num_timesteps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.save()
                self.next_at += cfg.checkpoint_freq
            return True

        def save(self) -> None:
            steps = self.num_timesteps
            tmp = ckpt_dir / f".model_{steps}_steps.tmp.zip"
            self.model.save(tmp)
            tmp.replace(ckpt_dir / f"model_{steps}_steps.zip")
            rng_tmp = ckpt_dir / f".rng_{steps}.tmp"
            rng_tmp.write_bytes(pickle.dumps(rng_state()))
            rng_tmp.replace(ckpt_dir / f"rng_{steps}_steps.pkl")

    checkpoint = Checkpoint()
    evaluation = MaskableEvalCallback(
        eval_env,
        n_eval_episodes=cfg.eval_episodes,
        eval_freq=max(1, cfg.eval_freq // cfg.n_envs),
        log_path=str(out / "eval"),
        best_model_save_path=str(out / "eval"),
        deterministic=True,
        verbose=0,
    )
    callbacks = CallbackList([checkpoint] + ([evaluation] if cfg.eval_episodes > 0 else []))
    remaining = cfg.total_timesteps - model.num_timesteps
    t0 = time.time()
    if remaining > 0:
        model.learn(remaining, callback=callbacks, progress_bar=progress, reset_num_timesteps=start is None,
                    tb_log_name="ppo")
    wall = time.time() - t0
    checkpoint.save()
    tmp = out / ".model.tmp.zip"
    model.save(tmp)
    tmp.replace(out / "model.zip")
    vec.close()
    eval_env.close()
    report: dict[str, Any] = {"train_wall_time_s": wall, "num_timesteps": int(model.num_timesteps), "seed": cfg.seed}
    if cfg.final_eval_episodes > 0:
        report["final_eval"] = evaluate_model(model, cfg.final_eval_env_id, cfg.env_config, cfg.final_eval_episodes,
                                              cfg.eval_seed + 10_000)
    (out / "final_eval.json").write_text(json.dumps(report, indent=2))
    LOG.info("done: %d decisions in %.0f s; model %s", model.num_timesteps, wall, out / "model.zip")
    return 0


if __name__ == "__main__":
    sys.exit(main())
