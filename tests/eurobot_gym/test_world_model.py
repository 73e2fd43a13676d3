import math

import pytest

from eurobot_gym.messages import CrateDetection, PantryDetection
from eurobot_gym.rules import Team
from eurobot_gym.world_model import WorldModel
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
