"""Soak test (bounded for CI): episodes back to back in one process, every registered id; a match's
memory returned at the next reset, without the garbage collector."""

import gc
import math
import os
import weakref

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
    assert growth < 0.05


def _match_parts(match, team):
    """Weak references to a match and the heavy objects it holds."""
    sim = match.stacks[team]
    parts = [match, match.world, sim, sim.navigator, sim.navigator.costmap, sim.localizer, sim.world_model]
    if match.driver is not None:
        parts += [match.driver, match.driver.navigator.costmap]
    return [weakref.ref(p) for p in parts]


@pytest.mark.parametrize("env_id", ["EurobotMissionFast-v0", "EurobotMission-v0"])
def test_reset_and_close_free_the_previous_match_without_the_garbage_collector(env_id):
    # its stacks refer back to the match and the scripted driver to our robot's plan: without the
    # match letting go on reset, all of it waited for the collector's next full pass (memory grew by
    # 3-13 MB a match between those passes)
    env = gym.make(env_id)
    env.reset(seed=3)
    u = env.unwrapped
    env.step(int(np.flatnonzero(u.action_masks())[0]))
    gc.collect()
    gc.disable()
    try:
        parts = _match_parts(u.match, u.team)
        env.reset(seed=4)
        kept = [type(r()).__name__ for r in parts if r() is not None]
        assert kept == [], f"still alive after reset: {kept}"
        parts = _match_parts(u.match, u.team)
        env.close()
        kept = [type(r()).__name__ for r in parts if r() is not None]
        assert kept == [], f"still alive after close: {kept}"
    finally:
        gc.enable()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


def test_the_two_team_env_frees_a_match_left_mid_option():
    pytest.importorskip("pettingzoo")
    env = eurobot_gym.parallel_env("EurobotMissionFast-v0")
    obs, infos = env.reset(seed=5)
    env.step({a: int(np.flatnonzero(infos[a]["action_mask"])[0]) for a in env.agents if infos[a]["must_act"]})
    match = env.match
    assert match.option_running()  # one robot's option is suspended mid-way
    gc.collect()
    gc.disable()
    try:
        parts = [weakref.ref(match), weakref.ref(match.world)] + [weakref.ref(s.navigator.costmap)
                                                                   for s in match.stacks.values()]
        del match
        env.reset(seed=6)
        kept = [type(r()).__name__ for r in parts if r() is not None]
        assert kept == [], f"still alive after reset: {kept}"
    finally:
        gc.enable()
