"""Log replay: a log the project did not write (the Intel Research Lab, CARMEN) through SLAM and
the particle filter, the map's geometry taken from the data, trajectory files and the command line."""

import math
from pathlib import Path

import numpy as np
import pytest

from nav_core.config import ConfigError
from nav_core.geometry import Pose2D
from nav_core.logs import LogScan, SensorLog, read_log
from nav_core.map_io import load_map
from nav_core.replay import (amcl_config_for, main, map_fractions, read_trajectory, replay_amcl, replay_slam,
                             slam_config_for, write_trajectory)

INTEL = Path(__file__).parent / "data" / "intel-lab-corrected-flaser.log.gz"
N_SCANS = 300  # the first 300 scans: 183 m of driving through the lab's corridors


def drifted(log: SensorLog, n: int, scale: float = 1.01, yaw_per_m: float = math.radians(0.25)) -> SensorLog:
    """The first ``n`` scans with their odometry drifted: every increment 1 % long and 0.25 degrees
    of heading lost per metre, compounding (the log's own odometry is GMapping's corrected poses)."""
    out = []
    pose = prev = log.scans[0].odom
    for s in log.scans[:n]:
        inc = s.odom.relative_to(prev)
        pose = pose.compose(Pose2D(inc.x * scale, inc.y * scale, inc.theta + yaw_per_m * math.hypot(inc.x, inc.y)))
        prev = s.odom
        out.append(LogScan(s.stamp, pose, s.scan))
    return SensorLog(out, log.source, log.format, list(log.notes))


@pytest.fixture(scope="module")
def intel():
    return read_log(INTEL)


@pytest.fixture(scope="module")
def intel_slam(intel):
    log = drifted(intel, N_SCANS)
    config = slam_config_for(log)
    return log, config, replay_slam(log, config)


def test_the_intel_log_reads_as_its_readme_says(intel):
    assert len(intel) == 910
    assert intel.range_max() == 81.83
    assert len(intel.scans[0].scan) == 180
    assert intel.travelled() == pytest.approx(499.5, abs=0.5)


def test_slam_pulls_a_drifted_odometry_back_to_the_corrected_poses(intel, intel_slam):
    log, _, result = intel_slam
    truth = np.array([(s.odom.x, s.odom.y) for s in intel.scans[:N_SCANS]])
    odometry = log.odometry_xy()
    slam_error = np.hypot(*(result.trajectory[:, 1:3] - truth).T)
    odo_error = np.hypot(*(odometry - truth).T)
    assert np.sqrt(np.mean(odo_error**2)) > 4.0  # the drift is metres by the end of the loop
    assert np.sqrt(np.mean(slam_error**2)) < 0.5  # measured 0.31 m
    assert slam_error.max() < 1.0  # measured 0.64 m
    assert result.matched >= 0.9 * N_SCANS


def test_the_slam_map_has_the_lab_in_it(intel_slam):
    _, config, result = intel_slam
    grid = result.grid
    assert grid.info.resolution == 0.05
    # the map spans the odometry extent plus the LiDAR's reach (from the data), not the 3 x 2 m table
    w, h = grid.info.size_m
    assert 40 < w < 60 and 40 < h < 60
    shares = map_fractions(grid)
    assert 0.03 < shares["free"] < 0.3  # measured 0.09: the corridors seen so far
    assert 0.002 < shares["occupied"] < 0.03
    assert shares["occupied"] < shares["free"] / 3
    # the lab's corridors: the free cells lie within the corrected trajectory's box plus the reach
    ys, xs = np.nonzero(grid.free_mask())
    cx, cy = grid.info.grid_to_world_array(np.column_stack((xs, ys))).T
    assert np.quantile(cx, 0.99) - np.quantile(cx, 0.01) < 35


def test_amcl_localizes_the_log_on_the_map_slam_wrote(tmp_path, intel_slam):
    log, config, result = intel_slam
    from nav_core import map_io

    map_io.save_map(result.grid, tmp_path / "map.yaml", occupied_thresh=config.occupied_threshold / 100.0)
    grid = load_map(tmp_path / "map.yaml")
    amcl = replay_amcl(log, grid, amcl_config_for(grid), seed=0)
    gap = np.hypot(*(amcl.trajectory[:, 1:3] - result.trajectory[:, 1:3]).T)
    assert np.median(gap) < 0.1  # measured 0.04 m
    assert np.quantile(gap, 0.95) < 0.3  # measured 0.15 m
    odo_gap = np.hypot(*(log.odometry_xy() - result.trajectory[:, 1:3]).T)
    assert np.median(gap) < 0.1 * np.median(odo_gap)


def test_a_map_too_large_for_its_resolution_is_refused(intel):
    with pytest.raises(ConfigError, match="resolution"):
        slam_config_for(intel, resolution=0.01)


@pytest.mark.parametrize("fmt", ["tum", "csv"])
def test_trajectory_files_round_trip(tmp_path, fmt):
    traj = np.array([[0.5, 1.0, 2.0, 0.3], [1.5, -1.0, 0.25, -3.0]])
    path = write_trajectory(tmp_path / f"t.{fmt}", traj, fmt)
    assert np.allclose(read_trajectory(path), traj, atol=1e-6)
    if fmt == "tum":
        assert path.read_text().splitlines()[1].split()[3] == "0"  # z


def test_the_command_line_writes_map_trajectory_and_summary(tmp_path):
    import json

    out = tmp_path / "slam"
    assert main([str(INTEL), "--slam", "--max-scans", "60", "--out", str(out)]) == 0
    grid = load_map(out / "map.yaml")
    summary = json.loads((out / "replay.json").read_text())
    assert summary["scans"] == 60 and summary["map_cells"] == [grid.info.width, grid.info.height]
    assert len(read_trajectory(out / "trajectory.tum")) == 60
    out2 = tmp_path / "amcl"
    assert main([str(INTEL), "--amcl", str(out / "map.yaml"), "--max-scans", "60", "--format", "csv",
                 "--out", str(out2)]) == 0
    amcl = read_trajectory(out2 / "trajectory.csv")
    slam = read_trajectory(out / "trajectory.tum")
    assert np.median(np.hypot(*(amcl[:, 1:3] - slam[:, 1:3]).T)) < 0.1


def test_the_command_line_says_what_is_wrong(tmp_path, capsys):
    assert main([str(tmp_path / "missing.log"), "--slam", "--out", str(tmp_path)]) == 2
    assert "no such log file" in capsys.readouterr().err
