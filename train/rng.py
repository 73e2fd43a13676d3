"""The global RNG states a training run depends on (Python, numpy, torch), saved as JSON next to checkpoints.

stable-baselines3 draws minibatch orders from numpy's global generator and
actions from torch's, so a resumed run restores them with the weights. The
file is plain JSON (the torch state as base64): reading it runs no code,
and a damaged one is a :class:`RNGFileError` naming the file and the field.
"""

from __future__ import annotations

import base64
import json
import random
from pathlib import Path
from typing import Any

import numpy as np

from eurobot_gym.files import write_atomic

__all__ = ["RNGFileError", "rng_state", "set_rng_state", "write_rng_file", "read_rng_file"]

FORMAT = "eurobot-gym/rng-state"
MAX_BYTES = 1 << 20


class RNGFileError(ValueError):
    """An RNG state file is missing, truncated or malformed; names the file and the field."""


def rng_state() -> dict[str, Any]:
    """The Python, numpy and torch global RNG states, as JSON types."""
    import torch

    version, internal, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "format": FORMAT,
        "python": {"version": int(version), "state": [int(v) for v in internal], "gauss": gauss},
        "numpy": {"bit_generator": str(name), "keys": [int(k) for k in keys], "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode("ascii"),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned (checked by :func:`read_rng_file` when read from disk)."""
    import torch

    py = state["python"]
    random.setstate((py["version"], tuple(py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state((n["bit_generator"], np.array(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    raw = np.frombuffer(base64.b64decode(state["torch"]), dtype=np.uint8).copy()
    torch.set_rng_state(torch.from_numpy(raw))


def write_rng_file(path: str | Path, state: dict[str, Any] | None = None) -> Path:
    """Write the current (or the given) RNG states to ``path`` atomically, with the normal file mode."""
    text = json.dumps(state if state is not None else rng_state())
    target = write_atomic(path, text.encode("utf-8"))
    return target


def read_rng_file(path: str | Path) -> dict[str, Any]:
    """Read and check an RNG state file; RNGFileError naming the file and the field on any problem."""
    p = Path(path)
    where = f"RNG state file {str(p)!r}"
    if not p.is_file():
        raise RNGFileError(f"{where} does not exist")
    if p.stat().st_size > MAX_BYTES:
        raise RNGFileError(f"{where} is larger than {MAX_BYTES} bytes")
    try:
        state = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise RNGFileError(f"{where} is truncated or not JSON") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise RNGFileError(f"{where}: field 'format' is not {FORMAT!r}")

    def ints(value: Any, n: int, field: str, high: int) -> None:
        if (not isinstance(value, list) or len(value) != n
                or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= high for v in value)):
            raise RNGFileError(f"{where}: field {field!r} must be {n} integers in [0, {high}]")

    py, npy = state.get("python"), state.get("numpy")
    if not isinstance(py, dict) or not isinstance(npy, dict):
        raise RNGFileError(f"{where}: fields 'python' and 'numpy' must be objects")
    ints(py.get("state"), 625, "python.state", 2**32)
    if py.get("version") != 3 or not (py.get("gauss") is None or isinstance(py.get("gauss"), float)):
        raise RNGFileError(f"{where}: field 'python.version' / 'python.gauss' is malformed")
    ints(npy.get("keys"), 624, "numpy.keys", 2**32 - 1)
    if npy.get("bit_generator") != "MT19937" or not isinstance(npy.get("pos"), int) or not 0 <= npy["pos"] <= 624:
        raise RNGFileError(f"{where}: field 'numpy.bit_generator' / 'numpy.pos' is malformed")
    if npy.get("has_gauss") not in (0, 1) or not isinstance(npy.get("cached_gaussian"), (int, float)):
        raise RNGFileError(f"{where}: field 'numpy.has_gauss' / 'numpy.cached_gaussian' is malformed")
    try:
        raw = base64.b64decode(state.get("torch", ""), validate=True)
    except (ValueError, TypeError):
        raise RNGFileError(f"{where}: field 'torch' is not base64") from None
    import torch

    if len(raw) != torch.get_rng_state().numel():
        raise RNGFileError(f"{where}: field 'torch' holds {len(raw)} bytes, not {torch.get_rng_state().numel()}")
    return state
