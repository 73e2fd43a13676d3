import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.config import ConfigError
from nav_core.costmap import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    NO_INFORMATION,
    Costmap,
    CostmapConfig,
    inflate,
    square_footprint,
)
from nav_core.geometry import Pose2D
from nav_core.grid import OCCUPIED, UNKNOWN, MapMetaData, OccupancyGrid


def test_footprint_radii():
    cfg = CostmapConfig(footprint=square_footprint(0.30, 0.20))
    assert cfg.inscribed_radius == pytest.approx(0.10)
    assert cfg.circumscribed_radius == pytest.approx(math.hypot(0.15, 0.10))
    with pytest.raises(ConfigError, match="footprint"):
        CostmapConfig(footprint=((1.0, 1.0), (2.0, 1.0), (2.0, 2.0)))  # does not enclose the origin


def test_inflation_follows_nav2_formula_cell_by_cell():
    lethal = np.zeros((1, 12), dtype=bool)
    lethal[0, 0] = True
    res, r_in, r_inf, k = 0.1, 0.25, 0.75, 3.0
    costs, clearance = inflate(lethal, res, r_in, r_inf, k)
    for i in range(12):
        d = i * res
        if i == 0:
            expected = LETHAL_OBSTACLE
        elif d <= r_in:
            expected = INSCRIBED_INFLATED_OBSTACLE
        elif d <= r_inf:
            expected = int(math.floor(252 * math.exp(-k * (d - r_in))))
        else:
            expected = 0
        assert costs[0, i] == expected, i
        assert clearance[0, i] == pytest.approx(d)
    capped_costs, capped = inflate(lethal, res, r_in, r_inf, k, max_clearance=r_inf + res)
    assert np.array_equal(capped_costs, costs)
    assert capped[0, -1] == pytest.approx(r_inf + res)


def test_inflation_is_euclidean_in_2d():
    lethal = np.zeros((5, 5), dtype=bool)
    lethal[0, 0] = True
    _, clearance = inflate(lethal, 1.0, 0.5, 10.0, 1.0)
    assert clearance[3, 4] == pytest.approx(5.0)
    assert clearance[1, 1] == pytest.approx(math.sqrt(2))


def test_costmap_layers_mark_and_clear():
    grid = OccupancyGrid.from_extent(0, 0, 1.0, 1.0, 0.05)
    grid.data[:, 0] = OCCUPIED
    cm = Costmap(grid, CostmapConfig(footprint=square_footprint(0.1, 0.1), inflation_radius=0.2))
    assert cm.cost_at(0.01, 0.5) == LETHAL_OBSTACLE
    assert cm.cost_at(0.5, 0.5) == 0
    assert cm.mark_points(np.array([[0.52, 0.52], [5.0, 5.0], [np.nan, 0.1]])) == 1
    assert cm.cost_at(0.52, 0.52) == LETHAL_OBSTACLE
    assert cm.cost_at(0.57, 0.52) == INSCRIBED_INFLATED_OBSTACLE
    assert cm.clearance_at(0.62, 0.52) == pytest.approx(0.10)
    cm.clear_points(np.array([[0.52, 0.52]]))
    assert cm.cost_at(0.52, 0.52) == 0
    cm.mark_polygon(np.array([[0.6, 0.6], [0.8, 0.6], [0.8, 0.8], [0.6, 0.8]]))
    assert cm.cost_at(0.7, 0.7) == LETHAL_OBSTACLE
    cm.clear_obstacles()
    assert cm.cost_at(0.7, 0.7) == 0
    assert cm.cost_at(-0.1, 0.5) == LETHAL_OBSTACLE  # off the grid


def test_unknown_space_tracking():
    grid = OccupancyGrid.from_extent(0, 0, 1.0, 1.0, 0.1)
    grid.data[5, 5] = UNKNOWN
    assert Costmap(grid).cost_at(0.55, 0.55) == 0
    tracked = Costmap(grid, CostmapConfig(track_unknown_space=True))
    assert tracked.cost_at(0.55, 0.55) == NO_INFORMATION


def test_footprint_collision_check_square_robot():
    grid = OccupancyGrid.from_extent(0, 0, 2.0, 2.0, 0.01)
    grid.data[100, 120] = OCCUPIED  # obstacle at (1.205, 1.005)
    cm = Costmap(grid)  # 0.30 x 0.30 robot: inscribed 0.15, circumscribed 0.212
    assert cm.in_collision(Pose2D(1.1, 1.0, 0.0))  # inside the inscribed circle
    assert not cm.in_collision(Pose2D(0.9, 1.0, 0.0))  # 0.3 m away
    # 0.18 m away along a diagonal: outside the inscribed circle; square's corner reaches it
    d = 0.18 / math.sqrt(2)
    pose_corner = Pose2D(1.205 - d, 1.005 - d, 0.0)
    pose_edge = Pose2D(1.205 - d, 1.005 - d, math.pi / 4)
    assert cm.in_collision(pose_corner)
    assert not cm.in_collision(pose_edge)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_windowed_updates_equal_full_inflation(seed):
    rng = np.random.default_rng(seed)
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    grid.fill_border(1)
    grid.fill_rectangle(0.6, 1.55, 2.4, 2.0)
    cfg = CostmapConfig(inflation_radius=0.2, cost_scaling_factor=8.0)
    incremental = Costmap(grid, cfg)
    incremental.costs  # first full update
    for _ in range(6):
        if rng.random() < 0.3:
            incremental.clear_obstacles()
        x, y = rng.uniform(-0.1, 3.0), rng.uniform(-0.1, 2.0)
        incremental.mark_polygon(np.array([[x, y], [x + 0.3, y], [x + 0.3, y + 0.3], [x, y + 0.3]]))
        if rng.random() < 0.5:
            incremental.mark_points(rng.uniform((0, 0), (3.0, 2.0), (2, 2)))
        if rng.random() < 0.5:
            incremental.clear_points(rng.uniform((0, 0), (3.0, 2.0), (20, 2)))
        full = Costmap(grid, cfg)
        full._obstacles[:] = incremental.obstacle_mask
        assert np.array_equal(incremental.costs, full.costs)
        assert np.allclose(incremental.clearance, full.clearance)


def test_a_local_change_reinflates_only_a_window():
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    cm = Costmap(grid)
    cm.costs
    assert (cm.full_updates, cm.window_updates) == (1, 0)
    cm.mark_polygon(np.array([[1.4, 0.9], [1.6, 0.9], [1.6, 1.1], [1.4, 1.1]]))
    assert cm.cost_at(1.5, 1.0) == LETHAL_OBSTACLE
    assert (cm.full_updates, cm.window_updates) == (1, 1)
    cm.costs  # nothing changed: no work
    assert (cm.full_updates, cm.window_updates) == (1, 1)


def _union_inflation(cm: Costmap) -> tuple[np.ndarray, np.ndarray]:
    """Costs and clearance of the union of all layers, inflated at once (the reference)."""
    lethal = cm._static_lethal | cm.obstacle_mask | cm.keepout_mask
    costs, clearance = inflate(lethal, cm.resolution, cm.inscribed_radius, cm.config.inflation_radius,
                               cm.config.cost_scaling_factor, cm.max_clearance)
    if cm.config.track_unknown_space:
        costs[cm._unknown & (costs < INSCRIBED_INFLATED_OBSTACLE)] = NO_INFORMATION
    return costs, clearance


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_layered_inflation_is_bit_identical_to_inflating_the_union(seed):
    """max(inflated static + keep-out, inflated obstacle layer) == inflate(union), exactly,
    for rotated footprints, scattered points, keep-out squares and unknown space."""
    rng = np.random.default_rng(seed)
    res = float(rng.choice([0.02, 0.03, 0.05]))
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, res)
    grid.fill_border(1)
    grid.fill_rectangle(0.6, 1.55, 2.4, 2.0)
    grid.data[rng.random(grid.shape) < 0.005] = UNKNOWN
    cfg = CostmapConfig(inflation_radius=float(rng.uniform(0.16, 0.5)), cost_scaling_factor=float(rng.uniform(1, 12)),
                        track_unknown_space=bool(rng.random() < 0.5))
    cm = Costmap(grid, cfg)
    if rng.random() < 0.5:
        cm.costs
    for _ in range(6):
        if rng.random() < 0.3:
            cm.clear_obstacles()
        x, y, a = rng.uniform(-0.1, 3.0), rng.uniform(-0.1, 2.0), rng.uniform(0, np.pi)
        c, s = np.cos(a), np.sin(a)
        square = np.array([[-0.15, -0.15], [0.15, -0.15], [0.15, 0.15], [-0.15, 0.15]]) @ [[c, s], [-s, c]] + (x, y)
        if rng.random() < 0.5:
            cm.set_obstacle_polygon(square)
        else:
            cm.mark_polygon(square)
        if rng.random() < 0.5:
            cm.mark_points(rng.uniform((0, 0), (3.0, 2.0), (int(rng.integers(1, 40)), 2)))
        if rng.random() < 0.5:
            cm.clear_points(rng.uniform((0, 0), (3.0, 2.0), (20, 2)))
        if rng.random() < 0.3:
            corners = [rng.uniform((0, 0), (3.0, 2.0)) for _ in range(int(rng.integers(0, 4)))]
            cm.set_keepout([np.array([[u, v], [u + 0.05, v], [u + 0.05, v + 0.05], [u, v + 0.05]]) for u, v in corners])
        costs, clearance = _union_inflation(cm)
        assert np.array_equal(cm.costs, costs)
        assert np.array_equal(cm.clearance, clearance)


def test_static_and_keepout_inflation_equals_scipy_inflate_bit_for_bit():
    """The base layers' numba EDT through the cost and clearance tables gives inflate()'s costs
    and clearances exactly (random maps of several densities, an empty one among them)."""
    from nav_core.costmap import _capped_squared_distance

    cm = Costmap(OccupancyGrid(MapMetaData(0.02, 60, 40)), CostmapConfig(footprint=square_footprint(0.3, 0.3)))
    rng = np.random.default_rng(11)
    for density in (0.0, 0.002, 0.01, 0.05, 0.3):
        lethal = rng.random((37, 53)) < density
        want_costs, want_clearance = inflate(lethal, cm.resolution, cm.inscribed_radius,
                                             cm.config.inflation_radius, cm.config.cost_scaling_factor,
                                             cm.max_clearance)
        d2 = _capped_squared_distance(lethal, cm._reach, cm._d2_cap)
        assert np.array_equal(cm._lut_cost[d2], want_costs)
        assert np.array_equal(cm._lut_clearance[d2], want_clearance)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_layers_near_are_exact_within_the_radius_and_catch_up_on_a_full_read(seed):
    """A moving obstacle far from the query point is not re-inflated at each move; the cells within
    the radius match a costmap updated at every move, and so does the whole map once read."""
    rng = np.random.default_rng(seed)
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    grid.fill_border(1)
    lazy, eager = Costmap(grid), Costmap(grid)
    lazy.costs
    eager.costs
    x, y = rng.uniform(0.2, 2.8), rng.uniform(0.2, 1.8)
    qx, qy, radius = rng.uniform(0.2, 2.8), rng.uniform(0.2, 1.8), rng.uniform(0.1, 0.8)
    xs, ys = np.meshgrid((np.arange(150) + 0.5) * 0.02, (np.arange(100) + 0.5) * 0.02)
    near = np.hypot(xs - qx, ys - qy) <= radius
    for _ in range(12):
        x, y = np.clip((x, y) + rng.normal(0, 0.05, 2), 0.2, 2.8)
        square = np.array([[x - 0.15, y - 0.15], [x + 0.15, y - 0.15], [x + 0.15, y + 0.15], [x - 0.15, y + 0.15]])
        lazy.set_obstacle_polygon(square)
        eager.set_obstacle_polygon(square)
        costs, clearance = lazy.layers_near(qx, qy, radius)
        assert np.array_equal(costs[near], eager.costs[near])
        assert np.array_equal(clearance[near], eager.clearance[near])
    assert np.array_equal(lazy.costs, eager.costs) and np.array_equal(lazy.clearance, eager.clearance)
    assert lazy.window_updates <= eager.window_updates  # far moves waited, and were caught up together


def test_layers_near_reinflates_a_change_within_reach():
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    cm = Costmap(grid)
    cm.costs
    cm.mark_polygon(np.array([[2.4, 1.4], [2.6, 1.4], [2.6, 1.6], [2.4, 1.6]]))
    costs, _ = cm.layers_near(0.5, 0.5, 0.5)  # far: waits
    assert costs[75, 125] == 0 and cm.window_updates == 0
    costs, _ = cm.layers_near(2.0, 1.5, 0.1)  # the inflation reaches 0.36 m around the box: near
    assert costs[75, 125] == LETHAL_OBSTACLE and cm.window_updates == 1


def test_a_set_polygon_is_drawn_when_the_layer_is_next_used():
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    cm = Costmap(grid)
    square = np.array([[1.0, 1.0], [1.2, 1.0], [1.2, 1.2], [1.0, 1.2]])
    for dx in (0.0, 0.5, 1.0):  # only the last one is ever drawn
        cm.set_obstacle_polygon(square + (dx, 0.0))
    assert cm.obstacle_mask.sum() == 100 and cm.obstacle_mask[55, 105] and not cm.obstacle_mask[55, 55]
    assert cm.obstacle_bounds == (50, 61, 100, 111)  # the polygon's window (its far edges lie on cell edges)
    cm.set_obstacle_polygon(square)
    cm.mark_points(np.array([[2.5, 0.5]]))  # drawing first, then the point: both are there
    assert cm.obstacle_mask[55, 55] and cm.obstacle_mask[25, 125] and not cm.obstacle_mask[55, 105]
    cm.set_obstacle_polygon(square + (0.5, 0.0))
    cm.clear_obstacles()  # the pending polygon is dropped with the rest
    assert not cm.obstacle_mask.any() and cm.cost_at(1.6, 1.1) == 0
    with pytest.raises(ValueError, match="3 vertices"):
        cm.set_obstacle_polygon(square[:2])


def test_clear_flat_cells_equals_clear_points_on_the_cell_centres():
    """Clearing cells by flat index leaves the layer, costs and clearances clear_points leaves for
    the same cells' centres; an index off the grid is refused."""
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    rng = np.random.default_rng(5)
    by_points, by_index = Costmap(grid), Costmap(grid)
    w, h = grid.info.width, grid.info.height
    for _ in range(20):
        pts = rng.uniform((0, 0), (3.0, 2.0), (int(rng.integers(1, 40)), 2))
        by_points.mark_points(pts)
        by_index.mark_points(pts)
        by_points.costs, by_index.costs
        flat = rng.integers(0, w * h, int(rng.integers(0, 30)))
        mask = by_index.obstacle_mask.reshape(-1)
        flat = np.concatenate((flat, np.flatnonzero(mask)[: int(rng.integers(0, 5))]))
        centres = grid.info.grid_to_world_array(np.column_stack((flat % w, flat // w)))
        assert by_points.clear_points(centres) == by_index.clear_flat_cells(flat) == len(flat)
        assert np.array_equal(by_points.obstacle_mask, by_index.obstacle_mask)
        assert np.array_equal(by_points.costs, by_index.costs)
        assert np.array_equal(by_points.clearance, by_index.clearance)
    with pytest.raises(ValueError, match="flat cell indices"):
        by_index.clear_flat_cells(np.array([w * h]))


def test_mark_flat_cells_equals_mark_points_on_the_cell_centres():
    """Marking cells by flat index leaves the layer, bounds, costs and clearances mark_points leaves
    for the same cells' centres; an index off the grid is refused and marks nothing."""
    grid = OccupancyGrid.from_extent(0, 0, 3.0, 2.0, 0.02)
    rng = np.random.default_rng(6)
    by_points, by_index = Costmap(grid), Costmap(grid)
    w, h = grid.info.width, grid.info.height
    for _ in range(20):
        flat = rng.integers(0, w * h, int(rng.integers(0, 30)))
        if rng.random() < 0.3:  # clustered, as a body's returns are
            flat = (flat[:1] + rng.integers(-3, 4, len(flat)) * (w + 1)).clip(0, w * h - 1) if len(flat) else flat
        centres = grid.info.grid_to_world_array(np.column_stack((flat % w, flat // w)))
        assert by_points.mark_points(centres) == by_index.mark_flat_cells(flat) == len(flat)
        assert np.array_equal(by_points.obstacle_mask, by_index.obstacle_mask)
        assert by_points.obstacle_bounds == by_index.obstacle_bounds
        assert np.array_equal(by_points.costs, by_index.costs)
        assert np.array_equal(by_points.clearance, by_index.clearance)
        gone = rng.integers(0, w * h, 10)
        by_points.clear_flat_cells(gone)
        by_index.clear_flat_cells(gone)
    before = by_index.obstacle_mask.copy()
    for bad in ([w * h], [-1], [0, w * h + 5]):
        with pytest.raises(ValueError, match="flat cell indices"):
            by_index.mark_flat_cells(np.array(bad))
    assert np.array_equal(by_index.obstacle_mask, before)
