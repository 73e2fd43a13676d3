"""Writing torch layers as ONNX nodes: a small graph builder and the translation of Linear and elementwise activations.

:mod:`policies.onnx_export` (the MLP actor) and :mod:`policies.onnx_slot`
(the SlotNetwork) both build their graphs from these. A layer the
translation does not know is an :class:`ExportError` naming it, never a
silently different graph. Needs the ``onnx`` package (and torch, whose
modules are read); opset 17.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["KNOWN_LAYERS", "OPSET", "ExportError", "GraphBuilder", "layer_nodes", "require_onnx"]

OPSET = 17  # onnxruntime >= 1.14 runs it; every op used here exists in it
KNOWN_LAYERS = "Linear and elementwise activations: Tanh, ReLU, ELU, LeakyReLU, Sigmoid, SiLU, exact GELU"


class ExportError(ValueError):
    """A policy cannot be exported (no network, or a layer the translator does not know); the message says which."""


def require_onnx() -> Any:
    """The onnx module; ExportError naming the extra if it is not installed."""
    try:
        import onnx
    except ImportError as err:
        raise ExportError(f"exporting needs the onnx package, which is not installed: pip install "
                          f"'eurobot-gym[onnx]' ({err})") from None
    return onnx


class GraphBuilder:
    """Nodes and initializers of one ONNX graph under construction, each value named by a tag made unique here.

    ``op(kind, inputs, tag, **attributes)`` adds a node and returns its
    output's name; ``const(value, tag)`` adds a float32 initializer (or
    int64 with ``dtype=np.int64``, for shapes, axes and indices).
    """

    def __init__(self) -> None:
        require_onnx()
        self.nodes: list[Any] = []
        self.initializers: list[Any] = []
        self._used: set[str] = set()

    def name(self, tag: str) -> str:
        """``tag``, or ``tag`` with a number added if it is taken."""
        name, k = tag, 1
        while name in self._used:
            name, k = f"{tag}_{k}", k + 1
        self._used.add(name)
        return name

    def const(self, value: Any, tag: str, dtype: Any = np.float32) -> str:
        from onnx import numpy_helper

        name = self.name(tag)
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, kind: str, inputs: list[str], tag: str, **attributes: Any) -> str:
        from onnx import helper

        out = self.name(tag)
        self.nodes.append(helper.make_node(kind, inputs, [out], name=out, **attributes))
        return out


def layer_nodes(g: GraphBuilder, layer: Any, x: str, width: int, tag: str, rank: int = 2,
                label: str | None = None) -> tuple[str, int]:
    """Add ``layer`` applied to ``x`` (rank ``rank``, last dimension ``width``); returns (output name, width).

    ``tag`` prefixes the names of the nodes and weights; ``label`` (default
    ``tag``) names the layer in errors.

    A Linear on (batch, features) is one ``Gemm``; on a higher rank
    (batch, slots, features), ``MatMul`` with the transposed weight and
    ``Add`` of the bias, as torch applies it to the last dimension.
    Identity and Flatten are no-ops (on (batch, features) for Flatten). A
    layer not in :data:`KNOWN_LAYERS`: ExportError naming ``label``.
    """
    import torch.nn as nn

    label = label or tag

    kind = type(layer)
    if kind is nn.Linear:
        w = layer.weight.detach().cpu().numpy().astype(np.float32)
        if w.shape[1] != width:
            raise ExportError(f"{label} ({layer}) takes {w.shape[1]} features, the one before gives {width}")
        bias = None if layer.bias is None else layer.bias.detach().cpu().numpy().astype(np.float32)
        if rank == 2:
            inputs = [x, g.const(w, f"{tag}_weight")] + ([] if bias is None else [g.const(bias, f"{tag}_bias")])
            return g.op("Gemm", inputs, f"{tag}_linear", transB=1), w.shape[0]
        out = g.op("MatMul", [x, g.const(np.ascontiguousarray(w.T), f"{tag}_weight_t")], f"{tag}_matmul")
        if bias is not None:
            out = g.op("Add", [out, g.const(bias, f"{tag}_bias")], f"{tag}_linear")
        return out, w.shape[0]
    if kind is nn.Identity or (kind is nn.Flatten and rank == 2):
        return x, width
    if kind is nn.Tanh:
        return g.op("Tanh", [x], f"{tag}_tanh"), width
    if kind is nn.ReLU:
        return g.op("Relu", [x], f"{tag}_relu"), width
    if kind is nn.Sigmoid:
        return g.op("Sigmoid", [x], f"{tag}_sigmoid"), width
    if kind is nn.ELU:
        return g.op("Elu", [x], f"{tag}_elu", alpha=float(layer.alpha)), width
    if kind is nn.LeakyReLU:
        return g.op("LeakyRelu", [x], f"{tag}_leaky_relu", alpha=float(layer.negative_slope)), width
    if kind is nn.SiLU:
        return g.op("Mul", [x, g.op("Sigmoid", [x], f"{tag}_silu_sigmoid")], f"{tag}_silu"), width
    if kind is nn.GELU and layer.approximate == "none":
        # x * (1 + erf(x / sqrt 2)) / 2: opset 17 has no Gelu op (opset 20 does)
        s = g.op("Mul", [x, g.const(1.0 / math.sqrt(2.0), f"{tag}_rsqrt2")], f"{tag}_gelu_scaled")
        one_plus = g.op("Add", [g.op("Erf", [s], f"{tag}_gelu_erf"), g.const(1.0, f"{tag}_one")], f"{tag}_gelu_1p")
        x1p = g.op("Mul", [x, one_plus], f"{tag}_gelu_x1p")
        return g.op("Mul", [x1p, g.const(0.5, f"{tag}_half")], f"{tag}_gelu"), width
    raise ExportError(f"{label} ({layer}) is not one the ONNX translator knows ({KNOWN_LAYERS})")
