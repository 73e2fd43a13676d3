import numpy as np

from eurobot_gym import rules
from eurobot_gym.rules import Team
from eurobot_gym.scoring import CrateOnTable, score_table

B, Y = Team.BLUE, Team.YELLOW


def at_pantry(pid, colour, dx=0.0, holder=None):
    x, y = rules.PANTRIES[pid].centre
    return CrateOnTable(x + dx, y, colour, holder)


def square(cx, cy, half=0.15):
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def test_crates_in_pantry_and_strict_majority():
    s = score_table([at_pantry(0, B), at_pantry(0, B, 0.05), at_pantry(0, Y, -0.05)])
    assert s[B].pantry_crates == 6 and s[B].pantry_majorities == 5
    assert s[Y].pantry_crates == 3 and s[Y].pantry_majorities == 0
    tie = score_table([at_pantry(1, B), at_pantry(1, Y, 0.05)])
    assert tie[B].pantry_majorities == 0 and tie[Y].pantry_majorities == 0
    spread = score_table([at_pantry(2, B), at_pantry(3, B)])
    assert spread[B].total == 2 * 3 + 2 * 5


def test_crate_outside_pantry_and_held_crates_do_not_count():
    x, y = rules.PANTRIES[0].centre
    s = score_table([CrateOnTable(x + 0.11, y, B), at_pantry(0, B, holder=B)])
    assert s[B].total == 0


def test_nest_crates_capped_at_six():
    nx, ny = rules.NESTS[B].centre
    crates = [CrateOnTable(nx - 0.2 + 0.05 * i, ny - 0.15, Y if i % 2 else B) for i in range(8)]
    s = score_table(crates)
    assert s[B].nest_crates == 2 * 6
    assert s[Y].nest_crates == 0  # the yellow team's crates in the blue nest count for no one


def test_robot_fully_partly_or_not_in_nest():
    nx, ny = rules.NESTS[B].centre
    n = rules.NESTS[B]
    full = score_table([], {B: square(nx, ny), Y: square(1.5, 1.0)})
    assert full[B].robot_in_nest == 10 and full[Y].robot_in_nest == 0
    partly = score_table([], {B: square(n.x_min, ny)})
    assert partly[B].robot_in_nest == 5
    assert score_table([], {B: square(1.5, 1.0)})[B].robot_in_nest == 0


def test_total_adds_every_rule():
    nx, ny = rules.NESTS[Y].centre
    s = score_table([at_pantry(4, Y), CrateOnTable(nx, ny - 0.1, B)], {Y: square(nx, ny)})
    assert s[Y].total == 3 + 5 + 2 + 10


def test_written_out_zone_tests_are_rect_contains_edges_included():
    from types import SimpleNamespace

    from eurobot_gym import rules
    from eurobot_gym.opponent import _in_any_pantry
    from eurobot_gym.scoring import crate_pantry
    from eurobot_gym.world.physics import _in_scoring_zone
    from eurobot_gym.world_model import _in_pantry

    xs = sorted({v for p in rules.PANTRIES for v in (p.rect.x_min, p.rect.x_max)} | {0.0, 0.3, 1.5, 2.9})
    ys = sorted({v for p in rules.PANTRIES for v in (p.rect.y_min, p.rect.y_max)} | {0.1, 1.0, 1.8})
    pts = [(x + d, y + e) for x in xs for y in ys for d in (-1e-9, 0.0, 1e-9) for e in (-1e-9, 0.0, 1e-9)]
    inside = 0
    for x, y in pts:
        expected = next((p.id for p in rules.PANTRIES if p.rect.contains(x, y)), None)
        assert crate_pantry(x, y) == expected and _in_pantry(x, y) == expected
        assert _in_any_pantry(SimpleNamespace(x=x, y=y)) is (expected is not None)
        zone = expected is not None or any(n.contains(x, y) for n in rules.NESTS.values())
        assert _in_scoring_zone(x, y) is zone
        inside += expected is not None
    assert 0 < inside < len(pts)
