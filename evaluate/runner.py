"""Running evaluation episodes: one policy, one seed, one env, in a worker process.

Every episode is independent and deterministic given (policy, seed, env):
the env is reset with the seed and the policy is rebuilt (or reused when it
keeps no state). The ``bound`` column is the seed's strategy bound
(:mod:`evaluate.bound`: the best plan's score on the true start, no opponent). A worker returns one result row (the CSV's columns) and the
episode's detail (score over match time, positions) for the plots.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["EpisodeSpec", "RESULT_FIELDS", "RECOVERY_FIELDS", "run_episode", "play", "policy_label"]

RECOVERY_FIELDS = tuple(f"recoveries_{name}" for name in ("reapproach", "escape", "clear", "backup", "spin", "wait",
                                                          "evade"))
"""Per-episode runs of each recovery behaviour of our robot's navigator (the names of
``eurobot_gym.navigator.RECOVERY_NAMES``, then "evade": flights from an opponent that touched the
robot, ``executor.recovery.evade``); the ``recoveries`` column is their total (plus the previous
back-up-and-turn recovery's runs, with ``executor.recovery.enabled: false``)."""

RESULT_FIELDS = (
    "policy",
    "seed",
    "env_id",
    "opponent",
    "score",
    "bound",
    "opponent_score",
    "won",
    "draw",
    "crates_delivered",
    "pantries_majority",
    "in_nest",
    "fully_in_nest",
    "invalid_options",
    "failed_options",
    "collisions",
    "recoveries",
    *RECOVERY_FIELDS,
    "mean_localization_error_m",
    "max_localization_error_m",
    "decisions",
    "sim_time_s",
    "wall_time_s",
)


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to run: policy spec (see ``policies.make``), seed, env id and config.

    ``label`` is the policy's name in the results (default ``policy_label(policy)``);
    the CLI passes the label of the spec as the user gave it, since the spec a
    worker gets is made absolute and may name the model file differently.
    """

    policy: str
    seed: int
    env_id: str
    env_config: dict[str, Any] = field(default_factory=dict)
    video_path: str | None = None
    video_px_per_m: float = 100.0
    label: str | None = None


def policy_label(spec: str) -> str:
    """The name a policy goes by in tables: ``ppo:models/x.zip`` -> ``ppo:x`` (also ``ppo:x`` and
    ``ppo:models/x.safetensors``), ``rllib:runs/y/model`` -> ``rllib:y``, ``onnx:out/z.onnx`` -> ``onnx:z``."""
    if spec.startswith("ppo:"):
        return "ppo:" + Path(spec[4:]).stem
    if spec.startswith("onnx:"):
        return "onnx:" + Path(spec[5:]).stem
    if spec.startswith("rllib:"):
        p = Path(spec[6:].rstrip("/"))
        return "rllib:" + (p.parent.name if p.name == "model" and p.parent.name else p.name)
    return spec


_POLICY_CACHE: dict[tuple[str, str, Any], Any] = {}


def _policy_for(spec: str, env: Any, seed: int) -> Any:
    """The policy ``spec`` for ``env``, built once per process for each env id and resolved env
    config (a policy reads its team, layout and limits from the env it is built with: one built for
    the blue robot must not play a later run's yellow one), and reset for the new episode."""
    import policies

    if spec == "random":  # stateful: a fresh, seeded one per episode
        return policies.make(spec, env, seed=seed)
    key = (spec, env.spec.id if env.spec else "", getattr(env.unwrapped, "config", None))
    if key not in _POLICY_CACHE:
        _POLICY_CACHE[key] = policies.make(spec, env)
    pol = _POLICY_CACHE[key]
    if hasattr(pol, "reset"):
        pol.reset()
    return pol


def play(env: Any, pol: Any, obs: Any) -> Iterator[dict[str, Any]]:
    """Play the episode that ``env.reset`` began with ``obs`` to its end, ``pol`` choosing every option
    deterministically from the env's action mask; yields each step's info (evaluate's episode, move
    for move, wherever it is played)."""
    done, start = False, True
    while not done:
        mask = env.unwrapped.action_masks()
        action, _ = pol.predict(obs, episode_start=np.array([start]), deterministic=True, action_masks=mask)
        start = False
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        yield info


def run_episode(spec: EpisodeSpec) -> tuple[dict[str, Any], dict[str, Any]]:
    """Play one episode; returns (result row, detail for plots)."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies  # noqa: F401  (registers the policy opponents: --opponent heuristic, ppo:PATH, ...)

    t0 = time.perf_counter()
    config = dict(spec.env_config)
    if spec.video_path:
        config["render_px_per_m"] = spec.video_px_per_m
    env = gym.make(spec.env_id, config=config or None, render_mode="rgb_array" if spec.video_path else None)
    pol = _policy_for(spec.policy, env, spec.seed)
    obs, info = env.reset(seed=spec.seed)
    from .bound import bound_for_env

    bound = bound_for_env(env, spec.seed).score  # the seed's start, before the first step (cached by table)
    frames: list[np.ndarray] = []
    if spec.video_path:
        frames.append(env.render())
    times, scores = [0.0], [info["score"]]
    decisions = failed = invalid = 0
    for info in play(env, pol, obs):
        decisions += 1
        failed += int(info["option_outcome"] in ("failed", "timeout"))
        invalid += int(not info["action_valid"])
        times.append(info["sim_time_s"])
        scores.append(info["score"])
        if spec.video_path:
            frames.extend(env.unwrapped.option_frames)
    sim = env.unwrapped.sim
    breakdown = sim.world.score()[sim.team]
    errors = np.asarray(sim.stats.localization_errors)
    recoveries = info["recoveries_total"]
    row = {
        "policy": spec.label or policy_label(spec.policy),
        "seed": spec.seed,
        "env_id": spec.env_id,
        "opponent": env.unwrapped.opponent_spec or "",  # an opponent_pool's draw for this seed
        "score": info["score"],
        "bound": bound,
        "opponent_score": info["opponent_score"],
        "won": info["score"] > info["opponent_score"],
        "draw": info["score"] == info["opponent_score"],
        "crates_delivered": info["crates_delivered"],
        "pantries_majority": breakdown.pantry_majorities // 5,
        "in_nest": breakdown.robot_in_nest > 0,
        "fully_in_nest": breakdown.robot_in_nest >= 10,
        "invalid_options": invalid,
        "failed_options": failed,
        "collisions": info["collisions"],
        "recoveries": sum(recoveries.values()),
        **{field: recoveries.get(field.removeprefix("recoveries_"), 0) for field in RECOVERY_FIELDS},
        "mean_localization_error_m": round(float(errors.mean()), 5) if len(errors) else 0.0,
        "max_localization_error_m": round(float(errors.max()), 5) if len(errors) else 0.0,
        "decisions": decisions,
        "sim_time_s": round(info["sim_time_s"], 3),
        "wall_time_s": round(time.perf_counter() - t0, 3),
    }
    traj = np.asarray(sim.stats.trajectory)[::10]  # 2 Hz of the 20 Hz control rate
    detail = {
        "policy": row["policy"],
        "seed": spec.seed,
        "times": [round(t, 3) for t in times],
        "scores": [int(s) for s in scores],
        "positions": np.round(traj, 3).tolist(),
    }
    if spec.video_path:
        write_gif(frames, Path(spec.video_path), fps=env.metadata["render_fps"])
    env.close()
    return row, detail


def write_gif(frames: list[np.ndarray], path: Path, fps: float, every: int = 2) -> Path:
    """Write frames (every ``every``-th) as an animated GIF, atomically."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE, colors=64) for f in frames[::every]]
    tmp = path.with_name(f".{path.name}.tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 * every / fps), loop=0)
    tmp.replace(path)
    return path
