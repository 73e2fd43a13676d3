"""Obstacle layer: marking from scans, ray-traced clearing, range limits, on small hand-made rooms."""

import math

import numpy as np
import pytest

from nav_core.config import ConfigError
from nav_core.costmap import LETHAL_OBSTACLE, Costmap
from nav_core.geometry import Pose2D
from nav_core.grid import OccupancyGrid
from nav_core.laser import LaserScan
from nav_core.obstacle_layer import ObstacleLayer, ObstacleLayerConfig
from nav_core.planning import GridPlanner, Path
from nav_core.raycast import raycast_segments, rectangle_segments

RES = 0.05
# a 2 x 2 m room: the grid's outer ring of cells is the wall, whose inner faces are at 0.05 and 1.95
WALLS = rectangle_segments(RES, RES, 2.0 - RES, 2.0 - RES)
# a 0.2 m box (the opponent) whose near face x = 1.125 runs through the middle of cell column 22
BOX = rectangle_segments(1.125, 0.9, 1.325, 1.1)


def room_costmap() -> Costmap:
    grid = OccupancyGrid.from_extent(0.0, 0.0, 2.0, 2.0, RES)
    grid.fill_border(1)
    return Costmap(grid)


def scan_at(pose: Pose2D, *extra: np.ndarray, n_beams: int = 360, range_max: float = 3.5) -> LaserScan:
    """A noise-free scan of the room (and extra segments) from ``pose``; no-return beams read inf."""
    inc = 2.0 * math.pi / n_beams
    angles = -math.pi + inc * np.arange(n_beams)
    segments = np.vstack((WALLS, *extra)) if extra else WALLS
    ranges = raycast_segments(pose.x, pose.y, angles + pose.theta, segments, range_max)
    ranges[ranges >= range_max] = np.inf
    return LaserScan(-math.pi, inc, ranges, 0.05, range_max)


def marked_cells(costmap: Costmap) -> set[tuple[int, int]]:
    """Obstacle-layer cells as (ix, iy)."""
    return {(int(ix), int(iy)) for iy, ix in np.argwhere(costmap.obstacle_mask)}


POSE = Pose2D(0.4, 1.0, 0.0)


def test_box_face_is_marked_exactly_and_walls_are_not():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    result = layer.update(POSE, scan_at(POSE, BOX))
    # from (0.4, 1.0) the face x = 1.125 spans +-7.85 degrees: the 15 beams at 0..+-7 degrees
    # end at y = 1 +- 0.725 tan(a) in [0.911, 1.089]: cells iy 18..21 of column 22
    assert marked_cells(costmap) == {(22, 18), (22, 19), (22, 20), (22, 21)}
    assert result.marked == 15
    assert result.cleared == 0
    assert result.traced == 360


def test_planner_costs_rise_at_the_box_and_the_path_goes_around():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    planner = GridPlanner(costmap)
    start, goal = Pose2D(0.4, 1.0), Pose2D(1.7, 1.0)
    before = costmap.costs.copy()
    assert costmap.cost_at(1.13, 1.0) == 0
    straight = planner.plan(start, goal)
    assert isinstance(straight, Path)
    assert np.max(np.abs(straight.xy[:, 1] - 1.0)) < 1e-6  # nothing in the way: a straight line

    layer.update(POSE, scan_at(POSE, BOX))
    assert costmap.cost_at(1.13, 1.0) == LETHAL_OBSTACLE
    assert np.all(costmap.costs >= before)
    assert np.count_nonzero(costmap.costs > before) > 20  # inflation around the marks
    around = planner.plan(start, goal)
    assert isinstance(around, Path)
    # the path leaves the straight line to pass the marked face with clearance
    near_face = np.abs(around.xy[:, 0] - 1.125) < 0.05
    assert np.all(np.abs(around.xy[near_face, 1] - 1.0) > 0.15)
    assert all(costmap.cost_at(x, y) < LETHAL_OBSTACLE for x, y in around.xy)


def test_obstacle_is_cleared_once_beams_pass_through_its_place():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    layer.update(POSE, scan_at(POSE, BOX))
    assert len(marked_cells(costmap)) == 4
    # the opponent drove away: the same beams now reach the far wall through those cells
    result = layer.update(POSE, scan_at(POSE))
    assert marked_cells(costmap) == set()
    assert result.cleared == 4
    assert result.marked == 0
    assert costmap.cost_at(1.13, 1.0) == 0


def test_obstacle_still_in_view_is_kept():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    scan = scan_at(POSE, BOX)
    layer.update(POSE, scan)
    layer.update(POSE, scan)  # a second identical scan: its rays stop at the face, nothing clears it
    assert marked_cells(costmap) == {(22, 18), (22, 19), (22, 20), (22, 21)}


def test_a_moved_obstacle_is_forgotten_where_it_was_and_marked_where_it_is():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    layer.update(POSE, scan_at(POSE, BOX))
    moved = rectangle_segments(1.125, 0.4, 1.325, 0.6)  # the box drove 0.5 m down
    layer.update(POSE, scan_at(POSE, moved))
    cells = marked_cells(costmap)
    assert all(iy < 18 for _, iy in cells)  # nothing left of the old face
    assert (22, 9) in cells or (22, 10) in cells


def test_obstacle_max_range_is_respected():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(obstacle_max_range=0.7))
    result = layer.update(POSE, scan_at(POSE, BOX))  # the face is 0.725 m away
    assert result.marked == 0
    assert marked_cells(costmap) == set()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(obstacle_max_range=0.75))
    assert layer.update(POSE, scan_at(POSE, BOX)).marked == 15


def test_obstacle_min_range_is_respected():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(obstacle_min_range=0.8))
    assert layer.update(POSE, scan_at(POSE, BOX)).marked == 0


def test_raytrace_max_range_limits_clearing():
    costmap = room_costmap()
    far = ObstacleLayer(costmap)
    far.update(POSE, scan_at(POSE, BOX))
    # beams clear only their first 0.5 m: the marks at 0.725 m survive the box leaving
    short = ObstacleLayer(costmap, ObstacleLayerConfig(raytrace_max_range=0.5))
    assert short.update(POSE, scan_at(POSE)).cleared == 0
    assert len(marked_cells(costmap)) == 4
    # cleared once the robot is close enough
    closer = Pose2D(0.8, 1.0, 0.0)
    assert short.update(closer, scan_at(closer)).cleared == 4
    assert marked_cells(costmap) == set()


def test_raytrace_min_range_spares_the_cells_near_the_sensor():
    costmap = room_costmap()
    costmap.mark_points(np.array([[0.62, 1.01], [1.13, 1.01]]))  # cells (12, 20), (22, 20)
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(raytrace_min_range=0.3, marking=False))
    layer.update(POSE, scan_at(POSE))
    assert marked_cells(costmap) == {(12, 20)}  # 0.22 m from the sensor: inside the min range


def test_no_return_beams_clear_only_when_inf_is_valid():
    costmap = room_costmap()
    costmap.mark_points(np.array([[1.13, 1.01]]))
    blind = scan_at(POSE, range_max=3.5)
    blind = LaserScan(blind.angle_min, blind.angle_increment, np.full(len(blind), np.inf), 0.05, 3.5)
    assert ObstacleLayer(costmap).update(POSE, blind).cleared == 0
    assert marked_cells(costmap) == {(22, 20)}
    assert ObstacleLayer(costmap, ObstacleLayerConfig(inf_is_valid=True)).update(POSE, blind).cleared == 1
    assert marked_cells(costmap) == set()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -1.0, 0.0])
def test_degenerate_scans_change_nothing(bad):
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    layer.update(POSE, scan_at(POSE, BOX))
    before = marked_cells(costmap)
    inc = 2 * math.pi / 360
    scan = LaserScan(-math.pi, inc, np.full(360, bad), 0.05, 3.5)
    assert layer.update(POSE, scan) == (0, 0, 0)
    assert layer.update(POSE, LaserScan(0.0, inc, np.array([]), 0.05, 3.5)) == (0, 0, 0)
    assert marked_cells(costmap) == before


def test_marking_and_clearing_switches():
    costmap = room_costmap()
    ObstacleLayer(costmap, ObstacleLayerConfig(marking=False)).update(POSE, scan_at(POSE, BOX))
    assert marked_cells(costmap) == set()
    ObstacleLayer(costmap).update(POSE, scan_at(POSE, BOX))
    ObstacleLayer(costmap, ObstacleLayerConfig(clearing=False)).update(POSE, scan_at(POSE))
    assert len(marked_cells(costmap)) == 4


def test_rotated_robot_and_sensor_offset_give_the_same_marks():
    costmap = room_costmap()
    layer = ObstacleLayer(costmap)
    # the robot at (0.3, 1.0) facing +y, its LiDAR 0.1 m to its right (robot -y), facing +x:
    # the sensor sits at (0.4, 1.0) facing +x, as in the other tests
    robot = Pose2D(0.3, 1.0, math.pi / 2)
    mount = Pose2D(0.0, -0.1, -math.pi / 2)
    ref = scan_at(POSE, BOX)
    scan = LaserScan(ref.angle_min, ref.angle_increment, ref.ranges, 0.05, 3.5, sensor_pose=mount)
    layer.update(robot, scan)
    assert marked_cells(costmap) == {(22, 18), (22, 19), (22, 20), (22, 21)}


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="obstacle_max_range"):
        ObstacleLayerConfig(obstacle_max_range=0.0)
    with pytest.raises(ConfigError, match="obstacle_min_range"):
        ObstacleLayerConfig(obstacle_min_range=3.0)
    with pytest.raises(ConfigError, match="raytrace_max_range"):
        ObstacleLayerConfig(raytrace_max_range=-1.0)
    with pytest.raises(ConfigError, match="raytrace_min_range"):
        ObstacleLayerConfig(raytrace_min_range=5.0)
    with pytest.raises(ConfigError, match="static_tolerance"):
        ObstacleLayerConfig(static_tolerance=math.nan)


def test_clearing_only_the_beams_near_obstacles_clears_what_every_beam_would():
    """Walking only the beams that pass near an obstacle cell clears exactly the cells that
    walking every beam clears (the full ray-traced free-space mask)."""
    from nav_core.obstacle_layer import _free_cells_mask

    rng = np.random.default_rng(3)
    for trial in range(60):
        costmap = room_costmap()
        layer = ObstacleLayer(costmap, ObstacleLayerConfig(inf_is_valid=bool(trial % 2)))
        costmap.mark_points(rng.uniform(0.1, 1.9, (int(rng.integers(1, 40)), 2)))
        if trial % 3 == 0:  # points on cell edges and corners, where walks choose a side
            costmap.mark_points(np.round(rng.uniform(0.1, 1.9, (20, 2)) / RES) * RES)
        pose = Pose2D(*rng.uniform(0.2, 1.8, 2), float(rng.uniform(-math.pi, math.pi)))
        scan = scan_at(pose, BOX, n_beams=int(rng.choice([90, 360, 720])))
        sensor = pose.compose(scan.sensor_pose)
        reach = np.where(scan.valid_mask(), scan.ranges, np.nan)
        if layer.config.inf_is_valid:
            reach = np.where(np.isposinf(scan.ranges), layer.config.raytrace_max_range, reach)
        use = np.isfinite(reach) & (reach > 0.0)
        reach = np.minimum(reach[use], layer.config.raytrace_max_range)
        angles = scan.angles[use] + sensor.theta
        full = np.zeros(costmap.shape, dtype=bool)
        _free_cells_mask(full, sensor.x, sensor.y, np.full(len(reach), sensor.x), np.full(len(reach), sensor.y),
                         sensor.x + reach * np.cos(angles), sensor.y + reach * np.sin(angles), 0.0, 0.0, RES)
        expected = costmap.obstacle_mask & ~full
        layer._clear(sensor, scan.ranges, scan.angles + sensor.theta, scan.valid_mask(), scan.range_max)
        assert np.array_equal(costmap.obstacle_mask, expected), trial
