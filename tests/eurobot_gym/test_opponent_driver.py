"""The scripted opponent's driver: it sees our robot where it is, not where it was at its last plan."""

from __future__ import annotations

from eurobot_gym.opponent import FOLLOW_RADIUS, DriveTask, OpponentDriver
from eurobot_gym.rules import Team
from eurobot_gym.world import TableWorld
from nav_core.costmap import LETHAL_OBSTACLE
from nav_core.geometry import Pose2D


def _driver(world: TableWorld) -> OpponentDriver:
    """Yellow's driver, sent across the table (a goal it will not reach in the test)."""
    def strategy(view):
        return DriveTask(Pose2D(1.5, 0.5), None, 0.05)
    return OpponentDriver(world, Team.YELLOW, strategy)


def test_between_replans_the_opponent_marks_our_robot_where_it_now_is_when_it_is_near():
    world = TableWorld()
    driver = _driver(world)
    world.teleport(Team.BLUE, Pose2D(1.5, 1.2, 0.0))
    driver.tick(0.05)  # the task begins: our robot marked at (1.5, 1.2), planned around
    cost = driver.navigator.costmap.cost_at
    assert cost(1.5, 1.2) == LETHAL_OBSTACLE
    yellow = world.robot_pose(Team.YELLOW)
    # our robot jumps to within FOLLOW_RADIUS of the opponent, long before its next replan (1 s)
    near = Pose2D(yellow.x + 0.6, yellow.y - 0.4, 0.0)
    assert (near.x - yellow.x) ** 2 + (near.y - yellow.y) ** 2 < FOLLOW_RADIUS ** 2
    world.teleport(Team.BLUE, near)
    world.step(0.05)
    driver.tick(0.05)
    assert cost(near.x, near.y) == LETHAL_OBSTACLE  # marked where it is
    assert cost(1.5, 1.2) < LETHAL_OBSTACLE  # and no longer where it was
    # far from the opponent it is left as marked until the next plan
    far = Pose2D(2.2, 0.5, 0.0)
    world.teleport(Team.BLUE, far)
    world.step(0.05)
    driver.tick(0.05)
    assert cost(far.x, far.y) < LETHAL_OBSTACLE and cost(near.x, near.y) == LETHAL_OBSTACLE
    # at the next replan it is marked wherever it is
    for _ in range(25):
        world.step(0.05)
        driver.tick(0.05)
    assert cost(far.x, far.y) == LETHAL_OBSTACLE


def test_a_rammer_plans_through_our_robot_and_never_marks_it():
    world = TableWorld()
    driver = OpponentDriver(world, Team.YELLOW, lambda view: DriveTask(
        Pose2D(view.other_pose.x, view.other_pose.y), None, 0.05, expires_after=1.0, ignore_other=True))
    yellow = world.robot_pose(Team.YELLOW)
    world.teleport(Team.BLUE, Pose2D(yellow.x + 0.6, yellow.y - 0.4, 0.0))
    for _ in range(5):
        world.step(0.05)
        driver.tick(0.05)
        assert driver.navigator.costmap.cost_at(yellow.x + 0.6, yellow.y - 0.4) < LETHAL_OBSTACLE
