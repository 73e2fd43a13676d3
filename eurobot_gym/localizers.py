"""Localizers behind one protocol: particle filter on the known map, SLAM, ground truth.

The env feeds every localizer the same odometry readings and scans; only
:class:`GroundTruthLocalizer` reads the world directly (the fast training
variant). Each reports a :class:`~nav_core.localization.PoseWithCovariance`
in the map frame.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from nav_core.geometry import Pose2D
from nav_core.laser import LaserScan
from nav_core.localization import AmclConfig, ParticleFilter, PoseWithCovariance
from nav_core.slam import OccupancyGridSlam, SlamConfig

from .messages import Odometry
from .rules import Team
from .table_map import table_occupancy_grid
from .world.physics import TableWorld

__all__ = ["Localizer", "GroundTruthLocalizer", "ParticleFilterLocalizer", "SlamLocalizer"]

_START_COVARIANCE = np.diag([0.02**2, 0.02**2, np.radians(2.0) ** 2])


class Localizer(Protocol):
    """Estimates the robot's map-frame pose from odometry and scans."""

    def update(self, odom: Odometry, scan: LaserScan | None) -> None:
        """Take one odometry reading, and the scan taken with it if any."""

    @property
    def estimate(self) -> PoseWithCovariance:
        """The current estimate."""

    def particles(self) -> np.ndarray | None:
        """(N, 3) particle poses for overlays, or None."""


_ZERO_COVARIANCE = np.zeros((3, 3))
_ZERO_COVARIANCE.flags.writeable = False


class GroundTruthLocalizer:
    """The world's true pose (zero covariance): for training and debugging."""

    def __init__(self, world: TableWorld, team: Team) -> None:
        self.world = world
        self.team = team
        self._estimate: PoseWithCovariance | None = None  # for the world's pose object of this step

    def update(self, odom: Odometry, scan: LaserScan | None) -> None:
        pass

    @property
    def estimate(self) -> PoseWithCovariance:
        pose = self.world.robot_pose(self.team)  # a new object after every physics step
        cached = self._estimate
        if cached is None or cached.pose is not pose:
            cached = self._estimate = PoseWithCovariance(pose, _ZERO_COVARIANCE, True, 1.0, self.world.time)
        return cached

    def particles(self) -> np.ndarray | None:
        return None


class ParticleFilterLocalizer:
    """AMCL on the known table map (2 cm, borders rasterised where they stand), started at the nest.

    The filter runs at scan time only, as AMCL runs in its laser callback:
    an odometry-only filter step would use up the update_min_d gate and so
    skip the measurement of the next scan. Between filter updates (gated by
    distance and angle) the estimate is carried forward with odometry through
    the map -> odom transform.
    """

    def __init__(self, config: AmclConfig, start: Pose2D, rng: np.random.Generator) -> None:
        self.filter = ParticleFilter(table_occupancy_grid(0.02, margin=0.1), config, rng)
        self.filter.initialize(start, _START_COVARIANCE)
        self._odom: Odometry | None = None

    def update(self, odom: Odometry, scan: LaserScan | None) -> None:
        self._odom = odom
        if scan is not None:
            self.filter.update(odom.pose, scan)

    @property
    def estimate(self) -> PoseWithCovariance:
        est = self.filter.estimate
        if self._odom is None:
            return est
        pose = self.filter.pose_in_map(self._odom.pose)
        return PoseWithCovariance(pose, est.covariance, est.converged, est.cluster_weight, self._odom.stamp)

    def particles(self) -> np.ndarray | None:
        return self.filter.particles.poses


class SlamLocalizer:
    """Online occupancy-grid SLAM from the start pose, no prior map.

    The pose between scans is the odometry pose through SLAM's map -> odom
    transform. The covariance is a fixed nominal value (scan matching gives
    no uncertainty estimate): 1 cm, 1 degree.
    """

    def __init__(self, config: SlamConfig, start: Pose2D) -> None:
        self.slam = OccupancyGridSlam(config, initial_pose=start)
        self._odom: Odometry | None = None
        self._start = start
        self._covariance = np.diag([0.01**2, 0.01**2, np.radians(1.0) ** 2])

    def update(self, odom: Odometry, scan: LaserScan | None) -> None:
        self._odom = odom
        if scan is not None:
            self.slam.update(odom.pose, scan)

    @property
    def estimate(self) -> PoseWithCovariance:
        if self._odom is None or self.slam.n_integrated == 0:
            return PoseWithCovariance(self._start if self._odom is None else self._odom.pose, self._covariance, True, 1.0, 0.0)
        pose = self.slam.map_to_odom.compose(self._odom.pose)
        return PoseWithCovariance(pose, self._covariance, True, 1.0, self._odom.stamp)

    def particles(self) -> np.ndarray | None:
        return None
