import math
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from eurobot_gym.rules import Team
from eurobot_gym.spaces import ActionLayout, ObservationLayout
from eurobot_gym.world_model import CrateBelief, PantryBelief, WorldModel
from policies import GreedyTaskManager, HeuristicPolicy, PolicyLoadError, RandomPolicy

LAYOUT = ObservationLayout(32, 4)
ACTIONS = ActionLayout(32)


def observation(pose=(1.5, 1.0, 0.0), crates=(), pantries=(), carried=0, time_left=80.0, opponent=None, steal=False):
    """An observation from a hand-built belief: crates as (x, y, colour, collected), pantries as (id, ours, theirs)."""
    wm = WorldModel(Team.BLUE, steal_from_pantries=steal)
    for i, (x, y, colour, collected) in enumerate(crates):
        wm.crates.append(CrateBelief(i + 1, x, y, colour, collected))
    from eurobot_gym import rules

    for pid, ours, theirs in pantries:
        cx, cy = rules.PANTRIES[pid].centre
        p = PantryBelief(pid, cx, cy, seen_ours=ours, seen_theirs=theirs)
        wm.pantries[pid] = p
    if opponent is not None:
        wm.observe_opponent(opponent[0], opponent[1], 100.0 - time_left)
    obs = LAYOUT.encode(pose, np.zeros((3, 3)), carried, time_left, wm, 100.0 - time_left)
    mask = ACTIONS.mask(wm, carried, 4, time_left)
    return obs, mask


def test_greedy_takes_the_nearest_uncollected_crate():
    obs, mask = observation(crates=[(2.5, 1.0, Team.BLUE, False), (1.8, 1.0, Team.YELLOW, False), (1.6, 1.0, Team.BLUE, True)])
    a, _ = GreedyTaskManager().predict(obs, action_masks=mask)
    assert int(a) == 1  # slot 1 (id 2), 0.3 m away; the collected one (id 3) is not a candidate


def test_greedy_delivers_to_nearest_pantry_with_room_when_full():
    crates = [(1.0, 1.0, Team.BLUE, True)] * 4 + [(1.6, 1.0, Team.BLUE, False)]
    # pantry 5 (1.5, 0.8) is nearest but already holds 3 of our crates: capacity 3 respected
    obs, mask = observation(pose=(1.6, 1.0, 0.0), crates=crates, pantries=[(5, 3, 0), (7, 1, 0), (2, 0, 0)], carried=4)
    a, _ = GreedyTaskManager(max_crates_per_pantry=3).predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 7  # (2.2, 0.8) at 0.63 m is nearer than pantry 2 (0.8, 0.8) at 0.82 m
    # with room in the gripper it prefers a crate (the seed's priority 1)
    obs, mask = observation(crates=crates[:1] + crates[4:], pantries=[(5, 0, 0)], carried=1)
    a, _ = GreedyTaskManager().predict(obs, action_masks=mask)
    assert int(a) == 1


def test_greedy_scans_when_nothing_to_do():
    obs, mask = observation()
    a, _ = GreedyTaskManager().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.scan
    obs, mask = observation(crates=[(1.0, 1.0, Team.BLUE, True)], carried=1, pantries=[(5, 3, 0)])
    a, _ = GreedyTaskManager().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.scan  # the only pantry is full by the seed's capacity


def test_heuristic_spreads_crates_over_pantries():
    crates = [(1.5, 1.0, Team.BLUE, True)]
    # pantry 5 (1.5, 0.8) already led by us with 2 crates; pantry 7 (2.2, 0.8) empty, farther
    obs, mask = observation(pose=(1.5, 1.05, -math.pi / 2), crates=crates, pantries=[(5, 2, 0), (7, 0, 0)], carried=1)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 7
    # and a pantry where a crate wins the majority beats one where it does not
    obs, mask = observation(pose=(1.5, 1.05, 0.0), crates=crates, pantries=[(5, 1, 3), (7, 0, 0)], carried=1)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 7


def test_heuristic_parks_at_the_end_and_keeps_crates_out_of_reach_unheld():
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=[(1.6, 1.0, Team.BLUE, False)], time_left=6.0)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.park
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=[(1.6, 1.0, Team.BLUE, False)], pantries=[(5, 0, 0)], time_left=60.0)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == 0


@pytest.mark.parametrize("name", ["greedy", "heuristic", "random"])
def test_policies_only_return_valid_actions(name):
    env = gym.make("EurobotMissionFast-v0")
    pol = policies.make(name, env, seed=1)
    obs, info = env.reset(seed=4)
    for _ in range(12):
        mask = env.unwrapped.action_masks()
        a, _ = pol.predict(obs, action_masks=mask)
        assert mask[int(a)], (name, int(a))
        obs, r, term, trunc, info = env.step(a)
        assert info["action_valid"]
        if term or trunc:
            break
    # batches: (N, D) in, (N,) out
    batch = np.stack([obs, obs])
    acts, _ = pol.predict(batch, action_masks=np.stack([env.unwrapped.action_masks()] * 2))
    assert acts.shape == (2,)


def test_observation_mask_matches_env_mask():
    env = gym.make("EurobotMissionFast-v0")
    obs, _ = env.reset(seed=2)
    pol = GreedyTaskManager(env)
    for _ in range(5):
        derived = policies.mask_from_observation(pol.layout.decode(obs), pol.actions, pol.capacity)
        env_mask = env.unwrapped.action_masks()
        # equal, but for deliveries to a pantry whose every approach is blocked (unknowable from the observation)
        differ = np.flatnonzero(derived != env_mask)
        assert np.all(env_mask <= derived)
        assert all(pol.actions.deliver0 <= a < pol.actions.deliver0 + 10 for a in differ)
        a, _ = pol.predict(obs)
        obs, *_ = env.step(a)


def test_make_rejects_unknown_names_and_wrong_observations():
    with pytest.raises(ValueError, match="unknown policy"):
        policies.make("smart")
    with pytest.raises(ValueError, match="expects"):
        RandomPolicy().predict(np.zeros(10, dtype=np.float32))


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(PolicyLoadError, match="does not exist"):
        policies.load(tmp_path / "none.zip")
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip")
    with pytest.raises(PolicyLoadError, match="bad.zip"):
        policies.make(f"ppo:{bad}")
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as zf:
        zf.writestr("hello.txt", "hi")
    with pytest.raises(PolicyLoadError, match="not a stable-baselines3 model"):
        policies.load(foreign)


def test_heuristic_batches_a_neighbouring_crate_before_delivering():
    # holding one crate at (1.5, 1.3), facing an empty pantry 5 (1.5, 0.8); a loose crate 0.2 m away
    crates = [(1.5, 1.3, Team.BLUE, True), (1.7, 1.3, Team.BLUE, False)]
    obs, mask = observation(pose=(1.5, 1.3, -math.pi / 2), crates=crates, pantries=[(5, 0, 0)], carried=1)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == 1  # the neighbour first: one trip for both
    a, _ = HeuristicPolicy(batch_radius=0.0).predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 5  # without batching the held crate goes first
    # a crate beyond the radius does not jump the queue
    far = [(1.5, 1.3, Team.BLUE, True), (2.3, 1.3, Team.BLUE, False)]
    obs, mask = observation(pose=(1.5, 1.3, -math.pi / 2), crates=far, pantries=[(5, 0, 0)], carried=1)
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 5


def test_heuristic_steals_and_flips_a_crate_of_theirs_where_it_pays_and_greedy_does_not():
    # a yellow crate alone in pantry 5 (1.5, 0.8), 0.2 m ahead: flipped there it wins the pantry (8 points)
    # for one short trip; a loose crate lies 1.3 m away by the right border
    crates = [(1.5, 0.8, Team.YELLOW, False), (2.8, 0.4, Team.BLUE, False)]
    obs, mask = observation(pose=(1.5, 1.0, -math.pi / 2), crates=crates, pantries=[(5, 0, 1), (9, 0, 0)], steal=True)
    assert mask[0] and mask[1]  # the mask offers the crate of theirs lying in a pantry
    a, _ = HeuristicPolicy(steal=True).predict(obs, action_masks=mask)
    assert int(a) == 0
    a, _ = HeuristicPolicy().predict(obs, action_masks=mask)
    assert int(a) == 1  # stealing is off by default
    a, _ = GreedyTaskManager().predict(obs, action_masks=mask)
    assert int(a) == 1  # the seed's manager fetches nothing lying in a pantry, however near
    # a pantry holding crates of ours is left alone (the robot would push them out of it)
    obs, mask = observation(pose=(1.5, 1.0, -math.pi / 2), crates=crates, pantries=[(5, 1, 2), (9, 0, 0)], steal=True)
    a, _ = HeuristicPolicy(steal=True).predict(obs, action_masks=mask)
    assert int(a) == 1
    # without stealing in the env the mask does not offer it
    obs, mask = observation(pose=(1.5, 1.0, -math.pi / 2), crates=crates, pantries=[(5, 0, 1), (9, 0, 0)])
    assert not mask[0] and mask[1]
