"""Checkpoints: plain dicts of tensors, numbers and strings that ``torch.load(weights_only=True)``
reads, carrying the model configuration (joint layout, frame counts, body-frame convention)."""

from __future__ import annotations

import re
import stat
from pathlib import Path

import torch

from forecaster.errors import ForecasterError
from forecaster.layout import CHICO_LAYOUT, PoseLayout
from forecaster.models import GCNConfig, GCNForecasterNet

FORMAT = "chico-hrc-forecaster"
VERSION = 1
#: How inputs are normalised before the network sees them (see forecaster.layout).
NORMALISATION = "body frame: last observed pelvis origin, heading about z"


def checkpoint_dict(net, extra: dict | None = None) -> dict:
    """The dict saved to disk for ``net`` (``extra``: training state, metrics, provenance)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": net.config.to_dict(),
        "normalisation": NORMALISATION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        **(extra or {}),
    }


def save(path: str | Path, net, extra: dict | None = None) -> Path:
    """Write ``net`` (weights, masks, config) and ``extra`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(checkpoint_dict(net, extra), tmp)
    tmp.replace(path)
    return path


def read(path: str | Path) -> dict:
    """Load a checkpoint dict safely (no pickled code) and check its format."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise ForecasterError(f"checkpoint {str(path)!r} does not exist") from None
    except OSError as exc:
        raise ForecasterError(f"cannot read checkpoint {str(path)!r}: "
                              f"{exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):  # a pipe would block torch.load forever, a device never end
        raise ForecasterError(f"checkpoint {str(path)!r} is not a regular file (a pipe, device "
                              f"or folder); refusing to read it")
    if path.stat().st_size == 0:
        raise ForecasterError(f"checkpoint {str(path)!r} is an empty file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt / unsafe files
        raise ForecasterError(f"{str(path)!r} is not a {FORMAT} checkpoint "
                              f"({load_failure(exc)})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ForecasterError(f"{str(path)!r} is not a {FORMAT} checkpoint")
    if ckpt.get("version") != VERSION:
        raise ForecasterError(f"{str(path)!r} has checkpoint version {ckpt.get('version')!r}; "
                              f"this code reads version {VERSION}")
    return ckpt


#: Sentences of torch's refusal message that advise, rather than say what was found.
_ADVICE = re.compile(r"weights_only|Weights only load failed|PyTorch 2\.6|trusted source|"
                     r"file an issue|Check the documentation|arbitrary code", re.IGNORECASE)


def load_failure(exc: BaseException) -> str:
    """A short reason for a failed ``torch.load(weights_only=True)``, never empty.

    Torch's own message for a file its safe unpickler refuses advises retrying with
    ``weights_only=False``, which would run whatever code the file holds; only the
    unpickler's finding is kept.
    """
    text = str(exc).strip()
    if "Weights only load failed" in text:
        sentences = re.split(r"(?<=[.:])\s+|\n\s*\n", text.replace("WeightsUnpickler error:", ""))
        detail = " ".join(s for s in sentences if s and not _ADVICE.search(s))
        return "refused by the safe unpickler" + (f": {detail}" if detail else "")
    if isinstance(exc, EOFError):
        return "truncated: the data ends early"
    text = " ".join(text.split())
    kind = type(exc).__name__ if type(exc).__name__ != "error" else "malformed data"  # struct
    return f"{kind}: {text}" if text else kind


def config_from_dict(d) -> "GCNConfig | MLPConfig":
    """The model configuration of a checkpoint: a DCT-MLP's for ``arch == "dctmlp"``, else a
    graph network's."""
    from forecaster.mlp import ARCH, MLPConfig

    if not isinstance(d, dict):
        raise TypeError(f"config is a {type(d).__name__}, not a dict")
    return MLPConfig.from_dict(d) if d.get("arch") == ARCH else GCNConfig.from_dict(d)


def build_net(config):
    """A fresh network for a model configuration (graph network or DCT-MLP)."""
    from forecaster.mlp import DCTMLPNet, MLPConfig

    return DCTMLPNet(config) if isinstance(config, MLPConfig) else GCNForecasterNet(config)


def net_from_dict(ckpt: dict, expect_layout: PoseLayout | None = CHICO_LAYOUT,
                  source: str = "checkpoint"):
    """Rebuild the network of a checkpoint dict; ``expect_layout`` rejects other configurations."""
    try:
        config = config_from_dict(ckpt["config"])
    except (KeyError, TypeError, ValueError, ForecasterError) as exc:
        raise ForecasterError(f"{source} has a malformed config: {exc}") from exc
    if expect_layout is not None and config.layout != expect_layout:
        raise ForecasterError(
            f"{source} was trained for {config.layout.input_frames} -> "
            f"{config.layout.output_frames} frames, {config.layout.num_joints} joints at "
            f"{config.layout.fps} fps ({config.layout}); expected {expect_layout}")
    net = build_net(config)
    try:
        net.load_state_dict(ckpt["state_dict"])
    except (KeyError, RuntimeError) as exc:
        raise ForecasterError(f"{source} weights do not fit a {config.arch} model: {exc}") from exc
    return net.eval()


def load_net(path: str | Path, expect_layout: PoseLayout | None = CHICO_LAYOUT):
    """Read a checkpoint file and rebuild its network (eval mode)."""
    return net_from_dict(read(path), expect_layout, source=repr(str(path)))


def anchor(source: str | Path, seconds: float, out: str | Path, overwrite: bool = False) -> Path:
    """Write a copy of the graph-network checkpoint ``source`` whose forecast is anchored to
    constant velocity over its first frames (``GCNConfig.velocity_anchor_s = seconds``; 0 takes
    the anchor off). The weights are unchanged; everything else in the file is kept, with the
    previous setting under ``"anchored_from"``. ``out`` must differ from ``source`` and, unless
    ``overwrite``, not exist."""
    import dataclasses

    from forecaster.mlp import MLPConfig

    source, out = Path(source), Path(out)
    if out.resolve() == source.resolve():
        raise ForecasterError(f"--out {str(out)!r} is the checkpoint itself; write a new file")
    if out.exists() and not overwrite:
        raise ForecasterError(f"{str(out)!r} exists; pass --overwrite to replace it")
    ckpt = read(source)
    net = net_from_dict(ckpt, expect_layout=None, source=repr(str(source)))
    if isinstance(net.config, MLPConfig):
        raise ForecasterError(f"{str(source)!r} is a DCT-MLP; the velocity anchor is an option "
                              "of the graph networks (sesgcn, sts)")
    try:
        config = dataclasses.replace(net.config, velocity_anchor_s=float(seconds))
    except (TypeError, ValueError) as exc:
        raise ForecasterError(f"bad velocity anchor {seconds!r}: {exc}") from None
    anchored = build_net(config)
    anchored.load_state_dict(net.state_dict())
    extra = {k: v for k, v in ckpt.items()
             if k not in ("format", "version", "config", "normalisation", "state_dict")}
    extra["anchored_from"] = {"file": source.name,
                              "velocity_anchor_s": float(net.config.velocity_anchor_s)}
    return save(out, anchored, extra)
