"""``python -m evaluate.rosbag``: play one match and write the robot's topics as a ROS 2 bag.

Example::

    python -m evaluate.rosbag --policy heuristic --env EurobotMission-v0 --seed 1000 --out reports/bags/match

The policy plays one episode of the env on that seed (as ``python -m
evaluate`` plays it: the same episode, move for move) while
:class:`eurobot_gym.rosbag.BagRecorder` writes every control period to the
bag folder ``--out`` (sqlite3, or mcap with ``--storage mcap``), in sim time:
/scan, /odom, /tf, /tf_static, /map, /plan, /amcl_pose, /clock and the seed's
/crate/detections, /pantry/detections and /manipulation/command, whose
eurobot_interfaces definitions the bag carries. The bag replays with
``python -m nav_core.replay OUT --slam --out DIR``, or with ``ros2 bag play``
(the seed's three topics need an eurobot_interfaces package built from the
definitions).
Needs the ``ros`` extra (``pip install -e '.[ros]'``). Input errors: one
``error:`` line, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["record_episode", "main"]


def record_episode(policy: str, env_id: str, seed: int, out: str | Path, *, opponent: str = "greedy",
                   config: dict[str, Any] | None = None, storage: str = "sqlite3") -> dict[str, Any]:
    """Play one episode of ``policy`` on ``env_id`` with ``seed`` and write its bag to ``out``; returns
    a summary (score, decisions, sim time, messages per topic)."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401  (registers the envs)
    import policies
    from eurobot_gym.rosbag import BagRecorder

    from .runner import play

    env_config = dict(config or {})
    env_config["opponent"] = opponent
    env = gym.make(env_id, config=env_config)
    try:
        pol = policies.make(policy, env, seed=seed)
        if hasattr(pol, "reset"):
            pol.reset()
        recorder = BagRecorder(out, storage=storage)
        obs, info = env.reset(seed=seed)
        decisions = 0
        with recorder:
            recorder.attach(env.unwrapped.sim)
            for info in play(env, pol, obs):
                decisions += 1
        return {"bag": str(out), "policy": policy, "env_id": env_id, "seed": seed, "storage": storage,
                "score": info["score"], "opponent_score": info["opponent_score"], "decisions": decisions,
                "sim_time_s": round(info["sim_time_s"], 3), "messages": dict(recorder.counts)}
    finally:
        env.close()


def _parser() -> argparse.ArgumentParser:
    from eurobot_gym.registration import ENV_IDS

    p = argparse.ArgumentParser(prog="python -m evaluate.rosbag",
                                description="Play one match and write the robot's topics as a ROS 2 bag (sim time).")
    p.add_argument("--policy", default="heuristic",
                   help="greedy, heuristic, planner, random, ppo:PATH, rllib:PATH (default: heuristic)")
    p.add_argument("--env", default="EurobotMission-v0", help=f"env id, one of: {', '.join(sorted(ENV_IDS))}")
    p.add_argument("--seed", type=int, default=1000, help="the episode's seed (default: 1000)")
    p.add_argument("--opponent", default="greedy", metavar="OPPONENT",
                   help="the opponent, as python -m evaluate takes it (replaces the --config file's opponent): "
                        "greedy (default), none, heuristic, planner, random, ppo:PATH, onnx:PATH, rllib:PATH")
    p.add_argument("--config", default=None, metavar="YAML", help="YAML file of env config overrides")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3", help="bag storage (default: sqlite3)")
    p.add_argument("--out", type=Path, required=True, help="the bag folder to create (must not exist)")
    return p


def _check_specs(env_id: str, policy: str, opponent: str, config: dict[str, Any] | None) -> None:
    """The policy and the opponent, made once before anything is written: a bad spec is a ValueError
    naming the flag."""
    import gymnasium as gym

    import eurobot_gym  # noqa: F401  (registers the envs)
    import policies
    from nav_core.config import ConfigError

    try:
        env = gym.make(env_id, config={**(config or {}), "opponent": opponent})
    except ConfigError as err:
        if err.key == "opponent":
            raise ValueError(f"--opponent {opponent}: {err.reason}") from None
        raise
    try:
        policies.make(policy, env)
    except (ValueError, FileNotFoundError, KeyError) as err:
        raise ValueError(f"--policy {policy}: {err}") from None
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from eurobot_gym.registration import ENV_IDS
    from nav_core.config import ConfigError, read_yaml_mapping

    try:
        if args.env not in ENV_IDS:
            raise ValueError(f"--env {args.env!r} is not a Eurobot env; use one of: {', '.join(sorted(ENV_IDS))}")
        if args.out.exists():
            raise ValueError(f"--out {args.out} exists already: a bag is written into a new folder")
        config = read_yaml_mapping(args.config) if args.config else None
        from nav_core.logs.rosbag2 import require_rosbags

        require_rosbags()
        _check_specs(args.env, args.policy, args.opponent, config)
    except (ValueError, ConfigError, ImportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    summary = record_episode(args.policy, args.env, args.seed, args.out, opponent=args.opponent,
                             config=config, storage=args.storage)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
