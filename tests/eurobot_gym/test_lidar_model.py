"""The LiDAR's error model and its "realistic" preset: each term measured on the table's own walls.

Every test switches on only the term it measures (dataclasses.replace of the
preset), drives many scans from one pose, and compares with the term's
formula; the preset itself is checked for its datasheet figures, its
determinism and its selection through the env config.
"""

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

import eurobot_gym  # noqa: F401
from eurobot_gym.config import make_config
from eurobot_gym.rules import Team
from eurobot_gym.world import Lidar, LidarConfig, TableWorld
from eurobot_gym.world.config import LIDAR_PRESETS
from eurobot_gym.world.sensors import _cast_with_incidence
from nav_core.config import ConfigError
from nav_core.raycast import raycast_segments

REALISTIC = LidarConfig.preset("realistic")
# the preset with every term off; a test adds back the one it measures
QUIET = replace(REALISTIC, noise_sigma=0.0, noise_sigma_per_m=0.0, range_scale_spread=0.0, dropout=0.0,
                grazing_dropout=0.0, spurious_rate=0.0, mixed_pixel_rate=0.0)


def place(world, team, x, y, theta):
    body = world._robots[team].body
    body.position = (x, y)
    body.angle = theta
    world.step(0.01)  # let pymunk index the new position


def world_with_blue_at(x, y, theta, yellow=(0.4, 0.3)):
    w = TableWorld()
    place(w, Team.YELLOW, *yellow, 0.0)
    place(w, Team.BLUE, x, y, theta)
    return w


def sweeps(cfg, world, n, seed=0):
    """(n, n_beams) readings of n scans by one sensor, and the exact ranges."""
    lidar = Lidar(cfg, np.random.default_rng(seed))
    readings = np.array([lidar.scan(world, Team.BLUE).ranges for _ in range(n)])
    return readings, lidar.scan(world, Team.BLUE, noisy=False).ranges, lidar


def beams_within(lidar, degrees):
    """Indices of the beams within ``degrees`` of the robot's heading."""
    angles = -math.pi + lidar._increment * np.arange(lidar.config.n_beams)
    return np.flatnonzero(np.abs(angles) <= math.radians(degrees))


def test_the_realistic_preset_is_an_rplidar_a2_class_sensor():
    assert LIDAR_PRESETS["default"] == LidarConfig()
    assert REALISTIC.uses_error_model and not LidarConfig().uses_error_model
    assert math.degrees(2 * math.pi / REALISTIC.n_beams) == pytest.approx(0.9)  # 0.9 deg at 10 Hz
    assert REALISTIC.rate == 10.0 and (REALISTIC.range_min, REALISTIC.range_max) == (0.15, 12.0)
    sigma_at = {r: REALISTIC.noise_sigma + REALISTIC.noise_sigma_per_m * r for r in (1.0, 3.0)}
    assert 0.01 <= sigma_at[1.0] <= 0.015 and 0.03 <= sigma_at[3.0] <= 0.035  # ~1 % of the range
    assert REALISTIC.range_scale_spread == 0.01


def test_range_noise_grows_with_range_as_configured():
    """On the right border, head-on, at 0.5, 1.5 and 2.5 m: the readings' std is a + b r (within 5 %)."""
    cfg = replace(QUIET, noise_sigma=REALISTIC.noise_sigma, noise_sigma_per_m=REALISTIC.noise_sigma_per_m)
    stds = []
    for distance in (0.5, 1.5, 2.5):
        w = world_with_blue_at(3.0 - distance, 1.0, 0.0)
        readings, exact, lidar = sweeps(cfg, w, 400)
        beams = beams_within(lidar, 5.0)
        assert np.allclose(exact[beams] * np.cos(lidar._increment * (beams - 200)), distance, atol=1e-9)
        err = readings[:, beams] - exact[beams]
        expected = cfg.noise_sigma + cfg.noise_sigma_per_m * exact[beams]
        assert np.all(np.abs(err.mean(axis=0)) < 4 * expected / math.sqrt(len(readings)) + 1e-12)
        assert np.std(err / expected) == pytest.approx(1.0, rel=0.05)
        stds.append(float(np.std(err)))
    assert stds[0] < stds[1] < stds[2]
    assert stds[2] / stds[0] == pytest.approx((0.002 + 0.025) / (0.002 + 0.005), rel=0.1)


def test_the_scale_bias_shows_in_the_mean_and_is_drawn_per_unit():
    w = world_with_blue_at(1.0, 1.0, 0.0)  # the right border 2 m ahead
    fixed = replace(QUIET, noise_sigma=0.005, range_scale_error=0.02)
    readings, exact, lidar = sweeps(fixed, w, 200)
    beams = beams_within(lidar, 5.0)
    assert lidar.range_scale == 1.02
    assert np.mean(readings[:, beams] / exact[beams]) == pytest.approx(1.02, abs=3e-4)  # 4 cm at 2 m
    # each unit (each sensor built, i.e. each env reset) draws its own error within the spread
    scales = np.array([Lidar(REALISTIC, np.random.default_rng(s)).range_scale for s in range(400)])
    assert np.all(np.abs(scales - 1.0) <= REALISTIC.range_scale_spread) and len(set(scales)) == 400
    assert np.std(scales) == pytest.approx(REALISTIC.range_scale_spread / math.sqrt(3), rel=0.1)  # uniform
    drawn = replace(QUIET, range_scale_spread=0.01, noise_sigma=0.005)
    readings, exact, lidar = sweeps(drawn, w, 200, seed=11)
    assert np.mean(readings[:, beams] / exact[beams]) == pytest.approx(lidar.range_scale, abs=3e-4)
    assert abs(lidar.range_scale - 1.0) > 1e-3  # this seed's unit is visibly off


def test_cos_incidence_is_the_geometry_of_the_hit_segment():
    segments = np.array([[0.0, 0.0, 4.0, 0.0], [2.0, -1.0, 2.0, 1.0]])  # a floor line and a wall at x = 2
    angles = np.array([-math.pi / 2 + 0.3, -math.pi / 2 - 1.0, 0.0, 0.4, math.pi / 2])
    ranges, cosines = np.empty(5), np.empty(5)
    _cast_with_incidence(1.0, 0.5, angles, segments, 10.0, ranges, cosines)
    assert ranges[:2] == pytest.approx([0.5 / math.cos(0.3), 0.5 / math.cos(1.0)])
    assert cosines[:2] == pytest.approx([math.cos(0.3), math.cos(1.0)])  # the floor's normal is vertical
    assert ranges[2:4] == pytest.approx([1.0, 1.0 / math.cos(0.4)])  # the wall's normal is horizontal
    assert cosines[2:4] == pytest.approx([1.0, math.cos(0.4)])
    assert ranges[4] == math.inf and cosines[4] == 1.0  # nothing above


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.floats(0.5, 5.0))
def test_the_incidence_cast_has_the_exact_casts_ranges(seed, n_segments, max_range):
    """The error model's cast is nav_core.raycast's to the last bit, on random scenes."""
    rng = np.random.default_rng(seed)
    segments = rng.uniform(-2.0, 2.0, (n_segments, 4))
    angles = rng.uniform(-4.0, 4.0, 64)
    ranges, cosines = np.empty(64), np.empty(64)
    _cast_with_incidence(0.1, -0.2, angles, segments, max_range, ranges, cosines)
    assert ranges.tobytes() == raycast_segments(0.1, -0.2, angles, segments, max_range).tobytes()
    assert np.all((cosines >= 0.0) & (cosines <= 1.0 + 1e-12))


def test_grazing_beams_drop_out_more_than_head_on_ones():
    """0.3 m above the front border: beams 70-78 degrees off its normal are lost at the ramp's rate,
    beams within 20 degrees at the base dropout only."""
    cfg = replace(QUIET, dropout=REALISTIC.dropout, grazing_dropout=REALISTIC.grazing_dropout)
    w = world_with_blue_at(1.5, 0.3, 0.0, yellow=(2.6, 1.3))
    readings, exact, lidar = sweeps(cfg, w, 1500)
    lost = np.mean(~np.isfinite(readings), axis=0)
    pose = w.robot_pose(Team.BLUE)
    off_normal = np.abs(lidar._beam_angles + pose.theta + math.pi / 2)  # the border's normal points at +y
    head_on = off_normal <= math.radians(20)
    grazing = (off_normal >= math.radians(70)) & (off_normal <= math.radians(78))
    assert np.allclose(exact[head_on | grazing], pose.y / np.cos(off_normal[head_on | grazing]))  # the border
    assert np.all(np.isfinite(exact[head_on | grazing]))
    assert np.mean(lost[head_on]) == pytest.approx(cfg.dropout, abs=0.004)
    c, c0 = np.cos(off_normal[grazing]), math.cos(cfg.grazing_onset)
    expected = cfg.dropout + (1 - cfg.dropout) * cfg.grazing_dropout * (c0 - c) / c0
    assert np.allclose(lost[grazing], expected, atol=0.05)  # 1500 draws a beam: 4 standard errors
    assert np.mean(lost[grazing]) > 10 * np.mean(lost[head_on])


def test_spurious_returns_are_short_and_at_the_configured_rate():
    w = world_with_blue_at(1.5, 1.0, 0.4)
    for rate, scans in ((REALISTIC.spurious_rate, 1000), (0.05, 200)):
        cfg = replace(QUIET, spurious_rate=rate)
        readings, exact, _ = sweeps(cfg, w, scans)
        changed = readings != exact
        n = changed.size
        assert abs(changed.mean() - rate) < 4 * math.sqrt(rate * (1 - rate) / n)
        short = readings[changed]
        assert np.all((short >= cfg.range_min) & (short <= np.broadcast_to(exact, readings.shape)[changed]))
        # uniform between range_min and the true range
        frac = (short - cfg.range_min) / (np.broadcast_to(exact, readings.shape)[changed] - cfg.range_min)
        assert np.mean(frac) == pytest.approx(0.5, abs=4 * 0.29 / math.sqrt(len(frac)))


def edge_beams(exact, threshold):
    """Beams with a finite neighbour (a full turn: the first and last are neighbours) more than
    ``threshold`` nearer or farther, and for each the farthest such range step's neighbour range."""
    prev, nxt = np.roll(exact, 1), np.roll(exact, -1)
    d_prev, d_next = np.abs(prev - exact), np.abs(nxt - exact)
    d_prev[~np.isfinite(prev)] = 0.0
    d_next[~np.isfinite(nxt)] = 0.0
    edge = np.isfinite(exact) & (np.maximum(d_prev, d_next) > threshold)
    return edge, np.where(d_next > d_prev, nxt, prev)


def test_mixed_pixels_appear_only_at_depth_edges_between_the_two_ranges():
    # the opponent 0.6 m ahead, the right border 2 m behind it: depth edges at the opponent's sides
    w = world_with_blue_at(1.0, 1.0, 0.0, yellow=(1.6, 1.0))
    for rate in (1.0, REALISTIC.mixed_pixel_rate):
        cfg = replace(QUIET, mixed_pixel_rate=rate)
        readings, exact, _ = sweeps(cfg, w, 400)
        edge, other = edge_beams(exact, cfg.mixed_pixel_threshold)
        assert 4 <= edge.sum() <= 12  # the opponent's two sides, and the granary's corners
        changed = readings != exact
        assert not np.any(changed[:, ~edge])  # nowhere else, not on the flat walls
        lo, hi = np.minimum(exact, other)[edge], np.maximum(exact, other)[edge]
        assert np.all((readings[:, edge] >= lo) & (readings[:, edge] <= hi))
        assert np.mean(changed[:, edge]) == pytest.approx(rate, abs=0.03)


def test_the_realistic_sensor_is_deterministic_under_its_seed():
    w = world_with_blue_at(1.2, 0.7, 0.3, yellow=(2.0, 1.1))
    a, _, la = sweeps(REALISTIC, w, 5, seed=4)
    b, _, lb = sweeps(REALISTIC, w, 5, seed=4)
    c, _, lc = sweeps(REALISTIC, w, 5, seed=5)
    assert a.tobytes() == b.tobytes() and la.range_scale == lb.range_scale
    assert not np.array_equal(a, c) and la.range_scale != lc.range_scale
    envs = [gym.make("EurobotMission-v0", config={"sensors": {"lidar": "realistic"}}) for _ in range(2)]
    runs = []
    for env in envs:
        obs, _ = env.reset(seed=3)
        steps = [obs]
        for _ in range(2):
            steps.append(env.step(44)[0])  # scan: always valid
        runs.append((np.array(steps), env.unwrapped.sim.last_scan.ranges))
    assert runs[0][0].tobytes() == runs[1][0].tobytes() and runs[0][1].tobytes() == runs[1][1].tobytes()
    assert len(runs[0][1]) == 400


def test_the_config_selects_a_preset_by_name(tmp_path):
    assert make_config({"sensors": {"lidar": "realistic"}}).sensors.lidar == REALISTIC
    assert make_config({"sensors": {"lidar": "default"}}) == make_config()
    tuned = make_config({"sensors": {"lidar": {"preset": "realistic", "noise_sigma": 0.005}, "camera": {"fov": 1.0}}})
    assert tuned.sensors.lidar == replace(REALISTIC, noise_sigma=0.005) and tuned.sensors.camera.fov == 1.0
    # a preset replaces the base's LiDAR (here one with 90 beams) as a whole
    base = make_config({"sensors": {"lidar": {"n_beams": 90}}})
    assert make_config({"sensors": {"lidar": "realistic"}}, base=base).sensors.lidar == REALISTIC
    assert make_config({"sensors": {"lidar": {"dropout": 0.1}}}, base=base).sensors.lidar.n_beams == 90
    path = tmp_path / "realistic.yaml"
    path.write_text(yaml.safe_dump({"sensors": {"lidar": "realistic"}}))
    assert make_config(path).sensors.lidar == REALISTIC


@pytest.mark.parametrize("config, key", [
    ({"sensors": {"lidar": "rplidar"}}, "sensors.lidar"),
    ({"sensors": {"lidar": {"preset": "A2M8", "dropout": 0.1}}}, "sensors.lidar.preset"),
    ({"sensors": {"lidar": {"preset": ["realistic"]}}}, "sensors.lidar.preset"),
])
def test_an_unknown_preset_is_an_error_naming_the_key_and_the_presets(config, key):
    with pytest.raises(ConfigError) as err:
        gym.make("EurobotMission-v0", config=config)
    assert err.value.key == key and "presets: default, realistic" in str(err.value)


def test_a_presets_fields_are_still_checked():
    with pytest.raises(ConfigError) as err:
        make_config({"sensors": {"lidar": {"preset": "realistic", "spurious_rate": 2.0}}})
    assert err.value.key == "sensors.lidar.spurious_rate"
    with pytest.raises(ConfigError) as err:
        make_config({"sensors": {"lidar": {"preset": "realistic", "noise_sigma_per_metre": 0.01}}})
    assert err.value.key == "sensors.lidar.noise_sigma_per_metre" and "unknown key" in str(err.value)
    with pytest.raises(ConfigError) as err:
        LidarConfig.preset("nope")
    assert "presets: default, realistic" in str(err.value)
