"""Keeping away from an opponent that rams (``executor.recovery.evade``).

By hand on an ideal unicycle (no physics): nothing happens until the contact sensor reports the
opponent; then the robot drives away from it, never closer, faster than it cruises, off the
walls, until it is ``evade_until`` away, and the flight is logged. In matches: one in which the
robots never touch is the same with and without it, and a ramming opponent makes it run.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from eurobot_gym.config import ExecutorConfig, RecoveryConfig, make_config
from eurobot_gym.messages import PoseStamped
from eurobot_gym.navigator import AVOID_MEMORY, Evasion, NavGoal, Navigator, NavStatus
from nav_core.config import ConfigError
from nav_core.geometry import Pose2D, Twist2D
from nav_core.params import NavConfig


def _navigator(**recovery) -> tuple[Navigator, RecoveryConfig, float]:
    rec = RecoveryConfig(**recovery)
    executor = ExecutorConfig()
    return Navigator(NavConfig(), executor, lidar_obstacles=False, recovery=rec), rec, executor.control_period


def _fly(nav: Navigator, pose: Pose2D, opponent: tuple[float, float], dt: float, periods: int = 100):
    """Tick ``nav`` on an ideal unicycle while the opponent stands at ``opponent`` (seen every period)."""
    trace = []
    for k in range(periods):
        now = k * dt
        nav.note_opponent(*opponent, now)
        cmd = nav.tick(pose, Twist2D(0.0, 0.0), now)
        trace.append((pose, cmd, nav.evasion.fleeing))
        th = pose.theta + cmd.omega * dt
        pose = Pose2D(pose.x + cmd.v * dt * math.cos(th), pose.y + cmd.v * dt * math.sin(th), th)
    return trace


def _distance(pose: Pose2D, point: tuple[float, float]) -> float:
    return math.hypot(pose.x - point[0], pose.y - point[1])


def test_only_a_touch_makes_the_robot_flee():
    """The opponent 0.4 m ahead, between the robot and its goal: without a contact, the navigator
    drives as before (the same commands as one without evasion); after one, it flees."""
    here, opp = Pose2D(1.2, 1.0, 0.0), (1.6, 1.0)
    goal = NavGoal(PoseStamped(Pose2D(2.4, 0.6), 0.0), 0.05)
    with_evasion, rec, dt = _navigator()
    without, _, _ = _navigator(evade=False)
    assert without.evasion is None
    for nav in (with_evasion, without):
        nav.note_opponent(*opp, 0.0)
        nav.start(goal, here, 0.0)
    assert with_evasion.tick(here, Twist2D(0.0, 0.0), 0.0) == without.tick(here, Twist2D(0.0, 0.0), 0.0)
    assert not with_evasion.evasion.fleeing and with_evasion.recoveries == []
    with_evasion.note_contact()
    cmd = with_evasion.tick(here, Twist2D(0.0, 0.0), dt)
    assert with_evasion.evasion.fleeing and with_evasion.recoveries == ["evade"]
    assert cmd.v < 0.0  # the opponent is ahead: straight back is the way off
    assert abs(cmd.v) > NavConfig().controller.desired_linear_vel  # faster than it cruises
    assert abs(cmd.v) <= rec.evade_speed + 1e-12


@pytest.mark.parametrize("opp", [(1.9, 1.0), (1.2, 0.7), (1.35, 1.3), (1.05, 1.1), (1.5, 0.7), (1.8, 1.2)])
def test_a_flight_takes_the_robot_away_within_the_limits_and_is_logged_once(opp):
    """From the opponent at several sides, 0.3-0.46 m off (below the granary, the goal past the
    opponent for some): within 2 s the robot is 0.8 m from it, never nearer than at the start (but a centimetre
    or so as it turns),
    every command within the speed limits, one "evade" logged for the whole flight."""
    nav, rec, dt = _navigator()
    here = Pose2D(1.5, 1.0, 0.3)
    goal = NavGoal(PoseStamped(Pose2D(0.5, 0.4), 0.0), 0.05)
    nav.note_opponent(*opp, 0.0)
    nav.start(goal, here, 0.0)
    nav.note_contact()
    trace = _fly(nav, here, opp, dt)
    distances = [_distance(p, opp) for p, _, _ in trace]
    assert distances[0] < rec.evade_radius and min(distances) >= distances[0] - 0.015
    assert max(distances[:int(round(2.0 / dt))]) >= 0.8
    ctl = NavConfig().controller
    flown = [c for _, c, f in trace if f]
    assert flown and all(abs(c.v) <= rec.evade_speed + 1e-12 and abs(c.omega) <= ctl.max_angular_vel + 1e-12
                         for c in flown)
    assert max(abs(c.v) for c in flown) > ctl.desired_linear_vel  # faster than it cruises
    assert nav.recoveries == ["evade"]


def test_a_flight_ends_at_evade_until_and_the_path_following_goes_on():
    """The opponent ahead, the goal behind the robot: it flies straight off until the opponent is
    ``evade_until`` away, then follows its path (the goal is still being driven to)."""
    nav, rec, dt = _navigator()
    here, opp = Pose2D(1.5, 1.0, 0.0), (1.9, 1.0)
    nav.note_opponent(*opp, 0.0)
    nav.start(NavGoal(PoseStamped(Pose2D(0.5, 0.4), 0.0), 0.05), here, 0.0)
    nav.note_contact()
    trace = _fly(nav, here, opp, dt, periods=60)
    flying = [f for _, _, f in trace]
    end = flying.index(False)
    assert end > 0 and all(flying[:end]) and not any(flying[end:])
    distances = [_distance(p, opp) for p, _, _ in trace]
    assert all(b >= a - 1e-9 for a, b in zip(distances[:end], distances[1:end + 1]))
    assert distances[end] >= rec.evade_until > distances[end - 1]
    assert nav.status is NavStatus.DRIVING and nav.recoveries == ["evade"]
    assert all(abs(c.v) <= NavConfig().controller.desired_linear_vel + 1e-12 for _, c, _ in trace[end:])


def test_a_robot_pinned_against_the_border_flees_along_it_not_into_it():
    """Against the right border (centre 0.18 m from the wall's cells), the opponent to its left,
    touching: the flight slides along the border, its centre never closer to the wall than it was,
    and ends free."""
    nav, rec, dt = _navigator()
    here = Pose2D(2.80, 1.0, 0.0)  # facing the border
    opp = (2.48, 1.0)
    goal = NavGoal(PoseStamped(Pose2D(1.0, 1.0), 0.0), 0.05)
    nav.note_opponent(*opp, 0.0)
    nav.start(goal, here, 0.0)
    nav.note_contact()
    def wall(p: Pose2D) -> float:
        return nav.costmap.static_clearance_at(p.x, p.y)

    trace = _fly(nav, here, opp, dt)
    start = wall(here)
    flown = [p for p, _, f in trace if f]
    assert flown and min(wall(p) for p in flown) >= min(start, 0.15) - 1e-9
    assert max(abs(p.y - here.y) for p in flown) > 0.5  # along the border
    assert _distance(trace[-1][0], opp) >= rec.evade_until


def test_the_static_clearance_is_the_distance_to_the_map_alone():
    nav, _, _ = _navigator()
    costmap = nav.costmap
    before = costmap.static_clearance.copy()
    costmap.mark_points(np.array([[1.5, 1.0]]))
    assert np.array_equal(costmap.static_clearance, before)  # the obstacle layer is not in it
    info = costmap.info
    ix, iy = info.world_to_grid(1.5, 0.3)
    assert before[iy, ix] == pytest.approx(0.30, abs=1e-9)  # cell centres 0.31 m and 0.01 m (the border's)
    ix, iy = info.world_to_grid(1.5, 1.0)
    assert before[iy, ix] == pytest.approx(0.54, abs=1e-9)  # the granary's edge cells are centred at 1.55 m
    assert costmap.static_clearance_at(1.5, 1.0) == before[iy, ix] and costmap.static_clearance_at(3.5, 1.0) == 0.0


def test_evade_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"executor\.recovery\.evade_until"):
        make_config({"executor": {"recovery": {"evade_radius": 0.8, "evade_until": 0.5}}})
    with pytest.raises(ConfigError, match=r"executor\.recovery\.evade_speed"):
        make_config({"executor": {"recovery": {"evade_speed": 0.0}}})
    assert make_config({"executor": {"recovery": {"evade": False}}}).executor.recovery.evade is False


def _play(config: dict, seed: int) -> tuple[list, dict, int]:
    """Greedy's match: every step's observation, reward, score, clock and recoveries; the last
    info; the robot-robot contacts."""
    from eurobot_gym.world import ContactKind

    env = gym.make("EurobotMissionFast-v0", config=config)
    pol = policies.make("greedy", env)
    obs, info = env.reset(seed=seed)
    steps, done = [], False
    while not done:
        a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
        obs, r, term, trunc, info = env.step(a)
        steps.append((obs.tobytes(), r, info["score"], info["sim_time_s"], tuple(info["recoveries"])))
        done = term or trunc
    return steps, info, env.unwrapped.sim.world.contacts[ContactKind.ROBOT_ROBOT]


def test_a_match_without_contact_is_the_same_without_evasion():
    steps, info, contacts = _play({}, 5)
    assert contacts == 0 and info["recoveries_total"]["evade"] == 0
    before, old, _ = _play({"executor": {"recovery": {"evade": False}}}, 5)
    assert "evade" not in old["recoveries_total"]
    assert steps == before


def test_a_ramming_opponent_makes_the_robot_flee():
    steps, info, contacts = _play({"faults": {"opponent": {"behaviour": "ram"}}}, 2001)
    assert contacts > 0 and info["recoveries_total"]["evade"] > 0
    assert any("evade" in s[4] for s in steps)


def test_a_flight_cut_short_by_the_end_of_a_goal_does_not_go_on_into_the_next():
    """A flight under way when the option ends (a timeout): the next goal starts as a fresh hostile
    navigator would, with the opponent 1 m off (inside evade_until, outside evade_radius) no flight."""
    here, opp = Pose2D(1.5, 1.0, 0.0), (1.9, 1.0)
    goal = NavGoal(PoseStamped(Pose2D(0.5, 0.4), 0.0), 0.05)
    nav, rec, dt = _navigator()
    nav.note_opponent(*opp, 0.0)
    nav.start(goal, here, 0.0)
    nav.note_contact()
    _fly(nav, here, opp, dt, periods=3)
    assert nav.evasion.fleeing
    nav.cancel()
    assert not nav.evasion.fleeing
    fresh, _, _ = _navigator()
    fresh.note_contact()
    there, far = Pose2D(1.0, 0.8, 0.0), (2.0, 0.8)
    assert rec.evade_radius < _distance(there, far) < rec.evade_until
    for n in (nav, fresh):
        n.note_opponent(*far, 1.0)
        n.start(goal, there, 1.0)
    assert nav.tick(there, Twist2D(0.0, 0.0), 1.0) == fresh.tick(there, Twist2D(0.0, 0.0), 1.0)
    assert not nav.evasion.fleeing and nav.recoveries == []
    _fly(nav, there, (1.3, 0.8), dt, periods=3)  # a flight again, then a new goal without a cancel
    assert nav.evasion.fleeing
    nav.start(goal, there, 2.0)
    assert not nav.evasion.fleeing


@pytest.mark.parametrize("d", [0.08, 0.1, 0.12, 0.2])
def test_an_opponent_closer_than_a_step_is_never_predicted_beyond_the_robot(d):
    """The opponent due east, ``d`` m off, below the granary, the goal west: the line taken leads
    away from it (more than a right angle off its bearing), however close it is."""
    nav, _, _ = _navigator()
    here = Pose2D(1.0, 1.2, 0.0)
    nav.note_opponent(here.x + d, here.y, 0.0)
    nav.start(NavGoal(PoseStamped(Pose2D(0.5, 1.2), 0.0), 0.05), here, 0.0)
    heading = nav.evasion._direction(nav, here, here.x + d, here.y, d)
    assert heading is not None and math.cos(heading) < 0.0


def test_a_flight_keeps_off_the_crates_the_robot_placed():
    """A keep-out square (a placed crate) across the straight way off: the fixed clearance takes it in,
    the flight's centre keeps MIN_CLEARANCE (or PRESSED_CLEARANCE) from it, and with the keep-out
    cleared the clearance is the static one again."""
    nav, rec, dt = _navigator()
    costmap = nav.costmap
    assert costmap.fixed_clearance is costmap.static_clearance  # no keep-out
    here, opp = Pose2D(1.5, 0.8, 0.0), (1.85, 0.8)
    crate = np.array([[1.05, 0.75], [1.15, 0.75], [1.15, 0.85], [1.05, 0.85]])
    costmap.set_keepout([crate])
    fixed = costmap.fixed_clearance
    assert costmap.fixed_clearance is fixed  # computed once per keep-out layer
    assert costmap.fixed_clearance_at(1.1, 0.8) == 0.0 and costmap.fixed_clearance_at(1.3, 0.8) < 0.2
    assert costmap.fixed_clearance_at(1.5, 0.3) == costmap.static_clearance_at(1.5, 0.3)  # the border nearer
    nav.note_opponent(*opp, 0.0)
    nav.start(NavGoal(PoseStamped(Pose2D(0.5, 0.8), 0.0), 0.05), here, 0.0)
    nav.note_contact()
    flown = [p for p, _, f in _fly(nav, here, opp, dt) if f]
    # the lines are checked, the unicycle turning onto one strays from it by a few millimetres
    assert flown and min(costmap.fixed_clearance_at(p.x, p.y) for p in flown) >= Evasion.PRESSED_CLEARANCE - 0.01
    costmap.set_keepout([])
    assert costmap.fixed_clearance is costmap.static_clearance
    blind, _, _ = _navigator()  # without the keep-out, the flight runs straight over the crate
    blind.note_opponent(*opp, 0.0)
    blind.start(NavGoal(PoseStamped(Pose2D(0.5, 0.8), 0.0), 0.05), here, 0.0)
    blind.note_contact()
    over = [p for p, _, f in _fly(blind, here, opp, dt) if f]
    assert min(math.hypot(p.x - 1.1, p.y - 0.8) for p in over) < 0.1


def test_a_flight_cuts_a_recovery_short_and_counts_its_time():
    """A goal inside the granary (no plan): the recovery runs; the opponent touches and comes close:
    the flight ends the recovery's move (its time counted), the navigator drives again."""
    nav, rec, dt = _navigator()
    here = Pose2D(1.5, 1.0, 0.0)
    nav.start(NavGoal(PoseStamped(Pose2D(1.5, 1.8), 0.0), 0.05), here, 0.0)
    assert nav.status is NavStatus.RECOVERING
    nav.tick(here, Twist2D(0.0, 0.0), 0.0)
    used = nav.recovery.time_used
    nav.note_opponent(1.8, 1.0, 0.5)
    nav.note_contact()
    cmd = nav.tick(here, Twist2D(0.0, 0.0), 0.5)
    assert nav.evasion.fleeing and nav.status is NavStatus.DRIVING and cmd.v < 0.0
    assert nav.recovery.time_used == pytest.approx(used + 0.5)
    assert nav.recoveries[-1] == "evade"


def test_evade_speed_is_bounded_by_the_robot_limit():
    with pytest.raises(ConfigError, match=r"executor\.recovery\.evade_speed.*max_linear_vel"):
        make_config({"executor": {"recovery": {"evade_speed": 1.5}}})
    cfg = make_config({"executor": {"recovery": {"evade_speed": 1.5}}, "world": {"robot": {"max_linear_vel": 2.0}}})
    assert cfg.executor.recovery.evade_speed == 1.5


# --- the work chosen away from a rammer (executor.recovery.evade_mask_radius) ---

def test_the_avoid_zone_opens_only_after_a_touch_and_while_the_sighting_is_fresh():
    nav, rec, _ = _navigator()
    assert rec.evade_mask_radius == 1.2
    nav.note_opponent(1.6, 1.0, 10.0)
    assert nav.avoid_zone(10.0) is None  # never touched: nothing is masked
    nav.note_contact()
    assert nav.avoid_zone(10.0) == (1.6, 1.0, 1.2)
    assert nav.avoid_zone(10.0 + AVOID_MEMORY) == (1.6, 1.0, 1.2)
    assert nav.avoid_zone(10.01 + AVOID_MEMORY) is None  # the sighting is too old
    off, _, _ = _navigator(evade_mask_radius=0.0)
    off.note_opponent(1.6, 1.0, 10.0)
    off.note_contact()
    assert off.avoid_zone(10.0) is None
    without, _, _ = _navigator(evade=False)
    without.note_opponent(1.6, 1.0, 10.0)
    without.note_contact()
    assert without.avoid_zone(10.0) is None


def test_the_mask_leaves_out_fetches_and_deliveries_near_the_rammer_only():
    env = gym.make("EurobotMissionFast-v0")
    env.reset(seed=3)
    base = env.unwrapped
    sim = base.sim
    layout = base.match.actions
    wm = sim.world_model
    crates = [c for c in wm.fetchable() if 1 <= c.id <= layout.crate_slots]
    assert len(crates) >= 8
    target = crates[0]
    full = layout.mask(wm, 1, 4, 50.0)
    assert full[target.id - 1]
    masked = layout.mask(wm, 1, 4, 50.0, avoid=(target.x, target.y, 0.3))
    for c in crates:
        near = math.hypot(c.x - target.x, c.y - target.y) < 0.3
        assert masked[c.id - 1] == (not near), c
    assert masked[layout.deliver_nest] and masked[layout.park] and masked[layout.scan]
    from eurobot_gym import rules
    pantry = next(iter(wm.pantries))  # the robot sees one from its nest
    px, py = rules.PANTRIES[pantry].centre
    assert full[layout.deliver0 + pantry]
    assert not layout.mask(wm, 1, 4, 50.0, avoid=(px, py, 0.1))[layout.deliver0 + pantry]
    # in the env: once touched, the mask the policy gets leaves the crate under the opponent out
    assert base.action_masks()[target.id - 1]
    sim.navigator.note_opponent(target.x, target.y, sim.time)
    assert base.action_masks()[target.id - 1]  # seen, never touched
    sim.navigator.note_contact()
    mask = base.action_masks()
    assert not mask[target.id - 1] and mask[layout.scan]
    np.testing.assert_array_equal(mask, layout.mask(wm, len(wm.carried()), 4, sim.time_left,
                                                    deliverable=sim.can_deliver_to,
                                                    avoid=(target.x, target.y, 1.2)))
    env.close()


def test_evade_mask_radius_is_checked():
    with pytest.raises(ConfigError, match=r"executor\.recovery\.evade_mask_radius"):
        make_config({"executor": {"recovery": {"evade_mask_radius": -0.1}}})
    assert make_config({"executor": {"recovery": {"evade_mask_radius": 0}}}).executor.recovery.evade_mask_radius == 0


def test_the_opponents_points_are_those_near_the_densest_one_as_numpy_picks_them():
    """The opponent in a scan's off-map points: those within 0.45 m of the point with the most such
    neighbours (the first of equals), as the numpy form picks them, on clusters with strays."""
    from eurobot_gym.mission import _OPPONENT_SPAN, _opponent_points

    def numpy_form(points):
        d2 = (points[:, None, 0] - points[None, :, 0]) ** 2 + (points[:, None, 1] - points[None, :, 1]) ** 2
        near = d2 <= _OPPONENT_SPAN * _OPPONENT_SPAN
        counts = near.sum(axis=1)
        k = int(np.argmax(counts))
        return points if counts[k] == len(points) else points[near[k]]

    rng = np.random.default_rng(3)
    whole = 0
    for _ in range(300):
        body = rng.uniform(0.3, 2.7, 2) + rng.uniform(-0.15, 0.15, (int(rng.integers(1, 40)), 2))
        strays = rng.uniform(0.0, 3.0, (int(rng.integers(0, 6)), 2))
        points = rng.permutation(np.vstack((body, strays)))
        got, want = _opponent_points(points), numpy_form(points)
        np.testing.assert_array_equal(got, want)
        whole += got is points
    assert 0 < whole < 300  # both cases occur: all points the opponent's, and strays left out
    one = np.array([[1.0, 1.0]])
    assert _opponent_points(one) is one
