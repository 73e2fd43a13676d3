"""Recorded sensor logs in: the scans of a robot and the odometry pose each was taken at.

Two formats are read, both into the same :class:`SensorLog`:

* CARMEN text logs (:mod:`nav_core.logs.carmen`: FLASER and ROBOTLASER1 lines,
  plain or gzipped), the format of the classic 2D-LiDAR SLAM data sets;
* ROS 2 bags (:mod:`nav_core.logs.rosbag2`: a sensor_msgs/LaserScan topic and a
  nav_msgs/Odometry topic, sqlite3 or mcap storage), through the optional
  ``rosbags`` package (``pip install -e '.[ros]'``), imported only when a bag
  is read.

:func:`read_log` picks the reader from the path. The log's own limits (the
LiDAR's ``range_max``, the angles, the mounting pose) travel with every scan;
nothing here assumes the Eurobot table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import Pose2D
from ..laser import LaserScan

__all__ = ["LogFormatError", "LogScan", "SensorLog", "read_log", "is_rosbag2"]


class LogFormatError(ValueError):
    """A log that cannot be read: the message names the file and the line or topic at fault."""


@dataclass(frozen=True)
class LogScan:
    """One scan of a log: its stamp [s], the odometry pose it was taken at (odom frame) [m, rad],
    and the scan itself (sensor frame, its mounting pose on the robot in ``scan.sensor_pose``)."""

    stamp: float
    odom: Pose2D
    scan: LaserScan


@dataclass
class SensorLog:
    """The scans of a log in time order, and where they came from.

    source: the file or bag read; format: "carmen" or "rosbag2"; notes: what
    the reader decided on the way (skipped lines, defaults taken), for the
    replay's report.
    """

    scans: list[LogScan]
    source: str
    format: str
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.scans)

    def odometry_xy(self) -> np.ndarray:
        """(N, 2) odometry positions of the scans [m]."""
        return np.array([(s.odom.x, s.odom.y) for s in self.scans], dtype=np.float64).reshape(-1, 2)

    def range_max(self) -> float:
        """The largest ``range_max`` of the scans [m] (NaN for an empty log)."""
        return max((s.scan.range_max for s in self.scans), default=math.nan)

    def valid_range_quantile(self, q: float) -> float:
        """The ``q`` quantile of the valid readings' ranges over the log [m] (0 when none is valid)."""
        valid = [s.scan.ranges[s.scan.valid_mask()] for s in self.scans]
        values = np.concatenate(valid) if valid else np.zeros(0)
        return float(np.quantile(values, q)) if len(values) else 0.0

    def travelled(self) -> float:
        """Length of the odometry path through the scans [m]."""
        xy = self.odometry_xy()
        return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def is_rosbag2(path: str | Path) -> bool:
    """Whether ``path`` is a ROS 2 bag: a folder holding metadata.yaml, or a .db3 / .mcap file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix in (".db3", ".mcap")


def read_log(path: str | Path, *, scan_topic: str | None = None, odom_topic: str | None = None,
             range_max: float | None = None) -> SensorLog:
    """Read a CARMEN log or a ROS 2 bag (by its path, see :func:`is_rosbag2`).

    scan_topic, odom_topic: the bag's LaserScan and Odometry topics (default:
    the only topic of each type, or ``/scan`` and ``/odom``); range_max: the
    LiDAR's range [m] where the log does not say it (CARMEN FLASER lines), see
    :func:`nav_core.logs.carmen.read_carmen`.
    """
    if is_rosbag2(path):
        from .rosbag2 import read_rosbag2

        return read_rosbag2(path, scan_topic=scan_topic, odom_topic=odom_topic)
    if scan_topic is not None or odom_topic is not None:
        raise LogFormatError(f"{path}: topics apply to ROS 2 bags, and this is not one (a CARMEN log?)")
    from .carmen import read_carmen

    return read_carmen(path, range_max=range_max)
