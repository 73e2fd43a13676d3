"""The seed's message shapes as small typed records: the topic graph's seam.

CrateDetection / PantryDetection come from the camera (robot frame),
CrateManipulation goes to the gripper, PoseStamped is a navigation goal,
PoseWithCovariance is the localizer's output and Odometry the wheel
odometry's. A ROS 2 bridge would translate these one to one.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from nav_core.geometry import Pose2D, Twist2D
from nav_core.laser import LaserScan
from nav_core.localization import PoseWithCovariance  # the /amcl_pose record, shared with nav_core

from .rules import Team

__all__ = [
    "CrateDetection",
    "PantryDetection",
    "ManipulationCommand",
    "CrateManipulation",
    "PoseStamped",
    "PoseWithCovariance",
    "Odometry",
    "TickMessages",
]


class CrateDetection(NamedTuple):
    """A crate seen by the camera: position in the robot frame [m], colour of the face up
    (a tuple: the camera makes a handful every frame)."""

    x: float
    y: float
    color: Team


class PantryDetection(NamedTuple):
    """A pantry seen by the camera: its id and centre in the robot frame [m]."""

    id: int
    x: float
    y: float


class ManipulationCommand(enum.IntEnum):
    """CrateManipulation.command values of the seed: 0 = PICK, 1 = PLACE."""

    PICK = 0
    PLACE = 1


@dataclass(frozen=True)
class CrateManipulation:
    """A pick/place request to the gripper (the seed's /manipulation/command)."""

    crate_id: int
    command: ManipulationCommand


@dataclass(frozen=True)
class PoseStamped:
    """A navigation goal in ``frame_id`` at ``stamp`` [s]; yaw 0 (w = 1) means 'no orientation'."""

    pose: Pose2D
    stamp: float = 0.0
    frame_id: str = "map"


class Odometry(NamedTuple):
    """Wheel odometry (nav_msgs/Odometry): pose in the odom frame and body twist, at ``stamp`` [s]."""

    pose: Pose2D
    twist: Twist2D
    stamp: float = 0.0


@dataclass(frozen=True)
class TickMessages:
    """What the robot's topics carry in one control period of the mission simulation: what a
    tick observer (``MissionSimulation.tick_observers``) is handed, e.g. to write a ROS 2 bag.

    stamp: the match clock [s]; odometry: the wheel odometry's reading (/odom);
    scan: the LiDAR sweep taken this period, None between sweeps (/scan);
    estimate: the localizer's map-frame pose (/amcl_pose; with ``odometry``
    it gives the map -> odom transform); crates, pantries: the camera's
    detections (robot frame) when it took a frame this period, else None
    (/crate/detections, /pantry/detections); manipulation: the pick/place
    request sent to the gripper since the previous period, if any
    (/manipulation/command); plan: the navigator's current global plan,
    (N, 3) [x, y, yaw] map frame [m, rad], None when it has none (/plan);
    true_pose: the robot's true pose (map frame), for evaluation only.
    """

    stamp: float
    odometry: Odometry
    scan: LaserScan | None
    estimate: PoseWithCovariance
    crates: tuple[CrateDetection, ...] | None
    pantries: tuple[PantryDetection, ...] | None
    manipulation: CrateManipulation | None
    plan: np.ndarray | None
    true_pose: Pose2D
