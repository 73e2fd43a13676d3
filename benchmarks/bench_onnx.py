"""ONNX selector benchmark: one decision's latency with onnxruntime and with the PyTorch policy, and their agreement.

Run: ``python -m benchmarks.bench_onnx [--decisions N]`` (needs the ``onnx``
extra). Exports the MLP agent (``ppo:ppo_fast``) and the shipped selector
(``ppo:ppo_slot``, a SlotPolicy) to temporary ONNX selectors
(``policies.export``). Collects N
observations (default 2000) with their action masks from
EurobotMissionFast-v0 matches the MLP agent plays (seeds from
:data:`FIRST_SEED`), and times ``predict(obs, action_masks=mask)`` one
observation at a time for the four policies (MLP and slot, each through
PyTorch's ``policies.make("ppo:PATH")`` and through onnxruntime), each
decision timed alone, the order of the four reversed on every other
observation, after a warm-up of 100 decisions each; all on one thread
(``torch.set_num_threads(1)`` as ``python -m evaluate`` sets it; the ONNX
session's own setting). A PyTorch policy's decision runs its actor as a
TorchScript trace (:meth:`policies.learned.MaskablePPOPolicy.logits`: the
same logits as the modules, bit for bit). Prints the mean, median and 99th percentile of a
decision [us] for each, the speed-ups, and for each network the parity over
those observations plus as many random ones in the observation space: the
largest absolute difference of a logit on each (target 1e-5 on the matches'
observations; none on the random ones), the largest
difference relative to max(1, |logit|) (random observations can drive a
network's logits to hundreds, where one float32 ulp is above 1e-5), and the share of identical masked choices (target 1).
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
SLOT_MODEL = "ppo:ppo_slot"  # the shipped selector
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


def parity(selector, ppo, obs: np.ndarray, masks: np.ndarray, real: int) -> dict[str, float]:
    """``selector`` against ``ppo``: the largest absolute logit difference on the first ``real`` observations and on
    the rest, the largest absolute PyTorch logit of the rest, the largest difference relative to max(1, |logit|), and
    the share of identical masked choices."""
    ours, theirs = selector.logits(obs), torch_logits(ppo, obs)
    diff = np.abs(ours - theirs)
    choices = np.array([int(selector.predict(o, action_masks=m)[0]) for o, m in zip(obs, masks)])
    expected, _ = ppo.predict(obs, action_masks=masks)
    return {"real": float(diff[:real].max()), "random": float(diff[real:].max()),
            "random_logit": float(np.abs(theirs[real:]).max()),
            "relative": float((diff / np.maximum(1.0, np.abs(theirs))).max()),
            "agreement": float(np.mean(choices == expected))}


def parity_figures(label: str, found: dict[str, float], real: int, total: int) -> list[Figure]:
    """The parity of one network as figures: the absolute target 1e-5 on the matches' observations; on random ones,
    whose logits may run to thousands, the absolute difference is reported without a target (an ulp of float32
    there is larger), and the relative one beside it."""
    return [
        Figure(f"{label} largest absolute logit difference, real observations", found["real"], "", 1e-5,
               note=f"{real} observations of the matches"),
        Figure(f"{label} largest absolute logit difference, random observations", found["random"], "",
               note=f"{total - real} random in the observation space; logits up to {found['random_logit']:.3g} "
                    f"(no target: an ulp of float32 there is {np.spacing(np.float32(found['random_logit'])):.2g})"),
        Figure(f"{label} largest logit difference relative to max(1, |logit|)", found["relative"], "",
               note=f"all {total}"),
        Figure(f"{label} identical masked choices", found["agreement"], "", 1.0, higher_is_better=True,
               note=f"{int(round(found['agreement'] * total))} of {total}"),
    ]


def latency_figures(label: str, us: np.ndarray, note: str) -> list[Figure]:
    """Mean, median and p99 [us] of one policy's decisions."""
    return [
        Figure(f"{label} decision, mean", statistics.fmean(us), "us", note=note),
        Figure(f"{label} decision, median", float(np.median(us)), "us"),
        Figure(f"{label} decision, p99", float(np.percentile(us, 99)), "us"),
    ]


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
        slot_spec = SLOT_MODEL
        slot_path = export_selector(slot_spec, Path(tmp) / "slot.onnx", env_id=ENV_ID)
        slot_kb = slot_path.stat().st_size / 1024
        slot_ppo = policies.make(slot_spec, env)
        slot_selector = policies.make(f"onnx:{slot_path}", env)
        obs, masks, matches = collect(env, ppo, decisions)
        times = time_decisions({"torch": ppo, "onnx": selector, "slot torch": slot_ppo, "slot onnx": slot_selector},
                               obs, masks)

        space = env.observation_space
        space.seed(0)
        rng = np.random.default_rng(0)
        random_obs = np.array([space.sample() for _ in range(len(obs))], dtype=np.float32)
        random_masks = rng.random((len(obs), env.action_space.n)) < 0.3
        random_masks[:, env.unwrapped.actions.scan] = True
        all_obs, all_masks = np.concatenate([obs, random_obs]), np.concatenate([masks, random_masks])
        mlp_parity = parity(selector, ppo, all_obs, all_masks, len(obs))
        slot_parity = parity(slot_selector, slot_ppo, all_obs, all_masks, len(obs))
    env.close()

    us = {name: t * 1e6 for name, t in times.items()}
    mean = {name: statistics.fmean(t) for name, t in us.items()}
    p99 = {name: float(np.percentile(t, 99)) for name, t in us.items()}
    n = len(obs)
    where = f"{n} decisions of {matches} {ENV_ID} matches, one observation each"
    slot_name = f"{SLOT_MODEL}, the shipped selector"
    return [
        *latency_figures("MLP onnxruntime", us["onnx"], f"{MODEL}; {where}; selector {size_kb:.0f} KiB"),
        *latency_figures("MLP PyTorch (MaskablePPO predict)", us["torch"], f"{MODEL}, 1 thread, its actor traced"),
        Figure("MLP speed-up of onnxruntime (mean)", mean["torch"] / mean["onnx"], "x",
               note=f"p99: {p99['torch'] / p99['onnx']:.1f}x"),
        *latency_figures("slot onnxruntime", us["slot onnx"], f"{slot_name}; selector {slot_kb:.0f} KiB"),
        *latency_figures("slot PyTorch (MaskablePPO predict)", us["slot torch"], f"{slot_name}, 1 thread, its actor traced"),
        Figure("slot speed-up of onnxruntime (mean)", mean["slot torch"] / mean["slot onnx"], "x",
               note=f"p99: {p99['slot torch'] / p99['slot onnx']:.1f}x"),
        *parity_figures("MLP", mlp_parity, n, len(all_obs)),
        *parity_figures("slot", slot_parity, n, len(all_obs)),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=2000, help="decisions timed per policy (>= 1000 advised)")
    args = parser.parse_args()
    print(format_table("ONNX selector vs PyTorch policy (one decision at a time)", run(args.decisions)))


if __name__ == "__main__":
    main()
