"""Log readers: CARMEN FLASER / ROBOTLASER1 lines on hand-written logs (angles, range limit, mounting
pose, order, errors), and ROS 2 bags written here with rosbags (odometry interpolation, mounting pose
from /tf_static, topic choice)."""

import gzip
import math

import numpy as np
import pytest

from nav_core.geometry import Pose2D
from nav_core.laser import LaserScan
from nav_core.logs import LogFormatError, is_rosbag2, read_log
from nav_core.logs.carmen import flaser_angles, read_carmen


def flaser(ranges, odom=(0.0, 0.0, 0.0), laser=(0.0, 0.0, 0.0), t=1.0):
    vals = " ".join(str(r) for r in ranges)
    return f"FLASER {len(ranges)} {vals} {laser[0]} {laser[1]} {laser[2]} {odom[0]} {odom[1]} {odom[2]} {t} host {t + 0.5}\n"


def test_flaser_angles_follow_carmen():
    assert flaser_angles(180) == pytest.approx((-math.pi / 2, math.radians(1.0)))
    assert flaser_angles(181) == pytest.approx((-math.pi / 2, math.radians(1.0)))
    assert flaser_angles(361) == pytest.approx((-math.pi / 2, math.radians(0.5)))


def test_flaser_lines_give_scans_at_the_odometry_poses(tmp_path):
    path = tmp_path / "a.log"
    path.write_text("# comment\nPARAM robot_frontlaser_offset 0.1 nohost 0\n"
                    "ODOM 0 0 0 0 0 0 0.5 host 0.5\n"
                    + flaser([1.0] * 179 + [81.83], odom=(1.0, 2.0, 0.5), laser=(9.0, 9.0, 9.0), t=2.0)
                    + flaser([2.0] * 180, odom=(1.5, 2.0, 0.5), t=3.0))
    log = read_carmen(path)
    assert log.format == "carmen" and len(log) == 2
    first = log.scans[0]
    assert first.stamp == 2.0 and first.odom == Pose2D(1.0, 2.0, 0.5)  # the odometry pose, not the laser's
    assert first.scan.sensor_pose == Pose2D(0.1, 0.0, 0.0)  # the PARAM's forward offset
    assert first.scan.range_max == 81.83  # the log's largest reading is "no return"
    assert first.scan.valid_mask().sum() == 179
    assert first.scan.angle_increment == pytest.approx(math.radians(1.0))
    assert any("ODOM" in note for note in log.notes)
    assert log.travelled() == pytest.approx(0.5)


def test_flaser_range_max_from_the_caller_or_a_param(tmp_path):
    path = tmp_path / "b.log"
    path.write_text(flaser([1.0, 5.0, 20.0]))
    assert read_carmen(path, range_max=10.0).scans[0].scan.valid_mask().tolist() == [True, True, False]
    path.write_text("PARAM laser_front_laser_max_range 30 nohost 0\n" + flaser([1.0, 5.0, 20.0]))
    assert read_carmen(path).scans[0].scan.range_max == 30.0


def test_robotlaser1_has_its_own_angles_and_mount(tmp_path):
    ranges = [1.0, 2.0, 3.0, 50.0]
    line = ("ROBOTLASER1 0 -0.5 1.0 0.25 40.0 0.01 0 4 " + " ".join(map(str, ranges)) + " 0 "
            + "1.2 2.0 0.0 1.0 2.0 0.0 0 0 0.5 0.3 0 7.5 host 7.6\n")
    path = tmp_path / "c.log.gz"
    with gzip.open(path, "wt") as fh:
        fh.write(line)
    scan = read_log(path).scans[0]
    assert scan.stamp == 7.5 and scan.odom == Pose2D(1.0, 2.0, 0.0)
    assert (scan.scan.angle_min, scan.scan.angle_increment, scan.scan.range_max) == (-0.5, 0.25, 40.0)
    assert scan.scan.sensor_pose.x == pytest.approx(0.2) and scan.scan.sensor_pose.y == pytest.approx(0.0)
    assert scan.scan.valid_mask().tolist() == [True, True, True, False]


def test_a_malformed_line_is_named(tmp_path):
    path = tmp_path / "d.log"
    path.write_text(flaser([1.0] * 4) + "FLASER 180 1.0 2.0\n")
    with pytest.raises(LogFormatError, match="line 2: malformed FLASER"):
        read_carmen(path)


def test_topics_are_refused_for_a_carmen_log(tmp_path):
    path = tmp_path / "e.log"
    path.write_text(flaser([1.0] * 4))
    assert not is_rosbag2(path)
    with pytest.raises(LogFormatError, match="ROS 2 bags"):
        read_log(path, scan_topic="/scan")


# --- ROS 2 bags ------------------------------------------------------------------


def write_bag(path, odom_stamps, scan_stamps, mount=Pose2D(0.2, 0.0, 0.0), extra_scan_topic=False):
    """A bag of odometry driving along x at 1 m/s and scans of 5 beams, written with rosbags."""
    from rosbags.rosbag2 import Writer

    from nav_core.logs.rosbag2 import RosMessages, ros_typestore, stamp_ns

    store = ros_typestore()
    ros = RosMessages(store)
    with Writer(path, version=9) as w:
        odom = w.add_connection("/wheel_odom", "nav_msgs/msg/Odometry", typestore=store)
        scan = w.add_connection("/front_scan", "sensor_msgs/msg/LaserScan", typestore=store)
        if extra_scan_topic:
            w.add_connection("/rear_scan", "sensor_msgs/msg/LaserScan", typestore=store)
        tf = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store)
        msg = ros.tf([ros.transform(0.0, "base_link", "laser", mount)])
        w.write(tf, 0, store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
        for t in odom_stamps:
            msg = ros.odometry(t, Pose2D(t, 0.0, 0.1 * t), 1.0, 0.1)
            w.write(odom, stamp_ns(t), store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
        for t in scan_stamps:
            s = LaserScan(-1.0, 0.5, np.array([1.0, 2.0, np.inf, 3.0, 4.0]), 0.1, 8.0, t)
            w.write(scan, stamp_ns(t), store.serialize_cdr(ros.laser_scan(s), "sensor_msgs/msg/LaserScan"))


def test_a_bag_pairs_each_scan_with_the_interpolated_odometry(tmp_path):
    pytest.importorskip("rosbags")
    bag = tmp_path / "bag"
    write_bag(bag, odom_stamps=[0.0, 0.1, 0.2, 0.3], scan_stamps=[0.05, 0.25, 0.5])
    assert is_rosbag2(bag)
    log = read_log(bag)
    assert log.format == "rosbag2"
    assert [s.stamp for s in log.scans] == [0.05, 0.25]  # 0.5 s lies past the odometry
    first = log.scans[0]
    assert first.odom.x == pytest.approx(0.05) and first.odom.theta == pytest.approx(0.005)
    assert first.scan.sensor_pose == Pose2D(pytest.approx(0.2), 0.0, 0.0)
    assert first.scan.range_max == 8.0 and first.scan.angle_increment == 0.5
    assert first.scan.valid_mask().tolist() == [True, True, False, True, True]
    assert any("dropped 1 scan" in note for note in log.notes)


def test_a_bag_topic_must_be_named_when_two_fit(tmp_path):
    pytest.importorskip("rosbags")
    bag = tmp_path / "bag"
    write_bag(bag, [0.0, 1.0], [0.5], extra_scan_topic=True)
    with pytest.raises(LogFormatError, match="several sensor_msgs/msg/LaserScan topics"):
        read_log(bag)
    assert len(read_log(bag, scan_topic="/front_scan")) == 1
    with pytest.raises(LogFormatError, match="no topic '/nope'"):
        read_log(bag, scan_topic="/front_scan", odom_topic="/nope")


def test_the_shipped_logs_are_the_ones_their_readme_describes():
    # every log under data/ is named in its README with the sha256 of the file as shipped, and reads
    # as the scans it says: no log is changed or swapped without the README saying so
    import hashlib
    import re
    from pathlib import Path

    data = Path(__file__).parent / "data"
    readme = (data / "README.md").read_text()
    logs = sorted(data.glob("*.log.gz"))
    assert len(logs) >= 4
    expected = {"intel-lab-corrected-flaser.log.gz": (910, 180), "aces-corrected-flaser.log.gz": (440, 180),
                "csail-corrected-flaser.log.gz": (406, 361)}
    for path in logs:
        assert f"`{path.name}`" in readme, path.name
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        assert digest in re.findall(r"[0-9a-f]{64}", readme), f"{path.name}: sha256 {digest} not in the README"
        if path.name in expected:
            log = read_log(path)
            assert (len(log), len(log.scans[0].scan.ranges)) == expected[path.name]
