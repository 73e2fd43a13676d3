import math

import numpy as np
import pytest

from eurobot_gym.rules import Team
from eurobot_gym.world import Camera, CameraConfig, Lidar, LidarConfig, OdometryConfig, TableWorld, WheelOdometry
from nav_core.geometry import Pose2D, Twist2D


def place(world, team, x, y, theta):
    body = world._robots[team].body
    body.position = (x, y)
    body.angle = theta
    world.step(0.01)  # let pymunk index the new position


def test_lidar_ranges_exact_without_noise():
    w = TableWorld()
    place(w, Team.BLUE, 1.5, 1.0, 0.0)
    place(w, Team.YELLOW, 0.4, 0.4, 0.0)  # out of the way of the four axis beams
    lidar = Lidar(LidarConfig(), np.random.default_rng(0))
    scan = lidar.scan(w, Team.BLUE, noisy=False)
    angles = scan.angles
    def beam(a):
        return scan.ranges[int(np.argmin(np.abs(np.angle(np.exp(1j * (angles - a))))))]
    assert beam(0.0) == pytest.approx(1.5, abs=1e-3)  # right border
    assert beam(math.pi) == pytest.approx(1.5, abs=1e-3)  # left border
    assert beam(-math.pi / 2) == pytest.approx(1.0, abs=1e-3)  # front border
    assert beam(math.pi / 2) == pytest.approx(0.55, abs=1e-3)  # granary face at y = 1.55
    # 45 degrees down-right: hits the front border at x = 2.5
    assert beam(-math.pi / 4) == pytest.approx(math.sqrt(2), abs=1e-3)


def test_lidar_sees_robots_not_crates_and_handles_heading():
    w = TableWorld()
    place(w, Team.BLUE, 1.5, 1.2, math.pi / 2)  # facing +y
    place(w, Team.YELLOW, 1.5, 0.5, 0.0)  # opponent 0.7 m behind: its near face at y = 0.65
    scan = Lidar(LidarConfig(), np.random.default_rng(0)).scan(w, Team.BLUE, noisy=False)
    behind = scan.ranges[np.argmin(np.abs(scan.angles - math.pi + 1e-9))]  # beam at -pi: robot's back
    assert behind == pytest.approx(0.55, abs=1e-3)
    ahead = scan.ranges[np.argmin(np.abs(scan.angles))]
    assert ahead == pytest.approx(0.35, abs=1e-3)
    # the crates of area (1.15, 0.8) are below the scan plane: the beam towards them sees the wall
    pts = scan.points_map(w.robot_pose(Team.BLUE))
    assert not np.any(np.hypot(pts[:, 0] - 1.15, pts[:, 1] - 0.8) < 0.1)


def test_lidar_noise_and_dropout_are_seeded():
    w = TableWorld()
    cfg = LidarConfig(noise_sigma=0.01, dropout=0.2)
    a = Lidar(cfg, np.random.default_rng(7)).scan(w, Team.BLUE)
    b = Lidar(cfg, np.random.default_rng(7)).scan(w, Team.BLUE)
    assert np.array_equal(a.ranges, b.ranges)
    assert 0.1 < np.mean(~np.isfinite(a.ranges)) < 0.3
    exact = Lidar(cfg, np.random.default_rng(7)).scan(w, Team.BLUE, noisy=False)
    ok = np.isfinite(a.ranges)
    assert np.std(a.ranges[ok] - exact.ranges[ok]) == pytest.approx(0.01, rel=0.25)



def test_default_lidar_scans_are_the_original_sensor_bit_for_bit():
    """The default LidarConfig (and any with the error model off) draws and returns exactly what the
    sensor did before the error model: its arithmetic written out, and scans recorded from that code."""
    import hashlib

    from eurobot_gym.table_map import table_lidar_segments
    from nav_core.raycast import polygon_segments, raycast_segments

    def original_scan(world, cfg, rng):  # the scan as it was (crates unseen at the 5 cm mount)
        pose = world.robot_pose(Team.BLUE)
        opponent = polygon_segments(world.robot_footprint(Team.YELLOW))
        segments = np.vstack((table_lidar_segments(cfg.mount_height), opponent))
        inc = 2.0 * math.pi / cfg.n_beams
        angles = -math.pi + inc * np.arange(cfg.n_beams) + pose.theta
        ranges = raycast_segments(pose.x, pose.y, angles, segments, cfg.range_max)
        if cfg.noise_sigma > 0:
            ranges = ranges + rng.normal(0.0, cfg.noise_sigma, cfg.n_beams)
        if cfg.dropout > 0:
            ranges[rng.random(cfg.n_beams) < cfg.dropout] = np.inf
        ranges[ranges >= cfg.range_max] = np.inf
        return ranges

    recorded = {  # sha256 of three scans' ranges, from the code before the error model existed
        LidarConfig(): "e4c0523af97e414abc9ce1477bb29562c51b8ba5c784f2c871fe76c7de026d8b",
        LidarConfig(noise_sigma=0.02, dropout=0.2): "ca4b0a86d1a7fcf298675120516e5cd21a0b4ecdd77f246c6f1df06a9daa6e03",
    }
    for cfg, digest in recorded.items():
        assert not cfg.uses_error_model
        w = TableWorld()
        place(w, Team.BLUE, 1.2, 0.7, 0.3)
        place(w, Team.YELLOW, 2.0, 1.1, 1.0)
        lidar, reference = Lidar(cfg, np.random.default_rng(7)), np.random.default_rng(7)
        h = hashlib.sha256()
        for _ in range(3):
            ranges = lidar.scan(w, Team.BLUE).ranges
            assert ranges.tobytes() == original_scan(w, cfg, reference).tobytes()
            h.update(ranges.tobytes())
        assert h.hexdigest() == digest
        assert lidar.rng.random() == reference.random()  # and nothing more was drawn
    for cfg in (LidarConfig(n_beams=720, range_max=2.0, noise_sigma=0.0), LidarConfig(dropout=1.0)):
        w = TableWorld()
        place(w, Team.BLUE, 0.4, 1.3, -2.0)
        lidar, reference = Lidar(cfg, np.random.default_rng(3)), np.random.default_rng(3)
        assert lidar.range_scale == 1.0
        for _ in range(2):
            assert lidar.scan(w, Team.BLUE).ranges.tobytes() == original_scan(w, cfg, reference).tobytes()

def test_camera_field_of_view_and_occlusion():
    w = TableWorld()
    cam = Camera(CameraConfig(miss_probability=0.0, position_sigma=0.0), np.random.default_rng(0))
    place(w, Team.YELLOW, 0.4, 1.2, 0.0)
    # blue at (1.1, 1.05) facing -y: the crates of the area centred (1.1, 0.175) lie 0.875 m ahead
    place(w, Team.BLUE, 1.1, 1.05, -math.pi / 2)

    def far_row(detections):  # back to the map frame: facing -y, the robot's left is +x
        return sorted((round(1.1 + d.y, 6), round(1.05 - d.x, 6)) for d in detections if 1.05 - d.x < 0.3)

    crates, _ = cam.detect(w, Team.BLUE)
    row = np.array(far_row(crates))
    assert np.allclose(row, [(1.025, 0.175), (1.075, 0.175), (1.125, 0.175), (1.175, 0.175)], atol=1e-6)
    assert {d.color for d in crates} == {Team.BLUE, Team.YELLOW}
    for d in crates:  # nothing outside the 60 degree cone or beyond 1.5 m
        cx = d.x - cam.config.offset
        assert cx > 0 and abs(math.atan2(d.y, cx)) <= math.radians(30) + 1e-9 and math.hypot(cx, d.y) <= 1.5
    # turned around, the same crates are behind the camera
    place(w, Team.BLUE, 1.1, 1.05, math.pi / 2)
    crates, _ = cam.detect(w, Team.BLUE)
    assert not any(abs(1.05 + d.x - 0.175) < 0.1 for d in crates)
    # the opponent standing between the camera and the crates hides them
    place(w, Team.BLUE, 1.1, 1.05, -math.pi / 2)
    place(w, Team.YELLOW, 1.1, 0.45, 0.0)
    crates, _ = cam.detect(w, Team.BLUE)
    assert far_row(crates) == []
    assert len(crates) >= 1  # the near crates, in front of the opponent, are still seen


def test_camera_misses_and_noise_are_seeded():
    w = TableWorld()
    place(w, Team.BLUE, 1.5, 0.45, math.pi)
    cfg = CameraConfig(miss_probability=0.5, position_sigma=0.02)
    a = Camera(cfg, np.random.default_rng(3)).detect(w, Team.BLUE)
    b = Camera(cfg, np.random.default_rng(3)).detect(w, Team.BLUE)
    assert a == b


def test_camera_miss_rate_and_position_noise_have_their_configured_sizes():
    """Over many frames a visible crate is missed at miss_probability and reported with
    Gaussian noise of position_sigma on each axis, around its exact robot-frame position."""
    w = TableWorld()
    place(w, Team.BLUE, 1.1, 1.05, -math.pi / 2)
    exact = Camera(CameraConfig(miss_probability=0.0, position_sigma=0.0), np.random.default_rng(0))
    truth, _ = exact.detect(w, Team.BLUE)
    cam = Camera(CameraConfig(miss_probability=0.2, position_sigma=0.01), np.random.default_rng(7))
    frames = 3000
    seen, errors = 0, []
    for _ in range(frames):
        crates, _ = cam.detect(w, Team.BLUE)
        seen += len(crates)
        for d in crates:  # the nearest exact detection is its crate (crates lie 5 cm apart, noise 1 cm)
            t = min(truth, key=lambda e: math.hypot(e.x - d.x, e.y - d.y))
            errors.append((d.x - t.x, d.y - t.y))
    shown = seen / (frames * len(truth))
    assert abs(shown - 0.8) < 0.01  # about 4 standard errors
    err = np.array(errors)
    assert np.all(np.abs(err.mean(axis=0)) < 0.0005)
    assert np.allclose(err.std(axis=0), 0.01, rtol=0.05)


def test_pantry_detection_in_robot_frame():
    w = TableWorld()
    cam = Camera(CameraConfig(miss_probability=0.0, position_sigma=0.0), np.random.default_rng(0))
    place(w, Team.BLUE, 1.5, 0.5, math.pi / 2)  # facing +y: pantry 5 at (1.5, 0.8) is 0.3 m ahead
    _, pantries = cam.detect(w, Team.BLUE)
    by_id = {p.id: p for p in pantries}
    assert by_id[5].x == pytest.approx(0.3) and by_id[5].y == pytest.approx(0.0, abs=1e-9)


def test_odometry_exact_without_noise_and_drifts_with_slip():
    start = Pose2D(1.0, 1.0, 0.0)
    exact = WheelOdometry(OdometryConfig(slip_sigma=0.0), 0.25, np.random.default_rng(0), start)
    noisy = WheelOdometry(OdometryConfig(slip_sigma=0.05), 0.25, np.random.default_rng(0), start)
    scaled = WheelOdometry(OdometryConfig(slip_sigma=0.0, scale_error=0.1), 0.25, np.random.default_rng(0), start)
    pose = start
    from nav_core.geometry import integrate_unicycle
    for k in range(200):
        pose = integrate_unicycle(pose, 0.3, 0.5, 0.05)
        exact.update(pose, 0.05 * (k + 1))
        noisy.update(pose, 0.05 * (k + 1))
        scaled.update(pose, 0.05 * (k + 1))
    assert exact.pose.distance_to(pose) < 1e-3
    assert noisy.pose.distance_to(pose) > 1e-3
    assert scaled.pose.distance_to(pose) > 0.05
    reading = exact.update(integrate_unicycle(pose, 0.3, 0.0, 0.05), 10.05)
    assert reading.twist.v == pytest.approx(0.3, rel=1e-3) and reading.stamp == 10.05


def test_odometry_update_is_the_python_arithmetic():
    """The numba update against the formulas written out in Python: equal to the last bit."""
    from nav_core.geometry import wrap_angle
    rng = np.random.default_rng(5)
    cfg = OdometryConfig(slip_sigma=0.02, scale_error=0.01)
    odo = WheelOdometry(cfg, 0.25, np.random.default_rng(9), Pose2D(1.0, 1.0, 0.3))
    draws = np.random.default_rng(9).standard_normal(1000).tolist()
    last, pose, twist, stamp = Pose2D(1.0, 1.0, 0.3), Pose2D(1.0, 1.0, 0.3), (0.0, 0.0), 0.0
    for k in range(400):
        true = Pose2D(last.x + rng.normal(0, 0.02), last.y + rng.normal(0, 0.02), last.theta + rng.normal(0, 0.2))
        now = stamp + (0.05 if k % 7 else 0.0)  # sometimes no time passes: the twist is kept
        reading = odo.update(true, now, 1.1)
        c, s = math.cos(last.theta), math.sin(last.theta)
        ix, iy, ith = -c * last.x - s * last.y, s * last.x - c * last.y, wrap_angle(-last.theta)
        c, s = math.cos(ith), math.sin(ith)
        rel_x, rel_y = ix + c * true.x - s * true.y, iy + s * true.x + c * true.y
        drot = wrap_angle(ith + true.theta)
        dtrans = math.copysign(math.hypot(rel_x, rel_y), rel_x if abs(rel_x) > 1e-12 else 1.0)
        scale = (1.0 + cfg.scale_error) * 1.1
        left = (dtrans - 0.125 * drot) * (scale + cfg.slip_sigma * draws[2 * k])
        right = (dtrans + 0.125 * drot) * (scale + cfg.slip_sigma * draws[2 * k + 1])
        n_trans, n_rot = 0.5 * (left + right), (right - left) / 0.25
        mid = pose.theta + 0.5 * n_rot
        pose = Pose2D(pose.x + n_trans * math.cos(mid), pose.y + n_trans * math.sin(mid), wrap_angle(pose.theta + n_rot))
        if now > stamp:
            twist = (n_trans / (now - stamp), n_rot / (now - stamp))
        last, stamp = true, now
        assert reading.pose == pose and tuple(reading.twist) == twist, k
