import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from nav_core.costmap import Costmap, CostmapConfig, square_footprint
from nav_core.geometry import Pose2D
from nav_core.grid import OCCUPIED, OccupancyGrid
from nav_core.planning import (
    GridPlanner,
    Path,
    PlanFailure,
    PlanFailureReason,
    PlannerConfig,
    astar,
)


def grid_from_art(art: str) -> np.ndarray:
    """Rows drawn top (highest y) first: '#' lethal, '.' free, digits = cost / 10."""
    rows = [r for r in art.strip().splitlines()]
    out = np.zeros((len(rows), len(rows[0])), dtype=np.uint8)
    for i, row in enumerate(reversed(rows)):
        for j, ch in enumerate(row.strip()):
            out[i, j] = 254 if ch == "#" else 0 if ch == "." else int(ch) * 10
    return out


def test_straight_line_exact_path_and_cost():
    costs = grid_from_art(
        """
        .....
        .....
        """
    )
    r = astar(costs, (0, 0), (4, 0))
    assert r.ok
    assert r.cells.tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]
    assert r.cost == 4.0


def test_wall_with_gap_exact_path():
    costs = grid_from_art(
        """
        ..#..
        ..#..
        .....
        """
    )
    r = astar(costs, (1, 2), (3, 2))
    # around the wall's lower end; no diagonal may clip the wall's corner cells
    assert r.cells.tolist() == [[1, 2], [1, 1], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2]]
    assert r.cost == 6.0


def test_no_corner_cutting_between_diagonal_obstacles():
    costs = grid_from_art(
        """
        .#
        #.
        """
    )
    r = astar(costs, (1, 0), (0, 1))
    assert isinstance(r, PlanFailure) and r.reason is PlanFailureReason.NO_PATH


def test_cost_weight_prefers_cheap_detour():
    costs = grid_from_art(
        """
        .....
        .999.
        .....
        """
    )
    straight = astar(costs, (0, 1), (4, 1), cost_weight=0.0)
    assert straight.cost == 4.0
    detour = astar(costs, (0, 1), (4, 1), cost_weight=3.0)
    # through the middle: 4 steps, 3 of them into cost 90: 1 + 3 * (1 + 3*90/252)
    through = 1 + 3 * (1 + 3 * 90 / 252)
    around = 2 * math.sqrt(2) + 2  # diagonal up, two across, diagonal down
    assert detour.cost == pytest.approx(min(through, around))
    assert all(costs[y, x] == 0 for x, y in detour.cells)


def test_typed_failures():
    costs = grid_from_art(
        """
        ..#..
        ..#..
        """
    )
    assert astar(costs, (0, 0), (4, 0)).reason is PlanFailureReason.NO_PATH
    assert astar(costs, (2, 0), (4, 0)).reason is PlanFailureReason.START_BLOCKED
    assert astar(costs, (0, 0), (2, 1)).reason is PlanFailureReason.GOAL_BLOCKED
    assert astar(costs, (-1, 0), (4, 0)).reason is PlanFailureReason.START_OFF_MAP
    assert astar(costs, (0, 0), (5, 0)).reason is PlanFailureReason.GOAL_OFF_MAP
    assert astar(costs, (0, 0), (1, 0), cost_weight=-1).reason is PlanFailureReason.INVALID_INPUT
    same = astar(costs, (1, 1), (1, 1))
    assert same.ok and same.cells.tolist() == [[1, 1]] and same.cost == 0.0


def reference_cost(costs: np.ndarray, start, goal, w: float) -> float:
    """Independent exact shortest path: scipy Dijkstra over the same cost model."""
    h, wd = costs.shape
    rows, cols, vals = [], [], []
    passable = costs < 253
    for y in range(h):
        for x in range(wd):
            if not passable[y, x]:
                continue
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
                nx, ny = x + dx, y + dy
                if not (0 <= nx < wd and 0 <= ny < h) or not passable[ny, nx]:
                    continue
                if dx and dy and not (passable[y, nx] and passable[ny, x]):
                    continue
                step = math.sqrt(2) if dx and dy else 1.0
                rows.append(y * wd + x)
                cols.append(ny * wd + nx)
                vals.append(step * (1 + w * costs[ny, nx] / 252))
    graph = coo_matrix((vals, (rows, cols)), shape=(h * wd, h * wd)).tocsr()
    dist = dijkstra(graph, indices=start[1] * wd + start[0])
    return float(dist[goal[1] * wd + goal[0]])


@st.composite
def random_maps(draw):
    h = draw(st.integers(2, 14))
    w = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    costs = rng.choice([0, 0, 0, 40, 120, 252, 253, 254], size=(h, w)).astype(np.uint8)
    cells = [(x, y) for y in range(h) for x in range(w) if costs[y, x] < 253]
    if len(cells) < 1:
        costs[0, 0] = 0
        cells = [(0, 0)]
    s = cells[draw(st.integers(0, len(cells) - 1))]
    g = cells[draw(st.integers(0, len(cells) - 1))]
    weight = draw(st.sampled_from([0.0, 1.0, 3.0, 10.0]))
    return costs, s, g, weight


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_maps())
def test_astar_cost_equals_dijkstra_and_avoids_lethal(case):
    costs, s, g, w = case
    ref = reference_cost(costs, s, g, w)
    r = astar(costs, s, g, cost_weight=w)
    if math.isinf(ref):
        assert isinstance(r, PlanFailure) and r.reason is PlanFailureReason.NO_PATH
        return
    assert r.ok
    assert r.cost == pytest.approx(ref, rel=1e-9, abs=1e-9)
    cells = r.cells
    assert tuple(cells[0]) == s and tuple(cells[-1]) == g
    assert all(costs[y, x] < 253 for x, y in cells)
    # the path's own cost, re-added step by step, is the reported cost
    total = 0.0
    for (x0, y0), (x1, y1) in zip(cells[:-1], cells[1:]):
        dx, dy = abs(x1 - x0), abs(y1 - y0)
        assert max(dx, dy) == 1
        if dx and dy:
            assert costs[y0, x1] < 253 and costs[y1, x0] < 253  # no corner cutting
        total += (math.sqrt(2) if dx and dy else 1.0) * (1 + w * costs[y1, x1] / 252)
    assert total == pytest.approx(r.cost, rel=1e-9)


# --- the planner in metres ---

def box_world(obstacle=None):
    grid = OccupancyGrid.from_extent(0.0, 0.0, 2.0, 1.0, 0.02)
    grid.fill_border(1)
    if obstacle is not None:
        grid.fill_rectangle(*obstacle)
    cfg = CostmapConfig(footprint=square_footprint(0.2, 0.2), inflation_radius=0.25)
    return Costmap(grid, cfg)


def test_planner_straight_path_in_metres():
    planner = GridPlanner(box_world())
    path = planner.plan(Pose2D(0.3, 0.5, 0.0), Pose2D(1.7, 0.5, 0.4))
    assert isinstance(path, Path)
    assert path.poses[0, :2] == pytest.approx((0.3, 0.5))
    assert path.poses[-1] == pytest.approx((1.7, 0.5, 0.4))
    assert path.length == pytest.approx(1.4, abs=1e-9)  # shortcut to one straight segment
    steps = np.hypot(*np.diff(path.xy, axis=0).T)
    assert np.all(steps <= 0.05 + 1e-9)


def test_planner_detour_keeps_clear_of_obstacle():
    cm = box_world(obstacle=(0.9, 0.0, 1.1, 0.7))
    planner = GridPlanner(cm)
    path = planner.plan(Pose2D(0.3, 0.3, 0.0), Pose2D(1.7, 0.3, 0.0))
    assert path.ok
    assert path.xy[:, 1].max() > 0.7  # goes over the wall
    for x, y in path.xy:
        assert cm.cost_at(x, y) < 253
    shortcut_free = GridPlanner(cm, PlannerConfig(use_shortcutting=False)).plan(Pose2D(0.3, 0.3), Pose2D(1.7, 0.3))
    assert path.length <= shortcut_free.length + 1e-9


def test_planner_start_escape_and_goal_tolerance():
    cm = box_world(obstacle=(0.9, 0.0, 1.1, 1.0))  # a full wall: the right half is unreachable
    planner = GridPlanner(cm, PlannerConfig(goal_tolerance=0.3))
    # start inside the inflation next to the border: escapes
    r = planner.plan(Pose2D(0.05, 0.5), Pose2D(0.5, 0.5))
    assert r.ok and r.poses[0, :2] == pytest.approx((0.05, 0.5))
    # goal on the far side of the wall: nearest reachable cell within 0.3 m
    r = planner.plan(Pose2D(0.3, 0.5), Pose2D(0.9, 0.5))
    assert r.ok
    end = r.poses[-1]
    assert 0.6 <= end[0] < 0.9 and cm.cost_at(end[0], end[1]) < 253
    far = planner.plan(Pose2D(0.3, 0.5), Pose2D(1.7, 0.5))
    assert isinstance(far, PlanFailure) and far.reason is PlanFailureReason.NO_PATH
    strict = GridPlanner(cm, PlannerConfig(start_escape_radius=0.0))
    assert strict.plan(Pose2D(0.05, 0.5), Pose2D(0.5, 0.5)).reason is PlanFailureReason.START_BLOCKED
    off = planner.plan(Pose2D(0.3, 0.5), Pose2D(5.0, 0.5))
    assert off.reason is PlanFailureReason.GOAL_OFF_MAP and "off the map" in off.message
    nan = planner.plan(Pose2D(math.nan, 0.5), Pose2D(0.5, 0.5))
    assert nan.reason is PlanFailureReason.INVALID_INPUT


def test_planner_is_deterministic():
    cm = box_world(obstacle=(0.9, 0.3, 1.1, 0.7))
    a = GridPlanner(cm).plan(Pose2D(0.3, 0.5), Pose2D(1.7, 0.5))
    b = GridPlanner(cm).plan(Pose2D(0.3, 0.5), Pose2D(1.7, 0.5))
    assert np.array_equal(a.poses, b.poses) and a.cost == b.cost


def test_table_nest_to_nest(table_costmap):
    planner = GridPlanner(table_costmap)
    path = planner.plan(Pose2D(0.3, 1.775), Pose2D(2.7, 1.775))
    assert path.ok
    # it must go below the granary (y >= 1.55 for 0.6 <= x <= 2.4) with the robot's half-width
    mid = path.xy[(path.xy[:, 0] > 0.6) & (path.xy[:, 0] < 2.4)]
    assert mid[:, 1].max() <= 1.55 - 0.15 + 1e-9
    assert 2.4 < path.length < 3.6


# --- degenerate inputs (never a crash, never a path through a lethal cell) ---

@pytest.mark.parametrize("fill", [0, 254])
def test_degenerate_uniform_maps(fill):
    costs = np.full((20, 30), fill, dtype=np.uint8)
    r = astar(costs, (1, 1), (28, 18))
    if fill == 0:
        assert r.ok and r.cost == pytest.approx(17 * math.sqrt(2) + 10)
    else:
        assert r.reason is PlanFailureReason.START_BLOCKED


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-1.0, 3.0), st.floats(-1.0, 3.0), st.floats(-1.0, 3.0), st.floats(-1.0, 3.0))
def test_planner_in_metres_never_crosses_lethal_and_fails_cleanly(seed, sx, sy, gx, gy):
    rng = np.random.default_rng(seed)
    grid = OccupancyGrid.from_extent(0.0, 0.0, 2.0, 1.5, 0.05)
    grid.data[rng.random(grid.shape) < rng.uniform(0, 0.3)] = OCCUPIED
    cm = Costmap(grid, CostmapConfig(footprint=square_footprint(0.1, 0.1), inflation_radius=0.15))
    result = GridPlanner(cm).plan(Pose2D(sx, sy), Pose2D(gx, gy))
    if isinstance(result, PlanFailure):
        assert isinstance(result.reason, PlanFailureReason) and result.message
        return
    assert np.all(np.isfinite(result.poses))
    # a start in collision escapes first; from the first passable pose on, no pose is lethal
    costs = [cm.cost_at(x, y) for x, y in result.xy]
    first = next((i for i, c in enumerate(costs) if c < 253), len(costs))
    assert all(c < 254 for c in costs[first:])
    if cm.cost_at(sx, sy) < 253:
        assert first == 0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_distance_field_matches_astar(seed):
    from nav_core.planning import distance_field

    rng = np.random.default_rng(seed)
    costs = rng.choice([0, 0, 0, 60, 200, 254], size=(12, 15)).astype(np.uint8)
    costs[0, 0] = 0
    field = distance_field(costs, (0, 0), cost_weight=2.0)
    for _ in range(5):
        gx, gy = int(rng.integers(15)), int(rng.integers(12))
        r = astar(costs, (0, 0), (gx, gy), cost_weight=2.0)
        if r.ok:
            assert field[gy, gx] == pytest.approx(r.cost)
        else:
            assert not np.isfinite(field[gy, gx]) or costs[gy, gx] >= 253


def test_a_planner_reusing_its_search_arrays_plans_as_a_fresh_one(table_costmap):
    """Plans in a row (found, substitute goals, unreachable) on one planner equal those of fresh planners."""
    rng = np.random.default_rng(5)
    reused = GridPlanner(table_costmap)
    for _ in range(40):
        start = Pose2D(*rng.uniform((0.1, 0.1), (2.9, 1.5)))
        goal = Pose2D(*rng.uniform((-0.2, -0.2), (3.2, 2.2)), float(rng.uniform(-3, 3)))
        a, b = reused.plan(start, goal), GridPlanner(table_costmap).plan(start, goal)
        assert type(a) is type(b)
        if isinstance(a, Path):
            assert np.array_equal(a.poses, b.poses) and a.cost == b.cost
        else:
            assert a == b


def test_path_points_every_spacing_along_the_cell_path():
    """The path kernel against the plain numpy construction: cell centres, the start and the
    exact goal at the ends, repeated points dropped, points every ``spacing`` of arc (np.interp),
    yaws towards the next point and the goal's yaw last."""
    from nav_core.planning import _path_poses

    rng = np.random.default_rng(3)
    res, ox, oy = 0.02, -0.1, 0.3
    for trial in range(400):
        k = int(rng.integers(1, 10))
        cells = np.cumsum(rng.integers(-3, 4, (k, 2)), axis=0) + 40
        if k > 2 and trial % 5 == 0:
            cells[2] = cells[1]
        start = (cells[0] + 0.5) * res + (ox, oy) + rng.normal(0.0, 0.01, 2)
        goal = (cells[-1] + 0.5) * res + (ox, oy) + rng.normal(0.0, 0.01, 2)
        exact, spacing, yaw = bool(trial % 2), float(rng.choice([0.03, 0.05, 0.1])), float(rng.normal())
        got = _path_poses(cells, res, ox, oy, *map(float, start), *map(float, goal), exact, spacing, yaw)

        xy = (cells + 0.5) * res + (ox, oy)
        xy[0] = start
        if exact:
            xy[-1] = goal
        seg = np.hypot(*np.diff(xy, axis=0).T)
        xy = xy[np.concatenate(([True], seg > 1e-12))]
        assert np.allclose(got[[0, -1], :2], xy[[0, -1]], rtol=0, atol=1e-12)
        if len(xy) == 1:
            assert got.shape == (1, 3) and got[0, 2] == yaw
            continue
        s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))
        n = max(1, math.ceil(s[-1] / spacing))
        t = np.linspace(0.0, s[-1], n + 1)
        want = np.column_stack((np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])))
        assert got.shape == (n + 1, 3)
        assert np.allclose(got[:, :2], want, rtol=0, atol=1e-12)
        d = np.diff(got[:, :2], axis=0)
        assert np.allclose(got[:-1, 2], np.arctan2(d[:, 1], d[:, 0]), rtol=0, atol=1e-12)
        assert got[-1, 2] == yaw
