"""The SlotNetwork's actor as ONNX ops: the observation sliced into slot tokens, their features, encoders and heads.

:class:`policies.slot_policy.SlotNetwork` computes, in the network, each
crate slot's offset and distance from the robot, the count of live crates
within its batch radius, the distance to the nearest known pantry, masked
mean and max pools, then shared encoders and heads (see its module). This
module writes the same computation, op for op, with :class:`GraphBuilder`:
``Slice``/``Gather``/``Reshape`` for the tokens, ``Sub``/``Mul``/
``ReduceSum``/``Sqrt`` for distances, ``LessOrEqual``/``Cast`` for the
neighbour count, ``Where``/``ReduceMin``/``ReduceMax`` for the masked
minimum and pools, ``Expand``/``Concat`` to join the context, and the
encoders' Linear and activation layers by :func:`layer_nodes` (``MatMul``
and ``Add`` on (batch, slots, features)). Divisions stay divisions and
squares stay products, as torch computes them, so the graph differs from
PyTorch only by the order of sums and by one float32 ulp of some square
roots (torch 2.13's CPU ``sqrt`` is not correctly rounded on AVX-512: 0.7%
of a million uniform inputs off by one ulp; onnxruntime's and numpy's are),
differences the encoders amplify with the logits' size (logits within 1e-5,
tested on a small network; see benchmarks/bench_onnx.py for a larger). The
constants (1e-9 under the roots, the 4 m of an unknown pantry, the 3 m and
4 crates of the scaling, the -1e4 fill of an empty max) are the network's:
a change to ``SlotNetwork._encode`` or ``_logits`` must be made here too,
and tests/policies/test_onnx.py fails until it is.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .onnx_graph import ExportError, GraphBuilder, layer_nodes

__all__ = ["slot_network_nodes"]

_SUBMODULES = ("crate_encoder", "pantry_encoder", "context", "crate_head", "pantry_head", "other_head")


def _sequential(g: GraphBuilder, module: Any, x: str, width: int, tag: str, rank: int) -> tuple[str, int]:
    """A SlotNetwork sub-network (an ``nn.Sequential`` of known layers, or one Linear) applied to ``x``."""
    import torch.nn as nn

    layers = list(module) if type(module) is nn.Sequential else [module]
    for i, layer in enumerate(layers):
        x, width = layer_nodes(g, layer, x, width, f"{tag}{i}", rank, label=f"SlotNetwork.{tag}[{i}]")
    return x, width


def slot_network_nodes(g: GraphBuilder, net: Any, x: str, width: int) -> tuple[str, int]:
    """Add ``net.forward_actor`` (a SlotNetwork) applied to observations ``x`` (batch, width); returns (logits, count).

    The logits are (batch, crate_slots + pantry_slots + 3): FETCH each crate
    slot, DELIVER to each pantry, then nest, park and scan.
    """
    from .slot_policy import SlotNetwork

    if type(net) is not SlotNetwork:
        raise ExportError(f"{type(net).__name__} is not a SlotNetwork (a subclass may compute something else)")
    children = sorted(name for name, _ in net.named_children())
    if children != sorted(_SUBMODULES):
        raise ExportError(f"the SlotNetwork has sub-networks {children}; the ONNX translation knows "
                          f"{sorted(_SUBMODULES)}")
    if width != net.obs_size:
        raise ExportError(f"the SlotNetwork reads observations of {net.obs_size} entries, the input has {width}")
    s, p, n_own = int(net.crate_slots), int(net.pantry_slots), len(net.own_fields)

    def i64(values: Any, tag: str) -> str:
        return g.const(values, tag, dtype=np.int64)

    def f32(value: Any, tag: str) -> str:
        return g.const(value, tag)

    def field(tensor: str, start: int, stop: int, axis: int, tag: str) -> str:
        return g.op("Slice", [tensor, i64([start], f"{tag}_start"), i64([stop], f"{tag}_stop"),
                              i64([axis], f"{tag}_axis")], tag)

    def unsqueeze(tensor: str, axis: int, tag: str) -> str:
        return g.op("Unsqueeze", [tensor, i64([axis], f"{tag}_axes")], tag)

    def reduce_sum(tensor: str, axis: int, keep: bool, tag: str) -> str:
        return g.op("ReduceSum", [tensor, i64([axis], f"{tag}_axes")], tag, keepdims=int(keep))

    def norm(diff: str, keep: bool, tag: str) -> str:
        """sqrt(sum of squares over the last axis + 1e-9), as the network's distances [m]."""
        squared = g.op("Mul", [diff, diff], f"{tag}_sq")
        total = g.op("Add", [reduce_sum(squared, -1, keep, f"{tag}_sum"), eps], f"{tag}_eps")
        return g.op("Sqrt", [total], tag)

    def divide(tensor: str, by: str, tag: str) -> str:
        return g.op("Div", [tensor, by], tag)

    scale = f32(net.table_scale, "table_scale")  # [m] per observation unit, (2,)
    eps, three, four = f32(1e-9, "eps"), f32(3.0, "three_m"), f32(4.0, "four")
    one, half = f32(1.0, "one"), f32(0.5, "half")

    own = g.op("Gather", [x, i64(net.own_fields, "own_fields")], "own", axis=1)  # (B, O)
    robot = g.op("Mul", [field(x, 0, 2, 1, "robot_xy_obs"), scale], "robot_xy")  # (B, 2) [m]
    crates = g.op("Reshape", [field(x, *net.crate_span, 1, "crate_fields"), i64([-1, s, 5], "crate_shape")],
                  "crates")  # (B, S, 5)
    pantries = g.op("Reshape", [field(x, *net.pantry_span, 1, "pantry_fields"), i64([-1, p, 5], "pantry_shape")],
                    "pantries")  # (B, P, 5)
    crate_xy = g.op("Mul", [field(crates, 1, 3, 2, "crate_xy_obs"), scale], "crate_xy")  # (B, S, 2) [m]
    pantry_xy = g.op("Mul", [field(pantries, 1, 3, 2, "pantry_xy_obs"), scale], "pantry_xy")  # (B, P, 2) [m]
    not_collected = g.op("Sub", [one, field(crates, 4, 5, 2, "crate_collected")], "crate_not_collected")
    live = g.op("Mul", [field(crates, 0, 1, 2, "crate_known"), not_collected], "live")  # (B, S, 1)
    known_pantry = field(pantries, 0, 1, 2, "known_pantry")  # (B, P, 1)

    robot_row = unsqueeze(robot, 1, "robot_row")  # (B, 1, 2)
    c_off = g.op("Sub", [crate_xy, robot_row], "crate_offset")
    c_dist = norm(c_off, True, "crate_distance")  # (B, S, 1)
    crate_col, crate_row = unsqueeze(crate_xy, 2, "crate_col"), unsqueeze(crate_xy, 1, "crate_row")
    pair = norm(g.op("Sub", [crate_col, crate_row], "crate_pair_offset"), False, "crate_pair_distance")  # (B, S, S)
    within = g.op("Cast", [g.op("LessOrEqual", [pair, f32(net.batch_radius, "batch_radius")], "crate_pair_within")],
                  "crate_pair_within_f", to=1)  # 1 = FLOAT
    live_row = g.op("Transpose", [live], "live_row", perm=[0, 2, 1])  # (B, 1, S)
    near_all = reduce_sum(g.op("Mul", [within, live_row], "crate_pair_live"), -1, True, "near_with_self")
    near = g.op("Sub", [near_all, live], "near")  # (B, S, 1): other live crates within the radius
    to_pantry = norm(g.op("Sub", [crate_col, unsqueeze(pantry_xy, 1, "pantry_row")], "crate_pantry_offset"),
                     False, "crate_pantry_distance")  # (B, S, P)
    pantry_known_row = g.op("Greater", [g.op("Transpose", [known_pantry], "known_pantry_row", perm=[0, 2, 1]), half],
                            "pantry_known_row")  # (B, 1, P)
    to_pantry = g.op("Where", [pantry_known_row, to_pantry, four], "crate_known_pantry_distance")
    nearest = g.op("ReduceMin", [to_pantry], "nearest_pantry", axes=[-1], keepdims=1)  # (B, S, 1)
    p_off = g.op("Sub", [pantry_xy, robot_row], "pantry_offset")
    p_dist = norm(p_off, True, "pantry_distance")  # (B, P, 1)

    own_row = unsqueeze(own, 1, "own_row")  # (B, 1, O)
    own_c = g.op("Expand", [own_row, i64([1, s, 1], "crate_tile")], "own_per_crate")
    own_p = g.op("Expand", [own_row, i64([1, p, 1], "pantry_tile")], "own_per_pantry")
    c_in = g.op("Concat", [crates, divide(c_off, three, "crate_offset_s"), divide(c_dist, three, "crate_distance_s"),
                           divide(near, four, "near_s"), divide(nearest, three, "nearest_pantry_s"), own_c],
                "crate_input", axis=-1)
    p_in = g.op("Concat", [pantries, divide(p_off, three, "pantry_offset_s"),
                           divide(p_dist, three, "pantry_distance_s"), own_p], "pantry_input", axis=-1)
    c_enc, hidden = _sequential(g, net.crate_encoder, c_in, 10 + n_own, "crate_encoder", 3)
    p_enc, p_hidden = _sequential(g, net.pantry_encoder, p_in, 8 + n_own, "pantry_encoder", 3)
    if p_hidden != hidden:
        raise ExportError(f"the SlotNetwork's encoders give {hidden} and {p_hidden} features; its pools need one width")

    def pools(enc: str, weight: str, tag: str) -> str:
        """Masked mean and max over the slots of ``enc`` (B, N, H) with ``weight`` (B, N, 1): (B, 2H)."""
        weight_sum = reduce_sum(weight, 1, False, f"{tag}_weight_sum")  # (B, 1)
        mean = g.op("Div", [reduce_sum(g.op("Mul", [enc, weight], f"{tag}_weighted"), 1, False, f"{tag}_sum"),
                            g.op("Max", [weight_sum, one], f"{tag}_count")], f"{tag}_mean")
        present = g.op("Greater", [weight, half], f"{tag}_present")
        filled = g.op("Where", [present, enc, f32(-1e4, f"{tag}_fill")], f"{tag}_filled")
        peak = g.op("ReduceMax", [filled], f"{tag}_max_any", axes=[1], keepdims=0)
        any_present = g.op("Greater", [weight_sum, half], f"{tag}_any")
        peak = g.op("Where", [any_present, peak, f32(0.0, f"{tag}_zero")], f"{tag}_max")
        return g.op("Concat", [mean, peak], f"{tag}_pools", axis=-1)

    ctx_in = g.op("Concat", [own, pools(c_enc, live, "crate"), pools(p_enc, known_pantry, "pantry")],
                  "context_input", axis=-1)
    ctx, ctx_width = _sequential(g, net.context, ctx_in, n_own + 4 * hidden, "context", 2)

    ctx_row = unsqueeze(ctx, 1, "context_row")
    c_ctx = g.op("Expand", [ctx_row, i64([1, s, 1], "crate_tile_ctx")], "context_per_crate")
    p_ctx = g.op("Expand", [ctx_row, i64([1, p, 1], "pantry_tile_ctx")], "context_per_pantry")
    crate_score, c_w = _sequential(g, net.crate_head, g.op("Concat", [c_enc, c_ctx], "crate_head_input", axis=-1),
                                   hidden + ctx_width, "crate_head", 3)
    pantry_score, p_w = _sequential(g, net.pantry_head,
                                    g.op("Concat", [p_enc, p_ctx], "pantry_head_input", axis=-1),
                                    hidden + ctx_width, "pantry_head", 3)
    if c_w != 1 or p_w != 1:
        raise ExportError(f"the SlotNetwork's heads give {c_w} and {p_w} scores per slot, not 1")
    crate_logits = g.op("Squeeze", [crate_score, i64([-1], "crate_score_axes")], "crate_logits")  # (B, S)
    pantry_logits = g.op("Squeeze", [pantry_score, i64([-1], "pantry_score_axes")], "pantry_logits")  # (B, P)
    other, o_w = _sequential(g, net.other_head, ctx, ctx_width, "other_head", 2)
    logits = g.op("Concat", [crate_logits, pantry_logits, other], "slot_logits", axis=-1)
    return logits, s + p + o_w
