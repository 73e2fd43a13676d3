"""Exporting a learned policy's actor as an ONNX selector: its layers translated op by op, the env's layout as metadata.

The actor of a learned policy here is a chain of ``nn.Linear`` layers and
elementwise activations (stable-baselines3's ``policy_net`` then
``action_net``; RLlib's actor encoder then ``pi``), or a
:class:`policies.slot_policy.SlotNetwork` (then the identity). Each policy
type says which modules make its actor (``actor_layers()``);
:func:`actor_graph` writes them as ONNX nodes (``Gemm`` and the
activation's op, :mod:`policies.onnx_graph`; the SlotNetwork's slicing,
distances, pools and shared encoders, :mod:`policies.onnx_slot`) with the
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
from pathlib import Path
from typing import Any

from eurobot_gym.files import write_atomic
from eurobot_gym.provenance import sha256_file, versions

from .onnx_graph import OPSET, ExportError, GraphBuilder, layer_nodes, require_onnx
from .onnx_policy import FORMAT, FORMAT_VERSION, INPUT_NAME, OUTPUT_NAME

__all__ = ["OPSET", "ExportError", "actor_graph", "export_selector", "layout_json", "selector_metadata", "source_digest"]

IR_VERSION = 8  # the IR version of opset 17 (onnx's newest would shut out older runtimes)
DEFAULT_ENV_ID = "EurobotMission-v0"


def actor_graph(layers: list[Any], observation_size: int, action_count: int, name: str = "actor") -> Any:
    """The ONNX graph ``observation (batch, observation_size) -> logits (batch, action_count)`` of ``layers``.

    ``layers``: torch modules applied in order. Known: Linear, Tanh, ReLU,
    ELU, LeakyReLU, Sigmoid, SiLU, GELU (exact), the no-ops Identity and
    Flatten (on (batch, features) input), and a
    :class:`policies.slot_policy.SlotNetwork` (its ``forward_actor``,
    written by :mod:`policies.onnx_slot`). Anything else: ExportError.
    """
    from onnx import TensorProto, helper

    from .onnx_slot import slot_network_nodes
    from .slot_policy import SlotNetwork

    g = GraphBuilder()
    g.name(INPUT_NAME)
    x, width = INPUT_NAME, observation_size
    for i, layer in enumerate(layers):
        if type(layer) is SlotNetwork:
            x, width = slot_network_nodes(g, layer, x, width)
        else:
            x, width = layer_nodes(g, layer, x, width, f"layer{i}", label=f"layer {i}")
    if width != action_count:
        raise ExportError(f"the actor's last layer gives {width} outputs, the action space has {action_count}")
    if not g.nodes:
        raise ExportError("the actor has no layers")
    if list(g.nodes[-1].output) == [x]:
        g.nodes[-1].output[0] = OUTPUT_NAME
    else:  # the last layers were no-ops on a value computed earlier
        g.nodes.append(helper.make_node("Identity", [x], [OUTPUT_NAME], name=OUTPUT_NAME))
    return helper.make_graph(
        g.nodes, name,
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", observation_size])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", action_count])],
        g.initializers,
    )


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

    onnx = require_onnx()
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

