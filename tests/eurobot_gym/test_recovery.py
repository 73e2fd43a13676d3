"""Our robot's recovery: a failed plan or a blocked robot runs behaviours before the option fails.

Small cases checked by hand: a robot boxed in by marks that a clearing removes, a robot boxed in
by a known obstacle that goes away during the recovery, one that never goes away (the bound), a
robot with the opponent pressing on its front (a kinematic navigator, no physics), and the same
episode twice.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
from eurobot_gym.config import ExecutorConfig, RecoveryConfig, make_config
from eurobot_gym.messages import PoseStamped
from eurobot_gym.navigator import (RECOVERY_NAMES, NavGoal, Navigator, NavStatus, straight_move_free, touching,
                                   turn_free)
from nav_core.config import ConfigError
from nav_core.geometry import Pose2D, Twist2D, convex_polygons_overlap, wrap_angle
from nav_core.params import NavConfig


def _table_costmap():
    """The navigator's costmap of the empty table: its border is the ring of cells 2.98-3.00 m in x
    (and so on at the other sides), nothing else near the right border at y = 1."""
    return Navigator(NavConfig(), ExecutorConfig(), lidar_obstacles=False).costmap


def test_straight_moves_turns_and_touching_against_the_border_by_hand():
    """A 0.30 m square robot facing the right border (lethal from x = 2.98 m), checked by hand."""
    costmap = _table_costmap()
    at = Pose2D(2.78, 1.0, 0.0)  # front face at 2.93 m
    assert straight_move_free(costmap, at, 0.03)  # the face sweeps to 2.96 (plus a cell): clear
    assert not straight_move_free(costmap, at, 0.06)  # to 2.99: the border
    assert straight_move_free(costmap, at, -0.3)  # backwards: open table
    # a 45 degree turn swings a corner to 2.78 + 0.212 = 2.99 m: the border; 8 cm farther in, free
    assert not turn_free(costmap, at, math.pi / 4)
    assert turn_free(costmap, Pose2D(2.70, 1.0, 0.0), math.pi / 4)
    # touching: the border within 2 cells (4 cm) of the footprint
    assert not touching(costmap, at)  # 5 cm gap
    assert touching(costmap, Pose2D(2.80, 1.0, 0.0))  # 3 cm gap


def _turn_free_numpy(costmap, pose, angle, step=0.1):
    """turn_free written with numpy arrays, as it was before it was compiled: the reference."""
    from eurobot_gym.navigator import _TOUCH_CELLS, _any_lethal
    from nav_core.geometry import points_in_polygon

    samples = costmap.footprint_samples
    n = max(1, int(math.ceil(abs(angle) / step)))
    rel = angle * np.arange(1, n + 1) / n
    rc, rs = np.cos(rel)[:, None], np.sin(rel)[:, None]
    x = (rc * samples[:, 0] - rs * samples[:, 1]).ravel()
    y = (rs * samples[:, 0] + rc * samples[:, 1]).ravel()
    fp = np.asarray(costmap.config.footprint, dtype=np.float64)
    hl = float(np.max(np.abs(fp[:, 0])))
    outside = ~points_in_polygon(np.column_stack((x, y)), fp * ((hl + _TOUCH_CELLS * costmap.resolution) / hl))
    return not outside.any() or not _any_lethal(costmap, pose, np.column_stack((x[outside], y[outside])))


def test_the_compiled_turn_check_answers_as_the_numpy_one():
    """2,000 turns by the borders, by marked boxes and off the grid: the same answers as the numpy form,
    and both answers occur."""
    costmap = _table_costmap()
    rng = np.random.default_rng(7)
    for _ in range(12):
        x, y = rng.uniform(0.3, 2.7), rng.uniform(0.3, 1.7)
        costmap.mark_polygon(np.array([[x, y], [x + 0.05, y], [x + 0.05, y + 0.05], [x, y + 0.05]]))
    answers = []
    for _ in range(2000):
        pose = Pose2D(rng.uniform(-0.05, 3.05), rng.uniform(-0.05, 2.05), rng.uniform(-math.pi, math.pi))
        angle = rng.choice([rng.uniform(-math.pi, math.pi), rng.uniform(-0.2, 0.2), 0.0])
        got = turn_free(costmap, pose, angle)
        assert got == _turn_free_numpy(costmap, pose, angle), (pose, angle)
        answers.append(got)
    assert 200 < sum(answers) < 1800


def _first_fetch(env) -> int:
    """The first valid fetch action."""
    lay = env.unwrapped.actions
    mask = env.unwrapped.action_masks()
    fetch = [a for a in np.flatnonzero(mask) if a < lay.deliver0]
    assert fetch, "no crate known from the nest"
    return int(fetch[0])


def _box_in(sim, half: float = 0.24, thickness: float = 0.03) -> None:
    """Four walls of marked obstacle cells around the robot's true position, ``half`` [m] from it."""
    p = sim.world.robot_pose(sim.team)
    h, t = half, thickness
    costmap = sim.navigator.costmap
    for x0, y0, x1, y1 in ((-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t),
                           (-h - t, -h, -h, h), (h, -h, h + t, h)):
        costmap.mark_polygon(np.array([[p.x + x0, p.y + y0], [p.x + x1, p.y + y0],
                                       [p.x + x1, p.y + y1], [p.x + x0, p.y + y1]]))


def test_a_failed_first_plan_is_recovered_by_clearing_the_marks_around_the_robot():
    """Marks (spurious returns, say) all round the robot: the first plan fails; the old navigator
    failed the option at once, now the obstacle layer is cleared around the robot and it goes."""
    env = gym.make("EurobotMission-v0", config={"opponent": "none"})
    env.reset(seed=3)
    sim = env.unwrapped.sim
    a = _first_fetch(env)
    p = sim.estimate()
    ring = np.linspace(0, 2 * math.pi, 200, endpoint=False)
    sim.navigator.costmap.mark_points(np.column_stack((p.x + 0.25 * np.cos(ring), p.y + 0.25 * np.sin(ring))))
    assert not sim.navigator.planner.plan(p, Pose2D(1.5, 1.0)).ok  # boxed in
    _, _, _, _, info = env.step(a)
    assert info["recoveries"][0] == "clear"
    assert info["option_outcome"] == "reached", info["option_reason"]
    assert info["recoveries_total"]["clear"] >= 1
    assert list(info["recoveries_total"]) == [*RECOVERY_NAMES, "evade"]


def test_a_boxed_in_robot_recovers_once_the_obstacle_goes_and_names_its_behaviours():
    """A known obstacle boxes the robot in (the fast variant: no LiDAR layer to clear); it is
    removed 1.5 s into the option. The recovery runs (no clearing: nothing seen to doubt), a
    replan finds the way, the option succeeds; info names the behaviours in order and counts them."""
    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none"})
    env.reset(seed=3)
    sim = env.unwrapped.sim
    a = _first_fetch(env)
    _box_in(sim)
    t0 = sim.time

    def lift() -> None:
        if sim.time >= t0 + 1.5:
            sim.navigator.costmap.clear_obstacles()

    sim.frame_hook = lift
    _, _, _, _, info = env.step(a)
    assert info["option_outcome"] == "reached", info["option_reason"]
    ran = info["recoveries"]
    assert ran and set(ran) <= set(RECOVERY_NAMES) and "clear" not in ran and "escape" not in ran
    assert sum(info["recoveries_total"].values()) == len(ran)
    assert info["option_duration_s"] > 1.5


@pytest.mark.parametrize("max_time, max_attempts", [(6.0, 5), (2.0, 5), (6.0, 2)])
def test_an_impossible_goal_fails_within_the_recovery_bound(max_time, max_attempts):
    """Boxed in for good: every behaviour runs in vain and the option fails once max_attempts
    behaviours ran or max_time [s] went by in them, with the reason and the behaviours named."""
    env = gym.make("EurobotMissionFast-v0", config={
        "opponent": "none", "executor": {"recovery": {"max_time": max_time, "max_attempts": max_attempts}}})
    env.reset(seed=3)
    sim = env.unwrapped.sim
    a = _first_fetch(env)
    _box_in(sim)
    _, _, _, _, info = env.step(a)
    assert info["option_outcome"] == "failed"
    assert "recovery gave up" in info["option_reason"] and "no_path" in info["option_reason"]
    ran = info["recoveries"]
    assert 1 <= len(ran) <= max_attempts
    period = sim.config.executor.control_period
    assert info["option_duration_s"] <= max(max_time, sim.config.executor.failure_time) + 2 * period + 1e-9
    if len(ran) < max_attempts:
        assert f"max_time={max_time:g} s reached" in info["option_reason"]


def test_without_recovery_a_failed_first_plan_fails_at_once_as_before():
    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none", "executor": {"recovery": {"enabled": False}}})
    env.reset(seed=3)
    sim = env.unwrapped.sim
    a = _first_fetch(env)
    _box_in(sim)
    _, _, _, _, info = env.step(a)
    assert info["option_outcome"] == "failed" and info["option_reason"].startswith("no_path")
    assert info["recoveries"] == [] and info["recoveries_total"] == {"backup_turn": 0}
    assert info["option_duration_s"] == pytest.approx(sim.config.executor.failure_time, abs=0.051)


def _kinematic_run(nav: Navigator, pose: Pose2D, goal: NavGoal, opponent: tuple[float, float], dt: float,
                   limit: float = 20.0) -> tuple[list[tuple[float, Pose2D, Twist2D]], float]:
    """Drive ``nav`` on an ideal unicycle (no physics) until it is done; the opponent stays put."""
    now = 0.0
    nav.note_opponent(*opponent, now)
    nav.start(goal, pose, now)
    trace = []
    while nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING) and now < limit:
        nav.note_opponent(*opponent, now)  # seen every period
        cmd = nav.tick(pose, Twist2D(0.0, 0.0), now)
        trace.append((now, pose, cmd))
        th = pose.theta + cmd.omega * dt
        pose = Pose2D(pose.x + cmd.v * dt * math.cos(th), pose.y + cmd.v * dt * math.sin(th), th)
        now += dt
    return trace, now


def test_the_opponent_pressing_on_the_front_makes_the_robot_back_off_and_turn_away():
    """The opponent's footprint touches the robot's front and stands on the goal: the first plan
    fails, the first behaviour is the escape, which backs straight off (within the speed limits),
    then turns away from it; the goal then fails within the recovery's bound."""
    nav_cfg, executor = NavConfig(), ExecutorConfig()
    rec = RecoveryConfig()
    nav = Navigator(nav_cfg, executor, lidar_obstacles=False, recovery=rec)
    here = Pose2D(1.5, 1.0, 0.0)
    opp = (1.5 + 0.30, 1.0)  # 0.30 x 0.30 robots, face to face
    h = 0.15
    nav.set_known_obstacle(np.array([[opp[0] - h, opp[1] - h], [opp[0] + h, opp[1] - h],
                                     [opp[0] + h, opp[1] + h], [opp[0] - h, opp[1] + h]]))
    goal = NavGoal(PoseStamped(Pose2D(*opp), 0.0), 0.05)
    trace, end = _kinematic_run(nav, here, goal, opp, executor.control_period)
    assert nav.status is NavStatus.FAILED and "goal_blocked" in nav.failure and "recovery gave up" in nav.failure
    assert nav.recoveries[0] == "escape" and set(nav.recoveries) <= set(RECOVERY_NAMES)
    assert len(nav.recoveries) <= rec.max_attempts and end <= rec.max_time + 2 * executor.control_period
    first = trace[0][2]
    assert first.v < 0 and first.omega == 0.0  # straight back, away from the opponent
    ctl = nav_cfg.controller
    assert all(abs(c.v) <= ctl.desired_linear_vel + 1e-12 and abs(c.omega) <= ctl.rotate_to_heading_angular_vel + 1e-12
               for _, _, c in trace)
    # backed off the escape distance (within a control period's travel), then turned away
    k = next(i for i, (_, _, c) in enumerate(trace) if c.v >= 0)
    backed = trace[k][1]
    assert here.x - backed.x == pytest.approx(rec.escape_distance, abs=rec.escape_speed * executor.control_period + 0.006)
    turned = next(p for _, p, c in trace[k:] if c.v == 0.0 and c.omega == 0.0)
    assert abs(turned.theta) > 1.0  # the opponent is no longer ahead


def test_the_same_seed_and_actions_give_the_same_episode_recoveries_included():
    def run() -> list:
        env = gym.make("EurobotMissionFast-v0", config={"faults": {"opponent": {"behaviour": "ram"}}})
        obs, info = env.reset(seed=11)
        sim = env.unwrapped.sim
        _box_in(sim)
        t0 = sim.time
        sim.frame_hook = lambda: sim.navigator.costmap.clear_obstacles() if sim.time >= t0 + 1.0 else None
        out = []
        lay = env.unwrapped.actions
        for _ in range(6):
            mask = env.unwrapped.action_masks()
            a = int(np.flatnonzero(mask)[0]) if mask[:lay.deliver0].any() else lay.scan
            obs, r, term, trunc, info = env.step(a)
            out.append((obs.tobytes(), r, info["recoveries"], dict(info["recoveries_total"]), info["option_reason"],
                        info["sim_time_s"]))
        return out

    first, second = run(), run()
    assert first == second
    assert any(step[2] for step in first)  # recoveries did run


def test_recovery_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"executor\.recovery\.max_time"):
        make_config({"executor": {"recovery": {"max_time": -1.0}}})
    with pytest.raises(ConfigError, match=r"executor\.recovery\.behaviours\[1\]"):
        make_config({"executor": {"recovery": {"behaviours": ["clear", "dance"]}}})
    with pytest.raises(ConfigError, match=r"executor\.recovery\.behaviours"):
        make_config({"executor": {"recovery": {"behaviours": []}}})
    with pytest.raises(ConfigError, match=r"executor\.recovery\.max_attempts"):
        make_config({"executor": {"recovery": {"max_attempts": 0}}})
    cfg = make_config({"executor": {"recovery": {"behaviours": ["wait"], "wait_time": 0.5}}})
    assert cfg.executor.recovery.behaviours == ("wait",)


def test_the_evaluate_csv_counts_each_behaviour():
    from evaluate.runner import RECOVERY_FIELDS, RESULT_FIELDS, EpisodeSpec, run_episode

    assert RECOVERY_FIELDS == tuple(f"recoveries_{n}" for n in (*RECOVERY_NAMES, "evade"))
    row, _ = run_episode(EpisodeSpec("greedy", 3, "EurobotMissionFast-v0",
                                     {"faults": {"opponent": {"behaviour": "ram"}}}))
    assert set(RESULT_FIELDS) == set(row)
    assert row["recoveries"] == sum(row[f] for f in RECOVERY_FIELDS)
    assert row["recoveries"] > 0


@pytest.mark.parametrize("seed", range(6))
def test_compiled_lethal_check_is_the_numpy_one(seed):
    from eurobot_gym.navigator import _any_lethal, _lethal_at, _strip, _to_map

    costmap = _table_costmap()
    # an obstacle in the middle too, and robots near it and the borders, some off the table
    costmap.set_obstacle_polygon(np.array([[1.4, 0.9], [1.6, 0.9], [1.6, 1.1], [1.4, 1.1]]))
    rng = np.random.default_rng(seed)
    answers = set()
    for _ in range(200):
        pose = Pose2D(float(rng.uniform(-0.1, 3.1)), float(rng.uniform(-0.1, 2.1)), float(rng.uniform(-4, 4)))
        pts = _strip(costmap, float(rng.choice([-0.3, -0.05, 0.03, 0.1, 0.4])))
        if seed % 2:
            pts = costmap.footprint_samples * float(rng.uniform(0.5, 1.5))
        expected = len(_lethal_at(costmap, _to_map(pose, pts))) > 0
        assert _any_lethal(costmap, pose, pts) is expected
        answers.add(expected)
    assert answers == {True, False}


def _square(cx: float, cy: float, half: float = 0.15) -> np.ndarray:
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def test_the_opponents_back_up_and_turn_checks_its_whole_motion():
    """The scripted opponent's recovery (BackUpAndTurn, no sequence) backs up only where its rear
    face stays clear over the whole move, and turns only where its corners do: another robot 0.40 m
    behind it (its centre's end point 0.28 m clear of that robot's centre, but the rear face would
    reach its padded mark) stops the backup and leaves the turn; a robot beside it, 0.36 m away,
    stops the turn."""
    exe = ExecutorConfig(recovery=RecoveryConfig(enabled=False))
    nav = Navigator(NavConfig(), exe, lidar_obstacles=False)
    rec = nav.recovery
    assert rec.name == "backup_turn"
    pose = Pose2D(1.5, 1.0, 0.0)
    backup = Twist2D(-exe.recovery_backup_speed, 0.0)

    def first_commands():
        rec.reset()
        assert rec.begin(nav, pose, 0.0, "blocked")
        return [cmd for _, cmd in rec._segments]

    assert first_commands()[0] == backup  # the open table: back up, then turn
    assert len(first_commands()) == 2
    nav.set_known_obstacle(_square(1.5 - 0.40, 1.0))  # a robot right behind: no backup
    commands = first_commands()
    assert backup not in commands and len(commands) == 1 and commands[0].v == 0.0
    nav.set_known_obstacle(_square(1.5 - 0.56, 1.0))  # 0.56 m behind: the 0.12 m backup is clear
    assert first_commands()[0] == backup
    nav.set_known_obstacle(_square(1.5, 1.0 + 0.36))  # beside it: backing is clear, a turn is not
    assert first_commands() == [backup]


def test_the_turn_onto_a_faced_goal_is_checked_and_counts_as_blocked():
    """There but not yet facing the goal's heading, the navigator turns on the spot only where the
    footprint's corners stay off the costmap's lethal cells (another robot stood beside the
    approach pose after it was planned): blocked, it stands, and after blocked_patience a recovery
    runs, as for a blocked path. Without the other robot it turns."""
    exe = ExecutorConfig(recovery=RecoveryConfig(enabled=False))
    pose = Pose2D(1.5, 1.0, 0.0)
    goal = NavGoal(PoseStamped(Pose2D(1.5, 1.0, math.pi / 2), 0.0), 0.04, face=True, yaw_tolerance=0.12)
    for beside, turns in ((None, True), (_square(1.5 + 0.33, 1.0), False)):
        nav = Navigator(NavConfig(), exe, lidar_obstacles=False)
        if beside is not None:
            nav.set_known_obstacle(beside)
        nav.start(goal, pose, 0.0)
        cmd = nav.tick(pose, Twist2D(0.0, 0.0), 0.0)
        assert (cmd.omega != 0.0) is turns and cmd.v == 0.0
        if not turns:
            assert nav.status is NavStatus.DRIVING
            t = 0.0
            while nav.status is NavStatus.DRIVING and t < 1.0:
                t += 0.05
                cmd = nav.tick(pose, Twist2D(0.0, 0.0), t)
            # the recovery (back up, then the turn only where it is free) began after the patience
            assert nav.status is NavStatus.RECOVERING and t >= exe.blocked_patience - 1e-9
            assert nav.recoveries == ["backup_turn"] and cmd.v < 0.0


def test_a_scan_beside_the_other_robot_does_not_sweep_into_it():
    """The scan option turns in place only while its corners stay off the costmap's marks: beside
    the opponent (0.33 m, centre to centre) it fails at once, naming why, and touches nothing; in
    the open it turns its whole angle."""
    from eurobot_gym.mission import Option, OptionKind, OptionOutcome
    from eurobot_gym.world import ContactKind

    env = gym.make("EurobotMissionFast-v0", config={"opponent": "none"})
    env.reset(seed=0)
    sim = env.unwrapped.sim
    sim.world.teleport(sim.team, Pose2D(1.5, 1.0, 0.0))
    sim.world.teleport(sim.team.opponent, Pose2D(1.5, 1.0 + 0.33, 0.0))
    sim.odometry.skip_to(sim.world.robot_pose(sim.team))
    sim.navigator.set_known_obstacle(sim.world.robot_footprint(sim.team.opponent))
    report = sim.run(Option(OptionKind.SCAN, 0))
    # at once: within the first period or two (the estimate catches up with the teleport at a sense)
    assert report.outcome is OptionOutcome.FAILED and re.fullmatch(
        r"scan blocked after \d deg: the turn would sweep into an obstacle", report.reason), report.reason
    assert sim.world.contacts[ContactKind.ROBOT_ROBOT] == 0
    sim.world.teleport(sim.team.opponent, Pose2D(2.5, 0.4, 0.0))
    sim.navigator.set_known_obstacle(sim.world.robot_footprint(sim.team.opponent))
    report = sim.run(Option(OptionKind.SCAN, 0))
    assert report.outcome is OptionOutcome.REACHED
    assert report.duration == pytest.approx(sim.config.executor.scan_angle / sim.config.executor.scan_rate, abs=0.06)


def test_the_opponents_back_up_ends_when_the_other_robot_comes_behind_it():
    """BackUpAndTurn checks the rest of its move every period, as at its start: free when it
    began, the back-up ends (the navigator replans) once another robot stands behind it."""
    exe = ExecutorConfig(recovery=RecoveryConfig(enabled=False))
    nav = Navigator(NavConfig(), exe, lidar_obstacles=False)
    rec = nav.recovery
    pose = Pose2D(1.5, 1.0, 0.0)
    backup = Twist2D(-exe.recovery_backup_speed, 0.0)
    for other_comes in (False, True):
        nav.set_known_obstacle(_square(0.4, 0.4))  # far away
        rec.reset()
        assert rec.begin(nav, pose, 0.0, "blocked")
        assert rec.command(nav, pose, 0.0) == backup
        if other_comes:
            nav.set_known_obstacle(_square(1.5 - 0.40, 1.0))
        cmd = rec.command(nav, pose, 0.05)
        assert (cmd is None) is other_comes and (other_comes or cmd == backup)


def _overlap(a, b):
    """Whether two convex polygons overlap by more than 1 mm."""
    return convex_polygons_overlap(a, b, 1e-3)


def _footprint_at(pose: Pose2D, half: float = 0.15) -> np.ndarray:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    return np.array([[pose.x + c * x - s * y, pose.y + s * x + c * y]
                     for x, y in ((half, half), (-half, half), (-half, -half), (half, -half))])


@pytest.mark.parametrize("monitor", [False, True])
def test_the_collision_monitor_keeps_a_robot_beside_another_from_turning_into_it(monitor):
    """Another robot stands 1 cm beside ours, the goal ahead and to that side: the costmap's checks leave
    out what lies within two cells of the footprint (a robot touching a wall may turn away from
    it), so the recovery's turns in place swept a corner into the other robot; the collision
    monitor, which checks every command against its outline as it is, lets none do."""
    from dataclasses import replace

    nav_cfg = NavConfig()
    nav_cfg = replace(nav_cfg, collision_monitor=replace(nav_cfg.collision_monitor, enabled=monitor))
    executor = ExecutorConfig()
    nav = Navigator(nav_cfg, executor, lidar_obstacles=False, recovery=RecoveryConfig())
    here = Pose2D(1.5, 1.0, 0.0)
    other = _square(1.5, 1.0 + 0.31)
    nav.set_known_obstacle(other)
    goal = NavGoal(PoseStamped(Pose2D(2.1, 1.2), 0.0), 0.05)
    trace, _ = _kinematic_run(nav, here, goal, (1.5, 1.31), executor.control_period, limit=8.0)
    dt = executor.control_period
    hit = False
    for _, pose, cmd in trace:  # each period's motion, sampled finely
        for f in np.linspace(0.0, 1.0, 11):
            th = pose.theta + cmd.omega * dt * f
            p = Pose2D(pose.x + cmd.v * dt * f * math.cos(th), pose.y + cmd.v * dt * f * math.sin(th), th)
            hit = hit or _overlap(_footprint_at(p), other)
    assert hit is not monitor
    if monitor:
        assert any(c.v != 0.0 or c.omega != 0.0 for _, _, c in trace)  # it still moved (out along the face)


def test_the_monitor_takes_only_the_confirmed_returns_of_a_scan():
    """On the LiDAR variant the collision monitor gets the scan's returns on the other robot, but
    only those the obstacle layer holds as confirmed: a stray return (a mixed pixel, a spurious
    one) beside the robot stops nothing; a confirmed one does."""
    nav = Navigator(NavConfig(), ExecutorConfig(), lidar_obstacles=True, recovery=RecoveryConfig())
    here = Pose2D(1.5, 1.0, 0.0)
    stray = np.array([[1.5 + 0.17, 1.0], [1.5 + 0.17, 1.01]])  # 2 cm ahead of the front face
    nav.note_obstacle_points(stray)
    assert nav.monitor.empty and nav.monitor_allows(here, Twist2D(0.2, 0.0))
    nav.costmap.mark_points(stray)  # as the obstacle layer marks a confirmed return
    nav.note_obstacle_points(stray)
    assert not nav.monitor.empty and not nav.monitor_allows(here, Twist2D(0.2, 0.0))
    assert nav.monitor_allows(here, Twist2D(-0.2, 0.0))
    nav.note_obstacle_points(None)  # not seen in the next scan
    assert nav.monitor.empty


def test_a_robot_on_the_border_is_released_by_an_arc_that_frees_its_footprint():
    """A 0.30 m square robot whose corner lies on the bottom border (lethal up to y = 0.02 m) at a
    shallow angle, as a recovery left one in a match: no turn is free and the path's first move is
    a turn, which the wall stops. release_arc finds an arc that never puts more of the footprint
    on the border and ends with less of it there; the escape takes it only with escape_release."""
    from eurobot_gym.navigator import Arc, Escape, _footprint_state, arc_poses, release_arc

    costmap = _table_costmap()
    on_wall = Pose2D(1.5, 0.172, 0.19)  # lowest corner at y = 0.172 - 0.15 (cos + sin 0.19) = -0.004 m
    on0, _ = _footprint_state(costmap, on_wall)
    assert on0 > 0 and touching(costmap, on_wall)
    assert not turn_free(costmap, on_wall, 0.6) and not turn_free(costmap, on_wall, -0.6)
    rec = RecoveryConfig()
    v, omega = release_arc(costmap, on_wall, rec.escape_distance, rec.escape_speed)
    assert abs(v) == rec.escape_speed
    times = rec.escape_distance / rec.escape_speed * np.arange(1, 16) / 15
    states = [_footprint_state(costmap, Pose2D(*map(float, p))) for p in arc_poses(on_wall, v, omega, times)]
    assert all(on <= on0 for on, _ in states) and states[-1][0] < on0
    # off the wall there is nothing to release
    assert release_arc(costmap, Pose2D(1.5, 1.0, 0.0), rec.escape_distance, rec.escape_speed) is None

    nav_cfg, executor = NavConfig(), ExecutorConfig()
    goal = NavGoal(PoseStamped(Pose2D(1.4, 0.8, 0.0), 0.0), 0.05)
    plans = {}
    for release in (False, True):
        cfg = RecoveryConfig(escape_release=release)
        nav = Navigator(nav_cfg, executor, lidar_obstacles=False, recovery=cfg)
        nav.start(goal, on_wall, 0.0)
        plans[release] = Escape(cfg).plan(nav, on_wall, 0.0)
    assert plans[False] is None or not any(isinstance(m, Arc) for m in plans[False])
    assert len(plans[True]) == 1 and isinstance(plans[True][0], Arc)
    arc = plans[True][0]
    assert (arc.v, arc.omega) == (v, omega)
    # the arc's commands, on an ideal unicycle, take the footprint off the border
    pose, now, dt = on_wall, 0.0, executor.control_period
    while (cmd := arc.command(nav, pose, now)) is not None and now < 5.0:
        th = pose.theta + cmd.omega * dt
        pose = Pose2D(pose.x + cmd.v * dt * math.cos(th), pose.y + cmd.v * dt * math.sin(th), th)
        now += dt
    assert _footprint_state(costmap, pose)[0] < on0 and now < 2.0


def _held_run(nav: Navigator, pose: Pose2D, goal: NavGoal, obstacle: np.ndarray, dt: float,
              limit: float = 15.0) -> tuple[Pose2D, float, bool]:
    """Drive ``nav`` on an ideal unicycle among an obstacle the costmap does not show: a period whose
    motion would bring the footprint onto it does not happen (the robot is held, as by a crate
    that does not give way). Returns the last pose, the time and whether the robot was held."""
    now, held = 0.0, False
    nav.start(goal, pose, now)
    while nav.status in (NavStatus.DRIVING, NavStatus.RECOVERING) and now < limit:
        cmd = nav.tick(pose, Twist2D(0.0, 0.0), now)
        th = pose.theta + cmd.omega * dt
        moved = Pose2D(pose.x + cmd.v * dt * math.cos(th), pose.y + cmd.v * dt * math.sin(th), th)
        now += dt
        if _overlap(_footprint_at(moved), obstacle):
            held = True
        else:
            pose = moved
    return pose, now, held


def test_a_robot_held_within_a_goals_stall_tolerance_has_arrived():
    """A crate to pick lies against something that holds it (a wall): the robot's front touches it
    0.23 m from the crate's centre, outside the fetch's 0.215 m tolerance, and can come no nearer.
    With a stall tolerance of 0.24 m the robot, stuck there for progress_timeout, has arrived (the
    gripper reaches 0.25 m); without one it recovers, and one held farther off recovers too."""
    exe = ExecutorConfig()
    crate = (1.5 + 0.23, 1.0)
    holder = _square(crate[0] - 0.075 + 0.005, crate[1], 0.005)  # the crate's near end, held fast
    for stall, start_x, arrives in ((0.24, 1.5, True), (0.0, 1.5, False), (0.24, 1.45, False)):
        wall = _square(holder[0, 0] - (1.5 - start_x) + 0.005, crate[1], 0.005) if start_x != 1.5 else holder
        nav = Navigator(NavConfig(), exe, lidar_obstacles=False)
        goal = NavGoal(PoseStamped(Pose2D(*crate), 0.0), 0.215, stall_tolerance=stall)
        pose, now, held = _held_run(nav, Pose2D(start_x, 1.0, 0.0), goal, wall, exe.control_period, limit=4.0)
        assert held  # the robot did push against it
        if arrives:
            assert nav.status is NavStatus.ARRIVED and not nav.recoveries
            assert math.hypot(pose.x - crate[0], pose.y - crate[1]) <= 0.24
            assert now <= exe.progress_timeout + 1.0
        else:
            assert nav.status is NavStatus.RECOVERING or nav.recoveries, (nav.status, nav.recoveries)


def test_the_fetch_asks_for_the_stall_tolerance_only_with_pick_when_stalled(monkeypatch):
    """executor.pick_when_stalled gives the fetch's goal a stall tolerance of the gripper's reach
    less 1 cm (0.24 m); off, none."""
    got = {}
    start = Navigator.start

    def spy(self, goal, pose, now):
        got.setdefault("goal", goal)
        return start(self, goal, pose, now)

    monkeypatch.setattr(Navigator, "start", spy)
    for on, expected in ((True, 0.24), (False, 0.0)):
        got.clear()
        env = gym.make("EurobotMissionFast-v0", config={"executor": {"pick_when_stalled": on}})
        env.reset(seed=3)
        env.step(_first_fetch(env))
        reach = env.unwrapped.config.world.gripper.reach
        assert got["goal"].stall_tolerance == pytest.approx(expected if not on else reach - 0.01)
        assert not on or got["goal"].stall_tolerance > got["goal"].tolerance


def test_a_faced_goal_whose_last_turn_is_held_is_come_at_again_along_its_heading():
    """The approach pose of a delivery, reached facing 56 degrees off its heading, with a crate
    already in the pantry 0.2 m ahead of it on that heading (the costmap spares it while the robot
    delivers there): the turn onto the heading swings a corner into the crate and is held. The
    reapproach backs off, goes to the point behind the goal on its heading, turns there and drives
    in: the robot arrives facing the goal, its footprint never on the crate."""
    from eurobot_gym.navigator import Drive, Reapproach, Turn

    goal_pose = Pose2D(1.5, 1.0, math.pi / 4)
    crate = _square(1.5 + 0.2 * math.cos(math.pi / 4), 1.0 + 0.2 * math.sin(math.pi / 4), 0.01)
    start = Pose2D(1.5, 1.0, 1.77)
    assert not _overlap(_footprint_at(start), crate) and not _overlap(_footprint_at(goal_pose), crate)
    goal = NavGoal(PoseStamped(goal_pose, 0.0), 0.04, face=True, yaw_tolerance=0.12)
    rec = RecoveryConfig(behaviours=("reapproach", "escape", "clear", "backup", "spin", "wait"))
    exe = ExecutorConfig(recovery=rec)
    nav = Navigator(NavConfig(), exe, lidar_obstacles=False, recovery=rec)
    nav.start(goal, start, 0.0)
    moves = Reapproach(rec).plan(nav, start, 0.0)
    assert [type(m) for m in moves] == [Drive, Turn, Drive, Turn, Drive]
    assert moves[0].distance == pytest.approx(-rec.backup_distance) and moves[-1].distance == rec.backup_distance
    # where it does not apply: a goal not faced, the robot not yet there, or already facing it
    for g, p in ((NavGoal(PoseStamped(goal_pose, 0.0), 0.04), start),
                 (goal, Pose2D(1.4, 1.0, 1.77)), (goal, Pose2D(1.5, 1.0, math.pi / 4 + 0.05))):
        nav.start(g, p, 0.0)
        assert Reapproach(rec).plan(nav, p, 0.0) is None

    nav = Navigator(NavConfig(), exe, lidar_obstacles=False, recovery=rec)
    pose, now, held = _held_run(nav, start, goal, crate, exe.control_period)
    assert held and nav.status is NavStatus.ARRIVED and nav.recoveries[0] == "reapproach"
    assert abs(wrap_angle(pose.theta - goal_pose.theta)) <= 0.12
    assert math.hypot(pose.x - goal_pose.x, pose.y - goal_pose.y) <= 0.04 and now < 8.0
