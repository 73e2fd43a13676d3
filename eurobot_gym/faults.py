"""Fault injection: sensor, odometry, kidnapping, camera and opponent faults, all off by default.

Every fault is a section of :class:`FaultsConfig` (``config={"faults": {...}}``),
drawn from the faults' own Generator, so a faulty run with a given seed is
reproducible and switching one fault on leaves the other noise streams
unchanged. The mission simulation calls the hooks here on each reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from nav_core.config import ConfigError, require_non_negative, require_range
from nav_core.geometry import Pose2D, wrap_angle
from nav_core.laser import LaserScan

from .messages import CrateDetection
from .rules import MATCH_DURATION, Team

MAX_FALSE_POSITIVE_RATE = 20.0
"""Largest camera false-positive rate [phantom crates per frame] (a Poisson mean, drawn per frame)."""

MAX_KIDNAPS = 100
"""Most kidnap times in one match [-]."""

__all__ = [
    "LidarFaults",
    "OdometryFaults",
    "KidnapFaults",
    "CameraFaults",
    "OpponentFaults",
    "FaultsConfig",
    "FaultInjector",
]


@dataclass(frozen=True)
class LidarFaults:
    """extra_noise_sigma: added Gaussian range noise [m]; beam_dropout: share of beams lost
    per scan [-]; scan_loss: probability that a whole scan is lost [-]; spurious: probability
    per beam of a spurious short return [-] (uniform between range_min and the true range)."""

    extra_noise_sigma: float = 0.0
    beam_dropout: float = 0.0
    scan_loss: float = 0.0
    spurious: float = 0.0

    def __post_init__(self) -> None:
        require_non_negative("extra_noise_sigma", self.extra_noise_sigma)
        for name in ("beam_dropout", "scan_loss", "spurious"):
            require_range(name, getattr(self, name), 0.0, 1.0)


@dataclass(frozen=True)
class OdometryFaults:
    """slip_burst_rate: bursts of wheel slip per second [1/s] (at most 100; a burst is drawn per
    odometry update with probability rate x period, so from the control rate on, 20 /s by
    default, every update starts one); slip_burst_duration [s] (at most the 100 s match);
    slip_burst_scale: relative error of the wheel travel during a burst [-]; scale_error:
    systematic relative error of the travel [-] (a wrong wheel diameter)."""

    slip_burst_rate: float = 0.0
    slip_burst_duration: float = 0.5
    slip_burst_scale: float = 0.3
    scale_error: float = 0.0

    def __post_init__(self) -> None:
        require_range("slip_burst_rate", self.slip_burst_rate, 0.0, 100.0, "bursts per second")
        require_range("slip_burst_duration", self.slip_burst_duration, 0.0, MATCH_DURATION, "s")
        require_range("slip_burst_scale", self.slip_burst_scale, 0.0, 1.0)
        require_range("scale_error", self.scale_error, -0.5, 0.5)


@dataclass(frozen=True)
class KidnapFaults:
    """times: match times at which the robot is moved without its odometry knowing [s]
    (at most 100 of them, within the 100 s match); min_distance, max_distance: how far [m];
    max_turn: and turned by up to [rad]."""

    times: tuple[float, ...] = ()
    min_distance: float = 0.5
    max_distance: float = 1.0
    max_turn: float = 1.0

    def __post_init__(self) -> None:
        if len(self.times) > MAX_KIDNAPS:
            raise ConfigError("times", f"must hold at most {MAX_KIDNAPS} kidnap times (got {len(self.times)})")
        for i, t in enumerate(self.times):
            require_range(f"times[{i}]", t, 0.0, MATCH_DURATION, "s")
        require_non_negative("min_distance", self.min_distance)
        if self.max_distance < self.min_distance:
            raise ConfigError("max_distance", f"must be >= min_distance ({self.max_distance} < {self.min_distance})")
        require_range("max_turn", self.max_turn, 0.0, math.pi)


@dataclass(frozen=True)
class CameraFaults:
    """false_positive_rate: phantom crates per frame (Poisson mean) [-], at most
    MAX_FALSE_POSITIVE_RATE, 20 (each phantom costs random draws and a world-model
    association, and 20 a frame already outnumber the real crates in view); extra_miss: extra
    probability of missing a visible crate [-]; wrong_colour: probability that a detection
    reports the other colour [-]."""

    false_positive_rate: float = 0.0
    extra_miss: float = 0.0
    wrong_colour: float = 0.0

    def __post_init__(self) -> None:
        require_range("false_positive_rate", self.false_positive_rate, 0.0, MAX_FALSE_POSITIVE_RATE,
                      "phantom crates per frame")
        require_range("extra_miss", self.extra_miss, 0.0, 1.0)
        require_range("wrong_colour", self.wrong_colour, 0.0, 1.0)


@dataclass(frozen=True)
class OpponentFaults:
    """behaviour: "normal", "block" (drives onto our robot's planned path and parks there) or
    "ram" (drives at our robot); refresh: how often the target is updated [s]."""

    behaviour: Literal["normal", "block", "ram"] = "normal"
    refresh: float = 2.0

    def __post_init__(self) -> None:
        require_range("refresh", self.refresh, 0.1, 100.0)


@dataclass(frozen=True)
class FaultsConfig:
    """All injected faults (every one off by default)."""

    lidar: LidarFaults = field(default_factory=LidarFaults)
    odometry: OdometryFaults = field(default_factory=OdometryFaults)
    kidnap: KidnapFaults = field(default_factory=KidnapFaults)
    camera: CameraFaults = field(default_factory=CameraFaults)
    opponent: OpponentFaults = field(default_factory=OpponentFaults)


class FaultInjector:
    """Applies :class:`FaultsConfig` to readings, drawing from its own Generator."""

    def __init__(self, config: FaultsConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self._burst_until = -math.inf
        self._kidnaps = sorted(config.kidnap.times)
        self.kidnapped_at: list[float] = []

    # --- LiDAR ---
    def scan(self, scan: LaserScan) -> LaserScan | None:
        """The scan after LiDAR faults, or None when the whole scan is lost."""
        f = self.config.lidar
        if f.scan_loss > 0 and self.rng.random() < f.scan_loss:
            return None
        if f.extra_noise_sigma == 0 and f.beam_dropout == 0 and f.spurious == 0:
            return scan
        r = scan.ranges.copy()
        n = len(r)
        if f.extra_noise_sigma > 0:
            r = r + self.rng.normal(0.0, f.extra_noise_sigma, n)
        if f.spurious > 0:
            fake = self.rng.random(n) < f.spurious
            true = np.where(np.isfinite(r), r, scan.range_max)
            r[fake] = self.rng.uniform(scan.range_min, np.maximum(true[fake], scan.range_min + 1e-3))
        if f.beam_dropout > 0:
            r[self.rng.random(n) < f.beam_dropout] = np.nan
        return replace(scan, ranges=r)

    # --- odometry ---
    def wheel_scale(self, now: float, dt: float) -> float:
        """Multiplier of this period's wheel travel: scale error, and slip bursts."""
        f = self.config.odometry
        scale = 1.0 + f.scale_error
        if f.slip_burst_rate > 0:
            if now >= self._burst_until and self.rng.random() < f.slip_burst_rate * dt:
                self._burst_until = now + f.slip_burst_duration
            if now < self._burst_until:
                scale *= 1.0 + f.slip_burst_scale * self.rng.uniform(-1.0, 1.0)
        return scale

    # --- kidnapping ---
    def kidnap_due(self, now: float) -> bool:
        """Whether a kidnap is scheduled at or before ``now`` (and not yet done)."""
        return bool(self._kidnaps) and now >= self._kidnaps[0] - 1e-9

    def kidnap_target(self, pose: Pose2D, free: callable) -> Pose2D:
        """A pose min..max_distance away, on free floor (``free(x, y)``), turned by up to max_turn."""
        f = self.config.kidnap
        self._kidnaps.pop(0)
        for _ in range(200):
            d = self.rng.uniform(f.min_distance, f.max_distance)
            a = self.rng.uniform(-math.pi, math.pi)
            x, y = pose.x + d * math.cos(a), pose.y + d * math.sin(a)
            if free(x, y):
                return Pose2D(x, y, wrap_angle(pose.theta + self.rng.uniform(-f.max_turn, f.max_turn)))
        return pose

    # --- camera ---
    def detections(self, crates: list[CrateDetection], fov: float, max_range: float, offset: float) -> list[CrateDetection]:
        """Crate detections after misses, colour errors and phantom crates (robot frame)."""
        f = self.config.camera
        if f.extra_miss <= 0 and f.wrong_colour <= 0 and f.false_positive_rate <= 0:
            return list(crates)  # no camera faults: the detections as they are
        out = []
        for d in crates:
            if f.extra_miss > 0 and self.rng.random() < f.extra_miss:
                continue
            if f.wrong_colour > 0 and self.rng.random() < f.wrong_colour:
                d = CrateDetection(d.x, d.y, d.color.opponent)
            out.append(d)
        if f.false_positive_rate > 0:
            for _ in range(int(self.rng.poisson(f.false_positive_rate))):
                r = self.rng.uniform(0.2, max_range)
                b = self.rng.uniform(-0.5 * fov, 0.5 * fov)
                colour = Team.BLUE if self.rng.random() < 0.5 else Team.YELLOW
                out.append(CrateDetection(offset + r * math.cos(b), r * math.sin(b), colour))
        return out
