"""ONNX selectors: an exported actor network run with onnxruntime, behind the Policy protocol.

An ONNX selector file (written by ``python -m policies.export``, see
:mod:`policies.onnx_export`) holds the actor's logits network and nothing
else: one input ``observation`` (float32, shape ``(batch, observation_size)``,
the batch dimension dynamic) and one output ``logits`` (float32,
``(batch, action_count)``). What a robot needs to run it without this
project is in the model's ``metadata_props`` (string keys and values, see
:data:`METADATA_KEYS`): the observation size, the action count, the env id,
the crate slots and carry capacity, both layouts as JSON, and the source
model's name and SHA-256.

Loading parses protobuf: an ONNX file runs no code, so it is the safe way
to share an agent. ``policies.make("onnx:PATH", env)`` needs only numpy and
onnxruntime at run time (not torch); masks are applied as the PPO policy's
deterministic ``predict`` applies them: invalid actions get -inf, then the
argmax.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from .model_format import PolicyLoadError

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "INPUT_NAME",
    "OUTPUT_NAME",
    "METADATA_KEYS",
    "OnnxPolicy",
    "load_onnx",
    "onnx_session",
]

FORMAT = "eurobot-gym/onnx-selector"
FORMAT_VERSION = 1
INPUT_NAME = "observation"
OUTPUT_NAME = "logits"
# metadata_props every selector file carries (values are strings; the *_layout and training ones JSON)
METADATA_KEYS = (
    "eurobot_gym.format",
    "eurobot_gym.format_version",
    "observation_size",
    "action_count",
    "env_id",
    "crate_slots",
    "capacity",
    "observation_layout",
    "action_layout",
    "source_model",
    "source_sha256",
)
MAX_FILE_BYTES = 1 << 30  # a selector is about a megabyte; this bounds what a reader allocates


def onnx_session(model: bytes, where: str) -> Any:
    """An onnxruntime CPU session on one thread, sequential, for the model bytes; PolicyLoadError on failure.

    One intra-op and one inter-op thread: the same numbers on every machine
    and run, and no thread pool competing with the simulation for the cores.
    """
    try:
        import onnxruntime as ort
    except ImportError as err:
        raise PolicyLoadError(f"{where} needs onnxruntime, which is not installed: pip install "
                              f"'eurobot-gym[onnx]' (or pip install -e '.[onnx]'; {err})") from None
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3  # errors only: ORT's warnings go to stderr, not to logging
    try:
        return ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own (pybind) kinds on foreign or damaged content
        text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise PolicyLoadError(f"{where} is not an ONNX model, or a damaged one, or one that needs files beside it "
                              f"(onnxruntime: {text})") from None


def _read_file(path: Path) -> bytes:
    """The bytes of a regular file of at most MAX_FILE_BYTES; PolicyLoadError naming the file otherwise."""
    where = f"ONNX selector {str(path)!r}"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise PolicyLoadError(f"{where} does not exist") from None
    except OSError as err:
        raise PolicyLoadError(f"{where} cannot be read: {err.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise PolicyLoadError(f"{where} is not a regular file")
    if st.st_size > MAX_FILE_BYTES:
        raise PolicyLoadError(f"{where} is {st.st_size} bytes, more than the {MAX_FILE_BYTES} allowed")
    with open(path, "rb") as fh:
        return fh.read(MAX_FILE_BYTES + 1)


def _int_prop(props: dict[str, str], key: str, where: str) -> int:
    value = props.get(key)
    try:
        number = int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PolicyLoadError(f"{where}: metadata {key!r} must be an integer (got {value!r})") from None
    if number < 1:
        raise PolicyLoadError(f"{where}: metadata {key!r} must be positive (got {number})")
    return number


class OnnxPolicy:
    """An ONNX selector behind the Policy protocol: the logits from onnxruntime, masked, then the argmax.

    ``metadata`` is the file's metadata_props (strings). ``logits(obs)`` gives
    the raw network output, (N, action_count) float32. ``predict`` with
    ``deterministic=False`` samples from the masked softmax with its own
    Generator (``seed``).
    """

    def __init__(self, session: Any, path: Path, metadata: dict[str, str], seed: int | None = 0) -> None:
        from gymnasium import spaces

        self.session = session
        self.path = path
        self.metadata = dict(metadata)
        where = f"ONNX selector {str(path)!r}"
        self.observation_size = _int_prop(metadata, "observation_size", where)
        self.action_count = _int_prop(metadata, "action_count", where)
        self.env_id = metadata.get("env_id", "")
        self.observation_space = spaces.Box(-1.0, 1.0, (self.observation_size,), dtype=np.float32)
        self.action_space = spaces.Discrete(self.action_count)
        self._rng = np.random.default_rng(seed)
        self._check_graph(where)

    def _check_graph(self, where: str) -> None:
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in inputs] != [INPUT_NAME] or OUTPUT_NAME not in [o.name for o in outputs]:
            raise PolicyLoadError(f"{where}: the graph must take one input {INPUT_NAME!r} and give {OUTPUT_NAME!r} "
                                  f"(it takes {[i.name for i in inputs]}, gives {[o.name for o in outputs]})")
        shape = list(inputs[0].shape)
        if inputs[0].type != "tensor(float)" or len(shape) != 2 or shape[1] != self.observation_size:
            raise PolicyLoadError(f"{where}: input {INPUT_NAME!r} is {inputs[0].type} {shape}; its metadata says "
                                  f"float32 [batch, {self.observation_size}]")
        out = next(o for o in outputs if o.name == OUTPUT_NAME)
        if len(out.shape) != 2 or out.shape[1] != self.action_count:
            raise PolicyLoadError(f"{where}: output {OUTPUT_NAME!r} has shape {list(out.shape)}; its metadata says "
                                  f"[batch, {self.action_count}]")

    def check_compatible(self, observation_space: Any, action_space: Any) -> None:
        """Raise PolicyLoadError if the selector was exported for other spaces than the env's."""
        shape = tuple(getattr(observation_space, "shape", ()) or ())
        if shape != (self.observation_size,):
            raise PolicyLoadError(
                f"ONNX selector {str(self.path)!r} expects observations of size {self.observation_size} "
                f"(exported for {self.env_id or 'an unknown env'}, crate_slots={self.metadata.get('crate_slots')}), "
                f"the env gives shape {shape} (another crate_slots setting?)")
        n = getattr(action_space, "n", None)
        if n != self.action_count:
            raise PolicyLoadError(f"ONNX selector {str(self.path)!r} has {self.action_count} actions, the env has {n}")

    def logits(self, observation: np.ndarray) -> np.ndarray:
        """The network's logits for a batch (N, observation_size) or one observation (then (1, action_count))."""
        obs = np.ascontiguousarray(observation, dtype=np.float32)
        batch = obs.reshape(1, -1) if obs.ndim == 1 else obs
        if batch.ndim != 2 or batch.shape[1] != self.observation_size:
            raise ValueError(f"observation has shape {obs.shape}; ONNX selector {self.path.name!r} expects "
                             f"({self.observation_size},) or (N, {self.observation_size})")
        return self.session.run([OUTPUT_NAME], {INPUT_NAME: batch})[0]

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]:
        single = np.ndim(observation) == 1
        logits = self.logits(observation).astype(np.float64)
        if action_masks is not None:
            mask = np.asarray(action_masks, dtype=bool).reshape(len(logits), self.action_count)
            if not mask.any(axis=1).all():
                raise ValueError("an action mask allows no action (the env's always allows scan)")
            logits = np.where(mask, logits, -np.inf)
        if deterministic:
            actions = np.argmax(logits, axis=1)
        else:
            z = np.exp(logits - logits.max(axis=1, keepdims=True))
            p = z / z.sum(axis=1, keepdims=True)
            actions = np.array([self._rng.choice(self.action_count, p=row) for row in p])
        actions = actions.astype(np.int64)
        return (actions[0] if single else actions), state


def load_onnx(path: str | Path, env: Any = None, seed: int | None = 0) -> OnnxPolicy:
    """Load an ONNX selector (see the module docstring); with ``env``, check its spaces.

    A missing file, one that is not ONNX, one without this project's
    metadata, or one exported for other spaces is a :class:`PolicyLoadError`
    naming the file and the reason; so is a missing onnxruntime.
    """
    p = Path(path)
    where = f"ONNX selector {str(p)!r}"
    raw = _read_file(p)
    # from the bytes, not the path: a graph that points at external data files finds none
    session = onnx_session(raw, where)
    props = dict(session.get_modelmeta().custom_metadata_map)
    if props.get("eurobot_gym.format") != FORMAT:
        raise PolicyLoadError(f"{where} is an ONNX model without eurobot-gym selector metadata "
                              f"('eurobot_gym.format' is {props.get('eurobot_gym.format')!r}, not {FORMAT!r}); "
                              "export one with python -m policies.export")
    version = props.get("eurobot_gym.format_version")
    if version not in [str(v) for v in range(1, FORMAT_VERSION + 1)]:
        raise PolicyLoadError(f"{where}: format_version {version!r} is not one this version reads "
                              f"(1..{FORMAT_VERSION}); a newer eurobot-gym wrote it?")
    for key in ("observation_layout", "action_layout"):
        try:
            json.loads(props.get(key, ""))
        except json.JSONDecodeError:
            raise PolicyLoadError(f"{where}: metadata {key!r} is missing or not JSON") from None
    policy = OnnxPolicy(session, p, props, seed=seed)
    if env is not None:
        base = getattr(env, "unwrapped", env)
        policy.check_compatible(base.observation_space, base.action_space)
    return policy
