"""LaserScan validity and frames, and the likelihood field on small hand-built grids."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.geometry import Pose2D
from nav_core.grid import OCCUPIED, MapMetaData, OccupancyGrid
from nav_core.laser import LaserScan, LikelihoodField


def test_valid_mask_follows_sensor_msgs_semantics():
    ranges = [np.nan, np.inf, -np.inf, 0.05, 0.12, 1.0, 3.49, 3.5, 7.0, -1.0]
    scan = LaserScan(0.0, 0.1, ranges, range_min=0.12, range_max=3.5)
    expected = [False, False, False, False, True, True, True, False, False, False]
    assert scan.valid_mask().tolist() == expected


def test_ranges_become_a_flat_float_array():
    scan = LaserScan(0.0, 0.5, [[1, 2], [3, 4]])
    assert scan.ranges.dtype == np.float64
    assert scan.ranges.shape == (4,)
    assert len(scan) == 4


def test_angles_start_at_angle_min_and_step_by_the_increment():
    scan = LaserScan(-1.0, 0.25, np.ones(5))
    np.testing.assert_allclose(scan.angles, [-1.0, -0.75, -0.5, -0.25, 0.0])


def test_points_robot_drops_invalid_beams_and_applies_the_mounting_offset():
    # beams at 0, 90, 180 degrees in the sensor frame; the middle one is invalid
    scan = LaserScan(0.0, math.pi / 2, [1.0, np.nan, 2.0], sensor_pose=Pose2D(0.1, 0.0, math.pi / 2))
    pts = scan.points_robot()
    # sensor turned +90 degrees: its x axis is the robot's y axis
    np.testing.assert_allclose(pts, [[0.1, 1.0], [0.1, -2.0]], atol=1e-12)


def test_points_map_places_the_robot_frame_points():
    scan = LaserScan(0.0, math.pi / 2, [1.0, 2.0])
    pts = scan.points_map(Pose2D(1.0, 2.0, math.pi / 2))
    # robot faces +y: its forward beam ends at (1, 3), its left beam (2 m) at (-1, 2)
    np.testing.assert_allclose(pts, [[1.0, 3.0], [-1.0, 2.0]], atol=1e-12)


@pytest.mark.parametrize("ranges", [[], [np.nan] * 4, [np.inf] * 4, [3.5] * 4])
def test_scans_without_valid_beams_give_no_points(ranges):
    scan = LaserScan(0.0, 0.1, ranges, range_max=3.5)
    assert scan.points_robot().shape == (0, 2)
    assert scan.points_map(Pose2D(1.0, 1.0, 1.0)).shape == (0, 2)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi),
    st.lists(st.floats(0.2, 3.0), min_size=1, max_size=12),
)
def test_points_map_agrees_with_pose_composition(x, y, theta, ranges):
    robot = Pose2D(x, y, theta)
    sensor = Pose2D(0.05, -0.02, 0.3)
    scan = LaserScan(-1.0, 0.2, ranges, sensor_pose=sensor)
    expected = [
        robot.compose(sensor).transform_point(r * math.cos(a), r * math.sin(a))
        for r, a in zip(scan.ranges, scan.angles)
    ]
    np.testing.assert_allclose(scan.points_map(robot), expected, atol=1e-9)


def _tiny_grid():
    # 5 x 4 cells of 0.1 m from the origin; one occupied cell at (ix, iy) = (1, 2)
    grid = OccupancyGrid(MapMetaData(0.1, 5, 4))
    grid.data[2, 1] = OCCUPIED
    return grid


def test_likelihood_field_is_the_capped_distance_between_cell_centres():
    field = LikelihoodField(_tiny_grid(), max_distance=0.25)
    expected = np.array(
        [
            [math.hypot(1, 2), 2, math.hypot(1, 2), math.hypot(2, 2), math.hypot(3, 2)],
            [math.hypot(1, 1), 1, math.hypot(1, 1), math.hypot(2, 1), 3],
            [1, 0, 1, 2, 3],
            [math.hypot(1, 1), 1, math.hypot(1, 1), math.hypot(2, 1), math.hypot(3, 1)],
        ]
    ) * 0.1
    np.testing.assert_allclose(field.distance, np.minimum(expected, 0.25))


def test_likelihood_field_lookup_uses_the_containing_cell_and_caps_off_the_map():
    field = LikelihoodField(_tiny_grid(), max_distance=0.25)
    pts = np.array([
        [0.15, 0.25],  # inside the occupied cell
        [0.199, 0.2],  # same cell, near its corner
        [0.25, 0.25],  # cell (2, 2): one cell away
        [0.05, 0.05],  # cell (0, 0): sqrt(5) cells, capped
        [-0.01, 0.2],  # off the map
        [0.2, 0.4],  # y = 0.4 is the top edge: off the map
        [np.nan, 0.1],  # NaN: off the map
    ])
    np.testing.assert_allclose(field.distance_at(pts), [0.0, 0.0, 0.1, 0.2236068, 0.25, 0.25, 0.25],
                               atol=1e-7)


def test_likelihood_field_of_an_empty_map_is_max_distance_everywhere():
    field = LikelihoodField(OccupancyGrid(MapMetaData(0.1, 3, 3)), max_distance=0.4)
    assert np.all(field.distance == 0.4)


def test_likelihood_field_counts_cells_from_the_occupied_threshold():
    grid = OccupancyGrid(MapMetaData(0.1, 3, 1))
    grid.data[0, 0] = 64
    grid.data[0, 2] = 65
    field = LikelihoodField(grid, max_distance=1.0, occupied_threshold=65)
    np.testing.assert_allclose(field.distance[0], [0.2, 0.1, 0.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_likelihood_field_rejects_a_bad_max_distance(bad):
    with pytest.raises(ValueError, match="max_distance"):
        LikelihoodField(_tiny_grid(), max_distance=bad)


def test_scan_kernels_equal_the_array_formulation():
    """valid_mask, points_robot, points_map and LikelihoodField.distance_at give, bit for bit, what
    their numpy expressions give, NaN, inf and out-of-range readings included."""
    rng = np.random.default_rng(21)
    grid = OccupancyGrid.from_extent(-0.1, -0.1, 3.1, 2.1, 0.02)
    grid.fill_border(1)
    field = LikelihoodField(grid, max_distance=0.3)
    for n in (0, 1, 90, 360):
        ranges = rng.uniform(-0.5, 4.0, n)
        ranges[rng.random(n) < 0.1] = np.nan
        ranges[rng.random(n) < 0.1] = np.inf
        ranges[rng.random(n) < 0.05] = -np.inf
        scan = LaserScan(float(rng.uniform(-4, 4)), float(rng.uniform(0.001, 0.05)), ranges, 0.12, 3.5,
                         sensor_pose=Pose2D(0.07, -0.03, float(rng.uniform(-4, 4))))
        r = scan.ranges
        with np.errstate(invalid="ignore"):
            mask = np.isfinite(r) & (r >= scan.range_min) & (r < scan.range_max)
        np.testing.assert_array_equal(scan.valid_mask(), mask)
        a = scan.angles[mask] + scan.sensor_pose.theta
        sp = scan.sensor_pose
        robot = np.column_stack((sp.x + r[mask] * np.cos(a), sp.y + r[mask] * np.sin(a)))
        assert np.array_equal(scan.points_robot(), robot)
        pose = Pose2D(*rng.uniform(-1, 3, 2), float(rng.uniform(-4, 4)))
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        world = np.column_stack((pose.x + c * robot[:, 0] - s * robot[:, 1], pose.y + s * robot[:, 0] + c * robot[:, 1]))
        assert np.array_equal(scan.points_map(pose), world)
        pts = np.vstack((world, rng.uniform(-0.5, 3.5, (50, 2)), [[np.nan, 1.0], [1.0, np.inf], [-1e300, 1e300]]))
        with np.errstate(invalid="ignore"):
            fx = np.floor((pts[:, 0] - grid.info.origin.x) / grid.info.resolution)
            fy = np.floor((pts[:, 1] - grid.info.origin.y) / grid.info.resolution)
        ok = (fx >= 0) & (fx < grid.info.width) & (fy >= 0) & (fy < grid.info.height)
        want = np.full(len(pts), field.max_distance)
        want[ok] = field.distance[fy[ok].astype(np.int64), fx[ok].astype(np.int64)]
        assert np.array_equal(field.distance_at(pts), want)
