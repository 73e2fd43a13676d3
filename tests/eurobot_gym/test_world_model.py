import hashlib
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eurobot_gym import rules
from eurobot_gym.messages import CrateDetection, PantryDetection
from eurobot_gym.rules import Team
from eurobot_gym.world.config import CameraConfig
from eurobot_gym.world_model import DropReason, NegativeEvidence, WorldModel, min_cost_assignment, misses_to_drop
from nav_core.geometry import Pose2D

B, Y = Team.BLUE, Team.YELLOW


def test_seed_dedup_inside_5cm_new_id_outside():
    wm = WorldModel(B)
    pose = Pose2D(1.0, 1.0, 0.0)
    assert wm.add_crate_detections([CrateDetection(0.5, 0.0, B)], pose, 0.0) == [1]
    # 4 cm away in x and y: the same crate (the seed's |dx| < 0.05 and |dy| < 0.05)
    assert wm.add_crate_detections([CrateDetection(0.54, 0.04, B)], pose, 0.1) == []
    # 6 cm away in x: a new crate with id len(crates) + 1
    assert wm.add_crate_detections([CrateDetection(0.56, 0.0, Y)], pose, 0.2) == [2]
    assert [(c.id, round(c.x, 3), round(c.y, 3), c.color) for c in wm.crates] == [(1, 1.5, 1.0, B), (2, 1.56, 1.0, Y)]
    # the seed keeps the first position
    assert wm.crate(1).x == pytest.approx(1.5)


def test_detections_use_the_estimated_pose():
    wm = WorldModel(B)
    wm.add_crate_detections([CrateDetection(0.5, 0.0, B)], Pose2D(1.0, 1.0, math.pi / 2), 0.0)
    c = wm.crates[0]
    assert (c.x, c.y) == pytest.approx((1.0, 1.5))
    # a detection that lands off the playing area (or in the granary) is a false one
    wm.add_crate_detections([CrateDetection(1.5, 0.0, B), CrateDetection(0.7, 0.0, B)], Pose2D(1.0, 1.0, math.pi / 2), 0.1)
    assert len(wm.crates) == 1


def test_seed_rule_merges_neighbours_gated_nn_does_not():
    pose = Pose2D(0.0, 0.5, 0.0)
    # two crates 5 cm apart (the collection areas' pitch), seen with 1 cm of noise
    frames = [[CrateDetection(1.0, 0.0, B), CrateDetection(1.0, 0.049, Y)]]
    seed = WorldModel(B)
    seed.add_crate_detections(frames[0], pose, 0.0)
    assert len(seed.crates) == 1  # merged
    nn = WorldModel(B, association="gated_nn", association_gate=0.03)
    nn.add_crate_detections(frames[0], pose, 0.0)
    assert len(nn.crates) == 2
    nn.add_crate_detections([CrateDetection(1.01, 0.0, B), CrateDetection(1.0, 0.055, Y)], pose, 0.1)
    assert len(nn.crates) == 2  # re-associated, not duplicated


def test_pick_place_and_pantries():
    wm = WorldModel(B)
    pose = Pose2D(0.0, 0.0, 0.0)  # detections land at (x, y) of the robot frame
    wm.add_crate_detections([CrateDetection(1.0, 0.5, Y)], pose, 0.0)
    wm.add_pantry_detections([PantryDetection(5, 1.5, 0.8)], pose, 0.0)
    wm.add_pantry_detections([PantryDetection(5, 1.6, 0.9)], pose, 0.1)  # first sighting fixes it
    assert (wm.pantries[5].x, wm.pantries[5].y) == (1.5, 0.8)
    wm.mark_picked(1)
    assert [c.id for c in wm.carried()] == [1]
    wm.mark_placed(1, 5, 1.5, 0.8)
    assert wm.carried() == [] and wm.pantries[5].crates == [1]
    assert wm.crate(1).color is B  # the gripper flips it to our colour
    # seen again in the pantry: not a new crate
    assert wm.add_crate_detections([CrateDetection(1.51, 0.8, B)], pose, 0.2) == []
    assert wm.pantries[5].seen_ours == 1 and wm.pantries[5].ours() == 1
    wm.forget(1)
    assert wm.crate(1) is None


def test_bad_association_name():
    with pytest.raises(ValueError, match="association"):
        WorldModel(B, association="magic")


def test_ids_are_the_seeds_len_plus_one_and_reuse_forgotten_slots():
    wm = WorldModel(B)
    pose = Pose2D(0.0, 0.5, 0.0)
    wm.add_crate_detections([CrateDetection(1.0 + 0.2 * k, 0.0, B) for k in range(3)], pose, 0.0)
    assert [c.id for c in wm.crates] == [1, 2, 3]
    wm.forget(2)
    assert wm.add_crate_detections([CrateDetection(2.0, 0.0, Y)], pose, 0.1) == [2]


def test_a_placed_crate_seen_a_slot_away_is_not_new():
    wm = WorldModel(B)
    pose = Pose2D(0.0, 0.0, 0.0)
    wm.add_pantry_detections([PantryDetection(5, 1.5, 0.8)], pose, 0.0)
    wm.add_crate_detections([CrateDetection(1.0, 0.5, Y)], pose, 0.0)
    wm.mark_picked(1)
    wm.mark_placed(1, 5, 1.5, 0.8)
    # the gripper put it 7.5 cm to the side of the recorded point: still crate 1
    assert wm.add_crate_detections([CrateDetection(1.575, 0.8, B)], pose, 0.2) == []
    assert [c.id for c in wm.fetchable()] == []


def test_a_pantry_seen_empty_has_its_counts_reset():
    wm = WorldModel(B)
    pose = Pose2D(0.0, 0.0, 0.0)
    wm.add_pantry_detections([PantryDetection(5, 1.5, 0.8)], pose, 0.0)
    wm.add_crate_detections([CrateDetection(1.45, 0.8, B), CrateDetection(1.55, 0.8, Y)], pose, 0.0)
    assert (wm.pantries[5].seen_ours, wm.pantries[5].seen_theirs) == (1, 1)
    # a frame without the pantry in view (and no crates): the counts stay
    wm.add_crate_detections([], pose, 0.1)
    assert (wm.pantries[5].seen_ours, wm.pantries[5].seen_theirs) == (1, 1)
    # the pantry in view again, no crate in it: seen empty
    wm.add_pantry_detections([PantryDetection(5, 1.5, 0.8)], pose, 0.2)
    wm.add_crate_detections([CrateDetection(0.5, 0.3, Y)], pose, 0.2)
    assert (wm.pantries[5].seen_ours, wm.pantries[5].seen_theirs) == (0, 0)
    assert wm.pantries[5].ours() == 0


# --- the seed's behaviour, recorded from the code before negative evidence (f7f01fe) ---

def _in_the_cameras_view(rx: float, ry: float) -> bool:
    """Whether the default camera (0.15 m ahead, 60 degrees, 1.5 m) sees the robot-frame point (rx, ry)."""
    return rx - 0.15 > 0 and math.hypot(rx - 0.15, ry) <= 1.5 and abs(math.atan2(ry, rx - 0.15)) <= math.radians(30)


def scripted_match(wm: WorldModel, frames: int = 400) -> tuple:
    """Feed ``wm`` a fixed, seeded 40 s of camera frames (a robot driving past six collection areas,
    5 % misses, 1 cm noise, a false detection now and then, a pushed crate, picks, places, a forget,
    opponent sightings); returns (ids created per frame, final beliefs, pantry beliefs, nest crates)."""
    rng = np.random.default_rng(2026)
    crates = [(x, y, col) for area in rules.COLLECTION_AREAS
              for (x, y, _), col in zip(area.crate_poses(), area.crate_colours())]
    waypoints = [(2.7, 1.75), (2.5, 0.9), (1.9, 0.45), (1.3, 0.45), (1.5, 1.2), (0.5, 0.8), (0.4, 1.3)]
    created = []
    for k in range(frames):
        t = k / frames * (len(waypoints) - 1)
        i = min(int(t), len(waypoints) - 2)
        f = t - i
        (x0, y0), (x1, y1) = waypoints[i], waypoints[i + 1]
        theta = math.atan2(y1 - y0, x1 - x0) + 0.6 * math.sin(0.15 * k)
        true = Pose2D(x0 + f * (x1 - x0), y0 + f * (y1 - y0), theta)
        est = Pose2D(true.x + rng.normal(0, 0.004), true.y + rng.normal(0, 0.004), true.theta + rng.normal(0, 0.003))
        stamp = 0.1 * k
        c, s = math.cos(true.theta), math.sin(true.theta)
        if k == 250:  # a robot pushes a crate of the (1.85, 0.8) area 8 cm
            crates[18] = (crates[18][0] + 0.08, crates[18][1], crates[18][2])
        pantries = []
        for p in rules.PANTRIES:
            dx, dy = p.centre[0] - true.x, p.centre[1] - true.y
            rx, ry = c * dx + s * dy, -s * dx + c * dy
            if _in_the_cameras_view(rx, ry):
                pantries.append(PantryDetection(p.id, rx, ry))
        wm.add_pantry_detections(pantries, est, stamp)
        dets = []
        for (x, y, col) in crates:
            dx, dy = x - true.x, y - true.y
            rx, ry = c * dx + s * dy, -s * dx + c * dy
            if _in_the_cameras_view(rx, ry):
                if rng.random() < 0.05:
                    continue
                dets.append(CrateDetection(rx + rng.normal(0, 0.01), ry + rng.normal(0, 0.01), col))
        if k % 37 == 5:  # a false detection now and then
            dets.append(CrateDetection(0.3 + rng.random(), rng.normal(0, 0.3), Team.BLUE))
        if k % 5 == 0:
            wm.observe_opponent(0.6 + 0.004 * k, 0.3, stamp)
        created.append(wm.add_crate_detections(dets, est, stamp))
        if k in (90, 160, 300):  # pick the fetchable crate nearest the robot
            near = min(wm.fetchable(), key=lambda b: math.hypot(b.x - true.x, b.y - true.y))
            wm.mark_picked(near.id)
        if k in (120, 330):  # place the first carried crate in pantry 2, then in our nest
            carried = wm.carried()
            if carried:
                wm.mark_placed(carried[0].id, 2 if k == 120 else None, 0.8, 0.8 if k == 120 else 1.8)
        if k == 200:  # a crate that could not be reached
            far = max(wm.fetchable(), key=lambda b: math.hypot(b.x - true.x, b.y - true.y))
            wm.forget(far.id, stamp, 10.0)
    beliefs = [(b.id, b.x, b.y, b.color.name, b.collected, b.placed_in, b.seen_count, b.last_seen) for b in wm.crates]
    pantries = sorted((p.id, p.x, p.y, p.seen_ours, p.seen_theirs, tuple(p.crates)) for p in wm.pantries.values())
    return created, beliefs, pantries, wm.nest_crates


# the digest of scripted_match's whole output (exact floats) and some of its beliefs, from the old code
SEED_DIGEST = "a2a344dc0700b85e89ed1de64aabe8955d44829f5d78be3cafbc04346183f3ba"
SEED_BELIEFS = {  # id: (x, y, colour, collected, placed_in, seen_count, last_seen), rounded to 1e-6
    1: (1.912099, 0.799867, "BLUE", False, None, 64, 20.4),
    7: (2.802472, 1.294633, "BLUE", False, None, 4, 1.3),
    10: (2.793186, 0.372993, "BLUE", False, None, 2, 4.8),
    20: (0.8, 1.8, "BLUE", True, -1, 10, 26.9),
    25: (0.8, 0.8, "BLUE", True, 2, 1, 7.9),
    27: (1.702619, 0.670388, "BLUE", True, None, 1, 11.6),
    9: (1.276661, 1.126627, "BLUE", False, None, 1, 22.7),
    38: (0.154064, 1.504809, "BLUE", False, None, 1, 37.5),
}


def _digest(result: tuple) -> str:
    return hashlib.sha256(repr(result).encode()).hexdigest()


@pytest.mark.parametrize("camera", [None, CameraConfig()])
def test_the_seed_association_is_the_seeds_by_default_with_or_without_a_camera(camera):
    result = scripted_match(WorldModel(B, camera=camera))
    _, beliefs, _, nest = result
    assert len(beliefs) == 38 and nest == 1
    got = {b[0]: (round(b[1], 6), round(b[2], 6), *b[3:7], round(b[7], 6)) for b in beliefs}
    assert {k: got[k] for k in SEED_BELIEFS} == SEED_BELIEFS
    assert _digest(result) == SEED_DIGEST
    assert WorldModel(B, camera=camera).negative_evidence is None  # forgetting is off for the seed


# --- negative evidence ---

CAM = CameraConfig()  # 60 degrees, 1.5 m, 10 Hz, 5 % misses, 0.15 m ahead of the centre
POSE = Pose2D(1.0, 0.8, 0.0)  # the camera at (1.15, 0.8), looking along +x


def _forgetting(**kw) -> WorldModel:
    return WorldModel(B, "gated_nn", camera=CAM, **kw)


def test_the_counts_follow_from_the_cameras_miss_rate():
    ne = NegativeEvidence.for_camera(CAM)
    assert (ne.misses, ne.opponent_misses) == (6, 2)
    # a real crate in view for a whole match (1000 frames) is dropped with probability < 1e-4
    assert 1000 * 0.95 * 0.05 ** 6 < 1e-4 < 1000 * 0.95 * 0.05 ** 5
    assert misses_to_drop(0.05, 1000, 1e-4) == 6
    assert misses_to_drop(0.3, 1000, 1e-4) == 14
    assert misses_to_drop(0.0, 1000, 1e-4) == 1
    assert misses_to_drop(1.0, 1000, 1e-4) == 0
    blind = NegativeEvidence.for_camera(CameraConfig(miss_probability=1.0))
    assert blind.misses > 10 ** 6  # a camera that sees nothing never drops anything
    with pytest.raises(ValueError, match="camera"):
        WorldModel(B, "gated_nn", forget=True)
    assert WorldModel(B, "gated_nn").negative_evidence is None  # no camera: today's behaviour
    assert _forgetting().negative_evidence == ne  # gated_nn with a camera forgets by default


def test_a_crate_removed_under_the_cameras_eye_is_dropped_after_k_frames():
    wm = _forgetting()
    k = wm.negative_evidence.misses
    for t in range(3):  # seen 0.8 m ahead of the robot, map (1.8, 0.8); and a second crate off to the side
        wm.add_crate_detections([CrateDetection(0.8, 0.0, B), CrateDetection(0.8, 0.3, Y)], POSE, 0.1 * t)
    assert [c.id for c in wm.crates] == [1, 2]
    for t in range(k - 1):  # the first crate is gone: the camera sees only the second
        wm.add_crate_detections([CrateDetection(0.8, 0.3, Y)], POSE, 0.3 + 0.1 * t)
    assert wm.crate(1).misses == k - 1
    wm.add_crate_detections([CrateDetection(0.8, 0.3, Y)], POSE, 0.3 + 0.1 * k)
    assert [c.id for c in wm.crates] == [2]  # the other keeps its id
    assert [(d.belief.id, d.reason) for d in wm.dropped] == [(1, DropReason.UNSEEN)]
    # its slot is free for the next new crate
    assert wm.add_crate_detections([CrateDetection(0.5, -0.2, B)], POSE, 2.0) == [1]


def test_a_crate_the_camera_cannot_see_is_kept_however_long():
    wm = _forgetting()
    opponent = (2.0, 0.8)  # 0.85 m ahead of the camera
    seen_from = {  # robot-frame position of a crate, and why the camera cannot see it from POSE
        "behind": (-0.5, 0.0),
        "beside": (0.5, 0.5),  # 63 degrees off the axis
        "at the edge of the view": (1.15, 0.55),  # 2.4 cm inside its 30 degree edge: within the margin
        "beyond the range": (1.75, 0.0),  # 1.6 m from the camera
        "at the edge of the range": (1.63, 0.0),  # 2 cm inside the 1.5 m range: within the margin
        "right in front of the camera": (0.17, 0.0),  # 2 cm ahead of it
        "behind the opponent": (1.5, 0.05),  # the opponent stands between the camera and it
    }
    for (x, y) in seen_from.values():
        wm.add_crate_detections([CrateDetection(x, y, B)], POSE, 0.0)
    assert len(wm.crates) == len(seen_from)
    wm.observe_opponent(*opponent, 0.0)
    for t in range(1, 1001):
        wm.add_crate_detections([], POSE, 0.1 * t)
    assert len(wm.crates) == len(seen_from) and wm.dropped == []
    # the same crates with the opponent gone from the line of sight: only the one behind it goes
    wm.observe_opponent(0.3, 0.3, 100.0)
    for t in range(6):
        wm.add_crate_detections([], POSE, 100.1 + 0.1 * t)
    assert [d.belief.id for d in wm.dropped] == [7]


def test_a_crate_seen_at_the_cameras_miss_rate_is_not_dropped():
    rng = np.random.default_rng(11)
    wm = _forgetting()
    truth = [(0.5 + 0.15 * i, -0.09 + 0.06 * j) for i in range(5) for j in range(4)]  # 20 crates in view
    missed = []
    for t in range(1000):  # 100 s in view, each crate missed 5 % of the frames, 1 cm of noise
        dets = [CrateDetection(x + rng.normal(0, 0.01), y + rng.normal(0, 0.01), B)
                for x, y in truth if rng.random() >= CAM.miss_probability]
        missed.append(len(truth) - len(dets))
        wm.add_crate_detections(dets, POSE, 0.1 * t)
    assert 0.04 < sum(missed) / (1000 * len(truth)) < 0.06
    assert len(wm.crates) == len(truth) and wm.dropped == []
    # the same with a camera that misses half the time: the rule does drop crates, so the above means something
    wm = _forgetting()
    for t in range(200):
        wm.add_crate_detections([CrateDetection(x, y, B) for x, y in truth if rng.random() >= 0.5], POSE, 0.1 * t)
    assert len(wm.dropped) > 0


def test_a_crate_the_opponent_stood_on_is_dropped_faster():
    wm = _forgetting()
    for t in range(3):  # two crates in view, map (1.8, 0.8) and (2.0, 1.15)
        wm.add_crate_detections([CrateDetection(0.8, 0.0, B), CrateDetection(1.0, 0.35, Y)], POSE, 0.1 * t)
    wm.observe_opponent(1.82, 0.82, 0.35)  # over the first one, taking it (0.38 m from the other)
    wm.observe_opponent(2.8, 0.2, 0.38)  # gone again (the lines of sight are clear)
    k_opp = wm.negative_evidence.opponent_misses
    for t in range(k_opp):
        wm.add_crate_detections([], POSE, 0.4 + 0.1 * t)
    assert [c.id for c in wm.crates] == [2]  # the other crate, missed as often, is kept
    assert [(d.belief.id, d.reason) for d in wm.dropped] == [(1, DropReason.UNSEEN_AFTER_OPPONENT)]
    assert k_opp < wm.negative_evidence.misses
    # seen again after the opponent left: back to the normal count
    wm = _forgetting()
    wm.add_crate_detections([CrateDetection(0.8, 0.0, B)], POSE, 0.0)
    wm.observe_opponent(1.82, 0.82, 0.05)
    wm.observe_opponent(2.8, 0.2, 0.08)
    wm.add_crate_detections([CrateDetection(0.8, 0.0, B)], POSE, 0.1)
    for t in range(k_opp):
        wm.add_crate_detections([], POSE, 0.2 + 0.1 * t)
    assert [c.id for c in wm.crates] == [1]


def test_a_crate_believed_under_our_robot_is_dropped():
    from eurobot_gym.world.config import RobotConfig

    wm = _forgetting(robot=RobotConfig())
    blind = _forgetting()  # no footprint: not dropped
    for m in (wm, blind):
        m.add_crate_detections([CrateDetection(0.3, 0.0, B), CrateDetection(0.3, 0.4, Y)], POSE, 0.0)
    # the robot drives 0.2 m forward: the first crate (map (1.3, 0.8)) is now 5 cm inside its front
    # edge: pushed away; the other is beside it, out of view
    ahead = Pose2D(1.2, 0.8, 0.0)
    for m in (wm, blind):
        m.add_crate_detections([], ahead, 0.1)
    assert [c.id for c in wm.crates] == [2] and [d.reason for d in wm.dropped] == [DropReason.UNDER_ROBOT]
    assert [c.id for c in blind.crates] == [1, 2]
    # the gripper picks it after all (the mission aimed at it by id): it comes back, in the gripper
    wm.mark_picked(1)
    assert [c.id for c in wm.carried()] == [1]


def test_a_pushed_crate_leaves_no_ghost_behind():
    def push(wm):
        for t in range(5):
            wm.add_crate_detections([CrateDetection(0.8, 0.0, B)], POSE, 0.1 * t)
        for t in range(5, 20):  # pushed 10 cm aside while in view
            wm.add_crate_detections([CrateDetection(0.8, 0.1, B)], POSE, 0.1 * t)
        return [(c.id, round(c.x, 3), round(c.y, 3)) for c in wm.crates]

    assert push(WorldModel(B, "gated_nn")) == [(1, 1.8, 0.8), (2, 1.8, 0.9)]  # without negative evidence
    assert push(_forgetting()) == [(2, 1.8, 0.9)]


def test_forgetting_is_deterministic_and_survives_a_copy():
    first = scripted_match(_forgetting())
    assert scripted_match(_forgetting()) == first
    wm = _forgetting()
    scripted_match(wm, frames=150)
    copy = pickle.loads(pickle.dumps(wm))
    assert [(d.belief, d.stamp, d.reason) for d in copy.dropped] == [(d.belief, d.stamp, d.reason) for d in wm.dropped]
    assert copy.crates == wm.crates and copy.negative_evidence == wm.negative_evidence
    assert len(first[1]) < 38  # fewer beliefs than the seed's: the pushed crate's ghost and the strays went


# --- gated_nn's association ---

def _sweep_an_area(wm: WorldModel, seed: int) -> tuple[int, float]:
    """A robot turning to and fro before a collection area (4 crates 5 cm apart, 0.8 m away), so
    crates enter and leave the view; 1 cm of noise, 5 % misses, detections in random order.
    Returns the number of beliefs and the largest distance of a crate to its nearest belief [m]."""
    rng = np.random.default_rng(seed)
    crates = [(1.425 + 0.05 * i, 1.0) for i in range(4)]
    for k in range(300):
        pose = Pose2D(1.5, 0.2, math.pi / 2 + 0.7 * math.sin(0.1 * k))
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        dets = []
        for x, y in crates:
            rx, ry = c * (x - pose.x) + s * (y - pose.y), -s * (x - pose.x) + c * (y - pose.y)
            if rx > 0.15 and abs(math.atan2(ry, rx - 0.15)) <= math.radians(30) and rng.random() >= 0.05:
                dets.append(CrateDetection(rx + rng.normal(0, 0.01), ry + rng.normal(0, 0.01), B))
        rng.shuffle(dets)
        wm.add_crate_detections(dets, pose, 0.1 * k)
    err = max(min(math.hypot(b.x - x, b.y - y) for b in wm.crates) for x, y in crates)
    return len(wm.crates), err


@pytest.mark.parametrize("camera", [None, CAM])
def test_gated_nn_does_not_duplicate_crates_seen_with_noise(camera):
    # the old gated_nn (each detection in turn to the nearest crate not yet matched) made a 5th or
    # 6th crate on half of these seeds
    for seed in range(10):
        n, err = _sweep_an_area(WorldModel(B, "gated_nn", camera=camera), seed)
        assert n == 4 and err < 0.015, seed


def test_gated_nn_pairs_a_frame_globally():
    # two crates 5 cm apart (gate 4.5 cm); then the first detection lies nearer to the second crate
    # (2 cm) than to its own (3 cm): detection by detection it would take the second crate and
    # leave the second detection to make a third; the pairing of least total distance does not
    wm = WorldModel(B, "gated_nn", association_gate=0.045)
    wm.add_crate_detections([CrateDetection(1.0, 0.0, B), CrateDetection(1.0, 0.05, Y)], POSE, 0.0)
    wm.add_crate_detections([CrateDetection(1.0, 0.03, B), CrateDetection(1.0, 0.08, Y)], POSE, 0.1)
    assert [(c.id, c.seen_count) for c in wm.crates] == [(1, 2), (2, 2)]


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.just(n), st.integers(n, 9).flatmap(lambda m: st.lists(
        st.lists(st.floats(0.0, 10.0), min_size=m, max_size=m), min_size=n, max_size=n)))))
def test_min_cost_assignment_matches_scipy(case):
    from scipy.optimize import linear_sum_assignment

    _, cost = case
    rows, cols = linear_sum_assignment(np.array(cost))
    ours = min_cost_assignment(cost)
    assert sorted(ours) == sorted(set(ours)) and all(0 <= j < len(cost[0]) for j in ours)
    assert sum(cost[i][j] for i, j in enumerate(ours)) == pytest.approx(sum(cost[i][j] for i, j in zip(rows, cols)))


@pytest.mark.parametrize("steal", [False, True])
def test_crates_of_theirs_in_a_pantry_are_fetchable_only_when_stealing(steal):
    wm = WorldModel(B, steal_from_pantries=steal)
    pose = Pose2D(0.0, 0.0, 0.0)
    wm.add_crate_detections([CrateDetection(1.5, 0.8, Y), CrateDetection(0.8, 0.8, B), CrateDetection(1.0, 1.0, Y)], pose, 0.0)
    theirs_in_pantry, ours_in_pantry, loose = wm.crates
    fetchable = [c.id for c in wm.fetchable()]
    assert (theirs_in_pantry.id in fetchable) is steal
    assert ours_in_pantry.id not in fetchable and loose.id in fetchable
    # one we placed is never stolen back, whatever colour the belief had before
    wm.mark_picked(loose.id)
    wm.mark_placed(loose.id, 5, 1.45, 0.8)
    assert loose.id not in [c.id for c in wm.fetchable()]


def _clustered_points(rng, n, spacing):
    """n points in a few tight clusters (crates 5 cm apart), so that gates overlap."""
    centres = rng.uniform(0.2, 1.8, (max(1, n // 4), 2))
    pts = centres[rng.integers(len(centres), size=n)] + rng.normal(0.0, spacing, (n, 2))
    return pts


@pytest.mark.parametrize("seed", range(40))
def test_compiled_gated_pairing_is_the_least_cost_one(seed):
    from scipy.optimize import linear_sum_assignment

    from eurobot_gym.world_model import _match_in_gate_k

    rng = np.random.default_rng(seed)
    gate = float(rng.choice([0.045, 0.06, 0.1]))
    beliefs = _clustered_points(rng, int(rng.integers(1, 33)), 0.04)
    # detections near some of the beliefs (each moved a little), and a few elsewhere
    near = beliefs[rng.permutation(len(beliefs))[: int(rng.integers(0, len(beliefs) + 1))]]
    dets = np.vstack((near + rng.normal(0.0, 0.025, near.shape), _clustered_points(rng, int(rng.integers(1, 8)), 0.03)))
    got = _match_in_gate_k(dets[:, 0].copy(), dets[:, 1].copy(), beliefs[:, 0].copy(), beliefs[:, 1].copy(),
                           gate).tolist()
    d2 = ((dets[:, None, :] - beliefs[None, :, :]) ** 2).sum(axis=2)
    # a valid pairing: each belief taken once at most, each pair strictly within the gate
    taken = [j for j in got if j >= 0]
    assert len(taken) == len(set(taken))
    assert all(d2[i, j] < gate * gate for i, j in enumerate(got) if j >= 0)
    # of least total cost: the whole frame as one assignment, beliefs then a "new crate" column per detection
    n, f = d2.shape
    big = gate * gate * (n + 1)
    cost = np.full((n, f + n), big)
    cost[:, :f] = np.where(d2 < gate * gate, d2, big)
    cost[np.arange(n), f + np.arange(n)] = gate * gate
    r, c = linear_sum_assignment(cost)
    optimum = float(cost[r, c].sum())
    ours = sum(d2[i, j] if j >= 0 else gate * gate for i, j in enumerate(got))
    assert ours == pytest.approx(optimum, rel=1e-12, abs=1e-15)


def _missed_reference(bx, by, seen, px, py, c, s, camx, camy, reach, half_fov, margin, occluded, ex, ey, r2, hl, hw):
    """Negative evidence's geometry over all beliefs at once (numpy): 1 under the robot, 2 in view by
    the margin, unseen and not hidden behind the opponent's disc, 0 otherwise."""
    dx, dy = bx - px, by - py
    under = (np.abs(c * dx + s * dy) < hl) & (np.abs(c * dy - s * dx) < hw) if hl > 0 else np.zeros(len(bx), bool)
    vx, vy = bx - camx, by - camy
    cx, cy = c * vx + s * vy, c * vy - s * vx
    r = np.hypot(cx, cy)
    with np.errstate(invalid="ignore", divide="ignore"):
        in_view = (cx >= margin) & (r <= reach) & (np.abs(np.arctan2(cy, cx)) + np.arcsin(margin / r) <= half_fov)
        t = np.clip((ex * vx + ey * vy) / (vx * vx + vy * vy), 0.0, 1.0)
    hidden = occluded & ((ex - t * vx) ** 2 + (ey - t * vy) ** 2 <= r2)
    return np.where(under, 1, np.where(~seen & in_view & ~hidden, 2, 0))


@pytest.mark.parametrize("seed", range(40))
def test_compiled_negative_evidence_geometry_is_the_reference(seed):
    from eurobot_gym.world_model import _missed_k

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 40))
    bx, by = rng.uniform(0.0, 3.0, n), rng.uniform(0.0, 2.0, n)
    px, py, th = float(rng.uniform(0.3, 2.7)), float(rng.uniform(0.3, 1.7)), float(rng.uniform(-math.pi, math.pi))
    # a few beliefs under the robot and some right in front of the camera
    bx[: n // 5] = px + rng.normal(0.0, 0.1, n // 5)
    by[: n // 5] = py + rng.normal(0.0, 0.1, n // 5)
    seen = rng.random(n) < 0.3
    c, s = math.cos(th), math.sin(th)
    camx, camy = px + 0.1 * c, py + 0.1 * s
    occluded = bool(rng.random() < 0.7)
    ex, ey = float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1))
    hl, hw = (0.15, 0.15) if seed % 3 else (0.0, 0.0)
    args = (px, py, c, s, camx, camy, 1.47, 0.5 * math.radians(70), 0.03, occluded, ex, ey, 0.09, hl, hw)
    expected = _missed_reference(bx, by, seen, *args)
    assert _missed_k(bx, by, seen, *args).tolist() == expected.tolist()


@pytest.mark.parametrize("seed", range(20))
def test_compiled_frame_geometry_is_the_python_one(seed):
    from eurobot_gym.world_model import _PLAYABLE, _pantry_counts_k, _to_map_k

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 20))
    det = rng.uniform(-1.5, 1.5, (n, 2))
    px, py, th = float(rng.uniform(0, 3)), float(rng.uniform(0, 2)), float(rng.uniform(-math.pi, math.pi))
    c, s = math.cos(th), math.sin(th)
    mx, my, rows = _to_map_k(det, px, py, c, s, *_PLAYABLE)
    expected = [(px + c * x - s * y, py + s * x + c * y) for x, y in det.tolist()]
    assert list(zip(mx.tolist(), my.tolist())) == expected  # the same bits
    g = rules.GRANARY
    assert rows.tolist() == [i for i, (x, y) in enumerate(expected)
                             if 0.0 < x < rules.TABLE_LENGTH and 0.0 < y < rules.TABLE_WIDTH and not g.contains(x, y)]
    # pantry squares (some overlapping, some points on an edge): counts by colour, and whether any lies inside
    sx, sy = rng.uniform(0, 3, 6), rng.uniform(0, 2, 6)
    mx[: n // 3] = sx[0] + 0.075
    my[: n // 3] = sy[0] - 0.01 * np.arange(n // 3)
    ours = rng.random(n) < 0.5
    counts = _pantry_counts_k(mx, my, ours, sx, sy, 0.075).tolist()
    for k in range(6):
        inside = [i for i in range(n) if abs(mx[i] - sx[k]) <= 0.075 and abs(my[i] - sy[k]) <= 0.075]
        assert counts[k] == [sum(ours[i] for i in inside), sum(not ours[i] for i in inside), int(bool(inside))]
