"""The particle-filter localizer: motion and measurement models, resampling, the filter on the table."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from benchmarks.support.table_sim import LidarModel, scripted_tour
from eurobot_gym.table_map import table_occupancy_grid
from nav_core.config import ConfigError, from_mapping
from nav_core.geometry import Pose2D, angle_diff
from nav_core.grid import OCCUPIED, MapMetaData, OccupancyGrid
from nav_core.laser import LaserScan
from nav_core.localization import (
    IN_PLACE_TRANSLATION,
    AmclConfig,
    ParticleFilter,
    SignedDistanceField,
    beam_log_likelihood,
    kld_sample_limit,
    low_variance_resample,
    map_twin,
    odometry_increment,
    sample_odometry_motion,
    select_beams,
)


@pytest.fixture(scope="module")
def grid():
    # 1 cm cells with a margin: every wall face lies on a cell edge
    return table_occupancy_grid(0.01, margin=0.05)


@pytest.fixture(scope="module")
def tour():
    return scripted_tour(np.random.default_rng(11), duration=12.0)


def _rng(seed=0):
    return np.random.default_rng(seed)


# --- motion model ------------------------------------------------------------


def _analytic_moments(pose, inc, alphas):
    """Mean and variance of x, y, theta after one sampled step (Gaussian moment identities)."""
    a1, a2, a3, a4 = alphas
    v1 = a1 * inc.rot1_noise**2 + a2 * inc.trans**2
    vt = a3 * inc.trans**2 + a4 * (inc.rot1_noise**2 + inc.rot2_noise**2)
    v2 = a1 * inc.rot2_noise**2 + a2 * inc.trans**2
    phi = pose.theta + inc.rot1
    t2 = inc.trans**2 + vt  # E[(trans + e)^2]
    ec, e2 = math.exp(-v1 / 2), math.exp(-2 * v1)  # E[cos(e)] and E[cos(2e)] for e ~ N(0, v1)
    mean = np.array([pose.x + inc.trans * math.cos(phi) * ec, pose.y + inc.trans * math.sin(phi) * ec,
                     pose.theta + inc.rot1 + inc.rot2])
    var = np.array([
        t2 * (1 + math.cos(2 * phi) * e2) / 2 - (inc.trans * math.cos(phi) * ec) ** 2,
        t2 * (1 - math.cos(2 * phi) * e2) / 2 - (inc.trans * math.sin(phi) * ec) ** 2,
        v1 + v2,
    ])
    return mean, var


@settings(max_examples=15, deadline=None)
@given(
    st.floats(0.01, 0.3), st.floats(-math.pi, math.pi), st.floats(-1.0, 1.0), st.floats(-0.8, 0.8),
    st.tuples(*[st.floats(0.0, 0.3)] * 4),
)
def test_motion_model_mean_and_spread_match_the_analytic_values(trans, direction, turn, theta0, alphas):
    start = Pose2D(0.3, -0.2, theta0)
    odom_to = Pose2D(start.x + trans * math.cos(theta0 + direction), start.y + trans * math.sin(theta0 + direction),
                     theta0 + turn)
    inc = odometry_increment(start, odom_to)
    n = 100_000
    poses = np.tile(start.as_array(), (n, 1))
    out = sample_odometry_motion(poses, inc, alphas, _rng(1))
    mean, var = _analytic_moments(start, inc, alphas)
    # yaw is wrapped; compare the unwrapped deviation from the expected mean
    dtheta = np.mod(out[:, 2] - mean[2] + math.pi, 2 * math.pi) - math.pi
    for k, sample in enumerate((out[:, 0], out[:, 1])):
        se = math.sqrt(max(var[k], 0.0) / n) + 1e-12
        assert abs(sample.mean() - mean[k]) < 6 * se + 1e-9
        assert sample.var() == pytest.approx(var[k], rel=0.05, abs=1e-12)
    assert abs(dtheta.mean()) < 6 * math.sqrt(max(var[2], 0.0) / n) + 1e-9
    assert dtheta.var() == pytest.approx(var[2], rel=0.05, abs=1e-12)


def test_noise_free_motion_is_the_odometry_transform():
    odom_from, odom_to = Pose2D(1.0, 0.5, 0.4), Pose2D(1.2, 0.6, 1.1)
    particles = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, -2.5], [1.5, 1.5, 3.1]])
    out = sample_odometry_motion(particles, odometry_increment(odom_from, odom_to), (0, 0, 0, 0), _rng())
    delta = odom_to.relative_to(odom_from)
    for p, q in zip(particles, out):
        expected = Pose2D.from_array(p).compose(delta)
        assert q[0] == pytest.approx(expected.x, abs=1e-12)
        assert q[1] == pytest.approx(expected.y, abs=1e-12)
        assert angle_diff(q[2], expected.theta) == pytest.approx(0.0, abs=1e-12)


def test_in_place_rotation_puts_the_whole_turn_in_rot2():
    # 1 mm of encoder noise in a random direction is not a heading to turn to
    inc = odometry_increment(Pose2D(0.0, 0.0, 0.0), Pose2D(-0.0007, 0.0007, 0.8))
    assert inc.trans < IN_PLACE_TRANSLATION
    assert inc.rot1 == 0.0
    assert inc.rot2 == pytest.approx(0.8)


def test_in_place_rotation_spreads_yaw_by_alpha1_and_position_by_alpha4():
    inc = odometry_increment(Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 1.0))
    out = sample_odometry_motion(np.zeros((200_000, 3)), inc, (0.04, 0.0, 0.0, 0.01), _rng(2))
    assert out[:, 2].mean() == pytest.approx(1.0, abs=1e-3)
    assert out[:, 2].std() == pytest.approx(math.sqrt(0.04) * 1.0, rel=0.02)
    # the translation noise moves the particle along its heading (rot1 = 0 plus rot1 noise = 0)
    assert out[:, 0].std() == pytest.approx(math.sqrt(0.01) * 1.0, rel=0.02)
    assert np.abs(out[:, 1]).max() == 0.0


def test_reversing_is_not_treated_as_a_half_turn():
    inc = odometry_increment(Pose2D(1.0, 1.0, 0.0), Pose2D(0.9, 1.0, 0.0))
    assert abs(inc.rot1) == pytest.approx(math.pi)
    assert inc.rot1_noise == pytest.approx(0.0, abs=1e-12)
    out = sample_odometry_motion(np.array([[1.0, 1.0, 0.0]] * 50_000), inc, (0.1, 0.0, 0.0, 0.0), _rng(3))
    assert out[:, 2].std() < 1e-9  # no rotation noise from a straight reverse
    assert out[:, 0].mean() == pytest.approx(0.9)


# --- measurement model ---------------------------------------------------------


def test_signed_distance_is_zero_on_a_wall_face_and_negative_inside():
    grid = OccupancyGrid(MapMetaData(0.1, 10, 3))
    grid.data[:, :5] = OCCUPIED  # the wall's face is the line x = 0.5
    field = SignedDistanceField(grid, max_distance=0.3)
    np.testing.assert_allclose(field.values[1], [-0.3, -0.3, -0.25, -0.15, -0.05, 0.05, 0.15, 0.25, 0.3, 0.3])
    pts = np.array([[0.5, 0.15], [0.53, 0.15], [0.47, 0.15], [0.72, 0.12], [2.0, 0.15], [0.5, 0.29]])
    # x = 0.72 interpolates 0.15 and 0.25; (0.5, 0.29) is in the last half cell: off the sampled field
    np.testing.assert_allclose(field.distance_at(pts), [0.0, 0.03, 0.03, 0.22, 0.3, 0.3], atol=1e-12)


def _table_scan(pose, n_beams=360, seed=5):
    return LidarModel(n_beams=n_beams, sigma=0.0).scan(pose, _rng(seed))


def _reference_log_likelihood(pf, poses, scan):
    """Independent: scipy's bilinear map_coordinates on the signed field, then the beam formula."""
    beams = select_beams(scan, pf.config.max_beams)
    info, field = pf.field.info, pf.field
    out = []
    for x, y, t in poses:
        c, s = math.cos(t), math.sin(t)
        px = x + c * beams[:, 0] - s * beams[:, 1]
        py = y + s * beams[:, 0] + c * beams[:, 1]
        gx = (px - info.origin.x) / info.resolution - 0.5
        gy = (py - info.origin.y) / info.resolution - 0.5
        h, w = field.values.shape
        inside = (gx >= 0) & (gy >= 0) & (gx < w - 1) & (gy < h - 1)
        d = np.abs(ndimage.map_coordinates(field.values, [gy, gx], order=1, mode="nearest"))
        d = np.where(inside, np.minimum(d, field.max_distance), field.max_distance)
        cfg = pf.config
        out.append(beam_log_likelihood(d, cfg.z_hit, cfg.z_rand, cfg.sigma_hit, scan.range_max).sum())
    return np.array(out)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.2, 2.8), st.floats(0.2, 1.3), st.floats(-math.pi, math.pi),
       st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.2, 0.2))
def test_log_likelihood_kernel_matches_an_independent_numpy_reference(grid, x, y, t, dx, dy, dt):
    pf = ParticleFilter(grid, AmclConfig(), _rng())
    scan = _table_scan(Pose2D(x, y, t))
    poses = np.array([[x, y, t], [x + dx, y + dy, t + dt], [x - 5.0, y, t]])
    got = pf.measurement_log_likelihood(poses, scan)
    np.testing.assert_allclose(got, _reference_log_likelihood(pf, poses, scan), atol=2e-3)


def test_the_true_pose_is_more_likely_than_displaced_ones(grid):
    pf = ParticleFilter(grid, AmclConfig(), _rng())
    true = Pose2D(1.2, 0.7, 0.4)
    scan = LidarModel().scan(true, _rng(9))
    offsets = [(0, 0, 0), (0.02, 0, 0), (0, -0.02, 0), (0, 0, 0.02), (0.1, 0.1, 0.1)]
    ll = pf.measurement_log_likelihood(np.array([[true.x + a, true.y + b, true.theta + c] for a, b, c in offsets]),
                                       scan)
    assert np.argmax(ll) == 0
    assert ll[-1] < ll[1]


def test_select_beams_keeps_valid_beams_evenly_spread():
    ranges = np.full(100, 1.0)
    ranges[::2] = np.nan
    beams = select_beams(LaserScan(0.0, 2 * math.pi / 100, ranges), 10)
    assert beams.shape == (10, 2)
    np.testing.assert_allclose(np.hypot(beams[:, 0], beams[:, 1]), 1.0)
    assert len(select_beams(LaserScan(0.0, 0.1, ranges[:7]), 60)) == 3


INVALID_SCANS = {
    "empty": [],
    "all_nan": [np.nan] * 360,
    "all_max_range": [3.5] * 360,
    "all_inf": [np.inf] * 360,
    "below_min_or_negative": [0.01] * 180 + [-1.0] * 180,
}


@pytest.mark.parametrize("name", sorted(INVALID_SCANS))
def test_invalid_scans_skip_the_measurement_and_never_give_nan(grid, name):
    pf = ParticleFilter(grid, AmclConfig(min_particles=100, max_particles=400), _rng())
    pf.initialize(Pose2D(1.0, 1.0, 0.0), np.diag([0.01, 0.01, 0.01]))
    before = pf.particles.weights.copy()
    scan = LaserScan(-math.pi, 2 * math.pi / 360, INVALID_SCANS[name], range_max=3.5)
    for k in range(5):
        assert pf.update(Pose2D(0.05 * k, 0.0, 0.0), scan)
        assert not pf.last_measurement_used
        cloud = pf.particles
        assert np.all(np.isfinite(cloud.poses)) and np.all(np.isfinite(cloud.weights))
        assert cloud.weights.sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(pf.particles.weights, before)  # never reweighted nor resampled
    est = pf.estimate
    assert np.all(np.isfinite(est.pose.as_array())) and np.all(np.isfinite(est.covariance))
    assert np.all(pf.measurement_log_likelihood(pf.particles.poses, scan) == 0.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(3.5), st.just(0.0)),
                min_size=0, max_size=80))
def test_arbitrary_readings_never_give_nan_weights(grid, ranges):
    pf = ParticleFilter(grid, AmclConfig(min_particles=20, max_particles=100), _rng())
    pf.initialize(Pose2D(1.5, 0.8, 0.0), np.diag([0.01, 0.01, 0.01]))
    for k in range(2):
        pf.update(Pose2D(0.05 * k, 0.0, 0.0), LaserScan(-math.pi, 0.08, ranges, range_max=3.5))
    cloud = pf.particles
    assert np.all(np.isfinite(cloud.weights)) and cloud.weights.sum() == pytest.approx(1.0)
    assert np.all(np.isfinite(pf.estimate.covariance))


# --- resampling ----------------------------------------------------------------


def test_kld_limit_hand_computed_values():
    # k = 2: (1 / 0.1) * (1 - 2/9 + sqrt(2/9) * 0.99)^3 = 19.27... -> 20
    assert kld_sample_limit(2, 0.05, 0.99, 1, 10_000) == 20
    assert kld_sample_limit(1, 0.05, 0.99, 7, 10_000) == 7  # one bin needs only the minimum
    assert kld_sample_limit(2, 0.05, 0.99, 50, 10_000) == 50
    assert kld_sample_limit(10_000, 0.05, 0.99, 1, 3000) == 3000
    limits = [kld_sample_limit(k, 0.05, 0.99, 1, 10**9) for k in range(2, 300)]
    assert all(a <= b for a, b in zip(limits, limits[1:]))


def test_low_variance_resampling_reproduces_the_weights():
    w = np.array([0.1, 0.0, 0.6, 0.3])
    idx = low_variance_resample(w, 10, 0.5)
    np.testing.assert_array_equal(np.bincount(idx, minlength=4), [1, 0, 6, 3])


def test_kld_particle_count_stays_within_bounds_and_adapts(grid, tour):
    cfg = AmclConfig(min_particles=150, max_particles=1500)
    pf = ParticleFilter(grid, cfg, _rng(4))
    pf.initialize_global()
    counts = []
    for s in tour[:60]:
        pf.update(s.odom_pose, s.scan)
        counts.append(pf.particle_count)
    assert all(cfg.min_particles <= c <= cfg.max_particles for c in counts)
    assert counts[0] == cfg.max_particles  # a cloud over the whole table fills every bin
    assert counts[-1] == cfg.min_particles  # a converged cloud needs only the minimum


# --- the filter on the table -----------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_from_a_30_cm_20_degree_initial_error(grid, tour, seed):
    rng = _rng(seed)
    true = tour[0].true_pose
    bearing = rng.uniform(-math.pi, math.pi)
    guess = Pose2D(true.x + 0.3 * math.cos(bearing), true.y + 0.3 * math.sin(bearing),
                   true.theta + math.radians(20) * rng.choice([-1, 1]))
    pf = ParticleFilter(grid, AmclConfig(), rng)
    pf.initialize(guess, np.diag([0.3**2, 0.3**2, math.radians(20) ** 2]))
    assert not pf.converged
    for s in tour[:50]:
        pf.update(s.odom_pose, s.scan)
    s = tour[49]
    est = pf.pose_in_map(s.odom_pose)
    assert est.distance_to(s.true_pose) < 0.02
    assert abs(angle_diff(est.theta, s.true_pose.theta)) < math.radians(1.0)
    assert pf.converged
    assert np.all(np.linalg.eigvalsh(pf.estimate.covariance) >= -1e-15)


def test_tracks_the_tour_to_a_centimetre(grid, tour):
    pf = ParticleFilter(grid, AmclConfig(), _rng(3))
    pf.initialize(tour[0].true_pose, np.diag([1e-4, 1e-4, 1e-3]))
    errors = []
    for s in tour:
        pf.update(s.odom_pose, s.scan)
        errors.append(pf.pose_in_map(s.odom_pose).distance_to(s.true_pose))
        assert pf.particle_count == pf.config.min_particles or s.t < 0.5
    assert math.sqrt(np.mean(np.square(errors))) < 0.01
    # odometry alone drifts by more than the filter's error
    assert tour[-1].odom_pose.distance_to(tour[-1].true_pose) > 3 * errors[-1]


@pytest.mark.parametrize("start", [None, Pose2D(0.4, 0.4, 1.0), Pose2D(2.5, 1.2, -2.0)])
def test_global_initialization_finds_the_robot(grid, start):
    tour = scripted_tour(_rng(12), duration=8.0, start=start)
    pf = ParticleFilter(grid, AmclConfig(), _rng(5))
    pf.initialize_global()
    cloud = pf.particles
    assert len(cloud) == pf.config.global_particles
    # every particle is on a free cell, at least random_pose_clearance from obstacles
    cells = grid.info.world_to_grid_array(cloud.poses[:, :2])
    assert np.all(grid.data[cells[:, 1], cells[:, 0]] == 0)
    clearance = ndimage.distance_transform_edt(grid.data == 0) * grid.info.resolution
    assert clearance[cells[:, 1], cells[:, 0]].min() >= pf.config.random_pose_clearance
    assert cloud.poses[:, 2].min() < -3.1 and cloud.poses[:, 2].max() > 3.1
    assert not pf.converged
    for s in tour:
        pf.update(s.odom_pose, s.scan)
        assert pf.particle_count <= pf.config.max_particles
    s = tour[-1]
    assert pf.pose_in_map(s.odom_pose).distance_to(s.true_pose) < 0.02
    assert pf.converged


def test_recovers_from_a_kidnapping(grid):
    target = Pose2D(2.2, 0.6, 2.0)
    samples = scripted_tour(_rng(8), duration=9.0, kidnap=(3.0, target))
    pf = ParticleFilter(grid, AmclConfig(), _rng(8))
    pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-3]))
    worst_w_diff = 0.0
    for s in samples:
        pf.update(s.odom_pose, s.scan)
        worst_w_diff = max(worst_w_diff, pf.random_particle_probability)
        if s.t == pytest.approx(3.5):
            assert pf.pose_in_map(s.odom_pose).distance_to(s.true_pose) > 0.3  # still lost
    assert worst_w_diff > 0.3  # the fast average fell well below the slow one
    assert pf.pose_in_map(samples[-1].odom_pose).distance_to(samples[-1].true_pose) < 0.03


def _stationary_kidnap(grid, cfg, seed=1, here=Pose2D(2.2, 0.6, 2.0), there=Pose2D(1.7, 0.95, 0.4), scans=50):
    """Converge standing at ``here``, get carried to ``there``, stand there: scans until < 5 cm (None: not
    within ``scans``)."""
    rng = _rng(seed)
    lidar = LidarModel()
    odom = Pose2D(0.3, -0.1, 0.7)  # the wheels never turn
    pf = ParticleFilter(grid, cfg, rng)
    pf.initialize(here, np.diag([1e-4, 1e-4, 1e-3]))
    t = 0.0
    for _ in range(20):
        pf.update(odom, lidar.scan(here, rng, stamp=t))
        t += 0.1
    assert pf.pose_in_map(odom).distance_to(here) < 0.01
    for k in range(scans):
        pf.update(odom, lidar.scan(there, rng, stamp=t))
        t += 0.1
        if pf.pose_in_map(odom).distance_to(there) < 0.05:
            return k + 1
    return None


def test_a_robot_kidnapped_while_standing_still_relocalizes(grid):
    # timed updates notice the drop of the fit (update_max_interval), then every
    # scan is used while recovering (recovery_update_interval)
    scans = _stationary_kidnap(grid, AmclConfig())
    assert scans is not None and scans <= 20
    # AMCL's distance/angle gate alone: the filter never runs again
    assert _stationary_kidnap(grid, AmclConfig(update_max_interval=math.inf, recovery_update_interval=math.inf)) is None


def test_follows_a_sideways_push_instead_of_jumping_to_the_symmetric_pose(grid):
    # a crate or the opponent shoves the robot 8 cm sideways, unseen by odometry;
    # with uniform random particles only (recovery_local_fraction=0) the estimate
    # jumped to the table's 180-degree twin pose, 2.7 m away, for over a second
    before = scripted_tour(_rng(1), duration=3.0)[-1].true_pose
    pushed = Pose2D(before.x - 0.08 * math.sin(before.theta), before.y + 0.08 * math.cos(before.theta), before.theta)
    samples = scripted_tour(_rng(1), duration=6.0, kidnap=(3.0, pushed))
    pf = ParticleFilter(grid, AmclConfig(), _rng(1))
    pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-3]))
    for s in samples:
        pf.update(s.odom_pose, s.scan)
        err = pf.pose_in_map(s.odom_pose).distance_to(s.true_pose)
        assert err < 0.1  # never more than the push itself
        if s.t >= 4.0:
            assert err < 0.02  # caught up within a second


def test_map_twin_finds_the_centre_of_a_half_turn_symmetry():
    # a 2 x 1 m room (cells of 2 cm) with a block and its half-turn copy: the twin is the room's
    # centre and every surface cell has one; a block without a copy lowers the overlap
    info = MapMetaData(0.02, 110, 60, Pose2D(-0.1, -0.1))

    def room(*blocks):
        g = OccupancyGrid(info)
        g.data[:] = 0
        for x0, y0, x1, y1 in ((-0.1, -0.1, 2.1, 0.0), (-0.1, 1.0, 2.1, 1.1), (-0.1, -0.1, 0.0, 1.1),
                               (2.0, -0.1, 2.1, 1.1)) + blocks:
            g.fill_rectangle(x0, y0, x1, y1, OCCUPIED)
        return g

    cx, cy, overlap = map_twin(room((0.3, 0.2, 0.5, 0.3), (1.5, 0.7, 1.7, 0.8)))
    assert (cx, cy) == pytest.approx((1.0, 0.5), abs=1e-9) and overlap == pytest.approx(1.0)
    *_, lopsided = map_twin(room((0.3, 0.2, 0.5, 0.3), (1.5, 0.7, 1.7, 0.8), (0.9, 0.0, 1.1, 0.4)))
    assert 0.5 < lopsided < 0.95
    # the table: walls and structures that turn into each other about (1.5, 0.77) m
    tx, ty, table = map_twin(table_occupancy_grid(0.02, margin=0.1))
    assert (tx, ty) == pytest.approx((1.5, 0.77), abs=0.011) and 0.55 < table < 0.7
    assert ParticleFilter(table_occupancy_grid(0.02, margin=0.1), AmclConfig(), _rng()).twin_centre == \
        pytest.approx((tx, ty))
    cfg = AmclConfig(twin_min_overlap=0.9)
    assert ParticleFilter(table_occupancy_grid(0.02, margin=0.1), cfg, _rng()).twin_centre is None


def _carried_to_the_twin(grid, cfg, seed=2):
    """Converge standing at one pose, get carried near its half-turn twin (the wheels never turn),
    stand there: scans until the estimate is within 5 cm (None: not within 60)."""
    cx, cy, _ = map_twin(grid, cfg.occupied_threshold)
    here = Pose2D(1.25, 1.0, 1.4)
    there = Pose2D(2 * cx - here.x + 0.08, 2 * cy - here.y - 0.05, here.theta - math.pi + 0.2)
    return _stationary_kidnap(grid, cfg, seed, here, there, scans=60)


def test_a_robot_carried_near_the_twin_of_its_pose_relocalizes(grid):
    # carried close to the table's half-turn twin of where it stood, the robot's scan fits
    # about as well at that twin of its new pose, where the local draws land: the filter locks on
    # it. Once the local draws' first second is over, the twin draws (recovery_twin_fraction)
    # test the true pose; uniform draws alone do not land close enough to it in 6 s
    for seed in (0, 1, 3, 7):
        assert _carried_to_the_twin(grid, AmclConfig(), seed) <= AmclConfig().recovery_local_updates + 5
        assert _carried_to_the_twin(grid, AmclConfig(recovery_twin_fraction=0.0), seed) is None


def test_the_estimate_stays_on_its_cluster_for_cluster_switch_updates(grid):
    # two clusters, at A and B; scans from A, then from B. No resampling, no
    # random particles: the weights only follow the scans.
    lidar = LidarModel()
    a, b = Pose2D(2.2, 0.6, 2.0), Pose2D(1.7, 0.95, 0.4)

    def reported(switch_updates):
        rng = _rng(0)
        cfg = AmclConfig(recovery_alpha_slow=0.0, recovery_alpha_fast=0.0, min_effective_fraction=0.0,
                         resample_interval=1000, cluster_switch_updates=switch_updates)
        pf = ParticleFilter(grid, cfg, rng)
        pf.initialize_from_cloud(np.vstack([np.tile(a.as_array(), (50, 1)), np.tile(b.as_array(), (50, 1))]))
        out = []
        for k, pose in enumerate([a, b, b, b, b, b]):
            pf.update(Pose2D(), lidar.scan(pose, rng, stamp=0.1 * k), force=True)
            at_b = pf.particles.weights[50:].sum()
            out.append(("B" if pf.estimate.pose.distance_to(b) < 1e-9 else "A", bool(at_b > 0.5)))
        return out

    plain = reported(1)
    first_b = next(k for k, (_, b_heavier) in enumerate(plain) if b_heavier)
    assert [est for est, _ in plain] == ["A"] * first_b + ["B"] * (6 - first_b)  # always the heaviest
    held = reported(3)
    assert [b_heavier for _, b_heavier in held] == [b_heavier for _, b_heavier in plain]
    # B is heavier from first_b on, but is reported only at the third such update
    assert [est for est, _ in held] == ["A"] * (first_b + 2) + ["B"] * (4 - first_b)


def test_fruitless_injection_is_held_to_recovery_fruitless_particles(grid):
    # from t = 2 s a crate pushed in front of the robot hides a quarter of the scan: the fit
    # drops and random particles are injected, but the tracked cluster keeps the weight
    samples = scripted_tour(_rng(3), duration=9.0)

    def run(cfg):
        pf = ParticleFilter(grid, cfg, _rng(3))
        pf.initialize(samples[0].true_pose, np.diag([1e-4, 1e-4, 1e-3]))
        rows = []
        for s in samples:
            scan = s.scan
            if s.t >= 2.0:
                ranges = scan.ranges.copy()
                ranges[: len(ranges) // 4] = 0.25
                scan = dataclasses.replace(scan, ranges=ranges)
            pf.update(s.odom_pose, scan)
            rows.append((s.t, pf.particle_count, pf.random_particle_probability,
                         pf.pose_in_map(s.odom_pose).distance_to(s.true_pose)))
        return np.array(rows)

    cfg = AmclConfig()
    held, plain = run(cfg), run(dataclasses.replace(cfg, recovery_fruitless_updates=0))
    for rows in (held, plain):
        assert rows[-1, 2] > 0.5  # injecting throughout
        assert rows[:, 3].max() < 0.01  # and never lost
    assert plain[-1, 1] == cfg.max_particles
    late = held[:, 0] >= 2.0 + (cfg.recovery_fruitless_updates + 10) * 0.1
    assert late.any() and held[late, 1].max() <= cfg.recovery_fruitless_particles
    # before the streak is long enough, the count is the same as without the bound
    early = held[:, 0] < 2.0 + (cfg.recovery_fruitless_updates - 5) * 0.1
    assert np.array_equal(held[early], plain[early])


def test_without_recovery_no_random_particles_are_drawn(grid, tour):
    cfg = AmclConfig(recovery_alpha_slow=0.0, recovery_alpha_fast=0.0)
    pf = ParticleFilter(grid, cfg, _rng())
    pf.initialize(Pose2D(2.0, 1.0, 0.0), np.diag([1e-4, 1e-4, 1e-4]))  # the wrong place
    for s in tour[:20]:
        pf.update(s.odom_pose, s.scan)
        assert pf.random_particle_probability == 0.0
    assert pf.particles.poses[:, 0].min() > 1.5  # the cloud never jumped


def test_same_seed_same_estimate_bit_for_bit(grid, tour):
    def run(seed):
        pf = ParticleFilter(grid, AmclConfig(min_particles=200, max_particles=2000), _rng(seed))
        pf.initialize_global()
        for s in tour[:30]:
            pf.update(s.odom_pose, s.scan)
        return pf

    a, b, c = run(21), run(21), run(22)
    assert a.estimate.pose == b.estimate.pose
    np.testing.assert_array_equal(a.estimate.covariance, b.estimate.covariance)
    np.testing.assert_array_equal(a.particles.poses, b.particles.poses)
    assert not np.array_equal(a.particles.poses[:10], c.particles.poses[:10])


def test_update_is_gated_by_update_min_d_and_update_min_a(grid, tour):
    cfg = AmclConfig(update_min_d=0.05, update_min_a=0.1)
    pf = ParticleFilter(grid, cfg, _rng())
    pf.initialize(Pose2D(1.0, 1.0, 0.0), np.diag([1e-4, 1e-4, 1e-4]))
    scan = tour[0].scan
    assert pf.update(Pose2D(0.0, 0.0, 0.0), scan)  # the first call always runs
    before = pf.particles.poses
    est = pf.estimate.pose
    assert not pf.update(Pose2D(0.03, 0.02, 0.05), scan)
    np.testing.assert_array_equal(pf.particles.poses, before)
    # between updates the map pose follows odometry through map -> odom
    carried = pf.pose_in_map(Pose2D(0.03, 0.02, 0.05))
    expected = est.compose(Pose2D(0.03, 0.02, 0.05))
    assert carried.x == pytest.approx(expected.x) and carried.y == pytest.approx(expected.y)
    assert pf.update(Pose2D(0.06, 0.0, 0.0), scan)  # 6 cm
    assert pf.update(Pose2D(0.06, 0.0, 0.11), scan)  # 0.11 rad
    assert pf.update(Pose2D(0.06, 0.0, 0.11), scan, force=True)
    assert pf.update_count == 4


def test_resample_interval_keeps_weights_between_resamplings(grid, tour):
    pf = ParticleFilter(grid, AmclConfig(resample_interval=2, min_particles=100, max_particles=300), _rng())
    pf.initialize(tour[0].true_pose, np.diag([1e-3, 1e-3, 1e-3]))
    pf.update(tour[0].odom_pose, tour[0].scan)
    assert np.ptp(pf.particles.weights) > 0  # weighted, not yet resampled
    pf.update(tour[1].odom_pose, tour[1].scan)
    assert np.ptp(pf.particles.weights) == 0  # resampled: uniform


def test_estimate_is_the_heaviest_cluster_with_a_circular_yaw_mean(grid):
    pf = ParticleFilter(grid, AmclConfig(), _rng())
    left = [[0.5, 0.5, math.pi - 0.01], [0.51, 0.5, -math.pi + 0.01], [0.5, 0.51, math.pi - 0.01],
            [0.51, 0.51, -math.pi + 0.01]]
    right = [[2.5, 1.0, 0.0], [2.5, 1.01, 0.0]]
    pf.initialize_from_cloud(np.array(left + right), np.array([0.2, 0.2, 0.15, 0.15, 0.15, 0.15]))
    est = pf.estimate
    assert est.cluster_weight == pytest.approx(0.7)
    assert est.pose.x == pytest.approx(0.505)
    assert est.pose.y == pytest.approx((0.4 * 0.5 + 0.3 * 0.51) / 0.7)
    assert abs(est.pose.theta) == pytest.approx(math.pi, abs=1e-9)  # not 0: the yaw mean is circular
    assert est.covariance[2, 2] == pytest.approx(0.01**2)
    assert not est.converged  # 70 % of the weight is below convergence_weight
    pf.initialize_from_cloud(np.array(left))
    assert pf.converged


def test_initialize_draws_from_the_given_covariance(grid):
    pf = ParticleFilter(grid, AmclConfig(max_particles=20_000), _rng())
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    pf.initialize(Pose2D(1.0, 1.0, 0.5), cov)
    poses = pf.particles.poses
    np.testing.assert_allclose(poses.mean(axis=0), [1.0, 1.0, 0.5], atol=0.01)
    np.testing.assert_allclose(np.cov(poses.T), cov, atol=0.004)
    pf.initialize(Pose2D(1.0, 1.0, 0.5), np.zeros((3, 3)))
    assert np.all(pf.particles.poses == [1.0, 1.0, 0.5])
    with pytest.raises(ValueError, match="semi-definite"):
        pf.initialize(Pose2D(), np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="3 x 3"):
        pf.initialize(Pose2D(), np.eye(2))


def test_filter_refuses_to_run_uninitialized_or_without_an_rng(grid):
    with pytest.raises(ValueError, match="Generator"):
        ParticleFilter(grid, AmclConfig())
    pf = ParticleFilter(grid, AmclConfig(), _rng())
    with pytest.raises(RuntimeError, match="initialize"):
        pf.update(Pose2D(), None)


# --- configuration ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"sigma_hit": 0.0}, "sigma_hit"),
        ({"sigma_hti": 0.1}, "sigma_hti"),
        ({"min_particles": 600, "max_particles": 500}, "max_particles"),
        ({"min_particles": 0}, "min_particles"),
        ({"alpha3": -0.1}, "alpha3"),
        ({"z_hit": 1.5}, "z_hit"),
        ({"z_hit": 0.0, "z_rand": 0.0}, "z_rand"),
        ({"pf_err": 0.0}, "pf_err"),
        ({"kld_bin_theta": -1.0}, "kld_bin_theta"),
        ({"max_beams": 2.5}, "max_beams"),
        ({"resample_interval": 0}, "resample_interval"),
        ({"recovery_alpha_slow": 0.2, "recovery_alpha_fast": 0.1}, "recovery_alpha_fast"),
        ({"laser_likelihood_max_dist": float("inf")}, "laser_likelihood_max_dist"),
        ({"update_min_d": float("nan")}, "update_min_d"),
        ({"update_max_interval": -1.0}, "update_max_interval"),
        ({"recovery_update_interval": float("nan")}, "recovery_update_interval"),
        ({"recovery_local_fraction": 1.5}, "recovery_local_fraction"),
        ({"recovery_local_sigma_xy": 0.0}, "recovery_local_sigma_xy"),
        ({"cluster_switch_updates": 0}, "cluster_switch_updates"),
        ({"recovery_twin_fraction": -0.1}, "recovery_twin_fraction"),
        ({"recovery_twin_min_drop": 1.5}, "recovery_twin_min_drop"),
        ({"twin_min_overlap": float("nan")}, "twin_min_overlap"),
    ],
)
def test_config_errors_name_the_key(changes, key):
    with pytest.raises(ConfigError) as err:
        from_mapping(AmclConfig, changes, prefix="amcl")
    assert err.value.key == f"amcl.{key}"


def test_config_checks_direct_construction_too():
    with pytest.raises(ConfigError) as err:
        AmclConfig(alpha1=-1.0)
    assert err.value.key == "alpha1"
    cfg = dataclasses.replace(AmclConfig(), sigma_hit=0.05)
    assert cfg.sigma_hit == 0.05 and cfg.recovery_enabled


def _reference_clusters(poses, weights, bins):
    """Clusters by scipy's ndimage.label (26-connected) plus a union across the yaw seam: the reference."""
    bx, by, bt = bins
    n_theta = max(1, int(math.ceil(2.0 * math.pi / bt)))
    ix = np.floor(poses[:, 0] / bx).astype(np.int64)
    iy = np.floor(poses[:, 1] / by).astype(np.int64)
    it = np.floor((poses[:, 2] + math.pi) / bt).astype(np.int64) % n_theta
    ix -= ix.min()
    iy -= iy.min()
    occupied = np.zeros((ix.max() + 1, iy.max() + 1, n_theta), dtype=bool)
    occupied[ix, iy, it] = True
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3, 3), dtype=bool))
    parent = list(range(n + 1))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    if n_theta > 2:
        for x, y in zip(*np.nonzero(occupied[:, :, 0])):
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    xx, yy = x + dx, y + dy
                    if 0 <= xx < occupied.shape[0] and 0 <= yy < occupied.shape[1] and occupied[xx, yy, -1]:
                        a, b = find(labels[x, y, 0]), find(labels[xx, yy, -1])
                        parent[max(a, b)] = min(a, b)
    roots = np.array([find(i) for i in range(n + 1)])[labels[ix, iy, it]]
    used = np.unique(roots)  # in label order: the C order of each cluster's first bin
    particle = np.searchsorted(used, roots)
    return particle, np.bincount(particle, weights=weights)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 400), st.integers(0, 2**32 - 1), st.sampled_from([5.0, 30.0, 90.0, 120.0, 200.0]),
       st.sampled_from(["uniform", "blobs", "ring"]))
def test_particle_clusters_match_ndimage_label_with_the_yaw_seam(n, seed, bin_deg, kind):
    from nav_core.localization import _particle_clusters

    rng = np.random.default_rng(seed)
    if kind == "uniform":
        poses = np.column_stack([rng.uniform(0, 3, n), rng.uniform(0, 2, n), rng.uniform(-math.pi, math.pi, n)])
    elif kind == "blobs":
        c = rng.integers(0, 4, n)
        poses = np.column_stack([rng.normal(c * 0.3, 0.04, n), rng.normal(c * 0.2, 0.04, n),
                                 np.mod(rng.normal(c * 1.5 + 3.0, 0.2, n) + math.pi, 2 * math.pi) - math.pi])
    else:  # around the yaw seam: clusters that only the wrap joins
        poses = np.column_stack([rng.normal(1, 0.05, n), rng.normal(1, 0.05, n),
                                 np.where(rng.random(n) < 0.5, math.pi - 0.01, -math.pi + 0.01)])
    weights = rng.random(n) if seed % 2 else np.ones(n)
    bins = (0.05, 0.05, math.radians(bin_deg))
    labels, cluster_weight = _particle_clusters(poses, weights, bins)
    ref_labels, ref_weight = _reference_clusters(poses, weights, bins)
    assert np.array_equal(labels, ref_labels)
    assert np.array_equal(cluster_weight, ref_weight)  # the same sums in the same order: bit for bit


def test_poses_in_cells_equals_the_array_formulation():
    """random_free_poses' kernel gives, bit for bit, the poses of the array expression it replaces."""
    from nav_core.localization import _poses_in_cells

    rng = np.random.default_rng(3)
    cells = rng.integers(0, 150, (400, 2))
    for count in (0, 1, 37, 1000):
        picks = rng.integers(0, len(cells), count)
        u = rng.random((count, 3))
        chosen = cells[picks]
        want = np.empty((count, 3))
        want[:, 0] = -0.1 + (chosen[:, 0] + u[:, 0]) * 0.02
        want[:, 1] = 0.3 + (chosen[:, 1] + u[:, 1]) * 0.02
        want[:, 2] = (2.0 * u[:, 2] - 1.0) * math.pi
        got = _poses_in_cells(cells, picks, u, -0.1, 0.3, 0.02)
        assert got.shape == (count, 3)
        assert np.array_equal(got, want)


# --- kernels against plain numpy references (bit for bit) ----------------------------------------


def _weight_vectors(rng):
    yield np.array([1.0])
    yield np.array([0.0, 0.0, 1.0, 0.0])
    yield np.full(7, 1.0 / 7)
    for n in (2, 13, 500, 1000, 4999):
        w = rng.random(n)
        w[rng.random(n) < 0.3] = 0.0  # runs of equal cumulative values
        w[0] = max(w[0], 1e-3)
        yield w / w.sum() if n % 2 else w
        yield np.exp(rng.normal(0.0, 20.0, n) - 40.0)  # weights over many orders of magnitude


def test_resampling_kernels_equal_their_numpy_formulation():
    """The normalised running sum, the guided search of the KLD loop and the systematic picks equal
    np.cumsum / last, np.searchsorted(side="right") and its capped merge over (u0 + k) / count."""
    from nav_core.localization import _cdf_guide, _cdf_search, _normalised_cdf, _resampled_poses, _systematic_indices

    rng = np.random.default_rng(5)
    for w in _weight_vectors(rng):
        want = np.cumsum(w)
        want /= want[-1]
        cdf = _normalised_cdf(w)
        assert np.array_equal(cdf.view(np.int64), want.view(np.int64))
        guide = _cdf_guide(cdf)
        probes = np.concatenate([rng.random(2000), cdf, np.nextafter(cdf, 0.0), np.nextafter(cdf, 2.0),
                                 [0.0, 1.0, np.nextafter(1.0, 0.0)]])
        probes = probes[(probes >= 0.0) & (probes <= 1.0)]
        got = np.array([_cdf_search(cdf, guide, u) for u in probes])
        np.testing.assert_array_equal(got, np.searchsorted(cdf, probes, side="right"))
        for count in (0, 1, 3, len(w), 2 * len(w) + 1):
            u0 = float(rng.random())
            positions = (u0 + np.arange(count)) / count
            ref = np.minimum(np.searchsorted(cdf, positions, side="right"), len(cdf) - 1)
            np.testing.assert_array_equal(_systematic_indices(cdf, count, u0), ref)
            np.testing.assert_array_equal(low_variance_resample(w, count, u0), ref)
            poses = rng.normal(size=(len(w), 3))
            extra = rng.normal(size=(4, 3))
            for n_random in (0, 3):
                want_poses = np.vstack((poses[ref], extra[:n_random]))
                got_poses = _resampled_poses(poses, cdf, count, u0, extra, n_random)
                assert np.array_equal(got_poses, want_poses)


def _reference_log_likelihoods(poses, beams, values, origin, inv_res, max_dist, table, inv_step):
    """The measurement kernel in plain numpy, one beam at a time in the kernel's order of operations."""
    h, w = values.shape
    last = len(table) - 1
    out = np.zeros(len(poses))
    c = np.cos(poses[:, 2])
    s = np.sin(poses[:, 2])
    gx0 = (poses[:, 0] - origin[0]) * inv_res - 0.5
    gy0 = (poses[:, 1] - origin[1]) * inv_res - 0.5
    for bx, by in beams:
        gx = gx0 + (c * bx - s * by) * inv_res
        gy = gy0 + (s * bx + c * by) * inv_res
        with np.errstate(invalid="ignore"):
            ok = (gx >= 0) & (gy >= 0) & (gx < w - 1) & (gy < h - 1)
        ix = np.where(ok, gx, 0).astype(np.int64)
        iy = np.where(ok, gy, 0).astype(np.int64)
        fx = gx - ix
        fy = gy - iy
        top = values[iy + 1, ix] + fx * (values[iy + 1, ix + 1] - values[iy + 1, ix])
        bottom = values[iy, ix] + fx * (values[iy, ix + 1] - values[iy, ix])
        d = np.abs(bottom + fy * (top - bottom))
        d = np.where(ok & (d < max_dist), d, max_dist)
        u = d * inv_step
        k = np.minimum(u.astype(np.int64), last)
        term = np.where(k >= last, table[last], table[k] + (u - k) * (table[np.minimum(k + 1, last)] - table[k]))
        out = out + term
    return out


def test_measurement_kernel_equals_the_numpy_reference(grid):
    """The log-likelihood kernel (cell terms side by side, table slopes precomputed) gives, bit for
    bit, the sums of the plain bilinear field lookup and table interpolation."""
    pf = ParticleFilter(grid, AmclConfig(), _rng(2))
    rng = np.random.default_rng(9)
    info = grid.info
    n = 700
    poses = np.column_stack([rng.uniform(-0.3, 3.3, n), rng.uniform(-0.3, 2.3, n), rng.uniform(-4, 4, n)])
    poses[:5] = [[np.nan, 1.0, 0.0], [1.0, np.inf, 0.0], [1e30, 1.0, 0.0], [-1e30, -1e30, 1.0], [1.5, 1.0, np.nan]]
    beams = np.column_stack([rng.uniform(-3.5, 3.5, 40), rng.uniform(-3.5, 3.5, 40)])
    got = pf._log_likelihoods(poses, beams, 3.5)
    f = pf.field
    want = _reference_log_likelihoods(poses, beams, f.values, (info.origin.x, info.origin.y), 1.0 / info.resolution,
                                      f.max_distance, pf._log_p_table(3.5), 2048 / f.max_distance)
    assert np.all(np.isfinite(want))
    assert np.array_equal(got, want)


def test_beam_kernels_equal_the_numpy_formulation():
    """The valid beams' indices and polar coordinates equal valid_mask / flatnonzero and the array
    expression of the bearing; select_beams is their end points."""
    from nav_core.laser import beam_polar, valid_indices

    rng = np.random.default_rng(4)
    for n in (0, 1, 7, 360):
        ranges = rng.uniform(0.0, 4.0, n)
        ranges[rng.random(n) < 0.1] = np.nan
        ranges[rng.random(n) < 0.1] = np.inf
        ranges[rng.random(n) < 0.05] = 3.5  # at range_max: no return
        scan = LaserScan(-2.9, 2 * math.pi / 360, ranges, sensor_pose=Pose2D(0.05, -0.02, 0.3))
        idx = valid_indices(scan.ranges, scan.range_min, scan.range_max)
        np.testing.assert_array_equal(idx, np.flatnonzero(scan.valid_mask()))
        r, a = beam_polar(scan.ranges, idx, scan.angle_min, scan.angle_increment, scan.sensor_pose.theta)
        assert np.array_equal(r, scan.ranges[idx])
        want_a = scan.angle_min + scan.angle_increment * idx + scan.sensor_pose.theta
        assert np.array_equal(a, want_a)
        for max_beams in (5, 30, 1000):
            beams = select_beams(scan, max_beams)
            assert beams.shape == (min(len(idx), max_beams), 2)


def test_cluster_kernel_scratch_and_members_equal_a_fresh_run():
    """The clustering gives the same labels with the reusable bin array (left all -1, grown when a
    box needs more) as with a fresh one; _cluster_members equals boolean indexing."""
    from nav_core.localization import _NO_SCRATCH, _cluster_members, _particle_clusters

    rng = np.random.default_rng(8)
    scratch = [_NO_SCRATCH]
    bins = (0.05, 0.05, math.radians(5.0))
    for n, spread in ((50, 0.05), (400, 0.5), (1000, 2.0), (300, 0.02), (2000, 1.0)):
        poses = np.column_stack([rng.normal(1.5, spread, n), rng.normal(1.0, spread, n),
                                 rng.uniform(-math.pi, math.pi, n)])
        weights = rng.random(n)
        want = _particle_clusters(poses, weights, bins)
        got = _particle_clusters(poses, weights, bins, scratch)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert len(scratch[0]) > 0 and np.all(scratch[0] == -1)
        again = _particle_clusters(poses, weights, bins, scratch)  # now within the grown array
        assert np.array_equal(again[0], want[0]) and np.array_equal(again[1], want[1])
        assert np.all(scratch[0] == -1)
        for chosen in (0, len(want[1]) - 1):
            p, w = _cluster_members(poses, weights, want[0], chosen)
            assert np.array_equal(p, poses[want[0] == chosen]) and np.array_equal(w, weights[want[0] == chosen])
            assert p.flags.c_contiguous


def test_map_to_odom_is_the_composition_of_the_estimate_and_odometry(grid, tour):
    pf = ParticleFilter(grid, AmclConfig(), _rng(6))
    pf.initialize(tour[0].odom_pose, np.diag([1e-4, 1e-4, 1e-4]))
    for s in tour[:25]:
        pf.update(s.odom_pose, s.scan)
        want = pf.estimate.pose.compose(pf._odom_ref.inverse())  # the last update's odometry pose
        assert pf.map_to_odom == want
        assert pf.map_to_odom is pf.map_to_odom  # once per update
        assert pf.pose_in_map(s.odom_pose) == want.compose(s.odom_pose)


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937])
def test_skip_doubles_leaves_the_stream_where_drawing_them_does(bit_generator):
    """Skipped doubles leave every later draw (doubles, normals, 32-bit bounded integers with a half-used
    output pending) as drawing them would."""
    from nav_core.localization import _put_back, _skip_doubles, _uint32_buffer

    def same(a, b):
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        return np.array_equal(a, b)

    def same_state(a, b):
        return same(a.bit_generator.state, b.bit_generator.state)

    for pending in (0, 1, 2):
        drawn = np.random.Generator(bit_generator(123))
        skipped = np.random.Generator(bit_generator(123))
        for rng in (drawn, skipped):
            rng.integers(0, 1000, pending)  # an odd count leaves half a 64-bit output for the next
        for counts in ((0,), (1,), (7, 0, 3), (5000, 4000)):
            buffer = _uint32_buffer(skipped)
            for count in counts:
                drawn.random(count)
                _skip_doubles(skipped, count, buffer)
                np.testing.assert_array_equal(drawn.random(2), skipped.random(2))  # doubles leave the buffer alone
            _put_back(skipped, buffer)
            assert same_state(drawn, skipped)
            np.testing.assert_array_equal(drawn.integers(0, 50, 3), skipped.integers(0, 50, 3))
            np.testing.assert_array_equal(drawn.standard_normal(4), skipped.standard_normal(4))


def test_skipping_unread_draws_gives_the_filter_of_drawing_them(grid, monkeypatch):
    """Through global localization and a kidnapping (random particles injected, the fruitless bound),
    the filter that skips the uniforms its sampling loop cannot read keeps the particles and the
    generator's state of one drawing all of them."""
    import nav_core.localization as loc

    target = Pose2D(2.2, 1.5, 1.0)
    samples = scripted_tour(_rng(8), duration=9.0, kidnap=(3.0, target))
    cfg = AmclConfig(recovery_fruitless_updates=3)

    def run():
        pf = ParticleFilter(grid, cfg, _rng(10))
        pf.initialize_global()
        states = []
        for s in samples:
            pf.update(s.odom_pose, s.scan)
            states.append((pf.particles.poses, pf.random_particle_probability, pf.rng.bit_generator.state))
        return states

    skipping = run()
    monkeypatch.setattr(loc, "_skip_doubles", lambda rng, count, buffer: rng.random(count))
    drawing = run()
    assert any(p > 0 for _, p, _ in skipping)  # random particles were injected
    for (p1, w1, st1), (p2, w2, st2) in zip(skipping, drawing):
        assert np.array_equal(p1, p2) and w1 == w2 and st1 == st2


def test_weighted_pose_stats_equal_the_array_formulation():
    """The deviations kernel leaves the estimate's mean and covariance bit for bit those of the
    column_stack / np.mod expression."""
    from nav_core.localization import _weighted_pose_stats

    rng = np.random.default_rng(14)
    for n in (1, 2, 17, 500, 1000, 5000):
        poses = np.column_stack([rng.normal(1.5, 0.05, n), rng.normal(1.0, 0.05, n),
                                 np.mod(rng.normal(3.1, 0.3, n) + math.pi, 2 * math.pi) - math.pi])
        weights = rng.random(n)
        pose, cov = _weighted_pose_stats(poses, weights)
        w = weights / weights.sum()
        mx, my = float(w @ poses[:, 0]), float(w @ poses[:, 1])
        mt = math.atan2(float(w @ np.sin(poses[:, 2])), float(w @ np.cos(poses[:, 2])))
        dev = np.column_stack((poses[:, 0] - mx, poses[:, 1] - my,
                               np.mod(poses[:, 2] - mt + math.pi, 2.0 * math.pi) - math.pi))
        want = (dev * w[:, None]).T @ dev
        assert (pose.x, pose.y, pose.theta) == (mx, my, mt)
        assert np.array_equal(cov, 0.5 * (want + want.T))


def test_sort_distinct_orders_as_argsort():
    """The clustering's radix sort of distinct bin indices gives np.argsort's order, with one, two or
    three 11-bit passes and the few-keys path."""
    from nav_core.localization import _sort_distinct

    rng = np.random.default_rng(15)
    for bound in (1, 5, 2048, 2049, 200_000, 4_000_000, 1 << 40):
        for m in (0, 1, 63, 64, 1000):
            if m > bound:
                continue
            keys = rng.choice(bound, m, replace=False) if bound < 10**7 else np.unique(rng.integers(0, bound, m))
            keys = keys.astype(np.int64)
            np.testing.assert_array_equal(_sort_distinct(keys, bound), np.argsort(keys))


def test_mixed_poses_equal_the_array_formulation():
    """The recovery's near and far random poses, interleaved by the kernel, equal the masked numpy
    assignments they replace."""
    from nav_core.localization import _mixed_poses

    rng = np.random.default_rng(16)
    for count in (0, 1, 9, 1000):
        u = rng.random(count)
        local = u < 0.5
        far = rng.uniform(0, 3, (count - int(local.sum()), 3))
        z = rng.standard_normal((int(local.sum()), 3))
        centre = np.array([1.2, 0.7, 3.1])
        sd = np.array([0.1, 0.1, 0.1])
        want = np.empty((count, 3))
        want[~local] = far
        near = centre + z * sd
        near[:, 2] = np.mod(near[:, 2] + math.pi, 2.0 * math.pi) - math.pi
        want[local] = near
        got = _mixed_poses(u, 0.5, far, z, 1.2, 0.7, 3.1, 0.1, 0.1)
        assert np.array_equal(got, want)


@pytest.mark.parametrize("model", ["1.5 cm + 1% scale", "RPLIDAR A2"])
def test_the_filter_tracks_harsher_lidars_than_the_projects_own(grid, model):
    # the benchmark's figure-eight (turns both ways, the table's whole width) under a LiDAR with a
    # 1 % range scale error the filter does not know of: the map fit is biased, not lost
    from benchmarks.bench_localization import run_tracking
    from benchmarks.support.table_sim import LIDAR_MODELS, figure_eight_tour, tour_samples

    samples = tour_samples(figure_eight_tour(), LIDAR_MODELS[model], seed=5, duration=25.0)
    result = run_tracking(grid, samples, seed=3)
    assert result.updates > 100
    assert result.rmse_xy < 0.015 and result.max_xy < 0.05
    assert result.rmse_yaw < math.radians(1.0)
    # odometry alone drifts far more over the same stretch: the scans did the work
    assert result.odom_drift_xy > 3 * result.rmse_xy
