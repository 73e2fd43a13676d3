"""python -m evaluate.rosbag: input errors are one line and exit code 2; an MCAP bag replays."""

import pytest

from evaluate.rosbag import main, record_episode


def test_an_existing_output_folder_is_refused(tmp_path, capsys):
    assert main(["--out", str(tmp_path)]) == 2
    assert "exists already" in capsys.readouterr().err


def test_an_unknown_env_is_refused(tmp_path, capsys):
    assert main(["--env", "Nope-v0", "--out", str(tmp_path / "bag")]) == 2
    assert "not a Eurobot env" in capsys.readouterr().err
    assert not (tmp_path / "bag").exists()


def test_an_mcap_bag_of_a_short_match_reads_back(tmp_path):
    pytest.importorskip("rosbags")
    from nav_core.logs import read_log

    out = tmp_path / "bag"
    summary = record_episode("greedy", "EurobotMission-v0", 7, out, storage="mcap", config={"max_steps": 2})
    assert any(p.suffix == ".mcap" for p in out.iterdir())
    log = read_log(out)
    assert len(log) == summary["messages"]["/scan"]
    assert all(b.stamp > a.stamp for a, b in zip(log.scans, log.scans[1:]))


def test_the_fast_variant_has_poses_but_no_scans(tmp_path):
    pytest.importorskip("rosbags")
    summary = record_episode("greedy", "EurobotMissionFast-v0", 7, tmp_path / "bag", config={"max_steps": 2})
    counts = summary["messages"]
    assert counts["/scan"] == 0 and counts["/tf_static"] == 0  # the fast variant takes no scans
    assert abs(counts["/amcl_pose"] - counts["/odom"] / 2) <= 1  # still at the LiDAR's 10 Hz


def test_a_bad_opponent_or_policy_is_refused_before_anything_is_written(tmp_path, capsys):
    pytest.importorskip("rosbags")
    out = tmp_path / "bag"
    assert main(["--opponent", "ppo:no_such_model", "--out", str(out)]) == 2
    assert "--opponent ppo:no_such_model" in capsys.readouterr().err
    assert main(["--policy", "nope", "--out", str(out)]) == 2
    assert "--policy nope" in capsys.readouterr().err
    assert not out.exists()


def test_a_policy_opponent_plays_the_match_evaluate_plays(tmp_path):
    """The bag's match is evaluate's episode, move for move, with any opponent spec."""
    pytest.importorskip("rosbags")
    from evaluate.runner import EpisodeSpec, run_episode

    config = {"max_steps": 3}
    summary = record_episode("greedy", "EurobotMissionFast-v0", 11, tmp_path / "bag", opponent="heuristic",
                             config=config)
    row, _ = run_episode(EpisodeSpec("greedy", 11, "EurobotMissionFast-v0", {**config, "opponent": "heuristic"}))
    assert (summary["score"], summary["opponent_score"], summary["decisions"]) == (
        row["score"], row["opponent_score"], row["decisions"])
    assert summary["sim_time_s"] == row["sim_time_s"]
