"""How far an escape from a ramming opponent can take a policy: the ramming fault with the escape
done by an oracle.

    python -m benchmarks.ramming_ceiling [--seeds 40] [--first 2000] [--policies greedy heuristic]

EurobotMissionFast-v0 (ground-truth localization, so a teleported robot knows where it is), the
opponent's ``ram`` fault. Each condition is a tick observer that, after a control period in which
its trigger holds, teleports a robot onto the free spot farthest from the other one (on a 0.1 m
grid, :data:`SPOT_CLEARANCE` off the walls and every crate):

- ``shipped``: no oracle, the evasion as it is;
- ``robot at contact``: our robot, as soon as the footprints touch (within 5 mm);
- ``robot after 1 s``: our robot, once they have touched for 1 s in a row;
- ``robot within 0.6 m``: our robot, as soon as the centres are 0.6 m apart or less (so the
  robots never touch: the evasion, which waits for a contact, never runs);
- ``rammer within 0.6 m``: the rammer instead, farthest from our robot.

The oracle is a measuring device, not a behaviour: a perfect escape at next to no cost in time
(the observer runs after the period's sensing, so our stack steers one more control period, 50
ms, from where the robot was; the kidnap fault, which moves it before sensing, does not). It
prints, per policy, the fault-free mean and each condition's mean, worst match and share of the
fault-free mean.
"""

from __future__ import annotations

import argparse
import math
from multiprocessing import Pool

import numpy as np

CONDITIONS = ("shipped", "robot at contact", "robot after 1 s", "robot within 0.6 m", "rammer within 0.6 m")
SPOT_CLEARANCE = 0.3  # [m] from the static map's walls and from every crate's centre
NEAR = 0.6  # [m] centre distance of the "within" triggers
HOLD = 1.0  # [s] of contact before "robot after 1 s" acts


def _free_spots(costmap) -> np.ndarray:
    """Grid points 0.1 m apart with the static clearance, (N, 2) [m]."""
    xs, ys = np.meshgrid(np.arange(0.3, 2.71, 0.1), np.arange(0.3, 1.41, 0.1))
    pts = np.column_stack((xs.ravel(), ys.ravel()))
    keep = [costmap.static_clearance_at(float(x), float(y)) >= SPOT_CLEARANCE for x, y in pts]
    return pts[np.asarray(keep, dtype=bool)]


def _oracle(sim, condition: str) -> None:
    """Install the condition's tick observer on our robot's stack ``sim``."""
    from nav_core.geometry import Pose2D

    from .bench_faults import robots_touch

    world, team = sim.world, sim.team
    spots = _free_spots(sim.navigator.costmap)
    moved = team if condition.startswith("robot") else team.opponent
    state = {"since": None}

    def trigger() -> bool:
        a, b = world.robot_pose(team), world.robot_pose(team.opponent)
        if condition.endswith("0.6 m"):
            return math.hypot(a.x - b.x, a.y - b.y) <= NEAR
        touching = robots_touch(world, team)
        if condition == "robot at contact":
            return touching
        if not touching:
            state["since"] = None
            return False
        if state["since"] is None:
            state["since"] = world.time
        return world.time - state["since"] >= HOLD - 1e-9

    def observe(_messages) -> None:
        if not trigger():
            return
        other = world.robot_pose(moved.opponent)
        _, crates, _ = world.crate_positions()
        free = spots
        if len(crates):
            near = np.min(np.hypot(free[:, None, 0] - crates[None, :, 0], free[:, None, 1] - crates[None, :, 1]), axis=1)
            free = free[near >= SPOT_CLEARANCE]
        k = int(np.argmax(np.hypot(free[:, 0] - other.x, free[:, 1] - other.y)))
        pose = world.robot_pose(moved)
        target = Pose2D(float(free[k, 0]), float(free[k, 1]), pose.theta)
        world.teleport(moved, target)
        if moved is team:
            sim.odometry.skip_to(target)
        state["since"] = None

    sim.tick_observers.append(observe)


def play(args: tuple[str, str, int]) -> float:
    """One match: (policy, condition or "fault-free", seed) -> final score."""
    policy, condition, seed = args
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    faults = {} if condition == "fault-free" else {"opponent": {"behaviour": "ram"}}
    env = gym.make("EurobotMissionFast-v0", config={"faults": faults})
    pol = policies.make(policy, env)
    obs, info = env.reset(seed=seed)
    if condition not in ("fault-free", "shipped"):
        _oracle(env.unwrapped.sim, condition)
    done = False
    while not done:
        action, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
    env.close()
    return float(info["score"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=40, help="matches per condition and policy (default 40)")
    parser.add_argument("--first", type=int, default=2000, help="first seed (default 2000)")
    parser.add_argument("--policies", nargs="+", default=["greedy", "heuristic"], choices=["greedy", "heuristic"])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    if args.first < 0:
        parser.error(f"--first must be a seed, 0 or more, got {args.first}")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    seeds = range(args.first, args.first + args.seeds)
    rows = [(p, c) for p in args.policies for c in ("fault-free", *CONDITIONS)]
    jobs = [(p, c, s) for p, c in rows for s in seeds]
    with Pool(args.workers) as pool:
        scores = pool.map(play, jobs, chunksize=1)
    by_row = {row: scores[i * len(seeds):(i + 1) * len(seeds)] for i, row in enumerate(rows)}
    print(f"EurobotMissionFast-v0, ramming opponent, seeds {seeds[0]}-{seeds[-1]}")
    print("| policy | condition | mean score | worst | share of fault-free |")
    print("|---|---|---:|---:|---:|")
    for p, c in rows:
        s = by_row[(p, c)]
        base = float(np.mean(by_row[(p, "fault-free")]))
        share = "" if c == "fault-free" or base <= 0.0 else f"{np.mean(s) / base:.2f}"
        print(f"| {p} | {c} | {np.mean(s):.1f} | {min(s):.0f} | {share} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
