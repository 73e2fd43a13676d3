"""World-model benchmark: the crate association (seed's 5 cm box, gated nearest neighbour) and negative evidence.

Run: ``python -m benchmarks.bench_world_model [--quick] [--episodes N]``
(20 seeds from 3000; ``--quick``: 5). The robot (greedy policy,
EurobotMission-v0: particle-filter pose, camera noise, greedy opponent)
plays 30 s; then the world model's crates on the floor are compared with the
true crates still on the table:

* matched: true crates with a belief within 3 cm;
* duplicates: beliefs with no true crate within 5 cm, or a second belief
  within 3 cm of a true crate; merged: true crates sharing their nearest
  belief (within 5 cm) with another;
* ghosts: beliefs with no true crate within 12 cm (the mission's
  ``_crate_to_grab`` tolerance: a fetch there finds nothing to grab);
* wrongly dropped: crates dropped by negative evidence while a true crate
  lay within 3 cm of the belief and no other belief within 3 cm of it
  (counted over the 30 s, at the instant of the drop);
* failed fetches: FETCH options that failed or timed out, and the match
  time they took.

Four world models, each built where the mission builds its own, with the
env's camera and robot (``_world_model_as``): ``seed`` (the seed's rule;
forgetting off by default, so the seed's behaviour), ``seed + forget``,
``gated_nn`` (the env's default; forgetting on by default) and ``gated_nn,
no forget``. Figures are the mean over the seeds,
with the worst seed in the note. 20 seeds take about 40 s on the
project's machine.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from benchmarks.support.report import Figure, format_table

VARIANTS: dict[str, dict[str, Any]] = {
    "seed": {"association": "seed"},
    "seed + forget": {"association": "seed", "forget": True},
    "gated_nn": {"association": "gated_nn"},
    "gated_nn, no forget": {"association": "gated_nn", "forget": False},
}
FIRST_SEED = 3000
SECONDS = 30.0


@contextlib.contextmanager
def _world_model_as(variant: dict[str, Any], config: Any) -> Iterator[None]:
    """Have the mission build the variant's world model, given the camera and the robot of the env's
    ``config`` unless the mission passes its own."""
    from eurobot_gym import mission

    real = mission.WorldModel

    def build(team: Any, association: str, gate: float, **given: Any) -> Any:
        given.setdefault("camera", config.sensors.camera)
        given.setdefault("robot", config.world.robot)
        if "forget" in variant:
            given["forget"] = variant["forget"]
        return real(team, variant["association"], gate, **given)

    mission.WorldModel = build
    try:
        yield
    finally:
        mission.WorldModel = real


def measure(variant: str, seed: int, seconds: float = SECONDS) -> dict[str, float]:
    """The figures of one match of ``seconds`` with the world model ``VARIANTS[variant]``."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from eurobot_gym.world_model import DropReason

    spec = VARIANTS[variant]
    env = gym.make("EurobotMission-v0", config={"task_manager": {"crate_association": spec["association"]}})
    pol = policies.make("greedy", env)
    with _world_model_as(spec, env.unwrapped.config):
        obs, info = env.reset(seed=seed)
    sim = env.unwrapped.sim
    wm = sim.world_model
    wrong_drops = [0]
    checked = [0]

    def check_drops() -> None:  # at the instant of each drop: was a true crate there, left with no belief?
        if len(wm.dropped) == checked[0]:
            return
        _, true_xy, _ = sim.world.crate_positions()
        floor = np.array([(c.x, c.y) for c in wm.crates if not c.collected]).reshape(-1, 2)
        for d in wm.dropped[checked[0]:]:
            if len(true_xy) == 0:
                break
            gap = np.hypot(true_xy[:, 0] - d.belief.x, true_xy[:, 1] - d.belief.y)
            k = int(gap.argmin())
            if gap[k] < 0.03 and not np.any(np.hypot(floor[:, 0] - true_xy[k, 0], floor[:, 1] - true_xy[k, 1]) < 0.03):
                wrong_drops[0] += 1
        checked[0] = len(wm.dropped)

    sim.frame_hook = check_drops
    failed_fetches, failed_time = 0, 0.0
    while info["sim_time_s"] < seconds:
        a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, term, trunc, info = env.step(a)
        if info["option"].startswith("fetch") and info["option_outcome"] in ("failed", "timeout"):
            failed_fetches += 1
            failed_time += info["option_duration_s"]
        if term or trunc:
            break
    believed = np.array([(c.x, c.y) for c in wm.crates if not c.collected]).reshape(-1, 2)
    _, true_xy, _ = sim.world.crate_positions()
    out = {"believed": float(len(believed)), "matched": 0.0, "duplicates": 0.0, "merged": 0.0, "ghosts": 0.0,
           "wrongly_dropped": float(wrong_drops[0]), "dropped": float(len(wm.dropped)),
           "dropped_under_robot": float(sum(d.reason is DropReason.UNDER_ROBOT for d in wm.dropped)),
           "dropped_after_opponent": float(sum(d.reason is DropReason.UNSEEN_AFTER_OPPONENT for d in wm.dropped)),
           "failed_fetches": float(failed_fetches), "failed_fetch_time": failed_time}
    if len(believed) == 0 or len(true_xy) == 0:
        out["ghosts"] = out["duplicates"] = float(len(believed))
        return out
    d = np.hypot(believed[:, None, 0] - true_xy[None, :, 0], believed[:, None, 1] - true_xy[None, :, 1])
    nearest = d.argmin(axis=1)
    close = d.min(axis=1) < 0.03
    matched = len(set(nearest[close]))
    duplicates = int(np.sum(d.min(axis=1) >= 0.05)) + int(close.sum() - matched)
    # true crates (near a belief) that share their belief with another true crate: merged neighbours
    owner = d.argmin(axis=0)
    near_true = d.min(axis=0) < 0.05
    merged = int(np.sum(near_true)) - len(set(owner[near_true]))
    out.update(matched=float(matched), duplicates=float(duplicates), merged=float(merged),
               ghosts=float(np.sum(d.min(axis=1) >= 0.12)))
    return out


def _mean_worst(rows: list[dict[str, float]], seeds: list[int], key: str, higher_is_worse: bool = True) -> str:
    values = [r[key] for r in rows]
    k = int(np.argmax(values) if higher_is_worse else np.argmin(values))
    return f"mean {np.mean(values):.2f}, worst {values[k]:g} (seed {seeds[k]})"


def run(episodes: int = 20, variants: tuple[str, ...] = tuple(VARIANTS)) -> list[Figure]:
    """Figures per variant over ``episodes`` seeds: means, with the worst seed in the notes."""
    seeds = [FIRST_SEED + k for k in range(episodes)]
    figures = []
    for variant in variants:
        rows = [measure(variant, s) for s in seeds]
        for r in rows:
            r["dup_merge"] = r["duplicates"] + r["merged"]

        def mean(key: str) -> float:
            return float(np.mean([r[key] for r in rows]))

        n = f"over {episodes} seeds"
        figures += [
            Figure(f"{variant}: duplicates + merges", mean("dup_merge"), "crates",
                   note=f"{_mean_worst(rows, seeds, 'dup_merge')}; duplicates {mean('duplicates'):.2f}, "
                        f"merges {mean('merged'):.2f}; {n}"),
            Figure(f"{variant}: true crates matched within 3 cm", mean("matched"), "crates",
                   note=f"{_mean_worst(rows, seeds, 'matched', higher_is_worse=False)}; "
                        f"believed on the floor {mean('believed'):.2f}"),
            Figure(f"{variant}: ghost beliefs (no crate within 12 cm)", mean("ghosts"), "crates",
                   note=_mean_worst(rows, seeds, "ghosts")),
            Figure(f"{variant}: true crates wrongly dropped", mean("wrongly_dropped"), "crates",
                   note=f"{_mean_worst(rows, seeds, 'wrongly_dropped')}; dropped in all {mean('dropped'):.2f} "
                        f"({mean('dropped_under_robot'):.2f} under our robot, "
                        f"{mean('dropped_after_opponent'):.2f} after the opponent)"),
            Figure(f"{variant}: failed fetches in 30 s", mean("failed_fetches"), "options",
                   note=f"{_mean_worst(rows, seeds, 'failed_fetches')}; "
                        f"they took {mean('failed_fetch_time'):.1f} s on average"),
        ]
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=None, help="seeds from 3000 (default 20)")
    parser.add_argument("--quick", action="store_true", help="5 seeds")
    parser.add_argument("--variant", action="append", choices=tuple(VARIANTS), help="only these (repeatable)")
    args = parser.parse_args()
    episodes = args.episodes if args.episodes is not None else (5 if args.quick else 20)
    variants = tuple(args.variant) if args.variant else tuple(VARIANTS)
    print(format_table(f"World model (greedy, EurobotMission-v0, {SECONDS:g} s)", run(episodes, variants)))


if __name__ == "__main__":
    main()
