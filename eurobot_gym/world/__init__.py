"""The physics world of the table (pymunk) and the robot's sensors on it."""

from .config import (
    CameraConfig,
    GripperConfig,
    LidarConfig,
    OdometryConfig,
    RandomisationConfig,
    RobotConfig,
    SensorsConfig,
    WorldConfig,
)
from .physics import ContactKind, CrateState, ManipulationResult, RobotState, TableWorld, start_pose
from .sensors import Camera, Lidar, WheelOdometry

__all__ = [
    "Camera",
    "CameraConfig",
    "ContactKind",
    "CrateState",
    "GripperConfig",
    "Lidar",
    "LidarConfig",
    "ManipulationResult",
    "OdometryConfig",
    "RandomisationConfig",
    "RobotConfig",
    "RobotState",
    "SensorsConfig",
    "TableWorld",
    "WheelOdometry",
    "WorldConfig",
    "start_pose",
]
