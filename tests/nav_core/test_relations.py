"""Relation-based SLAM accuracy: the metric is frame-free, sees a bent trajectory, and samples both
local pairs and revisits from a reference."""

import math

import numpy as np
import pytest

from nav_core.relations import Relations, relation_errors, relative_poses, sample_relations


def square_loop(laps: int = 2, side: int = 20, step: float = 0.5) -> np.ndarray:
    """A robot driving ``laps`` times round a square of ``side`` steps of ``step`` m, turning at the corners."""
    poses, x, y, th = [], 0.0, 0.0, 0.0
    for _ in range(laps * 4):
        for _ in range(side):
            poses.append((x, y, th))
            x += step * math.cos(th)
            y += step * math.sin(th)
        th = math.remainder(th + math.pi / 2, 2 * math.pi)
    return np.array(poses)


def test_relative_poses_are_the_second_pose_in_the_first_frame():
    poses = np.array([[1.0, 2.0, math.pi / 2], [1.0, 3.0, math.pi]])
    d = relative_poses(poses, np.array([0]), np.array([1]))
    assert d[0] == pytest.approx([1.0, 0.0, math.pi / 2])


def test_a_trajectory_moved_as_a_whole_has_no_relation_error():
    ref = square_loop()
    rel = sample_relations(ref, seed=1)
    c, s = math.cos(0.7), math.sin(0.7)
    moved = np.column_stack((3 + c * ref[:, 0] - s * ref[:, 1], -2 + s * ref[:, 0] + c * ref[:, 1], ref[:, 2] + 0.7))
    e = relation_errors(moved, ref, rel)
    assert e.translation.max() < 1e-9 and e.rotation.max() < 1e-9


def test_a_heading_drift_shows_in_the_revisits_more_than_locally():
    ref = square_loop()
    rel = sample_relations(ref, seed=1)
    assert rel.revisit.any() and (~rel.revisit).any()
    # the same steps, each turned 0.2 degrees more: the second lap lies beside the first
    steps = relative_poses(ref, np.arange(len(ref) - 1), np.arange(1, len(ref)))
    est = [ref[0]]
    for dx, dy, dth in steps:
        x, y, th = est[-1]
        est.append((x + math.cos(th) * dx - math.sin(th) * dy, y + math.sin(th) * dx + math.cos(th) * dy,
                    th + dth + math.radians(0.2)))
    e = relation_errors(np.array(est), ref, rel)
    local, revisit = e.mean("local")[0], e.mean("revisit")[0]
    assert revisit > 10 * local > 0
    assert e.mean()[0] == pytest.approx(np.mean(e.translation))


def test_revisits_are_close_pairs_far_apart_in_driving():
    ref = square_loop()
    rel = sample_relations(ref, seed=3, revisit_distance=0.3, revisit_min_travel=15.0)
    i, j = rel.i[rel.revisit], rel.j[rel.revisit]
    assert len(i) > 0
    assert np.all(np.hypot(*(ref[i, :2] - ref[j, :2]).T) <= 0.3)
    assert np.all((j - i) * 0.5 >= 15.0)
    li, lj = rel.i[~rel.revisit], rel.j[~rel.revisit]
    assert np.all((lj > li) & (lj - li < 10))
    again = sample_relations(ref, seed=3, revisit_distance=0.3, revisit_min_travel=15.0)
    assert np.array_equal(again.i, rel.i) and np.array_equal(again.j, rel.j)


def test_bad_input_is_refused():
    ref = square_loop()
    rel = Relations(np.array([0]), np.array([1]), np.array([False]))
    with pytest.raises(ValueError, match="N, 3"):
        relation_errors(ref[:, :2], ref, rel)
    bad = ref.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        relation_errors(bad, ref, rel)
    with pytest.raises(ValueError, match="local_max_gap"):
        sample_relations(ref, local_max_gap=1)


def test_relation_benchmark_runs_the_noise_seeds_from_first_seed(capsys):
    from benchmarks import bench_slam_log as bench

    bench.main(["--logs", "aces", "--methods", "odometry", "--seeds", "2", "--first-seed", "4", "--max-scans", "40"])
    out = capsys.readouterr().out
    assert "noise seeds [4, 5]" in out
    # each seed's odometry is its own: seeds 4 and 5 are not seeds 0 and 1
    ref = np.zeros((5, 3))
    ref[:, 0] = np.arange(5.0)
    noise = bench.OdometryNoise()
    assert not np.array_equal(noise.corrupt(ref, 4), noise.corrupt(ref, 0))
    assert np.array_equal(noise.corrupt(ref, 4), noise.corrupt(ref, 4))
    for argv, key in ((["--first-seed", "-1"], "--first-seed"), (["--seeds", "0"], "--seeds")):
        with pytest.raises(SystemExit):
            bench.main(argv)
        assert key in capsys.readouterr().err
