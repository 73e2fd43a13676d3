"""Parameters of the physics world and its sensors, as typed frozen dataclasses with defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from nav_core.config import ConfigError, require_non_negative, require_positive, require_range

from ..rules import Team

__all__ = [
    "RobotConfig",
    "GripperConfig",
    "RandomisationConfig",
    "LidarConfig",
    "LIDAR_PRESETS",
    "OdometryConfig",
    "CameraConfig",
    "SensorsConfig",
    "WorldConfig",
    "MAX_SENSOR_RATE",
]

MAX_SENSOR_RATE = 1000.0
"""Fastest sensor rate [Hz]: the fastest physics (world.physics_rate <= 1000 Hz); the
simulation reads a sensor at most once a control period anyway."""


@dataclass(frozen=True)
class RobotConfig:
    """A differential-drive main robot.

    length, width: footprint [m] (a typical team's 0.30 x 0.30 m); height [m];
    mass [kg]; max_linear_vel [m/s], max_angular_vel [rad/s];
    max_linear_accel [m/s^2], max_angular_accel [rad/s^2]: limits the base
    applies to any command; wheel_base: distance between the wheels [m]
    (for odometry); motor_force [N] and motor_torque [N m]: how hard the
    motors push against whatever blocks the robot.
    """

    length: float = 0.30
    width: float = 0.30
    height: float = 0.35
    mass: float = 6.0
    max_linear_vel: float = 1.0
    max_angular_vel: float = 4.0
    max_linear_accel: float = 2.0
    max_angular_accel: float = 10.0
    wheel_base: float = 0.25
    motor_force: float = 60.0
    motor_torque: float = 6.0

    def __post_init__(self) -> None:
        for name in ("length", "width", "height", "mass", "max_linear_vel", "max_angular_vel",
                     "max_linear_accel", "max_angular_accel", "wheel_base", "motor_force", "motor_torque"):
            require_positive(name, getattr(self, name))
        if 2 * (self.length + self.width) > 1.2 + 1e-9:
            raise ConfigError("length", f"perimeter 2 (length + width) must be <= 1.2 m by the rules "
                                        f"(got {2 * (self.length + self.width):.3f} m)")
        if self.height > 0.35 + 1e-9:
            raise ConfigError("height", f"must be <= 0.35 m by the rules (got {self.height})")


@dataclass(frozen=True)
class GripperConfig:
    """The crate gripper, in the seed's terms.

    reach: a PICK succeeds when the crate's centre is within this distance of
        the robot's centre [m] (the seed's goal_threshold); carry_capacity:
        crates held at once; can_flip: a PLACE puts the team's colour up (else
        the crate keeps its face); pick_duration, place_duration: sim time of
        a manipulation [s], during which the base stands still;
        place_offset: distance in front of the robot's centre where a placed
        crate's centre lands [m] (clear of a 0.30 m robot's front, the crate
        lying along the heading).
    """

    reach: float = 0.25
    carry_capacity: int = 4
    can_flip: bool = True
    pick_duration: float = 0.5
    place_duration: float = 0.5
    place_offset: float = 0.25

    def __post_init__(self) -> None:
        require_positive("reach", self.reach)
        require_range("carry_capacity", self.carry_capacity, 1, 32)
        require_non_negative("pick_duration", self.pick_duration)
        require_non_negative("place_duration", self.place_duration)
        require_non_negative("place_offset", self.place_offset)


@dataclass(frozen=True)
class RandomisationConfig:
    """Optional variation at reset (off by default): uniform jitter of crates and start poses.

    crate_position_jitter [m], crate_yaw_jitter [rad], start_position_jitter [m],
    start_yaw_jitter [rad]: half-widths of the uniform draws.
    """

    crate_position_jitter: float = 0.0
    crate_yaw_jitter: float = 0.0
    start_position_jitter: float = 0.0
    start_yaw_jitter: float = 0.0

    def __post_init__(self) -> None:
        require_range("crate_position_jitter", self.crate_position_jitter, 0.0, 0.05)
        require_range("crate_yaw_jitter", self.crate_yaw_jitter, 0.0, math.pi)
        require_range("start_position_jitter", self.start_position_jitter, 0.0, 0.1)
        require_range("start_yaw_jitter", self.start_yaw_jitter, 0.0, math.pi)


@dataclass(frozen=True)
class LidarConfig:
    """A 2D LiDAR at the robot's centre, and its error model.

    n_beams (at most 4096), spread evenly over a full turn; rate [Hz] (at most
    MAX_SENSOR_RATE); range_min, range_max [m]: readings below range_min are
    reported as they are (consumers drop them, as LaserScan says), readings at
    or beyond range_max as +inf; mount_height: the scan plane's height [m]:
    only what is taller is seen (borders 0.07 m, granary 0.055 m, robots; not
    the 0.03 m crates).

    The error model, applied in this order to each beam's exact range r:

    - mixed_pixel_rate [-], mixed_pixel_threshold [m]: a beam at a depth edge
      (the exact range of a neighbouring beam differs from r by more than the
      threshold) returns, with this probability, a range drawn uniformly
      between r and that neighbour's (the spot straddles both surfaces);
    - range_scale_error [-]: systematic relative error of every range (the
      reading is (1 + error) r); range_scale_spread [-]: half-width of a
      uniform unit-to-unit scale error, drawn once when the sensor is built
      (each env reset builds one) and added to range_scale_error;
    - noise_sigma [m] + noise_sigma_per_m [m/m] x r: std of the Gaussian
      range noise;
    - dropout [-]: probability that a beam returns nothing; grazing_dropout
      [-]: further probability of no return for a beam hitting a surface
      edge-on, rising linearly in cos(incidence) from 0 at incidence
      grazing_onset [rad] (the beam's angle to the surface normal) to this
      value at 90 degrees (the returned light falls with cos(incidence));
    - spurious_rate [-]: probability per beam of a spurious short return
      (dust, a specular glint), uniform between range_min and r.

    The defaults are the project's original sensor (constant 1 cm noise, no
    other error): with every term after noise_sigma and dropout at zero a
    scan draws exactly the numbers it always drew, so default episodes are
    unchanged. ``LidarConfig.preset("realistic")`` is an RPLIDAR A2-class
    sensor (see LIDAR_PRESETS); ``config={"sensors": {"lidar": "realistic"}}``
    selects it in the env.
    """

    n_beams: int = 360
    rate: float = 10.0
    range_min: float = 0.12
    range_max: float = 3.5
    noise_sigma: float = 0.01
    noise_sigma_per_m: float = 0.0
    range_scale_error: float = 0.0
    range_scale_spread: float = 0.0
    dropout: float = 0.0
    grazing_dropout: float = 0.0
    grazing_onset: float = math.radians(60.0)
    spurious_rate: float = 0.0
    mixed_pixel_rate: float = 0.0
    mixed_pixel_threshold: float = 0.1
    mount_height: float = 0.05

    def __post_init__(self) -> None:
        require_range("n_beams", self.n_beams, 1, 4096)
        require_positive("rate", self.rate, MAX_SENSOR_RATE, "Hz")
        require_positive("range_min", self.range_min)
        require_positive("range_max", self.range_max)
        if self.range_min >= self.range_max:
            raise ConfigError("range_min", f"must be below range_max ({self.range_min} >= {self.range_max})")
        require_non_negative("noise_sigma", self.noise_sigma)
        require_range("noise_sigma_per_m", self.noise_sigma_per_m, 0.0, 1.0, "m/m")
        require_range("range_scale_error", self.range_scale_error, -0.5, 0.5)
        require_range("range_scale_spread", self.range_scale_spread, 0.0, 0.5)
        require_range("dropout", self.dropout, 0.0, 1.0)
        require_range("grazing_dropout", self.grazing_dropout, 0.0, 1.0)
        require_range("grazing_onset", self.grazing_onset, 0.0, 0.5 * math.pi, "rad")
        require_range("spurious_rate", self.spurious_rate, 0.0, 1.0)
        require_range("mixed_pixel_rate", self.mixed_pixel_rate, 0.0, 1.0)
        require_positive("mixed_pixel_threshold", self.mixed_pixel_threshold)
        require_positive("mount_height", self.mount_height)

    @property
    def uses_error_model(self) -> bool:
        """Whether any term of the error model beyond the original constant noise and dropout is on."""
        return (self.noise_sigma_per_m > 0 or self.range_scale_error != 0 or self.range_scale_spread > 0
                or self.grazing_dropout > 0 or self.spurious_rate > 0 or self.mixed_pixel_rate > 0)

    @classmethod
    def preset(cls, name: str) -> "LidarConfig":
        """The named sensor of LIDAR_PRESETS; ConfigError naming the presets for any other name."""
        try:
            return LIDAR_PRESETS[name]
        except (KeyError, TypeError):
            raise ConfigError("", f"unknown LiDAR preset {name!r} (presets: {', '.join(LIDAR_PRESETS)})") from None


LIDAR_PRESETS: dict[str, LidarConfig] = {
    # the project's original sensor, the default
    "default": LidarConfig(),
    # A Slamtec RPLIDAR A2M8-class triangulation LiDAR (datasheet figures in brackets). 0.9 degree
    # resolution at 10 Hz [0.9 deg typical at 10 Hz, 4 kHz sampling] -> 400 beams; range 0.15-12 m
    # [0.15-12 m]; accuracy [1 % of the range up to 3 m (A2M12/A3: 2.5 % beyond), resolution < 1 % of
    # the distance]: read harshly as 1 % of the range for the noise's std (plus a 2 mm floor) and a
    # unit-to-unit scale error of up to +-1 %. Not on the datasheet, chosen as typical of the class:
    # 1 % lost points, returns lost beyond 60 degrees of incidence (up to 90 % edge-on), a spurious
    # short return every ~500 beams, mixed pixels on 30 % of the beams at a >10 cm depth edge.
    "realistic": LidarConfig(
        n_beams=400, rate=10.0, range_min=0.15, range_max=12.0,
        noise_sigma=0.002, noise_sigma_per_m=0.01, range_scale_error=0.0, range_scale_spread=0.01,
        dropout=0.01, grazing_dropout=0.9, grazing_onset=math.radians(60.0),
        spurious_rate=0.002, mixed_pixel_rate=0.3, mixed_pixel_threshold=0.1),
}
"""Named LiDAR sensors: "default" (the original model) and "realistic" (RPLIDAR A2-class)."""


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel odometry from the wheels' travel, with slip noise.

    slip_sigma: relative std of each wheel's travel per update [-];
    scale_error: systematic relative error of both wheels' travel [-]
    (a wrong wheel radius); rate: publishing rate [Hz] (at most MAX_SENSOR_RATE).
    """

    slip_sigma: float = 0.02
    scale_error: float = 0.0
    rate: float = 20.0

    def __post_init__(self) -> None:
        require_non_negative("slip_sigma", self.slip_sigma)
        require_range("scale_error", self.scale_error, -0.5, 0.5)
        require_positive("rate", self.rate, MAX_SENSOR_RATE, "Hz")


@dataclass(frozen=True)
class CameraConfig:
    """The perception camera at the robot's front, looking forward.

    fov: horizontal field of view [rad] (60 degrees); max_range [m];
    rate [Hz] (at most MAX_SENSOR_RATE); position_sigma: Gaussian noise of
    detected positions [m]; miss_probability: chance a visible object is not reported; offset: the
    camera's distance ahead of the robot's centre [m].
    """

    fov: float = math.radians(60.0)
    max_range: float = 1.5
    rate: float = 10.0
    position_sigma: float = 0.01
    miss_probability: float = 0.05
    offset: float = 0.15

    def __post_init__(self) -> None:
        require_range("fov", self.fov, 1e-3, 2 * math.pi)
        require_positive("max_range", self.max_range)
        require_positive("rate", self.rate, MAX_SENSOR_RATE, "Hz")
        require_non_negative("position_sigma", self.position_sigma)
        require_range("miss_probability", self.miss_probability, 0.0, 1.0)
        require_non_negative("offset", self.offset)


@dataclass(frozen=True)
class SensorsConfig:
    """The robot's sensors."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)


@dataclass(frozen=True)
class WorldConfig:
    """The physics world: team, physics rate, robots, gripper, crates, randomisation.

    team: our colour (the opponent plays the other); physics_rate [Hz];
    crate_friction: floor friction coefficient of a pushed crate [-];
    contact_slop: the overlap of two bodies in contact that the solver
    leaves alone [m] (pymunk's collision_slop, whose default of 0.1 suits
    pixels, not metres); rest_speed: a crate slower than this [m/s] counts
    as at rest, and one at rest for ``rest_time`` [s] falls asleep until
    something touches it (Chipmunk's sleeping: a sleeping crate costs the
    solver nothing; with 0, only a crate at exactly zero speed counts as at
    rest).
    """

    team: Team = Team.BLUE
    physics_rate: float = 100.0
    robot: RobotConfig = field(default_factory=RobotConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    randomisation: RandomisationConfig = field(default_factory=RandomisationConfig)
    crate_friction: float = 0.4
    contact_slop: float = 0.002
    rest_speed: float = 0.001
    rest_time: float = 0.3

    def __post_init__(self) -> None:
        require_range("physics_rate", self.physics_rate, 10.0, 1000.0)
        require_non_negative("crate_friction", self.crate_friction)
        require_range("contact_slop", self.contact_slop, 0.0, 0.1)
        require_range("rest_speed", self.rest_speed, 0.0, 0.05)
        require_positive("rest_time", self.rest_time)

    @property
    def physics_dt(self) -> float:
        """1 / physics_rate [s]."""
        return 1.0 / self.physics_rate
