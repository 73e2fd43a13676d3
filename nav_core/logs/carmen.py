"""CARMEN text logs (the classic 2D-LiDAR data sets' format) as a :class:`~nav_core.logs.SensorLog`.

Two laser messages carry a scan together with the odometry pose it was taken at:

* ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``:
  n readings over 180 degrees from -90 degrees (one degree apart for 180 or
  181 readings, half a degree for 360 or 361), ``odom_*`` the odometry pose.
  The line names no range limit: readings at the log's largest value are the
  scanner's "no return" (a SICK LMS reads 81.9 m), unless ``range_max`` is
  given or a PARAM line (``laser_front_laser_max_range``,
  ``robot_front_laser_max``) states one. The laser's forward offset on the
  robot comes from PARAM ``robot_frontlaser_offset`` (0 without it).
* ``ROBOTLASER1 type start_angle fov angular_resolution max_range accuracy remission_mode
  n r_1 .. r_n m e_1 .. e_m laser_x laser_y laser_theta robot_x robot_y robot_theta
  tv rv forward_safety side_safety turn_axis ipc_timestamp host logger_timestamp``:
  its own angles and range limit; the laser's mounting pose is the laser pose
  seen from the robot pose.

Other messages (ODOM, RAWLASER, NEFF, TRUEPOS, ...) are skipped: every scan
carries its odometry pose already. Comments start with ``#``. A gzipped log
(``.gz``, by its magic bytes) is read as it is.
"""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np

from ..geometry import Pose2D
from ..laser import LaserScan
from . import LogFormatError, LogScan, SensorLog

__all__ = ["read_carmen", "flaser_angles"]

RANGE_MAX_PARAMS = ("laser_front_laser_max_range", "robot_front_laser_max")
"""PARAM names whose value is the front laser's range limit [m]."""

MAX_LOG_BYTES = 2**31
"""Largest log read [bytes] (uncompressed): a log is held in memory."""


def flaser_angles(n: int) -> tuple[float, float]:
    """(angle_min, angle_increment) [rad] of an n-reading FLASER scan: 180 degrees from -90 degrees,
    n readings spanning it end to end for an odd n (181, 361), one step short of it for an even n."""
    if n < 2:
        raise ValueError(f"a FLASER scan needs at least 2 readings (got {n})")
    return -0.5 * math.pi, math.pi / (n - 1 if n % 2 else n)


def _open_text(path: Path) -> list[str]:
    with open(path, "rb") as fh:
        magic = fh.read(2)
    opener = gzip.open if magic == b"\x1f\x8b" else open
    with opener(path, "rb") as fh:
        raw = fh.read(MAX_LOG_BYTES + 1)
    if len(raw) > MAX_LOG_BYTES:
        raise LogFormatError(f"{path.name}: more than {MAX_LOG_BYTES} bytes of log")
    return raw.decode("ascii", errors="replace").splitlines()


def read_carmen(path: str | Path, range_max: float | None = None, range_min: float = 0.0) -> SensorLog:
    """Read the FLASER and ROBOTLASER1 scans of a CARMEN log, in file order.

    range_max: the FLASER scans' range limit [m] (None: a PARAM line's, else
    the log's largest reading, which then counts as no return);
    range_min: readings below this are dropped [m] (a CARMEN log states none).
    Errors (LogFormatError) name the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    params: dict[str, str] = {}
    flaser: list[tuple[float, Pose2D, np.ndarray]] = []
    scans: list[LogScan] = []
    skipped: dict[str, int] = {}
    order: list[tuple[str, int]] = []  # which list each scan went to, to keep the file's order
    for number, line in enumerate(_open_text(path), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        kind = tokens[0]
        try:
            if kind == "PARAM" and len(tokens) >= 3:
                params[tokens[1]] = tokens[2]
            elif kind == "FLASER":
                flaser.append(_flaser(tokens))
                order.append(("F", len(flaser) - 1))
            elif kind == "ROBOTLASER1":
                scans.append(_robotlaser(tokens, range_min))
                order.append(("R", len(scans) - 1))
            else:
                skipped[kind] = skipped.get(kind, 0) + 1
        except (ValueError, IndexError) as err:
            raise LogFormatError(f"{path.name}, line {number}: malformed {kind} message ({err})") from None
    notes = [f"skipped {n} {kind} line(s)" for kind, n in sorted(skipped.items())]
    flaser_scans: list[LogScan] = []
    if flaser:
        limit = range_max
        if limit is None:
            for name in RANGE_MAX_PARAMS:
                if name in params:
                    limit = float(params[name])
                    notes.append(f"FLASER range_max {limit} m from PARAM {name}")
                    break
        if limit is None:
            limit = float(max(float(np.max(r)) for _, _, r in flaser if len(r)))
            notes.append(f"FLASER range_max {limit} m: the log's largest reading (read as no return)")
        if not (math.isfinite(limit) and limit > range_min):
            raise LogFormatError(f"{path.name}: range_max must be a finite number above {range_min} m (got {limit})")
        offset = float(params.get("robot_frontlaser_offset", 0.0))
        mount = Pose2D(offset, 0.0, 0.0)
        for stamp, odom, ranges in flaser:
            angle_min, increment = flaser_angles(len(ranges))
            flaser_scans.append(LogScan(stamp, odom, LaserScan(angle_min, increment, ranges, range_min, limit,
                                                                stamp, mount)))
    merged = [flaser_scans[i] if which == "F" else scans[i] for which, i in order]
    stamps = np.array([s.stamp for s in merged])
    if len(stamps) > 1 and np.any(np.diff(stamps) < 0):
        notes.append(f"{int(np.sum(np.diff(stamps) < 0))} scan(s) stamped before their predecessor (kept in file order)")
    return SensorLog(merged, str(path), "carmen", notes)


def _floats(tokens: list[str]) -> np.ndarray:
    values = np.array([float(t) for t in tokens], dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError("a value is not finite")
    return values


def _flaser(tokens: list[str]) -> tuple[float, Pose2D, np.ndarray]:
    n = int(tokens[1])
    if n < 2 or len(tokens) < 2 + n + 7:
        raise ValueError(f"{len(tokens)} fields for {n} readings")
    ranges = np.array([float(t) for t in tokens[2:2 + n]], dtype=np.float64)
    _, _, _, ox, oy, oth, stamp = _floats(tokens[2 + n:2 + n + 7])  # the laser pose, then the odometry's
    return float(stamp), Pose2D(float(ox), float(oy), float(oth)), ranges


def _robotlaser(tokens: list[str], range_min: float) -> LogScan:
    start, fov, resolution, max_range = _floats(tokens[2:6])
    n = int(tokens[8])
    ranges = np.array([float(t) for t in tokens[9:9 + n]], dtype=np.float64)
    k = 9 + n
    m = int(tokens[k])
    k += 1 + m
    lx, ly, lth, rx, ry, rth = _floats(tokens[k:k + 6])
    stamp = float(_floats(tokens[k + 11:k + 12])[0])
    if len(ranges) != n or n < 1:
        raise ValueError(f"{len(ranges)} readings for {n}")
    if not max_range > range_min:
        raise ValueError(f"max_range {max_range} is not above range_min {range_min}")
    robot = Pose2D(float(rx), float(ry), float(rth))
    mount = Pose2D(float(lx), float(ly), float(lth)).relative_to(robot)
    scan = LaserScan(float(start), float(resolution), ranges, range_min, float(max_range), stamp, mount)
    return LogScan(stamp, robot, scan)
