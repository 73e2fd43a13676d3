"""``python -m policies.export ppo:PATH --out selector.onnx``: a learned policy's actor as an ONNX selector.

The file holds the actor's logits network (input ``observation``, float32
``(batch, observation_size)``; output ``logits``) and, in its
metadata_props, what running it needs: the observation size, the action
count, the env id, the crate slots and capacity, both layouts as JSON, and
the source model's name and SHA-256 (see :mod:`policies.onnx_policy`).
``policies.make("onnx:selector.onnx", env)`` runs it with onnxruntime. An
ONNX file loads without running code: the safe way to share an agent.
``rllib:PATH`` works too where Ray RLlib is installed (the ``scale`` extra).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .model_format import PolicyLoadError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m policies.export", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("policy", help="ppo:PATH (a model file or a shipped model's name, e.g. ppo:ppo_fast) "
                                       "or rllib:PATH (a model folder written by python -m train --backend rllib)")
    parser.add_argument("--out", type=Path, required=True, help="the ONNX file to write")
    parser.add_argument("--env", default=None,
                        help="the env id whose layout the file records (default: the one the model's training "
                             "recorded, else EurobotMission-v0)")
    args = parser.parse_args(argv)
    from .onnx_export import ExportError, export_selector

    try:
        out = export_selector(args.policy, args.out, env_id=args.env)
    except (PolicyLoadError, ExportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
