"""Learned policies: a MaskablePPO agent loaded from a safe model file, behind the Policy protocol."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .model_format import (
    PolicyLoadError,
    NeedsTrust,
    build_policy,
    is_zip,
    load_sb3_zip_trusted,
    read_model_file,
    read_sb3_zip,
)

__all__ = ["PolicyLoadError", "MaskablePPOPolicy", "load", "resolve_model_path", "SHIPPED_MODELS"]

# the agents shipped inside the package: ``ppo:NAME`` finds them from any working folder
SHIPPED_MODELS = Path(__file__).resolve().parent / "models"
MODEL_SUFFIXES = (".safetensors", ".zip")


class MaskablePPOPolicy:
    """A trained MaskablePPO policy network (sb3-contrib's MaskableActorCriticPolicy) behind the Policy protocol.

    ``metadata`` is the model file's JSON (spaces, net_arch, step count, and
    what training recorded); masks are passed to the network's ``predict``.
    """

    def __init__(self, network: Any, path: Path, metadata: dict[str, Any] | None = None) -> None:
        self.network = network
        self.path = path
        self.metadata = dict(metadata or {})
        self.observation_space = network.observation_space
        self.action_space = network.action_space
        self._actor: Any = None  # the traced actor of one observation (built at the first call)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_actor"] = None  # a traced module does not pickle; a copy traces its own
        return state

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation)
        if deterministic and obs.ndim == 1 and obs.shape == self.observation_space.shape:
            return np.asarray(self.choose(obs, action_masks)), state
        return self.network.predict(observation, state, episode_start, deterministic, action_masks=action_masks)

    def logits(self, observation: np.ndarray) -> np.ndarray:
        """The actor's action logits for one flat observation, unmasked (float32).

        The actor (features, extractor, action net) runs as a TorchScript
        trace of itself, built at the first call: the same operations on the
        same weights, so the same logits bit for bit, without the Python
        overhead of each module and operation (the slot network's decision
        in about half the time). A network the tracer cannot follow runs as
        it is.
        """
        import torch

        net = self.network
        with torch.inference_mode():
            x = torch.as_tensor(np.asarray(observation, dtype=np.float32)[None])
            if not net.share_features_extractor:  # SB3's own path (the actor's extractor apart)
                return net.get_distribution(x).distribution.logits[0].numpy()
            actor = self._actor
            if actor is None:
                actor = self._actor = _trace_actor(net, x)
            return actor(x)[0].numpy()

    def choose(self, observation: np.ndarray, action_masks: np.ndarray | None = None) -> int:
        """The deterministic choice for one observation: the valid action of the highest logit.

        The same action as the network's masked ``predict(deterministic=True)``
        (the mode of the masked distribution), without building the
        distribution: a third of the time for the slot network.
        """
        logits = self.logits(observation)
        if action_masks is not None:
            mask = np.asarray(action_masks, dtype=bool).reshape(-1)
            if mask.shape != logits.shape:
                raise ValueError(f"action mask has {mask.size} entries; the model has {logits.size} actions")
            logits = np.where(mask, logits, -np.inf)
        return int(np.argmax(logits))

    def check_compatible(self, observation_space: Any, action_space: Any) -> None:
        """Raise PolicyLoadError if the model was trained for other spaces."""
        check_spaces(self, observation_space, action_space, f"model {str(self.path)!r}")

    def actor_layers(self) -> list[Any]:
        """The modules that map a flat observation to the action logits, in order (for the ONNX export).

        The features extractor of a 1-D Box observation is a Flatten (a
        no-op on a batch); any other one is refused rather than left out.
        A SlotPolicy's actor is its SlotNetwork, then the identity.
        """
        from stable_baselines3.common.torch_layers import FlattenExtractor

        from .slot_policy import SlotNetwork

        net = self.network
        extractor = net.features_extractor if net.share_features_extractor else net.pi_features_extractor
        if type(extractor) is not FlattenExtractor or len(net.observation_space.shape) != 1:
            raise TypeError(f"model {str(self.path)!r}: only a flat observation with a FlattenExtractor can be "
                            f"exported (got {type(extractor).__name__}, shape {net.observation_space.shape})")
        if type(net.mlp_extractor) is SlotNetwork:
            return [net.mlp_extractor, net.action_net]
        return [*net.mlp_extractor.policy_net, net.action_net]


def _actor_of(net: Any) -> Any:
    """The module observation -> action logits of a MaskableActorCriticPolicy ``net`` that shares its extractor."""
    import torch

    class Actor(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.net.action_net(self.net.mlp_extractor.forward_actor(self.net.extract_features(x)))

    return Actor().eval()


def _trace_actor(net: Any, example: Any) -> Any:
    """The actor of ``net`` traced on ``example`` (one observation), or the module itself if tracing fails."""
    import torch

    actor = _actor_of(net)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # recent torch releases mark torch.jit deprecated (in favour of torch.compile, which needs a C++
            # compiler at run time, or torch.export); the trace still runs the same kernels, and a
            # torch without it falls back to the modules below
            warnings.simplefilter("ignore", DeprecationWarning)
            example = example.clone()  # a tensor made in inference mode cannot be traced with
            return torch.jit.trace(actor, example, check_trace=False)
    except Exception:  # noqa: BLE001 - any failure to trace leaves the eager module, which gives the same logits
        return actor


def check_spaces(policy: Any, observation_space: Any, action_space: Any, name: str) -> None:
    """Raise PolicyLoadError, naming ``name``, if ``policy``'s spaces are not the env's."""
    if tuple(policy.observation_space.shape) != tuple(observation_space.shape):
        raise PolicyLoadError(
            f"{name} expects observations of shape {tuple(policy.observation_space.shape)}, "
            f"the env gives {tuple(observation_space.shape)} (another crate_slots setting?)"
        )
    if getattr(policy.action_space, "n", None) != getattr(action_space, "n", None):
        raise PolicyLoadError(
            f"{name} has {getattr(policy.action_space, 'n', '?')} actions, the env has {getattr(action_space, 'n', '?')}"
        )


def resolve_model_path(path: str | Path) -> Path:
    """The model file that ``ppo:PATH`` names.

    ``PATH`` as given if it is a file; else with the suffix ``.safetensors``
    (then ``.zip``) added; else, for a bare name such as ``ppo_fast``, the
    shipped model of that name in :data:`SHIPPED_MODELS`. A name that
    matches nothing is returned as given (loading it then names the file).
    """
    p = Path(path)
    candidates = [p] + [p.with_name(p.name + s) for s in MODEL_SUFFIXES if p.suffix not in MODEL_SUFFIXES]
    if len(p.parts) == 1:
        candidates += [SHIPPED_MODELS / c.name for c in candidates]
    for c in candidates:
        if c.is_file():
            return c
    return p


def load(path: str | Path, env: Any = None, trust: bool = False) -> MaskablePPOPolicy:
    """Load a trained MaskablePPO policy; with ``env``, check its spaces. Nothing is unpickled unless ``trust``.

    ``path`` is a model file (``.safetensors``, see :mod:`policies.model_format`),
    a legacy stable-baselines3 ``.zip`` (read without unpickling), or the name
    of a shipped model (``ppo_fast``). A missing, truncated, foreign or unsafe
    file, or one trained for other spaces, is a :class:`PolicyLoadError`
    naming the file and the reason. ``trust=True`` lets stable-baselines3
    unpickle a legacy zip that needs it (code in the file then runs; a
    warning says so).
    """
    p = resolve_model_path(path)
    if not p.exists():
        raise PolicyLoadError(f"model file {str(p)!r} does not exist (nor a shipped model of that name in "
                              f"{str(SHIPPED_MODELS)!r})")
    if is_zip(p):
        try:
            content = read_sb3_zip(p)
        except NeedsTrust as err:
            if not trust:
                raise PolicyLoadError(
                    f"{err}. Loading it would unpickle code from the file. If you trust its source, convert it "
                    f"once: python -m policies.convert {str(p)!r} --trust-model --out model.safetensors"
                ) from None
            content = load_sb3_zip_trusted(p)
    else:
        content = read_model_file(p)
    try:
        network = build_policy(content.metadata)
    except (ValueError, TypeError) as err:
        raise PolicyLoadError(f"model file {str(p)!r}: {err}") from None
    try:
        network.load_state_dict(content.policy_state(), strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0:3]
        raise PolicyLoadError(f"model file {str(p)!r}: its weights do not fit the network it describes: "
                              f"{' '.join(first)}") from None
    network.set_training_mode(False)
    policy = MaskablePPOPolicy(network, p, content.metadata)
    if env is not None:
        base = getattr(env, "unwrapped", env)
        policy.check_compatible(base.observation_space, base.action_space)
    return policy
