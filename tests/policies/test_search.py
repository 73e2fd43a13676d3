"""The option search on small hand-made tables whose best plan is known by hand or by brute force."""

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.search import (CrateSpot, OptionTimes, PantrySpot, SearchConfig, StepKind, Table, delivery_gain,
                             search)

# fetch = 1 + 2 d, deliver = 1 + d: driving to a crate costs twice what driving to a pantry does
TIMES = OptionTimes(fetch_s=1.0, fetch_per_m=2.0, deliver_s=1.0, deliver_per_m=1.0, park_saving_s=0.0)
EXACT = SearchConfig(beam_width=100_000, fetch_branching=10, fetch_stop=0.0, deliver_stop=0.0, margin_s=0.0,
                     park=False, nest=False)
FAR = (9.0, 9.0)  # a nest nobody drives to


def kinds(plan):
    return [(s.kind, s.target) for s in plan.steps]


def test_delivery_gain_counts_the_strict_majority():
    assert delivery_gain(0, 0) == 8  # the first crate wins an empty pantry
    assert delivery_gain(1, 0) == 3  # the majority is ours already
    assert delivery_gain(0, 1) == 3  # 1 - 1: no strict majority
    assert delivery_gain(1, 1) == 8  # 2 - 1
    assert delivery_gain(0, 2) == 3


def test_three_crates_one_pantry_capacity_two_takes_the_near_crate_first():
    # pantry P at the robot; crates A (1, 0), B (2, 1), C (0, 4).
    # A then B: fetch A 1 + 2 = 3, fetch B 1 + 2 sqrt 2 = 3.83, deliver from B 1 + sqrt 5 = 3.24, deliver 1:
    #   11 points at 11.06 s.  B then A: 5.47 + 3.83 + 2 + 1 = 12.30 s.  C alone: 9 + 5 = 14 s for 8.
    # With 11.5 s, only A then B then two deliveries makes 11 points.
    table = Table((0.0, 0.0), 11.5, (CrateSpot(1, 1.0, 0.0), CrateSpot(2, 2.0, 1.0), CrateSpot(3, 0.0, 4.0)),
                  (PantrySpot(0, 0.0, 0.0),), FAR, capacity=2)
    plan = search(table, TIMES, EXACT)
    assert plan.points == 11
    assert kinds(plan) == [(StepKind.FETCH, 1), (StepKind.FETCH, 2), (StepKind.DELIVER, 0), (StepKind.DELIVER, 0)]
    assert plan.time_s == pytest.approx(3 + 1 + 2 * math.sqrt(2) + 1 + math.sqrt(5) + 1)
    assert plan.complete


def test_with_time_for_either_order_the_quicker_is_chosen():
    table = Table((0.0, 0.0), 13.0, (CrateSpot(1, 1.0, 0.0), CrateSpot(2, 2.0, 1.0), CrateSpot(3, 0.0, 4.0)),
                  (PantrySpot(0, 0.0, 0.0),), FAR, capacity=2)
    plan = search(table, TIMES, EXACT)
    assert plan.points == 11 and [s.target for s in plan.steps[:2]] == [1, 2]


def test_capacity_one_delivers_each_crate_before_the_next():
    # A, deliver: 3 + 2 = 5 s for 8 points; then B from the pantry: 5.47 + 3.24 > 11.5 - 5
    table = Table((0.0, 0.0), 11.5, (CrateSpot(1, 1.0, 0.0), CrateSpot(2, 2.0, 1.0)),
                  (PantrySpot(0, 0.0, 0.0),), FAR, capacity=1)
    plan = search(table, TIMES, EXACT)
    assert plan.points == 8 and kinds(plan) == [(StepKind.FETCH, 1), (StepKind.DELIVER, 0)]


def test_an_empty_pantry_is_worth_the_longer_drive():
    # one crate held; pantry 0 next to us holds one of theirs (3 points), pantry 1 two metres off is empty (8)
    table = Table((0.0, 0.0), 10.0, (), (PantrySpot(0, 0.5, 0.0, 0, 1), PantrySpot(1, 2.0, 0.0)), FAR, carried=1)
    plan = search(table, TIMES, EXACT)
    assert plan.points == 8 and kinds(plan) == [(StepKind.DELIVER, 1)]


def test_a_second_crate_takes_back_a_tied_pantry():
    table = Table((0.0, 0.0), 10.0, (), (PantrySpot(0, 0.5, 0.0, 1, 1), PantrySpot(1, 0.6, 0.0, 1, 0)), FAR,
                  carried=1)
    plan = search(table, TIMES, EXACT)
    assert plan.points == 8 and kinds(plan) == [(StepKind.DELIVER, 0)]


def test_a_full_pantry_takes_no_more_crates():
    table = Table((0.0, 0.0), 10.0, (), (PantrySpot(0, 0.5, 0.0, 0, 2),), FAR, carried=1)
    assert search(table, TIMES, SearchConfig(pantry_capacity=2, park=False, nest=False)).points == 0
    assert search(table, TIMES, SearchConfig(pantry_capacity=3, park=False, nest=False)).points == 3


def test_parking_ends_the_plan_when_it_fits_before_the_end():
    # park = deliver's fit: 1 + d. Nest 3 m away: 4 s. One crate held, pantry 1 m off on the way.
    cfg = SearchConfig(fetch_stop=0.0, deliver_stop=0.0, margin_s=0.5, nest=False)
    table = Table((0.0, 0.0), 6.6, (), (PantrySpot(0, 1.0, 0.0),), (3.0, 0.0), carried=1)
    plan = search(table, TIMES, cfg)  # deliver 2 s, park from (1, 0): 3 s, 0.5 s margin: 5.5 <= 6.6
    assert plan.points == 18 and kinds(plan) == [(StepKind.DELIVER, 0), (StepKind.PARK, -1)]
    plan = search(Table((0.0, 0.0), 5.0, (), (PantrySpot(0, 1.0, 0.0),), (3.0, 0.0), carried=1), TIMES, cfg)
    assert plan.points == 10 and kinds(plan) == [(StepKind.PARK, -1)]  # 10 for parking beats 8 for the crate


def test_nest_delivery_counts_two_up_to_six():
    cfg = SearchConfig(fetch_stop=0.0, deliver_stop=0.0, park=False)
    plan = search(Table((0.0, 0.0), 10.0, (), (), (1.0, 0.0), carried=2, nest_crates=5), TIMES, cfg)
    assert plan.points == 2 and kinds(plan) == [(StepKind.NEST, -1)]


def test_the_budget_stops_the_search_with_a_plan():
    crates = tuple(CrateSpot(i, 0.1 * i, 0.5) for i in range(12))
    table = Table((0.0, 0.0), 100.0, crates, (PantrySpot(0, 1.0, 1.0), PantrySpot(1, 2.0, 1.0)), FAR)
    cut = search(table, TIMES, SearchConfig(budget_s=0.0))
    full = search(table, TIMES, SearchConfig())
    assert not cut.complete and full.complete
    assert cut.generated == 1 + 6  # the root and its first layer: the 6 nearest crates
    assert full.points > cut.points == 10  # parking at once is the best the first layer knows


def test_times_load_from_the_calibrated_file():
    t = OptionTimes.load()
    assert t.fetch(1.0) > t.fetch(0.0) > 0.0 and t.deliver(1.0) > t.deliver(0.0) > 0.0
    assert t.park(1.0) == pytest.approx(t.deliver(1.0) - t.park_saving_s)


def brute_force(table: Table, times: OptionTimes) -> int:
    """Every sequence of options, recursively (no beam, no merging): the best points."""
    def go(x, y, t, carried, left, ours, total):
        best = 0
        if carried < table.capacity:
            for i in left:
                c = table.crates[i]
                end = t + times.fetch(math.hypot(c.x - x, c.y - y))
                if end <= table.time_left:
                    best = max(best, go(c.x, c.y, end, carried + 1, left - {i}, ours, total))
        if carried:
            for j, p in enumerate(table.pantries):
                end = t + times.deliver(math.hypot(p.x - x, p.y - y))
                if total[j] < 4 and end <= table.time_left:
                    gain = delivery_gain(ours[j], total[j] - ours[j])
                    best = max(best, gain + go(p.x, p.y, end, carried - 1, left,
                                               ours[:j] + (ours[j] + 1,) + ours[j + 1:],
                                               total[:j] + (total[j] + 1,) + total[j + 1:]))
        return best

    return go(*table.robot, 0.0, table.carried, frozenset(range(len(table.crates))),
              tuple(p.ours for p in table.pantries), tuple(p.ours + p.theirs for p in table.pantries))


point = st.tuples(st.integers(0, 20), st.integers(0, 20)).map(lambda p: (p[0] / 10, p[1] / 10))


def test_batch_radius_zero_does_not_force_a_crate_on_the_same_spot():
    """Two crates on one spot, time for one trip: with batch_radius 0 (off) the search may deliver the
    first crate at once instead of being made to fetch its twin (hypothesis found this case)."""
    table = Table((0.0, 0.0), 6.0, (CrateSpot(0, 0.1, 1.0), CrateSpot(1, 0.1, 1.0)),
                  (PantrySpot(0, 0.0, 0.0, 0, 0),), FAR, capacity=2)
    assert search(table, TIMES, EXACT).points == brute_force(table, TIMES) == 8


@settings(max_examples=25, deadline=None)
@given(crates=st.lists(point, min_size=1, max_size=4), pantries=st.lists(point, min_size=1, max_size=2),
       theirs=st.integers(0, 2), time_left=st.integers(4, 24), capacity=st.integers(1, 3))
def test_a_wide_beam_finds_what_brute_force_finds(crates, pantries, theirs, time_left, capacity):
    table = Table((0.0, 0.0), float(time_left), tuple(CrateSpot(i, x, y) for i, (x, y) in enumerate(crates)),
                  tuple(PantrySpot(j, x, y, 0, theirs if j == 0 else 0) for j, (x, y) in enumerate(pantries)), FAR,
                  capacity=capacity)
    plan = search(table, TIMES, EXACT)
    assert plan.points == brute_force(table, TIMES)
    assert plan.time_s <= time_left


def test_a_narrow_lead_counts_its_hold():
    assert delivery_gain(0, 0, hold=0.5) == 3 + 2.5  # a lead of one: half the majority
    assert delivery_gain(1, 0, hold=0.5) == 3 + 2.5  # a lead of two: the rest of it
    assert delivery_gain(0, 1, hold=0.5) == 3  # a tie
    # one crate held, two empty pantries equally far: the one whose lead holds
    table = Table((0.0, 0.0), 10.0, (), (PantrySpot(0, 1.0, 0.0, hold=0.4), PantrySpot(1, -1.0, 0.0, hold=0.9)), FAR,
                  carried=1)
    plan = search(table, TIMES, EXACT)
    assert kinds(plan) == [(StepKind.DELIVER, 1)] and plan.points == pytest.approx(3 + 4.5)


def test_batching_fetches_the_near_crate_before_any_delivery():
    # one crate held, one 0.25 m off, an empty pantry at the robot, 3 s left: time for one delivery only.
    # Delivering at once: 8 points in 1 s; fetching first (1.5 s) then delivering (1.25 s): 8 in 2.75 s
    table = Table((0.0, 0.0), 3.0, (CrateSpot(1, 0.25, 0.0),), (PantrySpot(0, 0.0, 0.0),), FAR, carried=1)
    free = search(table, TIMES, EXACT)
    batched = search(table, TIMES, dataclasses.replace(EXACT, batch_radius=0.3))
    assert free.points == batched.points == 8
    assert free.time_s == pytest.approx(1.0) and batched.time_s == pytest.approx(2.75)
    assert free.steps[0].kind is StepKind.DELIVER and batched.steps[0].kind is StepKind.FETCH
