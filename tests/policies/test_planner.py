"""PlannerPolicy: the option search on the belief, valid actions, and no reading of the ground truth."""

import dataclasses
import math
import re

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from eurobot_gym import rules
from eurobot_gym.rules import Team
from eurobot_gym.spaces import ActionLayout, ObservationLayout
from eurobot_gym.world_model import CrateBelief, PantryBelief, WorldModel
from nav_core.geometry import Pose2D
from policies import PlannerConfig, PlannerPolicy

LAYOUT = ObservationLayout(32, 4)
ACTIONS = ActionLayout(32)
EXACT = PlannerConfig(budget_s=None, max_generated=None)


def observation(pose=(1.5, 1.0, 0.0), crates=(), pantries=(), carried=0, time_left=80.0):
    """An observation of a hand-built belief: crates as (x, y), pantries as (id, ours, theirs)."""
    wm = WorldModel(Team.BLUE)
    for i, (x, y) in enumerate(crates):
        wm.crates.append(CrateBelief(i + 1, x, y, Team.BLUE))
    for pid, ours, theirs in pantries:
        cx, cy = rules.PANTRIES[pid].centre
        wm.pantries[pid] = PantryBelief(pid, cx, cy, seen_ours=ours, seen_theirs=theirs)
    obs = LAYOUT.encode(pose, np.zeros((3, 3)), carried, time_left, wm, 100.0 - time_left)
    return obs, ACTIONS.mask(wm, carried, 4, time_left)


def test_make_builds_the_planner_and_names_it():
    assert "planner" in policies.NAMES
    assert isinstance(policies.make("planner"), PlannerPolicy)


def test_config_rejects_an_unknown_key():
    with pytest.raises(ValueError, match="budget"):
        PlannerConfig.from_mapping({"budget": 1.0})
    assert PlannerConfig.from_mapping({"budget_s": 0.5}).budget_s == 0.5


def test_a_spec_with_settings_builds_the_planner_with_them():
    pol = policies.make("planner:beam_width=96, max_generated=100000,unseen_pantries=false,budget_s=none")
    assert isinstance(pol, PlannerPolicy)
    assert (pol.config.beam_width, pol.config.max_generated) == (96, 100000)
    assert pol.config.unseen_pantries is False and pol.config.budget_s is None
    assert policies.make("planner:max_generated=none").config.max_generated is None
    assert policies.make("planner:time_scale=1.5").config.time_scale == 1.5
    # the rest keep their defaults
    assert pol.config.fetch_branching == PlannerConfig().fetch_branching


@pytest.mark.parametrize("spec, message", [
    ("planner:beam=3", "unknown key 'beam'"),
    ("planner:beam_width=wide", "beam_width='wide' is not a valid int"),
    ("planner:beam_width=none", "beam_width='none' is not a valid int"),
    ("planner:budget_s=soon", "budget_s='soon' is not a valid float or none"),
    ("planner:unseen_pantries=yes", "unseen_pantries='yes' is not a valid bool"),
    ("planner:beam_width", "'beam_width' is not KEY=VALUE"),
    ("planner:", "'' is not KEY=VALUE"),
    ("planner:beam_width=4,beam_width=5", "'beam_width' given twice"),
    ("planner:beam_width=0", "beam_width must be >= 1"),
])
def test_a_spec_with_bad_settings_is_refused_naming_them(spec, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        policies.make(spec)


def test_a_held_crate_goes_to_the_empty_pantry_not_the_tied_one():
    # pantry 5 (1.5, 0.8) holds one of theirs: our crate makes 1-1, 3 points; pantry 7 (2.2, 0.8) is empty: 8
    obs, mask = observation(pose=(1.5, 1.0, 0.0), pantries=[(5, 0, 1), (7, 0, 0)], carried=1)
    a, _ = PlannerPolicy(config=EXACT).predict(obs, action_masks=mask)
    assert int(a) == ACTIONS.deliver0 + 7


def test_the_plan_batches_neighbouring_crates_before_delivering():
    # four crates 5 cm apart right ahead, two empty pantries known: the plan picks on while it can
    crates = [(1.7 + 0.05 * k, 1.2) for k in range(4)]
    obs, mask = observation(pose=(1.5, 1.2, 0.0), crates=crates, pantries=[(5, 0, 0), (7, 0, 0)], carried=1)
    pol = PlannerPolicy(config=EXACT)
    a, _ = pol.predict(obs, action_masks=mask)
    assert int(a) < ACTIONS.crate_slots
    assert pol.last_plan.points >= 8 + 8 + 3 * 3


def test_a_masked_delivery_is_not_chosen():
    obs, mask = observation(pose=(1.5, 1.0, 0.0), pantries=[(5, 0, 0), (7, 0, 0)], carried=1)
    mask = mask.copy()
    mask[ACTIONS.deliver0 + 5] = False  # the env found no free approach to pantry 5
    a, _ = PlannerPolicy(config=EXACT).predict(obs, action_masks=mask)
    assert mask[int(a)] and int(a) == ACTIONS.deliver0 + 7


def test_with_nothing_to_do_it_scans_then_parks_in_time():
    obs, mask = observation(pose=(1.5, 1.0, 0.0), time_left=60.0)
    pol = PlannerPolicy(config=EXACT)
    assert int(pol.predict(obs, action_masks=mask)[0]) == ACTIONS.scan
    obs, mask = observation(pose=(1.5, 1.0, 0.0), time_left=8.0)
    assert int(pol.predict(obs, action_masks=mask)[0]) == ACTIONS.park


def test_a_crate_against_the_border_is_left_alone():
    obs, mask = observation(pose=(1.5, 0.5, 0.0), crates=[(1.6, 0.05), (2.4, 0.5)], pantries=[(5, 0, 0)])
    a, _ = PlannerPolicy(config=EXACT).predict(obs, action_masks=mask)
    assert int(a) == 1  # the far crate in the open, not the near one by the wall


def test_a_crate_whose_fetch_failed_is_not_tried_again_at_once():
    # 30 s left: a 30 s penalty leaves no time for the failed crate
    crates = [(1.7, 1.0), (2.2, 1.2)]
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=crates, pantries=[(5, 0, 0)], time_left=30.0)
    pol = PlannerPolicy(config=EXACT)
    assert int(pol.predict(obs, action_masks=mask)[0]) == 0
    # the next observation: nothing picked (still carrying none), the crate still believed there
    assert int(pol.predict(obs, action_masks=mask)[0]) == 1
    pol.reset()
    assert int(pol.predict(obs, action_masks=mask)[0]) == 0


def _decisions(n: int, perturb: bool) -> list[int]:
    """The planner's first n decisions on a recorded sequence of observations, bound to an env whose hidden
    truth is (perturb) or is not moved: every crate the robot has not seen, and the opponent."""
    rec = gym.make("EurobotMission-v0")
    obs, _ = rec.reset(seed=3)
    driver = policies.make("heuristic", rec)
    seen = []
    for _ in range(n):
        mask = rec.unwrapped.action_masks()
        seen.append((obs, mask))
        a, _ = driver.predict(obs, action_masks=mask)
        obs, *_ = rec.step(a)
    rec.close()
    env = gym.make("EurobotMission-v0")
    env.reset(seed=3)
    if perturb:
        sim = env.unwrapped.sim
        known = [(c.x, c.y) for c in sim.world_model.crates]
        for cid, body in sim.world._crate_bodies.items():  # the truth the observation cannot see
            x, y = body.position
            if all(math.hypot(x - kx, y - ky) > 0.1 for kx, ky in known):
                body.position = (x, min(y + 0.3, 1.5))
        sim.world.teleport(Team.YELLOW, Pose2D(1.0, 1.2, 0.0))
    pol = PlannerPolicy(env, config=EXACT)
    out = [int(pol.predict(o, action_masks=m)[0]) for o, m in seen]
    env.close()
    return out


def test_decisions_do_not_change_with_the_truth_the_robot_cannot_see():
    assert _decisions(8, perturb=False) == _decisions(8, perturb=True)


def _planner_match(seed: int) -> tuple[list[int], dict, PlannerPolicy]:
    env = gym.make("EurobotMissionFast-v0")
    pol = policies.make("planner", env)
    obs, _ = env.reset(seed=seed)
    done, start, actions = False, True, []
    while not done:
        a, _ = pol.predict(obs, episode_start=np.array([start]), action_masks=env.unwrapped.action_masks())
        start = False
        actions.append(int(a))
        obs, _, term, trunc, info = env.step(a)
        assert info["action_valid"]
        done = term or trunc
    env.close()
    return actions, info, pol


def test_a_match_stays_valid_and_the_same_match_twice_is_the_same():
    """The default planner is bounded by plans generated, not by wall time, so its decisions do not
    depend on the machine's load: the same seed gives the same actions. (Its planning time per match
    is a benchmark figure, not asserted here; 60 s only guards against a runaway search.)"""
    actions, info, pol = _planner_match(11)
    again, info_again, _ = _planner_match(11)
    assert actions == again and info["score"] == info_again["score"]
    assert pol.decisions > 10 and pol.planning_time_s < 60.0
    assert info["score"] > 0


def test_a_pantry_where_a_delivery_failed_costs_more():
    # pantries 7 (2.2, 0.8) and 9 (2.9, 0.8), both empty, on our half; one crate held, the robot beside 7
    obs, mask = observation(pose=(2.2, 1.05, 0.0), pantries=[(7, 0, 0), (9, 0, 0)], carried=1)
    pol = PlannerPolicy(config=EXACT)
    assert int(pol.predict(obs, action_masks=mask)[0]) == ACTIONS.deliver0 + 7
    # nothing placed (still one held): the next decision goes to the other pantry
    assert int(pol.predict(obs, action_masks=mask)[0]) == ACTIONS.deliver0 + 9


def test_a_crate_beside_a_pantry_is_left_alone():
    # (2.2, 0.93): 3 cm outside pantry 7's zone, most likely a crate placed there seen again
    obs, mask = observation(pose=(2.2, 1.3, 0.0), crates=[(2.2, 0.93), (2.6, 1.3)], pantries=[(7, 1, 0)])
    assert int(PlannerPolicy(config=EXACT).predict(obs, action_masks=mask)[0]) == 0  # off by default: the nearer
    cleared = PlannerPolicy(config=dataclasses.replace(EXACT, zone_clearance=0.08))
    assert int(cleared.predict(obs, action_masks=mask)[0]) == 1


def test_after_a_long_option_that_changed_nothing_near_targets_are_preferred():
    crates = [(1.8, 1.0), (2.5, 1.0)]
    pol = PlannerPolicy(config=EXACT)
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=crates, pantries=[(5, 0, 0)], carried=1, time_left=60.0)
    pol.predict(obs, action_masks=mask)
    assert all(c.extra_s == 0.0 for c in pol.table(LAYOUT.decode(obs), mask).crates)
    # 15 s later, still one crate held and nothing else changed: a navigation timeout
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=crates, pantries=[(5, 0, 0)], carried=1, time_left=45.0)
    pol.predict(obs, action_masks=mask)
    extra = [c.extra_s for c in pol.table(LAYOUT.decode(obs), mask).crates]
    # 10 s/m away; the near crate was the one the first decision fetched: a failed fetch, 30 s more
    assert extra == pytest.approx([30.0 + 10.0 * 0.3, 10.0 * 1.0], abs=0.01)
    # a short option after it: back to normal (the failed fetch stays)
    obs, mask = observation(pose=(1.5, 1.0, 0.0), crates=crates, pantries=[(5, 0, 0)], carried=2, time_left=43.0)
    pol.predict(obs, action_masks=mask)
    assert [c.extra_s for c in pol.table(LAYOUT.decode(obs), mask).crates] == pytest.approx([30.0, 0.0])
