import math

import numpy as np
import pytest

from eurobot_gym import rules
from eurobot_gym.messages import CrateManipulation, ManipulationCommand
from eurobot_gym.rules import Team
from eurobot_gym.world import ContactKind, GripperConfig, RandomisationConfig, TableWorld, WorldConfig
from nav_core.config import ConfigError, from_mapping
from nav_core.geometry import Twist2D

PICK, PLACE = ManipulationCommand.PICK, ManipulationCommand.PLACE


def drive_for(world, team, cmd, seconds):
    world.set_command(team, Twist2D(*cmd))
    world.step(seconds)


def test_initial_table_matches_rules():
    w = TableWorld()
    crates = w.crates()
    assert len(crates) == 32
    assert sum(c.colour is Team.BLUE for c in crates) == 16
    first = rules.COLLECTION_AREAS[0].crate_poses()[0]
    assert (crates[0].x, crates[0].y) == pytest.approx(first[:2])
    for team in Team:
        pose = w.robot_pose(team)
        assert rules.NESTS[team].contains(pose.x, pose.y)
    assert w.score()[Team.BLUE].robot_in_nest == 10


def scripted_commands(k):
    return (0.4 + 0.3 * math.sin(0.05 * k), 1.5 * math.sin(0.013 * k)), (0.5, -1.2 * math.cos(0.021 * k))


def run_scripted(seed):
    cfg = WorldConfig(randomisation=RandomisationConfig(0.01, 0.05, 0.02, 0.05))
    w = TableWorld(cfg, np.random.default_rng(seed))
    for k in range(2000):  # 100 s at 20 Hz
        blue, yellow = scripted_commands(k)
        w.set_command(Team.BLUE, Twist2D(*blue))
        w.set_command(Team.YELLOW, Twist2D(*yellow))
        w.step(0.05)
    return w


def test_deterministic_for_a_seed():
    a, b = run_scripted(3), run_scripted(3)
    assert a.time == pytest.approx(100.0)
    for team in Team:
        assert a.robot_pose(team) == b.robot_pose(team)
    assert a.crates() == b.crates()
    assert a.contacts == b.contacts
    c = run_scripted(4)
    assert c.crates() != a.crates()  # the jitter really depends on the seed


def test_robot_stops_at_wall():
    w = TableWorld()
    # blue starts at (2.7, 1.775) facing -y; turn to face +x and drive into the right border
    w.set_command(Team.BLUE, Twist2D(0.0, math.pi / 2 / 0.5))
    w.step(0.5)
    w.set_command(Team.BLUE, Twist2D(0.0, 0.0))
    w.step(0.5)
    drive_for(w, Team.BLUE, (0.6, 0.0), 3.0)
    pose = w.robot_pose(Team.BLUE)
    assert pose.x == pytest.approx(rules.TABLE_LENGTH - 0.15, abs=0.01)
    assert w.contacts[ContactKind.ROBOT_WALL] >= 1
    assert abs(w.robot_twist(Team.BLUE).v) < 0.05
    # each robot's wall contacts are its own: yellow, standing in its nest, has none
    assert w.wall_contacts[Team.BLUE] >= 1 and w.wall_contacts[Team.YELLOW] == 0
    assert sum(w.wall_contacts.values()) == w.contacts[ContactKind.ROBOT_WALL]


def test_pushing_a_crate_moves_it():
    w = TableWorld()
    # blue robot drives straight down x = 2.825 from the nest into the crates at y ~ 1.2
    before = [c for c in w.crates() if c.x > 2.7 and 1.1 < c.y < 1.3]
    drive_for(w, Team.BLUE, (0.0, 0.0), 0.01)
    w._robots[Team.BLUE].body.position = (2.80, 1.60)
    drive_for(w, Team.BLUE, (0.3, 0.0), 1.5)
    after = {c.id: c for c in w.crates()}
    moved = [abs(after[c.id].y - c.y) for c in before]
    assert max(moved) > 0.05
    assert w.contacts[ContactKind.ROBOT_CRATE] >= 1
    # released crates stop (floor friction)
    drive_for(w, Team.BLUE, (-0.3, 0.0), 0.5)
    drive_for(w, Team.BLUE, (0.0, 0.0), 1.0)
    snap = np.array([(c.x, c.y) for c in w.crates()])
    w.step(1.0)
    assert np.allclose([(c.x, c.y) for c in w.crates()], snap, atol=1e-9)


def test_pick_reach_capacity_and_place():
    cfg = WorldConfig(gripper=GripperConfig(carry_capacity=2, pick_duration=0.5))
    w = TableWorld(cfg)
    far = w.manipulate(Team.BLUE, CrateManipulation(0, PICK))
    assert not far.accepted and "reach" in far.reason
    w._robots[Team.BLUE].body.position = (2.60, 1.20)  # next to the area centred (2.825, 1.2)
    w.step(0.01)
    crates = {c.id: c for c in w.crates()}
    near = sorted(crates.values(), key=lambda c: math.hypot(c.x - 2.6, c.y - 1.2))
    ok = w.manipulate(Team.BLUE, CrateManipulation(near[0].id, PICK))
    assert ok.accepted and w.carried(Team.BLUE) == (near[0].id,)
    busy = w.manipulate(Team.BLUE, CrateManipulation(near[1].id, PICK))
    assert not busy.accepted and "busy" in busy.reason
    # the base does not move while the gripper works
    w.set_command(Team.BLUE, Twist2D(0.5, 0.0))
    p0 = w.robot_pose(Team.BLUE)
    w.step(0.4)
    assert w.robot_pose(Team.BLUE).distance_to(p0) < 1e-6
    w.set_command(Team.BLUE, Twist2D(0.0, 0.0))
    w.step(0.2)
    assert w.manipulate(Team.BLUE, CrateManipulation(near[1].id, PICK)).accepted
    w.step(0.6)
    full = w.manipulate(Team.BLUE, CrateManipulation(near[2].id, PICK))
    assert not full.accepted and "capacity" in full.reason
    held = [c for c in w.crates() if c.holder is Team.BLUE]
    assert len(held) == 2
    # PLACE puts a carried crate down ahead, blue side up
    placed_id = w.carried(Team.BLUE)[0]
    res = w.manipulate(Team.BLUE, CrateManipulation(-1, PLACE))
    assert res.accepted and res.crate_id == placed_id
    crate = {c.id: c for c in w.crates()}[placed_id]
    pose = w.robot_pose(Team.BLUE)
    assert crate.holder is None and crate.colour is Team.BLUE
    assert math.hypot(crate.x - pose.x, crate.y - pose.y) == pytest.approx(
        math.hypot(cfg.gripper.place_offset, 0.5 * rules.CRATE_PITCH), abs=1e-6
    )
    w.step(0.6)
    missing = w.manipulate(Team.BLUE, CrateManipulation(99, PLACE))
    assert not missing.accepted


def test_config_errors_name_keys():
    with pytest.raises(ConfigError) as err:
        from_mapping(WorldConfig, {"robot": {"length": 0.5}})
    assert err.value.key == "robot.length" and "1.2" in str(err.value)
    with pytest.raises(ConfigError) as err:
        from_mapping(WorldConfig, {"gripper": {"reach": -1}})
    assert err.value.key == "gripper.reach"
    with pytest.raises(ConfigError) as err:
        from_mapping(WorldConfig, {"team": "green"})
    assert err.value.key == "team"
    with pytest.raises(ValueError, match="finite"):
        TableWorld().set_command(Team.BLUE, Twist2D(float("nan"), 0.0))


def test_crate_positions_read_in_one_batch_equal_the_bodies_positions():
    """The batched read of the space gives each crate's own position, also after pushes,
    picks and places (bodies removed and added, some asleep) and in a pickled copy."""
    import copy
    import pickle

    def by_body(world):
        ids, _, _ = world.crate_positions()
        return np.array([tuple(world._crate_bodies[int(i)].position) for i in ids]).reshape(-1, 2)

    w = TableWorld()
    drive_for(w, Team.BLUE, (0.6, 0.4), 2.0)
    drive_for(w, Team.YELLOW, (0.5, -0.3), 1.5)
    assert np.array_equal(w.crate_positions()[1], by_body(w))
    ids, xy, _ = w.crate_positions()
    p = w.robot_pose(Team.BLUE)
    near = int(ids[np.argmin(np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y))])
    assert w.manipulate(Team.BLUE, CrateManipulation(near, PICK)).accepted
    w.step(1.0)
    assert near not in w.crate_positions()[0]
    drive_for(w, Team.BLUE, (-0.3, 0.0), 1.0)  # back off the wall
    assert w.manipulate(Team.BLUE, CrateManipulation(near, PLACE)).accepted
    w.step(0.5)
    assert near in w.crate_positions()[0]
    assert np.array_equal(w.crate_positions()[1], by_body(w))
    for clone in (pickle.loads(pickle.dumps(w)), copy.deepcopy(w)):
        clone.step(0.1)
        assert np.array_equal(clone.crate_positions()[1], by_body(clone))


def test_compiled_physics_loop_matches_the_public_api(monkeypatch):
    """The compiled physics loop (numba calling Chipmunk) gives the world that pymunk's public
    Space.step and body properties give, bit for bit (pushing crates, picking, placing, the
    contacts and when they began)."""
    from eurobot_gym.world import physics

    def run():
        w = TableWorld()
        trace = []
        for k in range(40):
            w.set_command(Team.BLUE, Twist2D(0.6 if k < 25 else -0.3, 0.8 * math.sin(0.3 * k)))
            w.set_command(Team.YELLOW, Twist2D(0.5, -0.6))
            w.step(0.05)
            if k == 20:
                ids, xy, _ = w.crate_positions()
                p = w.robot_pose(Team.BLUE)
                near = int(ids[np.argmin(np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y))])
                w.manipulate(Team.BLUE, CrateManipulation(near, PICK))
            if k == 35:
                w.manipulate(Team.BLUE, CrateManipulation(-1, PLACE))
            trace.append((w.robot_pose(Team.BLUE), w.robot_pose(Team.YELLOW), w.crate_positions()[1].tobytes(),
                          w.robot_twist(Team.BLUE), w.is_busy(Team.BLUE)))
        return trace, dict(w.contacts), list(w.contact_log)

    assert physics._compiled_drive() is not None  # pymunk 7 as pinned: the compiled loop is the one in use
    compiled = run()
    assert compiled[1][ContactKind.ROBOT_CRATE] > 0
    monkeypatch.setattr(physics, "USE_COMPILED_DRIVE", False)
    assert physics._compiled_drive() is None
    assert run() == compiled


def test_crates_at_rest_fall_asleep_and_wake_when_pushed():
    """A pushed crate slows to rest and sleeps (rest_speed, rest_time); the robot wakes it
    again, and with rest_speed 0 a crate the solver leaves at a tiny speed stays awake."""
    def awake_crates(w):
        return sum(not b.is_sleeping for b in w._crate_bodies.values())

    def push_and_back_off(w):
        drive_for(w, Team.BLUE, (0.6, 0.4), 2.0)  # out of the nest, into the crates
        pushed = awake_crates(w)
        w.set_command(Team.BLUE, Twist2D(-0.4, 0.0))
        w.step(0.8)
        w.set_command(Team.BLUE, Twist2D(0.0, 0.0))
        w.step(2.0)
        return pushed

    w = TableWorld()
    w.step(0.5)
    assert awake_crates(w) == 0  # untouched crates sleep from the start
    before = w.crate_positions()[1].copy()
    pushed = push_and_back_off(w)
    assert pushed > 0
    assert awake_crates(w) == 0
    settled = w.crate_positions()[1]
    w.step(1.0)
    assert w.crate_positions()[1] is settled  # asleep: not moved, the positions read before still hold
    assert np.array_equal(settled, [tuple(w._crate_bodies[int(i)].position) for i in w.crate_positions()[0]])
    assert not np.array_equal(before, settled)
    w.set_command(Team.BLUE, Twist2D(0.6, 0.0))
    w.step(1.0)
    assert awake_crates(w) > 0  # pushed again
    moved = w.crate_positions()[1]
    assert moved is not settled and not np.array_equal(moved, settled)
    assert np.array_equal(moved, [tuple(w._crate_bodies[int(i)].position) for i in w.crate_positions()[0]])

    exact = TableWorld(WorldConfig(rest_speed=0.0))
    push_and_back_off(exact)
    assert awake_crates(exact) > 0

    with pytest.raises(ConfigError) as err:
        from_mapping(WorldConfig, {"rest_speed": -1.0})
    assert err.value.key == "rest_speed"

def test_overlapping_crates_are_pushed_apart():
    """Two crates made to overlap by 1.2 cm are pushed apart to a few millimetres within a second
    (contact_slop in metres); with pymunk's pixel-sized default slop of 0.1 the overlap stays."""
    def overlap_after_a_second(config):
        w = TableWorld(config)
        ids, _, _ = w.crate_positions()
        a, b = w._crate_bodies[int(ids[0])], w._crate_bodies[int(ids[1])]
        d = b.position - a.position
        assert abs(d) == pytest.approx(rules.CRATE_PITCH)  # side by side, touching
        a.position = a.position + d * (0.012 / abs(d))
        w._space.reindex_shapes_for_body(a)
        a.activate()
        w.step(1.0)
        worst = [0.0]

        def deepest(arbiter):
            for p in arbiter.contact_point_set.points:
                worst[0] = min(worst[0], p.distance)

        a.each_arbiter(deepest)
        return -worst[0]

    assert overlap_after_a_second(WorldConfig()) < 0.005
    assert overlap_after_a_second(WorldConfig(contact_slop=0.1)) > 0.01


def test_recorded_commands_are_atoms_the_garbage_collector_drops_and_copies_replay_them():
    import copy
    import gc
    import pickle

    w = TableWorld()
    for k in range(30):
        w.set_command(Team.BLUE, Twist2D(0.01 * k, 0.1))
        w.set_command(Team.YELLOW, Twist2D(-0.01 * (k + 1), 0.0))
        w.step(0.05)
    gc.collect()  # a collection untracks a tuple of untracked items: the inner ones first, then the records
    gc.collect()
    records = [r for r in w._inputs if r[0] == "set_command"]
    assert len(records) == 60 and not any(gc.is_tracked(r) for r in records)
    twin = copy.deepcopy(w)
    assert twin.robot_pose(Team.BLUE) == w.robot_pose(Team.BLUE)
    # a world pickled when the records held the Team and the Twist2D replays as well
    state = w.__getstate__()
    state["inputs"] = [(r[0], Team(r[1]), Twist2D(*r[2])) if r[0] == "set_command" else r for r in state["inputs"]]
    old = TableWorld.__new__(TableWorld)
    old.__setstate__(pickle.loads(pickle.dumps(state)))
    assert old.robot_pose(Team.YELLOW) == w.robot_pose(Team.YELLOW) and old._base.tobytes() == w._base.tobytes()


def test_crate_positions_read_from_chipmunk_memory_are_pymunks(monkeypatch):
    """The compiled reader of the crates' positions gives pymunk's numbers, through pushes, a pick,
    a place and a copy (the crates' addresses are taken again when they change)."""
    import copy

    from eurobot_gym.messages import ManipulationCommand
    from eurobot_gym.world import physics

    def run():
        w = TableWorld()
        out = []
        for k in range(40):
            w.set_command(Team.BLUE, Twist2D(0.6 if k < 25 else -0.3, 0.8 * math.sin(0.3 * k)))
            w.step(0.05)
            if k == 20:
                ids, xy, _ = w.crate_positions()
                p = w.robot_pose(Team.BLUE)
                near = int(ids[np.argmin(np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y))])
                w.manipulate(Team.BLUE, CrateManipulation(near, ManipulationCommand.PICK))
            if k == 35:
                w.manipulate(Team.BLUE, CrateManipulation(-1, ManipulationCommand.PLACE))
            ids, xy, _ = w.crate_positions()
            out.append((ids.tobytes(), xy.tobytes()))
        twin = copy.deepcopy(w)
        twin.step(0.05)
        out.append(twin.crate_positions()[1].tobytes())
        return out

    assert physics._position_reader() is not None  # pymunk 7 as pinned: the reader is the one in use
    read = run()
    monkeypatch.setattr(physics, "USE_POSITION_READER", False)
    assert run() == read
    w = TableWorld()
    assert np.array_equal(w.crate_positions()[1], [tuple(w._crate_bodies[i].position) for i in sorted(w._crate_bodies)])



def test_the_true_twist_is_read_afresh_after_every_step_and_a_teleport():
    """robot_twist is kept between physics steps: it follows the body through a start, a
    steady drive and a stop, and reads zero once the robot is teleported."""
    from nav_core.geometry import Pose2D

    w = TableWorld()
    w.set_command(Team.BLUE, Twist2D(0.5, 0.0))
    speeds = []
    for _ in range(12):
        w.step(0.05)
        twist = w.robot_twist(Team.BLUE)
        assert twist is w.robot_twist(Team.BLUE)  # the same reading until the next step
        speeds.append(twist.v)
    assert speeds[0] < speeds[3] and speeds[-1] == pytest.approx(0.5, abs=1e-6)
    w.teleport(Team.BLUE, Pose2D(1.5, 1.0, 0.0))
    assert w.robot_twist(Team.BLUE) == Twist2D(0.0, 0.0)
    w.set_command(Team.BLUE, Twist2D(0.0, 0.0))
    for _ in range(10):
        w.step(0.05)
    assert w.robot_twist(Team.BLUE).v == pytest.approx(0.0, abs=1e-9)
