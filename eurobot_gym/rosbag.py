"""A ROS 2 bag of a match: the seed robot's topics, written from the mission simulation's tick seam.

:class:`BagRecorder` is a tick observer (``MissionSimulation.tick_observers``):
attached to a simulation, it writes every control period's
:class:`~eurobot_gym.messages.TickMessages` to a rosbag2 (sqlite3 or mcap
storage) through the optional ``rosbags`` package (``pip install -e '.[ros]'``),
stamped in sim time (the match clock, from 0 s), with the seed's topic graph:

| topic | type | when |
|---|---|---|
| /clock | rosgraph_msgs/Clock | every control period (20 Hz) |
| /odom | nav_msgs/Odometry (odom -> base_link) | every control period |
| /tf | tf2_msgs/TFMessage: map -> odom, odom -> base_link | every control period |
| /tf_static | tf2_msgs/TFMessage: base_link -> laser | with the first scan |
| /scan | sensor_msgs/LaserScan (frame laser) | every LiDAR sweep (10 Hz) |
| /amcl_pose | geometry_msgs/PoseWithCovarianceStamped | at the LiDAR's rate (10 Hz) |
| /map | nav_msgs/OccupancyGrid | at the start (the known table map); SLAM: its map every ``map_period`` |
| /plan | nav_msgs/Path | whenever the navigator's plan changes (empty: no plan) |
| /crate/detections | eurobot_interfaces/CrateDetectionArray (frame base_link) | every camera frame |
| /pantry/detections | eurobot_interfaces/PantryDetectionArray (frame base_link) | every camera frame |
| /manipulation/command | eurobot_interfaces/CrateManipulation | every pick / place request |

The seed's own messages are defined in :data:`EUROBOT_INTERFACES` (.msg
text) and registered with the bag, which stores their definitions: rosbags
(and any reader that decodes from the stored definitions) reads them without
the package; ``ros2 bag play`` needs an eurobot_interfaces package built from
them for those three topics (the standard ones play as they are).
The recorder only reads the simulation: an episode is the same with and
without it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from nav_core.grid import OccupancyGrid
from nav_core.logs.rosbag2 import RosMessages, require_rosbags, ros_typestore, stamp_ns

from .messages import CrateDetection, CrateManipulation, PantryDetection, TickMessages

__all__ = ["EUROBOT_INTERFACES", "TOPICS", "eurobot_typestore", "BagRecorder"]

EUROBOT_INTERFACES: dict[str, str] = {
    "eurobot_interfaces/msg/CrateDetection": (
        "# A crate seen by the camera, in the robot frame (x forward, y left)\n"
        "float64 x        # [m]\n"
        "float64 y        # [m]\n"
        "string color     # the colour of the face up: blue or yellow\n"
    ),
    "eurobot_interfaces/msg/CrateDetectionArray": (
        "std_msgs/Header header\n"
        "eurobot_interfaces/CrateDetection[] detections\n"
    ),
    "eurobot_interfaces/msg/PantryDetection": (
        "# A pantry seen by the camera: its id and centre in the robot frame\n"
        "int32 id\n"
        "float64 x        # [m]\n"
        "float64 y        # [m]\n"
    ),
    "eurobot_interfaces/msg/PantryDetectionArray": (
        "std_msgs/Header header\n"
        "eurobot_interfaces/PantryDetection[] detections\n"
    ),
    "eurobot_interfaces/msg/CrateManipulation": (
        "int32 crate_id      # ID of target crate\n"
        "int32 command       # 0=PICK, 1=PLACE\n"
    ),
}
"""The seed's eurobot_interfaces messages as .msg text (CrateManipulation as the seed defines it;
the detections with the fields its task manager reads: x, y, color and id, x, y)."""

TOPICS: dict[str, str] = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/scan": "sensor_msgs/msg/LaserScan",
    "/amcl_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/map": "nav_msgs/msg/OccupancyGrid",
    "/plan": "nav_msgs/msg/Path",
    "/crate/detections": "eurobot_interfaces/msg/CrateDetectionArray",
    "/pantry/detections": "eurobot_interfaces/msg/PantryDetectionArray",
    "/manipulation/command": "eurobot_interfaces/msg/CrateManipulation",
}
"""Every topic a match's bag has, with its message type."""


def eurobot_typestore() -> Any:
    """A rosbags Typestore of the ROS 2 Humble types and :data:`EUROBOT_INTERFACES`."""
    return ros_typestore(EUROBOT_INTERFACES)


def _latched_qos() -> list:
    """The transient-local QoS of a latched topic (/map, /tf_static), as ROS 2 publishes them."""
    try:
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    except ImportError:  # a rosbags without typed QoS profiles: the writer's default
        return []

    never = QosTime(0x7FFFFFFF, 0xFFFFFFFF)
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                never, never, QosLiveliness.AUTOMATIC, never, False)]


class BagRecorder:
    """Writes a match's topics to a rosbag2 at ``path`` (a folder that must not exist yet).

    storage: "sqlite3" or "mcap"; map_period: sim time between two /map
    messages of a SLAM localizer [s] (the known map of the other localizers
    is written once). Use :meth:`attach` after the env's reset, and
    :meth:`close` (or a ``with`` block) at the end; ``counts`` holds the
    messages written per topic. An attached recorder holds an open bag: close
    it before copying or pickling the env.
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3", map_period: float = 1.0) -> None:
        require_rosbags()
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
        if storage not in plugins:
            raise ValueError(f"storage must be one of {sorted(plugins)} (got {storage!r})")
        if not (math.isfinite(map_period) and map_period > 0):
            raise ValueError(f"map_period must be > 0 s (got {map_period!r})")
        self.path = Path(path)
        self.store = eurobot_typestore()
        self.ros = RosMessages(self.store)
        self.map_period = float(map_period)
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        except TypeError:  # a rosbags before the version argument writes its one version
            self._writer = Writer(self.path, storage_plugin=plugins[storage])
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = dict.fromkeys(TOPICS, 0)
        self._sim = None
        self._static_written = False
        self._last_plan: np.ndarray | None = None
        self._plan_written = False
        self._next_map = 0.0
        self._static_map: OccupancyGrid | None = None
        self._slam = None
        self._scan_period = 0.0
        self._next_pose = 0.0

    # --- lifecycle ---
    def attach(self, sim: Any) -> None:
        """Open the bag, write the start (map, first odometry, detections) and register as ``sim``'s
        tick observer; ``sim`` is a :class:`~eurobot_gym.mission.MissionSimulation` just reset."""
        if self._sim is not None:
            raise RuntimeError("this recorder is attached already: one recorder writes one match")
        self._writer.open()
        latched = _latched_qos()
        for topic, msgtype in TOPICS.items():
            qos = latched if topic in ("/map", "/tf_static") else ()
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store,
                                                                   offered_qos_profiles=qos)
        self._writer.set_custom_data("eurobot_gym.source", "eurobot_gym.rosbag.BagRecorder (sim time)")
        self._sim = sim
        localizer = sim.localizer
        self._slam = getattr(localizer, "slam", None)
        pf = getattr(localizer, "filter", None)
        if self._slam is None:
            from .table_map import table_occupancy_grid

            self._static_map = pf.grid if pf is not None else table_occupancy_grid(0.02, margin=0.1)
        self._scan_period = 1.0 / sim.config.sensors.lidar.rate
        self(sim.tick_messages())
        sim.tick_observers.append(self)

    def close(self) -> None:
        """Detach from the simulation and finish the bag (its metadata.yaml)."""
        if self._sim is not None and self in self._sim.tick_observers:
            self._sim.tick_observers.remove(self)
        if self._connections:
            self._writer.close()
            self._connections = {}

    def __enter__(self) -> "BagRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- writing ---
    def _write(self, topic: str, stamp: float, msg: Any) -> None:
        msgtype = TOPICS[topic]
        self._writer.write(self._connections[topic], stamp_ns(stamp), self.store.serialize_cdr(msg, msgtype))
        self.counts[topic] += 1

    def __call__(self, m: TickMessages) -> None:
        """Write one control period's messages."""
        ros = self.ros
        t = m.stamp
        odom = m.odometry
        est = m.estimate
        self._write("/clock", t, ros.clock(t))
        self._write("/odom", t, ros.odometry(t, odom.pose, odom.twist.v, odom.twist.omega))
        map_to_odom = est.pose.compose(odom.pose.inverse())
        self._write("/tf", t, ros.tf([ros.transform(t, "map", "odom", map_to_odom),
                                      ros.transform(t, "odom", "base_link", odom.pose)]))
        if m.scan is not None:
            if not self._static_written:
                self._write("/tf_static", t, ros.tf([ros.transform(t, "base_link", "laser", m.scan.sensor_pose)]))
                self._static_written = True
            self._write("/scan", t, ros.laser_scan(m.scan, "laser", self._scan_period))
        if t >= self._next_pose - 1e-9:  # at the LiDAR's rate, scans or not (the fast variant takes none)
            self._next_pose += self._scan_period
            self._write("/amcl_pose", t, ros.pose_with_covariance(t, est.pose, est.covariance))
        self._write_map(t)
        self._write_plan(t, m.plan)
        if m.crates is not None:
            self._write("/crate/detections", t, self._crates(t, m.crates))
        if m.pantries is not None:
            self._write("/pantry/detections", t, self._pantries(t, m.pantries))
        if m.manipulation is not None:
            self._write("/manipulation/command", t, self._manipulation(m.manipulation))

    def _write_map(self, t: float) -> None:
        if self._static_map is not None:
            if self.counts["/map"] == 0:
                self._write("/map", t, self.ros.occupancy_grid(t, self._static_map))
        elif t >= self._next_map - 1e-9:
            self._next_map = t + self.map_period
            self._write("/map", t, self.ros.occupancy_grid(t, self._slam.occupancy_grid()))

    def _write_plan(self, t: float, plan: np.ndarray | None) -> None:
        last = self._last_plan
        if self._plan_written and (plan is last or (plan is not None and last is not None
                                                     and plan.shape == last.shape and np.array_equal(plan, last))):
            return
        self._last_plan = plan
        self._plan_written = True
        self._write("/plan", t, self.ros.path(t, np.zeros((0, 3)) if plan is None else plan))

    def _crates(self, t: float, crates: tuple[CrateDetection, ...]) -> Any:
        T = self.store.types
        item = T["eurobot_interfaces/msg/CrateDetection"]
        return T["eurobot_interfaces/msg/CrateDetectionArray"](
            header=self.ros.header(t, "base_link"),
            detections=[item(x=float(c.x), y=float(c.y), color=c.color.value) for c in crates])

    def _pantries(self, t: float, pantries: tuple[PantryDetection, ...]) -> Any:
        T = self.store.types
        item = T["eurobot_interfaces/msg/PantryDetection"]
        return T["eurobot_interfaces/msg/PantryDetectionArray"](
            header=self.ros.header(t, "base_link"),
            detections=[item(id=int(p.id), x=float(p.x), y=float(p.y)) for p in pantries])

    def _manipulation(self, request: CrateManipulation) -> Any:
        return self.store.types["eurobot_interfaces/msg/CrateManipulation"](
            crate_id=int(request.crate_id), command=int(request.command))

