"""The strategy bound: a search on the seed's true start, its plan checked step by step, and evaluate's column."""

import math

import numpy as np
import pytest

from eurobot_gym import rules
from eurobot_gym.rules import POINTS
from evaluate.bound import BoundResult, bound_for_seed, bound_of_table, main, truth_table
from policies.search import CrateSpot, OptionTimes, PantrySpot, StepKind, Table, delivery_gain


@pytest.fixture(scope="module")
def seed0() -> BoundResult:
    return bound_for_seed(0)


def replay(plan, table: Table, times: OptionTimes) -> int:
    """The plan's points by the rules, recounted step by step; checks the gripper and the clock."""
    carried, points, fetched = table.carried, 0, set()
    ours = {p.id: 0 for p in table.pantries}
    t = 0.0
    for step in plan.steps:
        assert step.start_s == pytest.approx(t) and step.end_s > step.start_s
        t = step.end_s
        if step.kind is StepKind.FETCH:
            assert step.target not in fetched
            fetched.add(step.target)
            carried += 1
            assert carried <= table.capacity
        elif step.kind is StepKind.DELIVER:
            assert carried > 0 and ours[step.target] < 4
            points += delivery_gain(ours[step.target], 0)
            ours[step.target] += 1
            carried -= 1
        elif step.kind is StepKind.NEST:
            assert carried > 0
            points += POINTS.crate_in_nest
            carried -= 1
        else:
            assert step is plan.steps[-1]
            points += POINTS.robot_fully_in_nest
        assert step.points == points
    assert t <= table.time_left
    return points


def test_the_bound_of_a_seed_is_a_feasible_plan_that_scores_what_it_says(seed0):
    import gymnasium as gym

    env = gym.make("EurobotMission-v0")
    env.reset(seed=0)
    table = truth_table(env.unwrapped.sim)
    env.close()
    assert len(table.crates) == 32 and len(table.pantries) == 10 and table.time_left == 100.0
    assert rules.NESTS[rules.Team.BLUE].contains(*table.robot)
    assert seed0.score == replay(seed0.plan, table, OptionTimes.load())
    # with no opponent every pantry is ours for the first crate: all ten won, and the robot parks
    delivered = [s.target for s in seed0.plan.steps if s.kind is StepKind.DELIVER]
    assert set(delivered) == set(range(10))
    assert seed0.plan.steps[-1].kind is StepKind.PARK
    assert seed0.predicted_time_s <= 100.0
    assert 110 <= seed0.score <= 150  # 80 for the majorities, 10 for parking, some 3s


def test_a_hand_table_bound_is_its_hand_optimum():
    # one pantry at the robot, one crate 1 m off, the nest out of reach: fetch the crate (the drive is 1 m,
    # stopping 0.215 m short), deliver it from 0.785 m: 8 points
    times = OptionTimes.load()
    table = Table((0.0, 0.0), 20.0, (CrateSpot(1, 1.0, 0.0),), (PantrySpot(0, 0.0, 0.0),), (100.0, 100.0))
    plan = bound_of_table(table, times)
    assert plan.points == 8 and [s.kind for s in plan.steps] == [StepKind.FETCH, StepKind.DELIVER]
    assert plan.time_s == pytest.approx(times.fetch(1.0) + times.deliver(0.785), abs=1e-6)
    # too little time for both options: nothing
    short = Table((0.0, 0.0), 0.99 * plan.time_s, table.crates, table.pantries, table.nest)
    assert bound_of_table(short, times).points == 0


def test_the_bound_follows_the_truth():
    # the same table with the crate moved farther: the same points, later
    near = Table((0.0, 0.0), 30.0, (CrateSpot(1, 1.0, 0.0),), (PantrySpot(0, 0.0, 0.0),), (100.0, 100.0))
    far = Table((0.0, 0.0), 30.0, (CrateSpot(1, 2.0, 0.0),), (PantrySpot(0, 0.0, 0.0),), (100.0, 100.0))
    assert bound_of_table(near).points == bound_of_table(far).points == 8
    assert bound_of_table(near).time_s < bound_of_table(far).time_s


def test_the_command_line_prints_each_seed_and_the_mean(capsys, seed0):
    assert main(["--seeds", "0", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"seed 0: bound {seed0.score} points")
    assert out[1].startswith("seed 1: bound")
    assert out[2].startswith(f"mean bound over seeds 0..1 (EurobotMission-v0): {seed0.score:.1f} points")


def test_evaluate_reports_the_bound_and_each_policys_share():
    from evaluate.cli import bound_note, summarise

    rows = [{"policy": p, "seed": s, "score": score, "bound": 120.0, "won": True, "draw": False,
             "crates_delivered": 1.0, "pantries_majority": 1.0, "in_nest": True, "invalid_options": 0.0,
             "failed_options": 0.0, "collisions": 0.0, "mean_localization_error_m": 0.0, "decisions": 1.0}
            for p, s, score in [("a", 1, 60.0), ("a", 2, 90.0), ("b", 1, 120.0), ("b", 2, 108.0)]]
    table, _, stats = summarise(rows, ["a", "b"], 100, 0)
    assert stats["a"]["share_of_bound"] == pytest.approx(75 / 120)
    assert stats["b"]["share_of_bound"] == pytest.approx(114 / 120)
    assert stats["a"]["bound"] == 120.0
    assert bound_note(table).endswith("mean 120.0; share of bound: a 62%, b 95%")


def test_an_evaluated_episode_has_the_seeds_bound(seed0):
    from evaluate.runner import RESULT_FIELDS, EpisodeSpec, run_episode

    row, _ = run_episode(EpisodeSpec("greedy", 0, "EurobotMissionFast-v0"))
    assert "bound" in RESULT_FIELDS and set(RESULT_FIELDS) == set(row)
    assert row["bound"] == seed0.score  # the fast variant starts from the same table
    assert not math.isnan(float(np.float64(row["bound"])))
