"""benchmarks.ramming_ceiling: the oracle moves the robot it names, only when its trigger holds."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest

import eurobot_gym  # noqa: F401
from benchmarks import ramming_ceiling as rc


def _match(condition: str, seed: int = 2001):
    """The ramming match (fast variant), our robot scanning in place throughout, with the oracle:
    (sim, teleports of each robot, the least centre distance after any period)."""
    env = gym.make("EurobotMissionFast-v0", config={"faults": {"opponent": {"behaviour": "ram"}}})
    env.reset(seed=seed)
    sim = env.unwrapped.sim
    world, team = sim.world, sim.team
    moves = {team: 0, team.opponent: 0}
    original = world.teleport

    def counted(who, pose):
        moves[who] += 1
        original(who, pose)

    world.teleport = counted
    rc._oracle(sim, condition)
    least = [math.inf]

    def watch(_messages):
        a, b = world.robot_pose(team), world.robot_pose(team.opponent)
        least[0] = min(least[0], math.hypot(a.x - b.x, a.y - b.y))

    sim.tick_observers.append(watch)  # after the oracle's: what the next period starts from
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(env.unwrapped.actions.scan)
        done = term or trunc
    return sim, moves, least[0]


@pytest.mark.parametrize("condition", ["robot within 0.6 m", "rammer within 0.6 m"])
def test_a_within_oracle_keeps_the_robots_apart(condition):
    sim, moves, least = _match(condition)
    mover = sim.team if condition.startswith("robot") else sim.team.opponent
    assert moves[mover] > 0 and moves[mover.opponent] == 0
    assert least > rc.NEAR - 0.1  # a period's approach at most, never a touch


def test_a_contact_oracle_acts_only_on_contact_and_later_after_a_hold():
    sim, at_once, _ = _match("robot at contact")
    _, held, _ = _match("robot after 1 s")
    team = sim.team
    assert at_once[team.opponent] == 0 == held[team.opponent]
    assert 0 < held[team] < at_once[team]  # the hold lets fewer contacts through to a move


def test_the_tool_prints_every_condition(capsys):
    assert rc.main(["--seeds", "1", "--policies", "greedy", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    for condition in ("fault-free", *rc.CONDITIONS):
        assert f"| greedy | {condition} |" in out
    for bad in (["--seeds", "0"], ["--first", "-1"], ["--workers", "0"]):
        with pytest.raises(SystemExit):
            rc.main(bad)
    err = capsys.readouterr().err
    assert "--seeds must be" in err and "--first must be" in err and "--workers must be" in err
