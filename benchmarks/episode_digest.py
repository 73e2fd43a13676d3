"""Digest of whole episodes, to show that a speed-up leaves them bit-identical.

Run: ``python -m benchmarks.episode_digest [--env ID] [--seeds N] [--first S]
[--policy NAME ...] [--config YAML] [--save FILE | --check FILE]``. Plays, per policy (default uniform random masked and
greedy) and seed, one match and prints a SHA-256 over every step's
observation, reward, termination flags and info, plus the particle filter's
state at the end (its estimate and particle set) when the env localizes with
one. Compare the output of two checkouts: equal digests, the same episodes
bit for bit. ``--save`` writes the digests to a JSON file; ``--check`` plays
the same matches and exits with status 1 naming every match whose digest
differs from that file's. ``--config`` (a YAML file of env config overrides,
as ``python -m evaluate --config`` takes) plays the matches with those changes:
a fault, say, to cover the recovery's code (``faults: {opponent: {behaviour:
ram}}``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

FIRST_SEED = 40_000


def _feed(h: Any, value: Any) -> None:
    """Hash ``value`` exactly (arrays by dtype, shape and bytes; floats by their repr)."""
    if isinstance(value, np.ndarray):
        h.update(f"nd{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        h.update(b"{")
        for k in sorted(value, key=str):
            h.update(repr(k).encode())
            _feed(h, value[k])
        h.update(b"}")
    elif isinstance(value, (list, tuple)):
        h.update(b"[")
        for v in value:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(value, (float, np.floating)):
        h.update(float(value).hex().encode())
    elif isinstance(value, (bool, int, str, np.integer, np.bool_)) or value is None:
        h.update(repr(value).encode())
    else:
        h.update(repr(value).encode())


def episode_digest(env: Any, policy: Any, seed: int) -> tuple[str, int]:
    """(SHA-256 hex digest of one match, steps)."""
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    done = False
    steps = 0
    while not done:
        action, _ = policy.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, reward, term, trunc, info = env.step(action)
        for v in (action, obs, reward, term, trunc, info):
            _feed(h, v)
        done = term or trunc
        steps += 1
    sim = getattr(env.unwrapped, "sim", None)
    localizer = getattr(sim, "localizer", None)
    pf = getattr(localizer, "filter", None)
    if pf is not None:
        est = pf.estimate
        _feed(h, (est.pose.as_array(), est.covariance, est.converged, est.cluster_weight))
        _feed(h, (pf.particles.poses, pf.particles.weights, pf.w_slow, pf.w_fast))
    return h.hexdigest(), steps


def main() -> None:
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="EurobotMission-v0", help="env id")
    parser.add_argument("--seeds", type=int, default=6, help="matches per policy")
    parser.add_argument("--first", type=int, default=FIRST_SEED, help="first seed")
    parser.add_argument("--policy", nargs="+", default=["random", "greedy"], help="policies")
    parser.add_argument("--config", default=None, metavar="YAML",
                        help="YAML file of env config overrides (default: none)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--save", type=Path, default=None, help="write the digests to this JSON file")
    group.add_argument("--check", type=Path, default=None, help="compare with the digests of this JSON file")
    args = parser.parse_args()
    expected = json.loads(args.check.read_text()) if args.check else None
    from nav_core.config import ConfigError, read_yaml_mapping

    try:
        overrides = read_yaml_mapping(args.config) if args.config else None
        env = gym.make(args.env, config=overrides)
    except (OSError, ValueError, ConfigError) as exc:
        parser.error(f"--config {args.config}: {exc}" if args.config else str(exc))
    digests: dict[str, str] = {}
    for name in args.policy:
        for seed in range(args.first, args.first + args.seeds):
            digest, steps = episode_digest(env, policies.make(name, env, seed=seed), seed)
            key = f"{args.env} {name} seed {seed}"
            digests[key] = digest
            print(f"{key}: {steps} steps {digest}", flush=True)
    env.close()
    if args.save:
        args.save.write_text(json.dumps(digests, indent=1) + "\n")
    if expected is not None:
        changed = [k for k, d in digests.items() if expected.get(k) != d]
        if changed:
            print(f"{len(changed)} of {len(digests)} digests differ from {args.check}: " + "; ".join(changed))
            sys.exit(1)
        print(f"all {len(digests)} digests identical to {args.check}")


if __name__ == "__main__":
    main()
