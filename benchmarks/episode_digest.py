"""Episode digests: a hash of every step (obs, reward, terminated, truncated, info) of chosen matches.

Run: ``python -m benchmarks.episode_digest [--fast-seeds 8] [--full-seeds 2] [--save FILE | --check FILE]``.
Plays, for EurobotMissionFast-v0 and EurobotMission-v0, uniform random
masked actions and the greedy policy on seeds from 40000, and prints one
SHA-256 per match over the exact bits of every step's outputs (floats by
their IEEE bits, arrays with dtype and shape, dicts by sorted key). ``--save``
writes them to a JSON file; ``--check`` compares against such a file and
exits non-zero on any difference, naming the matches that changed. A speed-up
that keeps every digest keeps the episodes bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
from typing import Any

import numpy as np

FIRST_SEED = 40_000


def _feed(h: Any, value: Any) -> None:
    """Feed ``value`` into the hash ``h`` with its type, exactly (no rounding of floats)."""
    if value is None:
        h.update(b"N")
    elif isinstance(value, (bool, np.bool_)):
        h.update(b"B1" if value else b"B0")
    elif isinstance(value, (int, np.integer)):
        h.update(b"I" + str(int(value)).encode() + b";")
    elif isinstance(value, (float, np.floating)):
        h.update(b"F" + struct.pack("<d", float(value)))
    elif isinstance(value, str):
        h.update(b"S" + str(len(value)).encode() + b":" + value.encode())
    elif isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        h.update(b"A" + arr.dtype.str.encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    elif isinstance(value, dict):
        h.update(b"D" + str(len(value)).encode() + b"{")
        for k in sorted(value, key=str):
            _feed(h, str(k))
            _feed(h, value[k])
        h.update(b"}")
    elif isinstance(value, (list, tuple)):
        h.update(b"L" + str(len(value)).encode() + b"[")
        for v in value:
            _feed(h, v)
        h.update(b"]")
    elif hasattr(value, "value") and hasattr(value, "name"):  # an enum
        h.update(b"E" + type(value).__name__.encode() + b"." + value.name.encode())
    else:
        raise TypeError(f"cannot digest a {type(value).__name__}: {value!r}")


def digest_match(env: Any, policy: Any, seed: int) -> tuple[str, int]:
    """(hex digest, steps) of one match of ``policy`` on ``env`` from ``seed``."""
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    done = False
    n = 0
    while not done:
        action, _ = policy.predict(obs, action_masks=env.unwrapped.action_masks())
        obs, reward, term, trunc, info = env.step(action)
        for v in (obs, reward, term, trunc, info):
            _feed(h, v)
        done = term or trunc
        n += 1
    return h.hexdigest(), n


def run(fast_seeds: int, full_seeds: int, envs: list[str] | None = None) -> dict[str, str]:
    import gymnasium as gym

    import eurobot_gym  # noqa: F401
    import policies

    plan = {"EurobotMissionFast-v0": fast_seeds, "EurobotMission-v0": full_seeds}
    out: dict[str, str] = {}
    for env_id, count in plan.items():
        if envs and env_id not in envs:
            continue
        env = gym.make(env_id)
        for name in ("random", "greedy"):
            for seed in range(FIRST_SEED, FIRST_SEED + count):
                pol = policies.make(name, env, seed=seed)
                d, n = digest_match(env, pol, seed)
                key = f"{env_id}/{name}/{seed}"
                out[key] = d
                print(f"{key}: {d[:16]} ({n} steps)", flush=True)
        env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast-seeds", type=int, default=8)
    parser.add_argument("--full-seeds", type=int, default=2)
    parser.add_argument("--env", action="append", default=None, help="only this env id (repeatable)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--save", default=None, help="write the digests to this JSON file")
    group.add_argument("--check", default=None, help="compare with the digests in this JSON file")
    args = parser.parse_args()
    digests = run(args.fast_seeds, args.full_seeds, args.env)
    if args.save:
        with open(args.save, "w") as f:
            json.dump(digests, f, indent=1, sort_keys=True)
        print(f"saved {len(digests)} digests to {args.save}")
    if args.check:
        with open(args.check) as f:
            ref = json.load(f)
        changed = [k for k, v in digests.items() if k in ref and ref[k] != v]
        missing = [k for k in digests if k not in ref]
        if missing:
            print(f"not in {args.check}: {', '.join(missing)}")
        if changed:
            print(f"CHANGED ({len(changed)}): {', '.join(changed)}")
            sys.exit(1)
        print(f"all {len(digests) - len(missing)} digests identical")


if __name__ == "__main__":
    main()
