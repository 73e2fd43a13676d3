"""policies: one Policy protocol for scripted and learned strategies.

``policies.make("greedy" | "heuristic" | "planner" | "random" | "ppo:PATH" | "rllib:PATH" | "onnx:PATH", env=None)``
builds one; ``policies.load(PATH)`` loads a trained MaskablePPO agent;
``rllib:PATH`` a policy trained with ``python -m train --backend rllib``
(needs the ``scale`` extra); ``onnx:PATH`` an ONNX selector written by
``python -m policies.export`` (needs the ``onnx`` extra).

Importing the package registers :func:`make` with eurobot_gym as the factory
of policy opponents (:func:`eurobot_gym.opponent.register_policy_factory`), so
an env's ``config={"opponent": "heuristic"}`` (or any spec :func:`make`
accepts) plays against that policy on a second robot stack.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from eurobot_gym.opponent import register_policy_factory

from .base import Policy, ScriptedPolicy, layouts_for, mask_from_observation
from .greedy import GreedyTaskManager
from .heuristic import HeuristicPolicy
from .planner import PlannerConfig, PlannerPolicy
from .learned import SHIPPED_MODELS, MaskablePPOPolicy, PolicyLoadError, load, resolve_model_path
from .random_policy import RandomPolicy

__all__ = [
    "GreedyTaskManager",
    "HeuristicPolicy",
    "MaskablePPOPolicy",
    "PlannerConfig",
    "PlannerPolicy",
    "Policy",
    "PolicyLoadError",
    "RandomPolicy",
    "ScriptedPolicy",
    "layouts_for",
    "load",
    "make",
    "make_opponent",
    "mask_from_observation",
    "model_files",
    "resolve_model_path",
    "SHIPPED_MODELS",
    "NAMES",
]

NAMES = ("greedy", "heuristic", "planner", "planner:KEY=VALUE,...", "random", "ppo:PATH", "rllib:PATH", "onnx:PATH")


def make(spec: str, env: Any = None, seed: int | None = 0) -> Policy:
    """A policy from its name: greedy, heuristic, planner, random, ppo:PATH, rllib:PATH or onnx:PATH (a trained model);
    ``planner:KEY=VALUE,...`` is the planner with those :class:`PlannerConfig` settings (e.g.
    ``planner:beam_width=96,max_generated=100000``, the recipe's teacher)."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy must be one of {', '.join(NAMES)} (got {spec!r})")
    if spec.startswith("ppo:"):
        return load(spec[4:], env)
    if spec.startswith("rllib:"):
        try:
            from .rllib import load_rllib
        except ImportError as err:
            raise PolicyLoadError(f"policy {spec!r} needs Ray RLlib: pip install -e '.[scale]' ({err})") from None
        return load_rllib(spec[6:], env, seed=seed)
    if spec.startswith("onnx:"):
        from .onnx_policy import load_onnx

        return load_onnx(spec[5:], env, seed=seed)
    if spec == "greedy":
        base = getattr(env, "unwrapped", env)
        cap = base.config.task_manager.max_crates_per_pantry if base is not None else 3
        return GreedyTaskManager(env, max_crates_per_pantry=cap)
    if spec == "heuristic":
        return HeuristicPolicy(env)
    if spec == "planner":
        return PlannerPolicy(env)
    if spec.startswith("planner:"):
        return PlannerPolicy(env, config=PlannerConfig.from_spec(spec[8:]))
    if spec == "random":
        return RandomPolicy(env, seed=seed)
    raise ValueError(f"unknown policy {spec!r}: use one of {', '.join(NAMES)}")


def model_files(spec: str) -> list[Path]:
    """The files a policy spec loads (the model file of ``ppo:`` and ``onnx:``, every file of an ``rllib:`` folder), sorted.

    Scripted policies load nothing: an empty list. Used to record model hashes
    in run manifests.
    """
    if spec.startswith("ppo:"):
        return [resolve_model_path(spec[4:])]
    if spec.startswith("onnx:"):
        return [Path(spec[5:])]
    if spec.startswith("rllib:"):
        root = Path(spec[6:])
        return sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    return []


def make_opponent(spec: str, seat: Any) -> Policy:
    """The policy an env's ``config.opponent`` spec names, built for the opponent's seat
    (an :class:`eurobot_gym.opponent.AgentView`: its team, layouts and spaces)."""
    return make(spec, seat)


register_policy_factory(make_opponent)
