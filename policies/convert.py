"""``python -m policies.convert MODEL.zip --out MODEL.safetensors``: a legacy stable-baselines3 zip as a safe model file.

The zip is read without unpickling (see :mod:`policies.model_format`); the
output holds the same weights and gives the same actions. A zip that only
its pickles can rebuild (a custom policy class or activation) is refused
unless ``--trust-model`` is given: stable-baselines3 then unpickles it,
which runs any code the file holds, so pass it only for files whose source
you trust. The safe file written from it can then be shared and loaded
without that risk.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from .model_format import NeedsTrust, PolicyLoadError, load_sb3_zip_trusted, read_sb3_zip, write_model_file


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m policies.convert", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("model", type=Path, help="a stable-baselines3 MaskablePPO .zip")
    parser.add_argument("--out", type=Path, default=None,
                        help="the safe model file to write (default: MODEL with the suffix .safetensors)")
    parser.add_argument("--trust-model", action="store_true",
                        help="let stable-baselines3 unpickle the zip if it needs to (RUNS CODE from the file)")
    args = parser.parse_args(argv)
    out = args.out or args.model.with_suffix(".safetensors")
    try:
        try:
            content = read_sb3_zip(args.model)
        except NeedsTrust as err:
            if not args.trust_model:
                print(f"error: {err}; pass --trust-model if you trust its source (its code will run)", file=sys.stderr)
                return 2
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                content = load_sb3_zip_trusted(args.model)
        # the weights must fit the network the metadata describes before anything is written
        from .learned import build_policy

        build_policy(content.metadata).load_state_dict(content.policy_state(), strict=True)
    except PolicyLoadError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (ValueError, RuntimeError) as err:
        print(f"error: model file {str(args.model)!r}: {err}", file=sys.stderr)
        return 2
    write_model_file(out, content.tensors, content.metadata)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
