"""Soak test (bounded for CI): episodes back to back in one process, every registered id."""

import math
import os

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym

EPISODES = int(os.environ.get("EUROBOT_SOAK_EPISODES", "5"))


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


@pytest.mark.slow
@pytest.mark.parametrize("env_id", list(eurobot_gym.ENV_IDS))
def test_soak_masked_random(env_id, capsys):
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    lay = env.unwrapped.actions
    rss, steps = [], 0
    for ep in range(EPISODES):
        obs, info = env.reset(seed=100 + ep)
        done = False
        while not done:
            mask = env.unwrapped.action_masks()
            choices = np.flatnonzero(mask)
            if info["sim_time_s"] < 80 and len(choices) > 1:
                choices = choices[choices != lay.park]
            obs, r, term, trunc, info = env.step(int(rng.choice(choices)))
            assert np.all(np.isfinite(obs)) and math.isfinite(r)
            steps += 1
            done = term or trunc
        rss.append(rss_mb())
    growth = (rss[-1] - rss[1]) / rss[1] if len(rss) > 2 else 0.0
    with capsys.disabled():
        print(f"\nsoak {env_id}: {EPISODES} episodes, {steps} decisions, RSS {rss[1]:.0f} -> {rss[-1]:.0f} MB "
              f"({growth * 100:+.1f}% from the 2nd episode)")
    assert growth < 0.10
