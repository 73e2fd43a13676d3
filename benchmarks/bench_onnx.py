"""ONNX selector benchmark: one decision's latency with onnxruntime and with the PyTorch policy, and their agreement.

Run: ``python -m benchmarks.bench_onnx [--decisions N]`` (needs the ``onnx``
extra). Exports the shipped agent (``ppo:ppo_fast``) to a temporary ONNX
selector (``policies.export``), collects N observations (default 2000) with
their action masks from EurobotMissionFast-v0 matches that agent plays
(seeds from :data:`FIRST_SEED`), and times ``predict(obs,
action_masks=mask)`` one observation at a time for both policies, each
decision timed alone, the two policies alternating which goes first, after a
warm-up of 100 decisions; both on one thread (``torch.set_num_threads(1)``
as ``python -m evaluate`` sets it; the ONNX session's own setting). Prints
the mean and the 99th percentile of a decision [us] for each, the speed-up,
and the parity over those observations plus as many random ones in the
observation space: the largest absolute difference of a logit (target
1e-5) and the share of identical masked choices (target 1).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.support.report import Figure, format_table

ENV_ID = "EurobotMissionFast-v0"
MODEL = "ppo:ppo_fast"
FIRST_SEED = 70_000
WARMUP = 100


def collect(env, policy, decisions: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(observations, masks, matches) of matches ``policy`` plays until ``decisions`` are gathered."""
    obs_list, masks = [], []
    seed = FIRST_SEED
    while len(obs_list) < decisions:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done and len(obs_list) < decisions:
            mask = env.unwrapped.action_masks()
            obs_list.append(obs)
            masks.append(mask)
            action, _ = policy.predict(obs, action_masks=mask)
            obs, _, term, trunc, _ = env.step(action)
            done = term or trunc
        seed += 1
    return np.array(obs_list, dtype=np.float32), np.array(masks, dtype=bool), seed - FIRST_SEED


def time_decisions(policies_by_name: dict, obs: np.ndarray, masks: np.ndarray) -> dict[str, np.ndarray]:
    """Wall time [s] of each policy's single-observation predict, per observation (order alternating)."""
    names = list(policies_by_name)
    for name in names:
        for o, m in zip(obs[:WARMUP], masks[:WARMUP]):
            policies_by_name[name].predict(o, action_masks=m)
    times = {name: np.empty(len(obs)) for name in names}
    for i, (o, m) in enumerate(zip(obs, masks)):
        for name in (names if i % 2 == 0 else names[::-1]):
            policy = policies_by_name[name]
            t0 = time.perf_counter()
            policy.predict(o, action_masks=m)
            times[name][i] = time.perf_counter() - t0
    return times


def torch_logits(ppo, obs: np.ndarray) -> np.ndarray:
    """The PPO network's action logits before masking (stable-baselines3's own calls)."""
    import torch

    net = ppo.network
    with torch.no_grad():
        features = net.extract_features(torch.as_tensor(obs), net.pi_features_extractor)
        return net.action_net(net.mlp_extractor.forward_actor(features)).numpy()


def run(decisions: int = 2000) -> list[Figure]:
    import gymnasium as gym
    import torch

    import eurobot_gym  # noqa: F401
    import policies
    from policies.onnx_export import export_selector

    torch.set_num_threads(1)
    env = gym.make(ENV_ID)
    ppo = policies.make(MODEL, env)
    with tempfile.TemporaryDirectory(prefix="bench-onnx-") as tmp:
        path = export_selector(MODEL, Path(tmp) / "selector.onnx")
        size_kb = path.stat().st_size / 1024
        selector = policies.make(f"onnx:{path}", env)
        obs, masks, matches = collect(env, ppo, decisions)
        times = time_decisions({"torch": ppo, "onnx": selector}, obs, masks)

        space = env.observation_space
        space.seed(0)
        rng = np.random.default_rng(0)
        random_obs = np.array([space.sample() for _ in range(len(obs))], dtype=np.float32)
        random_masks = rng.random((len(obs), env.action_space.n)) < 0.3
        random_masks[:, env.unwrapped.actions.scan] = True
        all_obs, all_masks = np.concatenate([obs, random_obs]), np.concatenate([masks, random_masks])
        diff = float(np.abs(selector.logits(all_obs) - torch_logits(ppo, all_obs)).max())
        ours = np.array([int(selector.predict(o, action_masks=m)[0]) for o, m in zip(all_obs, all_masks)])
        theirs, _ = ppo.predict(all_obs, action_masks=all_masks)
        agreement = float(np.mean(ours == theirs))
    env.close()

    us = {name: t * 1e6 for name, t in times.items()}
    mean = {name: statistics.fmean(t) for name, t in us.items()}
    p99 = {name: float(np.percentile(t, 99)) for name, t in us.items()}
    n = len(obs)
    where = f"{n} decisions of {matches} {ENV_ID} matches, one observation each"
    return [
        Figure("onnxruntime decision, mean", mean["onnx"], "us", note=f"{where}; selector {size_kb:.0f} KiB"),
        Figure("onnxruntime decision, p99", p99["onnx"], "us", note=f"median {np.median(us['onnx']):.1f} us"),
        Figure("PyTorch (MaskablePPO predict) decision, mean", mean["torch"], "us", note=f"{MODEL}, 1 thread"),
        Figure("PyTorch (MaskablePPO predict) decision, p99", p99["torch"], "us",
               note=f"median {np.median(us['torch']):.1f} us"),
        Figure("speed-up of onnxruntime (mean)", mean["torch"] / mean["onnx"], "x",
               note=f"p99: {p99['torch'] / p99['onnx']:.1f}x"),
        Figure("largest absolute logit difference, ONNX vs PyTorch", diff, "", 1e-5,
               note=f"{len(all_obs)} observations: {n} real, {n} random in the observation space"),
        Figure("identical masked choices", agreement, "", 1.0, higher_is_better=True,
               note=f"{int(round(agreement * len(all_obs)))} of {len(all_obs)}"),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=2000, help="decisions timed per policy (>= 1000 advised)")
    args = parser.parse_args()
    print(format_table("ONNX selector vs PyTorch policy (one decision at a time)", run(args.decisions)))


if __name__ == "__main__":
    main()
