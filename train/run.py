"""Train a MaskablePPO agent on the mission env: one readable script over a TrainConfig.

``python -m train --config train/configs/<name>.yaml [--resume] [--total-timesteps N]
[--backend sb3|rllib] [--address auto|ray://HOST:10001]``

This page describes the default backend, stable-baselines3 (sb3); for
``--backend rllib`` (Ray RLlib, the ``scale`` extra) see
:mod:`train.rllib_backend`.

What a run writes under ``out_dir`` (every file safe to read: no pickle anywhere):

* ``config.yaml``: the resolved TrainConfig; ``versions.json``: package versions and the code fingerprint;
* ``checkpoints/model_<steps>_steps.safetensors`` (weights, optimizer state and
  metadata, :mod:`policies.model_format`) with ``rng_<steps>_steps.json``
  (numpy, torch and Python RNG states, :mod:`train.rng`), every ``checkpoint_freq`` decisions;
* ``opponents/snapshot_<steps>.safetensors``: with ``self_play``, the policy every
  ``self_play.snapshot_freq`` decisions, the newest of them opponents of the training envs;
* ``tb/``: TensorBoard logs; ``eval/``: the periodic evaluation's log and
  ``best_model.safetensors``;
* ``model.safetensors``: the final model (``policies.make("ppo:<out_dir>/model.safetensors")``), and
  ``final_eval.json``: its evaluation on ``final_eval_env_id`` over
  ``final_eval_episodes`` held-out seeds.

``--resume`` continues from the newest complete checkpoint (model and RNG
file both whole; an incomplete one is skipped with a warning) with its step
count, optimizer and RNG states; an interrupted run loses at most
``checkpoint_freq`` decisions, and a run killed after its last checkpoint or
during its final evaluation completes. A checkpoint made for other spaces
(a changed ``env_config``) is refused with a message.
"""

from __future__ import annotations

import argparse
import json
import logging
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
        import policies  # noqa: F401  (registers the policy opponents: opponent "heuristic", "ppo:PATH", ...)
        from stable_baselines3.common.monitor import Monitor

        env = gym.make(env_id, config=env_config or None)
        env = Monitor(env, info_keywords=("score", "opponent_score", "is_success"))
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return _make


def _numbered(folder: Path, prefix: str, suffix: str) -> list[tuple[Path, int]]:
    """Every ``<prefix><steps><suffix>`` file in ``folder`` with its step count, oldest first."""
    found = []
    for p in folder.glob(f"{prefix}*{suffix}"):
        m = re.fullmatch(re.escape(prefix) + r"(\d+)" + re.escape(suffix), p.name)
        if m:
            found.append((p, int(m.group(1))))
    return sorted(found, key=lambda item: item[1])


def checkpoints(ckpt_dir: Path) -> list[tuple[Path, int]]:
    """Every ``model_<steps>_steps.safetensors`` in ``ckpt_dir`` with its step count, newest first."""
    return _numbered(ckpt_dir, "model_", "_steps.safetensors")[::-1]


def latest_checkpoint(ckpt_dir: Path) -> tuple[Path, int] | None:
    """The newest ``model_<steps>_steps.safetensors`` in ``ckpt_dir`` and its step count (complete or not)."""
    found = checkpoints(ckpt_dir)
    return found[0] if found else None


def snapshots(snap_dir: Path) -> list[tuple[Path, int]]:
    """Every ``snapshot_<steps>.safetensors`` in ``snap_dir`` with its step count, oldest first."""
    return _numbered(snap_dir, "snapshot_", ".safetensors")


def opponent_pool(cfg: TrainConfig, snap_dir: Path, up_to: int) -> tuple[list[str], list[float]]:
    """The training envs' opponents with self-play: the run's own (``env_config.opponent_pool``, or
    ``opponent``) and the newest ``self_play.keep`` snapshots made at ``up_to`` decisions or
    before, the snapshots together with odds ``self_play.share`` (equal among them)."""
    base = cfg.env_config.get("opponent_pool") or {}
    specs = [str(x) for x in base.get("specs", ())] or [cfg.opponent]
    weights = [float(x) for x in base.get("weights", ())] or [1.0] * len(specs)
    sp = cfg.self_play
    snaps = [path for path, steps in snapshots(snap_dir) if steps <= up_to][-sp.keep:] if sp is not None else []
    if not snaps:
        return specs, weights
    total = sum(weights)
    weights = [(1.0 - sp.share) * w / total for w in weights] + [sp.share / len(snaps)] * len(snaps)
    return specs + [f"ppo:{path.resolve()}" for path in snaps], weights


def load_config(path: str | None, overrides: dict[str, Any]) -> TrainConfig:
    data = read_yaml_mapping(path) if path else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_mapping(TrainConfig, data)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train", description="Train a MaskablePPO agent on the mission env.",
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--config", help="YAML file of a TrainConfig (see train/configs/)")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in out_dir")
    parser.add_argument("--total-timesteps", type=int, default=None, help="override total_timesteps (default: the config's)")
    parser.add_argument("--out-dir", default=None, help="override out_dir (default: the config's)")
    parser.add_argument("--seed", type=int, default=None, help="override seed (default: the config's)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (nor, when stderr is not a terminal, progress lines)")
    parser.add_argument("--backend", choices=["sb3", "rllib"], default=None,
                        help="sb3: stable-baselines3 MaskablePPO; rllib: Ray RLlib PPO (pip install -e '.[scale]') (default: the config's, sb3)")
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
    except (ConfigError, ValueError) as err:  # ValueError: what the env's own checks raise beyond ConfigError
        print(f"error: {err}", file=sys.stderr)
        return 2
    if cfg.backend == "rllib":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            print("error: --backend rllib needs Ray RLlib, which is not installed: pip install -e '.[scale]'",
                  file=sys.stderr)
            return 2
        from .rllib_backend import train_rllib

        from eurobot_gym.ray_cluster import ClusterAuthError

        try:
            return train_rllib(cfg, resume=args.resume, progress=not args.no_progress, address=args.address)
        except ClusterAuthError as err:  # one line that says what to set (never the token)
            print(f"error: {err}", file=sys.stderr)
            return 2
    if args.address:
        print("error: --address is for --backend rllib (the sb3 backend runs on this machine)", file=sys.stderr)
        return 2
    return train(cfg, resume=args.resume, progress=not args.no_progress)


class TrainError(RuntimeError):
    """A run cannot start or resume as asked; the message says why and what to do."""


def _legacy_files(ckpt_dir: Path) -> list[Path]:
    """Checkpoint files of an older version (pickles): never loaded."""
    return sorted(list(ckpt_dir.glob("model_*_steps.zip")) + list(ckpt_dir.glob("rng_*_steps.pkl")))


# what a resumed run may change: how long it goes on (the rest would mix two experiments in one model)
RESUMABLE_CHANGES = ("total_timesteps",)


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out or {prefix.rstrip("."): {}}
    return {prefix.rstrip("."): data}


def check_same_run(config_file: Path, new: dict[str, Any]) -> None:
    """Raise TrainError naming the first field where ``new`` differs from the run's ``config.yaml``.

    Only :data:`RESUMABLE_CHANGES` may differ; a run without a config file
    (nothing written yet) accepts any config.
    """
    if not config_file.is_file():
        return
    try:
        old = read_yaml_mapping(config_file)
    except ConfigError as err:
        raise TrainError(f"--resume: the run's {str(config_file)!r} is unreadable ({err}); use another out_dir") from None
    a, b = _flatten(old), _flatten(json.loads(json.dumps(new)))
    for key in sorted(set(a) | set(b)):
        if key.split(".")[0] in RESUMABLE_CHANGES:
            continue
        if a.get(key, "<unset>") != b.get(key, "<unset>"):
            raise TrainError(
                f"--resume: {config_file.parent} was trained with {key} = {a.get(key, '<unset>')!r}, this config "
                f"asks for {b.get(key, '<unset>')!r}; resume with the run's own config ({str(config_file)!r}, "
                f"only {', '.join(RESUMABLE_CHANGES)} may change) or use another out_dir"
            )


def find_resume_point(ckpt_dir: Path, observation_space: Any, action_space: Any) -> tuple[Any, dict[str, Any], int] | None:
    """The newest complete checkpoint: (model file content, RNG state, steps), or None.

    A checkpoint is complete when its model file and its RNG file both read
    back whole and agree on the step count; an incomplete one (a kill while
    writing, a lost or truncated file) is skipped with a warning, and the one
    before it is tried. A readable checkpoint made for other spaces stops the
    run with a TrainError: the config changed under the run.
    """
    from policies.model_format import PolicyLoadError, read_model_file, space_from_json

    from .rng import RNGFileError, read_rng_file

    for legacy in _legacy_files(ckpt_dir):
        LOG.warning("%s was written by an older version (a pickle) and is never loaded; "
                    "delete it or start a new out_dir", legacy)
    for path, steps in checkpoints(ckpt_dir):
        try:
            content = read_model_file(path)
            if content.metadata.get("num_timesteps") != steps or "optimizer" not in content.metadata:
                raise PolicyLoadError(f"model file {str(path)!r} is not the training checkpoint of step {steps}")
            rng = read_rng_file(ckpt_dir / f"rng_{steps}_steps.json")
        except (PolicyLoadError, RNGFileError) as err:
            LOG.warning("checkpoint at %d steps is incomplete (%s): trying the one before", steps, err)
            continue
        meta = content.metadata
        try:
            obs = space_from_json(meta.get("observation_space"), "observation_space")
            act = space_from_json(meta.get("action_space"), "action_space")
        except ValueError as err:
            raise TrainError(f"checkpoint {str(path)!r}: {err}") from None
        if obs.shape != observation_space.shape or getattr(act, "n", None) != getattr(action_space, "n", None):
            raise TrainError(
                f"checkpoint {str(path)!r} was trained for observations {list(obs.shape)} and "
                f"{getattr(act, 'n', '?')} actions; this config's env has {list(observation_space.shape)} and "
                f"{getattr(action_space, 'n', '?')} (env_config changed?): resume with the run's own config "
                f"({str(ckpt_dir.parent / 'config.yaml')!r}) or use another out_dir"
            )
        return content, rng, steps
    return None


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> int:
    """Train (or resume) the run ``cfg`` describes; returns the exit code (2 with a message when it cannot)."""
    try:
        return _train(cfg, resume, progress)
    except TrainError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


def _train(cfg: TrainConfig, resume: bool, progress: bool) -> int:
    import torch
    import yaml
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from eurobot_gym.provenance import code_fingerprint, versions
    from policies.model_format import optimizer_state, save_maskable_ppo

    from .evaluation import evaluate_model
    from .rng import set_rng_state, write_rng_file

    out = Path(cfg.out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    if resume:
        check_same_run(out / "config.yaml", to_mapping(cfg))
    probe = make_env_fn(cfg.env_id, cfg.env_config, cfg.seed)()
    start = find_resume_point(ckpt_dir, probe.observation_space, probe.action_space) if resume else None
    probe.close()
    # written once the run is known to go ahead: a refused resume leaves the run's own config in place
    config_map = to_mapping(cfg)
    (out / "config.yaml").write_text(yaml.safe_dump(config_map, sort_keys=False))
    run_versions = {**versions(), "code": code_fingerprint()}
    (out / "versions.json").write_text(json.dumps(run_versions, indent=2))
    if resume and start is None:
        LOG.warning("no complete checkpoint in %s: starting from scratch", ckpt_dir)
    done_steps = start[2] if start else 0
    wall_before = float(start[0].metadata.get("train_wall_time_s", 0.0)) if start else 0.0
    # the envs of a resumed run start from seeds shifted by the steps done, so no episode repeats
    base_seed = cfg.seed + done_steps
    fns = [make_env_fn(cfg.env_id, cfg.env_config, base_seed + i) for i in range(cfg.n_envs)]
    vec = SubprocVecEnv(fns, start_method="fork") if cfg.n_envs > 1 else DummyVecEnv(fns)
    eval_env = DummyVecEnv([make_env_fn(cfg.eval_env_id, cfg.env_config, cfg.eval_seed)])

    p = cfg.ppo
    if start is None:
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
    if p.policy == "slot":
        from policies.slot_policy import SlotPolicy

        policy_class, policy_kwargs = SlotPolicy, {"hidden": p.hidden}
    else:
        policy_class, policy_kwargs = "MlpPolicy", {"net_arch": list(p.net_arch)}
    model = MaskablePPO(
        policy_class,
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
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(out / "tb"),
        seed=cfg.seed,
        device=cfg.device,
        verbose=0,
    )
    if start is not None:
        content, rng, steps = start
        try:
            model.policy.load_state_dict(content.policy_state(), strict=True)
            model.policy.optimizer.load_state_dict(optimizer_state(content.tensors, content.metadata["optimizer"]))
        except (RuntimeError, ValueError, KeyError) as err:
            raise TrainError(f"checkpoint {str(content.path)!r} does not fit this config's network "
                             f"(ppo.net_arch changed?): {str(err).splitlines()[0]}") from None
        model.num_timesteps = steps
        model._n_updates = int(content.metadata.get("n_updates", 0))
        set_rng_state(rng)
        LOG.info("resumed from %s at %d steps", content.path, steps)

    t0 = time.time()
    record: dict[str, Any] = {"seed": cfg.seed, "config": config_map, "versions": run_versions}
    if cfg.imitation is not None and start is None:  # a PPO checkpoint already holds the warm start
        from .imitation import run_imitation

        def on_round(k: int, decisions: int) -> None:  # the curve's points: each round's student
            if cfg.eval_episodes > 0:
                student = evaluate_model(model, cfg.eval_env_id, cfg.env_config, cfg.eval_episodes, cfg.eval_seed)
                append_curve(out / "eval" / "curve.csv", decisions, time.time() - t0, student["mean_score"],
                             f"imitation round {k}")

        record["imitation"] = run_imitation(
            cfg.imitation, model, cfg.env_id, cfg.env_config, out, p.gamma, cfg.seed,
            save=lambda path: save_maskable_ppo(path, model, training=record), resume=resume, on_round=on_round)
    # SB3 seeds the vec env with cfg.seed + i when it sets up a model; put our seeds back,
    # shifted by the steps done, so a resumed run does not replay the opening episodes
    vec.seed(base_seed)

    def save_checkpoint() -> None:
        steps = int(model.num_timesteps)
        save_maskable_ppo(ckpt_dir / f"model_{steps}_steps.safetensors", model, include_optimizer=True,
                          train_wall_time_s=wall_before + time.time() - t0, training=record)
        write_rng_file(ckpt_dir / f"rng_{steps}_steps.json")

    class Checkpoint(BaseCallback):
        """Model, optimizer and RNG states every checkpoint_freq decisions, each file written atomically."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = (model.num_timesteps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                save_checkpoint()
                self.next_at += cfg.checkpoint_freq
            return True

    class SaveBest(BaseCallback):
        """The periodic evaluation's best model, as a safe model file (eval/best_model.safetensors)."""

        def _on_step(self) -> bool:
            save_maskable_ppo(out / "eval" / "best_model.safetensors", model, training=record,
                              best_mean_score=float(self.parent.best_mean_reward))
            return True

    from .imitation import imitation_decisions

    offset = imitation_decisions(out) if cfg.imitation is not None else 0  # the curve counts every decision played

    class CurveLog(BaseCallback):
        """One row of eval/curve.csv per periodic evaluation: decisions, wall time [s], mean score."""

        def _on_step(self) -> bool:
            append_curve(out / "eval" / "curve.csv", offset + int(model.num_timesteps), wall_before + time.time() - t0,
                         float(self.parent.last_mean_reward), "ppo")
            return True

    callbacks: list[Any] = [Checkpoint()]
    if cfg.self_play is not None:
        snap_dir = out / "opponents"
        snap_dir.mkdir(parents=True, exist_ok=True)

        def use_pool(steps: int) -> None:
            specs, weights = opponent_pool(cfg, snap_dir, steps)
            vec.env_method("set_opponent_pool", specs, weights)
            LOG.info("self-play: %d opponents in the pool (%d snapshots)", len(specs),
                     sum(spec.startswith("ppo:") and "snapshot_" in spec for spec in specs))

        class SelfPlay(BaseCallback):
            """A snapshot of the policy every snapshot_freq decisions, then the envs' pool with it."""

            def __init__(self) -> None:
                super().__init__()
                freq = cfg.self_play.snapshot_freq
                self.next_at = (model.num_timesteps // freq + 1) * freq

            def _on_training_start(self) -> None:
                if snapshots(snap_dir):  # a resumed run: the pool it had
                    use_pool(int(model.num_timesteps))

            def _on_step(self) -> bool:
                if self.num_timesteps >= self.next_at:
                    steps = int(self.num_timesteps)
                    save_maskable_ppo(snap_dir / f"snapshot_{steps}.safetensors", model, training=record)
                    use_pool(steps)
                    self.next_at += cfg.self_play.snapshot_freq
                return True

        callbacks.append(SelfPlay())
    if cfg.eval_episodes > 0:
        callbacks.append(MaskableEvalCallback(
            eval_env,
            n_eval_episodes=cfg.eval_episodes,
            eval_freq=max(1, cfg.eval_freq // cfg.n_envs),
            log_path=str(out / "eval"),
            best_model_save_path=None,
            callback_on_new_best=SaveBest(),
            callback_after_eval=CurveLog(),
            deterministic=True,
            verbose=0,
        ))
    if progress and not sys.stderr.isatty():
        callbacks.append(progress_log(cfg.total_timesteps))
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=CallbackList(callbacks), progress_bar=progress and sys.stderr.isatty(),
                    reset_num_timesteps=start is None, tb_log_name="ppo")
    else:
        LOG.info("the run had already reached %d of %d decisions: writing its model and evaluation",
                 model.num_timesteps, cfg.total_timesteps)
    wall = wall_before + time.time() - t0
    if not (ckpt_dir / f"model_{model.num_timesteps}_steps.safetensors").exists():
        save_checkpoint()
    vec.close()
    eval_env.close()
    report: dict[str, Any] = {"train_wall_time_s": wall, "num_timesteps": int(model.num_timesteps), "seed": cfg.seed}
    if cfg.final_eval_episodes > 0:
        report["final_eval"] = evaluate_model(model, cfg.final_eval_env_id, cfg.env_config, cfg.final_eval_episodes,
                                              cfg.eval_seed + 10_000)
    save_maskable_ppo(out / "model.safetensors", model, train_wall_time_s=wall, training=record,
                      final_eval=report.get("final_eval"))
    (out / "final_eval.json").write_text(json.dumps(report, indent=2))
    if (out / "eval" / "curve.csv").is_file():
        from .curves import plot_curves

        plot_curves([out], out / "learning_curve.png")
    LOG.info("done: %d decisions in %.0f s; model %s", model.num_timesteps, wall, out / "model.safetensors")
    return 0


def append_curve(path: Path, decisions: int, wall_s: float, mean_score: float, stage: str) -> None:
    """Add one evaluation to a run's learning curve (``decisions,wall_s,mean_score,stage``; header on creation)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.is_file()
    with open(path, "a") as f:
        if new:
            f.write("decisions,wall_s,mean_score,stage\n")
        f.write(f"{decisions},{wall_s:.1f},{mean_score:.3f},{stage}\n")


def progress_log(total: int, every_s: float = 30.0) -> Any:
    """A callback that logs a line every 5 % of the run or every ``every_s`` seconds (for a stderr that is
    not a terminal: CI, nohup), where a progress bar would stay silent."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressLog(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = self.last_t = time.time()
            self.start_steps = self.last_steps = self.num_timesteps
            self.step = max(1, total // 20)

        def _on_step(self) -> bool:
            now = time.time()
            if self.num_timesteps - self.last_steps >= self.step or now - self.last_t >= every_s:
                rate = (self.num_timesteps - self.start_steps) / max(now - self.t0, 1e-9)
                left = (total - self.num_timesteps) / rate if rate > 0 else float("nan")
                LOG.info("train: %d/%d decisions, %.0f s, %.1f decisions/s, about %.0f s left", self.num_timesteps,
                         total, now - self.t0, rate, left)
                self.last_t, self.last_steps = now, self.num_timesteps
            return True

    return ProgressLog()


if __name__ == "__main__":
    sys.exit(main())
