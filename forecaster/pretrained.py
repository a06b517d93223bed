"""Loading trained forecasters: any checkpoint, or the student shipped in ``assets/``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from forecaster import checkpoint
from forecaster.errors import ForecasterError

#: File name of the shipped student inside the ``hrc_env.assets`` package (``assets/``).
SHIPPED = "sesgcn_student.pt"


def shipped_path() -> Path:
    """Where the shipped checkpoint lives (found through importlib.resources)."""
    try:
        return Path(str(resources.files("hrc_env.assets").joinpath(SHIPPED)))
    except ModuleNotFoundError:  # forecaster used without hrc_env: look beside the repository
        return Path(__file__).resolve().parents[1] / "assets" / SHIPPED


def load_checkpoint(path: str | Path, fast: bool = True, backend: str = "auto"):
    """A forecaster from a checkpoint: the folded exported path (``fast``) or eager torch."""
    from forecaster.models import GraphForecaster

    ckpt = checkpoint.read(path)
    net = checkpoint.net_from_dict(ckpt, source=repr(str(path)))
    name = f"{net.config.arch}_{ckpt.get('phase', 'model')}"
    if not fast:
        return GraphForecaster(net, name=name)
    from forecaster.export import FastForecaster, fold

    return FastForecaster(fold(net), backend=backend, name=name)


def load_shipped(fast: bool = True, backend: str = "auto"):
    """The shipped SeS-GCN student."""
    path = shipped_path()
    if not path.is_file():
        raise ForecasterError(f"the shipped forecaster {str(path)!r} is missing; reinstall "
                              "chico-hrc or pass a checkpoint")
    return load_checkpoint(path, fast=fast, backend=backend)
