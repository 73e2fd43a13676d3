"""Mission env benchmark: wall time of a 100 s match per registered id, masked random and greedy.

Run: ``python -m benchmarks.bench_env [--episodes N] [--profile ID]``. Prints,
per env id and policy, decisions per wall second, sim seconds per wall
second and the median wall time of a match (one core: one process, the
opponent and the whole stack included). Targets: EurobotMission-v0 <= 2 s,
EurobotMissionFast-v0 <= 0.2 s per match, after a warm-up of each policy
(numba's first calls cost once a process, not once a match). ``--profile ID`` prints where
the time of a greedy match on that id goes (cProfile, by own time).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.support.report import Figure, format_table

TARGET_S = {"EurobotMission-v0": 2.0, "EurobotMissionFast-v0": 0.2}


def play(env, policy, seed: int) -> tuple[float, int, float]:
    """One match: (wall time [s], decisions, sim time [s])."""
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    n = 0
    done = False
    while not done:
        action, _ = policy.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        n += 1
    return time.perf_counter() - t0, n, info["sim_time_s"]


def run(episodes: int = 3) -> list[Figure]:
    import gymnasium as gym

    import eurobot_gym
    import policies

    figures = []
    names = ("random", "greedy")
    for env_id in eurobot_gym.ENV_IDS:
        env = gym.make(env_id)
        # warm-up, once a process: numba compiles the physics loop and loads its cached kernels at
        # their first call, which a single match may not reach (a PLACE's keep-out, say)
        for name in names:
            pol = policies.make(name, env, seed=1)
            for seed in (997, 998):
                play(env, pol, seed)
        for name in names:
            pol = policies.make(name, env, seed=0)
            play(env, pol, 999)
            walls, decisions, sims = zip(*(play(env, pol, s) for s in range(episodes)))
            wall = statistics.median(walls)
            note = (f"{sum(decisions) / sum(walls):.1f} decisions/s, {sum(sims) / sum(walls):.0f} sim s per wall s, "
                    f"{np.mean(decisions):.0f} decisions/match")
            figures.append(Figure(f"{env_id}, {name}: wall time of a 100 s match", wall, "s",
                                  TARGET_S.get(env_id), note=note))
        env.close()
    return figures


def profile(env_id: str) -> str:
    import cProfile
    import io
    import pstats

    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    env = gym.make(env_id)
    pol = policies.make("greedy", env)
    play(env, pol, 999)
    prof = cProfile.Profile()
    prof.enable()
    play(env, pol, 0)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(20)
    return out.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--profile", default=None, help="env id to profile")
    args = parser.parse_args()
    if args.profile:
        print(profile(args.profile))
        return
    print(format_table("Mission env (one process, whole stack and opponent included)", run(args.episodes)))


if __name__ == "__main__":
    main()
