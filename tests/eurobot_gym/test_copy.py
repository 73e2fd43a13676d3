"""A copy of an env (copy.deepcopy or pickle), at reset or mid-episode, steps on bit for bit as the
original does with the same actions: observations, rewards, infos, final scores, frames."""

import copy
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401  (registers the envs)
from eurobot_gym.messages import CrateManipulation, ManipulationCommand
from eurobot_gym.rules import Team
from eurobot_gym.world.physics import TableWorld
from nav_core.geometry import Twist2D


def first_valid(env):
    return int(np.flatnonzero(env.action_masks())[0])


def play_to_end(env, max_steps=400):
    """Step with the first valid action until the episode ends: the actions, observations, rewards,
    flags, infos and option frames of every step."""
    out = []
    for _ in range(max_steps):
        a = first_valid(env)
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((a, obs, reward, terminated, truncated, info, list(env.option_frames)))
        if terminated or truncated:
            break
    return out


def assert_same_steps(a, b, to_end=True):
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b)):
        assert x[0] == y[0], k
        assert x[1].dtype == y[1].dtype and np.array_equal(x[1], y[1]), (k, np.max(np.abs(x[1] - y[1])))
        assert x[2:5] == y[2:5], k
        assert x[5].keys() == y[5].keys(), k
        for key in x[5]:
            if isinstance(x[5][key], np.ndarray):
                assert np.array_equal(x[5][key], y[5][key]), (k, key)
            else:
                assert x[5][key] == y[5][key], (k, key)
        assert len(x[6]) == len(y[6]) and all(np.array_equal(f, g) for f, g in zip(x[6], y[6])), k
    if to_end:
        assert a[-1][3] or a[-1][4]
        assert (a[-1][5]["score"], a[-1][5]["opponent_score"]) == (b[-1][5]["score"], b[-1][5]["opponent_score"])


def pickled(env):
    return pickle.loads(pickle.dumps(env))


ENV_IDS = ["EurobotMissionFast-v0", "EurobotMission-v0"]


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("seed", [1, 4, 7])
def test_a_copy_mid_episode_steps_on_bit_for_bit(env_id, seed):
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed)
    while env.sim.world.time < 50.0:  # half the match: picks, places, pushed and sleeping crates
        env.step(first_valid(env))
    assert env.sim.stats.options >= 3
    deep, unpickled = copy.deepcopy(env), pickled(env)
    original = play_to_end(env)
    assert_same_steps(original, play_to_end(deep))
    assert_same_steps(original, play_to_end(unpickled))


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_copy_at_reset_plays_the_same_episode(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=1)
    deep, unpickled = copy.deepcopy(env), pickled(env)
    original = play_to_end(env)
    assert_same_steps(original, play_to_end(deep))
    assert_same_steps(original, play_to_end(unpickled))


def test_a_copy_of_a_copy_and_rendered_frames():
    env = gym.make("EurobotMissionFast-v0", render_mode="rgb_array", config={"render_px_per_m": 40}).unwrapped
    env.reset(seed=4)
    for _ in range(2):
        env.step(first_valid(env))
    first = copy.deepcopy(env)
    first.step(first_valid(first))
    env.step(first_valid(env))
    second = pickled(first)  # a copy of a copy, one step into its own life
    assert len(second.option_frames) == len(env.option_frames) > 0
    assert all(np.array_equal(f, g) for f, g in zip(env.option_frames, second.option_frames))
    assert np.array_equal(second.render(), env.render())
    original = play_to_end(env, max_steps=4)
    assert_same_steps(original, play_to_end(first, max_steps=4), to_end=False)
    assert_same_steps(original, play_to_end(second, max_steps=4), to_end=False)


def test_a_copy_through_the_registered_wrappers_and_with_faults():
    config = {"faults": {"kidnap": {"times": [12.0]}, "lidar": {"beam_dropout": 0.3}}}
    env = gym.make("EurobotMission-v0", config=config)
    env.reset(seed=5)
    for _ in range(3):
        env.step(first_valid(env.unwrapped))
    clone = copy.deepcopy(env)  # the wrappers gym.make adds, copied with the env
    assert clone.unwrapped is not env.unwrapped
    for _ in range(3):
        a = first_valid(env.unwrapped)
        ra, rb = env.step(a), clone.step(a)
        assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]


def test_a_world_copy_is_exact_and_says_when_it_cannot_be():
    """TableWorld alone: pymunk's copy of the space would lose the joints' impulses and the sleeping
    crates; the world replays its inputs instead, and warns when it was changed behind them."""
    def drive(w, k):
        w.set_command(Team.BLUE, Twist2D(0.6 if k < 30 else -0.2, 0.7 * math.sin(0.2 * k)))
        w.set_command(Team.YELLOW, Twist2D(0.5, -0.4))
        w.step(0.05)

    w = TableWorld(rng=np.random.default_rng(3))
    for k in range(25):
        drive(w, k)
    ids, xy, _ = w.crate_positions()
    p = w.robot_pose(Team.BLUE)
    w.manipulate(Team.BLUE, CrateManipulation(int(ids[np.argmin(np.hypot(*(xy - (p.x, p.y)).T))]),
                                              ManipulationCommand.PICK))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        clones = [copy.deepcopy(w), pickled(w), copy.copy(w)]
    assert any(b.is_sleeping for b in w._crate_bodies.values())
    for clone in clones:
        assert [b.is_sleeping for b in clone._crate_bodies.values()] == [b.is_sleeping for b in w._crate_bodies.values()]
    for k in range(25, 60):
        for x in (w, *clones):
            drive(x, k)
        for clone in clones:
            assert clone.robot_pose(Team.BLUE) == w.robot_pose(Team.BLUE)
            ids, xy, _ = clone.crate_positions()
            assert np.array_equal(xy, w.crate_positions()[1])
            assert np.array_equal(xy, np.reshape([tuple(clone._crate_bodies[int(i)].position) for i in ids], (-1, 2)))
    assert all(c.contact_log == w.contact_log and c.carried(Team.BLUE) == w.carried(Team.BLUE) for c in clones)
    w._robots[Team.BLUE].body.position = (1.0, 1.0)  # behind the world's back
    with pytest.warns(RuntimeWarning, match="differs from the original"):
        pickled(w)
