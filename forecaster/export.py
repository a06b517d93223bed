"""The fast inference path: a trained graph forecaster folded into a few dense arrays, run as
one compiled function (``forecaster.compiled``, the default), by ONNX Runtime, or by numpy.

Folding, done once at load time (eval mode, so Dropout is the identity):
- masks are multiplied into each layer's ``T (V, T, T)`` and ``A (T, V, V)``, stored transposed so
  that the temporal mixing is one batched matmul over joints and the spatial mixing one over frames
  (6x fewer operations than the equivalent single ``(T V, T V)`` matrix, see ``graph_matrix``);
- depthwise 1x1 conv + BatchNorm become a per-channel scale and shift, a 1x1 conv + BatchNorm one
  matrix and bias, each decoder conv + BatchNorm one conv;
- features are laid out ``(T, V, B, C)``: both graph mixings act on the leading axes and the
  channel mixing is a plain matmul on the last.

The ONNX graph can also hold the body-frame normalisation of ``forecaster.layout`` (world poses
in, world forecast out), so a forecast is one session call with no numpy glue around it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from forecaster.errors import ForecasterError, choices
from forecaster.layout import (
    BodyFrameForecaster,
    PoseLayout,
    check_past,
    left_weights,
    velocity_anchor,
)
from forecaster.models import GCNForecasterNet, count_nonzero, count_parameters

#: ``auto``: ``compiled`` for graph forecasters, ``onnx`` for the others (DCT-MLP).
BACKENDS = ("auto", "compiled", "onnx", "numpy")
#: Layers with at most this many input channels use the single (T V, T V) graph matrix in ONNX.
DENSE_GRAPH_MAX_CHANNELS = 8


@dataclass(frozen=True)
class FoldedBlock:
    """One encoder layer as dense float32 arrays (channels-last)."""

    temporal: np.ndarray
    """``(V, T, T)``: ``temporal[v] = T[v]^T``, so ``y[v] = temporal[v] @ x[v]`` on ``(V, T, ...)``."""
    spatial: np.ndarray
    """``(T, V, V)``: ``spatial[q] = A[q]^T``, so ``z[q] = spatial[q] @ y[q]`` on ``(T, V, ...)``."""
    scale: np.ndarray | None
    """``(C_in,)`` depthwise conv x BatchNorm scale (separable blocks), else None."""
    shift: np.ndarray | None
    """``(C_in,)`` matching shift."""
    mix: np.ndarray
    """``(C_in, C_out)`` channel mixing (pointwise conv, or conv x BatchNorm for STS)."""
    mix_bias: np.ndarray
    """``(C_out,)``."""
    residual: np.ndarray | None
    """``(C_in, C_out)`` residual 1x1 conv x BatchNorm, None for the identity."""
    residual_bias: np.ndarray | None
    prelu: float
    """PReLU slope (one shared parameter)."""

    @property
    def graph_is_zero(self) -> bool:
        """True when the masks removed every entry of T or of A: the graph branch then outputs
        zeros, so the channel branch is a constant and the layer is residual + constant."""
        return not self.temporal.any() or not self.spatial.any()

    def constant_branch(self) -> np.ndarray:
        """``(C_out,)`` output of the channel branch for an all-zero graph output."""
        h = np.zeros(self.mix.shape[0], np.float32) if self.scale is None else np.clip(
            self.shift, 0.0, 6.0)
        return (h @ self.mix + self.mix_bias).astype(np.float32)


@dataclass(frozen=True)
class FoldedGCN:
    """A whole graph forecaster folded for inference."""

    layout: PoseLayout
    blocks: tuple[FoldedBlock, ...]
    decoder: tuple[tuple[np.ndarray, np.ndarray, float], ...]
    """Per decoder layer: conv weight ``(C_out, C_in, k, k)`` with BatchNorm folded, bias, PReLU
    slope."""
    predict_offsets: bool
    unit_scale: float
    """The network's input multiplier (its output is divided by it)."""
    displacement_input: bool
    """Earlier frames enter as displacements from the last one (see ``GCNConfig``)."""
    parameters: int
    nonzero: int
    velocity_anchor_s: float = 0.0
    """Blend towards constant velocity over the first frames (see ``GCNConfig``; 0: off)."""

    def run_numpy(self, past_body: np.ndarray) -> np.ndarray:
        """See :func:`run_numpy`."""
        return run_numpy(self, past_body)

    def onnx(self, world: bool = False):
        """See :func:`to_onnx`."""
        return to_onnx(self, world)


def _bn_affine(bn: nn.BatchNorm2d) -> tuple[np.ndarray, np.ndarray]:
    """BatchNorm (eval) as ``k * x + c`` per channel."""
    k = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return k.numpy().astype(np.float64), (bn.bias - bn.running_mean * k).numpy().astype(np.float64)


def _conv1x1(conv: nn.Conv2d) -> tuple[np.ndarray, np.ndarray]:
    return conv.weight[:, :, 0, 0].numpy().astype(np.float64), conv.bias.numpy().astype(np.float64)


def graph_matrix(temporal: np.ndarray, spatial: np.ndarray) -> np.ndarray:
    """``(P, P)`` matrix of the separable graph mixing, rows ``(t, v)``, columns ``(q, w)``:
    ``M[(t, v), (q, w)] = T[v, t, q] A[q, v, w]`` (a reference for tests; slower than two steps)."""
    v, t, _ = temporal.shape
    m = temporal.transpose(1, 0, 2)[:, :, :, None] * spatial.transpose(1, 0, 2)[None]
    return m.reshape(t * v, t * v)


def fold(net):
    """Fold a trained forecaster network for inference: a graph network into a
    :class:`FoldedGCN`, a DCT-MLP into a ``forecaster.mlp.FoldedMLP``."""
    from forecaster import mlp

    return mlp.fold(net) if isinstance(net, mlp.DCTMLPNet) else fold_gcn(net)


@torch.no_grad()
def fold_gcn(net: GCNForecasterNet) -> FoldedGCN:
    """Fold a (trained) graph network's BatchNorms, masks and graph matrices into dense arrays."""
    net = net.eval()
    blocks = []
    for block in net.blocks:
        t, a = (x.numpy() for x in block.graph.effective())
        if net.config.separable:
            dw, pbn, _drop, _relu6, pw = block.mix
            k, c = _bn_affine(pbn)
            w_dw, b_dw = dw.weight.numpy(), dw.bias.numpy()
            scale, shift = w_dw * k, b_dw * k + c
            mix, mix_bias = _conv1x1(pw)
        else:
            conv, pbn, _drop = block.mix
            k, c = _bn_affine(pbn)
            w, b = _conv1x1(conv)
            scale = shift = None
            mix, mix_bias = w * k[:, None], b * k + c
        if isinstance(block.residual, nn.Identity):
            res = res_b = None
        else:
            conv, rbn = block.residual
            k, c = _bn_affine(rbn)
            w, b = _conv1x1(conv)
            res, res_b = (w * k[:, None]).T, b * k + c
        slope = block.act.weight.numpy()
        if slope.size != 1:
            raise ForecasterError("fold expects single-parameter PReLU activations")
        blocks.append(FoldedBlock(
            np.ascontiguousarray(t.transpose(0, 2, 1), dtype=np.float32),
            np.ascontiguousarray(a.transpose(0, 2, 1), dtype=np.float32),
            None if scale is None else scale.astype(np.float32),
            None if shift is None else shift.astype(np.float32),
            mix.T.astype(np.float32), mix_bias.astype(np.float32),
            None if res is None else res.astype(np.float32),
            None if res_b is None else res_b.astype(np.float32), float(slope[0])))
    decoder = []
    for seq, act in zip(net.decoder.convs, net.decoder.acts):
        conv, bn = seq
        k, c = _bn_affine(bn)
        w = conv.weight.numpy() * k[:, None, None, None]
        decoder.append((w.astype(np.float32), (conv.bias.numpy() * k + c).astype(np.float32),
                        float(act.weight.numpy()[0])))
    cfg = net.config
    return FoldedGCN(cfg.layout, tuple(blocks), tuple(decoder), cfg.predict_offsets,
                     float(cfg.unit_scale), cfg.displacement_input, count_parameters(net),
                     count_nonzero(net), float(cfg.velocity_anchor_s))


# -- numpy backend -------------------------------------------------------------------------

def _prelu(x: np.ndarray, slope: float) -> np.ndarray:
    return np.where(x >= 0, x, slope * x)


def _conv3x3(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """'same' 2-D convolution of ``x (B, C, H, W)`` as one matmul over im2col patches."""
    n, c, h, wd = x.shape
    k = w.shape[-1]
    pad = k // 2
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    patches = np.stack([xp[:, :, i:i + h, j:j + wd] for i in range(k) for j in range(k)], axis=2)
    out = w.reshape(w.shape[0], -1) @ patches.reshape(n, c * k * k, h * wd)
    return (out + b[:, None]).reshape(n, w.shape[0], h, wd)


def run_numpy(folded: FoldedGCN, past_body: np.ndarray) -> np.ndarray:
    """Body-frame ``(B, T_in, V, 3)`` float32 -> body-frame ``(B, T_out, V, 3)`` with numpy."""
    lay = folded.layout
    t, v, n = lay.input_frames, lay.num_joints, past_body.shape[0]
    x = past_body
    if folded.displacement_input:
        x = np.concatenate([x[:, :-1] - x[:, -1:], x[:, -1:]], axis=1)
    x = (x * np.float32(folded.unit_scale)).transpose(1, 2, 0, 3)  # (T, V, B, C)
    for blk in folded.blocks:
        c = x.shape[-1]
        if blk.graph_is_zero:
            y = blk.constant_branch() + (x if blk.residual is None else
                                         x @ blk.residual + blk.residual_bias)
            x = _prelu(y, blk.prelu)
            continue
        y = blk.temporal @ x.transpose(1, 0, 2, 3).reshape(v, t, n * c)  # (V, T, B C)
        y = (blk.spatial @ y.transpose(1, 0, 2)).reshape(t, v, n, c)  # (T, V, B, C)
        if blk.scale is not None:
            y = np.clip(y * blk.scale + blk.shift, 0.0, 6.0)
        y = y @ blk.mix + blk.mix_bias
        y += x if blk.residual is None else x @ blk.residual + blk.residual_bias
        x = _prelu(y, blk.prelu)
    x = x.transpose(2, 0, 3, 1)  # (B, T, 3, V): frames as conv channels
    for i, (w, b, slope) in enumerate(folded.decoder):
        y = _prelu(_conv3x3(x, w, b), slope)
        x = y if i == 0 else y + x
    out = x.transpose(0, 1, 3, 2) * np.float32(1.0 / folded.unit_scale)
    if folded.predict_offsets:
        out = out + past_body[:, -1:]
    if folded.velocity_anchor_s > 0:
        keep, slope = (c[:, None, None] for c in velocity_anchor(lay, folded.velocity_anchor_s))
        last, prev = past_body[:, -1:], past_body[:, -2:-1]
        out = keep * out + (1 - keep) * last + slope * (last - prev)
    return np.ascontiguousarray(out, dtype=np.float32)


# -- ONNX backend --------------------------------------------------------------------------

class OnnxGraph:
    """A small builder of ONNX graphs: constants, nodes with generated names, the body-frame
    normalisation around a network, and the final model (shared by every folded forecaster)."""

    def __init__(self) -> None:
        self.nodes: list = []
        self.inits: list = []
        self._counter = iter(range(1_000_000))

    def const(self, arr, name=None) -> str:
        from onnx import numpy_helper

        name = name or f"c{next(self._counter)}"
        self.inits.append(numpy_helper.from_array(np.asarray(arr), name))
        return name

    def node(self, op, inputs, outputs: int = 1, **attrs):
        """Append one node; returns its output name (a tuple of names for ``outputs > 1``)."""
        from onnx import helper

        names = [f"t{next(self._counter)}" for _ in range(outputs)]
        self.nodes.append(helper.make_node(op, inputs, names, **attrs))
        return names[0] if outputs == 1 else tuple(names)

    def body_input(self, lay: PoseLayout, world: bool) -> tuple[str, str, tuple | None]:
        """The body-frame history (the input ``past`` itself, or with ``world`` normalised
        inside the graph), its last frame ``(B, 1, V, 3)`` and the frame ``(origin, rot)``
        for :meth:`to_world` (None in the body frame)."""
        t = lay.input_frames
        body, frame = "past", None
        if world:
            body, origin, rot = _world_to_body(lay, self.node, self.const)
            frame = (origin, rot)
        last = self.node("Slice", [body, self.const(np.array([t - 1], np.int64)),
                                   self.const(np.array([t], np.int64)),
                                   self.const(np.array([1], np.int64))])
        return body, last, frame

    def to_world(self, out: str, frame: tuple) -> str:
        """Body-frame forecast ``out`` back to the world: ``R p + o`` (``layout.to_world``)."""
        origin, rot = frame  # (B, 1, 1, 3) and (B, 1, 3, 3): both broadcast over (B, T, V, 3)
        turned = self.node("MatMul", [out, self.node("Transpose", [rot], perm=[0, 1, 3, 2])])
        return self.node("Add", [turned, origin])

    def model(self, out: str, lay: PoseLayout, name: str, opset: int = 17):
        """The checked model with input ``past`` ``(batch, T_in, V, 3)`` and output ``future``
        ``(batch, T_out, V, 3)``."""
        import onnx
        from onnx import TensorProto, helper

        self.nodes.append(helper.make_node("Identity", [out], ["future"]))
        graph = helper.make_graph(
            self.nodes, name,
            [helper.make_tensor_value_info("past", TensorProto.FLOAT,
                                           ["batch", lay.input_frames, lay.num_joints, 3])],
            [helper.make_tensor_value_info("future", TensorProto.FLOAT,
                                           ["batch", lay.output_frames, lay.num_joints, 3])],
            self.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)],
                                  producer_name="chico-hrc")
        model.ir_version = 8 if opset <= 17 else 9
        onnx.checker.check_model(model)
        return model


def to_onnx(folded: FoldedGCN, world: bool = False):
    """An ONNX model (opset 17) of ``run_numpy``: input ``past`` ``(B, T_in, V, 3)``, output
    ``future`` ``(B, T_out, V, 3)``, batch size dynamic; in the body frame, or with ``world`` in
    the world frame with the body-frame normalisation of ``forecaster.layout`` inside the graph
    (one session call per forecast, no numpy glue around it)."""
    lay = folded.layout
    g = OnnxGraph()
    const, node = g.const, g.node
    t, v = lay.input_frames, lay.num_joints
    if any(blk.scale is not None for blk in folded.blocks):  # ReLU6 bounds
        six, zero = const(np.float32(6.0)), const(np.float32(0.0))
    # Features live as the 2-D view (T V B, C) (rows frame, joint, window): ONNX Runtime runs the
    # channel mixing as Gemm with the bias fused, and BatchNormalization (mean 0, var 1) does the
    # per-channel scale and shift in one node; the graph mixing views it as (T, V, B C).
    body_in, last, frame = g.body_input(lay, world)
    x = body_in
    if folded.displacement_input:  # frames before the last minus the last
        earlier = np.ones((t, 1, 1), np.float32)
        earlier[-1] = 0.0
        x = node("Sub", [x, node("Mul", [last, const(earlier)])])
    x = node("Reshape", [node("Transpose", [x], perm=[1, 2, 0, 3]),
                         const(np.array([-1, 3], np.int64))])
    scale_in = folded.unit_scale  # multiplied into the first layer's linear parts
    for blk in folded.blocks:
        c_in, c_out = blk.mix.shape
        if blk.residual is None and scale_in != 1.0:
            raise ForecasterError("cannot fold the unit scale into an identity residual")
        if blk.graph_is_zero:  # fully masked graph: residual + constant, no mixing at all
            if blk.residual is None:
                y = node("Add", [x, const(blk.constant_branch())])
            else:
                y = node("Gemm", [x, const((blk.residual * scale_in).astype(np.float32)),
                                  const(blk.constant_branch() + blk.residual_bias)])
            x = node("LeakyRelu", [y], alpha=blk.prelu)
            scale_in = 1.0
            continue
        if c_in <= DENSE_GRAPH_MAX_CHANNELS:  # thin input: one (P, P) matmul is cheapest
            m = graph_matrix(blk.temporal.transpose(0, 2, 1), blk.spatial.transpose(0, 2, 1))
            y = node("MatMul", [const((m.T * scale_in).astype(np.float32)),
                                node("Reshape", [x, const(np.array([t * v, -1], np.int64))])])
        else:
            y = node("Reshape", [x, const(np.array([t, v, -1], np.int64))])
            y = node("MatMul", [const(blk.temporal * np.float32(scale_in)),
                                node("Transpose", [y], perm=[1, 0, 2])])
            y = node("MatMul", [const(blk.spatial), node("Transpose", [y], perm=[1, 0, 2])])
        y = node("Reshape", [y, const(np.array([-1, c_in], np.int64))])
        if blk.scale is not None:
            y = node("BatchNormalization", [y, const(blk.scale), const(blk.shift),
                                            const(np.zeros(c_in, np.float32)),
                                            const(np.ones(c_in, np.float32))], epsilon=0.0)
            y = node("Clip", [y, zero, six])
        if blk.residual is None:
            y = node("Add", [node("Gemm", [y, const(blk.mix), const(blk.mix_bias)]), x])
        else:
            y = node("Gemm", [y, const(blk.mix), const(blk.mix_bias + blk.residual_bias)])
            y = node("Gemm", [x, const((blk.residual * scale_in).astype(np.float32)), y])
        x = node("LeakyRelu", [y], alpha=blk.prelu)  # PReLU with one learnt slope
        scale_in = 1.0
    x = node("Reshape", [x, const(np.array([t, v, -1, 3], np.int64))])
    x = node("Transpose", [x], perm=[2, 0, 3, 1])  # (B, T, 3, V): frames as conv channels
    for i, (w, b, slope) in enumerate(folded.decoder):
        pad = w.shape[-1] // 2
        y = node("Conv", [x, const(w), const(b)], pads=[pad] * 4)
        y = node("LeakyRelu", [y], alpha=slope)  # PReLU with one learnt slope
        x = y if i == 0 else node("Add", [y, x])
    keep, slope = (c[:, None, None] for c in velocity_anchor(lay, folded.velocity_anchor_s))
    anchored = folded.velocity_anchor_s > 0
    # The anchor's (1 - w) rides on the unit-scale multiplier: no node of its own.
    out = node("Mul", [node("Transpose", [x], perm=[0, 1, 3, 2]),
                       const(keep / np.float32(folded.unit_scale) if anchored
                             else np.float32(1.0 / folded.unit_scale))])
    if anchored:  # keep (net [+ last]) + (1 - keep) last + slope (last - prev)
        prev = node("Slice", [body_in, const(np.array([t - 2], np.int64)),
                              const(np.array([t - 1], np.int64)),
                              const(np.array([1], np.int64))])
        on_last = (keep if folded.predict_offsets else 0.0) + (1.0 - keep) + slope
        out = node("Sub", [node("Add", [out, node("Mul", [last, const(on_last)])]),
                           node("Mul", [prev, const(slope)])])
    elif folded.predict_offsets:
        out = node("Add", [out, last])
    if world:
        out = g.to_world(out, frame)
    return g.model(out, lay, "sesgcn_folded")


def _world_to_body(lay: PoseLayout, node, const) -> tuple[str, str, str]:
    """Graph nodes of ``forecaster.layout.body_frame`` + ``to_body`` on the input ``past``:
    returns the body-frame poses, the origin ``(B, 1, 1, 3)`` and the rotation
    ``(B, 1, 3, 3)`` (rank 4, so that both broadcast over the poses without reshapes)."""
    t, v = lay.input_frames, lay.num_joints
    last = node("Slice", ["past", const(np.array([t - 1], np.int64)),
                          const(np.array([t], np.int64)), const(np.array([1], np.int64))])
    pick = np.zeros((v * 3, 2), np.float32)  # (V 3, 2): summed left-minus-right xy
    pick[0::3, 0] = pick[1::3, 1] = left_weights(lay)
    left = node("MatMul", [node("Reshape", [last, const(np.array([-1, v * 3], np.int64))]),
                           const(pick)])
    # A degenerate pose (left/right joints on top of each other, left = 0) keeps the world
    # axes: a 1e-12 m nudge along y makes its direction (0, 1) and moves no real pose's
    # direction by more than float32 rounding.
    left = node("Add", [left, const(np.array([0.0, 1e-12], np.float32))])
    unit = node("Div", [left, node("ReduceL2", [left], axes=[1], keepdims=1)])
    # rot (row-major 3x3) = [[ly, lx, 0], [-lx, ly, 0], [0, 0, 1]] as one affine map of (lx, ly)
    lin = np.zeros((2, 9), np.float32)
    lin[0, 1], lin[0, 3], lin[1, 0], lin[1, 4] = 1.0, -1.0, 1.0, 1.0
    bias = np.zeros(9, np.float32)
    bias[8] = 1.0
    rot = node("Reshape", [node("Gemm", [unit, const(lin), const(bias)]),
                           const(np.array([-1, 1, 3, 3], np.int64))])
    origin = node("Slice", [last, const(np.array([lay.pelvis], np.int64)),
                            const(np.array([lay.pelvis + 1], np.int64)),
                            const(np.array([2], np.int64))])
    body = node("MatMul", [node("Sub", ["past", origin]), rot])  # (B, T, V, 3) @ (B, 1, 3, 3)
    return body, origin, rot


def onnx_session(folded, threads: int = 1, world: bool = False):
    """An ONNX Runtime CPU session of a folded model (:class:`FoldedGCN` or
    ``forecaster.mlp.FoldedMLP``; ``threads`` intra-op threads; ``world``: see :func:`to_onnx`)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(folded.onnx(world).SerializeToString(), opts,
                                providers=["CPUExecutionProvider"])


class FastForecaster(BodyFrameForecaster):
    """World-frame ``predict`` on the folded model, with the body-frame normalisation inside
    one call: ``backend="compiled"`` (graph forecasters; the default through ``"auto"``) runs
    :mod:`forecaster.compiled`, ``"onnx"`` an ONNX Runtime graph (the default for the DCT-MLP),
    and ``"numpy"`` runs ``run_numpy`` inside the numpy glue of
    :class:`~forecaster.layout.BodyFrameForecaster`. All agree to float32 rounding."""

    def __init__(self, folded, backend: str = "auto", name: str = "sesgcn",
                 threads: int = 1) -> None:
        if backend not in BACKENDS:
            raise ForecasterError(f"unknown backend {backend!r}; valid: {choices(BACKENDS)}")
        graph = isinstance(folded, FoldedGCN)
        if backend == "auto":
            backend = "compiled" if graph else "onnx"
        if backend == "compiled" and not graph:
            raise ForecasterError(f"the compiled backend runs graph forecasters only, not "
                                  f"{type(folded).__name__}; use backend='onnx' or 'numpy'")
        self.folded = folded
        self.layout = folded.layout
        self.backend = backend
        self.name = name
        self.parameters = folded.parameters
        self.nonzero = folded.nonzero
        self.threads = threads
        self._world = onnx_session(folded, threads, world=True) if backend == "onnx" else None
        self._compiled = None
        if backend == "compiled":
            from forecaster.compiled import CompiledGCN

            self._compiled = CompiledGCN(folded)
        self._body = None  # body-frame session, built on first predict_body

    def __getstate__(self) -> dict:
        # ONNX Runtime sessions do not pickle: they are rebuilt from the folded model.
        state = self.__dict__.copy()
        state["_world"] = state["_body"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.backend == "onnx":
            self._world = onnx_session(self.folded, self.threads, world=True)

    def predict(self, past) -> np.ndarray:
        """``(B, T_in, V, 3)`` observed world poses (m) -> ``(B, T_out, V, 3)`` forecast (m)."""
        if self._compiled is not None:
            return self._compiled.predict(check_past(past, self.layout))
        if self._world is None:
            return super().predict(past)
        past = check_past(past, self.layout).astype(np.float32)
        return self._world.run(None, {"past": past})[0].astype(np.float64)

    def predict_body(self, past_body: np.ndarray) -> np.ndarray:
        """Body-frame float32 ``(B, T_in, V, 3)`` -> body-frame forecast (the network alone:
        numpy for ``backend="numpy"``, else an ONNX Runtime session built on first use)."""
        if self.backend == "numpy":
            return self.folded.run_numpy(past_body)
        if self._body is None:
            self._body = onnx_session(self.folded, self.threads)
        return self._body.run(None, {"past": past_body})[0]
