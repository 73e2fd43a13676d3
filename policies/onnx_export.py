"""Exporting a learned policy's actor as an ONNX selector: its layers translated op by op, the env's layout as metadata.

The actor of every learned policy here is a chain of ``nn.Linear`` layers
and elementwise activations (stable-baselines3's ``policy_net`` then
``action_net``; RLlib's actor encoder then ``pi``). Each policy type says
which modules make its actor (``actor_layers()``); :func:`actor_graph`
writes them as ONNX nodes (``Gemm`` and the activation's op) with the
weights as initializers. Building the graph from the layers, rather than
tracing the network with ``torch.onnx.export``, needs only the ``onnx``
package: torch 2.13's default exporter (``dynamo=True``) needs onnxscript
besides, and the TorchScript one (``dynamo=False``) is deprecated and
slated for removal. A layer this translator does not know is an error
naming it, never a silently different graph; the parity tests compare the
result with PyTorch's logits.

The file format (input, output, metadata_props) is :mod:`policies.onnx_policy`'s.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from eurobot_gym.files import write_atomic
from eurobot_gym.provenance import sha256_file, versions

from .onnx_policy import FORMAT, FORMAT_VERSION, INPUT_NAME, OUTPUT_NAME

__all__ = ["OPSET", "ExportError", "actor_graph", "export_selector", "layout_json", "selector_metadata", "source_digest"]

OPSET = 17  # onnxruntime >= 1.14 runs it; every op used here exists in it
IR_VERSION = 8  # the IR version of opset 17 (onnx's newest would shut out older runtimes)
DEFAULT_ENV_ID = "EurobotMission-v0"


class ExportError(ValueError):
    """A policy cannot be exported (no network, or a layer the translator does not know); the message says which."""


def _require_onnx() -> Any:
    try:
        import onnx
    except ImportError as err:
        raise ExportError(f"exporting needs the onnx package, which is not installed: pip install "
                          f"'eurobot-gym[onnx]' ({err})") from None
    return onnx


def actor_graph(layers: list[Any], observation_size: int, action_count: int, name: str = "actor") -> Any:
    """The ONNX graph ``observation (batch, observation_size) -> logits (batch, action_count)`` of ``layers``.

    ``layers``: torch modules applied in order. Known: Linear, Tanh, ReLU,
    ELU, LeakyReLU, Sigmoid, SiLU, GELU (exact), and the no-ops Identity
    and Flatten (on (batch, features) input). Anything else: ExportError.
    """
    import torch.nn as nn

    _require_onnx()
    from onnx import TensorProto, helper, numpy_helper

    nodes: list[Any] = []
    initializers: list[Any] = []
    x, width = INPUT_NAME, observation_size

    def const(value: float, tag: str) -> str:
        initializers.append(numpy_helper.from_array(np.array(value, dtype=np.float32), tag))
        return tag

    for i, layer in enumerate(layers):
        out = f"h{i}"
        kind = type(layer)
        if kind is nn.Linear:
            w = layer.weight.detach().cpu().numpy().astype(np.float32)
            if w.shape[1] != width:
                raise ExportError(f"layer {i} ({layer}) takes {w.shape[1]} features, the one before gives {width}")
            initializers.append(numpy_helper.from_array(w, f"w{i}"))
            inputs = [x, f"w{i}"]
            if layer.bias is not None:
                initializers.append(numpy_helper.from_array(layer.bias.detach().cpu().numpy().astype(np.float32), f"b{i}"))
                inputs.append(f"b{i}")
            nodes.append(helper.make_node("Gemm", inputs, [out], name=f"linear{i}", transB=1))
            width = w.shape[0]
        elif kind in (nn.Identity, nn.Flatten):
            continue  # on (batch, features) both give their input
        elif kind is nn.Tanh:
            nodes.append(helper.make_node("Tanh", [x], [out], name=f"tanh{i}"))
        elif kind is nn.ReLU:
            nodes.append(helper.make_node("Relu", [x], [out], name=f"relu{i}"))
        elif kind is nn.Sigmoid:
            nodes.append(helper.make_node("Sigmoid", [x], [out], name=f"sigmoid{i}"))
        elif kind is nn.ELU:
            nodes.append(helper.make_node("Elu", [x], [out], name=f"elu{i}", alpha=float(layer.alpha)))
        elif kind is nn.LeakyReLU:
            nodes.append(helper.make_node("LeakyRelu", [x], [out], name=f"leaky_relu{i}",
                                          alpha=float(layer.negative_slope)))
        elif kind is nn.SiLU:
            nodes.append(helper.make_node("Sigmoid", [x], [f"{out}_sig"], name=f"silu{i}_sigmoid"))
            nodes.append(helper.make_node("Mul", [x, f"{out}_sig"], [out], name=f"silu{i}"))
        elif kind is nn.GELU and layer.approximate == "none":
            # x * (1 + erf(x / sqrt 2)) / 2: opset 17 has no Gelu op (opset 20 does)
            nodes += [
                helper.make_node("Mul", [x, const(1.0 / math.sqrt(2.0), f"c{i}_rsqrt2")], [f"{out}_s"]),
                helper.make_node("Erf", [f"{out}_s"], [f"{out}_erf"]),
                helper.make_node("Add", [f"{out}_erf", const(1.0, f"c{i}_one")], [f"{out}_1p"]),
                helper.make_node("Mul", [x, f"{out}_1p"], [f"{out}_x1p"]),
                helper.make_node("Mul", [f"{out}_x1p", const(0.5, f"c{i}_half")], [out], name=f"gelu{i}"),
            ]
        else:
            raise ExportError(f"layer {i} ({layer}) is not one the ONNX translator knows (Linear and elementwise "
                              "activations: Tanh, ReLU, ELU, LeakyReLU, Sigmoid, SiLU, exact GELU)")
        x = out
    if width != action_count:
        raise ExportError(f"the actor's last layer gives {width} outputs, the action space has {action_count}")
    if not nodes:
        raise ExportError("the actor has no layers")
    nodes[-1].output[0] = OUTPUT_NAME
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", observation_size])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", action_count])],
        initializers,
    )
    return graph


def _span(s: slice | int) -> list[int]:
    return [s.start, s.stop] if isinstance(s, slice) else [s, s + 1]


def layout_json(env: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The env's observation and action layouts as JSON: index ranges [start, stop) by field."""
    base = getattr(env, "unwrapped", env)
    obs, act = base.layout, base.actions
    observation = {
        "size": obs.size,
        "crate_slots": obs.crate_slots,
        "capacity": obs.capacity,
        "fields": {name: _span(getattr(obs, name)) for name in
                   ("pose", "uncertainty", "carried", "time_left", "crates", "pantries", "nest", "opponent")},
        "per_crate_slot": ["known", "x / 3 m", "y / 2 m", "colour (+1 ours, -1 theirs)", "collected"],
        "per_pantry": ["known", "x / 3 m", "y / 2 m", "our crates / 4", "their crates / 4"],
        "reference": "eurobot_gym.spaces.ObservationLayout",
    }
    action = {
        "n": act.n,
        "fetch_crate_slot": [0, act.crate_slots],
        "deliver_to_pantry": [act.deliver0, act.deliver_nest],
        "deliver_nest": act.deliver_nest,
        "park": act.park,
        "scan": act.scan,
        "always_valid": act.scan,
        "reference": "eurobot_gym.spaces.ActionLayout",
    }
    return observation, action


def source_digest(files: list[Path], root: Path | None = None) -> str:
    """SHA-256 of one model file; of several (an RLlib folder), of their ``sha256sum``-style lines, sorted."""
    if len(files) == 1:
        return sha256_file(files[0])
    lines = sorted(f"{sha256_file(f)}  {f.relative_to(root) if root else f.name}" for f in files)
    return hashlib.sha256("\n".join(lines).encode("utf-8")).hexdigest()


def selector_metadata(spec: str, env: Any, env_id: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The metadata_props of a selector exported from ``spec`` for ``env`` (every value a string)."""
    import policies

    base = getattr(env, "unwrapped", env)
    observation, action = layout_json(env)
    files = policies.model_files(spec)
    root = Path(spec.split(":", 1)[1]) if spec.startswith("rllib:") else None
    installed = versions()
    installed["onnx"] = _onnx_version()
    props = {
        "eurobot_gym.format": FORMAT,
        "eurobot_gym.format_version": str(FORMAT_VERSION),
        "observation_size": str(int(base.observation_space.shape[0])),
        "action_count": str(int(base.action_space.n)),
        "env_id": env_id,
        "crate_slots": str(base.layout.crate_slots),
        "capacity": str(base.layout.capacity),
        "observation_layout": json.dumps(observation, sort_keys=True),
        "action_layout": json.dumps(action, sort_keys=True),
        "source_model": spec,
        "source_files": json.dumps([str(f.relative_to(root)) if root else f.name for f in files]),
        "source_sha256": source_digest(files, root),
        "mask_rule": "invalid actions (env.action_masks() False) get -inf before the argmax; scan is always valid",
        "exported_with": json.dumps({k: installed.get(k, "?") for k in ("torch", "onnx", "gymnasium")}
                                    | {"opset": OPSET}, sort_keys=True),
    }
    props.update(extra or {})
    return props


def _onnx_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("onnx")
    except PackageNotFoundError:
        return "not installed"


def _recorded_env(policy: Any) -> tuple[str | None, dict[str, Any]]:
    """The env id and env config a policy's training recorded, if it can be found.

    A model file's metadata (``training.config``); for an RLlib checkpoint,
    the run's ``config.yaml`` (``python -m train`` writes it in the run
    folder, above ``model/`` and ``checkpoints/<name>/``).
    """
    training = getattr(policy, "metadata", {}).get("training")
    config = training.get("config") if isinstance(training, dict) else None
    if config is None and getattr(policy, "path", None) is not None and Path(policy.path).is_dir():
        import yaml

        folder = Path(policy.path).resolve()
        for run in (folder, folder.parent, folder.parent.parent):
            try:
                found = yaml.safe_load((run / "config.yaml").read_text(encoding="utf-8"))
            except (OSError, yaml.YAMLError, UnicodeDecodeError):
                continue
            if isinstance(found, dict) and found.get("backend") == "rllib":
                config = found
                break
    if isinstance(config, dict) and isinstance(config.get("env_id"), str):
        env_config = config.get("env_config")
        return config["env_id"], env_config if isinstance(env_config, dict) else {}
    return None, {}


def export_selector(spec: str, out: str | Path, env_id: str | None = None) -> Path:
    """Export the actor of ``spec`` (``ppo:PATH`` or ``rllib:PATH``) as an ONNX selector at ``out``; returns ``out``.

    ``env_id``: the env whose layout the file records (default: the one the
    model's training recorded, see :func:`_recorded_env`, else
    EurobotMission-v0), made with the env config training recorded (its
    crate_slots decide the layout); the model's spaces are checked against
    it. The file is checked with onnx's checker and written atomically.
    """
    import gymnasium as gym

    import eurobot_gym  # noqa: F401  (registers the env ids)
    import policies

    onnx = _require_onnx()
    if not (spec.startswith("ppo:") or spec.startswith("rllib:")):
        raise ExportError(f"only learned policies can be exported (ppo:PATH or rllib:PATH), not {spec!r}")
    policy = policies.make(spec)
    recorded, env_config = _recorded_env(policy)
    env_id = env_id or recorded or DEFAULT_ENV_ID
    if env_id not in eurobot_gym.ENV_IDS:
        raise ExportError(f"unknown env id {env_id!r}: one of {', '.join(eurobot_gym.ENV_IDS)}")
    env = gym.make(env_id, config=env_config or None)
    try:
        policy.check_compatible(env.unwrapped.observation_space, env.unwrapped.action_space)
        try:
            layers = policy.actor_layers()
        except TypeError as err:  # a network the export does not cover (another features extractor, a recurrent encoder)
            raise ExportError(str(err)) from None
        obs_size = int(env.unwrapped.observation_space.shape[0])
        n = int(env.unwrapped.action_space.n)
        graph = actor_graph(layers, obs_size, n, name="eurobot_gym_selector")
        props = selector_metadata(spec, env, env_id)
    finally:
        env.close()
    from onnx import helper

    model = helper.make_model(graph, producer_name="eurobot-gym", producer_version=versions().get("eurobot-gym", ""),
                              opset_imports=[helper.make_opsetid("", OPSET)],
                              doc_string=f"eurobot-gym option selector: the actor logits of {spec}")
    model.ir_version = IR_VERSION
    helper.set_model_props(model, props)
    onnx.checker.check_model(model, full_check=True)
    return write_atomic(Path(out), model.SerializeToString())

