"""Obstacle layer: marking from scans, ray-traced clearing, range limits, sensors off the costmap,
on small hand-made rooms."""

import math
import pathlib
import subprocess
import sys
import textwrap
from fractions import Fraction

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


# --- sensors off the costmap -----------------------------------------------------------------


def reference_walk(gx0: float, gy0: float, gx1: float, gy1: float) -> list[tuple[int, int]]:
    """The cells the segment [cell units] crosses, end cell excluded: the exact cell traversal in
    rational arithmetic (slow), of the whole segment, unclipped, unbounded; y first at a corner."""
    x0, y0, x1, y1 = (Fraction(v) for v in (gx0, gy0, gx1, gy1))
    ix, iy, ex, ey = math.floor(x0), math.floor(y0), math.floor(x1), math.floor(y1)
    dx, dy = x1 - x0, y1 - y0
    sx, sy = (dx > 0) - (dx < 0), (dy > 0) - (dy < 0)
    tx = None if dx == 0 else ((ix + 1 - x0) if dx > 0 else (x0 - ix)) / abs(dx)
    ty = None if dy == 0 else ((iy + 1 - y0) if dy > 0 else (y0 - iy)) / abs(dy)
    cells = []
    for _ in range(abs(ex - ix) + abs(ey - iy)):
        cells.append((ix, iy))
        if iy == ey or (ix != ex and (ty is None or (tx is not None and tx < ty))):
            ix += sx
            tx += 1 / abs(dx)
        else:
            iy += sy
            ty += 1 / abs(dy)
    return cells


def filled_room() -> Costmap:
    """The room with an obstacle marked in every cell inside its walls."""
    costmap = room_costmap()
    centres = (np.arange(1, 39) + 0.5) * RES
    xx, yy = np.meshgrid(centres, centres)
    costmap.mark_points(np.column_stack((xx.ravel(), yy.ravel())))
    assert costmap.obstacle_mask.sum() == 38 * 38
    return costmap


# (robot x, y [m], heading [rad]) off the 2 x 2 m room, up to 0.5 m (10 cells) away
OFF_ROOM_POSES = [Pose2D(-0.37, 0.83, 0.21), Pose2D(0.91, -0.43, 1.37), Pose2D(2.38, 2.17, -2.29),
                  Pose2D(2.46, 0.61, 2.83), Pose2D(-0.21, 2.33, -0.61)]


@pytest.mark.parametrize("pose", OFF_ROOM_POSES, ids=str)
def test_beams_from_off_the_costmap_clear_exactly_the_cells_they_cross(pose):
    """No-return beams (cleared out to 4 m, past the room's far side) from a sensor off the costmap:
    each is clipped to the costmap before it is walked, and clears exactly the obstacle cells the
    whole beam crosses (the exact rational walk of the unclipped segment), without being bent."""
    from nav_core.obstacle_layer import _free_cells_mask

    costmap = filled_room()
    before = costmap.obstacle_mask.copy()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(inf_is_valid=True, raytrace_max_range=4.0))
    inc = 0.0371
    scan = LaserScan(-0.35, inc, np.full(19, np.inf), 0.05, 3.5)
    sensor = pose.compose(scan.sensor_pose)
    angles = scan.angles + sensor.theta
    bx, by = sensor.x + 4.0 * np.cos(angles), sensor.y + 4.0 * np.sin(angles)
    crossed = np.zeros(costmap.shape, dtype=bool)
    for x1, y1 in zip(bx, by):
        for ix, iy in reference_walk(sensor.x / RES, sensor.y / RES, x1 / RES, y1 / RES):
            if 0 <= ix < 40 and 0 <= iy < 40:
                crossed[iy, ix] = True
    assert (crossed & before).sum() > 20  # the beams do cross the room
    mask = np.zeros(costmap.shape, dtype=bool)
    _free_cells_mask(mask, sensor.x, sensor.y, np.full(len(bx), sensor.x), np.full(len(bx), sensor.y), bx, by,
                     0.0, 0.0, RES)
    assert np.array_equal(mask, crossed)
    update = layer.update(pose, scan)
    assert update.cleared == (crossed & before).sum() and update.marked == 0
    assert np.array_equal(costmap.obstacle_mask, before & ~crossed)


ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_sensors_far_off_the_costmap_neither_crash_nor_hang():
    """Beams long enough to reach the room from 1 km and from 1e12 m: walked only across the room
    (a whole walk writes past its buffer, or never ends); non-finite poses clear and mark nothing.
    In a fresh interpreter, since heap corruption would kill this one."""
    code = textwrap.dedent("""
        import math
        import numpy as np
        from nav_core.costmap import Costmap
        from nav_core.geometry import Pose2D
        from nav_core.grid import OccupancyGrid
        from nav_core.laser import LaserScan
        from nav_core.obstacle_layer import ObstacleLayer, ObstacleLayerConfig

        RES = 0.05
        blind = LaserScan(0.0, 0.01, np.array([np.inf]), 0.05, 3.5)  # one no-return beam straight ahead
        short = LaserScan(-0.5, 0.01, np.full(100, 1.0), 0.05, 3.5)  # returns 1 m away
        for x, theta, reach in ((-1e3, 0.0, 2e3), (1e3, math.pi, 2e3), (-1e12, 0.0, 2e12),
                                (1e12, math.pi, 2e12), (math.nan, 0.0, 3.0), (-math.inf, 0.0, 3.0)):
            grid = OccupancyGrid.from_extent(0.0, 0.0, 2.0, 2.0, RES)
            grid.fill_border(1)
            costmap = Costmap(grid)
            costmap.mark_points(np.array([[x * RES, 1.0125] for x in (3.5, 10.5, 30.5)]
                                         + [[x * RES, 0.5125] for x in (3.5, 10.5, 30.5)]))
            layer = ObstacleLayer(costmap, ObstacleLayerConfig(inf_is_valid=True, raytrace_max_range=reach))
            cleared = layer.update(Pose2D(x, 1.0125, theta), blind).cleared
            marked = layer.update(Pose2D(x, 1.0125, theta), short).marked
            left = sorted((int(c), int(r)) for r, c in np.argwhere(costmap.obstacle_mask))
            print(cleared, marked, left)
    """)
    try:
        done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired:
        pytest.fail("still running after 180 s")
    assert done.returncode == 0, f"exit status {done.returncode}\n{done.stdout}\n{done.stderr[-3000:]}"
    row_20_cleared = "3 0 [(3, 10), (10, 10), (30, 10)]"
    nothing = "0 0 [(3, 10), (3, 20), (10, 10), (10, 20), (30, 10), (30, 20)]"
    assert done.stdout.splitlines() == [row_20_cleared] * 4 + [nothing] * 2
