"""The mission environment's configuration tree: one typed, frozen config with defaults.

``EnvConfig`` gathers the world (physics, robots, gripper), the sensors, the
navigation stack (the seed's nav2_params.yaml), the task manager's seed
parameters, the option executor and the env's own choices. Build it with
:func:`make_config` from a mapping (``gymnasium.make(id, config={...})``) or
a YAML file; unknown keys and bad values raise ``ConfigError`` naming the
key path, e.g. ``task_manager.goal_threshold: must be > 0 (got -1.0)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from nav_core.config import (
    ConfigError, override, read_yaml_mapping, require_non_negative, require_positive, require_range, to_mapping)
from nav_core.control import ControllerConfig
from nav_core.localization import AmclConfig
from nav_core.params import NavConfig

from .faults import FaultsConfig
from .world.config import LidarConfig, SensorsConfig, WorldConfig

__all__ = ["TaskManagerConfig", "RecoveryConfig", "ExecutorConfig", "OpponentPoolConfig", "EnvConfig", "make_config"]


@dataclass(frozen=True)
class TaskManagerConfig:
    """The seed task manager's parameters (its topic names need no port here).

    max_crates_per_pantry: pantry capacity the seed's task manager respects [-]
        (3 in the seed; the rules set no limit);
    goal_threshold: distance to a crate or pantry that triggers the
        manipulation [m] (the seed's 0.25 m);
    crate_association: "gated_nn" (one global nearest-neighbour pairing per
        camera frame within the gate, and a crate the camera should see but
        does not is forgotten) or "seed" (the seed's 5 cm box dedup, never
        forgetting: the seed's beliefs bit for bit);
    association_gate: gate of gated_nn association [m];
    crate_slots: crate slots in the observation and the action space [-];
    steal_from_pantries: FETCH also offers a crate lying in a pantry with
        the opponent's colour up (the pantries are shared: the rules allow
        stealing and flipping there; a PLACE puts our colour up); False: no
        crate lying in a pantry is fetchable, as before this key existed.
    """

    max_crates_per_pantry: int = 3
    goal_threshold: float = 0.25
    crate_association: Literal["seed", "gated_nn"] = "gated_nn"
    association_gate: float = 0.06
    crate_slots: int = 32
    steal_from_pantries: bool = True

    def __post_init__(self) -> None:
        require_range("max_crates_per_pantry", self.max_crates_per_pantry, 1, 100)
        require_positive("goal_threshold", self.goal_threshold)
        require_positive("association_gate", self.association_gate)
        require_range("crate_slots", self.crate_slots, 1, 256)


@dataclass(frozen=True)
class RecoveryConfig:
    """Our robot's recovery when a plan fails or the robot is blocked (Nav2's recovery behaviours).

    enabled: run the behaviour sequence (False: the previous recovery, the one
        the opponent's driver keeps: back up and turn when blocked, with
        ``recovery_*`` and ``max_recoveries`` above, and a failed plan fails the
        option at once);
    behaviours: the sequence, tried in turn between replans, each only where it
        applies: "reapproach" (a faced goal whose last turn does not go: come
        in again along the goal's heading), "escape" (pushed or pinned, by the
        opponent close or against an obstacle: drive out along the plan, or
        back off and turn away from the opponent), "clear" (clear the LiDAR
        obstacle layer around the robot), "backup", "spin" (turn away from the
        nearest obstacle), "wait";
    max_attempts: behaviours run per option before it fails [-];
    max_time: sim time spent in behaviours per option before it fails [s];
    clear_radius: the cleared disc around the robot [m];
    backup_distance [m], backup_speed [m/s]: the back-up move;
    spin_angle: the turn of "spin" [rad]; wait_time: the wait [s];
    escape_radius: centre distance to the opponent's last sighting under which
        "escape" applies [m]; escape_distance [m], escape_speed [m/s]: its move;
    escape_release: off a wall (no opponent close, the footprint on a lethal cell), "escape"
        first drives the arc, forward or back, that most frees the footprint (never onto more
        lethal cells on the way; :func:`~eurobot_gym.navigator.release_arc`) before any turn,
        which the wall would stop (True, the default; False: the escape as it was before it);
    opponent_memory: how old a sighting of the opponent still counts [s];
    opponent_clearance: the gap [m] every move keeps from the opponent as the
        robot knows it (a disc of the footprint's circumscribed radius about
        its last sighted centre, carried on at its tracked velocity), unless
        the move leaves the robot no closer to it than standing still would;
    opponent_horizon: how far ahead [s] the path-following command is checked
        that way (a time to contact: it slows down, then stops); recovery moves
        are checked half as far ahead each control period;
    monitor_velocity_window: the collision monitor carries the opponent on at
        the velocity its sightings of only this last stretch show [s] (the
        guard's, over 0.5 s, lags an opponent setting off by a few tenths of a
        second, longer than the monitor's horizon).
    evade: once the opponent has touched our robot (the contact sensor, a
        bumper or the motors' current, reports robot-robot contact; no
        opponent that keeps off ever does), keep away from it
        (:class:`~eurobot_gym.navigator.Evasion`): whenever its last sighting
        is closer than evade_radius [m], drive away from it at evade_speed
        [m/s] (at most world.robot.max_linear_vel, the motors' limit, beyond the
        cruise speed), along the
        best of a ring of straight lines evade_step [m] long, until it is
        evade_until [m] away; then the option's navigation goes on. Runs only
        with ``enabled``; each flight is logged as "evade". The sensor does
        not tell who touched whom: in a match of two stacks, a robot that drove
        into the other turns wary of it too.
    evade_mask_radius: once the opponent has touched our robot (as for evade),
        the fetch and delivery options whose target (the crate, the pantry's
        centre) lies within this distance [m] of the opponent's last sighting
        (at most :data:`~eurobot_gym.navigator.AVOID_MEMORY` old) are not offered
        (the action mask): the work is chosen away from a rammer; 0: off.
        Delivering to the nest, scanning and parking stay offered.
    """

    enabled: bool = True
    behaviours: tuple[Literal["reapproach", "escape", "clear", "backup", "spin", "wait"], ...] = (
        "reapproach", "escape", "clear", "backup", "spin", "wait")
    max_attempts: int = 5
    max_time: float = 6.0
    clear_radius: float = 0.6
    backup_distance: float = 0.12
    backup_speed: float = 0.15
    spin_angle: float = 1.57
    wait_time: float = 1.0
    escape_radius: float = 0.55
    escape_distance: float = 0.15
    escape_speed: float = 0.25
    escape_release: bool = True
    opponent_memory: float = 1.0
    opponent_clearance: float = 0.02
    opponent_horizon: float = 0.6
    monitor_velocity_window: float = 0.2
    evade: bool = True
    evade_radius: float = 0.6
    evade_until: float = 1.3
    evade_speed: float = 1.0
    evade_step: float = 0.5
    evade_mask_radius: float = 1.2

    def __post_init__(self) -> None:
        if self.enabled and not self.behaviours:
            raise ConfigError("behaviours", "must name at least one behaviour (or set enabled: false)")
        require_range("max_attempts", self.max_attempts, 1, 100)
        require_positive("max_time", self.max_time, 100.0, "s")
        for name, high in (("clear_radius", 3.0), ("backup_distance", 1.0), ("backup_speed", 1.0),
                           ("spin_angle", 6.283185307179586), ("wait_time", 10.0), ("escape_radius", 3.0),
                           ("escape_distance", 1.0), ("escape_speed", 1.0), ("opponent_memory", 100.0),
                           ("opponent_horizon", 5.0), ("monitor_velocity_window", 0.5), ("evade_radius", 3.0),
                           ("evade_until", 3.0), ("evade_speed", 5.0), ("evade_step", 2.0)):
            require_positive(name, getattr(self, name), high)
        require_range("opponent_clearance", self.opponent_clearance, 0.0, 0.5)
        require_range("evade_mask_radius", self.evade_mask_radius, 0.0, 3.6, "m")
        if self.evade_until < self.evade_radius:
            raise ConfigError("evade_until", f"must be at least evade_radius ({self.evade_radius:g} m), "
                              f"got {self.evade_until:g} m")


@dataclass(frozen=True)
class ExecutorConfig:
    """The option executor (the seed's send_goal / check_goal_reached / trigger_manipulation).

    control_rate: navigator ticks per second [Hz]; replan_period: periodic
    replanning [s]; option_timeout: an option still running after this is
    aborted as a timeout [s]; blocked_patience: how long the controller may
    report a blocked path before recovery starts [s]; progress_timeout: time
    without 3 cm or 0.15 rad of progress after which the robot counts as
    stuck and recovers (Nav2's progress checker) [s]; recovery_backup_time,
    recovery_backup_speed: the back-up move of a recovery [s, m/s];
    recovery_rotate_angle: the turn-in-place of a recovery [rad];
    max_recoveries: recoveries before the option fails [-]; scan_angle: total
    turn of the scan option [rad]; scan_rate: its yaw rate [rad/s];
    invalid_action_time: the sim time a masked-out action costs [s];
    failure_time: the least sim time a failed option takes [s];
    unreachable_memory: how long a crate that could not be reached or
    grabbed is kept out of the world model [s]; place_backoff: how far the
    robot backs away from a crate it has just placed [m] (0: not at all), so
    that its corners clear the crate when it next turns on the spot (the
    footprint's half diagonal exceeds the gap to a crate placed
    ``place_offset`` ahead), at place_backoff_speed [m/s]; recovery: our
    robot's recovery behaviours (:class:`RecoveryConfig`);
    sense_while_parked: False stops the robot's sensing once it has parked
    for the rest of the match (a PARK that reached the nest; it decides
    nothing more): no odometry, LiDAR, localizer, obstacle or camera update
    and no world model change; only its true pose and the error of its last
    estimate are still logged. Nothing else in the match changes; the final
    observation then shows the beliefs it had when it parked. The fast
    variant's setting (True elsewhere); pick_when_stalled: a fetch whose
    robot makes no progress (stuck, or blocked for ``blocked_patience``)
    with the crate within the gripper's reach (less 1 cm for the estimate's
    error) picks it there instead of recovering (a crate pushed against a
    wall, which the robot cannot come nearer).
    """

    control_rate: float = 20.0
    replan_period: float = 1.0
    option_timeout: float = 15.0
    blocked_patience: float = 0.5
    progress_timeout: float = 2.0
    recovery_backup_time: float = 0.6
    recovery_backup_speed: float = 0.2
    recovery_rotate_angle: float = 1.2
    max_recoveries: int = 3
    scan_angle: float = 6.283185307179586
    scan_rate: float = 2.5
    invalid_action_time: float = 0.25
    failure_time: float = 0.5
    unreachable_memory: float = 10.0
    place_backoff: float = 0.06
    place_backoff_speed: float = 0.25
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    sense_while_parked: bool = True
    pick_when_stalled: bool = True

    def __post_init__(self) -> None:
        require_range("control_rate", self.control_rate, 1.0, 200.0)
        require_non_negative("unreachable_memory", self.unreachable_memory)
        require_range("place_backoff", self.place_backoff, 0.0, 0.5)
        require_positive("place_backoff_speed", self.place_backoff_speed)
        for name in ("replan_period", "option_timeout", "progress_timeout", "recovery_backup_time", "recovery_backup_speed",
                     "scan_angle", "scan_rate", "invalid_action_time", "failure_time"):
            require_positive(name, getattr(self, name))
        require_non_negative("blocked_patience", self.blocked_patience)
        require_non_negative("recovery_rotate_angle", self.recovery_rotate_angle)
        require_range("max_recoveries", self.max_recoveries, 0, 100)

    @property
    def control_period(self) -> float:
        """1 / control_rate [s]."""
        return 1.0 / self.control_rate


# The navigation stack as the env runs it: nav_core's defaults (the seed's Nav2 parameters), but for
# the approach to a goal, which brakes at 1 m/s^2 (well inside the controller's 2.5 m/s^2) instead
# of Nav2's linear slow-down over the last 0.4 m, which stretches the last centimetres of every
# option (a placing approach took 1.8 s for 0.36 m, 0.7 s at cruise speed); and for the particle
# filter's floor, 300 particles instead of Nav2's 500: a converged cloud on the known table tracks as
# well with 300 (the same 0.4 cm in matches, the same kidnap recoveries) and a full-stack match costs
# about 15 % less.
ENV_NAV = NavConfig(controller=ControllerConfig(approach_decel=1.0), amcl=AmclConfig(min_particles=300))


@dataclass(frozen=True)
class OpponentPoolConfig:
    """Opponents drawn one per episode (an empty pool: ``opponent`` plays every episode).

    specs: opponent specs, each as ``opponent`` takes them ("greedy", "none",
    "heuristic", "ppo:PATH", ...); weights: their relative odds, one per
    spec, each >= 0 (empty: equal odds). The draw comes from the episode's
    seed (its own stream: the match's draws are those of the same seed with
    the drawn opponent alone).
    """

    specs: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for spec in self.specs:
            if not isinstance(spec, str) or not spec.strip() or spec != spec.strip():
                raise ConfigError("specs", f"each must be an opponent spec such as 'greedy', 'heuristic' or "
                                           f"'ppo:PATH' (got {spec!r})")
        if self.weights:
            if len(self.weights) != len(self.specs):
                raise ConfigError("weights", f"needs one weight per spec ({len(self.specs)} specs, "
                                             f"{len(self.weights)} weights), or none for equal odds")
            for w in self.weights:
                require_non_negative("weights", w)
            if not sum(self.weights) > 0:
                raise ConfigError("weights", "must not all be zero")

    def probabilities(self) -> tuple[float, ...]:
        """Each spec's odds, summing to 1."""
        if not self.weights:
            return tuple(1.0 / len(self.specs) for _ in self.specs)
        total = float(sum(self.weights))
        return tuple(float(w) / total for w in self.weights)


@dataclass(frozen=True)
class EnvConfig:
    """Everything the mission env is made of (``faults``: injected faults, all off by default).

    localization: "amcl" (particle filter on the known table map), "slam"
    (online SLAM, no map), or "ground_truth"; obstacles: "lidar" (obstacle
    layer from the scans) or "truth" (the opponent's true footprint);
    opponent: "greedy" (scripted: the seed's decision rules on ground truth)
    or "none" (parked in its nest), or a policy spec ("heuristic",
    "planner", "random", "ppo:PATH", ...: whatever the factory that
    ``import policies`` registers builds, see
    :func:`eurobot_gym.opponent.resolve_opponent`), which then chooses the
    options of a second full robot stack; a callable strategy or a policy
    object can be passed to the env instead; opponent_pool: opponents drawn
    one per episode in its place (:class:`OpponentPoolConfig`); reward: "score" (change of our
    score) or "score_difference" (ours minus theirs); max_steps: safety cap
    on decisions per episode (truncation) [-]; render_px_per_m: frame
    resolution [px/m]; render_fps: human-mode frame rate [Hz] (1 to 240: the window waits
    1 / render_fps between frames).
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    nav: NavConfig = field(default_factory=lambda: ENV_NAV)
    task_manager: TaskManagerConfig = field(default_factory=TaskManagerConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    localization: Literal["amcl", "slam", "ground_truth"] = "amcl"
    obstacles: Literal["lidar", "truth"] = "lidar"
    opponent: str = "greedy"
    opponent_pool: OpponentPoolConfig = field(default_factory=OpponentPoolConfig)
    reward: Literal["score", "score_difference"] = "score"
    max_steps: int = 400
    render_px_per_m: float = 200.0
    render_fps: float = 30.0

    def __post_init__(self) -> None:
        require_range("max_steps", self.max_steps, 1, 100_000)
        if not isinstance(self.opponent, str) or not self.opponent.strip() or self.opponent != self.opponent.strip():
            raise ConfigError("opponent", f"must be 'greedy', 'none' or a policy spec such as 'heuristic' or "
                                          f"'ppo:PATH' (got {self.opponent!r})")
        if self.opponent_pool.specs and self.opponent != "greedy":
            raise ConfigError("opponent_pool", f"a pool draws the opponent of every episode: leave opponent at "
                                               f"its default, not {self.opponent!r}")
        ratio = self.world.physics_rate / self.executor.control_rate
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                "executor.control_rate",
                f"must divide world.physics_rate into whole physics steps "
                f"({self.world.physics_rate:g} Hz / {self.executor.control_rate:g} Hz = {ratio:g})",
            )
        top = self.world.robot.max_linear_vel
        if self.executor.recovery.evade_speed > top + 1e-9:
            raise ConfigError(
                "executor.recovery.evade_speed",
                f"must not exceed the robot's speed limit world.robot.max_linear_vel ({top:g} m/s), "
                f"got {self.executor.recovery.evade_speed:g} m/s",
            )
        require_range("render_px_per_m", self.render_px_per_m, 20.0, 1000.0)
        require_range("render_fps", self.render_fps, 1.0, 240.0, "Hz")


def make_config(
    config: EnvConfig | Mapping[str, Any] | str | Path | None = None,
    base: EnvConfig | None = None,
) -> EnvConfig:
    """An EnvConfig from an EnvConfig, a (partial, nested) mapping, or a YAML file path.

    Mappings and files override ``base`` (default: the defaults); errors name
    the key path (and the file). A sensor may be named by its preset:
    ``{"sensors": {"lidar": "realistic"}}`` is LidarConfig.preset("realistic")
    in place of ``base``'s LiDAR, and ``{"sensors": {"lidar": {"preset":
    "realistic", "noise_sigma": 0.005}}}`` that preset with fields changed.
    """
    base = base or EnvConfig()
    if config is None:
        return base
    if isinstance(config, EnvConfig):
        return config
    if isinstance(config, (str, Path)):
        return override(base, _expand_presets(read_yaml_mapping(config)))
    if isinstance(config, Mapping):
        return override(base, _expand_presets(config))
    raise ConfigError("config", f"expected a mapping, a YAML path or an EnvConfig (got {type(config).__name__})")


def _expand_presets(changes: Mapping[str, Any]) -> Mapping[str, Any]:
    """``changes`` with a LiDAR preset name (``sensors.lidar: "realistic"``, or a ``preset`` key in
    that section) replaced by all of the preset's fields, the section's other keys applied over them."""
    sensors = changes.get("sensors")
    lidar = sensors.get("lidar") if isinstance(sensors, Mapping) else None
    if isinstance(lidar, str):
        name, fields, key = lidar, {}, "sensors.lidar"
    elif isinstance(lidar, Mapping) and "preset" in lidar:
        name, key = lidar["preset"], "sensors.lidar.preset"
        fields = {k: v for k, v in lidar.items() if k != "preset"}
    else:
        return changes
    try:
        preset = LidarConfig.preset(name)
    except ConfigError as err:
        raise ConfigError(key, err.reason) from None
    return {**changes, "sensors": {**sensors, "lidar": {**to_mapping(preset), **fields}}}
