"""benchmarks.episode_digest: equal episodes give equal digests, any difference changes it."""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from benchmarks import bench_env
from benchmarks.episode_digest import _feed, episode_digest


def _digest(value) -> str:
    h = hashlib.sha256()
    _feed(h, value)
    return h.hexdigest()


def test_feed_tells_apart_what_an_episode_may_differ_in():
    base = {"obs": np.array([1.0, 2.0]), "r": 0.5, "flags": (False, True), "n": 3}
    variants = [
        {**base, "obs": np.array([1.0, 2.0 + 2e-16 * 2])},  # one ulp
        {**base, "obs": np.array([1.0, 2.0], dtype=np.float32)},  # dtype
        {**base, "obs": np.array([[1.0, 2.0]])},  # shape
        {**base, "r": 0.5000000000000001},
        {**base, "flags": (True, True)},
        {**base, "n": 4},
    ]
    ref = _digest(base)
    assert _digest(dict(base)) == ref
    digests = {_digest(v) for v in variants}
    assert ref not in digests and len(digests) == len(variants)


def test_same_seed_same_digest_other_seed_other_digest():
    env = gym.make("EurobotMissionFast-v0")
    try:
        a = episode_digest(env, policies.make("random", env, seed=5), 5)
        b = episode_digest(env, policies.make("random", env, seed=5), 5)
        c = episode_digest(env, policies.make("random", env, seed=6), 6)
    finally:
        env.close()
    assert a == b
    assert c[0] != a[0]


def test_bench_env_rejects_an_unknown_env_id():
    with pytest.raises(ValueError, match="--env: unknown env id 'NoSuchEnv-v0'"):
        bench_env.run(1, ("NoSuchEnv-v0",))


def test_bench_env_times_an_id_with_config_overrides_and_names_a_bad_key(tmp_path):
    from nav_core.config import ConfigError

    good = tmp_path / "coarse.yaml"
    good.write_text("executor:\n  control_rate: 10\n")
    figures = bench_env.run(1, ("EurobotMissionFast-v0",), config=str(good), first_seed=41_000)
    assert len(figures) == 6
    assert figures[0].note.startswith("1 seeds from 41000;")
    assert all(f.name.startswith(f"EurobotMissionFast-v0 (config {good}), ") for f in figures)
    assert all(f.target is None for f in figures)  # the targets are the registered ids'
    assert "mean score" in figures[0].note
    bad = tmp_path / "bad.yaml"
    bad.write_text("executor:\n  control_rat: 10\n")
    with pytest.raises(ConfigError, match="executor.control_rat: unknown key"):
        bench_env.run(1, ("EurobotMissionFast-v0",), config=str(bad))
