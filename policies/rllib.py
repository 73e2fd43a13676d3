"""RLlib policies: the action-masking PPO module that training uses, and loading a trained one.

Needs the ``scale`` extra (``pip install -e '.[scale]'``: ray[rllib]).

:class:`MaskedPPOTorchRLModule` is RLlib's default PPO torch module with one
change: it takes the Dict observation of
:class:`eurobot_gym.wrappers.ActionMaskObservation`, runs its networks on
``"observations"`` only and adds ``log(action_mask)`` (clamped) to the
action logits, so a masked-out action has probability zero in exploration,
inference and the PPO loss alike.

``policies.make("rllib:PATH")`` loads the module of a checkpoint written by
``python -m train --backend rllib`` (``PATH`` is the run's ``model``
folder, one of its ``checkpoints/`` or the module folder inside one) and
puts it behind the Policy protocol; it does not start Ray.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .learned import PolicyLoadError, check_spaces

try:
    import torch
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.columns import Columns
except ImportError as _err:  # pragma: no cover - depends on the install
    raise ImportError("Ray RLlib is not installed: pip install -e '.[scale]'") from _err

__all__ = ["MaskedPPOTorchRLModule", "RLlibPolicy", "find_module_dir", "load_rllib"]

# log(mask) for a masked-out action: finite, so no NaN in softmax or in the loss's ratios
_LOG_ZERO = -1e9


class MaskedPPOTorchRLModule(DefaultPPOTorchRLModule):
    """PPO actor-critic on ``obs["observations"]``, logits masked by ``obs["action_mask"]``."""

    def __init__(self, *args: Any, observation_space: Any = None, **kwargs: Any) -> None:
        from gymnasium import spaces

        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {"action_mask", "observations"}:
            raise ValueError(
                "MaskedPPOTorchRLModule needs a Dict observation space with keys 'action_mask' and 'observations' "
                f"(wrap the env in eurobot_gym.wrappers.ActionMaskObservation); got {observation_space}"
            )
        self.masked_observation_space = observation_space
        super().__init__(*args, observation_space=observation_space["observations"], **kwargs)

    def get_ctor_args_and_kwargs(self):
        # rebuilt from a checkpoint with the Dict space it was made with
        args, kwargs = super().get_ctor_args_and_kwargs()
        return args, {**kwargs, "observation_space": self.masked_observation_space}

    @staticmethod
    def _split(batch: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        """The mask, and a shallow copy of the batch whose observations are the flat ones."""
        obs = batch[Columns.OBS]
        inner = dict(batch)
        inner[Columns.OBS] = obs["observations"]
        return obs["action_mask"], inner

    @staticmethod
    def _mask(out: dict[str, Any], mask: Any) -> dict[str, Any]:
        out[Columns.ACTION_DIST_INPUTS] = out[Columns.ACTION_DIST_INPUTS] + torch.clamp(torch.log(mask), min=_LOG_ZERO)
        return out

    def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        mask, inner = self._split(batch)
        return self._mask(super()._forward(inner, **kwargs), mask)

    def _forward_train(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
        mask, inner = self._split(batch)
        return self._mask(super()._forward_train(inner, **kwargs), mask)

    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> Any:
        if isinstance(batch[Columns.OBS], dict):
            _, batch = self._split(batch)
        return super().compute_values(batch, embeddings)


def find_module_dir(path: str | Path) -> Path:
    """The RL module folder inside ``path`` (an algorithm checkpoint, or the module folder itself)."""
    p = Path(path)
    if not p.exists():
        raise PolicyLoadError(f"RLlib checkpoint {str(p)!r} does not exist")
    if not p.is_dir():
        raise PolicyLoadError(f"RLlib checkpoint {str(p)!r} is not a folder (an RLlib checkpoint is a folder)")
    candidates = [
        p,
        p / "default_policy",
        p / "learner_group" / "learner" / "rl_module" / "default_policy",
        p / "env_runner" / "rl_module" / "default_policy",
    ]
    for c in candidates:
        if (c / "class_and_ctor_args.pkl").is_file() and any(c.glob("module_state*")):
            return c
    raise PolicyLoadError(f"{str(p)!r} holds no RLlib RL module (looked for learner_group/learner/rl_module/"
                          "default_policy/class_and_ctor_args.pkl)")


class RLlibPolicy:
    """A trained RLlib RL module behind the Policy protocol (greedy on the masked logits when deterministic)."""

    def __init__(self, module: Any, path: Path, seed: int | None = 0) -> None:
        self.module = module
        self.path = path
        space = getattr(module, "masked_observation_space", None)
        self.observation_space = space["observations"] if space is not None else module.observation_space
        self.action_space = module.action_space
        self._rng = np.random.default_rng(seed)

    def check_compatible(self, observation_space: Any, action_space: Any) -> None:
        """Raise PolicyLoadError if the module was trained for other spaces."""
        check_spaces(self, observation_space, action_space, f"RLlib policy {str(self.path)!r}")

    def actor_layers(self) -> list[Any]:
        """The modules that map a flat observation to the (unmasked) action logits, in order (for the ONNX export).

        The actor encoder (its own, or the one shared with the critic) and the
        ``pi`` head, both RLlib MLPs (``net.mlp``: an nn.Sequential).
        """
        encoder = self.module.encoder
        actor = getattr(encoder, "actor_encoder", None)  # None when the actor shares the critic's encoder
        if actor is None:
            actor = getattr(encoder, "encoder", None)
        parts = []
        for name, part in (("actor encoder", actor), ("pi head", getattr(self.module, "pi", None))):
            mlp = getattr(getattr(part, "net", None), "mlp", None)
            if not isinstance(mlp, torch.nn.Sequential):
                raise TypeError(f"RLlib policy {str(self.path)!r}: its {name} is not an MLP ({type(part).__name__}); "
                                "only MLP modules can be exported")
            parts += list(mlp)
        return parts

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]:
        if isinstance(observation, dict):  # the ActionMaskObservation form
            if action_masks is None:
                action_masks = observation["action_mask"]
            observation = observation["observations"]
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        obs2 = obs[None] if single else obs
        n = int(self.action_space.n)
        if action_masks is None:
            mask = np.ones((len(obs2), n), dtype=np.float32)
        else:
            mask = np.asarray(action_masks, dtype=np.float32).reshape(len(obs2), n)
        with torch.no_grad():
            out = self.module.forward_inference(
                {Columns.OBS: {"observations": torch.from_numpy(obs2), "action_mask": torch.from_numpy(mask)}})
        logits = out[Columns.ACTION_DIST_INPUTS].numpy().astype(np.float64)
        if deterministic:
            actions = np.argmax(logits, axis=1)
        else:
            z = logits - logits.max(axis=1, keepdims=True)
            p = np.exp(z)
            p /= p.sum(axis=1, keepdims=True)
            actions = np.array([self._rng.choice(n, p=row) for row in p])
        actions = actions.astype(np.int64)
        return (actions[0] if single else actions), state


def load_rllib(path: str | Path, env: Any = None, seed: int | None = 0) -> RLlibPolicy:
    """Load the RL module of an RLlib checkpoint (see the module docstring); with ``env``, check its spaces."""
    from ray.rllib.core.rl_module.rl_module import RLModule

    module_dir = find_module_dir(path)
    try:
        module = RLModule.from_checkpoint(module_dir)
    except Exception as err:  # RLlib and pickle raise many kinds on foreign or damaged content
        raise PolicyLoadError(f"RLlib checkpoint {str(module_dir)!r} could not be loaded: {type(err).__name__}: {err}") from None
    module.eval()
    policy = RLlibPolicy(module, Path(path), seed=seed)
    if env is not None:
        base = getattr(env, "unwrapped", env)
        policy.check_compatible(base.observation_space, base.action_space)
    return policy
