"""Learned policies: a MaskablePPO agent loaded from disk, behind the Policy protocol."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PolicyLoadError", "MaskablePPOPolicy", "load"]


class PolicyLoadError(ValueError):
    """A model file is missing, corrupt, or does not fit the env; the message names the file."""


class MaskablePPOPolicy:
    """A trained sb3-contrib MaskablePPO model; masks are passed to its ``predict``."""

    def __init__(self, model: Any, path: Path) -> None:
        self.model = model
        self.path = path
        self.observation_space = model.observation_space
        self.action_space = model.action_space

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Any]:
        return self.model.predict(observation, state, episode_start, deterministic, action_masks=action_masks)

    def check_compatible(self, observation_space: Any, action_space: Any) -> None:
        """Raise PolicyLoadError if the model was trained for other spaces."""
        check_spaces(self, observation_space, action_space, f"model {str(self.path)!r}")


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


def load(path: str | Path, env: Any = None) -> MaskablePPOPolicy:
    """Load a MaskablePPO model saved by ``train`` (a .zip); with ``env``, check its spaces.

    A missing, truncated or foreign file, or one trained for other spaces,
    is a :class:`PolicyLoadError` naming the file.
    """
    p = Path(path)
    if p.suffix != ".zip" and not p.exists() and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.is_file():
        raise PolicyLoadError(f"model file {str(p)!r} does not exist")
    if not zipfile.is_zipfile(p):
        raise PolicyLoadError(f"model file {str(p)!r} is not a stable-baselines3 model (not a zip archive)")
    try:
        with zipfile.ZipFile(p) as zf:
            names = set(zf.namelist())
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError) as err:
        raise PolicyLoadError(f"model file {str(p)!r} is corrupt: {err}") from None
    if bad is not None:
        raise PolicyLoadError(f"model file {str(p)!r} is corrupt (member {bad!r} fails its checksum)")
    if "data" not in names or "policy.pth" not in names:
        raise PolicyLoadError(f"model file {str(p)!r} is not a stable-baselines3 model (no 'data' / 'policy.pth')")
    from sb3_contrib import MaskablePPO

    try:
        model = MaskablePPO.load(p, device="cpu")
    except Exception as err:  # sb3 raises many kinds on foreign content
        raise PolicyLoadError(f"model file {str(p)!r} could not be loaded as MaskablePPO: {err}") from None
    policy = MaskablePPOPolicy(model, p)
    if env is not None:
        base = getattr(env, "unwrapped", env)
        policy.check_compatible(base.observation_space, base.action_space)
    return policy
