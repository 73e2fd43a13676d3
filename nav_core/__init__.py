"""nav_core: the classical navigation stack as a library (numpy, scipy, numba only).

Geometry, occupancy grids, costmaps with Nav2 semantics, A* planning and
regulated pure pursuit control. Nothing here knows about the game, the
physics world or Gymnasium.
"""

from .config import ConfigError
from .costmap import Costmap, CostmapConfig
from .geometry import Pose2D, Quaternion, Twist2D, angle_diff, robot_to_map, wrap_angle
from .grid import MapMetaData, OccupancyGrid
from .planning import CellPath, GridPlanner, Path, PlanFailure, PlanFailureReason, PlannerConfig, astar

__all__ = [
    "CellPath",
    "ConfigError",
    "Costmap",
    "CostmapConfig",
    "GridPlanner",
    "MapMetaData",
    "OccupancyGrid",
    "Path",
    "PlanFailure",
    "PlanFailureReason",
    "PlannerConfig",
    "Pose2D",
    "Quaternion",
    "Twist2D",
    "angle_diff",
    "astar",
    "robot_to_map",
    "wrap_angle",
]
