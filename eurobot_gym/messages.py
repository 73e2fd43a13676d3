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

from nav_core.geometry import Pose2D, Twist2D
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
