"""Imitation warm start: a teacher policy's decisions, collected in DAgger rounds, cloned into the PPO network.

The recipe's first stage (``imitation:`` in a TrainConfig; :class:`train.config.ImitationConfig`):

1. Round 0: the teacher (a scripted policy such as the planner) plays
   ``matches`` matches of the training env; every decision is stored with
   its observation, action mask, reward and episode end.
2. Behaviour cloning: the MaskablePPO policy's actor is trained by
   cross-entropy on the teacher's actions (invalid actions masked out of the
   softmax, as the policy masks them when it plays), and its critic by
   least squares on the discounted return of each decision (in units of
   the largest return, so both losses weigh alike), so that PPO
   fine-tuning starts from a value function that fits the cloned policy.
3. Rounds 1..: DAgger. The student of the round before plays, with the
   teacher taking over each decision with probability ``beta``; the teacher
   labels every decision; the student is cloned again on all rounds' data.

Each round's data is written to ``<out_dir>/imitation/round_<k>.npz`` and the
student after it to ``student_round_<k>.safetensors`` (each file atomically);
a resumed run skips the rounds whose two files are complete. Collection runs
in ``workers`` processes, each on its own seeds (seed
``data_seed + 100000 * train_seed + round * matches + i`` for match i), so
the data does not depend on the number of workers.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import ImitationConfig

LOG = logging.getLogger("train.imitation")

__all__ = ["make_teacher", "collect_round", "clone", "run_imitation", "discounted_returns", "imitation_decisions"]

_FIELDS = ("obs", "mask", "action", "reward", "done", "seed")


def make_teacher(spec: str, settings: dict[str, Any], env: Any, seed: int) -> Any:
    """The teacher policy: ``policies.make(spec)``, or the planner with ``settings`` (PlannerConfig keys)."""
    import policies

    if not settings:
        return policies.make(spec, env, seed=seed)
    from policies.planner import PlannerConfig, PlannerPolicy

    return PlannerPolicy(env, config=PlannerConfig.from_mapping(settings))


def _play(args: tuple[str, dict[str, Any], str, dict[str, Any], str | None, float, list[int], int]
          ) -> dict[str, np.ndarray]:
    """One worker's matches: (env id, env config, teacher spec, teacher settings, student model path or None,
    beta, seeds, rng seed)."""
    env_id, env_config, teacher_spec, teacher_settings, student_path, beta, seeds, rng_seed = args
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    import eurobot_gym  # noqa: F401
    import policies

    env = gym.make(env_id, config=env_config or None)
    student = policies.make(f"ppo:{student_path}", env) if student_path else None
    rng = np.random.default_rng(rng_seed)
    rows: dict[str, list[Any]] = {k: [] for k in _FIELDS}
    for seed in seeds:
        teacher = make_teacher(teacher_spec, teacher_settings, env, seed)  # fresh: a scripted policy's memory is per match
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            mask = env.unwrapped.action_masks()
            label = int(teacher.predict(obs, action_masks=mask, deterministic=True)[0])
            action = label
            if student is not None and rng.random() >= beta:
                action = int(student.predict(obs, action_masks=mask, deterministic=True)[0])
            next_obs, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            for key, value in zip(_FIELDS, (obs, mask, label, reward, done, seed)):
                rows[key].append(value)
            obs = next_obs
    env.close()
    return {
        "obs": np.asarray(rows["obs"], dtype=np.float32),
        "mask": np.asarray(rows["mask"], dtype=bool),
        "action": np.asarray(rows["action"], dtype=np.int64),
        "reward": np.asarray(rows["reward"], dtype=np.float32),
        "done": np.asarray(rows["done"], dtype=bool),
        "seed": np.asarray(rows["seed"], dtype=np.int64),
    }


def collect_round(cfg: ImitationConfig, env_id: str, env_config: dict[str, Any], round_index: int,
                  student_path: Path | None, path: Path, train_seed: int = 0) -> dict[str, np.ndarray]:
    """Play round ``round_index``'s matches (the student acting unless the teacher takes over) and write them."""
    first = cfg.data_seed + 100_000 * train_seed + round_index * cfg.matches
    seeds = list(range(first, first + cfg.matches))
    workers = max(1, min(cfg.workers, len(seeds)))
    chunks = [seeds[k::workers] for k in range(workers)]
    beta = 1.0 if student_path is None else cfg.beta
    jobs = [(env_id, env_config, cfg.teacher, dict(cfg.teacher_config), str(student_path) if student_path else None,
             beta, chunk, first * 7919 + k) for k, chunk in enumerate(chunks)]
    t0 = time.time()
    if workers == 1:
        parts = [_play(jobs[0])]
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            parts = pool.map(_play, jobs)
    # matches in seed order, whatever the split among workers
    per_seed: dict[int, dict[str, np.ndarray]] = {}
    for part in parts:
        for seed in np.unique(part["seed"]):
            sel = part["seed"] == seed
            per_seed[int(seed)] = {k: part[k][sel] for k in _FIELDS}
    data = {k: np.concatenate([per_seed[s][k] for s in seeds]) for k in _FIELDS}
    _write_npz(path, data)
    ends = data["done"]
    scores = np.add.reduceat(data["reward"], np.r_[0, np.flatnonzero(ends)[:-1] + 1])
    LOG.info("imitation round %d: %d decisions from %d matches in %.0f s (%s acting; the run's returns: mean %.1f, "
             "worst %.0f)", round_index, len(data["action"]), len(seeds), time.time() - t0,
             "teacher" if student_path is None else f"student, teacher with p={beta}", scores.mean(), scores.min())
    return data


def _write_npz(path: Path, data: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **data)
    os.replace(tmp, path)


def read_round(path: Path) -> dict[str, np.ndarray] | None:
    """A round's data, or None when the file is missing or incomplete."""
    try:
        with np.load(path) as f:
            data = {k: f[k] for k in _FIELDS}
    except (OSError, KeyError, ValueError, EOFError):
        return None
    n = len(data["action"])
    if n == 0 or any(len(v) != n for v in data.values()):
        return None
    return data


def imitation_decisions(out: Path) -> int:
    """Decisions in a run's complete imitation rounds (0 without any)."""
    total = 0
    for path in sorted((Path(out) / "imitation").glob("round_*.npz")):
        data = read_round(path)
        total += len(data["action"]) if data is not None else 0
    return total


def discounted_returns(reward: np.ndarray, done: np.ndarray, gamma: float) -> np.ndarray:
    """The return from each decision to its episode's end, discounted by ``gamma`` per decision."""
    out = np.zeros(len(reward), dtype=np.float64)
    acc = 0.0
    for i in range(len(reward) - 1, -1, -1):
        if done[i]:
            acc = 0.0
        acc = float(reward[i]) + gamma * acc
        out[i] = acc
    return out


def clone(policy: Any, datasets: list[dict[str, np.ndarray]], cfg: ImitationConfig, gamma: float,
          seed: int) -> dict[str, float]:
    """Fit ``policy`` (an SB3 MaskableActorCriticPolicy) to the teacher's labels and the returns; its metrics.

    A tenth of the matches (whole matches) is held out to report accuracy on
    decisions the network did not train on.
    """
    import torch

    obs = np.concatenate([d["obs"] for d in datasets])
    mask = np.concatenate([d["mask"] for d in datasets])
    action = np.concatenate([d["action"] for d in datasets])
    returns = np.concatenate([discounted_returns(d["reward"], d["done"], gamma) for d in datasets])
    match = np.concatenate([d["seed"] + 10**9 * k for k, d in enumerate(datasets)])
    rng = np.random.default_rng(seed)
    matches = np.unique(match)
    held = set(rng.choice(matches, size=max(1, len(matches) // 10), replace=False).tolist()) if len(matches) > 1 else set()
    is_val = np.array([m in held for m in match])
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    o, m, a = torch.as_tensor(obs), torch.as_tensor(mask), torch.as_tensor(action)
    # the critic's targets in units of the largest return, so its loss weighs like the actor's whatever the scores
    scale = float(max(np.abs(returns).max(), 1.0))
    ret = torch.as_tensor(returns / scale, dtype=torch.float32)
    torch.manual_seed(seed)
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    very_negative = torch.tensor(-1e8)

    def forward(idx: np.ndarray) -> tuple[Any, Any]:
        features = policy.extract_features(o[idx])
        latent_pi, latent_vf = policy.mlp_extractor(features)
        logits = torch.where(m[idx], policy.action_net(latent_pi), very_negative)
        return logits, policy.value_net(latent_vf).squeeze(-1)

    def accuracy(idx: np.ndarray) -> float:
        if len(idx) == 0:
            return math.nan
        with torch.no_grad():
            logits, _ = forward(idx)
        return float((logits.argmax(1) == a[idx]).float().mean())

    policy.train()
    t0 = time.time()
    for epoch in range(cfg.epochs):
        order = rng.permutation(train_idx)
        for k in range(0, len(order), cfg.batch_size):
            idx = order[k:k + cfg.batch_size]
            logits, values = forward(idx)
            loss = torch.nn.functional.cross_entropy(logits, a[idx]) + cfg.value_coef * torch.mean((values / scale - ret[idx]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if (epoch + 1) % max(1, cfg.epochs // 5) == 0 or epoch + 1 == cfg.epochs:
            LOG.info("imitation: epoch %d/%d, train accuracy %.3f, held-out accuracy %.3f, %.0f s", epoch + 1,
                     cfg.epochs, accuracy(train_idx[:20000]), accuracy(val_idx), time.time() - t0)
    policy.eval()
    return {"decisions": int(len(action)), "train_accuracy": accuracy(train_idx[:20000]),
            "heldout_accuracy": accuracy(val_idx), "clone_time_s": time.time() - t0}


def run_imitation(cfg: ImitationConfig, model: Any, env_id: str, env_config: dict[str, Any], out: Path,
                  gamma: float, seed: int, save: Any, resume: bool = False,
                  on_round: Any = None) -> list[dict[str, Any]]:
    """Every round; leaves ``model``'s policy the last round's student.

    ``save(path)`` writes the model's policy as a safe model file (the
    student that the next round's workers load). With ``resume`` (the run's
    config checked unchanged), the rounds whose data and student are complete
    are kept; without it every round is played again and its files replaced.
    ``on_round(k, decisions)``, if given, is called after each newly cloned
    round with the decisions collected so far (the learning curve's points).
    """
    from policies.model_format import PolicyLoadError, read_model_file

    folder = out / "imitation"
    folder.mkdir(parents=True, exist_ok=True)
    datasets: list[dict[str, np.ndarray]] = []
    log: list[dict[str, Any]] = []
    student: Path | None = None
    for k in range(cfg.rounds):
        data_path, student_path = folder / f"round_{k}.npz", folder / f"student_round_{k}.safetensors"
        data = read_round(data_path) if resume else None
        if data is not None and student_path.is_file():
            try:
                content = read_model_file(student_path)
                model.policy.load_state_dict(content.policy_state(), strict=True)
            except (PolicyLoadError, RuntimeError, KeyError) as err:
                LOG.warning("imitation round %d's student is unreadable (%s): cloning it again", k, err)
            else:
                LOG.info("imitation round %d: done before (%s)", k, student_path)
                datasets.append(data)
                student = student_path
                continue
        if data is None:
            data = collect_round(cfg, env_id, env_config, k, student, data_path, seed)
        datasets.append(data)
        metrics = clone(model.policy, datasets, cfg, gamma, seed + k)
        save(student_path)
        student = student_path
        log.append({"round": k, **metrics})
        if on_round is not None:
            on_round(k, sum(len(d["action"]) for d in datasets))
    return log
