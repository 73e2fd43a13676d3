"""bench_faults's command line: one fault-free match, its figures written as evaluate.benchmark reads them."""

import json
import subprocess
import sys
from pathlib import Path

from benchmarks.support.run_figures import figures_from_json

ROOT = Path(__file__).resolve().parents[2]


def test_json_holds_the_figures_the_table_prints(tmp_path):
    out = tmp_path / "sub" / "faults.json"
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_faults", "--episodes", "1", "--workers", "1",
         "--policies", "greedy", "--sensors", "default", "--only", "none", "--seed", "2100", "--json", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=True)
    figures = figures_from_json(json.loads(out.read_text(encoding="utf-8")))
    by_name = {f.name: f for f in figures}
    score = by_name["default LiDAR, greedy, none: mean score over 1 seeds"]
    assert score.unit == "points" and 0 <= score.value <= 200
    assert by_name["default LiDAR, greedy: crashes + NaN over 1 conditions"].value == 0
    # the printed table and the file agree
    assert f"| {score.name} | {score.value:.4g} points |" in done.stdout
    assert f"figures: {out}" in done.stdout
    assert "1 seeds from 2100 per condition" in done.stdout  # --seed: the first seed


def test_the_contact_watch_counts_the_periods_the_robots_touch():
    """A ramming opponent on the fast variant: the watch sees every control period, the robots in
    contact in some of them, and by a wall only while in contact; without a fault, no contact."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    from benchmarks.bench_faults import _watch_contact

    for faults, touches in (({"opponent": {"behaviour": "ram"}}, True), ({}, False)):
        env = gym.make("EurobotMissionFast-v0", config={"faults": faults})
        env.reset(seed=2001)
        counts = _watch_contact(env.unwrapped.sim)
        lay = env.unwrapped.actions
        done = False
        while not done:  # scan in place: the rammer comes to the robot; without it, nothing does
            _, _, term, trunc, _ = env.step(lay.scan)
            done = term or trunc
        periods, touching, by_wall, in_nest = counts
        assert periods == round(100.0 / env.unwrapped.sim.config.executor.control_period)
        # the robot scans in its nest, its centre 0.15 m from the border: every touch is by a wall, in a nest
        assert (touching > 0) is touches and by_wall == touching and in_nest == touching


def test_the_contact_watch_counts_no_wall_nearer_than_the_robot_is(monkeypatch):
    """The same ramming match, a wall counted only within 5 cm of the robot's centre: the robots
    still touch, none of it by a wall."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import benchmarks.bench_faults as bench

    monkeypatch.setattr(bench, "WALL_NEAR", 0.05)
    env = gym.make("EurobotMissionFast-v0", config={"faults": {"opponent": {"behaviour": "ram"}}})
    env.reset(seed=2001)
    counts = bench._watch_contact(env.unwrapped.sim)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(env.unwrapped.actions.scan)
        done = term or trunc
    assert counts[1] > 0 and counts[2] == 0 and counts[3] == counts[1]  # still in its nest
