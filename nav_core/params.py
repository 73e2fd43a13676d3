"""The navigation stack's parameter tree: the seed's nav2_params.yaml, as typed frozen dataclasses.

One section per component, each with Nav2-style names and defaults sized for
the 3 x 2 m Eurobot table. Load a partial YAML or mapping with
``nav_core.config.from_yaml(NavConfig, path)`` / ``from_mapping``; unknown keys
and bad values raise ConfigError naming the key path (``controller.lookahead_dist``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .collision_monitor import CollisionMonitorConfig
from .control import ControllerConfig
from .costmap import CostmapConfig
from .localization import AmclConfig
from .obstacle_layer import ObstacleLayerConfig
from .planning import PlannerConfig
from .slam import SlamConfig

__all__ = ["NavConfig"]


@dataclass(frozen=True)
class NavConfig:
    """All navigation parameters: costmap and its obstacle layer, planner, controller, collision
    monitor, AMCL, SLAM."""

    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    obstacle_layer: ObstacleLayerConfig = field(default_factory=ObstacleLayerConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    collision_monitor: CollisionMonitorConfig = field(default_factory=CollisionMonitorConfig)
    amcl: AmclConfig = field(default_factory=AmclConfig)
    slam: SlamConfig = field(default_factory=SlamConfig)
