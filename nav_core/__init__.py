"""nav_core: the classical navigation stack as a library (numpy, scipy, numba only).

Geometry, occupancy grids, costmaps with Nav2 semantics, A* planning,
regulated pure pursuit, LiDAR models, the AMCL-style particle filter,
occupancy-grid SLAM and the obstacle layer. Nothing here knows about the
game, the physics world or Gymnasium.
"""

from .config import ConfigError
from .control import ControllerConfig, ControlStatus, GoalChecker, GoalCheckerConfig, RegulatedPurePursuit
from .costmap import Costmap, CostmapConfig
from .geometry import Pose2D, Quaternion, Twist2D, angle_diff, robot_to_map, wrap_angle
from .grid import MapMetaData, OccupancyGrid
from .laser import LaserScan, LikelihoodField
from .localization import AmclConfig, ParticleCloud, ParticleFilter, PoseWithCovariance
from .obstacle_layer import ObstacleLayer, ObstacleLayerConfig
from .params import NavConfig
from .planning import CellPath, GridPlanner, Path, PlanFailure, PlanFailureReason, PlannerConfig, astar, distance_field
from .slam import OccupancyGridSlam, ScanMatch, SlamConfig, occupancy_iou

__all__ = [
    "AmclConfig",
    "CellPath",
    "ConfigError",
    "ControlStatus",
    "ControllerConfig",
    "Costmap",
    "CostmapConfig",
    "GoalChecker",
    "GoalCheckerConfig",
    "GridPlanner",
    "LaserScan",
    "LikelihoodField",
    "MapMetaData",
    "NavConfig",
    "ObstacleLayer",
    "ObstacleLayerConfig",
    "OccupancyGrid",
    "OccupancyGridSlam",
    "ParticleCloud",
    "ParticleFilter",
    "Path",
    "PlanFailure",
    "PlanFailureReason",
    "PlannerConfig",
    "Pose2D",
    "PoseWithCovariance",
    "Quaternion",
    "RegulatedPurePursuit",
    "ScanMatch",
    "SlamConfig",
    "Twist2D",
    "angle_diff",
    "astar",
    "distance_field",
    "occupancy_iou",
    "robot_to_map",
    "wrap_angle",
]
