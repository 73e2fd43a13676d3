"""The evaluation a training run writes next to its model: deterministic, masked episodes on held-out seeds.

Shared by both backends (``train.run`` for stable-baselines3, ``train.rllib_backend`` for RLlib).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["evaluate_model"]


def evaluate_model(model: Any, env_id: str, env_config: dict[str, Any], episodes: int, seed: int) -> dict[str, Any]:
    """Deterministic, masked evaluation on seeds seed..seed+episodes-1; scores and win rate."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies  # noqa: F401  (registers the policy opponents)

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
