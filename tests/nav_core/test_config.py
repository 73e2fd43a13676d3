import contextlib
import os
import signal
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pytest
import yaml

from nav_core.config import (
    ConfigError,
    from_mapping,
    from_yaml,
    override,
    read_yaml_mapping,
    require_non_negative,
    require_positive,
    require_range,
    to_mapping,
)
from nav_core.control import ControllerConfig
from nav_core.params import NavConfig


@dataclass(frozen=True)
class Inner:
    speed: float = 1.0
    count: int = 3
    name: str = "a"
    flag: bool = False

    def __post_init__(self):
        require_positive("speed", self.speed)


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    gain: float = 2.0


def test_defaults_and_partial_override():
    cfg = from_mapping(Outer, {"inner": {"speed": 3}})
    assert cfg.inner.speed == 3.0 and isinstance(cfg.inner.speed, float)
    assert cfg.inner.count == 3 and cfg.gain == 2.0


@pytest.mark.parametrize(
    "data, key, words",
    [
        ({"inner": {"sped": 1.0}}, "inner.sped", "unknown key"),
        ({"gian": 1.0}, "gian", "unknown key"),
        ({"inner": {"speed": "fast"}}, "inner.speed", "number"),
        ({"inner": {"speed": float("nan")}}, "inner.speed", "NaN"),
        ({"inner": {"speed": -1.0}}, "inner.speed", "> 0"),
        ({"inner": {"count": 2.5}}, "inner.count", "integer"),
        ({"inner": {"flag": 1}}, "inner.flag", "true or false"),
        ({"inner": 5}, "inner", "mapping"),
    ],
)
def test_errors_name_the_key_path(data, key, words):
    with pytest.raises(ConfigError) as err:
        from_mapping(Outer, data)
    assert err.value.key == key
    assert words in str(err.value)


def test_override_and_round_trip():
    cfg = override(Outer(), {"inner": {"name": "b"}})
    assert cfg.inner.name == "b"
    assert from_mapping(Outer, to_mapping(cfg)) == cfg
    with pytest.raises(ConfigError, match="inner.nmae"):
        override(Outer(), {"inner": {"nmae": "b"}})


def test_yaml_loading(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("inner:\n  speed: 0.5\n")
    assert from_yaml(Outer, p).inner.speed == 0.5
    p.write_text("")
    with pytest.raises(ConfigError, match="empty"):
        from_yaml(Outer, p)
    p.write_text("inner: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        from_yaml(Outer, p)
    with pytest.raises(ConfigError, match="cannot read"):
        from_yaml(Outer, tmp_path / "nope.yaml")


def test_nav_config_tree_names_nested_keys():
    cfg = NavConfig()
    assert cfg.controller.goal_checker.xy_goal_tolerance == 0.25  # the seed's goal_threshold
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"controller": {"goal_checker": {"xy_goal_tolerance": -0.1}}})
    assert err.value.key == "controller.goal_checker.xy_goal_tolerance"
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"costmap": {"inflation_radius": 0}})
    assert err.value.key == "costmap.inflation_radius"
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"planner": {"path_spacing": "x"}})
    assert err.value.key == "planner.path_spacing"
    with pytest.raises(ConfigError) as err:
        ControllerConfig(min_lookahead_dist=0.5, max_lookahead_dist=0.3)
    assert err.value.key == "min_lookahead_dist"


# --- numpy scalars are numbers, converted to plain Python values ----------------------------


@dataclass(frozen=True)
class Typed:
    rate: float = 0.1
    count: int = 3
    flag: bool = False
    mode: Literal["a", "b"] = "a"
    pair: tuple[float, float] = (0.0, 0.0)


def test_numpy_scalars_are_accepted_as_plain_python_values():
    cfg = from_mapping(Typed, {"rate": np.float32(0.3), "count": np.int64(50), "flag": np.bool_(True),
                               "mode": np.str_("b"), "pair": np.array([1.0, 2.0])})
    assert type(cfg.rate) is float and cfg.rate == float(np.float32(0.3))
    assert type(cfg.count) is int and cfg.count == 50
    assert type(cfg.flag) is bool and cfg.flag is True
    assert type(cfg.mode) is str and cfg.mode == "b"
    assert cfg.pair == (1.0, 2.0) and all(type(v) is float for v in cfg.pair)
    hash(cfg)
    assert yaml.safe_load(yaml.safe_dump(to_mapping(cfg))) == to_mapping(cfg)
    assert from_mapping(Typed, {"rate": np.int32(2), "count": np.uint8(7)}) == Typed(rate=2.0, count=7)
    assert type(from_mapping(Typed, {"rate": np.int32(2)}).rate) is float
    assert type(from_mapping(Typed, {"count": np.float64(4.0)}).count) is int  # an integral float, as 4.0


@pytest.mark.parametrize("data, key, words", [
    ({"count": np.float32(2.5)}, "count", "integer"),
    ({"count": 2.5}, "count", "integer"),
    ({"count": np.bool_(True)}, "count", "integer"),
    ({"rate": np.bool_(True)}, "rate", "number"),
    ({"rate": np.float64("nan")}, "rate", "NaN"),
    ({"flag": np.int64(1)}, "flag", "true or false"),
    ({"mode": np.str_("c")}, "mode", "one of"),
    ({"rate": 10**400}, "rate", "finite"),
])
def test_numpy_and_odd_numbers_are_refused_like_their_python_kin(data, key, words):
    with pytest.raises(ConfigError) as err:
        from_mapping(Typed, data)
    assert err.value.key == key and words in str(err.value)


def test_a_huge_int_is_a_config_error_not_an_overflow():
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"amcl": {"max_beams": 10**400}})
    assert err.value.key == "amcl.max_beams"
    with pytest.raises(ConfigError, match="finite"):
        require_positive("x", 10**400)


def test_require_helpers_name_the_unit():
    with pytest.raises(ConfigError, match=r"must be in \[0.0, 20.0\] phantom crates per frame \(got 30.0\)"):
        require_range("rate", 30.0, 0.0, 20.0, "phantom crates per frame")
    with pytest.raises(ConfigError, match=r"must be > 0 and <= 1000.0 Hz \(got 2000.0\)"):
        require_positive("rate", 2000.0, 1000.0, "Hz")
    with pytest.raises(ConfigError, match=r"must be >= 0 and <= 5 s"):
        require_non_negative("t", 6, 5, "s")
    require_positive("rate", 1000.0, 1000.0, "Hz")  # the bound itself is allowed
    require_non_negative("t", 0.0, 5, "s")


# --- every rate and count of the navigation stack is bounded -----------------------------------


@pytest.mark.parametrize("section, key, value, words", [
    ("amcl", "global_particles", 10**12, "particles"),
    ("amcl", "max_particles", 2_000_000, "particles"),
    ("amcl", "max_beams", 10**6, "100000"),
    ("amcl", "resample_interval", 10**9, "100000"),
    ("amcl", "recovery_local_updates", 10**9, "100000"),
    ("amcl", "recovery_fruitless_updates", 10**9, "100000"),
    ("amcl", "recovery_fruitless_particles", 2_000_000, "1000000"),
    ("amcl", "cluster_switch_updates", 10**9, "100000"),
    ("amcl", "kld_bin_x", 1e-9, "m"),
    ("amcl", "kld_bin_y", 1e3, "m"),
    ("amcl", "kld_bin_theta", 1e-9, "rad"),
    ("slam", "resolution", 1e-6, "m per cell"),
    ("slam", "size_x", 1e6, "cells"),
    ("slam", "coarse_sigma", 10.0, "cells"),
    ("slam", "fine_sigma", 1e12, "cells"),
    ("slam", "fine_sigma", 1e-300, "1e-06 m"),  # used to raise a raw OverflowError
    ("slam", "coarse_sigma", 1e-300, "1e-06 m"),
    ("slam", "coarse_linear_window", 1e12, "poses"),
    ("slam", "coarse_linear_window", 2.0, "poses"),  # with the 5 cm step: 81^2 x 21 poses
    ("slam", "fine_linear_resolution", 1e-300, "1e-05 m"),
    ("slam", "fine_angular_resolution", 1e-300, "1e-05 rad"),
    ("costmap", "inflation_radius", 1e12, "m"),
    ("planner", "path_spacing", 1e-300, "m"),
    ("controller", "control_frequency", 1e12, "Hz"),
    ("controller", "max_allowed_time_to_collision_up_to_carrot", 1e12, "s"),  # used to hang a turn in place
    ("controller", "max_angular_vel", 1e12, "rad/s"),
    ("controller", "rotate_to_heading_angular_vel", 1e12, "rad/s"),
])
def test_nav_counts_and_rates_are_bounded(section, key, value, words):
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {section: {key: value}})
    assert err.value.key == f"{section}.{key}" and words in str(err.value)


def test_the_slam_search_window_is_bounded_by_its_pose_count():
    with pytest.raises(ConfigError) as err:  # 11^2 x 1201 poses
        from_mapping(NavConfig, {"slam": {"coarse_angular_window": 3.0, "coarse_angular_step": 0.005}})
    assert err.value.key == "slam.coarse_angular_window" and "145321 poses" in str(err.value)
    from_mapping(NavConfig, {"slam": {"coarse_angular_window": 3.0}})  # 11^2 x 173 poses: allowed


def test_nav_defaults_sit_inside_the_bounds():
    cfg = NavConfig()
    assert from_mapping(NavConfig, to_mapping(cfg)) == cfg
    # a finer SLAM map and wider windows than the defaults stay allowed
    from_mapping(NavConfig, {"slam": {"resolution": 0.005, "hit_depth": 0.002},
                             "amcl": {"max_particles": 1_000_000, "global_particles": 1_000_000},
                             "costmap": {"inflation_radius": 3.0}})


# --- the config file reader: regular files only, no echo ---------------------------------------


@contextlib.contextmanager
def deadline(seconds=5.0):
    def expire(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_config_files_that_would_hang_or_leak_are_refused(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with deadline(), pytest.raises(ConfigError, match="not a regular file"):
        read_yaml_mapping(fifo)
    if os.path.exists("/dev/zero"):
        with deadline(), pytest.raises(ConfigError, match="not a regular file"):
            read_yaml_mapping("/dev/zero")
    p = tmp_path / "c.yaml"
    p.write_bytes(b"inner:\n  speed: 0.5\xff\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        read_yaml_mapping(p)
    p.write_bytes(b"# pad\n" * 200_000)
    with pytest.raises(ConfigError, match="more than the 1048576"):
        read_yaml_mapping(p)
    p.write_bytes(b"[" * 50_000)
    with pytest.raises(ConfigError, match="nests too deeply"):
        read_yaml_mapping(p)
    p.write_bytes(b"password: hunter2\nkey: [SECRETVALUE\n")
    with pytest.raises(ConfigError, match="not valid YAML") as err:
        read_yaml_mapping(p)
    assert "SECRETVALUE" not in str(err.value) and "hunter2" not in str(err.value)
    assert "line 3" in str(err.value)
