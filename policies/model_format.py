"""The safe model file: MaskablePPO weights as safetensors, everything else as JSON; nothing is unpickled.

A model file (``*.safetensors``) holds

* tensors ``policy.<name>``: the policy network's ``state_dict`` (actor, critic,
  shared extractor), and in training checkpoints ``optimizer.<i>.<name>``: the
  optimizer's per-parameter state;
* one JSON document in the safetensors header (metadata key ``eurobot_gym``):
  the format and its version, the policy class (one of
  :data:`POLICY_CLASSES`: the MLP, or :class:`policies.slot_policy.SlotPolicy`),
  its keyword arguments (net_arch, activation by name; hidden for the slot
  network), the observation and action spaces, the step count, and whatever the
  writer adds (training config, package versions, evaluations).

Reading it parses JSON and copies tensor bytes: a file from a stranger can be
wrong, never run code. Every problem is a :class:`PolicyLoadError` naming the
file and the field.

Legacy stable-baselines3 zips (``model.zip``: a JSON ``data`` member whose
``:serialized:`` fields are cloudpickle, and ``policy.pth``) are read here
without unpickling anything: the spaces come from the fields' readable
summaries, the weights from ``torch.load(weights_only=True)``. A zip that
needs a pickled field this reader cannot rebuild (a custom policy class or
activation) is refused; :func:`load_sb3_zip_trusted` unpickles it for a user
who trusts its source, which ``python -m policies.convert --trust-model``
offers once, writing a safe file.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import stat
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from eurobot_gym.files import write_atomic

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "POLICY_CLASSES",
    "PolicyLoadError",
    "ModelFile",
    "write_model_file",
    "read_model_file",
    "read_sb3_zip",
    "load_sb3_zip_trusted",
    "is_zip",
    "space_to_json",
    "space_from_json",
    "policy_metadata",
    "build_policy",
    "optimizer_tensors",
    "optimizer_state",
]

FORMAT = "eurobot-gym/policy"
FORMAT_VERSION = 1
METADATA_KEY = "eurobot_gym"
# the policy classes a file may name, and the activations by name (no class is ever looked up from a file)
POLICY_CLASSES = ("MaskableActorCriticPolicy", "SlotPolicy")
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu", "gelu", "silu")
MAX_FILE_BYTES = 2 << 30  # a policy of this project is a few MB; this bounds what a reader allocates
MAX_ZIP_MEMBER_BYTES = 1 << 30
MAX_SPACE_ELEMENTS = 1 << 20


class PolicyLoadError(ValueError):
    """A model file is missing, corrupt, unsafe, or does not fit the env; the message names the file."""


class ModelFile:
    """A model file's content: its JSON metadata and its tensors by name (torch tensors, on the CPU)."""

    def __init__(self, path: Path, metadata: dict[str, Any], tensors: dict[str, Any]) -> None:
        self.path = path
        self.metadata = metadata
        self.tensors = tensors

    def policy_state(self) -> dict[str, Any]:
        """The policy network's state_dict (the ``policy.`` tensors)."""
        return {k[len("policy."):]: v for k, v in self.tensors.items() if k.startswith("policy.")}


# --- spaces --------------------------------------------------------------------------------------


def _bound_json(values: np.ndarray) -> Any:
    """A Box bound as JSON: one number when all entries agree, else a list; infinities as strings."""
    flat = values.astype(np.float64).ravel()

    def one(v: float) -> float | str:
        return float(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")

    if flat.size and np.all(flat == flat[0]):
        return one(float(flat[0]))
    return [one(float(v)) for v in flat]


def space_to_json(space: Any) -> dict[str, Any]:
    """A Box or Discrete space as JSON (the only kinds a policy file holds)."""
    from gymnasium import spaces

    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": _bound_json(space.low), "high": _bound_json(space.high)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise TypeError(f"a policy file holds Box or Discrete spaces, not {type(space).__name__}")


def _json_bound(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    def number(v: Any) -> float:
        if v in ("inf", "-inf"):
            return float(v)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            raise ValueError(f"{where}: {v!r} is not a number")
        return float(v)

    size = int(np.prod(shape))
    if isinstance(value, list):
        if len(value) != size:
            raise ValueError(f"{where}: {len(value)} values for shape {list(shape)}")
        return np.array([number(v) for v in value], dtype=np.float64).reshape(shape)
    return np.full(shape, number(value), dtype=np.float64)


def space_from_json(data: Any, where: str) -> Any:
    """The space of :func:`space_to_json`; ValueError naming ``where`` and the field on anything else."""
    from gymnasium import spaces

    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping")
    kind = data.get("type")
    if kind == "Discrete":
        n, start = data.get("n"), data.get("start", 0)
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_SPACE_ELEMENTS:
            raise ValueError(f"{where}.n must be an integer in [1, {MAX_SPACE_ELEMENTS}] (got {n!r})")
        if not isinstance(start, int) or isinstance(start, bool):
            raise ValueError(f"{where}.start must be an integer (got {start!r})")
        return spaces.Discrete(n, start=start)
    if kind == "Box":
        shape = data.get("shape")
        if (not isinstance(shape, list) or not 1 <= len(shape) <= 4
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in shape)
                or int(np.prod(shape)) > MAX_SPACE_ELEMENTS):
            raise ValueError(f"{where}.shape must be 1-4 positive integers, at most {MAX_SPACE_ELEMENTS} "
                             f"elements (got {shape!r})")
        dtype = data.get("dtype")
        if dtype not in ("float32", "float64"):
            raise ValueError(f"{where}.dtype must be float32 or float64 (got {dtype!r})")
        shape_t = tuple(shape)
        low = _json_bound(data.get("low"), shape_t, f"{where}.low")
        high = _json_bound(data.get("high"), shape_t, f"{where}.high")
        if np.any(low > high):
            raise ValueError(f"{where}: low exceeds high")
        return spaces.Box(low.astype(dtype), high.astype(dtype), shape_t, dtype=np.dtype(dtype))
    raise ValueError(f"{where}.type must be Box or Discrete (got {kind!r})")


# --- the policy network ----------------------------------------------------------------------------


def _activation_name(cls: type) -> str:
    import torch.nn as nn

    names = {nn.Tanh: "tanh", nn.ReLU: "relu", nn.ELU: "elu", nn.LeakyReLU: "leaky_relu", nn.GELU: "gelu",
             nn.SiLU: "silu"}
    if cls not in names:
        raise TypeError(f"activation {cls.__name__} cannot be written to a policy file (one of {ACTIVATIONS})")
    return names[cls]


def _activation_class(name: str) -> type:
    import torch.nn as nn

    return {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU, "gelu": nn.GELU,
            "silu": nn.SiLU}[name]


def policy_metadata(policy: Any, **extra: Any) -> dict[str, Any]:
    """The JSON metadata of a MaskableActorCriticPolicy (``extra`` entries are added as they are)."""
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    from .slot_policy import SlotPolicy

    if type(policy) is SlotPolicy:
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "policy_class": "SlotPolicy",
            "policy_kwargs": {"hidden": int(policy.hidden)},
            "observation_space": space_to_json(policy.observation_space),
            "action_space": space_to_json(policy.action_space),
        }
        meta.update(extra)
        return meta
    if type(policy) is not MaskableActorCriticPolicy:
        raise TypeError(f"a policy file holds a MaskableActorCriticPolicy or a SlotPolicy, not {type(policy).__name__}")
    net_arch = policy.net_arch
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "policy_class": "MaskableActorCriticPolicy",
        "policy_kwargs": {
            "net_arch": dict(net_arch) if isinstance(net_arch, dict) else list(net_arch),
            "activation_fn": _activation_name(policy.activation_fn),
            "ortho_init": bool(policy.ortho_init),
            "share_features_extractor": bool(policy.share_features_extractor),
        },
        "observation_space": space_to_json(policy.observation_space),
        "action_space": space_to_json(policy.action_space),
    }
    meta.update(extra)
    return meta


def _check_net_arch(value: Any, where: str) -> list[int] | dict[str, list[int]]:
    def layers(v: Any, w: str) -> list[int]:
        if (not isinstance(v, list) or len(v) > 16
                or not all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 65536 for n in v)):
            raise ValueError(f"{w} must be a list of at most 16 layer sizes in [1, 65536] (got {v!r})")
        return list(v)

    if isinstance(value, dict):
        if set(value) != {"pi", "vf"}:
            raise ValueError(f"{where} as a mapping needs exactly the keys pi and vf (got {sorted(value)})")
        return {k: layers(value[k], f"{where}.{k}") for k in ("pi", "vf")}
    return layers(value, where)


def build_policy(metadata: dict[str, Any], where: str = "model") -> Any:
    """A fresh MaskableActorCriticPolicy as the metadata describes it (weights not loaded)."""
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    if metadata.get("policy_class") not in POLICY_CLASSES:
        raise ValueError(f"policy_class must be one of {list(POLICY_CLASSES)} (got {metadata.get('policy_class')!r})")
    kwargs = metadata.get("policy_kwargs")
    if not isinstance(kwargs, dict):
        raise ValueError("policy_kwargs must be a mapping")
    if metadata["policy_class"] == "SlotPolicy":
        return _build_slot_policy(metadata, kwargs)
    unknown = set(kwargs) - {"net_arch", "activation_fn", "ortho_init", "share_features_extractor"}
    if unknown:
        raise ValueError(f"policy_kwargs has unknown keys {sorted(unknown)}")
    net_arch = _check_net_arch(kwargs.get("net_arch", [64, 64]), "policy_kwargs.net_arch")
    act = kwargs.get("activation_fn", "tanh")
    if act not in ACTIVATIONS:
        raise ValueError(f"policy_kwargs.activation_fn must be one of {list(ACTIVATIONS)} (got {act!r})")
    for key in ("ortho_init", "share_features_extractor"):
        if not isinstance(kwargs.get(key, True), bool):
            raise ValueError(f"policy_kwargs.{key} must be true or false")
    obs_space = space_from_json(metadata.get("observation_space"), "observation_space")
    act_space = space_from_json(metadata.get("action_space"), "action_space")
    from gymnasium import spaces

    if not isinstance(act_space, spaces.Discrete):
        raise ValueError("action_space must be Discrete for a MaskableActorCriticPolicy")
    return MaskableActorCriticPolicy(
        obs_space, act_space, lambda _: 0.0, net_arch=net_arch, activation_fn=_activation_class(act),
        ortho_init=kwargs.get("ortho_init", True),
        share_features_extractor=kwargs.get("share_features_extractor", True),
    )


def _build_slot_policy(metadata: dict[str, Any], kwargs: dict[str, Any]) -> Any:
    from gymnasium import spaces

    from .slot_policy import SlotPolicy

    if set(kwargs) != {"hidden"}:
        raise ValueError(f"policy_kwargs of a SlotPolicy must be exactly {{hidden}} (got {sorted(kwargs)})")
    hidden = kwargs["hidden"]
    if not isinstance(hidden, int) or isinstance(hidden, bool) or not 1 <= hidden <= 4096:
        raise ValueError(f"policy_kwargs.hidden must be an integer in [1, 4096] (got {hidden!r})")
    obs_space = space_from_json(metadata.get("observation_space"), "observation_space")
    act_space = space_from_json(metadata.get("action_space"), "action_space")
    if not isinstance(act_space, spaces.Discrete):
        raise ValueError("action_space must be Discrete for a SlotPolicy")
    return SlotPolicy(obs_space, act_space, lambda _: 0.0, hidden=hidden)


# --- optimizer state as tensors + JSON ---------------------------------------------------------------


def optimizer_tensors(optimizer: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """An optimizer's state_dict split into tensors (``optimizer.<i>.<name>``) and JSON (param groups)."""
    import torch

    sd = optimizer.state_dict()
    tensors = {}
    for index, state in sd["state"].items():
        for name, value in state.items():
            if not isinstance(value, torch.Tensor):
                value = torch.tensor(value)
            tensors[f"optimizer.{int(index)}.{name}"] = value.detach().cpu().contiguous()
    groups = []
    for g in sd["param_groups"]:
        entry = {}
        for k, v in g.items():
            if isinstance(v, tuple):
                v = list(v)
            json.dumps(v)  # a value JSON cannot hold is a writer's bug, found here
            entry[k] = v
        groups.append(entry)
    return tensors, {"class": type(optimizer).__name__, "param_groups": groups}


def optimizer_state(tensors: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    """The state_dict that :func:`optimizer_tensors` split (for ``optimizer.load_state_dict``)."""
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        m = re.fullmatch(r"optimizer\.(\d+)\.(\w+)", key)
        if m:
            state.setdefault(int(m.group(1)), {})[m.group(2)] = value
    groups = []
    for g in meta["param_groups"]:
        g = dict(g)
        if isinstance(g.get("betas"), list):
            g["betas"] = tuple(g["betas"])
        groups.append(g)
    return {"state": state, "param_groups": groups}


# --- reading and writing ---------------------------------------------------------------------------------


def write_model_file(path: str | Path, tensors: dict[str, Any], metadata: dict[str, Any]) -> Path:
    """Write tensors and metadata as one safetensors file, atomically (normal file mode)."""
    from safetensors.torch import save

    data = save({k: v.detach().cpu().contiguous() for k, v in tensors.items()},
                metadata={METADATA_KEY: json.dumps(metadata, sort_keys=True, allow_nan=False)})
    target = write_atomic(path, data)
    return target


def _read_regular_file(path: Path, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (no devices, FIFOs or sockets)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as err:
        raise PolicyLoadError(f"model file {str(path)!r} cannot be opened: {err.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise PolicyLoadError(f"model file {str(path)!r} is not a regular file")
        if st.st_size > limit:
            raise PolicyLoadError(f"model file {str(path)!r} is {st.st_size} bytes, more than the {limit} allowed")
        with os.fdopen(os.dup(fd), "rb") as fh:
            return fh.read(limit + 1)
    finally:
        os.close(fd)


def check_regular_file(path: Path) -> None:
    """PolicyLoadError unless ``path`` is an existing regular file (a FIFO or a device would block or never end)."""
    try:
        st = os.stat(path)
    except OSError as err:
        raise PolicyLoadError(f"model file {str(path)!r} cannot be read: {err.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise PolicyLoadError(f"model file {str(path)!r} is not a regular file")


def is_zip(path: Path) -> bool:
    """Whether ``path`` is a regular file that starts like a zip archive (a legacy stable-baselines3 model)."""
    check_regular_file(path)
    with open(path, "rb") as fh:
        return fh.read(4) == b"PK\x03\x04"


def read_model_file(path: str | Path) -> ModelFile:
    """Read and check a safe model file; PolicyLoadError naming the file and field on any problem."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    p = Path(path)
    raw = _read_regular_file(p, MAX_FILE_BYTES)
    if len(raw) < 8:
        raise PolicyLoadError(f"model file {str(p)!r} is not a policy file (too short for a safetensors header)")
    header_len = int.from_bytes(raw[:8], "little")
    if header_len > min(len(raw) - 8, 100 << 20):
        raise PolicyLoadError(f"model file {str(p)!r} is not a policy file or is truncated (bad safetensors header)")
    try:
        header = json.loads(raw[8 : 8 + header_len].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise PolicyLoadError(f"model file {str(p)!r} is not a policy file (its safetensors header is not JSON)") from None
    text = header.get("__metadata__", {}).get(METADATA_KEY) if isinstance(header, dict) else None
    if not isinstance(text, str):
        raise PolicyLoadError(f"model file {str(p)!r} is a safetensors file without eurobot-gym metadata "
                              f"(no {METADATA_KEY!r} entry)")
    try:
        metadata = json.loads(text)
    except json.JSONDecodeError as err:
        raise PolicyLoadError(f"model file {str(p)!r}: its metadata is not valid JSON ({err.msg})") from None
    if not isinstance(metadata, dict):
        raise PolicyLoadError(f"model file {str(p)!r}: its metadata must be a JSON mapping")
    if metadata.get("format") != FORMAT:
        raise PolicyLoadError(f"model file {str(p)!r}: field 'format' is {metadata.get('format')!r}, not {FORMAT!r}")
    version = metadata.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version > FORMAT_VERSION or version < 1:
        raise PolicyLoadError(f"model file {str(p)!r}: format_version {version!r} is not one this version reads "
                              f"(1..{FORMAT_VERSION}); a newer eurobot-gym wrote it?")
    try:
        tensors = load(raw)
    except (SafetensorError, ValueError, RuntimeError) as err:
        raise PolicyLoadError(f"model file {str(p)!r} is corrupt or truncated: {err}") from None
    return ModelFile(p, metadata, tensors)


# --- legacy stable-baselines3 zips ------------------------------------------------------------------------


def _readable(field: Any, name: str, where: str) -> dict[str, Any]:
    """A ``:serialized:`` field's readable summary (never the pickle); ValueError naming the field."""
    if not isinstance(field, dict):
        raise ValueError(f"{where}: field {name!r} is missing or not an object")
    return {k: v for k, v in field.items() if k != ":serialized:"}


def _space_from_summary(summary: dict[str, Any], name: str, where: str) -> Any:
    """A Box or Discrete space from the readable summary SB3 writes beside a pickled space."""
    kind = str(summary.get(":type:", ""))
    if kind.endswith("spaces.discrete.Discrete'>"):
        try:
            n, start = int(summary["n"]), int(summary.get("start", 0))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: field {name!r} has no readable n") from None
        return space_from_json({"type": "Discrete", "n": n, "start": start}, name)
    if kind.endswith("spaces.box.Box'>"):
        try:
            shape = summary["_shape"]
            shape = json.loads(shape.replace("(", "[").replace(")", "]").replace(",]", "]")) if isinstance(shape, str) else shape
        except (KeyError, TypeError, json.JSONDecodeError):
            raise ValueError(f"{where}: field {name!r} has no readable shape") from None
        dtype = summary.get("dtype")
        bounds = {}
        for key in ("low", "high"):
            text = str(summary.get(key, ""))
            values = text.replace("[", " ").replace("]", " ").split()
            try:
                parsed = [float(v) for v in values]
            except ValueError:
                parsed = []
            # numpy's summary elides long arrays ('...'): then the bound is unknown, which no MLP policy reads
            bounds[key] = parsed if parsed and "..." not in text else ("-inf" if key == "low" else "inf")
            if isinstance(bounds[key], list) and len(bounds[key]) != int(np.prod(shape or [0])):
                bounds[key] = "-inf" if key == "low" else "inf"
        return space_from_json({"type": "Box", "shape": shape, "dtype": dtype, **bounds}, name)
    raise ValueError(f"{where}: field {name!r} is a {kind or 'unknown type'}, not a Box or Discrete space")


class NeedsTrust(PolicyLoadError):
    """A legacy zip needs a pickled field that cannot be rebuilt without running its code."""


def read_sb3_zip(path: str | Path) -> ModelFile:
    """A legacy MaskablePPO zip read without unpickling: spaces from summaries, weights with weights_only.

    Raises NeedsTrust when the zip needs what only its pickles hold (a
    custom policy class, activation or policy_kwargs), PolicyLoadError on
    anything malformed.
    """
    import torch

    p = Path(path)
    where = f"model file {str(p)!r}"
    _read_regular_file(p, MAX_FILE_BYTES)  # a regular file of a sane size, or a clear error
    try:
        with zipfile.ZipFile(p) as zf:
            infos = {i.filename: i for i in zf.infolist()}
            for name in ("data", "policy.pth"):
                if name not in infos:
                    raise PolicyLoadError(f"{where} is not a stable-baselines3 model (no {name!r} member)")
                if infos[name].file_size > MAX_ZIP_MEMBER_BYTES:
                    raise PolicyLoadError(f"{where}: member {name!r} unpacks to {infos[name].file_size} bytes")
            data_bytes = zf.read("data")
            weights_bytes = zf.read("policy.pth")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as err:
        raise PolicyLoadError(f"{where} is corrupt: {err}") from None
    try:
        data = json.loads(data_bytes.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise PolicyLoadError(f"{where}: member 'data' is not JSON") from None
    if not isinstance(data, dict):
        raise PolicyLoadError(f"{where}: member 'data' is not a JSON object")
    # the policy class: only its summary is read, and it must be sb3-contrib's MaskableActorCriticPolicy
    cls = _readable(data.get("policy_class"), "policy_class", where) if isinstance(data.get("policy_class"), dict) else {}
    init = str(cls.get("__init__", ""))
    if cls.get("__module__") != "sb3_contrib.common.maskable.policies" or "MaskableActorCriticPolicy.__init__" not in init:
        raise NeedsTrust(f"{where}: its policy class is not sb3-contrib's MaskableActorCriticPolicy (field "
                         "'policy_class'); only its pickled code could rebuild it")
    kwargs = data.get("policy_kwargs", {})
    if isinstance(kwargs, dict) and ":serialized:" in kwargs:
        raise NeedsTrust(f"{where}: field 'policy_kwargs' is pickled (a custom activation or extractor); only its "
                         "code could rebuild it")
    if not isinstance(kwargs, dict) or set(kwargs) - {"net_arch", "ortho_init", "share_features_extractor"}:
        raise NeedsTrust(f"{where}: field 'policy_kwargs' holds {sorted(kwargs) if isinstance(kwargs, dict) else kwargs!r}, "
                         "beyond net_arch / ortho_init / share_features_extractor")
    try:
        obs_space = _space_from_summary(_readable(data.get("observation_space"), "observation_space", where),
                                        "observation_space", where)
        act_space = _space_from_summary(_readable(data.get("action_space"), "action_space", where),
                                        "action_space", where)
    except ValueError as err:
        raise PolicyLoadError(str(err) if str(err).startswith(where) else f"{where}: {err}") from None
    steps = data.get("num_timesteps", 0)
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "policy_class": "MaskableActorCriticPolicy",
        "policy_kwargs": {"net_arch": kwargs.get("net_arch", [64, 64]), "activation_fn": "tanh",
                          "ortho_init": kwargs.get("ortho_init", True),
                          "share_features_extractor": kwargs.get("share_features_extractor", True)},
        "observation_space": space_to_json(obs_space),
        "action_space": space_to_json(act_space),
        "num_timesteps": int(steps) if isinstance(steps, int) else 0,
        "converted_from": {"kind": "stable-baselines3 zip", "file": p.name},
    }
    try:
        state = torch.load(io.BytesIO(weights_bytes), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds on foreign content; weights_only never runs code
        raise PolicyLoadError(f"{where}: member 'policy.pth' is not a weights file ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PolicyLoadError(f"{where}: member 'policy.pth' is not a state_dict of tensors")
    return ModelFile(p, metadata, {f"policy.{k}": v for k, v in state.items()})


def load_sb3_zip_trusted(path: str | Path) -> ModelFile:
    """A legacy zip loaded by stable-baselines3 itself, which UNPICKLES its fields: code in the file runs.

    Only for files whose source the user trusts; warns every time.
    """
    from sb3_contrib import MaskablePPO

    p = Path(path)
    warnings.warn(f"loading {str(p)!r} with pickle (trust=True): any code in this file runs now", stacklevel=2)
    try:
        model = MaskablePPO.load(p, device="cpu")
    except Exception as err:  # sb3 raises many kinds on foreign content
        raise PolicyLoadError(f"model file {str(p)!r} could not be loaded as MaskablePPO: {err}") from None
    try:
        metadata = policy_metadata(model.policy, num_timesteps=int(model.num_timesteps),
                                   converted_from={"kind": "stable-baselines3 zip (trusted)", "file": p.name})
    except TypeError as err:
        raise PolicyLoadError(f"model file {str(p)!r}: {err}") from None
    return ModelFile(p, metadata, {f"policy.{k}": v for k, v in model.policy.state_dict().items()})


# --- writing a trained MaskablePPO ----------------------------------------------------------------------


def save_maskable_ppo(path: str | Path, model: Any, include_optimizer: bool = False, **extra: Any) -> Path:
    """Write a MaskablePPO model's policy (and, for checkpoints, its optimizer state) as a safe model file.

    ``extra`` goes into the metadata as it is (JSON types only): the
    training config, versions, evaluations.
    """
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    meta_extra: dict[str, Any] = {"num_timesteps": int(model.num_timesteps), **extra}
    if include_optimizer:
        opt_tensors, opt_meta = optimizer_tensors(model.policy.optimizer)
        tensors.update(opt_tensors)
        meta_extra["optimizer"] = opt_meta
        meta_extra["n_updates"] = int(getattr(model, "_n_updates", 0))
    return write_model_file(path, tensors, policy_metadata(model.policy, **meta_extra))
