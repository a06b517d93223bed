"""DCT-MLP: a residual MLP that forecasts the trajectory as a few DCT coefficients.

The second learnt forecaster beside SeS-GCN. It sees the same body-frame input as the graph
models (earlier frames as displacements from the last observed pose, the last pose itself) and
forecasts displacements from the last pose, but as the first ``K`` coefficients of a DCT-II
over the 25 forecast frames per coordinate: a smooth trajectory by construction, which is what
a walking pelvis or a reaching hand follows for a second. A linear skip from the input to the
coefficients carries the part that is plain extrapolation (the ridge baseline of
``forecaster.baselines`` shows how much that is), and the MLP blocks learn the rest.

Layers: input ``Linear(T_in V 3, H)``; ``blocks`` x (LayerNorm, Linear, GELU, Dropout, Linear)
with residuals; LayerNorm; ``Linear(H, K V 3)`` plus the skip ``Linear(T_in V 3, K V 3)``;
inverse DCT to ``(T_out, V, 3)``; plus the last observed pose.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from forecaster.errors import ForecasterError
from forecaster.layout import CHICO_LAYOUT, PoseLayout

ARCH = "dctmlp"


@dataclass(frozen=True)
class MLPConfig:
    """Hyper-parameters of the DCT-MLP forecaster (defaults: the shipped ``dctmlp``)."""

    arch: str = ARCH
    """Always ``"dctmlp"`` (read back from checkpoints to pick the model class)."""
    hidden: int = 256
    """Width of the residual MLP (512 forecast about as well in a first trial and ran 2.5 x
    slower at batch 1)."""
    blocks: int = 3
    """Residual MLP blocks."""
    dct_coefficients: int = 12
    """Forecast DCT coefficients per coordinate (of ``output_frames``): fewer is smoother."""
    dropout: float = 0.1
    """Dropout inside each block (training only)."""
    input_scale: float = 10.0
    """The network sees body-frame coordinates times this (10: decimetres, values near 1)."""
    pose_weight: float = 1.0
    """Weight of the last observed pose among the inputs (the earlier frames enter as
    displacements from it). 0 leaves only the motion, which a sensor's own joint placement
    (where it puts the nose or the hips) does not change."""
    layout: PoseLayout = field(default_factory=lambda: CHICO_LAYOUT)
    """Window sizes and joint roles."""

    def __post_init__(self) -> None:
        if self.arch != ARCH:
            raise ForecasterError(f"MLPConfig is the {ARCH!r} architecture, got {self.arch!r}")
        if self.hidden < 1 or self.blocks < 0:
            raise ForecasterError(f"hidden must be >= 1 and blocks >= 0, got {self.hidden}, "
                                  f"{self.blocks}")
        if not (math.isfinite(self.pose_weight) and self.pose_weight >= 0):
            raise ForecasterError(f"pose_weight must be finite and >= 0, got {self.pose_weight}")
        if not 1 <= self.dct_coefficients <= self.layout.output_frames:
            raise ForecasterError(f"dct_coefficients must be in [1, {self.layout.output_frames}]"
                                  f", got {self.dct_coefficients}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["layout"] = self.layout.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "MLPConfig":
        d = dict(d)
        d["layout"] = PoseLayout.from_dict(d["layout"])
        return cls(**d)


def dct_basis(frames: int, coefficients: int) -> np.ndarray:
    """``(frames, coefficients)`` orthonormal DCT-II basis: column k is the k-th cosine over the
    frames, so ``basis @ c`` is the inverse transform of the coefficients ``c``."""
    t = np.arange(frames)[:, None] + 0.5
    basis = np.cos(np.pi * t * np.arange(coefficients)[None] / frames) * math.sqrt(2.0 / frames)
    basis[:, 0] /= math.sqrt(2.0)
    return basis


class DCTMLPNet(nn.Module):
    """The DCT-MLP on body-frame poses ``(N, T_in, V, 3)`` -> ``(N, T_out, V, 3)``."""

    def __init__(self, config: MLPConfig = MLPConfig()) -> None:
        super().__init__()
        self.config = config
        lay = config.layout
        features = lay.input_frames * lay.num_joints * 3
        width, k = config.hidden, config.dct_coefficients
        self.inp = nn.Linear(features, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.GELU(),
                          nn.Dropout(config.dropout), nn.Linear(width, width))
            for _ in range(config.blocks))
        self.norm = nn.LayerNorm(width)
        self.out = nn.Linear(width, k * lay.num_joints * 3)
        self.skip = nn.Linear(features, k * lay.num_joints * 3)
        for layer in (self.out, self.skip):  # a fresh net forecasts zero velocity
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.register_buffer("basis", torch.tensor(dct_basis(lay.output_frames, k),
                                                   dtype=torch.float32))

    def features(self, past: torch.Tensor) -> torch.Tensor:
        """``(N, T_in V 3)``: earlier frames minus the last, the last pose, times the scale."""
        x = torch.cat([past[:, :-1] - past[:, -1:], past[:, -1:] * self.config.pose_weight], dim=1)
        return x.reshape(past.shape[0], -1) * self.config.input_scale

    def forward(self, past: torch.Tensor) -> torch.Tensor:
        n, lay = past.shape[0], self.config.layout
        x = self.features(past)
        h = self.inp(x)
        for block in self.blocks:
            h = h + block(h)
        coeff = self.out(self.norm(h)) + self.skip(x)  # (N, K V 3)
        coeff = coeff.reshape(n, self.config.dct_coefficients, -1) / self.config.input_scale
        disp = torch.matmul(self.basis, coeff)  # (N, T_out, V 3)
        return disp.reshape(n, lay.output_frames, lay.num_joints, 3) + past[:, -1:]

    def graphs(self) -> list:
        """No graph layers (the training loop's adjacency parameter group is empty)."""
        return []

    @property
    def sparse(self) -> bool:
        return False


# -- inference path --------------------------------------------------------------------------

@dataclass(frozen=True)
class FoldedMLP:
    """A trained DCT-MLP as float32 arrays for ONNX Runtime or numpy (eval mode: no dropout).

    The input scale is folded into the first two matrices, the inverse scale into the basis,
    and the input and skip layers share one matrix (``first``: hidden columns, then skip)."""

    layout: PoseLayout
    first: np.ndarray
    """``(F, H + K V 3)``: input layer and skip together (the pose weight folded into the last
    frame's rows)."""
    first_bias: np.ndarray
    blocks: tuple[tuple[np.ndarray, ...], ...]
    """Per block: LayerNorm weight, bias, then ``(H, H)`` matrix and bias twice."""
    norm: tuple[np.ndarray, np.ndarray]
    out: np.ndarray
    """``(H, K V 3)``."""
    out_bias: np.ndarray
    basis: np.ndarray
    """``(T_out, K)`` inverse DCT divided by the input scale."""
    eps: float
    parameters: int
    nonzero: int

    @property
    def hidden(self) -> int:
        return int(self.out.shape[0])

    def run_numpy(self, past_body: np.ndarray) -> np.ndarray:
        """Body-frame ``(B, T_in, V, 3)`` float32 -> body-frame forecast with numpy."""
        n, lay = past_body.shape[0], self.layout
        x = np.concatenate([past_body[:, :-1] - past_body[:, -1:], past_body[:, -1:]], axis=1)
        y = x.reshape(n, -1) @ self.first + self.first_bias
        h, coeff = y[:, :self.hidden], y[:, self.hidden:]
        for ln_w, ln_b, w1, b1, w2, b2 in self.blocks:
            z = _gelu(_layer_norm(h, ln_w, ln_b, self.eps) @ w1 + b1)
            h = h + z @ w2 + b2
        coeff = coeff + _layer_norm(h, *self.norm, self.eps) @ self.out + self.out_bias
        disp = self.basis @ coeff.reshape(n, self.basis.shape[1], -1)
        out = disp.reshape(n, lay.output_frames, lay.num_joints, 3) + past_body[:, -1:]
        return np.ascontiguousarray(out, dtype=np.float32)

    def onnx(self, world: bool = False):
        """An ONNX model of :meth:`run_numpy` (opset 17), in the body frame or,
        with ``world``, with the body-frame normalisation inside (see ``forecaster.export``)."""
        from forecaster.export import OnnxGraph

        lay = self.layout
        g = OnnxGraph()
        body, last, frame = g.body_input(lay, world)
        t = lay.input_frames
        earlier = np.ones((t, 1, 1), np.float32)
        earlier[-1] = 0.0
        x = g.node("Sub", [body, g.node("Mul", [last, g.const(earlier)])])
        x = g.node("Reshape", [x, g.const(np.array([0, -1], np.int64))])
        y = g.node("Gemm", [x, g.const(self.first), g.const(self.first_bias)])
        half, one = g.const(np.float32(0.5)), g.const(np.float32(1.0))
        inv_sqrt2 = g.const(np.float32(1.0 / math.sqrt(2.0)))
        split = g.const(np.array([self.hidden, self.first.shape[1] - self.hidden], np.int64))
        h, skip = g.node("Split", [y, split], outputs=2, axis=1)
        for ln_w, ln_b, w1, b1, w2, b2 in self.blocks:
            z = g.node("LayerNormalization", [h, g.const(ln_w), g.const(ln_b)], epsilon=self.eps)
            z = g.node("Gemm", [z, g.const(w1), g.const(b1)])
            z = g.node("Mul", [g.node("Mul", [z, half]), g.node("Add", [g.node("Erf", [
                g.node("Mul", [z, inv_sqrt2])]), one])])  # exact GELU
            h = g.node("Add", [g.node("Gemm", [z, g.const(w2), g.const(b2)]), h])
        z = g.node("LayerNormalization", [h, g.const(self.norm[0]), g.const(self.norm[1])],
                   epsilon=self.eps)
        coeff = g.node("Add", [g.node("Gemm", [z, g.const(self.out), g.const(self.out_bias)]),
                               skip])
        coeff = g.node("Reshape", [coeff, g.const(np.array([0, self.basis.shape[1], -1],
                                                           np.int64))])
        disp = g.node("MatMul", [g.const(self.basis), coeff])
        disp = g.node("Reshape", [disp, g.const(np.array(
            [0, lay.output_frames, lay.num_joints, 3], np.int64))])
        out = g.node("Add", [disp, last])
        return g.model(g.to_world(out, frame) if world else out, lay, "dctmlp")


def _layer_norm(x: np.ndarray, w: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    mean = x.mean(axis=-1, keepdims=True)
    var = ((x - mean) ** 2).mean(axis=-1, keepdims=True)
    return (x - mean) / np.sqrt(var + eps) * w + b


def _gelu(x: np.ndarray) -> np.ndarray:
    """Exact GELU (as torch's default), with the error function from math vectorised."""
    from scipy.special import erf

    return (0.5 * x * (1.0 + erf(x / math.sqrt(2.0)))).astype(np.float32)


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32)


@torch.no_grad()
def fold(net: DCTMLPNet) -> FoldedMLP:
    """Fold a (trained) DCT-MLP into the arrays of :class:`FoldedMLP`."""
    s = float(net.config.input_scale)
    first = np.concatenate([_np(net.inp.weight).T, _np(net.skip.weight).T], axis=1) * s
    pose_rows = net.config.layout.num_joints * 3  # the last frame's features come last
    first[-pose_rows:] *= net.config.pose_weight
    first_bias = np.concatenate([_np(net.inp.bias), _np(net.skip.bias)])
    blocks = tuple((_np(ln.weight), _np(ln.bias), _np(l1.weight).T.copy(), _np(l1.bias),
                    _np(l2.weight).T.copy(), _np(l2.bias))
                   for ln, l1, _act, _drop, l2 in net.blocks)
    eps = {float(ln.eps) for ln in [net.norm] + [b[0] for b in net.blocks]}
    if len(eps) != 1:
        raise ForecasterError("fold expects one LayerNorm epsilon for every layer")
    params = int(sum(p.numel() for p in net.parameters()))
    nonzero = int(sum(int((p != 0).sum()) for p in net.parameters()))
    return FoldedMLP(net.config.layout, first.astype(np.float32), first_bias, blocks,
                     (_np(net.norm.weight), _np(net.norm.bias)), _np(net.out.weight).T.copy(),
                     _np(net.out.bias), (_np(net.basis) / s).astype(np.float32), eps.pop(),
                     params, nonzero)
