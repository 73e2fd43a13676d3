"""Mission env benchmark: wall time of a 100 s match per registered id, masked random and greedy.

Run: ``python -m benchmarks.bench_env [--episodes N] [--env ID] [--first-seed S] [--profile ID
[--policy NAME] [--seed S]]``. Plays, per env id (or only ``--env``) and policy, ``--episodes`` matches (default 20, seeds from
:data:`FIRST_SEED` or ``--first-seed``, none of them the cheap opening seeds) in one process,
the opponent and the whole stack included, after a warm-up of each policy
(numba's first calls cost once a process, not once a match), and prints
the mean and the worst wall time of a match, with the slowest seed, the
process's CPU time (less sensitive than wall time to other loads on the
machine), and the real-time factor (sim seconds per wall second over all matches). Targets:
EurobotMission-v0 at most 2 s for every match and 1.2 s on average;
EurobotMissionFast-v0 at most 0.2 s on average, and for uniform random masked
actions at least 1000x real time. ``--profile ID`` prints where the time of
one match on that id goes (cProfile, by own time; greedy on seed 0 unless
``--policy`` and ``--seed`` say otherwise). ``--config FILE`` (a YAML file of
env config overrides, as ``python -m evaluate --config`` takes) times the ids
with those changes, to see what a change of rates or models would buy; the
figures then carry the file's name and no target (the targets are the
registered ids'). Each mean's note has the policy's mean score on the matches.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.support.report import Figure, format_table

FIRST_SEED = 40_000
# (mean, worst) wall time of a match [s]; None: no target
TARGET_S = {"EurobotMission-v0": (1.2, 2.0), "EurobotMissionFast-v0": (0.2, None)}
# real-time factor of uniform random masked actions [sim s / wall s]
TARGET_RTF = {"EurobotMissionFast-v0": 1000.0}


def play(env, policy, seed: int) -> tuple[float, int, float, float, float]:
    """One match: (wall time [s], decisions, sim time [s], CPU time of this process [s], final score)."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    obs, info = env.reset(seed=seed)
    n = 0
    done = False
    while not done:
        action, _ = policy.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        n += 1
    return time.perf_counter() - t0, n, info["sim_time_s"], time.process_time() - c0, float(info["score"])


def run(episodes: int = 20, env_ids: tuple[str, ...] | None = None, config: str | None = None,
        first_seed: int = FIRST_SEED) -> list[Figure]:
    import gymnasium as gym

    import eurobot_gym
    import policies
    from nav_core.config import read_yaml_mapping

    overrides = read_yaml_mapping(config) if config else None
    tag = f" (config {config})" if config else ""

    figures = []
    names = ("random", "greedy")
    seeds = range(first_seed, first_seed + episodes)
    for env_id in env_ids or eurobot_gym.ENV_IDS:
        if env_id not in eurobot_gym.ENV_IDS:
            raise ValueError(f"--env: unknown env id {env_id!r} (one of {', '.join(eurobot_gym.ENV_IDS)})")
        env = gym.make(env_id, config=overrides)
        # warm-up, once a process: numba compiles the physics loop and loads its cached kernels at
        # their first call, which a single match may not reach (a PLACE's keep-out, say)
        for name in names:
            pol = policies.make(name, env, seed=1)
            for seed in (997, 998, 999):
                play(env, pol, seed)
        mean_target, worst_target = (None, None) if config else TARGET_S.get(env_id, (None, None))
        for name in names:
            walls, decisions, sims, cpus, scores = [], [], [], [], []
            for seed in seeds:
                # random draws its actions from its own generator, seeded per match: the same matches every run
                pol = policies.make(name, env, seed=seed)
                w, n, sim, cpu, score = play(env, pol, seed)
                scores.append(score)
                walls.append(w)
                cpus.append(cpu)
                decisions.append(n)
                sims.append(sim)
            slowest = int(np.argmax(walls))
            rtf = sum(sims) / sum(walls)
            note = (f"{episodes} seeds from {first_seed}; {sum(decisions) / sum(walls):.1f} decisions/s, "
                    f"{np.mean(decisions):.0f} decisions/match; CPU time mean {np.mean(cpus):.3f} s; "
                    f"mean score {np.mean(scores):.1f}")
            label = f"{env_id}{tag}, {name}"
            figures.append(Figure(f"{label}: mean wall time of a 100 s match", float(np.mean(walls)), "s",
                                  mean_target, note=note))
            figures.append(Figure(f"{label}: worst wall time of a 100 s match", float(walls[slowest]), "s",
                                  worst_target, note=f"seed {seeds[slowest]} (CPU {cpus[slowest]:.3f} s); fastest "
                                  f"{min(walls):.3f} s; most CPU {max(cpus):.3f} s (seed {seeds[int(np.argmax(cpus))]})"))
            target_rtf = TARGET_RTF.get(env_id) if name == "random" and not config else None
            figures.append(Figure(f"{label}: real-time factor", rtf, "x", target_rtf,
                                  higher_is_better=True, note="sim s per wall s over all matches"))
        env.close()
    return figures


def profile(env_id: str, policy: str = "greedy", seed: int = 0, config: str | None = None) -> str:
    import cProfile
    import io
    import pstats

    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies
    from nav_core.config import read_yaml_mapping

    env = gym.make(env_id, config=read_yaml_mapping(config) if config else None)
    play(env, policies.make(policy, env, seed=1), 999)
    pol = policies.make(policy, env, seed=seed)
    prof = cProfile.Profile()
    prof.enable()
    play(env, pol, seed)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(20)
    return out.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="matches per env id and policy")
    parser.add_argument("--env", action="append", default=None, help="env id to run (repeatable; default: all)")
    parser.add_argument("--profile", default=None, help="env id to profile")
    parser.add_argument("--policy", default="greedy", help="policy of the profiled match (random or greedy)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the profiled match")
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED,
                        help=f"first seed of the timed matches (default {FIRST_SEED})")
    parser.add_argument("--config", default=None, metavar="YAML",
                        help="YAML file of env config overrides for every id (default: none; no targets then)")
    args = parser.parse_args()
    if args.profile:
        print(profile(args.profile, args.policy, args.seed, args.config))
        return
    env_ids = tuple(args.env) if args.env else None
    try:
        figures = run(args.episodes, env_ids, args.config, args.first_seed)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    print(format_table("Mission env (one process, whole stack and opponent included)", figures))


if __name__ == "__main__":
    main()
