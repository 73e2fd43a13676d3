"""The tick-observer seam and the match's ROS 2 bag: observers leave the episode unchanged, and a bag
written by evaluate.rosbag reads back (with the definitions it carries) as the messages written."""

import copy

import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import gymnasium as gym
import policies
from eurobot_gym.messages import TickMessages

SEED = 1000
CONFIG = {"max_steps": 6, "opponent": "greedy"}  # six decisions: a pick and a place or two


def play(observe: bool):
    env = gym.make("EurobotMission-v0", config=CONFIG)
    pol = policies.make("heuristic", env)
    obs, info = env.reset(seed=SEED)
    seen: list[TickMessages] = []
    if observe:
        env.unwrapped.sim.tick_observers.append(seen.append)
    steps = [(obs, 0.0, info)]
    done = False
    while not done:
        action, _ = pol.predict(obs, deterministic=True, action_masks=env.unwrapped.action_masks())
        obs, reward, term, trunc, info = env.step(action)
        steps.append((obs, reward, info))
        done = term or trunc
    trajectory = list(env.unwrapped.sim.stats.trajectory)
    env.close()
    return steps, trajectory, seen


def same_info(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a)


def test_an_observer_changes_nothing_and_sees_every_tick():
    plain, traj_plain, _ = play(False)
    observed, traj_observed, seen = play(True)
    assert len(plain) == len(observed)
    for (o1, r1, i1), (o2, r2, i2) in zip(plain, observed):
        assert np.array_equal(o1, o2) and r1 == r2 and same_info(i1, i2)
    assert traj_plain == traj_observed
    assert len(seen) == len(traj_observed) - 1  # one per control period after the reset's look
    stamps = np.array([m.stamp for m in seen])
    assert np.all(np.diff(stamps) > 0)
    assert np.allclose(np.diff(stamps), 0.05)
    scans = [m for m in seen if m.scan is not None]
    assert abs(len(scans) - len(seen) / 2) <= 1  # the LiDAR at 10 Hz of the 20 Hz control rate
    assert any(m.manipulation is not None for m in seen)
    assert any(m.plan is not None and len(m.plan) > 1 for m in seen)
    assert [(m.true_pose.x, m.true_pose.y) for m in seen] == traj_observed[1:]


def test_without_observers_no_record_is_built(monkeypatch):
    env = gym.make("EurobotMission-v0", config=CONFIG)
    env.reset(seed=SEED)
    sim = env.unwrapped.sim

    def refuse():
        raise AssertionError("tick_messages built without an observer")

    monkeypatch.setattr(sim, "tick_messages", refuse)
    env.step(env.unwrapped.actions.scan)  # turning in place: a few dozen control periods
    assert sim.time > 1.0
    env.close()


class Recorder:
    """A tick observer that keeps what it was handed (a plain object: it is copied with the env)."""

    def __init__(self):
        self.seen: list[TickMessages] = []

    def __call__(self, m: TickMessages) -> None:
        self.seen.append(m)


def digest(seen):
    return [(m.stamp, m.true_pose, m.odometry.pose, m.estimate.pose, m.scan is None, m.crates, m.pantries,
             m.manipulation) for m in seen]


def test_with_a_policy_opponent_each_robot_has_its_own_observers_and_nothing_changes():
    config = {**CONFIG, "opponent": "heuristic"}

    def episode(observe):
        env = gym.make("EurobotMissionFast-v0", config=config)
        pol = policies.make("heuristic", env)
        obs, info = env.reset(seed=SEED)
        stacks = env.unwrapped.match.stacks
        recorders = {team: Recorder() for team in stacks}
        if observe:
            for team, stack in stacks.items():
                stack.tick_observers.append(recorders[team])
        steps, done = [(obs, info)], False
        while not done:
            obs, _, term, trunc, info = env.step(pol.predict(obs, action_masks=env.unwrapped.action_masks())[0])
            steps.append((obs, info))
            done = term or trunc
        trajectories = {team: list(stack.stats.trajectory) for team, stack in stacks.items()}
        env.close()
        return steps, trajectories, recorders

    plain, traj_plain, _ = episode(False)
    observed, traj_observed, recorders = episode(True)
    assert len(plain) == len(observed) and traj_plain == traj_observed
    for (o1, i1), (o2, i2) in zip(plain, observed):
        assert np.array_equal(o1, o2) and same_info(i1, i2)
    assert len(recorders) == 2
    for team, rec in recorders.items():  # every control period, each robot's own topics
        assert [(m.true_pose.x, m.true_pose.y) for m in rec.seen] == traj_observed[team][1:]
        assert any(m.manipulation is not None for m in rec.seen)


def test_a_copy_mid_option_keeps_its_observers_and_does_not_hand_them_the_replay():
    env = gym.make("EurobotMissionFast-v0", config={"opponent": "random"}).unwrapped
    env.reset(seed=0)
    rec = Recorder()
    env.sim.tick_observers.append(rec)
    while env.sim.time < 30.0:
        env.step(int(np.flatnonzero(env.action_masks())[-1]))
    assert env.match.option_running()  # the copy replays the match from its seed
    before = len(rec.seen)
    twin = copy.deepcopy(env)
    assert len(rec.seen) == before  # the replay's periods went to no observer
    (twin_rec,) = twin.sim.tick_observers
    assert twin_rec is not rec and digest(twin_rec.seen) == digest(rec.seen)

    def play_on(e):
        done = False
        while not done:
            _, _, term, trunc, _ = e.step(int(np.flatnonzero(e.action_masks())[-1]))
            done = term or trunc

    play_on(env)
    play_on(twin)
    assert len(rec.seen) > before and digest(twin_rec.seen) == digest(rec.seen)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    pytest.importorskip("rosbags")
    from evaluate.rosbag import record_episode

    out = tmp_path_factory.mktemp("bags") / "match"
    summary = record_episode("heuristic", "EurobotMission-v0", SEED, out, config={"max_steps": 6})
    return out, summary


def read_back(path):
    """Every message of the bag by topic, decoded with the definitions stored in the bag only."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    by_topic: dict[str, list] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        defs = {c.msgtype: c.msgdef.data for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    return types, defs, by_topic


def test_the_bag_reads_back_as_written(bag):
    from eurobot_gym.rosbag import TOPICS

    path, summary = bag
    types, defs, by_topic = read_back(path)
    assert types == TOPICS
    assert "int32 crate_id" in defs["eurobot_interfaces/msg/CrateManipulation"]
    counts = {topic: len(msgs) for topic, msgs in by_topic.items()}
    assert counts == {t: n for t, n in summary["messages"].items() if n}
    assert counts["/odom"] == counts["/tf"] == counts["/clock"]
    assert abs(counts["/scan"] - counts["/odom"] / 2) <= 1 and counts["/amcl_pose"] == counts["/scan"]
    assert counts["/map"] == 1 and counts["/tf_static"] == 1 and counts["/manipulation/command"] >= 1
    for topic, msgs in by_topic.items():
        stamps = np.array([s for s, _ in msgs])
        assert np.all(np.diff(stamps) >= 0), topic
        for s, m in msgs:
            if hasattr(m, "header"):
                assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == s, topic
    assert by_topic["/odom"][0][0] == 0  # sim time: the match clock from 0 s
    assert by_topic["/odom"][-1][0] == pytest.approx(summary["sim_time_s"] * 1e9, abs=1e3)


def test_the_bag_messages_carry_the_simulation_values(bag):
    from eurobot_gym.table_map import table_occupancy_grid

    path, _ = bag
    _, _, by_topic = read_back(path)
    scan = by_topic["/scan"][0][1]
    assert scan.header.frame_id == "laser" and len(scan.ranges) == 360 and scan.range_max == pytest.approx(3.5)
    assert np.all(np.isinf(scan.ranges) | (scan.ranges < scan.range_max))
    odom = by_topic["/odom"][0][1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    tf = by_topic["/tf"][0][1]
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [("map", "odom"), ("odom", "base_link")]
    grid = by_topic["/map"][0][1]
    table = table_occupancy_grid(0.02, margin=0.1)
    assert (grid.info.width, grid.info.height) == (table.info.width, table.info.height)
    assert np.array_equal(grid.data, table.data.reshape(-1))
    commands = [m for _, m in by_topic["/manipulation/command"]]
    assert commands[0].command == 0 and all(c.command in (0, 1) for c in commands)  # PICK first
    crates = [m for _, m in by_topic["/crate/detections"] if len(m.detections)]
    assert crates and all(d.color in ("blue", "yellow") for m in crates for d in m.detections)
    pose = by_topic["/amcl_pose"][0][1]
    assert pose.pose.covariance[0] > 0 and pose.pose.covariance[35] > 0  # x and yaw variances
    plans = [m for _, m in by_topic["/plan"]]
    assert any(len(p.poses) > 1 for p in plans)


def test_the_bag_replays_through_nav_core(bag):
    from nav_core.logs import read_log
    from nav_core.replay import replay_slam, slam_config_for

    path, _ = bag
    log = read_log(path)
    assert log.format == "rosbag2" and len(log) > 10
    assert log.scans[0].scan.sensor_pose == log.scans[-1].scan.sensor_pose  # from /tf_static
    result = replay_slam(log, slam_config_for(log, resolution=0.02))
    assert result.integrated > 0 and result.grid.occupied_mask().any()
