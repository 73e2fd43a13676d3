import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym
from eurobot_gym.env import INFO_KEYS, EurobotMissionEnv
from eurobot_gym.mission import OptionKind
from nav_core.config import ConfigError

IDS = list(eurobot_gym.ENV_IDS)


def masked_random_episode(env, seed, max_steps=400, park_after=80.0):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    history = [(obs, 0.0, info)]
    lay = env.unwrapped.actions
    total = 0.0
    for _ in range(max_steps):
        mask = env.unwrapped.action_masks()
        assert mask.any() and mask[lay.scan]
        choices = np.flatnonzero(mask)
        if info["sim_time_s"] < park_after and len(choices) > 1:
            choices = choices[choices != lay.park]  # keep the match going
        a = int(rng.choice(choices))
        obs, r, term, trunc, info = env.step(a)
        assert info["action_valid"], info
        assert set(INFO_KEYS) <= set(info)
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
        total += r
        history.append((obs, r, info))
        if term or trunc:
            break
    return history, total, term


def test_import_makes_the_wrappers_available_and_stays_light():
    """In a fresh interpreter: ``import eurobot_gym`` alone gives ``eurobot_gym.wrappers`` (as the
    README uses it), without loading the env, the physics, video or rendering libraries, or torch."""
    import subprocess
    import sys

    code = (
        "import sys, eurobot_gym\n"
        "from gymnasium.wrappers import RecordVideo\n"
        "assert issubclass(eurobot_gym.wrappers.RecordOptionVideo, RecordVideo)\n"
        "assert eurobot_gym.wrappers.ActionMaskObservation\n"
        "heavy = ('moviepy', 'pygame', 'torch', 'stable_baselines3', 'pymunk', 'numba', 'eurobot_gym.env')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_registration_is_idempotent_and_namespaced():
    eurobot_gym.register_envs()
    eurobot_gym.register_envs()
    for env_id in IDS:
        assert env_id in gym.registry
    env = gym.make("eurobot_gym:EurobotMissionFast-v0")
    assert isinstance(env.unwrapped, EurobotMissionEnv)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id).unwrapped
        check_env(env, skip_render_check=True)
        sb3_check_env(EurobotMissionEnv(preset=env.preset), warn=True)


@pytest.mark.parametrize("env_id", ["EurobotMissionFast-v0", "EurobotMission-v0"])
def test_episode_ends_at_100s_and_return_is_final_score(env_id):
    env = gym.make(env_id)
    history, total, terminated = masked_random_episode(env, seed=3)
    last = history[-1][2]
    assert terminated and last["sim_time_s"] == pytest.approx(100.0, abs=0.06)
    assert total == last["score"]
    if env_id == "EurobotMission-v0":
        errors = [h[2]["localization_error_m"] for h in history]
        assert max(errors) < 0.1


def test_same_seed_same_actions_same_episode():
    def run():
        env = gym.make("EurobotMission-v0")
        history, _, _ = masked_random_episode(env, seed=11, max_steps=12)
        return history

    a, b = run(), run()
    assert len(a) == len(b)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        assert np.array_equal(oa, ob) and ra == rb
        assert ia.keys() == ib.keys()
        for k in ia:
            if isinstance(ia[k], np.ndarray):
                assert np.array_equal(ia[k], ib[k])
            else:
                assert ia[k] == ib[k], k


def test_invalid_and_out_of_space_actions():
    env = EurobotMissionEnv(preset="fast")
    obs, info = env.reset(seed=0)
    n = env.action_space.n
    for bad in (n, -1, 2.5, float("nan"), "scan", True, np.array([1, 2])):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    # delivering while carrying nothing is masked out: a reported no-op costing a little time
    deliver = env.actions.deliver_nest
    assert not env.action_masks()[deliver]
    t0 = info["sim_time_s"]
    obs, r, term, trunc, info = env.step(deliver)
    assert info["action_valid"] is False and info["option_outcome"] == "invalid"
    assert info["sim_time_s"] - t0 == pytest.approx(env.config.executor.invalid_action_time, abs=0.051)
    assert r == 10.0  # the first reward carries the start's score (fully in the nest), so return = final score
    obs, r, term, trunc, info = env.step(deliver)
    assert r == 0.0 and info["action_valid"] is False
    env.step(np.int64(env.actions.scan))  # numpy integers are fine


def test_unreachable_goal_fails_within_timeout():
    env = EurobotMissionEnv(preset="fast", config={"executor": {"option_timeout": 5.0}, "opponent": "none"})
    env.reset(seed=0)
    sim = env.sim
    # a crate believed under the parked opponent (in its nest): no way to get there
    sim.world_model.crates.clear()
    from eurobot_gym.messages import CrateDetection

    opp = sim.world.robot_pose(sim.team.opponent)
    # seen from 0.3 m away (a belief under the robot's own pose would be dropped at once)
    sim.world_model.add_crate_detections([CrateDetection(0.3, 0.0, sim.team)], type(opp)(opp.x - 0.25, opp.y, 0.0), 0.0)
    crate_id = sim.world_model.crates[0].id
    obs, r, term, trunc, info = env.step(crate_id - 1)
    assert info["option_outcome"] in ("failed", "timeout")
    assert info["option_duration_s"] <= 5.0 + 0.06


def test_config_overrides_and_errors(tmp_path):
    env = gym.make("EurobotMissionFast-v0", config={"task_manager": {"crate_slots": 16}})
    assert env.action_space.n == 16 + 13
    with pytest.raises(ConfigError, match="task_manager.goal_treshold"):
        gym.make("EurobotMissionFast-v0", config={"task_manager": {"goal_treshold": 0.2}})
    with pytest.raises(ConfigError, match="world.robot.mass"):
        gym.make("EurobotMissionFast-v0", config={"world": {"robot": {"mass": -3}}})
    path = tmp_path / "env.yaml"
    path.write_text("executor:\n  option_timeout: 7.5\nopponent: none\n")
    env = gym.make("EurobotMissionFast-v0", config=str(path))
    assert env.unwrapped.config.executor.option_timeout == 7.5 and env.unwrapped.opponent_strategy is None
    path.write_text("executor: [1, 2\n")
    with pytest.raises(ConfigError, match="env.yaml"):
        gym.make("EurobotMissionFast-v0", config=str(path))


def test_pickling_before_and_during_an_episode():
    env = EurobotMissionEnv(preset="fast")
    clone = pickle.loads(pickle.dumps(env))  # what vector envs and multiprocessing do
    a, _ = env.reset(seed=5)
    b, _ = clone.reset(seed=5)
    assert np.array_equal(a, b)
    ra = env.step(env.actions.scan)
    rb = clone.step(clone.actions.scan)
    assert np.array_equal(ra[0], rb[0]) and ra[1] == rb[1]
    # mid-episode the copy steps on as the original does, bit for bit (tests/eurobot_gym/test_copy.py)
    mid = pickle.loads(pickle.dumps(env))
    for _ in range(2):
        ra, rb = env.step(env.actions.scan), mid.step(mid.actions.scan)
        assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4] and ra[4]["sim_time_s"] == rb[4]["sim_time_s"]


def make_fast():
    return gym.make("EurobotMissionFast-v0")


def test_vector_envs_run_two_envs():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = SubprocVecEnv([make_fast, make_fast])
    obs = vec.reset()
    assert obs.shape == (2, vec.observation_space.shape[0])
    masks = np.stack(vec.env_method("action_masks"))
    actions = np.array([np.flatnonzero(m)[-1] for m in masks])  # scan
    obs, rewards, dones, infos = vec.step(actions)
    assert obs.shape[0] == 2 and len(infos) == 2
    vec.close()
    avec = gym.vector.AsyncVectorEnv([make_fast, make_fast])
    obs, infos = avec.reset(seed=[1, 2])
    obs, rewards, term, trunc, infos = avec.step(np.array([avec.single_action_space.n - 1] * 2))
    assert obs.shape[0] == 2
    avec.close()


def test_rgb_frames_during_an_option():
    env = gym.make("EurobotMissionFast-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
    env.step(env.unwrapped.actions.scan)  # 2.5 s of turning at 10 frames per second
    frames = env.unwrapped.option_frames
    assert 20 <= len(frames) <= 30
    assert not np.array_equal(frames[0], frames[-1])
    env.close()


def test_human_render_mode_opens_a_window(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("EurobotMissionFast-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.unwrapped.actions.scan)  # renders once per decision into the (dummy) window
    assert env.unwrapped._renderer is not None and env.unwrapped._renderer._window is not None
    env.close()
    assert env.unwrapped._renderer is None


def test_record_option_video_keeps_the_motion(tmp_path):
    pytest.importorskip("moviepy")
    from eurobot_gym.wrappers import RecordOptionVideo

    env = gym.make("EurobotMissionFast-v0", render_mode="rgb_array", config={"render_px_per_m": 60})
    env = RecordOptionVideo(env, str(tmp_path), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0)
    env.step(env.unwrapped.actions.scan)  # 2.5 s of turning: about 25 frames, not one
    assert len(env.recorded_frames) >= 20
    env.close()
    assert list(tmp_path.glob("*.mp4"))


def _carrying_with_known_pantries(env):
    """A fast env's sim, reset, carrying one (believed) crate, with every pantry known."""
    from eurobot_gym import rules
    from eurobot_gym.world_model import CrateBelief, PantryBelief

    env.reset(seed=0)
    sim = env.unwrapped.sim
    for p in rules.PANTRIES:
        sim.world_model.pantries.setdefault(p.id, PantryBelief(p.id, *p.centre))
    sim.world_model.crates.append(CrateBelief(99, 0.0, 0.0, sim.team, collected=True))
    return sim


def test_a_pantry_with_every_approach_blocked_is_masked_out():
    from eurobot_gym.mission import Option, OptionOutcome
    from eurobot_gym.rules import PANTRIES
    from nav_core.geometry import Pose2D

    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none"})
    sim = _carrying_with_known_pantries(env)
    lay = env.unwrapped.actions
    target = PANTRIES[5]  # in the open, at (1.5, 0.8): the opponent parks on it
    sim.world.teleport(sim.team.opponent, Pose2D(*target.centre, 0.3))
    sim.navigator.set_known_obstacle(sim.world.robot_footprint(sim.team.opponent))
    mask = env.unwrapped.action_masks()
    assert not mask[lay.deliver0 + target.id]
    assert mask[lay.deliver0 + PANTRIES[0].id] and mask[lay.deliver_nest]
    # and the option agrees: it would have failed at once
    report = sim.run(Option(lay.option(lay.deliver0 + target.id).kind, target.id))
    assert report.outcome is OptionOutcome.FAILED and "no free approach" in report.reason


def test_deliverable_answers_what_the_option_would_find():
    """can_deliver_to asks the costmap without changing it and answers as _deliver would, with the
    keep-out layer sparing the crates already placed in that pantry."""
    from eurobot_gym import rules
    from eurobot_gym.navigator import approach_pose
    from eurobot_gym.world_model import CrateBelief
    from nav_core.geometry import Pose2D

    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none"})
    sim = _carrying_with_known_pantries(env)
    rng = np.random.default_rng(1)
    costmap = sim.navigator.costmap
    for trial in range(12):
        # crates placed in and around some pantries, the opponent somewhere near one
        sim.world_model.crates = [c for c in sim.world_model.crates if c.placed_in is None]
        for k in range(6):
            p = rules.PANTRIES[int(rng.integers(len(rules.PANTRIES)))]
            x, y = np.add(p.centre, rng.uniform(-0.12, 0.12, 2))
            sim.world_model.crates.append(CrateBelief(200 + k, float(x), float(y), sim.team, True, p.id))
        p = rules.PANTRIES[int(rng.integers(len(rules.PANTRIES)))]
        x, y = np.clip(np.add(p.centre, rng.uniform(-0.3, 0.3, 2)), 0.2, (2.8, 1.8))
        sim.world.teleport(sim.team.opponent, Pose2D(float(x), float(y), float(rng.uniform(-3, 3))))
        sim.navigator.set_known_obstacle(sim.world.robot_footprint(sim.team.opponent))
        sim.stats.options += 1  # a new decision
        before = costmap.costs.copy(), costmap.keepout_mask.copy()
        answers = {p.id: sim.can_deliver_to(p.id) for p in rules.PANTRIES}
        assert np.array_equal(costmap.costs, before[0]) and np.array_equal(costmap.keepout_mask, before[1])
        for p in rules.PANTRIES:
            sim._protect_placed_crates(except_pantry=p.id)
            pantry = sim.world_model.pantries[p.id]
            expected = approach_pose(costmap, (pantry.x, pantry.y), sim.config.world.gripper.place_offset,
                                     sim.estimate()) is not None
            assert answers[p.id] == expected, (trial, p.id)


def test_a_pantry_side_found_full_is_not_tried_again():
    """A PLACE that finds no free spot marks that approach direction; the next delivery to the pantry
    comes from another side, and a pantry full from every side is masked out."""
    from eurobot_gym.mission import Option, OptionOutcome
    from eurobot_gym.navigator import approach_direction
    from eurobot_gym.rules import PANTRIES
    from eurobot_gym.world.physics import ManipulationResult

    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none"})
    sim = _carrying_with_known_pantries(env)
    lay = env.unwrapped.actions
    target = PANTRIES[5]
    sim.world.manipulate = lambda team, req: ManipulationResult(False, "no free spot in front of the robot",
                                                                req.crate_id, sim.world.time)
    option = Option(lay.option(lay.deliver0 + target.id).kind, target.id)
    tried = []
    for _ in range(3):
        report = sim.run(option)
        assert report.outcome is OptionOutcome.FAILED and "no free spot" in report.reason
        tried.append(approach_direction(sim.world.robot_pose(sim.team)))
    assert len(set(tried)) == 3 and set(tried) <= sim.failed_approaches[target.id]
    sim.failed_approaches[target.id] = set(range(16))
    sim.stats.options += 1  # a new decision: the mask is asked again
    assert not env.unwrapped.action_masks()[lay.deliver0 + target.id]
    assert env.unwrapped.action_masks()[lay.deliver0 + PANTRIES[0].id]


def _park_early_episode(sense_while_parked):
    """Seed 40003 on the fast variant: two masked random decisions, then PARK; every step's
    observation, reward and scores, the world model at the end, the true path and the errors."""
    env = gym.make("EurobotMissionFast-v0", config={"executor": {"sense_while_parked": sense_while_parked}})
    rng = np.random.default_rng(5)
    obs, info = env.reset(seed=40003)
    lay = env.unwrapped.actions
    steps, done, decisions = [], False, 0
    sim = env.unwrapped.sim
    while not done:
        mask = env.unwrapped.action_masks()
        choices = np.flatnonzero(mask)
        a = lay.park if decisions >= 2 else int(rng.choice(choices[choices != lay.park]))
        decisions += 1
        parked_before = sim.parked
        obs, r, term, trunc, info = env.step(a)
        steps.append((obs, r, info["score"], info["opponent_score"], info["collisions"], parked_before))
        done = term or trunc
    beliefs = [(c.id, c.x, c.y, c.seen_count, c.last_seen) for c in sim.world_model.crates]
    return steps, beliefs, list(sim.stats.trajectory), list(sim.stats.localization_errors), sim


def test_a_parked_robot_stops_sensing_and_nothing_else_changes():
    # the fast variant stops sensing once parked (sense_while_parked: false): every decision's
    # observation, the rewards, both scores, the contacts and the true path are as with sensing on
    (on, beliefs_on, path_on, err_on, sim_on), (off, beliefs_off, path_off, err_off, sim_off) = (
        _park_early_episode(True), _park_early_episode(False))
    assert gym.make("EurobotMissionFast-v0").unwrapped.config.executor.sense_while_parked is False
    assert gym.make("EurobotMission-v0").unwrapped.config.executor.sense_while_parked is True
    assert sim_on.parked and sim_off.parked and len(on) == len(off) == 3
    for (oa, *rest_a), (ob, *rest_b) in zip(on[:-1], off[:-1]):
        assert np.array_equal(oa, ob) and rest_a == rest_b
    assert on[-1][1:] == off[-1][1:]  # the PARK step: reward, scores, contacts
    assert path_on == path_off and len(path_on) == int(round(100.0 / sim_on.config.executor.control_period)) + 1
    assert err_on == err_off  # ground truth: no error either way
    # while parked, the opponent moved crates in view: sensing on saw it, sensing off did not
    assert beliefs_on != beliefs_off
    assert max(b[4] for b in beliefs_off) < 100.0 - 1.0 <= max(b[4] for b in beliefs_on)
    assert not np.array_equal(on[-1][0], off[-1][0])  # the final observation: the beliefs at parking


def test_sense_while_parked_must_be_a_boolean():
    with pytest.raises(ConfigError, match="executor.sense_while_parked"):
        gym.make("EurobotMissionFast-v0", config={"executor": {"sense_while_parked": "no"}})


def test_the_full_stacks_particle_filter_settles_on_its_floor_of_300():
    env = gym.make("EurobotMission-v0")
    env.reset(seed=5)
    filt = env.unwrapped.sim.localizer.filter
    assert filt.config.min_particles == 300
    for _ in range(3):  # a few options: the cloud converges and shrinks to the floor
        env.step(int(np.flatnonzero(env.unwrapped.action_masks())[0]))
    assert filt.particle_count == 300
    truth = env.unwrapped.sim.world.robot_pose(env.unwrapped.team)
    est = env.unwrapped.sim.localizer.estimate.pose
    assert math.hypot(est.x - truth.x, est.y - truth.y) < 0.02
    # the previous floor is one key away
    env = gym.make("EurobotMission-v0", config={"nav": {"amcl": {"min_particles": 500}}})
    env.reset(seed=5)
    assert env.unwrapped.sim.localizer.filter.config.min_particles == 500
