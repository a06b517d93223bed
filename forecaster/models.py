"""SeS-GCN (and its STS-GCN ablation) as PyTorch modules behind the ``predict`` interface.

SeS-GCN (Sampieri et al., 2022) encodes the observed poses with graph-convolution layers whose
adjacency is separated into a learnt temporal mixing per joint, ``T (V, T, T)``, and a learnt
spatial mixing per frame, ``A (T, V, V)``; the channel mixing is depthwise-separable (depthwise
1x1 conv, BatchNorm, Dropout, ReLU6, pointwise 1x1 conv). A 4-layer temporal CNN over
"time as channels" maps the 10 observed frames to 25 forecast ones. The sparse *student* applies
fixed binary masks (derived from a trained dense *teacher*) to ``A`` and ``T``.

Modules take and return poses in the body frame of :mod:`forecaster.layout`, shaped
``(N, T, V, 3)``; :class:`GraphForecaster` wraps one for world-frame numpy ``predict``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from forecaster.errors import ForecasterError, choices
from forecaster.layout import CHICO_LAYOUT, BodyFrameForecaster, PoseLayout, velocity_anchor

#: Architectures this module builds: name -> (encoder channels, depthwise-separable blocks).
ARCHITECTURES: dict[str, tuple[tuple[int, ...], bool]] = {
    "sesgcn": ((3, 66, 66, 66, 66, 3), True),
    "sts": ((3, 64, 32, 64, 3), False),
}


@dataclass(frozen=True)
class GCNConfig:
    """Hyper-parameters of a graph forecaster (defaults: the CHICO SeS-GCN)."""

    arch: str = "sesgcn"
    """``"sesgcn"`` (5 depthwise-separable layers) or ``"sts"`` (STS-GCN: 4 plain layers)."""
    channels: tuple[int, ...] = ARCHITECTURES["sesgcn"][0]
    """Encoder feature channels, input xyz first and output xyz last."""
    separable: bool = True
    """Depthwise-separable channel mixing (SeS-GCN) instead of one plain 1x1 conv (STS-GCN)."""
    dropout: float = 0.1
    """Dropout after each encoder block's BatchNorm."""
    decoder_layers: int = 4
    """Temporal CNN layers (the first maps input frames to output frames)."""
    decoder_kernel: int = 3
    """Square kernel of the temporal CNN over (xyz, joints)."""
    predict_offsets: bool = True
    """Add the decoder output to the last observed pose, so the network learns displacements
    (False gives the official absolute output; the parameter count is the same)."""
    displacement_input: bool = True
    """Feed earlier frames as displacements from the last observed pose (the last frame stays
    the body-frame pose): an invertible re-coding that makes velocities explicit."""
    unit_scale: float = 1000.0
    """The network sees body-frame coordinates times this (1000: millimetres, the units the
    official code and its learning rates were made for)."""
    velocity_anchor_s: float = 0.0
    """Blend the forecast towards constant-velocity extrapolation with weight
    ``exp(-t / velocity_anchor_s)`` at look-ahead ``t`` (:func:`forecaster.layout.velocity_anchor`;
    0: off). The first frames then follow the observed velocity, which the shipped student
    alone misses by centimetres at 40 ms. 0.1 s is the value validation clips chose; the shipped
    student runs without it (docs/results/anchor.md: the closed-loop check did not pass it)."""
    layout: PoseLayout = field(default_factory=lambda: CHICO_LAYOUT)
    """Window sizes and joint roles."""

    def __post_init__(self) -> None:
        velocity_anchor(self.layout, self.velocity_anchor_s)  # raises on a bad time

    @classmethod
    def for_arch(cls, arch: str, **overrides) -> "GCNConfig":
        if arch not in ARCHITECTURES:
            raise ForecasterError(f"unknown architecture {arch!r}; valid: {choices(ARCHITECTURES)}")
        channels, separable = ARCHITECTURES[arch]
        return cls(arch=arch, channels=channels, separable=separable, **overrides)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["layout"] = self.layout.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "GCNConfig":
        d = dict(d)
        d["channels"] = tuple(int(c) for c in d["channels"])
        d["layout"] = PoseLayout.from_dict(d["layout"])
        return cls(**d)


class SpaceTimeGraph(nn.Module):
    """Separable graph mixing: per-joint temporal ``T (V, T, T)``, then per-frame spatial
    ``A (T, V, V)``; both free parameters, times fixed binary masks (all ones when dense)."""

    def __init__(self, frames: int, joints: int) -> None:
        super().__init__()
        self.temporal = nn.Parameter(torch.empty(joints, frames, frames))
        self.spatial = nn.Parameter(torch.empty(frames, joints, joints))
        nn.init.uniform_(self.temporal, -1 / math.sqrt(frames), 1 / math.sqrt(frames))
        nn.init.uniform_(self.spatial, -1 / math.sqrt(joints), 1 / math.sqrt(joints))
        self.register_buffer("temporal_mask", torch.ones(joints, frames, frames))
        self.register_buffer("spatial_mask", torch.ones(frames, joints, joints))

    def effective(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The masked ``(T, A)`` actually applied."""
        return self.temporal * self.temporal_mask, self.spatial * self.spatial_mask

    def matrix(self) -> torch.Tensor:
        """The ``(T V, T V)`` map of both mixings, ``M[(t, v), (q, w)] = T[v, t, q] A[q, v, w]``:
        the same result as ``einsum("nctv,vtq->ncqv")`` then ``einsum("nctv,tvw->nctw")``, as one
        matmul, which trains faster on CPU than the two einsums."""
        t, a = self.effective()
        frames, joints = a.shape[0], a.shape[1]
        m = t.permute(1, 0, 2)[:, :, :, None] * a.permute(1, 0, 2)[None]
        return m.reshape(frames * joints, frames * joints)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (N, C, T, V)
        n, c, frames, joints = x.shape
        return (x.reshape(n, c, frames * joints) @ self.matrix()).reshape(n, c, frames, joints)


class ChannelScale(nn.Module):
    """Depthwise 1x1 convolution (``groups = C``): a learnt scale and bias per channel, applied
    elementwise (same parameters as ``nn.Conv2d(C, C, 1, groups=C)``, much faster on CPU)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        bound = 1.0  # Conv2d's default init bound for fan-in 1
        self.weight = nn.Parameter(torch.empty(channels).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(channels).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (N, C, ...)
        shape = (1, -1) + (1,) * (x.dim() - 2)
        return x * self.weight.view(shape) + self.bias.view(shape)


class GraphBlock(nn.Module):
    """One encoder layer: graph mixing, channel mixing, residual, PReLU."""

    def __init__(self, c_in: int, c_out: int, frames: int, joints: int, dropout: float,
                 separable: bool) -> None:
        super().__init__()
        self.graph = SpaceTimeGraph(frames, joints)
        if separable:
            self.mix = nn.Sequential(
                ChannelScale(c_in), nn.BatchNorm2d(c_in), nn.Dropout(dropout),
                nn.ReLU6(), nn.Conv2d(c_in, c_out, 1),
            )
        else:
            self.mix = nn.Sequential(nn.Conv2d(c_in, c_out, 1), nn.BatchNorm2d(c_out),
                                     nn.Dropout(dropout))
        self.residual = (nn.Identity() if c_in == c_out else
                         nn.Sequential(nn.Conv2d(c_in, c_out, 1), nn.BatchNorm2d(c_out)))
        self.act = nn.PReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.mix(self.graph(x)) + self.residual(x))


class TemporalDecoder(nn.Module):
    """Temporal CNN with frames as channels: (N, T_in, 3, V) -> (N, T_out, 3, V)."""

    def __init__(self, frames_in: int, frames_out: int, layers: int, kernel: int) -> None:
        super().__init__()
        pad = kernel // 2
        sizes = [frames_in] + [frames_out] * layers
        self.convs = nn.ModuleList(
            nn.Sequential(nn.Conv2d(a, b, kernel, padding=pad), nn.BatchNorm2d(b))
            for a, b in zip(sizes[:-1], sizes[1:])
        )
        self.acts = nn.ModuleList(nn.PReLU() for _ in range(layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.acts[0](self.convs[0](x))
        for conv, act in zip(self.convs[1:], self.acts[1:]):
            x = act(conv(x)) + x
        return x


class GCNForecasterNet(nn.Module):
    """Encoder (graph blocks) + temporal decoder on body-frame poses ``(N, T_in, V, 3)``."""

    def __init__(self, config: GCNConfig = GCNConfig()) -> None:
        super().__init__()
        if config.channels[0] != 3 or config.channels[-1] != 3:
            raise ForecasterError(f"encoder channels must start and end with 3 (xyz), got "
                                  f"{config.channels}")
        self.config = config
        lay = config.layout
        self.blocks = nn.ModuleList(
            GraphBlock(a, b, lay.input_frames, lay.num_joints, config.dropout, config.separable)
            for a, b in zip(config.channels[:-1], config.channels[1:])
        )
        self.decoder = TemporalDecoder(lay.input_frames, lay.output_frames,
                                       config.decoder_layers, config.decoder_kernel)
        keep, slope = velocity_anchor(lay, config.velocity_anchor_s)
        self.register_buffer("anchor_keep", torch.from_numpy(keep)[:, None, None],
                             persistent=False)
        self.register_buffer("anchor_slope", torch.from_numpy(slope)[:, None, None],
                             persistent=False)

    def forward(self, past: torch.Tensor) -> torch.Tensor:
        x = past
        if self.config.displacement_input:
            x = torch.cat([past[:, :-1] - past[:, -1:], past[:, -1:]], dim=1)
        x = (x * self.config.unit_scale).permute(0, 3, 1, 2)  # (N, 3, T, V)
        for block in self.blocks:
            x = block(x)
        y = self.decoder(x.permute(0, 2, 1, 3))  # (N, T_out, 3, V)
        y = y.permute(0, 1, 3, 2) / self.config.unit_scale  # (N, T_out, V, 3)
        if self.config.predict_offsets:
            y = y + past[:, -1:]
        if self.config.velocity_anchor_s > 0:
            last, prev = past[:, -1:], past[:, -2:-1]
            y = self.anchor_keep * y + (1 - self.anchor_keep) * last \
                + self.anchor_slope * (last - prev)
        return y

    def graphs(self) -> list[SpaceTimeGraph]:
        return [block.graph for block in self.blocks]

    def set_masks(self, masks: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
        """Fix binary ``(temporal, spatial)`` masks per layer (this makes the sparse student)."""
        graphs = self.graphs()
        if len(masks) != len(graphs):
            raise ForecasterError(f"expected masks for {len(graphs)} layers, got {len(masks)}")
        for graph, (mt, ms) in zip(graphs, masks):
            if tuple(mt.shape) != tuple(graph.temporal.shape) or \
                    tuple(ms.shape) != tuple(graph.spatial.shape):
                raise ForecasterError(
                    f"mask shapes {tuple(mt.shape)}, {tuple(ms.shape)} do not match the layer's "
                    f"{tuple(graph.temporal.shape)}, {tuple(graph.spatial.shape)}")
            graph.temporal_mask.copy_(mt.to(graph.temporal_mask.dtype) != 0)
            graph.spatial_mask.copy_(ms.to(graph.spatial_mask.dtype) != 0)

    @property
    def sparse(self) -> bool:
        return any(bool((g.temporal_mask == 0).any() or (g.spatial_mask == 0).any())
                   for g in self.graphs())


def teacher_masks(net: GCNForecasterNet, threshold: float = 0.03
                  ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """SeS-GCN's masks from a trained teacher: ``1[|tanh(W)| > threshold]`` per layer, for the
    temporal and the spatial matrix separately."""
    with torch.no_grad():
        return [((torch.tanh(g.temporal).abs() > threshold).float(),
                 (torch.tanh(g.spatial).abs() > threshold).float()) for g in net.graphs()]


def count_parameters(net: nn.Module) -> int:
    """Learnt parameters (masks and BatchNorm statistics are buffers, not counted)."""
    return int(sum(p.numel() for p in net.parameters()))


def count_nonzero(net: GCNForecasterNet) -> int:
    """Parameters that are not zero after masking (the student's effective size)."""
    total = count_parameters(net)
    for g in net.graphs():
        t, a = g.effective()
        total -= int((t == 0).sum() + (a == 0).sum())
    return total


class GraphForecaster(BodyFrameForecaster):
    """World-frame numpy ``predict`` around a body-frame torch network (eager): a
    :class:`GCNForecasterNet`, or a ``forecaster.mlp.DCTMLPNet``."""

    def __init__(self, net: nn.Module, name: str | None = None) -> None:
        self.net = net.eval()
        self.layout = net.config.layout
        self.name = name or net.config.arch

    def predict_body(self, past_body: np.ndarray) -> np.ndarray:
        """Body-frame float32 ``(B, T_in, V, 3)`` -> body-frame forecast (eager torch)."""
        with torch.inference_mode():
            return self.net(torch.from_numpy(past_body)).numpy()
