"""Particle-filter localization against a known map (the AMCL role).

An adaptive Monte Carlo localizer with Nav2 AMCL's parameter names and
semantics, tuned for a 3 x 2 m Eurobot table:

* odometry motion model (rot1, trans, rot2; ``alpha1..alpha4`` multiply
  variances, as Nav2's ``DifferentialMotionModel`` and Probabilistic Robotics
  table 5.6), with in-place rotations and reversing handled;
* likelihood-field measurement model (``z_hit`` Gaussian on the distance from
  a beam's end point to the nearest obstacle, plus ``z_rand / range_max``),
  on at most ``max_beams`` valid beams; scans without valid beams skip the
  measurement update;
* update gating (``update_min_d``, ``update_min_a``), low-variance resampling
  every ``resample_interval`` measurement updates, KLD-adaptive particle count,
  recovery from a kidnapping by random particles over free space, driven by
  the slow and fast averages of the measurement likelihood;
* initialisation from a pose and 3 x 3 covariance (``/initialpose``) or over
  all free space (global localization);
* outputs: the pose with its 3 x 3 covariance (``/amcl_pose``), the particle
  cloud and a convergence flag.

Deliberate differences from Nav2, each for a reason given where it is coded:

* the likelihood field is a *signed* surface distance interpolated
  bilinearly (sub-cell accuracy, where a nearest-cell lookup is off by up to
  half a cell), and log p(d) is read from a table;
* the recovery averages use the per-beam geometric-mean likelihood
  (no underflow, independent of the beam and particle counts), and Nav2's
  reset of both averages after an injection is left out, so injection goes
  on until the fit is good again;
* a measurement that would leave fewer than ``min_effective_fraction`` of
  the particles effective is tempered, and global localization starts from
  ``global_particles`` (far more than max_particles), both so that the right
  hypothesis survives the first scans;
* a posterior in a single KLD bin keeps ``min_particles`` instead of jumping
  to ``max_particles``;
* the estimate is a cluster of the particles as weighted by the last
  measurement, i.e. before resampling and random injection: the heaviest,
  except that the filter stays locked on its current cluster until that has
  held less than half the weight for ``cluster_switch_updates`` measurements
  in a row (a lucky random particle cannot make the estimate jump for a scan);
* scans update the filter even when the robot stands still, every
  ``update_max_interval`` and, while it is not converged or is injecting
  random particles, every ``recovery_update_interval``: a robot carried
  off, or one whose wrong estimate stops its planner, may never move again;
* some random particles are drawn around the estimate rather than over all
  free space (``recovery_local_fraction``) when the fit has just dropped or
  the estimate's cluster is losing weight: a slip or a push by a crate or
  the opponent is then followed instead of being taken for a kidnapping.
* once a drop of the fit has outlasted the local draws and stays deep,
  some random particles are drawn around the twin of the estimate
  (``recovery_twin_fraction``), the pose a half turn about the map's centre
  of near-symmetry (:func:`map_twin`) takes it to, where the scan fits about
  as well: a kidnapped robot otherwise often stays locked on the twin of
  its true pose.
* an injection whose random particles keep losing to the locked-on cluster
  (``recovery_fruitless_updates`` resamplings in a row) runs with at most
  ``recovery_fruitless_particles``, not max_particles: crates or the opponent
  hiding the walls lower the fit for as long as they stay, and the KLD count,
  driven up by random particles in bins of their own, would otherwise hold
  max_particles all that time.

Every random draw comes from the ``np.random.Generator`` given to
:class:`ParticleFilter`; the numba kernels only consume pre-drawn numbers.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from .config import ConfigError, require_non_negative, require_positive, require_range
from .geometry import Pose2D, wrap_angle
from .grid import OccupancyGrid
from .kernels import wrap_angle_k
from .laser import LaserScan, beam_polar, valid_indices

__all__ = [
    "IN_PLACE_TRANSLATION",
    "AmclConfig",
    "OdometryIncrement",
    "ParticleCloud",
    "ParticleFilter",
    "PoseWithCovariance",
    "SignedDistanceField",
    "beam_log_likelihood",
    "effective_sample_size",
    "low_variance_resample",
    "map_twin",
    "select_beams",
    "kld_sample_limit",
    "odometry_increment",
    "sample_odometry_motion",
]

_LOG = logging.getLogger(__name__)

# Below this translation [m] a step counts as an in-place rotation: the
# direction of a few millimetres of encoder noise is not a heading.
IN_PLACE_TRANSLATION = 0.005


MAX_PARTICLES = 1_000_000
"""Most particles of any set (max_particles, global_particles) [-]."""

MAX_BEAMS = 100_000
"""Most beams an update may use [-] (far more than any scan has)."""

MAX_UPDATE_COUNT = 100_000
"""Largest count of measurement updates (resample_interval, recovery_local_updates,
recovery_fruitless_updates, cluster_switch_updates) [-]: close to 3 hours of scans at 10 Hz."""


@dataclass(frozen=True)
class AmclConfig:
    """Parameters of the particle filter, with Nav2 AMCL's names (its ``amcl`` section).

    Particle count
        min_particles: lower bound of the adaptive particle count [-] (what
            a converged filter runs with; 500 keeps one update well under 1 ms).
        max_particles: upper bound [-]; used for global localization and while
            recovering from a kidnapping (5000 covers the 5 m^2 of free table
            densely enough to find the robot within a few updates).
        pf_err: KLD bound on the error between the sample-based and the true
            posterior [-] (Nav2 default).
        pf_z: upper standard-normal quantile z_(1-delta) in the KLD bound [-];
            as in Nav2 the value is used as the quantile itself (Nav2 default).
        kld_bin_x, kld_bin_y: KLD histogram bin size along x and y [m]
            (Nav2 hard-codes 0.5 m, a tenth of the table; 5 cm here).
        global_particles: particles spread by global localization [-]. Far
            more than max_particles: one likelihood evaluation of a dense cloud
            (about 25 ms, once) picks the right hypothesis reliably, where
            5000 particles lock onto the table's near-symmetric pose in about
            one start in five; the first resampling brings the count back
            within [min_particles, max_particles].
        kld_bin_theta: KLD histogram bin size in yaw [rad] (5 degrees; Nav2: 10).
            The same bins define the clusters from which the estimate is taken.

    Motion model (variance multipliers of the odometry increments)
        alpha1: rotation variance per squared rotation [rad^2/rad^2].
        alpha2: rotation variance per squared translation [rad^2/m^2].
        alpha3: translation variance per squared translation [m^2/m^2].
        alpha4: translation variance per squared rotation [m^2/rad^2].
        Nav2's 0.2 suits a warehouse robot updated every 25 cm; a calibrated
        Eurobot base updated every few centimetres drifts far less per step,
        and these defaults still cover 3-4 times the simulated drift.

    Measurement model (likelihood field)
        z_hit: weight of the Gaussian hit term [-].
        z_rand: weight of the uniform random-reading term [-] (divided by the
            scan's range_max); covers the opponent robot and other unmapped hits.
        sigma_hit: std of the hit term [m]. Nav2's 0.2 m is wider than the
            table's features; 3 cm is three times the LiDAR's noise, which
            leaves room for map and timing errors.
        laser_likelihood_max_dist: cap on the obstacle distance [m] (Nav2: 2 m).
        max_beams: valid beams used per update, evenly spread [-] (Nav2: 60).
            30 halves the cost of the likelihood, most of an update's, for
            0.19 cm of tracking RMSE instead of 0.15 on the benchmark tour
            (kidnaps recovered in at most 3.2 s instead of 1.8).
        occupied_threshold: map occupancy (0..100) from which a cell is an
            obstacle for the likelihood field [-].

    Update gating and resampling
        update_min_d: translation since the last update that triggers one [m]
            (Nav2: 0.25 m, here about one scan of driving at 0.4 m/s at 10 Hz).
        update_min_a: rotation that triggers an update [rad] (about 3 degrees).
        resample_interval: measurement updates between resamplings [-].
        update_max_interval: a scan at least this long after the last update
            is used even if the robot has not moved [s] (inf: never, as in
            AMCL). A robot that was carried off, or whose wrong estimate
            makes its planner fail, often stands still; with the gate alone
            the filter would never see that its fit has dropped.
        recovery_update_interval: the same while the filter is recovering
            (not converged, or injecting random particles) [s] (0: every
            scan; inf: only update_max_interval), so that a robot standing
            still relocalizes as fast as a moving one.
        min_effective_fraction: least effective sample size, as a share of
            the particle count, that one measurement may leave [-]. When the
            full likelihood would leave fewer, it is tempered (raised to a
            power below 1) just enough; this keeps several hypotheses alive
            during global localization, where a sharp sigma_hit would
            otherwise bet everything on the luckiest particle of the first
            scan. Tracking almost never triggers it; 0 disables it (AMCL).

    Recovery (random particles; 0 for both alphas disables it, as in Nav2)
        recovery_alpha_slow: rate of the slow likelihood average [-] (Nav2's
            suggested 0.001: about 100 s of memory at 10 Hz).
        recovery_alpha_fast: rate of the fast average [-] (0.1: about 1 s).
        random_pose_clearance: random and global particles are drawn only on
            free cells at least this far from an obstacle [m]; a robot's centre
            cannot come closer than its radius (0 reproduces AMCL).
        recovery_local_fraction: share of the random particles drawn around
            the estimate instead of over all free space [-] (0: AMCL), during
            the first recovery_local_updates resamplings of an injection and
            whenever the cluster the estimate is on holds less than
            convergence_weight of the weight. The fit also drops when the
            robot slips or is pushed (a crate, the opponent) without being
            carried off: uniform particles almost never land within the few
            centimetres that would catch such a slip, and the tracked
            cluster, left behind, can lose to a random particle at the
            table's near-symmetric (180 degree) pose. Drawing near the
            estimate lets the filter follow the slip; if that does not
            restore the fit, the draws become all uniform (a kidnapping),
            since local draws around a wrong hypothesis slow its replacement.
            Much like the expansion resetting of Ueda's emcl.
        recovery_local_sigma_xy: std of the local draws along x and y [m].
        recovery_local_sigma_theta: std of the local draws in yaw [rad].
        recovery_local_updates: resamplings with injection, in a row, that
            draw local particles [-] (10: one second of scans at 10 Hz).
        recovery_fruitless_updates: resamplings with injection, in a row,
            after each of which the cluster the estimate is locked on still
            held at least convergence_weight of the weight, after which the
            particle count is held to recovery_fruitless_particles [-]
            (0: never, as AMCL). The fit also drops, for as long as they
            stay, when crates or the opponent hide the walls from many
            beams; the random particles then never beat the cluster,
            and a KLD count driven up by them (each lands in a bin of its
            own) would run max_particles for tens of seconds to no use.
            30 (3 s of scans) is above the slowest kidnap recovery of the
            benchmark; injection goes on, at the smaller count, and any
            measurement at which the locked cluster holds less restores
            max_particles. A milder form of Nav2's reset of both averages
            after an injection, which stops injecting altogether.
        recovery_fruitless_particles: that bound [-] (at least
            min_particles, at most max_particles).
        recovery_twin_fraction: share of the random particles drawn around
            the locked-on cluster's twin [-] (0: none), when the map has one
            (:func:`map_twin`): the pose a half turn about the map's centre
            of near-symmetry takes it to, with the local draws' spread. A
            robot carried or pushed off often lands where the scan fits that
            twin of its old estimate about as well as its true pose, and the
            filter locks on the wrong one: on the table a kidnapped robot so
            stayed lost for up to 61 s (4 kidnaps in 40 took more than 5 s;
            none in 120 with the twin draws). Drawn only once the local
            draws' recovery_local_updates have not restored the fit, and
            while the fit stays down (recovery_twin_min_drop).
        recovery_twin_min_drop: the twin draws run only while the share of
            random particles, 1 - w_fast / w_slow, is at least this [-]. A
            fit lowered by a few hidden walls or a slip (0.15 and falling)
            is not a lost robot, and there the twin sometimes fits as well
            for a few scans: drawn from the first second of such a drop,
            the estimate jumped to it for half a second (20 % lost scans,
            greedy, seed 2012); a robot locked on the twin of its pose
            stays at 0.4-0.85.
        twin_min_overlap: least share of the map's surface cells (occupied
            cells next to free ones, what a scan can hit) that the half turn
            lays on surface cells, for the map to count as having a twin [-]
            (the table's: 0.61 about (1.5, 0.77) m; above 1: never).

    Estimate
        cluster_switch_updates: the estimate stays on the cluster the filter
            is locked on while that cluster has particles, until it has held
            less than half the weight in this many measurement updates in a
            row [-] (1: always the heaviest cluster, as AMCL). A fresh random
            particle that fits one scan by luck then cannot make the estimate
            jump across the table for an update or two; a real kidnapping
            still switches, a few tenths of a second later.

    Convergence flag (on the cluster of the estimate)
        convergence_xy: largest std of the position along x or y [m].
        convergence_theta: largest std of the yaw [rad].
        convergence_weight: least share of the total weight in the cluster [-].
    """

    min_particles: int = 500
    max_particles: int = 5000
    global_particles: int = 50_000
    pf_err: float = 0.05
    pf_z: float = 0.99
    kld_bin_x: float = 0.05
    kld_bin_y: float = 0.05
    kld_bin_theta: float = math.radians(5.0)
    alpha1: float = 0.02
    alpha2: float = 0.02
    alpha3: float = 0.02
    alpha4: float = 0.005
    z_hit: float = 0.9
    z_rand: float = 0.1
    sigma_hit: float = 0.03
    laser_likelihood_max_dist: float = 0.2
    max_beams: int = 30
    occupied_threshold: int = 65
    update_min_d: float = 0.02
    update_min_a: float = 0.05
    resample_interval: int = 1
    update_max_interval: float = 1.0
    recovery_update_interval: float = 0.0
    min_effective_fraction: float = 0.1
    recovery_alpha_slow: float = 0.001
    recovery_alpha_fast: float = 0.1
    random_pose_clearance: float = 0.1
    recovery_local_fraction: float = 0.5
    recovery_local_sigma_xy: float = 0.1
    recovery_local_sigma_theta: float = 0.1
    recovery_local_updates: int = 10
    recovery_fruitless_updates: int = 30
    recovery_fruitless_particles: int = 1000
    recovery_twin_fraction: float = 0.25
    recovery_twin_min_drop: float = 0.3
    twin_min_overlap: float = 0.5
    cluster_switch_updates: int = 3
    convergence_xy: float = 0.05
    convergence_theta: float = 0.1
    convergence_weight: float = 0.9

    def __post_init__(self) -> None:
        require_positive("min_particles", self.min_particles)
        require_positive("max_particles", self.max_particles)
        if self.max_particles < self.min_particles:
            raise ConfigError(
                "max_particles",
                f"must be >= min_particles ({self.min_particles}) (got {self.max_particles!r})",
            )
        if self.max_particles > MAX_PARTICLES:
            raise ConfigError("max_particles", f"must be <= {MAX_PARTICLES} particles (got {self.max_particles!r})")
        # counts bounded by what one update can hold and run: particles as max_particles
        # (1e6: about half a second for one likelihood evaluation), beams as a scan can have
        require_positive("global_particles", self.global_particles, MAX_PARTICLES, "particles")
        require_range("pf_err", self.pf_err, 1e-6, 1.0)
        require_positive("pf_z", self.pf_z)
        # a KLD bin key holds +-2^20 bins per axis: 1 mm bins cover +-1 km, 1 mrad all yaws
        require_range("kld_bin_x", self.kld_bin_x, 1e-3, 10.0, "m")
        require_range("kld_bin_y", self.kld_bin_y, 1e-3, 10.0, "m")
        require_range("kld_bin_theta", self.kld_bin_theta, 1e-3, 2.0 * math.pi, "rad")
        for name in ("alpha1", "alpha2", "alpha3", "alpha4"):
            require_non_negative(name, getattr(self, name))
        require_range("z_hit", self.z_hit, 0.0, 1.0)
        require_range("z_rand", self.z_rand, 0.0, 1.0)
        if self.z_hit + self.z_rand <= 0:
            raise ConfigError("z_rand", "z_hit + z_rand must be > 0 (got 0 for both)")
        require_positive("sigma_hit", self.sigma_hit)
        require_positive("laser_likelihood_max_dist", self.laser_likelihood_max_dist)
        require_range("max_beams", self.max_beams, 1, MAX_BEAMS)
        require_range("occupied_threshold", self.occupied_threshold, 1, 100)
        require_non_negative("update_min_d", self.update_min_d)
        require_non_negative("update_min_a", self.update_min_a)
        require_range("resample_interval", self.resample_interval, 1, MAX_UPDATE_COUNT)
        for name in ("update_max_interval", "recovery_update_interval"):  # inf allowed: never (AMCL)
            if not getattr(self, name) >= 0:
                raise ConfigError(name, f"must be >= 0 (got {getattr(self, name)!r})")
        require_range("min_effective_fraction", self.min_effective_fraction, 0.0, 1.0)
        require_range("recovery_alpha_slow", self.recovery_alpha_slow, 0.0, 1.0)
        require_range("recovery_alpha_fast", self.recovery_alpha_fast, 0.0, 1.0)
        if self.recovery_alpha_fast < self.recovery_alpha_slow:
            raise ConfigError(
                "recovery_alpha_fast",
                f"must be >= recovery_alpha_slow ({self.recovery_alpha_slow}) "
                f"(got {self.recovery_alpha_fast!r})",
            )
        require_non_negative("random_pose_clearance", self.random_pose_clearance)
        require_range("recovery_local_fraction", self.recovery_local_fraction, 0.0, 1.0)
        require_positive("recovery_local_sigma_xy", self.recovery_local_sigma_xy)
        require_positive("recovery_local_sigma_theta", self.recovery_local_sigma_theta)
        require_range("recovery_local_updates", self.recovery_local_updates, 0, MAX_UPDATE_COUNT)
        require_range("recovery_fruitless_updates", self.recovery_fruitless_updates, 0, MAX_UPDATE_COUNT)
        require_range("recovery_fruitless_particles", self.recovery_fruitless_particles, 1, MAX_PARTICLES)
        require_range("recovery_twin_fraction", self.recovery_twin_fraction, 0.0, 1.0)
        require_range("recovery_twin_min_drop", self.recovery_twin_min_drop, 0.0, 1.0)
        require_range("twin_min_overlap", self.twin_min_overlap, 0.0, 2.0)
        require_range("cluster_switch_updates", self.cluster_switch_updates, 1, MAX_UPDATE_COUNT)
        require_positive("convergence_xy", self.convergence_xy)
        require_positive("convergence_theta", self.convergence_theta)
        require_range("convergence_weight", self.convergence_weight, 0.0, 1.0)

    @property
    def recovery_enabled(self) -> bool:
        """Whether random particles are injected (both averaging rates > 0)."""
        return self.recovery_alpha_slow > 0.0 and self.recovery_alpha_fast > 0.0


# --- records -------------------------------------------------------------------


@dataclass(frozen=True)
class PoseWithCovariance:
    """The filter's estimate: the planar part of /amcl_pose (PoseWithCovarianceStamped), plus AMCL state.

    pose: mean of the heaviest particle cluster, circular mean for the yaw
    [m, rad]; covariance: 3 x 3 over (x, y, yaw) [m^2, m rad, rad^2];
    converged: the cluster holds most of the weight and is tight (see
    :class:`AmclConfig`); cluster_weight: its share of the total weight [-];
    stamp: time of the scan of the last filter update [s].
    """

    pose: Pose2D
    covariance: np.ndarray
    converged: bool
    cluster_weight: float = 1.0
    stamp: float = 0.0


@dataclass(frozen=True)
class ParticleCloud:
    """The particle set (nav2_msgs/ParticleCloud): (N, 3) poses [m, rad] and N weights summing to 1."""

    poses: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.weights)


# --- motion model --------------------------------------------------------------


@dataclass(frozen=True)
class OdometryIncrement:
    """An odometry step decomposed as rotate ``rot1``, drive ``trans``, rotate ``rot2`` [rad, m, rad].

    rot1_noise and rot2_noise are the rotation magnitudes that drive the
    noise: the smaller of the turn and its reverse, so reversing is not a
    half-turn [rad].
    """

    rot1: float
    trans: float
    rot2: float
    rot1_noise: float
    rot2_noise: float


def odometry_increment(odom_from: Pose2D, odom_to: Pose2D) -> OdometryIncrement:
    """The (rot1, trans, rot2) decomposition of the odometry step ``odom_from`` -> ``odom_to``.

    Below :data:`IN_PLACE_TRANSLATION` [m] of travel the step is an in-place
    rotation: rot1 = 0 and the whole turn goes into rot2.
    """
    dx = odom_to.x - odom_from.x
    dy = odom_to.y - odom_from.y
    trans = math.hypot(dx, dy)
    dtheta = wrap_angle(odom_to.theta - odom_from.theta)
    rot1 = 0.0 if trans < IN_PLACE_TRANSLATION else wrap_angle(math.atan2(dy, dx) - odom_from.theta)
    rot2 = wrap_angle(dtheta - rot1)
    # driving backwards is rot1 = pi; its noise should be that of no turn
    rot1_noise = min(abs(rot1), abs(wrap_angle(rot1 - math.pi)))
    rot2_noise = min(abs(rot2), abs(wrap_angle(rot2 - math.pi)))
    return OdometryIncrement(rot1, trans, rot2, rot1_noise, rot2_noise)


def sample_odometry_motion(
    poses: np.ndarray,
    increment: OdometryIncrement,
    alphas: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """Propagate (N, 3) poses [m, rad] through one noisy odometry step; returns a new array.

    Each pose gets its own perturbed increment, with
    ``var(rot1) = a1 rot1^2 + a2 trans^2``,
    ``var(trans) = a3 trans^2 + a4 (rot1^2 + rot2^2)``,
    ``var(rot2) = a1 rot2^2 + a2 trans^2``.
    """
    a1, a2, a3, a4 = alphas
    inc = increment
    n = poses.shape[0]
    trans2 = inc.trans * inc.trans
    sd_rot1 = math.sqrt(a1 * inc.rot1_noise**2 + a2 * trans2)
    sd_trans = math.sqrt(a3 * trans2 + a4 * (inc.rot1_noise**2 + inc.rot2_noise**2))
    sd_rot2 = math.sqrt(a1 * inc.rot2_noise**2 + a2 * trans2)
    noise = rng.standard_normal((3, n))
    out = np.empty((n, 3))
    _odometry_motion(np.ascontiguousarray(poses, dtype=np.float64), noise, inc.rot1, inc.trans, inc.rot2,
                     sd_rot1, sd_trans, sd_rot2, out)
    return out


@numba.njit(cache=True)
def _odometry_motion(poses, noise, rot1, trans, rot2, sd_rot1, sd_trans, sd_rot2, out):
    """The loop of :func:`sample_odometry_motion`: pose i moved by the increment perturbed with
    ``noise[:, i]`` (rot1, trans, rot2), yaw wrapped to [-pi, pi)."""
    for i in range(poses.shape[0]):
        r1 = rot1 + sd_rot1 * noise[0, i]
        t = trans + sd_trans * noise[1, i]
        r2 = rot2 + sd_rot2 * noise[2, i]
        heading = poses[i, 2] + r1
        out[i, 0] = poses[i, 0] + t * math.cos(heading)
        out[i, 1] = poses[i, 1] + t * math.sin(heading)
        out[i, 2] = (heading + r2 + math.pi) % (2.0 * math.pi) - math.pi


# --- measurement model ---------------------------------------------------------


class SignedDistanceField:
    """Signed distance to the nearest obstacle surface, sampled at cell centres [m].

    Positive in free (and unknown) space, negative inside obstacles, zero on
    the boundary between an occupied and a free cell, and capped at
    ``+-max_distance``. Interpolated bilinearly, it places a wall's face with
    sub-cell accuracy, where the nearest-cell distance of
    :class:`nav_core.laser.LikelihoodField` is off by up to half a cell.
    """

    def __init__(self, grid: OccupancyGrid, max_distance: float, occupied_threshold: int = 65) -> None:
        if not (math.isfinite(max_distance) and max_distance > 0):
            raise ValueError(f"max_distance must be > 0 m (got {max_distance!r})")
        self.info = grid.info
        self.max_distance = float(max_distance)
        res = grid.info.resolution
        occupied = grid.occupied_mask(occupied_threshold)
        if occupied.any() and not occupied.all():
            # centre-to-centre distances, shifted by half a cell to the shared face
            outside = ndimage.distance_transform_edt(~occupied) * res - 0.5 * res
            inside = ndimage.distance_transform_edt(occupied) * res - 0.5 * res
            signed = np.where(occupied, -inside, outside)
        elif occupied.all():
            signed = np.full(occupied.shape, -self.max_distance)
        else:
            signed = np.full(occupied.shape, self.max_distance)
        self.values = np.ascontiguousarray(np.clip(signed, -self.max_distance, self.max_distance))
        self.cell_terms = _bilinear_terms(self.values)

    def distance_at(self, points_map: np.ndarray) -> np.ndarray:
        """Unsigned, interpolated distance [m] to the nearest surface for (N, 2) map points.

        Points within half a cell of the grid's edge or beyond get max_distance.
        """
        pts = np.asarray(points_map, dtype=np.float64).reshape(-1, 2)
        out = np.empty(len(pts))
        _surface_distance(pts, self.values, self.info.origin.x, self.info.origin.y,
                          1.0 / self.info.resolution, self.max_distance, out)
        return out


@numba.njit(cache=True)
def _bilinear_abs(values, gx, gy, max_dist):
    """|bilinear interpolation| of ``values`` at fractional cell-centre coordinates (gx, gy)."""
    h, w = values.shape
    if not (gx >= 0.0 and gy >= 0.0):  # also rejects NaN
        return max_dist
    ix = int(gx)
    iy = int(gy)
    if ix >= w - 1 or iy >= h - 1:
        return max_dist
    fx = gx - ix
    fy = gy - iy
    top = values[iy + 1, ix] + fx * (values[iy + 1, ix + 1] - values[iy + 1, ix])
    bottom = values[iy, ix] + fx * (values[iy, ix + 1] - values[iy, ix])
    d = abs(bottom + fy * (top - bottom))
    return d if d < max_dist else max_dist


def _bilinear_terms(values: np.ndarray) -> np.ndarray:
    """Per cell (iy, ix) of ``values`` (H, W), the four numbers its bilinear interpolation reads, side
    by side (flat, 4 per cell in C order): values[iy, ix], values[iy, ix + 1] - values[iy, ix],
    values[iy + 1, ix], values[iy + 1, ix + 1] - values[iy + 1, ix]; zeros in the last row and column,
    which no interpolation starts from."""
    h, w = values.shape
    terms = np.zeros((h, w, 4))
    terms[:-1, :-1, 0] = values[:-1, :-1]
    terms[:-1, :-1, 1] = values[:-1, 1:] - values[:-1, :-1]
    terms[:-1, :-1, 2] = values[1:, :-1]
    terms[:-1, :-1, 3] = values[1:, 1:] - values[1:, :-1]
    return terms.reshape(-1)


@numba.njit(cache=True)
def _surface_distance(points, values, origin_x, origin_y, inv_res, max_dist, out):
    for i in range(points.shape[0]):
        gx = (points[i, 0] - origin_x) * inv_res - 0.5
        gy = (points[i, 1] - origin_y) * inv_res - 0.5
        out[i] = _bilinear_abs(values, gx, gy, max_dist)


# poses per block of the measurement kernel
_LIKELIHOOD_BLOCK = 64


@numba.njit(cache=True)
def _log_likelihoods(poses, beam_x, beam_y, terms, height, width, origin_x, origin_y, inv_res, max_dist,
                     log_p_table, log_p_slope, inv_table_step, out):
    """Sum over beams of log p(d), per pose.

    beam_x, beam_y: beam end points in the robot frame [m]; d: the end point's
    distance to the nearest surface once the beam is placed at the pose [m],
    interpolated as :func:`_bilinear_abs` does in the (height, width) field
    from its cells' ``terms`` (:func:`_bilinear_terms`: the four numbers one
    interpolation reads side by side, one memory access where the field needs
    two rows);
    log p(d) is read from ``log_p_table`` sampled every 1 / inv_table_step
    metres from 0 to max_dist, interpolated linearly with ``log_p_slope``
    (its successive differences) (a table lookup instead
    of an exp and a log per beam triples the speed).

    Poses go in blocks of _LIKELIHOOD_BLOCK, beam by beam: the grid coordinates
    of one beam's end points over a block form a loop without branches (vector
    instructions), and each pose still adds its beams' terms in beam order.
    """
    n = poses.shape[0]
    m = beam_x.shape[0]
    last = log_p_table.shape[0] - 1
    tail = log_p_table[last]
    size = _LIKELIHOOD_BLOCK
    c = np.empty(size)
    s = np.empty(size)
    gx0 = np.empty(size)
    gy0 = np.empty(size)
    gx = np.empty(size)
    gy = np.empty(size)
    acc = np.empty(size)
    for i0 in range(0, n, size):
        nb = min(size, n - i0)
        for t in range(nb):
            c[t] = math.cos(poses[i0 + t, 2])
            s[t] = math.sin(poses[i0 + t, 2])
            gx0[t] = (poses[i0 + t, 0] - origin_x) * inv_res - 0.5
            gy0[t] = (poses[i0 + t, 1] - origin_y) * inv_res - 0.5
            acc[t] = 0.0
        for j in range(m):
            bx = beam_x[j]
            by = beam_y[j]
            for t in range(nb):
                gx[t] = gx0[t] + (c[t] * bx - s[t] * by) * inv_res
                gy[t] = gy0[t] + (s[t] * bx + c[t] * by) * inv_res
            for t in range(nb):
                x = gx[t]
                y = gy[t]
                d = max_dist
                # int(g) < size - 1 exactly when g < size - 1, for g >= 0 (NaN fails both tests)
                if x >= 0.0 and y >= 0.0 and x < width - 1 and y < height - 1:
                    ix = int(x)
                    iy = int(y)
                    fx = x - ix
                    fy = y - iy
                    q = (iy * width + ix) * 4
                    top = terms[q + 2] + fx * terms[q + 3]
                    bottom = terms[q] + fx * terms[q + 1]
                    d = abs(bottom + fy * (top - bottom))
                    if not d < max_dist:
                        d = max_dist
                u = d * inv_table_step
                k = int(u)
                if k >= last:
                    acc[t] += tail
                else:
                    acc[t] += log_p_table[k] + (u - k) * log_p_slope[k]
        for t in range(nb):
            out[i0 + t] = acc[t]


def beam_log_likelihood(distance: np.ndarray, z_hit: float, z_rand: float, sigma_hit: float,
                        range_max: float) -> np.ndarray:
    """log(z_hit exp(-d^2 / (2 sigma_hit^2)) + z_rand / range_max) for distances d [m].

    The Gaussian is unnormalised, as in AMCL, so the hit term is at most z_hit.
    Computed in the log domain when there is no random floor, so it never
    returns -inf for a finite distance.
    """
    d = np.asarray(distance, dtype=np.float64)
    quad = -0.5 * (d / sigma_hit) ** 2
    floor = z_rand / range_max if math.isfinite(range_max) and range_max > 0 else 0.0
    if floor <= 0.0:
        return math.log(z_hit) + quad
    return np.log(z_hit * np.exp(quad) + floor)


# samples of log p(d) between 0 and laser_likelihood_max_dist
_TABLE_SIZE = 2049


@functools.lru_cache(maxsize=64)
def _spread(count: int, picks: int) -> np.ndarray:
    """Indices of ``picks`` of ``count`` items, evenly spread, first and last included (read-only)."""
    out = np.round(np.linspace(0, count - 1, picks)).astype(np.int64)
    out.flags.writeable = False
    return out


def select_beams(scan: LaserScan, max_beams: int) -> np.ndarray:
    """(M, 2) robot-frame end points [m] of at most ``max_beams`` valid beams, evenly spread.

    Invalid readings (NaN, inf, outside [range_min, range_max)) are dropped
    first, so the budget is spent on beams that saw something; M may be 0.
    """
    return np.column_stack(_beam_end_points(scan, max_beams))


def _beam_end_points(scan: LaserScan, max_beams: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`select_beams`' end points as two arrays, x and y [m]."""
    idx = valid_indices(scan.ranges, float(scan.range_min), float(scan.range_max))
    if len(idx) > max_beams:
        idx = idx[_spread(len(idx), max_beams)]
    sp = scan.sensor_pose
    r, a = beam_polar(scan.ranges, idx, float(scan.angle_min), float(scan.angle_increment), float(sp.theta))
    return sp.x + r * np.cos(a), sp.y + r * np.sin(a)


# --- resampling ----------------------------------------------------------------


def kld_sample_limit(k: int, pf_err: float, pf_z: float, min_particles: int, max_particles: int) -> int:
    """Particles needed for ``k`` occupied histogram bins (Fox's KLD bound), clamped [-].

    ``n = (k - 1) / (2 pf_err) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) pf_z)^3``.
    One bin needs no more than the minimum (Nav2 returns the maximum there).
    """
    return int(_kld_limit(k, pf_err, pf_z, min_particles, max_particles))


@numba.njit(cache=True)
def _kld_limit(k, pf_err, pf_z, min_n, max_n):
    if k <= 1:
        return min_n
    b = 2.0 / (9.0 * (k - 1))
    x = 1.0 - b + math.sqrt(b) * pf_z
    n = math.ceil((k - 1) / (2.0 * pf_err) * x * x * x)
    if n < min_n:
        return min_n
    if n > max_n:
        return max_n
    return int(n)


@numba.njit(cache=True)
def _bin_key(x, y, theta, inv_bx, inv_by, inv_bt):
    ix = int(math.floor(x * inv_bx)) + 1048576
    iy = int(math.floor(y * inv_by)) + 1048576
    it = int(math.floor(theta * inv_bt)) + 1048576
    return (ix << 42) | (iy << 21) | it


@numba.njit(cache=True)
def _normalised_cdf(weights):
    """``np.cumsum(weights) / last``: the running sum (numpy's order of additions), each divided by
    the total."""
    n = weights.shape[0]
    cdf = np.empty(n)
    if n == 0:
        return cdf
    total = weights[0]
    cdf[0] = total
    for i in range(1, n):
        total = total + weights[i]
        cdf[i] = total
    for i in range(n):
        cdf[i] = cdf[i] / total
    return cdf


@numba.njit(cache=True)
def _cdf_guide(cdf):
    """Guide table of a non-decreasing ``cdf`` of N values: entry b (0..N) counts the values <= b / N."""
    n = cdf.shape[0]
    guide = np.empty(n + 1, dtype=np.int64)
    j = 0
    for b in range(n + 1):
        t = b / n
        while j < n and cdf[j] <= t:
            j += 1
        guide[b] = j
    return guide


@numba.njit(cache=True)
def _cdf_search(cdf, guide, u):
    """``np.searchsorted(cdf, u, side="right")`` (the values <= u) for a non-decreasing ``cdf``
    and a u in [0, 1], started at the guide table's entry and walked to the exact count."""
    n = cdf.shape[0]
    b = int(u * n)
    if b > n:
        b = n
    elif b < 0:
        b = 0
    j = guide[b]
    while j > 0 and cdf[j - 1] > u:
        j -= 1
    while j < n and cdf[j] <= u:
        j += 1
    return j


@numba.njit(cache=True)
def _kld_draw(cdf, poses, u_pick, u_random, w_diff, random_poses, inv_bx, inv_by, inv_bt,
              min_n, max_n, pf_err, pf_z, keys, used):
    """Nav2's adaptive sampling loop, to size the next particle set.

    Draws one sample at a time (random pose with probability ``w_diff``, else a
    particle picked by ``u_pick`` through ``cdf``, a normalised cumulative sum),
    counts the distinct KLD bins with an open-addressing hash set (``keys``, ``used``:
    power-of-two scratch arrays) and stops once the count reaches the KLD limit.
    Returns (particles needed, random poses among them, True), or (-, -, False) when a
    pick needs more of ``u_pick`` than it holds (the loop is then to be run again with more).
    """
    mask = keys.shape[0] - 1
    used[:] = 0
    guide = _cdf_guide(cdf)
    k = 0
    limit = min_n
    n_random = 0
    n = 0
    while n < max_n:
        if u_random[n] < w_diff:
            x = random_poses[n_random, 0]
            y = random_poses[n_random, 1]
            t = random_poses[n_random, 2]
            n_random += 1
        else:
            if n >= u_pick.shape[0]:
                return n, n_random, False
            j = _cdf_search(cdf, guide, u_pick[n])
            if j >= poses.shape[0]:
                j = poses.shape[0] - 1
            x = poses[j, 0]
            y = poses[j, 1]
            t = poses[j, 2]
        n += 1
        key = _bin_key(x, y, t, inv_bx, inv_by, inv_bt)
        h = ((key ^ (key >> 29)) * 0x9E3779B1) & mask
        while used[h] and keys[h] != key:
            h = (h + 1) & mask
        if not used[h]:
            used[h] = 1
            keys[h] = key
            k += 1
            limit = _kld_limit(k, pf_err, pf_z, min_n, max_n)
        if n >= limit:
            break
    return n, n_random, True


def _uint32_buffer(rng: np.random.Generator) -> tuple[int, int] | None:
    """A PCG64 generator's half-used 32-bit output (has_uint32, uinteger); None for other bit generators."""
    bg = rng.bit_generator
    if type(bg) is not np.random.PCG64:
        return None
    state = bg.state
    return state["has_uint32"], state["uinteger"]


def _skip_doubles(rng: np.random.Generator, count: int, buffer: tuple[int, int] | None) -> None:
    """Advance ``rng`` past ``count`` doubles, as ``rng.random(count)`` does, without making them.

    A PCG64 stream (the default) jumps ahead: each double is one 64-bit output, and
    ``advance`` is that many outputs; it clears the half-used 32-bit output, which no
    double touches: :func:`_put_back` restores ``buffer`` (:func:`_uint32_buffer`
    before the first skip) before anything else is drawn. Other bit generators
    (``buffer`` None) draw the numbers.
    """
    if count <= 0:
        return
    if buffer is None:
        rng.random(count)
    else:
        rng.bit_generator.advance(count)


def _put_back(rng: np.random.Generator, buffer: tuple[int, int] | None) -> None:
    """Restore the PCG64 generator's 32-bit buffer after :func:`_skip_doubles` (no-op for others)."""
    if buffer is None or buffer == (0, 0):  # (0, 0): what advance leaves
        return
    bg = rng.bit_generator
    state = bg.state
    state["has_uint32"], state["uinteger"] = buffer
    bg.state = state


def effective_sample_size(weights: np.ndarray) -> float:
    """Kish's effective sample size ``(sum w)^2 / sum w^2`` of a weight vector [-]."""
    total = float(weights.sum())
    return total * total / float(weights @ weights)


def _normalised(log_w: np.ndarray) -> np.ndarray | None:
    top = log_w.max()
    if not math.isfinite(top):
        return None
    w = np.exp(log_w - top)
    return w / w.sum()


def _tempered_weights(log_prior: np.ndarray, log_lik: np.ndarray, min_fraction: float) -> np.ndarray | None:
    """Posterior weights ``prior * likelihood^beta`` with the largest beta in (0, 1] keeping the ESS.

    beta = 1 (plain Bayes) whenever the effective sample size stays at least
    ``min_fraction`` of the particle count; otherwise beta is found by
    bisection so that it is about that fraction. None if no weight is finite.
    """
    full = _normalised(log_prior + log_lik)
    if full is None or min_fraction <= 0.0:
        return full
    target = min_fraction * len(full)
    if effective_sample_size(full) >= target:
        return full
    lo, hi = 0.0, 1.0
    best = _normalised(log_prior)
    if best is None:
        return full
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        w = _normalised(log_prior + mid * log_lik)
        if w is not None and effective_sample_size(w) >= target:
            lo, best = mid, w
        else:
            hi = mid
    return best


def low_variance_resample(weights: np.ndarray, count: int, u0: float) -> np.ndarray:
    """Indices of ``count`` particles drawn by systematic (low-variance) resampling.

    ``u0`` in [0, 1) is the one random offset; weights need not be normalised.
    """
    w = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    return _systematic_indices(_normalised_cdf(w), int(count), float(u0))


@numba.njit(cache=True)
def _systematic_indices(cdf, count, u0):
    """:func:`low_variance_resample` from the normalised cumulative weights ``cdf``: for the
    positions ``(u0 + k) / count``, k = 0..count-1, ``np.searchsorted(cdf, positions, side="right")``
    capped at the last index; the positions grow with k, so one merge walk finds them all."""
    n = cdf.shape[0]
    idx = np.empty(count, dtype=np.int64)
    j = 0
    for k in range(count):
        p = (u0 + k) / count
        while j < n and cdf[j] <= p:
            j += 1
        idx[k] = j if j < n else n - 1
    return idx


@numba.njit(cache=True)
def _resampled_poses(poses, cdf, n_kept, u0, random_poses, n_random):
    """(n_kept + n_random, 3) poses: the ``n_kept`` of ``poses`` :func:`_systematic_indices` picks,
    then the first ``n_random`` of ``random_poses``."""
    idx = _systematic_indices(cdf, n_kept, u0)
    out = np.empty((n_kept + n_random, 3))
    for k in range(n_kept):
        j = idx[k]
        out[k, 0] = poses[j, 0]
        out[k, 1] = poses[j, 1]
        out[k, 2] = poses[j, 2]
    for k in range(n_random):
        out[n_kept + k, 0] = random_poses[k, 0]
        out[n_kept + k, 1] = random_poses[k, 1]
        out[n_kept + k, 2] = random_poses[k, 2]
    return out


# --- clustering for the estimate -----------------------------------------------


@numba.njit(cache=True)
def _window_moments(poses, weights, cx, cy, ct, half_x, half_y, half_t):
    """Weight sums over the poses within (half_x, half_y, half_t) of (cx, cy, ct).

    Returns (total weight, weight inside, and inside: sum w x, sum w y,
    sum w sin(theta), sum w cos(theta)); one pass, no temporary arrays.
    """
    total = inside = sx = sy = ss = sc = 0.0
    for i in range(poses.shape[0]):
        w = weights[i]
        total += w
        dt = wrap_angle_k(poses[i, 2] - ct)
        if abs(poses[i, 0] - cx) <= half_x and abs(poses[i, 1] - cy) <= half_y and abs(dt) <= half_t:
            inside += w
            sx += w * poses[i, 0]
            sy += w * poses[i, 1]
            ss += w * math.sin(poses[i, 2])
            sc += w * math.cos(poses[i, 2])
    return total, inside, sx, sy, ss, sc


# bins of the dense array the clustering may use (a wider cloud is one cluster)
_MAX_CLUSTER_BINS = 4_000_000


@numba.njit(cache=True)
def _sort_distinct(keys, bound):
    """Indices ordering the distinct non-negative ``keys`` (all below ``bound``) increasingly: the
    order np.argsort gives them, by an 11-bit radix sort (np.argsort itself for a few keys)."""
    m = keys.shape[0]
    if m < 64:
        return np.argsort(keys)
    order = np.arange(m)
    tmp = np.empty(m, dtype=np.int64)
    count = np.empty(2049, dtype=np.int64)
    shift = 0
    while (bound - 1) >> shift > 0 or shift == 0:
        count[:] = 0
        for q in range(m):
            count[((keys[order[q]] >> shift) & 2047) + 1] += 1
        for d in range(2048):
            count[d + 1] += count[d]
        for q in range(m):
            d = (keys[order[q]] >> shift) & 2047
            tmp[count[d]] = order[q]
            count[d] += 1
        order, tmp = tmp, order
        shift += 11
    return order


@numba.njit(cache=True)
def _cluster_kernel(poses, weights, bx, by, bt, nt, wrap, max_cells, scratch):
    """Labels of 26-connected occupied (x, y, yaw) bins (union-find over the occupied ones) and their weights.

    Bins are ``floor(x / bx)``, ``floor(y / by)``, ``floor((yaw + pi) / bt) mod nt``
    in the bounding box of the occupied ones; with ``wrap`` the yaw axis is
    circular. Clusters are numbered in the C order of their first bin, which
    is the order of the labels ``ndimage.label`` gives (a cluster merged
    across the yaw seam by its lowest label), so ties between clusters of
    equal weight go the same way. Returns two empty arrays when the box
    has more than ``max_cells`` bins. ``scratch`` (int32, all -1 on entry and on
    return) holds the dense bin array when it is large enough (else one is
    allocated); the third value returned is the size the box needed.
    """
    n = poses.shape[0]
    ix = np.empty(n, dtype=np.int64)
    iy = np.empty(n, dtype=np.int64)
    it = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix[i] = int(math.floor(poses[i, 0] / bx))
        iy[i] = int(math.floor(poses[i, 1] / by))
        it[i] = int(math.floor((poses[i, 2] + math.pi) / bt)) % nt
    x0 = ix.min()
    y0 = iy.min()
    nx = ix.max() - x0 + 1
    ny = iy.max() - y0 + 1
    size = nx * ny * nt
    if size > max_cells:
        return np.zeros(0, dtype=np.int64), np.zeros(0), size
    stride_x = ny * nt
    reuse = size <= scratch.shape[0]
    node = scratch if reuse else np.full(size, -1, dtype=np.int32)
    parent = np.empty(n, dtype=np.int64)
    cells = np.empty(n, dtype=np.int64)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    ct = np.empty(n, dtype=np.int64)
    node_of = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        x = ix[i] - x0
        y = iy[i] - y0
        c = x * stride_x + y * nt + it[i]
        if node[c] < 0:
            node[c] = m
            parent[m] = m
            cells[m] = c
            cx[m] = x
            cy[m] = y
            ct[m] = it[i]
            m += 1
        node_of[i] = node[c]
    # union with the 13 neighbours after each bin in C order (the other 13 see it from their side)
    for k in range(m):
        x = cx[k]
        y = cy[k]
        t = ct[k]
        for dx in range(0, 2):
            xx = x + dx
            if xx >= nx:
                continue
            for dy in range(-1, 2):
                if dx == 0 and dy < 0:
                    continue
                yy = y + dy
                if yy < 0 or yy >= ny:
                    continue
                base = xx * stride_x + yy * nt
                for dt in range(-1, 2):
                    if dx == 0 and dy == 0 and dt <= 0:
                        continue
                    tt = t + dt
                    if tt < 0:
                        if not wrap:
                            continue
                        tt += nt
                    elif tt >= nt:
                        if not wrap:
                            continue
                        tt -= nt
                    j = node[base + tt]
                    if j < 0 or j == k:
                        continue
                    a = k
                    while parent[a] != a:
                        parent[a] = parent[parent[a]]
                        a = parent[a]
                    b = j
                    while parent[b] != b:
                        parent[b] = parent[parent[b]]
                        b = parent[b]
                    if a != b:
                        parent[max(a, b)] = min(a, b)
    order = _sort_distinct(cells[:m], size)
    group = np.full(m, -1, dtype=np.int64)
    n_groups = 0
    for q in range(m):
        r = order[q]
        while parent[r] != r:
            r = parent[r]
        if group[r] < 0:
            group[r] = n_groups
            n_groups += 1
    labels = np.empty(n, dtype=np.int64)
    cluster_weight = np.zeros(n_groups)
    for i in range(n):
        r = node_of[i]
        while parent[r] != r:
            r = parent[r]
        labels[i] = group[r]
        cluster_weight[labels[i]] += weights[i]
    if reuse:
        for k in range(m):
            node[cells[k]] = -1
    return labels, cluster_weight, size


@numba.njit(cache=True)
def _cluster_members(poses, weights, labels, chosen):
    """``poses[labels == chosen]``, ``weights[labels == chosen]``: the members of one cluster, in order
    (new C-contiguous arrays, as numpy's boolean indexing gives)."""
    n = 0
    for i in range(labels.shape[0]):
        if labels[i] == chosen:
            n += 1
    out_poses = np.empty((n, 3))
    out_weights = np.empty(n)
    k = 0
    for i in range(labels.shape[0]):
        if labels[i] == chosen:
            out_poses[k, 0] = poses[i, 0]
            out_poses[k, 1] = poses[i, 1]
            out_poses[k, 2] = poses[i, 2]
            out_weights[k] = weights[i]
            k += 1
    return out_poses, out_weights


@numba.njit(cache=True)
def _anchor_cluster(poses, weights, labels, n_clusters, default, cx, cy, ct, half_x, half_y, half_t):
    """The cluster holding the most weight among the poses within (half_x, half_y, half_t) of
    (cx, cy, ct) (the first of equal ones); ``default`` when no pose is that close."""
    inside = np.zeros(n_clusters)
    found = False
    for i in range(poses.shape[0]):
        if (abs(poses[i, 0] - cx) <= half_x and abs(poses[i, 1] - cy) <= half_y
                and abs((poses[i, 2] - ct + math.pi) % (2.0 * math.pi) - math.pi) <= half_t):
            inside[labels[i]] += weights[i]
            found = True
    if not found:
        return default
    best = 0
    for c in range(1, n_clusters):
        if inside[c] > inside[best]:
            best = c
    return best


_NO_SCRATCH = np.full(0, -1, dtype=np.int32)


def _particle_clusters(poses: np.ndarray, weights: np.ndarray, bins: tuple[float, float, float],
                       scratch: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cluster label of each particle and total weight of each label.

    Clusters are 26-connected groups of occupied (x, y, yaw) bins; the yaw
    axis wraps around. All particles form one cluster when the cloud is too
    spread for a dense bin array. Labels count from 0 in the C order of each
    cluster's first bin (see :func:`_cluster_kernel`). ``scratch``: a one-item
    list holding the kernel's reusable dense bin array (all -1), replaced by a
    larger one when a box needs more bins, so that a caller clustering every
    update allocates and fills it once.
    """
    bx, by, bt = bins
    n_theta = max(1, int(math.ceil(2.0 * math.pi / bt)))
    labels, cluster_weight, size = _cluster_kernel(
        np.ascontiguousarray(poses, dtype=np.float64), np.ascontiguousarray(weights, dtype=np.float64),
        float(bx), float(by), float(bt), n_theta, n_theta > 2, _MAX_CLUSTER_BINS,
        _NO_SCRATCH if scratch is None else scratch[0])
    if scratch is not None and scratch[0].shape[0] < size <= _MAX_CLUSTER_BINS:
        scratch[0] = np.full(size, -1, dtype=np.int32)
    if len(cluster_weight) == 0:
        return np.zeros(len(poses), dtype=np.int64), np.array([float(weights.sum())])
    return labels, cluster_weight


@numba.njit(cache=True)
def _mixed_poses(u, fraction, far, z, cx, cy, ct, sd_xy, sd_theta):
    """(len(u), 3) poses: where u < fraction the next pose around (cx, cy, ct), (cx + z0 sd_xy,
    cy + z1 sd_xy, ct + z2 sd_theta) from the next row of ``z``, yaw wrapped to [-pi, pi) (numba's
    float modulo is np.mod's); elsewhere the next row of ``far``."""
    out = np.empty((u.shape[0], 3))
    a = 0
    b = 0
    for k in range(u.shape[0]):
        if u[k] < fraction:
            out[k, 0] = cx + z[a, 0] * sd_xy
            out[k, 1] = cy + z[a, 1] * sd_xy
            out[k, 2] = (ct + z[a, 2] * sd_theta + math.pi) % (2.0 * math.pi) - math.pi
            a += 1
        else:
            out[k, 0] = far[b, 0]
            out[k, 1] = far[b, 1]
            out[k, 2] = far[b, 2]
            b += 1
    return out


@numba.njit(cache=True)
def _poses_in_cells(cells, picks, u, origin_x, origin_y, res):
    """(len(picks), 3) poses: pose k at the fraction u[k, :2] across cell cells[picks[k]] ((ix, iy)),
    yaw (2 u[k, 2] - 1) pi [m, rad]."""
    n = picks.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        c = picks[k]
        out[k, 0] = origin_x + (cells[c, 0] + u[k, 0]) * res
        out[k, 1] = origin_y + (cells[c, 1] + u[k, 1]) * res
        out[k, 2] = (2.0 * u[k, 2] - 1.0) * math.pi
    return out


def map_twin(grid: OccupancyGrid, occupied_threshold: int = 65) -> tuple[float, float, float] | None:
    """The map's centre of near-symmetry under a half turn: (x, y) [m] and the overlap [-], the
    share of its surface cells (occupied cells with a free neighbour, what a scan can hit) that
    the half turn about that point lays on surface cells; None for a map without surface cells.

    A pose (x, y, theta) then has the twin (2 cx - x, 2 cy - y, theta + pi), which sees much the
    same walls. Found exactly over every centre on the half-cell lattice: the overlaps are the
    surface mask convolved with itself (index i and j are twins about (i + j) / 2), cached per mask.
    """
    info = grid.info
    surface = grid.occupied_mask(occupied_threshold) & ndimage.binary_dilation(grid.free_mask())
    return _half_turn_overlap(np.packbits(surface).tobytes(), surface.shape, info.resolution, info.origin.x,
                              info.origin.y)


@functools.lru_cache(maxsize=8)
def _half_turn_overlap(packed: bytes, shape: tuple[int, int], res: float, ox: float,
                       oy: float) -> tuple[float, float, float] | None:
    """map_twin on the surface mask (np.packbits of its (H, W) cells), cached per mask and frame."""
    from scipy.signal import fftconvolve

    count = shape[0] * shape[1]
    surface = np.unpackbits(np.frombuffer(packed, dtype=np.uint8), count=count).reshape(shape).astype(np.float64)
    n = int(np.count_nonzero(surface))
    if n == 0:
        return None
    pairs = np.rint(fftconvolve(surface, surface))
    ky, kx = np.unravel_index(int(np.argmax(pairs)), pairs.shape)
    return float(ox + (kx / 2.0 + 0.5) * res), float(oy + (ky / 2.0 + 0.5) * res), float(pairs[ky, kx]) / n


@numba.njit(cache=True)
def _deviations(poses, w, mx, my, mt):
    """(N, 3) deviations of the poses from (mx, my, mt), yaw wrapped to [-pi, pi) (np.mod's values:
    numba's float modulo is Python's), and the same rows times ``w`` (both new C-contiguous arrays)."""
    n = poses.shape[0]
    dev = np.empty((n, 3))
    weighted = np.empty((n, 3))
    for i in range(n):
        dev[i, 0] = poses[i, 0] - mx
        dev[i, 1] = poses[i, 1] - my
        dev[i, 2] = (poses[i, 2] - mt + math.pi) % (2.0 * math.pi) - math.pi
        weighted[i, 0] = dev[i, 0] * w[i]
        weighted[i, 1] = dev[i, 1] * w[i]
        weighted[i, 2] = dev[i, 2] * w[i]
    return dev, weighted


def _weighted_pose_stats(poses: np.ndarray, weights: np.ndarray) -> tuple[Pose2D, np.ndarray]:
    """Weighted mean (circular for yaw) and 3 x 3 covariance of (N, 3) poses."""
    w = weights / weights.sum()
    mx = float(w @ poses[:, 0])
    my = float(w @ poses[:, 1])
    mt = math.atan2(float(w @ np.sin(poses[:, 2])), float(w @ np.cos(poses[:, 2])))
    dev, weighted = _deviations(poses, w, mx, my, mt)
    cov = weighted.T @ dev
    return Pose2D(mx, my, mt), 0.5 * (cov + cov.T)


# --- the filter ----------------------------------------------------------------


class ParticleFilter:
    """Adaptive Monte Carlo localization on a static occupancy grid (the AMCL node's core).

    Usage: :meth:`initialize` (or :meth:`initialize_global`), then
    :meth:`update` with every odometry pose and scan; read :attr:`estimate`,
    :attr:`particles` and :meth:`pose_in_map`.

    grid: the static map (map frame); config: :class:`AmclConfig`;
    rng: the only source of randomness.
    """

    def __init__(self, grid: OccupancyGrid, config: AmclConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        if rng is None:
            raise ValueError("ParticleFilter needs an injected np.random.Generator (rng=...)")
        self.config = config or AmclConfig()
        self.rng = rng
        self.grid = grid
        cfg = self.config
        self.field = SignedDistanceField(grid, cfg.laser_likelihood_max_dist, cfg.occupied_threshold)
        self._free_cells = self._free_space_cells(grid, cfg)
        twin = map_twin(grid, cfg.occupied_threshold) if cfg.recovery_twin_fraction > 0 else None
        # the centre of the half turn that takes a pose to its twin (None: no twin draws)
        self.twin_centre: tuple[float, float] | None = (
            (twin[0], twin[1]) if twin is not None and twin[2] >= cfg.twin_min_overlap else None)
        size = 1 << max(4, int(math.ceil(math.log2(2 * cfg.max_particles))))
        self._hash_keys = np.zeros(size, dtype=np.int64)
        self._hash_used = np.zeros(size, dtype=np.uint8)
        self._inv_bins = (1.0 / cfg.kld_bin_x, 1.0 / cfg.kld_bin_y, 1.0 / cfg.kld_bin_theta)
        self._table = np.zeros(0)
        self._table_slope = np.zeros(0)
        self._cluster_scratch = [_NO_SCRATCH]  # the clustering's dense bin array, grown on demand
        self._no_random = np.zeros(cfg.max_particles)  # the sampling loop's uniforms when none is random
        self._last_draw = 0  # particles the last sampling loop drew
        self._table_range_max = math.nan
        self._poses = np.zeros((0, 3))
        self._weights = np.zeros(0)
        self._reset_state()

    # --- set-up ---
    @staticmethod
    def _free_space_cells(grid: OccupancyGrid, cfg: AmclConfig) -> np.ndarray:
        free = grid.free_mask()
        if cfg.random_pose_clearance > 0:
            clearance = ndimage.distance_transform_edt(~grid.occupied_mask(cfg.occupied_threshold))
            roomy = free & (clearance * grid.info.resolution >= cfg.random_pose_clearance)
            if roomy.any():
                free = roomy
            else:
                _LOG.warning("no free cell has %.3f m of clearance; using all free cells",
                             cfg.random_pose_clearance)
        iy, ix = np.nonzero(free)
        return np.column_stack((ix, iy)).astype(np.int64)

    def _reset_state(self) -> None:
        self._odom_ref: Pose2D | None = None
        self._last_scan_update = -math.inf  # stamp of the last update's scan [s]
        self._updates_since_resample = 0
        self._injection_streak = 0  # resamplings in a row that injected random particles
        self._fruitless_streak = 0  # of those, in a row, after which the locked cluster kept the weight
        # the hypothesis the estimate is locked on (map pose), carried with odometry
        self._anchor: Pose2D | None = None
        self._anchor_outvoted = 0  # measurement updates in a row it held < half the weight
        self._anchor_support = 1.0
        self.update_count = 0
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.last_measurement_used = False
        self._stamp = 0.0
        self._est_poses = self._poses
        self._est_weights = self._weights
        self._estimate: PoseWithCovariance | None = None
        self._map_to_odom: tuple[PoseWithCovariance, Pose2D, Pose2D] | None = None

    def random_free_poses(self, count: int) -> np.ndarray:
        """(count, 3) poses drawn uniformly over free space (with clearance), yaw uniform [m, rad]."""
        if len(self._free_cells) == 0:
            raise ValueError("the map has no free cell to draw poses from")
        info = self.grid.info
        picks = self.rng.integers(0, len(self._free_cells), count)
        u = self.rng.random((count, 3))
        return _poses_in_cells(self._free_cells, picks, u, info.origin.x, info.origin.y, info.resolution)

    def initialize(self, pose: Pose2D, covariance: np.ndarray | None = None) -> None:
        """Spread max_particles over N(pose, covariance), the ``/initialpose`` semantics.

        covariance: 3 x 3 over (x, y, yaw) [m^2, m rad, rad^2], symmetric
        positive semi-definite; None is Nav2's default initial_cov
        (0.25 m^2, 0.25 m^2, 0.0685 rad^2). A zero covariance puts every
        particle on the pose.
        """
        if covariance is None:
            covariance = np.diag([0.25, 0.25, (math.pi / 12.0) ** 2])
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"covariance must be a finite 3 x 3 matrix (got shape {cov.shape})")
        if not np.allclose(cov, cov.T, atol=1e-12):
            raise ValueError("covariance must be symmetric")
        eigval, eigvec = np.linalg.eigh(cov)
        if eigval.min() < -1e-12 * max(1.0, eigval.max()):
            raise ValueError(f"covariance must be positive semi-definite (eigenvalues {eigval})")
        n = self.config.max_particles
        noise = self.rng.standard_normal((n, 3)) * np.sqrt(np.clip(eigval, 0.0, None))
        poses = noise @ eigvec.T + pose.as_array()
        poses[:, 2] = np.mod(poses[:, 2] + math.pi, 2.0 * math.pi) - math.pi
        self._poses = poses
        self._weights = np.full(n, 1.0 / n)
        self._reset_state()

    def initialize_global(self) -> None:
        """Spread global_particles uniformly over free space, any yaw (global localization)."""
        n = self.config.global_particles
        self._poses = self.random_free_poses(n)
        self._weights = np.full(n, 1.0 / n)
        self._reset_state()

    def initialize_from_cloud(self, poses: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Start from a given particle set: (N, 3) map poses [m, rad] and N weights (uniform if None).

        For a hand-over from another localizer (e.g. SLAM's last pose
        hypotheses) and for tests that need a particular cloud.
        """
        p = np.array(poses, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0 or not np.all(np.isfinite(p)):
            raise ValueError("poses must be a non-empty, finite (N, 3) array")
        w = np.full(len(p), 1.0) if weights is None else np.array(weights, dtype=np.float64).reshape(-1)
        if w.shape != (len(p),) or not np.all(np.isfinite(w)) or w.min() < 0 or w.sum() <= 0:
            raise ValueError("weights must be N finite, non-negative numbers with a positive sum")
        p[:, 2] = np.mod(p[:, 2] + math.pi, 2.0 * math.pi) - math.pi
        self._poses = p
        self._weights = w / w.sum()
        self._reset_state()

    @property
    def initialized(self) -> bool:
        """Whether a particle set exists."""
        return len(self._weights) > 0

    # --- the update ---
    def update(self, odom_pose: Pose2D, scan: LaserScan | None = None, force: bool = False) -> bool:
        """One filter step for the odometry pose (odom frame) and scan taken there.

        Runs only once the robot has moved update_min_d or turned update_min_a
        since the last update (or with ``force``, or on the first call, or
        with a scan update_max_interval after the last update, or
        recovery_update_interval after it while :attr:`recovering`): motion
        update with the odometry increment since then, measurement update
        when the scan has valid beams, resampling every resample_interval
        measurement updates. Returns whether it ran.
        """
        if not self.initialized:
            raise RuntimeError("initialize() or initialize_global() the filter before update()")
        cfg = self.config
        if self._odom_ref is not None:
            moved = math.hypot(odom_pose.x - self._odom_ref.x, odom_pose.y - self._odom_ref.y)
            turned = abs(wrap_angle(odom_pose.theta - self._odom_ref.theta))
            if not force and moved < cfg.update_min_d and turned < cfg.update_min_a \
                    and not self._timed_update_due(scan):
                return False
            increment = odometry_increment(self._odom_ref, odom_pose)
            self._poses = sample_odometry_motion(
                self._poses, increment, (cfg.alpha1, cfg.alpha2, cfg.alpha3, cfg.alpha4), self.rng
            )
            if self._anchor is not None:
                self._anchor = self._anchor.compose(odom_pose.relative_to(self._odom_ref))
        self._odom_ref = odom_pose
        self.update_count += 1
        self.last_measurement_used = False
        if scan is not None:
            self._stamp = scan.stamp
            self._last_scan_update = scan.stamp
            self.last_measurement_used = self._measurement_update(scan)
        self._est_poses = self._poses
        self._est_weights = self._weights
        self._estimate = None
        if self.last_measurement_used:
            self._track_anchor()
            self._updates_since_resample += 1
            if self._updates_since_resample >= cfg.resample_interval:
                self._resample()
                self._updates_since_resample = 0
        return True

    @property
    def recovering(self) -> bool:
        """Whether the estimate is not converged or random particles are being injected."""
        return self.random_particle_probability > 0.0 or not self.estimate.converged

    def _timed_update_due(self, scan: LaserScan | None) -> bool:
        """Whether ``scan`` should update the filter although the robot has not moved."""
        if scan is None:
            return False
        cfg = self.config
        # a small tolerance: scans every 0.1 s must pass an interval of 0.1 s
        since = scan.stamp - self._last_scan_update + 1e-6
        if since >= cfg.update_max_interval:
            return True
        return since >= cfg.recovery_update_interval and self.recovering

    def measurement_log_likelihood(self, poses: np.ndarray, scan: LaserScan) -> np.ndarray:
        """Log-likelihood of ``scan`` at each of the (N, 3) map poses, summed over the used beams [-]."""
        beams = select_beams(scan, self.config.max_beams)
        return self._log_likelihoods(np.ascontiguousarray(poses, dtype=np.float64), beams, scan.range_max)

    def _log_p_table(self, range_max: float) -> np.ndarray:
        if self._table_range_max != range_max:
            cfg = self.config
            d = np.linspace(0.0, self.field.max_distance, _TABLE_SIZE)
            self._table = beam_log_likelihood(d, cfg.z_hit, cfg.z_rand, cfg.sigma_hit, range_max)
            self._table_slope = self._table[1:] - self._table[:-1]
            self._table_range_max = range_max
        return self._table

    def _log_likelihoods(self, poses: np.ndarray, beams: np.ndarray, range_max: float) -> np.ndarray:
        return self._beam_log_likelihoods(poses, np.ascontiguousarray(beams[:, 0]), np.ascontiguousarray(beams[:, 1]),
                                          range_max)

    def _beam_log_likelihoods(self, poses: np.ndarray, beam_x: np.ndarray, beam_y: np.ndarray,
                              range_max: float) -> np.ndarray:
        out = np.empty(len(poses))
        info = self.field.info
        table = self._log_p_table(range_max)
        height, width = self.field.values.shape
        _log_likelihoods(
            poses, beam_x, beam_y, self.field.cell_terms, height, width, info.origin.x, info.origin.y, 1.0 / info.resolution,
            self.field.max_distance, table, self._table_slope,
            (_TABLE_SIZE - 1) / self.field.max_distance, out,
        )
        return out

    def _measurement_update(self, scan: LaserScan) -> bool:
        beam_x, beam_y = _beam_end_points(scan, self.config.max_beams)
        if len(beam_x) == 0:
            return False
        log_lik = self._beam_log_likelihoods(self._poses, beam_x, beam_y, scan.range_max)
        with np.errstate(divide="ignore"):
            log_prior = np.log(self._weights)
        weights = _tempered_weights(log_prior, log_lik, self.config.min_effective_fraction)
        if weights is None:
            _LOG.warning("measurement update gave no finite weight; keeping the previous weights")
            return False
        # Recovery statistic: the per-beam geometric-mean likelihood, averaged
        # over the prior weights. Unlike Nav2's raw product it neither
        # underflows nor depends on how many beams or particles were used.
        w_avg = float(self._weights @ np.exp(log_lik / len(beam_x)))
        cfg = self.config
        if cfg.recovery_enabled:
            self.w_slow = w_avg if self.w_slow == 0.0 else self.w_slow + cfg.recovery_alpha_slow * (w_avg - self.w_slow)
            self.w_fast = w_avg if self.w_fast == 0.0 else self.w_fast + cfg.recovery_alpha_fast * (w_avg - self.w_fast)
        self._weights = weights
        return True

    @property
    def random_particle_probability(self) -> float:
        """Share of the next resampled set drawn at random, ``max(0, 1 - w_fast / w_slow)`` [-]."""
        if not self.config.recovery_enabled or self.w_slow <= 0.0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)

    def _recovery_poses(self, count: int) -> np.ndarray:
        """(count, 3) random particles: uniform over free space, some near the estimate, some near
        its twin (see AmclConfig)."""
        cfg = self.config
        # a fresh drop of the fit, or the cluster the estimate is on losing
        # weight: the robot may have slipped and be close by
        losing = self._anchor is not None and self._anchor_support < cfg.convergence_weight
        fresh = self._injection_streak <= cfg.recovery_local_updates
        if cfg.recovery_local_fraction <= 0 or not (fresh or losing):
            poses = self.random_free_poses(count)
        else:
            u = self.rng.random(count)
            n_local = int(np.count_nonzero(u < cfg.recovery_local_fraction))
            far = self.random_free_poses(count - n_local)
            centre = self._recovery_centre()
            z = self.rng.standard_normal((n_local, 3))
            poses = _mixed_poses(u, cfg.recovery_local_fraction, far, z, centre.x, centre.y, centre.theta,
                                 cfg.recovery_local_sigma_xy, cfg.recovery_local_sigma_theta)
        # past the local draws' first second, and a fit that has collapsed, not one lowered by hidden walls
        collapsed = (self.twin_centre is not None and not fresh
                     and self.random_particle_probability >= cfg.recovery_twin_min_drop)
        n_twin = int(count * cfg.recovery_twin_fraction) if collapsed else 0
        if n_twin:  # the first n_twin of these independent draws, around the twin instead
            centre = self._recovery_centre()
            cx, cy = self.twin_centre
            z = self.rng.standard_normal((n_twin, 3))
            poses[:n_twin] = _mixed_poses(np.zeros(n_twin), 1.0, poses[:0], z, 2.0 * cx - centre.x,
                                          2.0 * cy - centre.y, centre.theta + math.pi,
                                          cfg.recovery_local_sigma_xy, cfg.recovery_local_sigma_theta)
        return poses

    def _recovery_centre(self) -> Pose2D:
        """The pose the local and twin draws are about: the locked-on cluster (its weighted mean, no
        clustering needed), else the estimate."""
        return self._anchor if self._anchor is not None else self.estimate.pose

    def _resample(self) -> None:
        cfg = self.config
        w_diff = self.random_particle_probability
        self._injection_streak = self._injection_streak + 1 if w_diff > 0 else 0
        kept = w_diff > 0 and self._anchor is not None and self._anchor_support >= cfg.convergence_weight
        self._fruitless_streak = self._fruitless_streak + 1 if kept else 0
        max_n = cfg.max_particles
        if cfg.recovery_fruitless_updates and self._fruitless_streak > cfg.recovery_fruitless_updates:
            max_n = min(max_n, max(cfg.min_particles, cfg.recovery_fruitless_particles))
        # The stream: max_particles uniforms choosing random particles, the random particles' draws,
        # max_particles uniforms picking particles, one offset. The sampling loop reads at most max_n of
        # either, and none of the first when no random particle is due: the numbers it cannot read are
        # skipped (the stream advanced past them), the picks drawn as far as the loop gets.
        total = cfg.max_particles
        buffer = _uint32_buffer(self.rng)
        if w_diff > 0:
            u_random = self.rng.random(max_n)
            _skip_doubles(self.rng, total - max_n, buffer)
            _put_back(self.rng, buffer)  # the random particles' draws may use it
            n_random_max = int(np.count_nonzero(u_random < w_diff))
            random_poses = self._recovery_poses(n_random_max) if n_random_max else np.zeros((1, 3))
            buffer = _uint32_buffer(self.rng)
        else:
            _skip_doubles(self.rng, total, buffer)
            u_random = self._no_random  # zeros: never below w_diff = 0
            random_poses = np.zeros((1, 3))
        cdf = _normalised_cdf(self._weights)
        u_pick = self.rng.random(min(max_n, max(2 * cfg.min_particles, 2 * self._last_draw)))
        while True:
            n, n_random, complete = _kld_draw(
                cdf, self._poses, u_pick, u_random, w_diff, random_poses, *self._inv_bins,
                cfg.min_particles, max_n, cfg.pf_err, cfg.pf_z,
                self._hash_keys, self._hash_used,
            )
            if complete:
                break
            u_pick = np.concatenate((u_pick, self.rng.random(max_n - len(u_pick))))
        _skip_doubles(self.rng, total - len(u_pick), buffer)
        _put_back(self.rng, buffer)
        self._last_draw = n
        n_kept = n - n_random
        u0 = float(self.rng.random()) if n_kept else 0.0
        self._poses = _resampled_poses(self._poses, cdf, n_kept, u0, random_poses, n_random)
        self._weights = np.full(n, 1.0 / n)

    # --- outputs ---
    @property
    def particle_count(self) -> int:
        """Current number of particles [-]."""
        return len(self._weights)

    @property
    def particles(self) -> ParticleCloud:
        """A copy of the current particle set (after any resampling)."""
        return ParticleCloud(self._poses.copy(), self._weights.copy())

    def _track_anchor(self) -> None:
        """After a measurement: follow the locked-on hypothesis, release or acquire it.

        The lock follows the weighted mean of the particles around it while
        they hold half the weight; it is released once they have held less
        for cluster_switch_updates measurements in a row (at once with 1), or
        when none is left, and then taken on the heaviest cluster if that
        holds half the weight. Cheap (one pass over the particles) while
        locked; the clusters are only computed to acquire a lock.
        """
        cfg = self.config
        poses, weights = self._est_poses, self._est_weights
        if self._anchor is not None:
            a = self._anchor
            total, inside, sx, sy, ss, sc = _window_moments(
                poses, weights, a.x, a.y, a.theta,
                2.0 * cfg.kld_bin_x, 2.0 * cfg.kld_bin_y, 2.0 * cfg.kld_bin_theta)
            support = inside / total
            self._anchor_support = support
            if support >= 0.5:  # follow the cluster's measured position
                self._anchor = Pose2D(sx / inside, sy / inside, math.atan2(ss, sc))
                self._anchor_outvoted = 0
                return
            self._anchor_outvoted += 1
            if support > 0.0 and self._anchor_outvoted < cfg.cluster_switch_updates:
                return  # held: the estimate stays on this cluster
            self._anchor = None
        est = self.estimate  # the heaviest cluster, nothing being held
        self._anchor = est.pose if est.cluster_weight >= 0.5 else None
        self._anchor_support = est.cluster_weight
        self._anchor_outvoted = 0

    @property
    def estimate(self) -> PoseWithCovariance:
        """Pose and covariance of a cluster of the last weighted set (``/amcl_pose``).

        The cluster the filter is locked on (the one around its previous
        estimate, carried with odometry), which is the heaviest unless it has
        held less than half the weight for fewer than cluster_switch_updates
        measurement updates in a row (see :class:`AmclConfig`); the heaviest
        cluster when it is locked on none. Taken from the particles as weighted by the
        last measurement, before resampling and random-particle injection.
        """
        if not self.initialized:
            raise RuntimeError("the filter is not initialized")
        if self._estimate is None:
            cfg = self.config
            poses, weights = self._est_poses, self._est_weights
            bins = (cfg.kld_bin_x, cfg.kld_bin_y, cfg.kld_bin_theta)
            labels, cluster_weight = _particle_clusters(poses, weights, bins, self._cluster_scratch)
            if len(cluster_weight) == 1 and poses.flags.c_contiguous and weights.flags.c_contiguous \
                    and poses.dtype == np.float64 and weights.dtype == np.float64:
                # one cluster: its members are the whole set, with the same layout as a copy
                members_poses, members_weights = poses, weights
            else:
                chosen = int(np.argmax(cluster_weight))
                if self._anchor is not None:
                    a = self._anchor
                    chosen = int(_anchor_cluster(poses, weights, labels, len(cluster_weight), chosen,
                                                 a.x, a.y, a.theta, 2.0 * cfg.kld_bin_x, 2.0 * cfg.kld_bin_y,
                                                 2.0 * cfg.kld_bin_theta))
                members_poses, members_weights = _cluster_members(poses, weights, labels, chosen)
            share = float(members_weights.sum() / weights.sum())
            pose, cov = _weighted_pose_stats(members_poses, members_weights)
            converged = bool(
                share >= cfg.convergence_weight
                and math.sqrt(max(cov[0, 0], cov[1, 1])) <= cfg.convergence_xy
                and math.sqrt(cov[2, 2]) <= cfg.convergence_theta
            )
            self._estimate = PoseWithCovariance(pose, cov, converged, share, self._stamp)
        return self._estimate

    @property
    def converged(self) -> bool:
        """The estimate's convergence flag."""
        return self.estimate.converged

    @property
    def map_to_odom(self) -> Pose2D:
        """The map -> odom correction (the transform AMCL broadcasts) [m, rad]."""
        if self._odom_ref is None:
            return Pose2D()
        est = self.estimate
        cached = self._map_to_odom
        # computed once per estimate and odometry reference (both replaced, never changed, by an update)
        if cached is None or cached[0] is not est or cached[1] is not self._odom_ref:
            cached = self._map_to_odom = (est, self._odom_ref, est.pose.compose(self._odom_ref.inverse()))
        return cached[2]

    def pose_in_map(self, odom_pose: Pose2D) -> Pose2D:
        """The robot's map pose for an odometry pose, through :attr:`map_to_odom` [m, rad].

        Between filter updates this carries the estimate forward with odometry.
        """
        if self._odom_ref is None:
            return self.estimate.pose
        return self.map_to_odom.compose(odom_pose)
