"""The env's config tree bounds every rate and count to what the simulation can run, and
takes numpy scalars as the numbers they are."""

import contextlib
import signal
import time

import gymnasium as gym
import numpy as np
import pytest
import yaml

import eurobot_gym  # noqa: F401
from eurobot_gym.config import EnvConfig, make_config
from eurobot_gym.faults import MAX_FALSE_POSITIVE_RATE
from nav_core.config import ConfigError, to_mapping


@contextlib.contextmanager
def deadline(seconds):
    """Fail (instead of hanging the suite) when the block takes longer than ``seconds``."""

    def expire(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def nested(key, value):
    d = value
    for part in reversed(key.split(".")):
        d = {part: d}
    return d


def test_a_huge_false_positive_rate_is_refused_fast():
    # 1e12 phantom crates per frame used to hang the first reset (a Poisson draw of 1e12)
    t0 = time.perf_counter()
    with deadline(30), pytest.raises(ConfigError) as err:
        gym.make("EurobotMission-v0", config={"faults": {"camera": {"false_positive_rate": 1e12}}})
    assert err.value.key == "faults.camera.false_positive_rate"
    assert "phantom crates per frame" in str(err.value) and "1000000000000.0" in str(err.value)
    assert time.perf_counter() - t0 < 10


@pytest.mark.parametrize("key, value, words", [
    ("faults.camera.false_positive_rate", MAX_FALSE_POSITIVE_RATE + 0.5, "phantom crates per frame"),
    ("faults.odometry.slip_burst_rate", 1e12, "bursts per second"),
    ("faults.odometry.slip_burst_duration", 1e12, "s"),
    ("faults.kidnap.times", [1.0] * 101, "at most 100"),
    ("sensors.lidar.rate", 1e12, "Hz"),
    ("sensors.odometry.rate", 1e12, "Hz"),
    ("sensors.camera.rate", 1e12, "Hz"),
    ("render_fps", 1e-300, "Hz"),
    ("render_fps", 1e6, "Hz"),
    ("nav.amcl.global_particles", 10**12, "particles"),
    ("nav.amcl.max_beams", 10**12, "100000"),
    ("nav.slam.size_x", 1e6, "cells"),
    ("nav.costmap.inflation_radius", 1e12, "m"),
    ("nav.planner.path_spacing", 1e-300, "m"),
    ("nav.controller.control_frequency", 1e12, "Hz"),
])
def test_rates_and_counts_are_bounded_with_their_unit(key, value, words):
    with deadline(30), pytest.raises(ConfigError) as err:
        make_config(nested(key, value))
    assert err.value.key == key and words in str(err.value)


def test_the_bounds_admit_the_defaults_and_the_limits():
    assert make_config(to_mapping(EnvConfig())) == EnvConfig()
    make_config({"faults": {"camera": {"false_positive_rate": MAX_FALSE_POSITIVE_RATE},
                            "odometry": {"slip_burst_rate": 100.0, "slip_burst_duration": 100.0},
                            "kidnap": {"times": [float(t) for t in range(100)]}},
                 "sensors": {"lidar": {"rate": 1000.0}, "camera": {"rate": 1000.0}, "odometry": {"rate": 1000.0}},
                 "render_fps": 240.0})


def test_the_largest_false_positive_rate_still_runs():
    env = gym.make("EurobotMissionFast-v0",
                   config={"faults": {"camera": {"false_positive_rate": MAX_FALSE_POSITIVE_RATE}}})
    with deadline(120):
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(env.unwrapped.actions.scan)
    assert np.all(np.isfinite(obs))


def test_numpy_scalars_via_gym_make():
    env = gym.make("EurobotMissionFast-v0", config={
        "faults": {"camera": {"false_positive_rate": np.float32(0.3)}},
        "max_steps": np.int64(50),
        "task_manager": {"crate_slots": np.int32(16), "crate_association": np.str_("gated_nn")},
        "world": {"gripper": {"can_flip": np.bool_(False)}},
    })
    cfg = env.unwrapped.config
    assert type(cfg.faults.camera.false_positive_rate) is float
    assert cfg.faults.camera.false_positive_rate == float(np.float32(0.3))
    assert type(cfg.max_steps) is int and cfg.max_steps == 50
    assert type(cfg.task_manager.crate_slots) is int and type(cfg.task_manager.crate_association) is str
    assert cfg.world.gripper.can_flip is False
    hash(cfg)
    dumped = yaml.safe_dump(to_mapping(cfg))
    assert make_config(yaml.safe_load(dumped)) == cfg
    with pytest.raises(ConfigError) as err:  # a float for an int field stays refused
        gym.make("EurobotMissionFast-v0", config={"max_steps": np.float32(50.5)})
    assert err.value.key == "max_steps"
