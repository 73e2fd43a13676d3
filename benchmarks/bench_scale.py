"""Training throughput: Ray RLlib PPO with 1 and 2 env runners against stable-baselines3, same env, same PPO.

Run (in the scale install, ``make setup-scale``):
``.venv-scale/bin/python -m benchmarks.bench_scale [--decisions 1024]``.
Prints decisions per wall second of training (env stepping and PPO updates
together) on EurobotMissionFast-v0 for stable-baselines3's MaskablePPO with
1 env (in process) and 2 envs (SubprocVecEnv), and for RLlib's PPO with the
action-masking module and 1 or 2 env runners of 1 env each (local Ray
instance, learner in the driver). Same hyperparameters for all: 128
decisions per env per update, minibatch 128, 4 epochs, [256, 256] tanh
networks. One warm-up update is left out of each timing. The ratio column
compares with stable-baselines3 on 1 env, measured in the same run.
Without Ray installed, only the stable-baselines3 figures are measured.
"""

from __future__ import annotations

import argparse
import time

from benchmarks.support.report import Figure, format_table

ENV_ID = "EurobotMissionFast-v0"
N_STEPS = 128
PPO = {"learning_rate": 3e-4, "n_steps": N_STEPS, "batch_size": 128, "n_epochs": 4, "net_arch": [256, 256]}


def sb3_rate(n_envs: int, decisions: int) -> float:
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from train.run import make_env_fn

    torch.set_num_threads(1)
    fns = [make_env_fn(ENV_ID, {}, 100 + i) for i in range(n_envs)]
    vec = SubprocVecEnv(fns, start_method="fork") if n_envs > 1 else DummyVecEnv(fns)
    model = MaskablePPO("MlpPolicy", vec, learning_rate=PPO["learning_rate"], n_steps=N_STEPS,
                        batch_size=PPO["batch_size"], n_epochs=PPO["n_epochs"],
                        policy_kwargs={"net_arch": PPO["net_arch"]}, seed=0, device="cpu", verbose=0)
    model.learn(N_STEPS * n_envs)  # warm-up update
    t0 = time.perf_counter()
    model.learn(decisions, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    done = model.num_timesteps - N_STEPS * n_envs
    vec.close()
    return done / wall


def rllib_rate(runners: int, decisions: int) -> float:
    from nav_core.config import from_mapping
    from train.config import TrainConfig
    from train.rllib_backend import _steps, build_algorithm_config

    cfg = from_mapping(TrainConfig, {"backend": "rllib", "env_id": ENV_ID, "ppo": PPO,
                                     "rllib": {"num_env_runners": runners, "num_envs_per_env_runner": 1}})
    algo = build_algorithm_config(cfg, seed=0).build_algo()
    try:
        start = _steps(algo.train())  # warm-up update
        t0 = time.perf_counter()
        steps = start
        while steps - start < decisions:
            steps = _steps(algo.train())
        wall = time.perf_counter() - t0
    finally:
        algo.stop()
    return (steps - start) / wall


def run(decisions: int = 1024) -> list[Figure]:
    figures = []
    base = sb3_rate(1, decisions)
    figures.append(Figure("stable-baselines3 MaskablePPO, 1 env", base, "decisions/s", note="reference"))
    two = sb3_rate(2, decisions)
    figures.append(Figure("stable-baselines3 MaskablePPO, 2 envs (SubprocVecEnv)", two, "decisions/s",
                          note=f"{two / base:.2f}x the 1-env rate"))
    try:
        import ray  # noqa: F401
    except ImportError:
        print("Ray is not installed (pip install -e '.[scale]'): RLlib figures skipped")
        return figures
    from eurobot_gym.ray_cluster import connect

    connect(None)
    for runners in (1, 2):
        rate = rllib_rate(runners, decisions)
        figures.append(Figure(f"RLlib PPO, {runners} env runner{'s' if runners > 1 else ''}", rate, "decisions/s",
                              note=f"{rate / base:.2f}x stable-baselines3 on 1 env"))
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=1024, help="decisions timed per configuration")
    args = parser.parse_args()
    print(format_table(f"Training throughput on {ENV_ID} ({args.decisions} decisions each)", run(args.decisions)))


if __name__ == "__main__":
    main()
