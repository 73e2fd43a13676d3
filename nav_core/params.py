"""The navigation stack's parameter tree: the seed's nav2_params.yaml, as typed frozen dataclasses.

One section per component, each with Nav2-style names and defaults sized for
the 3 x 2 m Eurobot table. Load a partial YAML or mapping with
``nav_core.config.from_yaml(NavConfig, path)`` / ``from_mapping``; unknown keys
and bad values raise ConfigError naming the key path (``controller.lookahead_dist``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .control import ControllerConfig
from .costmap import CostmapConfig
from .planning import PlannerConfig

__all__ = ["NavConfig"]


@dataclass(frozen=True)
class NavConfig:
    """All navigation parameters: costmap, global planner, controller (with its goal checker)."""

    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
