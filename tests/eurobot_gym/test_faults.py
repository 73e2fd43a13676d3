import math

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
from eurobot_gym.faults import CameraFaults, FaultInjector, FaultsConfig, KidnapFaults, LidarFaults
from eurobot_gym.messages import CrateDetection
from eurobot_gym.rules import Team
from nav_core.config import ConfigError
from nav_core.geometry import Pose2D
from nav_core.laser import LaserScan


def scan(n=360):
    return LaserScan(-math.pi, 2 * math.pi / n, np.full(n, 1.0))


def test_lidar_faults():
    inj = FaultInjector(FaultsConfig(lidar=LidarFaults(beam_dropout=0.5)), np.random.default_rng(0))
    s = inj.scan(scan())
    assert 0.4 < np.mean(np.isnan(s.ranges)) < 0.6
    lost = FaultInjector(FaultsConfig(lidar=LidarFaults(scan_loss=1.0)), np.random.default_rng(0))
    assert lost.scan(scan()) is None
    spurious = FaultInjector(FaultsConfig(lidar=LidarFaults(spurious=1.0)), np.random.default_rng(0)).scan(scan())
    assert np.all(spurious.ranges <= 1.0) and np.all(spurious.ranges >= 0.12)
    off = FaultInjector(FaultsConfig(), np.random.default_rng(0))
    s0 = scan()
    assert off.scan(s0) is s0  # no fault: the scan passes untouched


def test_camera_faults():
    dets = [CrateDetection(0.5, 0.0, Team.BLUE)] * 50
    flipped = FaultInjector(FaultsConfig(camera=CameraFaults(wrong_colour=1.0)), np.random.default_rng(0))
    assert all(d.color is Team.YELLOW for d in flipped.detections(dets, 1.0, 1.5, 0.15))
    missing = FaultInjector(FaultsConfig(camera=CameraFaults(extra_miss=1.0)), np.random.default_rng(0))
    assert missing.detections(dets, 1.0, 1.5, 0.15) == []
    phantoms = FaultInjector(FaultsConfig(camera=CameraFaults(false_positive_rate=3.0)), np.random.default_rng(0))
    extra = sum(len(phantoms.detections([], math.radians(60), 1.5, 0.15)) for _ in range(200)) / 200
    assert 2.5 < extra < 3.5


def test_kidnap_moves_the_robot_behind_the_odometrys_back():
    env = gym.make("EurobotMissionFast-v0", config={"faults": {"kidnap": {"times": [1.0]}}})
    env.reset(seed=0)
    sim = env.unwrapped.sim
    env.step(env.unwrapped.actions.scan)  # 2.5 s: the kidnap happens at 1 s
    assert sim.faults.kidnapped_at and 1.0 <= sim.faults.kidnapped_at[0] < 1.1
    true = sim.world.robot_pose(sim.team)
    odo = sim.odometry.pose
    assert math.hypot(true.x - odo.x, true.y - odo.y) >= 0.45


@pytest.mark.parametrize("seed", [0, 1])
def test_a_robot_kidnapped_while_standing_still_relocalizes(seed):
    # the particle filter's distance/angle gate alone would never update a robot
    # that stands still after being carried off (these seeds stayed 0.7-1.8 m off)
    env = gym.make("EurobotMission-v0", config={"faults": {"kidnap": {"times": [1.0]}},
                                                "executor": {"invalid_action_time": 1.0}})
    env.reset(seed=seed)
    sim = env.unwrapped.sim

    def stand_still():  # a masked-out action is a no-op that costs invalid_action_time
        *_, info = env.step(int(np.flatnonzero(~env.unwrapped.action_masks())[0]))
        assert not info["action_valid"]
        return info

    info = stand_still()
    assert sim.faults.kidnapped_at and info["localization_error_m"] > 0.5
    carried_to = sim.world.robot_pose(sim.team)
    for _ in range(5):
        info = stand_still()
    assert sim.world.robot_pose(sim.team).distance_to(carried_to) < 0.01  # it did not drive
    assert info["localization_error_m"] < 0.05


def test_fault_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="faults.lidar.beam_dropout"):
        gym.make("EurobotMissionFast-v0", config={"faults": {"lidar": {"beam_dropout": 1.5}}})
    with pytest.raises(ConfigError, match="faults.opponent.behaviour"):
        gym.make("EurobotMissionFast-v0", config={"faults": {"opponent": {"behaviour": "sneaky"}}})
    with pytest.raises(ConfigError, match="max_distance"):
        KidnapFaults(min_distance=1.0, max_distance=0.5)


@pytest.mark.parametrize("faults", [
    {"lidar": {"extra_noise_sigma": 0.05, "beam_dropout": 0.5, "scan_loss": 0.3, "spurious": 0.1}},
    {"odometry": {"slip_burst_rate": 1.0, "scale_error": 0.1}},
    {"opponent": {"behaviour": "ram"}},
    {"opponent": {"behaviour": "block"}},
])
def test_faulty_episodes_run_and_stay_finite(faults):
    env = gym.make("EurobotMission-v0", config={"faults": faults})
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(6):
        mask = env.unwrapped.action_masks()
        obs, r, term, trunc, info = env.step(int(rng.choice(np.flatnonzero(mask))))
        assert np.all(np.isfinite(obs)) and math.isfinite(r) and math.isfinite(info["localization_error_m"])
        if term or trunc:
            break


def test_faults_are_seeded():
    cfg = {"faults": {"lidar": {"beam_dropout": 0.3, "spurious": 0.05}, "camera": {"false_positive_rate": 0.5}}}

    def run():
        env = gym.make("EurobotMission-v0", config=cfg)
        obs, _ = env.reset(seed=9)
        out = [obs]
        for _ in range(3):
            obs, *_ = env.step(env.unwrapped.actions.scan)
            out.append(obs)
        return np.stack(out)

    assert np.array_equal(run(), run())
