"""Keeping our footprint off the opponent as the robot knows it (:class:`OpponentGuard`).

Kinematic cases (an ideal unicycle, no physics; the opponent a 0.30 m square whose footprint is
the known obstacle and whose centre is sighted every period): a spin and an escape next to the
opponent do not swing a corner into it, where the moves without the guard do; a robot pressed
by the opponent still gets away; a head-on opponent makes the robot stop before contact, where
the controller alone drives into it; and the guard's answers by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eurobot_gym.config import ExecutorConfig, RecoveryConfig
from eurobot_gym.messages import PoseStamped
from eurobot_gym.navigator import NavGoal, Navigator, NavStatus, OpponentGuard, arc_poses, move_poses
from nav_core.geometry import Pose2D, Twist2D, points_in_polygon
from nav_core.params import NavConfig

H = 0.15  # half the side of both robots' 0.30 m square


def _square(x: float, y: float, theta: float = 0.0, half: float = H) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    local = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])
    return np.column_stack((x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]))


def _edge_points(poly: np.ndarray, n: int = 40) -> np.ndarray:
    t = np.arange(n)[:, None] / n
    return np.vstack([a + t * (b - a) for a, b in zip(poly, np.roll(poly, -1, axis=0))])


def _overlap(pose: Pose2D, opp: tuple[float, float]) -> bool:
    """Whether our square at ``pose`` and the opponent's (axis-aligned, at ``opp``) overlap."""
    ours, theirs = _square(pose.x, pose.y, pose.theta), _square(*opp)
    return bool(points_in_polygon(_edge_points(ours), theirs).any() or points_in_polygon(_edge_points(theirs), ours).any())


def _navigator(behaviours=None, guard: bool = True) -> Navigator:
    rec = RecoveryConfig() if behaviours is None else RecoveryConfig(behaviours=behaviours)
    nav = Navigator(NavConfig(), ExecutorConfig(), lidar_obstacles=False, recovery=rec)
    if not guard:
        nav.opponent_guard = None  # the moves as they were, for the comparison
        nav.monitor = None  # (the collision monitor, the last check of every command, keeps off it too)
    return nav


def _run(nav: Navigator, pose: Pose2D, goal: NavGoal, opponent, limit: float = 6.0):
    """Drive ``nav`` on an ideal unicycle until it is done or ``limit`` [s]; ``opponent(t)`` gives the
    opponent's centre at t, marked as the known obstacle and sighted every period. Returns the
    poses and the opponent's centres, period by period."""
    dt = nav.cfg.control_period
    now = 0.0
    opp = opponent(now)
    nav.set_known_obstacle(_square(*opp))
    nav.note_opponent(*opp, now)
    nav.start(goal, pose, now)
    trace = [(pose, opp)]
    while nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING) and now < limit:
        cmd = nav.tick(pose, Twist2D(0.0, 0.0), now)
        th = pose.theta + cmd.omega * dt
        pose = Pose2D(pose.x + cmd.v * dt * math.cos(th), pose.y + cmd.v * dt * math.sin(th), th)
        now += dt
        opp = opponent(now)
        nav.set_known_obstacle(_square(*opp))
        nav.note_opponent(*opp, now)
        trace.append((pose, opp))
    return trace


def test_the_guard_by_hand():
    """The opponent face to face 2 cm ahead: no turn (a corner would swing 4 cm into it), no step
    forward; backing off is allowed. 0.7 m off, the turn is free."""
    nav = _navigator()
    guard = nav.opponent_guard
    assert isinstance(guard, OpponentGuard)
    assert guard.radius == pytest.approx(math.hypot(H, H) + RecoveryConfig().opponent_clearance)
    here = Pose2D(1.5, 1.0, 0.0)
    nav.note_opponent(1.5 + 2 * H + 0.02, 1.0, 0.0)
    for turn in (math.pi / 4, -math.pi / 4, math.pi / 2):
        assert not guard.allows_move(here, 0.0, turn=turn)
    assert not guard.allows_move(here, 0.0, distance=0.05)
    assert guard.allows_move(here, 0.0, distance=-0.15)
    assert not guard.allows_command(here, Twist2D(0.0, 2.0), 0.0, 0.3)
    assert guard.allows_command(here, Twist2D(-0.2, 0.0), 0.0, 0.3)
    assert guard.allows_command(here, Twist2D(0.0, 0.0), 0.0)  # standing still always is
    far = _navigator()
    far.note_opponent(2.2, 1.0, 0.0)
    assert far.opponent_guard.allows_move(here, 0.0, turn=math.pi / 2)
    # an old sighting counts for nothing
    assert guard.allows_move(here, RecoveryConfig().opponent_memory + 0.1, turn=math.pi / 2)
    # without the recovery sequence there is no guard (the previous recovery, the opponent's driver)
    assert Navigator(NavConfig(), ExecutorConfig(), lidar_obstacles=False,
                     recovery=RecoveryConfig(enabled=False)).opponent_guard is None


def test_the_tracked_velocity_and_the_sampled_moves():
    nav = _navigator()
    guard = nav.opponent_guard
    assert guard.velocity() == (0.0, 0.0)
    for k in range(6):
        nav.note_opponent(2.2 - 0.03 * k, 1.0, 0.1 * k)  # 0.3 m/s towards -x
    assert guard.velocity() == pytest.approx((-0.3, 0.0))
    nav.note_opponent(1.0, 1.0, 0.6)  # a jump: the track starts anew
    assert guard.velocity() == (0.0, 0.0)
    for k in range(5):
        nav.note_opponent(1.0 + 0.2 * k, 1.0, 0.7 + 0.1 * k)  # 2 m/s: clipped
    assert math.hypot(*guard.velocity()) == pytest.approx(OpponentGuard.MAX_SPEED)
    # an arc ends where the unicycle does
    end = arc_poses(Pose2D(0.0, 0.0, 0.0), 0.5, 1.0, np.array([0.0, math.pi]))[-1]
    assert end == pytest.approx([0.0, 1.0, math.pi], abs=1e-12)
    poses = move_poses(Pose2D(0.0, 0.0, 0.0), math.pi / 2, 0.1)
    assert poses[0] == pytest.approx([0.0, 0.0, 0.0]) and poses[-1] == pytest.approx([0.0, 0.1, math.pi / 2])


def test_the_recent_velocity_follows_an_opponent_setting_off_sooner():
    """Standing 0.5 s, then off at 0.4 m/s, sighted every 0.1 s: 0.2 s after it set off the
    monitor's velocity (the last 0.2 s of sightings) reads its speed, where the guard's (0.5 s)
    reads under half of it; standing again, it reads 0 after 0.2 s. A wander of a standing
    robot's sighted centre under the moving threshold reads 0."""
    nav = _navigator()
    guard, nav_monitor_velocity = nav.opponent_guard, nav._obstacle_velocity
    x, t = 2.0, 0.0
    for _ in range(6):
        nav.note_opponent(x, 1.0, t)
        t += 0.1
    assert guard.recent_velocity() == (0.0, 0.0) == nav_monitor_velocity()
    for _ in range(2):
        x -= 0.04
        nav.note_opponent(x, 1.0, t)
        t += 0.1
    assert guard.recent_velocity() == pytest.approx((-0.4, 0.0))
    assert nav_monitor_velocity() == guard.recent_velocity()
    assert math.hypot(*guard.velocity()) < 0.2
    for _ in range(3):
        nav.note_opponent(x, 1.0, t)
        t += 0.1
    assert guard.recent_velocity() == (0.0, 0.0)
    for k in range(4):  # +-1 cm a sighting: 0.05 m/s over 0.2 s, under MOVING
        nav.note_opponent(x + (0.01 if k % 2 else 0.0), 1.0, t)
        t += 0.1
    assert guard.recent_velocity() == (0.0, 0.0)
    # one sighting only (a track started anew): nothing to go on
    nav.note_opponent(x + 1.0, 1.0, t)
    assert guard.recent_velocity() == (0.0, 0.0)
    # the window is a key
    short = Navigator(NavConfig(), ExecutorConfig(), lidar_obstacles=False,
                      recovery=RecoveryConfig(monitor_velocity_window=0.1)).opponent_guard
    for k in range(3):
        short.note(2.0 - 0.03 * k * k, 1.0, 0.1 * k)  # speeding up: 0.3 then 0.9 m/s over the last 0.1 s
    assert short.recent_velocity() == pytest.approx((-OpponentGuard.MAX_SPEED, 0.0))


@pytest.mark.parametrize("behaviours", [("spin", "wait"), ("escape", "clear", "backup", "spin", "wait")])
@pytest.mark.parametrize("offset", [(0.03, 0.0), (0.03, 0.05), (0.02, 0.1)])
def test_a_recovery_between_the_border_and_the_opponent_does_not_swing_a_corner_into_it(behaviours, offset):
    """The robot's back 3 cm off the left border, the opponent a few centimetres off its front and
    standing on the goal: the plan fails and the recovery runs. No turn is free and there is no
    room to make; without the guard the spin turns all the same and a corner swings into the
    opponent; with it, the robot waits and no pose overlaps the opponent."""
    here = Pose2D(0.02 + H + 0.03, 1.0, 0.0)
    opp = (here.x + 2 * H + offset[0], 1.0 + offset[1])
    goal = NavGoal(PoseStamped(Pose2D(*opp), 0.0), 0.05)
    old = _run(_navigator(behaviours, guard=False), here, goal, lambda t: opp)
    assert any(_overlap(p, o) for p, o in old)
    nav = _navigator(behaviours)
    new = _run(nav, here, goal, lambda t: opp)
    assert not any(_overlap(p, o) for p, o in new)
    assert nav.status is NavStatus.FAILED and nav.recoveries  # it still recovered, within the bound


def test_a_spin_with_room_turns_clear_of_the_opponent():
    """The opponent 3 cm off the front in the open: the spin backs off first and then turns (no corner
    swings into it), the guard or not."""
    here = Pose2D(1.5, 1.0, 0.0)
    opp = (1.5 + 2 * H + 0.03, 1.05)
    goal = NavGoal(PoseStamped(Pose2D(*opp), 0.0), 0.05)
    nav = _navigator(("spin", "wait"))
    trace = _run(nav, here, goal, lambda t: opp)
    assert not any(_overlap(p, o) for p, o in trace)
    assert nav.recoveries[0] == "spin" and max(abs(p.theta) for p, _ in trace) > 1.0


def test_a_robot_pressed_by_the_opponent_still_gets_away():
    """The opponent's footprint overlapping the robot's front by 2 cm (pushing it): the escape backs
    off all the same (a move that gains distance is allowed), and ends farther away."""
    here = Pose2D(1.5, 1.0, 0.0)
    opp = (1.5 + 2 * H - 0.02, 1.0)
    goal = NavGoal(PoseStamped(Pose2D(*opp), 0.0), 0.05)
    nav = _navigator()
    trace = _run(nav, here, goal, lambda t: opp)
    assert nav.recoveries[0] == "escape"
    end = trace[-1][0]
    assert math.hypot(end.x - opp[0], end.y - opp[1]) > 2 * H + 0.1


@pytest.mark.parametrize("start, speed, stop", [(2.0, 0.3, 1.45), (1.9, 0.3, 1.4), (2.0, 0.25, 1.42)])
def test_a_head_on_opponent_makes_the_robot_stop_before_contact(start, speed, stop):
    """Our robot drives along y = 1 from x = 1 towards x = 2.6 while the opponent comes the other way
    along the same line and stops a few centimetres short of where our robot started: the
    controller alone (its forward check sees the opponent where it is, not where it goes) drives
    into it while it comes; with the guard the robot stops short, and no pose overlaps it."""
    def opponent(t: float) -> tuple[float, float]:
        return max(stop, start - speed * t), 1.0

    here = Pose2D(1.0, 1.0, 0.0)
    goal = NavGoal(PoseStamped(Pose2D(2.6, 1.0, 0.0), 0.0), 0.05)
    old = _run(_navigator(guard=False), here, goal, opponent, limit=4.0)
    assert any(_overlap(p, o) for p, o in old)
    new = _run(_navigator(), here, goal, opponent, limit=4.0)
    assert not any(_overlap(p, o) for p, o in new)


@pytest.mark.parametrize("key, value", [("opponent_clearance", -0.01), ("opponent_clearance", 0.6),
                                        ("opponent_horizon", 0.0), ("opponent_horizon", float("nan")),
                                        ("monitor_velocity_window", 0.0), ("monitor_velocity_window", 0.6)])
def test_guard_config_errors_name_the_key(key, value):
    from nav_core.config import ConfigError
    with pytest.raises(ConfigError, match=key):
        RecoveryConfig(**{key: value})


def test_the_guard_gives_the_same_answers_for_the_same_sightings():
    """No random numbers: two navigators fed the same sightings answer the same, bit for bit."""
    answers = []
    for _ in range(2):
        nav = _navigator()
        out = []
        for k in range(8):
            nav.note_opponent(2.0 - 0.025 * k, 1.0 + 0.01 * k, 0.1 * k)
            here = Pose2D(1.5, 1.0, 0.1 * k)
            out.append((nav.opponent_guard.velocity(),
                        nav.opponent_guard.allows_command(here, Twist2D(0.3, 0.5), 0.1 * k),
                        nav.opponent_guard.allows_move(here, 0.1 * k, turn=1.0, distance=0.1)))
        answers.append(out)
    assert answers[0] == answers[1]
