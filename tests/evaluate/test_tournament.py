"""The tournament's ratings and pair table on hand-made results; one tiny tournament end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from evaluate.tournament import bradley_terry, main, pairings, summarise


def test_two_players_rating_gap_is_the_log_odds_of_their_smoothed_wins():
    # A beat B 3 times in 4: with half a win added each way, odds 3.5 : 1.5
    r = bradley_terry(np.array([[0.0, 3.0], [1.0, 0.0]]))
    assert r.mean() == pytest.approx(1500.0)
    assert r[0] - r[1] == pytest.approx(400 * math.log10(3.5 / 1.5), abs=1e-6)


def test_ratings_order_a_transitive_round_robin_and_stay_finite_for_an_unbeaten_player():
    wins = np.array([[0, 10, 10], [0, 0, 7], [0, 3, 0]], dtype=float)
    r = bradley_terry(wins)
    assert r[0] > r[1] > r[2] and np.all(np.isfinite(r))


def test_pairings_cover_each_pair_once_in_both_colours():
    assert pairings(["a", "b", "c"]) == [("a", "b", "blue"), ("a", "b", "yellow"), ("a", "c", "blue"),
                                         ("a", "c", "yellow"), ("b", "c", "blue"), ("b", "c", "yellow")]


def test_summary_pools_both_colours_and_counts_draws_half():
    matches = {("greedy", "heuristic", "blue"): {1: (10.0, 20.0), 2: (30.0, 30.0)},
               ("greedy", "heuristic", "yellow"): {1: (5.0, 25.0), 2: (40.0, 20.0)}}
    s = summarise(["greedy", "heuristic"], matches, n_resamples=200)
    (pair,) = s["pairs"]
    assert pair["matches"] == 4
    assert pair["mean_difference"] == pytest.approx((-10 + 0 - 20 + 20) / 4)
    assert pair["a_win_rate"] == pytest.approx(1.5 / 4)
    ratings = {r["policy"]: r for r in s["ratings"]}
    assert ratings["heuristic"]["rating"] > ratings["greedy"]["rating"]
    lo, hi = ratings["greedy"]["rating_ci"]
    assert lo <= ratings["greedy"]["rating"] <= hi


def test_a_tiny_tournament_runs_resumes_and_refuses_another_policy_list(tmp_path, capsys):
    out = tmp_path / "t"
    argv = ["--policies", "greedy", "random", "--env", "EurobotMissionFast-v0", "--episodes", "1", "--seed", "5",
            "--out", str(out), "--workers", "1", "--no-progress", "--bootstrap", "100"]
    assert main(argv) == 0
    record = json.loads((out / "tournament.json").read_text())
    assert [p["matches"] for p in record["pairs"]] == [2]
    assert {r["policy"] for r in record["ratings"]} == {"greedy", "random"}
    assert len(list((out / "runs").iterdir())) == 2
    assert main(argv + ["--resume"]) == 0  # every run complete: nothing played again
    assert main(argv) == 2  # a folder with files needs --resume or --overwrite
    bad = ["--policies", "greedy", "heuristic"] + argv[3:] + ["--resume"]
    assert main(bad) == 2
    assert "policies" in capsys.readouterr().err


def test_a_policy_built_for_one_colour_is_not_reused_for_the_other():
    """evaluate builds each policy once per process and env config: the heuristic of a blue run must
    not play a later yellow run in the same process (a tournament on one worker)."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    from eurobot_gym.rules import Team
    from evaluate.runner import _policy_for

    blue = gym.make("EurobotMissionFast-v0")
    yellow = gym.make("EurobotMissionFast-v0", config={"world": {"team": "yellow"}})
    first = _policy_for("heuristic", blue, 0)
    assert first.team == Team.BLUE
    assert _policy_for("heuristic", yellow, 0).team == Team.YELLOW
    assert _policy_for("heuristic", blue, 1) is first  # still built once for the same config
    blue.close()
    yellow.close()


def test_a_run_on_one_worker_plays_as_it_does_alone(tmp_path):
    """The yellow run of a one-worker tournament (after the blue run in the same process) gives the
    episodes an evaluate run of that pairing alone gives."""
    from evaluate.cli import main as evaluate_main
    from evaluate.runner import _POLICY_CACHE

    out = tmp_path / "t"
    assert main(["--policies", "heuristic", "greedy", "--env", "EurobotMissionFast-v0", "--episodes", "1",
                 "--seed", "7000", "--out", str(out), "--workers", "1", "--no-progress", "--bootstrap", "100"]) == 0
    in_tournament = (out / "runs" / "heuristic__vs__greedy__yellow" / "episodes.csv").read_text().splitlines()
    _POLICY_CACHE.clear()
    cfg = tmp_path / "yellow.yaml"
    cfg.write_text("world:\n  team: yellow\n")
    alone = tmp_path / "alone"
    assert evaluate_main(["--policies", "heuristic", "--opponent", "greedy", "--config", str(cfg),
                          "--env", "EurobotMissionFast-v0", "--episodes", "1", "--seed", "7000", "--out", str(alone),
                          "--workers", "1", "--no-progress", "--bootstrap", "100"]) == 0
    alone_rows = (alone / "episodes.csv").read_text().splitlines()
    header = in_tournament[0].split(",")
    keep = [header.index(k) for k in ("seed", "score", "opponent_score", "decisions", "crates_delivered")]
    assert [[r.split(",")[k] for k in keep] for r in in_tournament[1:]] == \
        [[r.split(",")[k] for k in keep] for r in alone_rows[1:]]
