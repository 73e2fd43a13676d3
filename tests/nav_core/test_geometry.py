import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nav_core.geometry import (
    Pose2D,
    Quaternion,
    angle_diff,
    convex_polygons_overlap,
    integrate_unicycle,
    points_robot_to_map,
    quaternion_to_yaw,
    robot_to_map,
    wrap_angle,
    yaw_to_quaternion,
)

finite = st.floats(-10, 10, allow_nan=False)
angles = st.floats(-20, 20, allow_nan=False)


def test_wrap_angle_known_values():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert angle_diff(0.1, 2 * math.pi - 0.1) == pytest.approx(0.2)


@given(angles)
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_robot_to_map_matches_seed_formula_by_hand():
    # robot at (1, 2) facing +y: a point 1 m ahead is at (1, 3), 1 m to the left at (0, 2)
    pose = Pose2D(1.0, 2.0, math.pi / 2)
    assert robot_to_map(pose, 1.0, 0.0) == pytest.approx((1.0, 3.0))
    assert robot_to_map(pose, 0.0, 1.0) == pytest.approx((0.0, 2.0))


@given(finite, finite, angles, finite, finite)
def test_robot_to_map_equals_seed_expression(rx, ry, th, px, py):
    mx, my = robot_to_map(Pose2D(rx, ry, th), px, py)
    assert mx == pytest.approx(rx + px * math.cos(th) - py * math.sin(th), abs=1e-9)
    assert my == pytest.approx(ry + px * math.sin(th) + py * math.cos(th), abs=1e-9)
    vec = points_robot_to_map(Pose2D(rx, ry, th), np.array([[px, py]]))
    assert vec[0] == pytest.approx((mx, my), abs=1e-9)


@given(angles)
def test_quaternion_round_trip(yaw):
    q = yaw_to_quaternion(yaw)
    assert q.x == 0.0 and q.y == 0.0
    assert q.z**2 + q.w**2 == pytest.approx(1.0)
    assert quaternion_to_yaw(q) == pytest.approx(wrap_angle(yaw), abs=1e-9) or abs(
        abs(quaternion_to_yaw(q)) - math.pi
    ) < 1e-9


def test_quaternion_identity_is_zero_yaw():
    # the seed's goals carry orientation.w = 1: "no specific orientation"
    assert quaternion_to_yaw(Quaternion(0.0, 0.0, 0.0, 1.0)) == 0.0


@given(finite, finite, angles, finite, finite, angles)
def test_compose_inverse_identity(x, y, th, x2, y2, th2):
    a = Pose2D(x, y, th)
    b = Pose2D(x2, y2, th2)
    ident = a.compose(a.inverse())
    assert (ident.x, ident.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert abs(wrap_angle(ident.theta)) < 1e-9
    back = a.compose(b.relative_to(a))
    assert (back.x, back.y) == pytest.approx((b.x, b.y), abs=1e-8)
    assert abs(angle_diff(back.theta, b.theta)) < 1e-9


def test_compose_by_hand():
    a = Pose2D(1.0, 0.0, math.pi / 2)
    c = a.compose(Pose2D(1.0, 0.0, 0.0))
    assert (c.x, c.y, c.theta) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_integrate_unicycle_straight_and_arc():
    p = integrate_unicycle(Pose2D(0, 0, 0), 1.0, 0.0, 2.0)
    assert (p.x, p.y, p.theta) == pytest.approx((2.0, 0.0, 0.0))
    # a quarter circle of radius 1
    q = integrate_unicycle(Pose2D(0, 0, 0), math.pi / 2, math.pi / 2, 1.0)
    assert (q.x, q.y, q.theta) == pytest.approx((1.0, 1.0, math.pi / 2))


def test_pad_convex_polygon_moves_every_edge_out_by_the_padding():
    from nav_core.geometry import pad_convex_polygon

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    for poly in (square, square[::-1]):  # either winding
        padded = pad_convex_polygon(poly, 0.1)
        assert np.allclose(np.sort(padded, axis=0), np.sort(poly + np.sign(poly - 0.5) * 0.1, axis=0))
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    padded = pad_convex_polygon(tri, 0.1)
    # each edge's line moved 0.1 outwards: the hypotenuse x + y = 1 to x + y = 1 + 0.1 sqrt(2)
    assert np.allclose(padded[0], (-0.1, -0.1))
    assert np.allclose(padded[1:].sum(axis=1), 1 + 0.1 * math.sqrt(2)) and np.allclose(padded[1:].min(axis=1), -0.1)
    assert np.array_equal(pad_convex_polygon(tri, 0.0), tri)
    with pytest.raises(ValueError, match="padding"):
        pad_convex_polygon(tri, -0.01)
    with pytest.raises(ValueError, match="repeat"):
        pad_convex_polygon(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]), 0.1)


def test_convex_polygons_overlap_by_separating_axes():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert convex_polygons_overlap(sq, sq + [0.5, 0.5])
    assert not convex_polygons_overlap(sq, sq + [1.0, 0.0])  # touching along an edge
    assert not convex_polygons_overlap(sq, sq + [1.2, 0.0])
    diamond = np.array([[0.0, -0.5], [0.5, 0.0], [0.0, 0.5], [-0.5, 0.0]]) + [1.45, 0.5]
    assert convex_polygons_overlap(sq, diamond)  # a corner 5 cm into the square's side
    assert not convex_polygons_overlap(sq, diamond, depth=0.06) and convex_polygons_overlap(sq, diamond, depth=0.04)
    # apart along a diagonal: only the diamond's edge normals separate them
    assert not convex_polygons_overlap(sq, np.array([[1.1, 1.6], [1.6, 1.1], [2.0, 2.0]]))
    assert convex_polygons_overlap(sq[::-1], sq + [0.5, 0.5])  # either winding
