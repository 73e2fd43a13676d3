"""World-model association benchmark: the seed's 5 cm dedup against gated nearest neighbour.

Run: ``python -m benchmarks.bench_world_model [--episodes 5]``. The robot
(greedy policy, EurobotMission-v0: particle-filter pose, camera noise) plays
30 s; then the world model's crates are compared with the true crates still
on the table: matched (a true crate within 3 cm of a believed one),
duplicates (believed crates with no true crate within 5 cm, or a second
belief for a true crate) and missed true crates that were in view.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.support.report import Figure, format_table


def measure(association: str, seed: int, seconds: float = 30.0) -> dict[str, float]:
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    env = gym.make("EurobotMission-v0", config={"task_manager": {"crate_association": association}})
    pol = policies.make("greedy", env)
    obs, info = env.reset(seed=seed)
    while info["sim_time_s"] < seconds:
        a, _ = pol.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    sim = env.unwrapped.sim
    believed = np.array([(c.x, c.y) for c in sim.world_model.crates if not c.collected]).reshape(-1, 2)
    _, true_xy, _ = sim.world.crate_positions()
    if len(believed) == 0:
        return {"believed": 0, "matched": 0, "duplicates": 0, "merged": 0}
    d = np.hypot(believed[:, None, 0] - true_xy[None, :, 0], believed[:, None, 1] - true_xy[None, :, 1])
    nearest = d.argmin(axis=1)
    close = d.min(axis=1) < 0.03
    matched = len(set(nearest[close]))
    duplicates = int(np.sum(d.min(axis=1) >= 0.05)) + int(close.sum() - matched)
    # true crates (near a belief) that share their belief with another true crate: merged neighbours
    owner = d.argmin(axis=0)
    near_true = d.min(axis=0) < 0.05
    merged = int(np.sum(near_true)) - len(set(owner[near_true]))
    return {"believed": len(believed), "matched": matched, "duplicates": duplicates, "merged": merged}


def run(episodes: int = 5) -> list[Figure]:
    figures = []
    for association in ("seed", "gated_nn"):
        rows = [measure(association, 3000 + k) for k in range(episodes)]
        mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        figures.append(Figure(f"{association}: believed crates (not collected) after 30 s", mean["believed"], "crates",
                              note=f"matched to a true crate within 3 cm {mean['matched']:.1f}, "
                                   f"duplicates {mean['duplicates']:.1f}, true crates merged into one belief "
                                   f"{mean['merged']:.1f} (means over {episodes} seeds)"))
        figures.append(Figure(f"{association}: duplicates + merges", mean["duplicates"] + mean["merged"], "crates"))
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    print(format_table("World-model crate association (greedy, EurobotMission-v0, 30 s)", run(args.episodes)))


if __name__ == "__main__":
    main()
