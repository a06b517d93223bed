"""SeS-GCN human pose forecasting (and baselines) for the CHICO 15-joint skeleton.

Every forecaster has ``predict(past)``: ``past`` is ``(B, 10, 15, 3)`` observed joint positions in
metres (world frame, z up) and the result is the ``(B, 25, 15, 3)`` forecast, 1 s at 25 fps::

    import forecaster
    model = forecaster.load_pretrained()          # shipped sparse student, fast exported path
    future = model.predict(past)
    baseline = forecaster.make("const_velocity")
    shield_model = forecaster.resolve("oracle")   # any name of forecaster.registry, or a .pt path
    linear = forecaster.LinearRegression().fit(windows)   # fitted ridge baseline

Torch is imported only when a learnt model is built.
"""

from __future__ import annotations

from forecaster.baselines import ConstantVelocity, LinearRegression, ZeroVelocity
from forecaster.errors import ForecasterError, choices
from forecaster.layout import CHICO_LAYOUT, PoseLayout
from forecaster.registry import MAKEABLE, resolve

__all__ = ["make", "load_pretrained", "load", "resolve", "NAMES", "ForecasterError",
           "ZeroVelocity", "ConstantVelocity", "LinearRegression", "PoseLayout", "CHICO_LAYOUT"]

#: Names ``make`` accepts (``forecaster.registry`` lists every name, the oracle included).
NAMES = MAKEABLE


def make(name: str, layout: PoseLayout = CHICO_LAYOUT, **config):
    """A fresh (untrained, for learnt models) forecaster by name; ``config`` overrides
    :class:`forecaster.models.GCNConfig` fields for ``"sesgcn"`` and ``"sts"``, and
    :class:`forecaster.mlp.MLPConfig` fields for ``"dctmlp"``."""
    if name == "zero_velocity":
        return ZeroVelocity(layout)
    if name == "const_velocity":
        return ConstantVelocity(layout)
    if name == "dctmlp":
        from forecaster.mlp import DCTMLPNet, MLPConfig
        from forecaster.models import GraphForecaster

        return GraphForecaster(DCTMLPNet(MLPConfig(layout=layout, **config)))
    if name in NAMES:  # the learnt ones
        from forecaster.models import GCNConfig, GCNForecasterNet, GraphForecaster

        return GraphForecaster(GCNForecasterNet(GCNConfig.for_arch(name, layout=layout, **config)))
    raise ForecasterError(f"unknown forecaster {name!r}; valid: {choices(NAMES)}")


def load(path, fast: bool = True):
    """A trained forecaster from a checkpoint file; ``fast`` returns the exported path."""
    from forecaster.pretrained import load_checkpoint

    return load_checkpoint(path, fast=fast)


def load_pretrained(fast: bool = True):
    """The shipped SeS-GCN student (``assets/sesgcn_student.pt``), ready for ``predict``."""
    from forecaster.pretrained import load_shipped

    return load_shipped(fast=fast)
