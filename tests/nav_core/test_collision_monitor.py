"""The collision monitor: commands checked against raw points and known outlines, by hand and against
exact polygon geometry on random cases (a command it allows never sweeps the footprint into the body)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_core.collision_monitor import CollisionMonitor, CollisionMonitorConfig
from nav_core.config import ConfigError, from_mapping
from nav_core.geometry import Pose2D, Twist2D, convex_polygons_overlap, outline_points
from nav_core.params import NavConfig

HALF = 0.15
FOOTPRINT = np.array([[HALF, HALF], [-HALF, HALF], [-HALF, -HALF], [HALF, -HALF]])


def box(cx, cy, half=HALF, yaw=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[cx + c * x - s * y, cy + s * x + c * y] for x, y in FOOTPRINT * (half / HALF)])


def test_a_box_ahead_stops_driving_into_it_and_turning_corners_into_it():
    m = CollisionMonitor(FOOTPRINT)
    here = Pose2D(0.0, 0.0, 0.0)
    m.set_polygon(box(0.32, 0.0))  # 2 cm ahead of the front face
    assert not m.allows(here, Twist2D(0.2, 0.0))
    assert m.allows(here, Twist2D(-0.2, 0.0))
    assert not m.allows(here, Twist2D(0.0, 2.0))  # a corner swings 6 cm out
    m.set_polygon(box(0.36, 0.0))  # 6 cm: a slow creep stays clear of the margin, a turn does not
    assert m.allows(here, Twist2D(0.05, 0.0)) and not m.allows(here, Twist2D(0.0, 2.0))
    m.set_polygon(box(0.43, 0.0))  # beyond the corners' circle and the margin
    assert m.allows(here, Twist2D(0.0, 2.0)) and m.allows(here, Twist2D(0.0, -2.0))
    assert m.limit(here, Twist2D(0.2, 0.0)) == Twist2D(0.2, 0.0)  # 3 cm after 0.3 s: allowed as it is
    m.set_polygon(box(0.36, 0.0))  # 6 cm: 0.2 m/s comes within the margin, half of it does not
    assert m.limit(here, Twist2D(0.2, 0.0)) == Twist2D(0.1, 0.0)
    m.set_polygon(box(0.305, 0.0))  # 5 mm: not even a quarter
    assert m.limit(here, Twist2D(0.2, 0.0)) is None
    assert m.allows(here, Twist2D(0.0, 0.0))  # standing still is always allowed


def test_pressed_it_may_move_away_or_along_but_not_closer():
    m = CollisionMonitor(FOOTPRINT)
    here = Pose2D(0.0, 0.0, 0.0)
    m.set_polygon(box(0.0, 0.305))  # 5 mm beside the left face, inside the margin
    assert m.allows(here, Twist2D(0.2, 0.0)) and m.allows(here, Twist2D(-0.2, 0.0))  # along it
    assert not m.allows(here, Twist2D(0.2, 1.0))  # curving into it
    assert not m.allows(here, Twist2D(0.2, -1.0))  # curving away swings the rear corner into it
    assert m.allows(here, Twist2D(0.0, 0.0))
    assert not m.allows(here, Twist2D(0.0, 1.0)) and not m.allows(here, Twist2D(0.0, -1.0))  # a corner swings in


def test_points_far_off_are_not_looked_at_and_nothing_set_allows_all():
    m = CollisionMonitor(FOOTPRINT)
    assert m.empty and m.allows(Pose2D(0, 0, 0), Twist2D(0.5, 3.0))
    m.set_points(np.array([[2.0, 0.0], [2.0, 0.1]]))
    assert not m.empty and m.allows(Pose2D(0, 0, 0), Twist2D(0.5, 0.0))
    m.set_points(None)
    assert m.empty


def test_a_body_coming_on_is_no_reason_to_turn_into_it():
    m = CollisionMonitor(FOOTPRINT)
    here = Pose2D(0.0, 0.0, 0.0)
    m.set_polygon(box(0.34, 0.0))  # 4 cm ahead, coming at 0.3 m/s
    coming = (-0.3, 0.0)
    assert m.allows(here, Twist2D(-0.3, 0.0), coming)  # backing away keeps the gap
    assert not m.allows(here, Twist2D(0.1, 0.0), coming)  # driving on closes it faster than standing would
    assert not m.allows(here, Twist2D(0.0, 2.0), coming)  # the corners would meet it where it is now
    m.set_polygon(box(0.55, 0.0))  # 25 cm between the faces, coming at 0.5 m/s
    coming = (-0.5, 0.0)
    assert not m.allows(here, Twist2D(0.4, 0.0), coming)  # together they close 27 cm in 0.3 s
    assert m.allows(here, Twist2D(0.2, 0.0), coming)  # 21 cm: clear
    assert m.allows(here, Twist2D(0.4, 0.0))  # standing there, 0.4 m/s is clear too


def test_a_polygons_points_are_its_outline_drawn_when_needed():
    m = CollisionMonitor(FOOTPRINT)
    poly = box(1.0, 1.0, yaw=0.3)
    m.set_polygon(poly)
    assert np.allclose(m.points, outline_points(poly, 0.01))
    pts = outline_points(np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.05]]), 0.02)
    assert len(pts) == 5 + 3 + 6 and np.allclose(pts[0], [0, 0]) and np.allclose(pts[5], [0.1, 0.0])
    with pytest.raises(ValueError, match="spacing"):
        outline_points(poly, 0.0)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="margin"):
        CollisionMonitorConfig(margin=-0.01)
    with pytest.raises(ConfigError, match="time_before_collision"):
        from_mapping(NavConfig, {"collision_monitor": {"time_before_collision": 0.0}})
    assert from_mapping(NavConfig, {"collision_monitor": {"enabled": False}}).collision_monitor.enabled is False
    with pytest.raises(ConfigError, match="footprint"):
        CollisionMonitor(np.array([[0.0, 0.0], [1.0, 0.0]]))


def _overlap(a, b):
    """Whether two convex polygons overlap by more than 1 mm."""
    return convex_polygons_overlap(a, b, 1e-3)


def _swept_into(pose, cmd, body, horizon):
    """Whether the footprint, driven at cmd from pose, overlaps the body within the horizon (dense)."""
    for t in np.linspace(0.0, horizon, 241):
        th = pose.theta + cmd.omega * t
        if abs(cmd.omega) > 1e-9:
            x = pose.x + cmd.v / cmd.omega * (math.sin(th) - math.sin(pose.theta))
            y = pose.y - cmd.v / cmd.omega * (math.cos(th) - math.cos(pose.theta))
        else:
            x, y = pose.x + cmd.v * t * math.cos(th), pose.y + cmd.v * t * math.sin(th)
        c, s = math.cos(th), math.sin(th)
        fp = np.column_stack((x + c * FOOTPRINT[:, 0] - s * FOOTPRINT[:, 1], y + s * FOOTPRINT[:, 0] + c * FOOTPRINT[:, 1]))
        if _overlap(fp, body):
            return True
    return False


@settings(max_examples=300, deadline=None)
@given(d=st.floats(0.31, 0.6), bearing=st.floats(-math.pi, math.pi), yaw=st.floats(-math.pi, math.pi),
       v=st.floats(-0.5, 0.5), omega=st.floats(-2.5, 2.5))
def test_an_allowed_command_never_sweeps_the_footprint_into_the_body(d, bearing, yaw, v, omega):
    body = box(d * math.cos(bearing), d * math.sin(bearing), yaw=yaw)
    here = Pose2D(0.0, 0.0, 0.0)
    if _overlap(np.array(FOOTPRINT), body):
        return  # starts in contact: the pressed case, tested by hand above
    m = CollisionMonitor(FOOTPRINT)
    m.set_polygon(body)
    cmd = Twist2D(v, omega)
    if m.allows(here, cmd):
        assert not _swept_into(here, cmd, body, m.config.time_before_collision)
    # and the raw points of the same outline give the same answer
    m2 = CollisionMonitor(FOOTPRINT)
    m2.set_points(outline_points(body))
    assert m2.allows(here, cmd) == m.allows(here, cmd)
