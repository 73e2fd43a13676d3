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
    assert layer.update(POSE, scan) == (0, 0, 0, 0)
    assert layer.update(POSE, LaserScan(0.0, inc, np.array([]), 0.05, 3.5)) == (0, 0, 0, 0)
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
        crossed, _ = layer._crossed(sensor, scan.ranges, scan.angles + sensor.theta, scan.valid_mask(),
                                    scan.range_max)
        assert np.array_equal(np.sort(crossed), np.flatnonzero(costmap.obstacle_mask & full)), trial
        layer._clear_obstacles(crossed)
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


# --- evidence: confirmation by repetition and by cluster, footprint clearing ------------------
# A 3 x 2 m room (the table's size) at the env's 2 cm, scanned by a 360-beam LiDAR: beam k points at -180 + k degrees,
# so beam 180 looks straight ahead of a robot facing +x.

FINE = 0.02
FINE_WALLS = rectangle_segments(FINE, FINE, 3.0 - FINE, 2.0 - FINE)
AHEAD = 180


def fine_costmap(*blocks: tuple[float, float, float, float]) -> Costmap:
    """The room, with wall blocks (x0, y0, x1, y1) [m] on cell edges in its static map."""
    grid = OccupancyGrid.from_extent(0.0, 0.0, 3.0, 2.0, FINE)
    grid.fill_border(1)
    for x0, y0, x1, y1 in blocks:
        grid.fill_rectangle(x0 + 0.001, y0 + 0.001, x1 - 0.001, y1 - 0.001)
    return Costmap(grid)


def fine_scan(pose: Pose2D, *segments: np.ndarray) -> LaserScan:
    """A noise-free 360-beam scan of the room and ``segments`` from ``pose``; no return reads inf."""
    return _fine_scan(pose, np.vstack((FINE_WALLS, *segments)))


def _fine_scan(pose: Pose2D, segments: np.ndarray) -> LaserScan:
    inc = 2.0 * math.pi / 360
    ranges = raycast_segments(pose.x, pose.y, -math.pi + inc * np.arange(360) + pose.theta, segments, 3.5)
    ranges[ranges >= 3.5] = np.inf
    return LaserScan(-math.pi, inc, ranges, 0.12, 3.5)


def with_ranges(scan: LaserScan, changes: dict[int, float]) -> LaserScan:
    """The scan with some beams' ranges replaced (a spurious return, a dropped beam)."""
    ranges = scan.ranges.copy()
    for k, r in changes.items():
        ranges[k] = r
    return LaserScan(scan.angle_min, scan.angle_increment, ranges, scan.range_min, scan.range_max)


def cell_of(x: float, y: float) -> tuple[int, int]:
    return int(math.floor(x / FINE)), int(math.floor(y / FINE))


NO_EVIDENCE = ObstacleLayerConfig(confirm_hits=1, confirm_window=1, footprint_clearing_enabled=False)
"""The layer before evidence: every return lethal at once, the footprint not cleared."""

# a corridor 0.48 m wide closed at its left end (the room's wall), open to the right at x = 1.6
CORRIDOR = ((FINE, 0.70, 1.60, 0.76), (FINE, 1.24, 1.60, 1.30))
CORRIDOR_SEGMENTS = [rectangle_segments(*block) for block in CORRIDOR]
IN_CORRIDOR = Pose2D(0.31, 1.005, 0.0)


@pytest.mark.parametrize("config, blocked", [(NO_EVIDENCE, True), (ObstacleLayerConfig(), False)],
                         ids=["without evidence", "with evidence"])
def test_a_single_spurious_return_next_to_the_robot_does_not_block_its_plan(config, blocked):
    """One short return 0.3 m ahead, in a corridor the inflation leaves one way out of: marked at
    once, its inscribed disc closes the corridor; waiting for confirmation, the plan goes through."""
    costmap = fine_costmap(*CORRIDOR)
    layer = ObstacleLayer(costmap, config)
    planner = GridPlanner(costmap)
    goal = Pose2D(1.85, 1.0)
    assert isinstance(planner.plan(IN_CORRIDOR, goal), Path)
    scan = with_ranges(fine_scan(IN_CORRIDOR, *CORRIDOR_SEGMENTS), {AHEAD: 0.305})
    update = layer.update(IN_CORRIDOR, scan)
    lethal = costmap.cost_at(0.615, 1.005) == LETHAL_OBSTACLE
    plan = planner.plan(IN_CORRIDOR, goal)
    if blocked:
        assert lethal and update.marked == 1
        assert not isinstance(plan, Path) and "no path" in plan.message
    else:
        assert not lethal and update == (0, 0, 360, 1)
        assert marked_cells(costmap) == set()
        assert isinstance(plan, Path)
        # and the next scan's beams pass through its cell: its evidence is gone
        layer.update(IN_CORRIDOR, fine_scan(IN_CORRIDOR, *CORRIDOR_SEGMENTS))
        assert layer.evidence_hits().sum() == 0


@pytest.mark.parametrize("hits, window", [(2, 3), (3, 3), (3, 5), (5, 8)])
def test_a_persistent_lone_return_is_lethal_after_exactly_confirm_hits_scans(hits, window):
    """A thin post seen by one beam, scan after scan, at the same place: pending for hits - 1
    scans, lethal from the hits-th on (no cluster: it is one return)."""
    costmap = fine_costmap()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(confirm_hits=hits, confirm_window=window))
    pose = Pose2D(0.51, 1.005, 0.0)
    post = with_ranges(fine_scan(pose), {AHEAD: 0.905})  # the post at (1.415, 1.005)
    for k in range(1, hits + 3):
        update = layer.update(pose, post)
        lethal = marked_cells(costmap)
        if k < hits:
            assert lethal == set() and update.pending == 1 and update.marked == 0, k
        else:
            assert lethal == {cell_of(1.415, 1.005)} and update.marked == 1, k
    assert layer.evidence_hits()[cell_of(1.415, 1.005)[::-1]] == min(hits + 2, window)


def test_hits_too_far_apart_in_time_do_not_confirm():
    """Two returns in one cell three scans apart, window 3: the first has left the window, the cell
    is still pending; a third hit the next scan confirms it (two within three scans)."""
    costmap = fine_costmap()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(confirm_hits=2, confirm_window=3))
    pose = Pose2D(0.51, 1.005, 0.0)
    # the post's beam dropped in between, and nothing else crosses its cell: no clearing
    post = with_ranges(fine_scan(pose), {AHEAD: 0.905})
    gap = with_ranges(fine_scan(pose), {AHEAD: np.nan, AHEAD - 1: np.nan, AHEAD + 1: np.nan})
    for scan in (post, gap, gap, post):
        layer.update(pose, scan)
    assert marked_cells(costmap) == set()
    layer.update(pose, post)
    assert marked_cells(costmap) == {cell_of(1.415, 1.005)}


def test_rays_through_a_pending_cell_forget_its_evidence():
    """A return, then a scan whose beams pass through its cell, then the return again: the ray's
    free space reset the count, so the cell is still pending after the second hit; had the beams
    been lost, the second hit would confirm it."""
    pose = Pose2D(0.51, 1.005, 0.0)
    post = with_ranges(fine_scan(pose), {AHEAD: 0.905})
    lost = with_ranges(fine_scan(pose), {AHEAD - 1: np.nan, AHEAD: np.nan, AHEAD + 1: np.nan})
    for between, lethal in ((fine_scan(pose), False), (lost, True)):
        costmap = fine_costmap()
        layer = ObstacleLayer(costmap)
        layer.update(pose, post)
        layer.update(pose, between)
        layer.update(pose, post)
        assert (marked_cells(costmap) == {cell_of(1.415, 1.005)}) is lethal


def test_returns_a_cell_apart_confirm_each_other_within_confirm_reach():
    """Range noise moves a return a cell from one scan to the next: within confirm_reach it is the
    same obstacle; with confirm_reach 0 it is two pending cells. (Had it moved a cell farther, its
    beam would have crossed the first cell and cleared it.)"""
    pose = Pose2D(0.51, 1.005, 0.0)
    blind = {AHEAD - 1: np.nan, AHEAD + 1: np.nan}  # no neighbour beam crosses the cells
    first = with_ranges(fine_scan(pose), {AHEAD: 0.905, **blind})
    second = with_ranges(fine_scan(pose), {AHEAD: 0.885, **blind})  # the next cell towards the robot
    for reach, expected in ((1, {cell_of(1.395, 1.005)}), (0, set())):
        costmap = fine_costmap()
        layer = ObstacleLayer(costmap, ObstacleLayerConfig(confirm_reach=reach))
        layer.update(pose, first)
        layer.update(pose, second)
        assert marked_cells(costmap) == expected


@pytest.mark.parametrize("distance", [0.3, 1.0, 2.0, 2.4])
def test_an_opponent_sized_body_is_lethal_after_the_scan_that_first_sees_it(distance):
    """A 0.3 m box appears ahead: its returns are a cluster, lethal at once, as without evidence;
    a lone return at the same distance is not (short of the entry band)."""
    pose = Pose2D(0.21 if distance > 1.5 else 0.51, 1.005, 0.0)
    face = pose.x + distance
    box = rectangle_segments(face, 0.86, face + 0.3, 1.16)
    costmap = fine_costmap()
    layer = ObstacleLayer(costmap)
    before = ObstacleLayer(fine_costmap(), NO_EVIDENCE)
    update = layer.update(pose, fine_scan(pose, box))
    reference = before.update(pose, fine_scan(pose, box))
    assert update.marked == reference.marked >= 7 and update.pending == 0
    assert marked_cells(costmap) == marked_cells(before.costmap)
    lone = ObstacleLayer(fine_costmap(), ObstacleLayerConfig(entry_band=0.0))
    assert lone.update(pose, with_ranges(fine_scan(pose), {AHEAD: distance})).marked == 0


def test_cluster_rule_needs_cluster_points_returns_within_the_radius():
    """Two returns 3 cm apart are not a cluster of three; three are; spread 10 cm apart they are not."""
    pose = Pose2D(0.51, 1.005, 0.0)
    blind = {AHEAD - 2: np.nan, AHEAD + 2: np.nan}
    for ranges, lethal in (({AHEAD: 0.5, AHEAD + 1: 0.5}, 0), ({AHEAD - 1: 0.5, AHEAD: 0.5, AHEAD + 1: 0.5}, 3)):
        layer = ObstacleLayer(fine_costmap(), ObstacleLayerConfig(confirm_hits=3))
        assert layer.update(pose, with_ranges(fine_scan(pose), {**blind, **ranges})).marked == lethal
    # 6 degrees apart at 1 m: 10.5 cm, beyond both the 6 cm radius and 3 beam spacings (5.2 cm)
    layer = ObstacleLayer(fine_costmap(), ObstacleLayerConfig(confirm_hits=3))
    spread = {AHEAD - 6: 1.0, AHEAD: 1.0, AHEAD + 6: 1.0}
    assert layer.update(pose, with_ranges(fine_scan(pose), spread)).marked == 0
    off = ObstacleLayer(fine_costmap(), ObstacleLayerConfig(cluster_points=0))
    assert off.update(pose, with_ranges(fine_scan(pose), {AHEAD - 1: 0.5, AHEAD: 0.5, AHEAD + 1: 0.5})).marked == 0


def footprint_cells(pose: Pose2D, costmap: Costmap) -> set[tuple[int, int]]:
    """The cells whose centres lie inside the costmap's footprint placed at ``pose``."""
    fp = np.asarray(costmap.config.footprint)
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    poly = np.column_stack((pose.x + c * fp[:, 0] - s * fp[:, 1], pose.y + s * fp[:, 0] + c * fp[:, 1]))
    mask = np.zeros(costmap.shape, dtype=bool)
    costmap.info.mark_polygon(mask, poly)
    return {(int(ix), int(iy)) for iy, ix in np.argwhere(mask)}


@pytest.mark.parametrize("theta", [0.0, 0.7, math.pi / 4, -2.0])
def test_the_robots_footprint_is_always_clear(theta):
    """Obstacles marked by hand under the robot are cleared, and returns inside its footprint (its
    own mast, say: a cluster) never mark nor count as evidence; cells outside it are kept (no ray
    clearing here, so only the footprint clears)."""
    pose = Pose2D(1.001, 1.003, theta)
    costmap = fine_costmap()
    under = footprint_cells(pose, costmap)
    assert len(under) > 200  # 0.30 x 0.30 m at 2 cm: 225 cell centres
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(clearing=False))
    centres = np.array([[(ix + 0.5) * FINE, (iy + 0.5) * FINE] for ix, iy in under])
    costmap.mark_points(centres)
    outside = (int(math.floor((pose.x + 0.3) / FINE)), int(math.floor(pose.y / FINE)))
    costmap.mark_points(np.array([[(outside[0] + 0.5) * FINE, (outside[1] + 0.5) * FINE]]))
    # the mast: 20 beams behind the robot returning at 0.13 m, inside the footprint whatever its heading
    mast = with_ranges(fine_scan(pose), {k: 0.13 for k in range(10)} | {k: 0.13 for k in range(350, 360)})
    for k in range(5):
        update = layer.update(pose, mast)
        assert marked_cells(costmap) & under == set()
        assert update.marked == 0 and update.pending == 0
        if k == 0:
            assert update.cleared == len(under)
    assert outside in marked_cells(costmap)
    assert layer.evidence_hits().sum() == 0


def test_footprint_clearing_as_a_disc_and_switched_off():
    pose = Pose2D(1.001, 1.003, 0.3)
    costmap = fine_costmap()
    rows, cols = np.mgrid[0:costmap.shape[0], 0:costmap.shape[1]]
    d = np.hypot((cols + 0.5) * FINE - pose.x, (rows + 0.5) * FINE - pose.y)
    costmap.mark_points(np.column_stack((((cols + 0.5) * FINE)[d < 0.3], ((rows + 0.5) * FINE)[d < 0.3])))
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(footprint_clearing_radius=0.2, clearing=False))
    layer.update(pose, fine_scan(pose))
    assert not np.any(costmap.obstacle_mask & (d < 0.2))
    assert np.all(costmap.obstacle_mask[(d >= 0.2) & (d < 0.3)])
    off = ObstacleLayer(costmap, ObstacleLayerConfig(footprint_clearing_enabled=False, clearing=False))
    costmap.mark_points(np.array([[pose.x, pose.y]]))
    off.update(pose, fine_scan(pose))
    assert cell_of(pose.x, pose.y) in marked_cells(costmap)


def test_evidence_config_errors_name_the_key():
    for key, value in (("confirm_hits", 0), ("confirm_hits", 33), ("confirm_window", 40), ("confirm_reach", 4),
                       ("cluster_points", -1), ("cluster_radius", 0.0), ("cluster_radius", 0.6),
                       ("cluster_beams", 17.0), ("entry_band", -0.1), ("entry_band", 2.6),
                       ("footprint_clearing_radius", -0.1)):
        with pytest.raises(ConfigError, match=key):
            ObstacleLayerConfig(**{key: value})
    with pytest.raises(ConfigError, match="confirm_window.*confirm_hits"):
        ObstacleLayerConfig(confirm_hits=4, confirm_window=3)


# --- the evidence rule against a plain reference -----------------------------------------------


class ReferenceLayer:
    """The layer's rule, written plainly: per cell the scans that hit it since rays last crossed it;
    every beam walked whole (_free_cells_mask); the footprint's cells by point-in-polygon."""

    def __init__(self, costmap: Costmap, config: ObstacleLayerConfig) -> None:
        from nav_core.geometry import points_in_polygon

        self.points_in_polygon = points_in_polygon
        self.cfg = config
        self.info = costmap.info
        self.static = (costmap.costs == LETHAL_OBSTACLE) & ~costmap.obstacle_mask
        self.lethal = costmap.obstacle_mask.copy()
        self.hits: dict[tuple[int, int], list[int]] = {}
        self.footprint = np.asarray(costmap.config.footprint)
        self.t = 0

    def update(self, pose: Pose2D, scan: LaserScan) -> None:
        from scipy import ndimage

        from nav_core.obstacle_layer import _free_cells_mask

        cfg, t = self.cfg, self.t + 1
        self.t = t
        h, w = self.lethal.shape
        ranges, angles = scan.ranges, scan.angles + pose.theta
        valid = scan.valid_mask()
        # the returns
        gap = ndimage.distance_transform_edt(~self.static) * FINE - FINE
        returns, context = [], []  # marked, and their neighbours beyond the marking range
        beyond = max(cfg.cluster_radius, cfg.cluster_beams * scan.angle_increment * cfg.obstacle_max_range)
        for r, a in zip(ranges[valid], angles[valid]):
            if not cfg.obstacle_min_range - beyond <= r <= cfg.obstacle_max_range + beyond:
                continue
            x, y = pose.x + r * math.cos(a), pose.y + r * math.sin(a)
            ix, iy = int(math.floor(x / FINE)), int(math.floor(y / FINE))
            if not (0 <= ix < w and 0 <= iy < h) or gap[iy, ix] <= cfg.static_tolerance + 1e-9:
                continue
            c, s = math.cos(pose.theta), math.sin(pose.theta)
            local = np.array([[c * (x - pose.x) + s * (y - pose.y), -s * (x - pose.x) + c * (y - pose.y)]])
            if self.points_in_polygon(local, self.footprint)[0]:
                continue
            marked = cfg.obstacle_min_range <= r <= cfg.obstacle_max_range
            (returns if marked else context).append((x, y, r, (ix, iy)))
        hit = {cell for *_, cell in returns}
        # clearing: every cell a beam crosses, but for this scan's hits
        reach = np.minimum(np.where(valid, ranges, np.nan), cfg.raytrace_max_range)
        use = np.isfinite(reach) & (reach > 0)
        free = np.zeros((h, w), dtype=bool)
        _free_cells_mask(free, pose.x, pose.y, np.full(use.sum(), pose.x), np.full(use.sum(), pose.y),
                         pose.x + reach[use] * np.cos(angles[use]), pose.y + reach[use] * np.sin(angles[use]),
                         0.0, 0.0, FINE)
        for iy, ix in np.argwhere(free):
            if (ix, iy) not in hit:
                self.lethal[iy, ix] = False
                self.hits.pop((ix, iy), None)
        for cell in hit:
            self.hits.setdefault(cell, []).append(t)
        # confirmation: by repetition near the cell, or by the scan's cluster
        q = cfg.confirm_reach
        for x, y, r, (ix, iy) in returns:
            scans = {s for jx in range(ix - q, ix + q + 1) for jy in range(iy - q, iy + q + 1)
                     for s in self.hits.get((jx, jy), []) if s > t - cfg.confirm_window}
            radius = max(cfg.cluster_radius, cfg.cluster_beams * scan.angle_increment * r)
            near = sum(math.hypot(x - x2, y - y2) <= radius for x2, y2, *_ in returns + context)
            if (len(scans) >= cfg.confirm_hits or (cfg.cluster_points and near >= cfg.cluster_points)
                    or r > cfg.obstacle_max_range - cfg.entry_band):
                self.lethal[iy, ix] = True
        # the footprint
        mask = np.zeros((h, w), dtype=bool)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        fp = self.footprint
        self.info.mark_polygon(mask, np.column_stack((pose.x + c * fp[:, 0] - s * fp[:, 1],
                                                      pose.y + s * fp[:, 0] + c * fp[:, 1])))
        self.lethal &= ~mask
        for iy, ix in np.argwhere(mask):
            self.hits.pop((ix, iy), None)


def noisy_scans(seed: int, n: int):
    """A robot driving an arc past a box that moves, 1.5 cm range noise, 5% spurious returns,
    10% dropped beams: (pose, scan) pairs."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        a = 0.1 * k
        pose = Pose2D(1.0 + 0.4 * math.cos(a), 1.0 + 0.4 * math.sin(a), a + math.pi / 2 + rng.normal(0, 0.05))
        bx = 0.4 + 0.02 * k % 1.2
        scan = _fine_scan(pose, np.vstack((FINE_WALLS, rectangle_segments(bx, 0.3, bx + 0.3, 0.6))))
        r = scan.ranges + rng.normal(0, 0.015, 360)
        fake = rng.random(360) < 0.05
        r[fake] = rng.uniform(0.12, np.where(np.isfinite(r[fake]), r[fake], 3.5))
        r[rng.random(360) < 0.1] = np.nan
        yield pose, LaserScan(scan.angle_min, scan.angle_increment, r, 0.12, 3.5)


@pytest.mark.parametrize("seed, config", [
    (1, ObstacleLayerConfig()),
    (2, ObstacleLayerConfig(confirm_hits=3, confirm_window=5, confirm_reach=2, cluster_points=4)),
    (3, ObstacleLayerConfig(confirm_hits=2, confirm_window=2, confirm_reach=0, cluster_points=0)),
    (4, ObstacleLayerConfig(cluster_radius=0.1, cluster_beams=0.0, obstacle_max_range=1.5, entry_band=0.4)),
])
def test_the_layer_follows_the_reference_rule_cell_for_cell(seed, config):
    costmap = fine_costmap()
    layer = ObstacleLayer(costmap, config)
    reference = ReferenceLayer(costmap, config)
    lethal_seen = 0
    for k, (pose, scan) in enumerate(noisy_scans(seed, 60)):
        layer.update(pose, scan)
        reference.update(pose, scan)
        assert np.array_equal(costmap.obstacle_mask, reference.lethal), k
        lethal_seen += int(costmap.obstacle_mask.sum())
    assert lethal_seen > 100  # the box is marked, scan after scan


def test_the_same_scans_give_the_same_layer_and_a_copy_goes_on_alike():
    import copy
    import pickle

    scans = list(noisy_scans(5, 40))
    a, b = ObstacleLayer(fine_costmap()), ObstacleLayer(fine_costmap())
    for pose, scan in scans[:20]:
        assert a.update(pose, scan) == b.update(pose, scan)
    c = copy.deepcopy(a)
    d = pickle.loads(pickle.dumps(a))
    for pose, scan in scans[20:]:
        results = {x.update(pose, scan) for x in (a, b, c, d)}
        assert len(results) == 1
    for x in (b, c, d):
        assert np.array_equal(x.costmap.obstacle_mask, a.costmap.obstacle_mask)
        assert np.array_equal(x.evidence_hits(), a.evidence_hits())


def test_a_body_entering_the_marking_range_is_lethal_at_once_by_its_part_beyond():
    """A box's corner comes within obstacle_max_range (1 m): one or two returns in range, the rest
    of its face just beyond. They make its cluster: the corner is lethal after this first scan,
    and nothing beyond the range is marked."""
    pose = Pose2D(0.51, 1.005, 0.0)
    h = 0.15 * math.sqrt(2.0)
    tip = pose.x + 0.99
    diamond = np.array([[tip, 1.005], [tip + h, 1.005 + h], [tip + 2 * h, 1.005], [tip + h, 1.005 - h]])
    segments = np.column_stack((diamond, np.roll(diamond, -1, axis=0)))
    scan = fine_scan(pose, segments)
    ahead = scan.ranges[AHEAD - 15:AHEAD + 16]  # the box's beams (the walls are farther)
    in_range = np.count_nonzero(ahead <= 1.0)
    assert 1 <= in_range <= 2 and np.count_nonzero(ahead < 1.1) >= 5
    costmap = fine_costmap()
    config = ObstacleLayerConfig(obstacle_max_range=1.0, entry_band=0.0)
    update = ObstacleLayer(costmap, config).update(pose, scan)
    assert update.marked == in_range and update.pending == 0
    assert marked_cells(costmap) and all(ix * FINE <= pose.x + 1.0 for ix, _ in marked_cells(costmap))


@pytest.mark.parametrize("distance, band, lethal", [(2.35, 0.3, True), (2.15, 0.3, False), (2.35, 0.0, False),
                                                    (1.25, 0.3, False), (1.25, 1.3, True)])
def test_a_lone_return_near_the_end_of_the_marking_range_is_lethal_at_once(distance, band, lethal):
    """The opponent coming into the 2.5 m marking range is first seen there by one beam or two:
    within entry_band of obstacle_max_range a return is confirmed at once; nearer, it waits."""
    pose = Pose2D(0.21, 1.005, 0.0)
    costmap = fine_costmap()
    layer = ObstacleLayer(costmap, ObstacleLayerConfig(entry_band=band))
    update = layer.update(pose, with_ranges(fine_scan(pose), {AHEAD: distance}))
    assert (update.marked, update.pending) == ((1, 0) if lethal else (0, 1))
    assert (marked_cells(costmap) == {cell_of(pose.x + distance, pose.y)}) is lethal


def test_clearing_reach_equals_the_array_formulation():
    """The clearing kernel's per-beam reach: valid readings, with inf_is_valid no-returns out to
    raytrace_max_range, kept when finite and beyond raytrace_min_range, capped at raytrace_max_range."""
    from nav_core.obstacle_layer import _clearing_reach

    rng = np.random.default_rng(11)
    for trial in range(40):
        ranges = rng.uniform(-0.5, 5.0, 200)
        pick = rng.random(200)
        ranges[pick < 0.1] = np.nan
        ranges[(pick >= 0.1) & (pick < 0.2)] = np.inf
        ranges[(pick >= 0.2) & (pick < 0.25)] = -np.inf
        scan = LaserScan(0.0, 0.01, ranges, range_min=0.1, range_max=3.5)
        valid = scan.valid_mask()
        inf_ok, lo, hi = bool(trial % 2), float(rng.uniform(0.0, 0.5)), float(rng.uniform(1.0, 4.0))
        reach = np.where(valid, ranges, np.nan)
        if inf_ok:
            with np.errstate(invalid="ignore"):
                reach = np.where(np.isposinf(ranges) | (ranges >= 3.5), hi, reach)
        want_use = np.isfinite(reach) & (reach > lo)
        use, got = _clearing_reach(ranges, valid, 3.5, inf_ok, lo, hi)
        assert np.array_equal(use, want_use)
        assert np.array_equal(got, np.minimum(reach[want_use], hi))


def test_footprint_cells_equal_mark_polygon_on_the_placed_footprint():
    """The footprint kernel finds, in row-major order, the cells MapMetaData.mark_polygon sets for the
    footprint placed at the pose, on and off the grid's edges."""
    from nav_core.obstacle_layer import _footprint_cells

    costmap = fine_costmap()
    info = costmap.info
    fp = np.asarray(costmap.config.footprint, dtype=np.float64)
    rng = np.random.default_rng(12)
    for _ in range(200):
        x, y, theta = rng.uniform(-0.4, 2.4), rng.uniform(-0.4, 2.4), rng.uniform(-4, 4)
        c, s = math.cos(theta), math.sin(theta)
        poly = np.column_stack((x + c * fp[:, 0] - s * fp[:, 1], y + s * fp[:, 0] + c * fp[:, 1]))
        mask = np.zeros((info.height, info.width), dtype=bool)
        box = info.mark_polygon(mask, poly)
        want = np.flatnonzero(mask) if box is not None else np.zeros(0, dtype=np.int64)
        got = _footprint_cells(fp, x, y, c, s, info.origin.x, info.origin.y, info.resolution, info.width, info.height)
        np.testing.assert_array_equal(got, want)


def test_by_value_orders_indices_as_argsort_does():
    """The bearing sort: a permutation of the indices, by non-decreasing value, for rotated nearly
    sorted bearings (a scan's), ties, and arbitrary values (its fallback)."""
    from nav_core.obstacle_layer import _by_value

    rng = np.random.default_rng(13)
    for n in (0, 1, 2, 5, 360, 1000):
        angles = np.mod(np.linspace(0, 2 * math.pi, n, endpoint=False) + rng.uniform(-4, 4) + math.pi,
                        2 * math.pi) - math.pi
        for values in (angles + rng.normal(0, 1e-15, n), np.round(angles, 1), rng.uniform(-math.pi, math.pi, n),
                       angles[::-1].copy()):
            idx = np.flatnonzero(rng.random(n) < 0.8)
            out = _by_value(values, idx)
            assert sorted(out.tolist()) == idx.tolist()
            assert np.all(np.diff(values[out]) >= 0)
