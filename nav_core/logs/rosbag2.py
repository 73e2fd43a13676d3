"""ROS 2 bags in and out: nav_core's records <-> the standard ROS message types, and a bag's scans.

Everything here goes through the optional ``rosbags`` package (pure Python,
no ROS install: ``pip install -e '.[ros]'``), imported when a function
needs it; without it, :func:`require_rosbags` says what to install.

* Reading (:func:`read_rosbag2`): a sensor_msgs/LaserScan topic and a
  nav_msgs/Odometry topic; each scan gets the odometry pose interpolated at
  its header stamp (scans outside the odometry's time span are dropped), and
  the LiDAR's mounting pose from the bag's /tf_static (else /tf) transform
  from the odometry's child frame to the scan's frame (identity if the bag
  has none). Message types come from the bag's own definitions.
* Writing: :func:`ros_typestore` (the ROS 2 Humble types, plus any .msg
  definitions given) and builders of the standard messages from nav_core's
  records (LaserScan, Odometry, TF, OccupancyGrid, Path,
  PoseWithCovarianceStamped), stamped in nanoseconds of sim time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import Pose2D, Quaternion, quaternion_to_yaw, yaw_to_quaternion
from ..grid import OccupancyGrid
from ..laser import LaserScan
from . import LogFormatError, LogScan, SensorLog

__all__ = [
    "require_rosbags",
    "ros_typestore",
    "RosMessages",
    "read_rosbag2",
    "stamp_ns",
    "SCAN_TYPE",
    "ODOM_TYPE",
]

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"

_INSTALL_HINT = "reading and writing ROS 2 bags needs the rosbags package: pip install -e '.[ros]'"


def require_rosbags() -> Any:
    """The ``rosbags`` package, or an ImportError saying how to install it."""
    try:
        import rosbags  # noqa: F401
        import rosbags.rosbag2  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError as err:
        raise ImportError(f"{_INSTALL_HINT} ({err})") from None
    return rosbags


def ros_typestore(msg_definitions: Mapping[str, str] | None = None) -> Any:
    """A rosbags Typestore of the ROS 2 Humble types plus ``msg_definitions`` (type name, e.g.
    ``pkg/msg/Name`` -> .msg text), registered so that a bag writer stores their definitions."""
    require_rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    if msg_definitions:
        types: dict = {}
        for name, text in msg_definitions.items():
            types.update(get_types_from_msg(text, name))
        store.register(types)
    return store


def stamp_ns(t: float) -> int:
    """Seconds as integer nanoseconds (a bag's timestamps)."""
    return int(round(t * 1e9))


def _covariance6(cov3: np.ndarray | None) -> np.ndarray:
    """The 6 x 6 row-major covariance over (x, y, z, roll, pitch, yaw) of a planar (x, y, yaw) one."""
    out = np.zeros(36, dtype=np.float64)
    if cov3 is not None:
        c = np.asarray(cov3, dtype=np.float64).reshape(3, 3)
        idx = (0, 1, 5)
        for i in range(3):
            for j in range(3):
                out[idx[i] * 6 + idx[j]] = c[i, j]
    return out


class RosMessages:
    """Builders of ROS 2 messages (rosbags objects of ``typestore``) from nav_core's records.

    Stamps are in seconds of sim time; frames are named as in the seed's
    stack: map, odom, base_link, laser.
    """

    def __init__(self, typestore: Any) -> None:
        self.store = typestore
        self.T = typestore.types

    def time(self, t: float) -> Any:
        ns = stamp_ns(t)
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(self, t: float, frame_id: str) -> Any:
        return self.T["std_msgs/msg/Header"](stamp=self.time(t), frame_id=frame_id)

    def pose(self, p: Pose2D) -> Any:
        T = self.T
        q = yaw_to_quaternion(p.theta)
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(p.x), y=float(p.y), z=0.0),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=q.x, y=q.y, z=q.z, w=q.w))

    def laser_scan(self, scan: LaserScan, frame_id: str = "laser", scan_time: float = 0.0) -> Any:
        """sensor_msgs/LaserScan; a no-return reading (NaN, inf, out of range) is written as +inf."""
        r = np.asarray(scan.ranges, dtype=np.float64)
        out = np.where(scan.valid_mask(), r, np.inf).astype(np.float32)
        n = len(out)
        return self.T[SCAN_TYPE](
            header=self.header(scan.stamp, frame_id),
            angle_min=float(scan.angle_min),
            angle_max=float(scan.angle_min + scan.angle_increment * max(n - 1, 0)),
            angle_increment=float(scan.angle_increment),
            time_increment=0.0,
            scan_time=float(scan_time),
            range_min=float(scan.range_min),
            range_max=float(scan.range_max),
            ranges=out,
            intensities=np.zeros(0, dtype=np.float32),
        )

    def odometry(self, t: float, pose: Pose2D, v: float, omega: float, pose_covariance: np.ndarray | None = None,
                 frame_id: str = "odom", child_frame_id: str = "base_link") -> Any:
        """nav_msgs/Odometry: pose in the odom frame, body twist (v forward [m/s], omega [rad/s])."""
        T = self.T
        twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=float(v), y=0.0, z=0.0),
                                             angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(omega)))
        return T[ODOM_TYPE](
            header=self.header(t, frame_id), child_frame_id=child_frame_id,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(pose), covariance=_covariance6(pose_covariance)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )

    def pose_with_covariance(self, t: float, pose: Pose2D, covariance: np.ndarray, frame_id: str = "map") -> Any:
        """geometry_msgs/PoseWithCovarianceStamped (the /amcl_pose message)."""
        T = self.T
        return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self.header(t, frame_id),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(pose), covariance=_covariance6(covariance)))

    def transform(self, t: float, parent: str, child: str, pose: Pose2D) -> Any:
        """geometry_msgs/TransformStamped: ``child``'s pose in ``parent``."""
        T = self.T
        q = yaw_to_quaternion(pose.theta)
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(pose.x), y=float(pose.y), z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q.x, y=q.y, z=q.z, w=q.w)))

    def tf(self, transforms: Iterable[Any]) -> Any:
        """tf2_msgs/TFMessage of the given TransformStamped messages."""
        return self.T[TF_TYPE](transforms=list(transforms))

    def occupancy_grid(self, t: float, grid: OccupancyGrid, frame_id: str = "map") -> Any:
        """nav_msgs/OccupancyGrid (row-major from the origin, -1 unknown, 0..100)."""
        T = self.T
        i = grid.info
        info = T["nav_msgs/msg/MapMetaData"](map_load_time=self.time(t), resolution=float(i.resolution),
                                             width=int(i.width), height=int(i.height), origin=self.pose(i.origin))
        return T["nav_msgs/msg/OccupancyGrid"](header=self.header(t, frame_id), info=info,
                                               data=np.ascontiguousarray(grid.data, dtype=np.int8).reshape(-1))

    def path(self, t: float, poses: np.ndarray, frame_id: str = "map") -> Any:
        """nav_msgs/Path of (N, 3) [x, y, yaw] poses (or (N, 2) positions, yaw 0)."""
        T = self.T
        poses = np.asarray(poses, dtype=np.float64)
        poses = poses.reshape(len(poses), -1) if poses.size else np.zeros((0, 3))
        stamped = [T["geometry_msgs/msg/PoseStamped"](header=self.header(t, frame_id),
                                                      pose=self.pose(Pose2D(p[0], p[1], p[2] if len(p) > 2 else 0.0)))
                   for p in poses]
        return T["nav_msgs/msg/Path"](header=self.header(t, frame_id), poses=stamped)

    def clock(self, t: float) -> Any:
        """rosgraph_msgs/Clock (the /clock of a sim-time bag)."""
        return self.T["rosgraph_msgs/msg/Clock"](clock=self.time(t))


# --- reading --------------------------------------------------------------------


def _seconds(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _yaw(q: Any) -> float:
    return quaternion_to_yaw(Quaternion(float(q.x), float(q.y), float(q.z), float(q.w)))


def _pick_topic(topics: Mapping[str, str], msgtype: str, wanted: str | None, default: str, where: str) -> str:
    if wanted is not None:
        if wanted not in topics:
            raise LogFormatError(f"{where}: no topic {wanted!r} (topics: {', '.join(sorted(topics)) or 'none'})")
        if topics[wanted] != msgtype:
            raise LogFormatError(f"{where}: topic {wanted!r} is {topics[wanted]}, not {msgtype}")
        return wanted
    of_type = sorted(t for t, ty in topics.items() if ty == msgtype)
    if len(of_type) == 1:
        return of_type[0]
    if default in of_type:
        return default
    if not of_type:
        raise LogFormatError(f"{where}: no {msgtype} topic (topics: {', '.join(sorted(topics)) or 'none'})")
    raise LogFormatError(f"{where}: several {msgtype} topics ({', '.join(of_type)}): name one")


def _interpolate(stamps: np.ndarray, poses: np.ndarray, t: float) -> Pose2D | None:
    """The odometry pose at ``t`` [s], linear between the neighbouring readings (yaw unwrapped)."""
    if len(stamps) == 0 or t < stamps[0] - 1e-9 or t > stamps[-1] + 1e-9:
        return None
    k = int(np.searchsorted(stamps, t))
    if k == 0 or stamps[min(k, len(stamps) - 1)] == t:
        p = poses[min(k, len(stamps) - 1)]
        return Pose2D(float(p[0]), float(p[1]), float(p[2]))
    if k >= len(stamps):
        p = poses[-1]
        return Pose2D(float(p[0]), float(p[1]), float(p[2]))
    t0, t1 = stamps[k - 1], stamps[k]
    a = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    p0, p1 = poses[k - 1], poses[k]
    dth = math.remainder(p1[2] - p0[2], 2 * math.pi)
    return Pose2D(float(p0[0] + a * (p1[0] - p0[0])), float(p0[1] + a * (p1[1] - p0[1])),
                  math.remainder(p0[2] + a * dth, 2 * math.pi))


def read_rosbag2(path: str | Path, scan_topic: str | None = None, odom_topic: str | None = None) -> SensorLog:
    """The scans of a ROS 2 bag (its folder, or a .db3 / .mcap file in it) with their odometry poses
    (see the module's docstring).

    scan_topic, odom_topic: default the bag's only LaserScan / Odometry
    topic, else ``/scan`` / ``/odom``. Errors (LogFormatError) name the bag
    and the topic.
    """
    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    bag = path.parent if path.is_file() else path
    where = f"bag {bag.name}"
    notes: list[str] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        scan_name = _pick_topic(topics, SCAN_TYPE, scan_topic, "/scan", where)
        odom_name = _pick_topic(topics, ODOM_TYPE, odom_topic, "/odom", where)
        tf_names = [t for t, ty in topics.items() if ty == TF_TYPE]
        wanted = [c for c in reader.connections if c.topic in (scan_name, odom_name, *tf_names)]
        odom_t: list[float] = []
        odom_p: list[tuple[float, float, float]] = []
        raw_scans: list[tuple[float, str, Any]] = []
        transforms: dict[tuple[str, str], tuple[bool, Pose2D]] = {}
        base_frame = None
        for conn, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == odom_name:
                p = msg.pose.pose
                odom_t.append(_seconds(msg.header.stamp))
                odom_p.append((float(p.position.x), float(p.position.y), _yaw(p.orientation)))
                base_frame = base_frame or msg.child_frame_id
            elif conn.topic == scan_name:
                raw_scans.append((_seconds(msg.header.stamp), msg.header.frame_id, msg))
            else:
                static = conn.topic == "/tf_static"
                for tr in msg.transforms:
                    key = (tr.header.frame_id, tr.child_frame_id)
                    if key not in transforms or (static and not transforms[key][0]):
                        tt = tr.transform
                        transforms[key] = (static, Pose2D(float(tt.translation.x), float(tt.translation.y),
                                                          _yaw(tt.rotation)))
    if not raw_scans:
        raise LogFormatError(f"{where}: topic {scan_name} holds no message")
    if not odom_t:
        raise LogFormatError(f"{where}: topic {odom_name} holds no message")
    order = np.argsort(np.asarray(odom_t), kind="stable")
    stamps = np.asarray(odom_t)[order]
    poses = np.asarray(odom_p)[order]
    scans: list[LogScan] = []
    dropped = 0
    mounts: dict[str, Pose2D] = {}
    for t, frame, msg in sorted(raw_scans, key=lambda item: item[0]):
        odom = _interpolate(stamps, poses, t)
        if odom is None:
            dropped += 1
            continue
        if frame not in mounts:
            mount = transforms.get((base_frame, frame), (False, None))[1] if base_frame else None
            if mount is None and frame != base_frame:
                notes.append(f"no transform {base_frame} -> {frame} in the bag: the LiDAR taken at the robot's centre")
            mounts[frame] = mount or Pose2D()
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        scans.append(LogScan(t, odom, LaserScan(float(msg.angle_min), float(msg.angle_increment), ranges,
                                                float(msg.range_min), float(msg.range_max), t, mounts[frame])))
    if dropped:
        notes.append(f"dropped {dropped} scan(s) outside the odometry's time span")
    notes.append(f"scans from {scan_name}, odometry from {odom_name}")
    return SensorLog(scans, str(bag), "rosbag2", notes)
