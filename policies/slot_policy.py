"""SlotPolicy: an actor-critic that scores every crate slot and every pantry with one shared network.

The mission env's actions are slots (FETCH crate slot i, DELIVER to pantry
j, then nest, park, scan), and a slot's number says nothing: world-model
ids are handed out as crates are seen. A plain MLP over the flat
observation must learn the same "how good is fetching this crate" 32 times
over, once per slot; this network learns it once. It reads the flat v0
observation (:class:`eurobot_gym.spaces.ObservationLayout`), so the env is
unchanged, and computes from it, in the network:

* per crate slot: its own fields, its offset and distance from the robot
  [m], the number of other known, uncollected crates within 0.3 m of it
  (what a batch of picks there could hold) and its distance to the nearest
  known pantry [m];
* per pantry: its own fields and its offset and distance from the robot;
* a context vector: the robot's own fields (pose, uncertainty, load, clock,
  nest, opponent) with masked mean and max pools of the crate and pantry
  encodings.

Crate and pantry logits come from one head each, applied to every slot with
the context; nest, park and scan from the context alone; the value from the
context. Invalid actions are masked by the policy as in any
MaskableActorCriticPolicy. Only torch operations: :mod:`policies.onnx_slot`
writes the same computation as ONNX ops (``python -m policies.export``), so
a change to :meth:`SlotNetwork._encode` or ``_logits`` must be made there
too (tests/policies/test_onnx.py fails until it is).
"""

from __future__ import annotations

from typing import Any

import torch
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from torch import nn

from eurobot_gym import rules
from eurobot_gym.spaces import N_PANTRIES, ObservationLayout

__all__ = ["SlotNetwork", "SlotPolicy", "crate_slots_for"]

_SCALE = (rules.TABLE_LENGTH, rules.TABLE_WIDTH)
_EXTRA_ACTIONS = N_PANTRIES + 3  # deliver to each pantry, nest, park, scan


def crate_slots_for(n_actions: int) -> int:
    """The crate slots of an action space of ``n_actions`` (slots + pantries + nest, park, scan)."""
    slots = int(n_actions) - _EXTRA_ACTIONS
    if slots < 1:
        raise ValueError(f"an action space of {n_actions} has no crate slots (needs more than {_EXTRA_ACTIONS})")
    return slots


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SlotNetwork(nn.Module):
    """The shared-slot extractor: ``forward(obs) -> (logits over all actions, value features)``.

    It stands where SB3 puts its MlpExtractor; the policy's action net is the
    identity, since the latent already holds one logit per action.
    """

    def __init__(self, crate_slots: int, hidden: int = 128, batch_radius: float = 0.3) -> None:
        super().__init__()
        self.crate_slots = crate_slots
        self.hidden = hidden
        self.batch_radius = batch_radius
        self.table_scale = _SCALE  # [m] per observation unit of x, y (read by policies.onnx_slot)
        self.pantry_slots = N_PANTRIES
        layout = ObservationLayout(crate_slots, 1)
        self.obs_size = layout.size
        self.crate_span = (layout.crates.start, layout.crates.stop)
        self.pantry_span = (layout.pantries.start, layout.pantries.stop)
        self.own_fields = [*range(0, 8), layout.nest, *range(layout.opponent.start, layout.opponent.stop)]
        own = len(self.own_fields)
        self.crate_encoder = _mlp([5 + 5 + own, hidden, hidden])
        self.pantry_encoder = _mlp([5 + 3 + own, hidden, hidden])
        self.context = _mlp([own + 4 * hidden, hidden, hidden])
        self.crate_head = _mlp([2 * hidden, hidden, 1])
        self.pantry_head = _mlp([2 * hidden, hidden, 1])
        self.other_head = nn.Linear(hidden, 3)
        self.latent_dim_pi = crate_slots + _EXTRA_ACTIONS
        self.latent_dim_vf = hidden

    def _encode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Crate encodings (B, S, H), pantry encodings (B, P, H), context (B, H)."""
        b = obs.shape[0]
        scale = obs.new_tensor(self.table_scale)
        own = obs[:, self.own_fields]
        robot = obs[:, 0:2] * scale  # [m]
        crates = obs[:, self.crate_span[0]:self.crate_span[1]].reshape(b, self.crate_slots, 5)
        pantries = obs[:, self.pantry_span[0]:self.pantry_span[1]].reshape(b, self.pantry_slots, 5)
        crate_xy = crates[..., 1:3] * scale
        pantry_xy = pantries[..., 1:3] * scale
        live = crates[..., 0] * (1.0 - crates[..., 4])  # known and not collected
        known_pantry = pantries[..., 0]
        c_off = crate_xy - robot[:, None, :]
        c_dist = torch.sqrt((c_off ** 2).sum(-1) + 1e-9)
        pair = torch.sqrt(((crate_xy[:, :, None, :] - crate_xy[:, None, :, :]) ** 2).sum(-1) + 1e-9)
        near = ((pair <= self.batch_radius).float() * live[:, None, :]).sum(-1) - live  # others within the radius
        to_pantry = torch.sqrt(((crate_xy[:, :, None, :] - pantry_xy[:, None, :, :]) ** 2).sum(-1) + 1e-9)
        to_pantry = torch.where(known_pantry[:, None, :] > 0.5, to_pantry, torch.full_like(to_pantry, 4.0))
        nearest_pantry = to_pantry.min(-1).values
        p_off = pantry_xy - robot[:, None, :]
        p_dist = torch.sqrt((p_off ** 2).sum(-1) + 1e-9)
        own_c = own[:, None, :].expand(b, self.crate_slots, own.shape[1])
        own_p = own[:, None, :].expand(b, self.pantry_slots, own.shape[1])
        c_in = torch.cat([crates, c_off / 3.0, c_dist[..., None] / 3.0, near[..., None] / 4.0,
                          nearest_pantry[..., None] / 3.0, own_c], -1)
        p_in = torch.cat([pantries, p_off / 3.0, p_dist[..., None] / 3.0, own_p], -1)
        c_enc = self.crate_encoder(c_in)
        p_enc = self.pantry_encoder(p_in)

        def pools(enc: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
            w = weight[..., None]
            mean = (enc * w).sum(1) / w.sum(1).clamp(min=1.0)
            peak = torch.where(w > 0.5, enc, torch.full_like(enc, -1e4)).max(1).values
            peak = torch.where(w.sum(1) > 0.5, peak, torch.zeros_like(peak))
            return torch.cat([mean, peak], -1)

        ctx = self.context(torch.cat([own, pools(c_enc, live), pools(p_enc, known_pantry)], -1))
        return c_enc, p_enc, ctx

    def _logits(self, c_enc: torch.Tensor, p_enc: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        c_ctx = ctx[:, None, :].expand(-1, c_enc.shape[1], -1)
        p_ctx = ctx[:, None, :].expand(-1, p_enc.shape[1], -1)
        crate_logits = self.crate_head(torch.cat([c_enc, c_ctx], -1)).squeeze(-1)
        pantry_logits = self.pantry_head(torch.cat([p_enc, p_ctx], -1)).squeeze(-1)
        return torch.cat([crate_logits, pantry_logits, self.other_head(ctx)], -1)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c_enc, p_enc, ctx = self._encode(features)
        return self._logits(c_enc, p_enc, ctx), ctx

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.forward(features)[0]

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self._encode(features)[2]


class SlotPolicy(MaskableActorCriticPolicy):
    """MaskableActorCriticPolicy whose extractor is a :class:`SlotNetwork` (``hidden`` units) and whose action
    net is the identity. Keyword arguments as MaskableActorCriticPolicy's, plus ``hidden``."""

    def __init__(self, observation_space: Any, action_space: Any, lr_schedule: Any, hidden: int = 128,
                 **kwargs: Any) -> None:
        self.hidden = int(hidden)
        kwargs.setdefault("ortho_init", False)
        kwargs.pop("net_arch", None)  # the network's shape is ``hidden``
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build_mlp_extractor(self) -> None:
        slots = crate_slots_for(self.action_space.n)
        self.mlp_extractor = SlotNetwork(slots, self.hidden)
        if self.observation_space.shape != (self.mlp_extractor.obs_size,):
            raise ValueError(f"SlotPolicy: {slots} crate slots need observations of {self.mlp_extractor.obs_size} "
                             f"entries (got {self.observation_space.shape})")

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
