"""The one registry of forecaster names: what each is, and :func:`resolve` to build one.

Every place that names forecasters (the env's ``forecaster=``, ``chico-hrc eval collisions
--forecasters``, ``eval curves --forecaster``, ``bench env --forecaster``) reads its names and
checks from here, so adding a forecaster is one entry in :data:`REGISTRY`::

    from forecaster import registry
    registry.NAMES  # ('sesgcn', 'sts', 'dctmlp', 'dctmlp_gated', 'zero_velocity',
                    #  'const_velocity', 'oracle')
    model = registry.resolve("sesgcn")  # the shipped student, ready for predict
    model = registry.resolve("runs/fc/best.pt")   # a checkpoint from `chico-hrc forecaster train`

The oracle is the true future, which only the env knows: :func:`resolve` returns the env's
:class:`hrc_env.safety.layer.OracleForecaster`, which the env's safety layer feeds each step.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from forecaster.errors import ForecasterError, choices


@dataclass(frozen=True)
class ForecasterInfo:
    """One named forecaster."""

    name: str
    kind: str
    """``"learnt"`` (needs trained weights), ``"gated"`` (two shipped nets, chosen per window by
    :mod:`forecaster.gated`), ``"baseline"`` (closed form) or ``"oracle"``."""
    description: str
    """One line for help texts and docs."""
    weights: str | None = None
    """File in ``assets/`` holding its shipped weights (learnt forecasters; for a gated one, the
    noisy-view net's)."""
    exact: str | None = None
    """Gated forecasters: the learnt name whose shipped net forecasts steady histories."""


#: Every forecaster name, in the order tables and help texts list them.
REGISTRY: dict[str, ForecasterInfo] = {info.name: info for info in (
    ForecasterInfo("sesgcn", "learnt", "SeS-GCN, the shipped sparse student (ONNX fast path)",
                   "sesgcn_student.pt"),
    ForecasterInfo("sts", "learnt", "STS-GCN ablation (4 plain graph layers), its own student",
                   "sts_gcn.pt"),
    ForecasterInfo("dctmlp", "learnt", "residual MLP over DCT trajectory coefficients (ONNX "
                   "fast path)", "dctmlp.pt"),
    ForecasterInfo("dctmlp_gated", "gated", "the DCT-MLP on steady histories, its twin "
                   "trained on noisy views (--sensor-spread) on jittery ones: noisy sensors",
                   "dctmlp_gated_noisy.pt", exact="dctmlp"),
    ForecasterInfo("zero_velocity", "baseline", "repeats the last observed pose"),
    ForecasterInfo("const_velocity", "baseline", "extrapolates the last observed velocity"),
    ForecasterInfo("oracle", "oracle", "the true future (upper bound; fed by the env)"),
)}
NAMES: tuple[str, ...] = tuple(REGISTRY)
LEARNT: tuple[str, ...] = tuple(n for n, i in REGISTRY.items() if i.kind == "learnt")
GATED: tuple[str, ...] = tuple(n for n, i in REGISTRY.items() if i.kind == "gated")
BASELINES: tuple[str, ...] = tuple(n for n, i in REGISTRY.items() if i.kind == "baseline")
#: Names :func:`forecaster.make` builds untrained (learnt) or ready (baselines).
MAKEABLE: tuple[str, ...] = LEARNT + BASELINES


def is_checkpoint_path(name: str) -> bool:
    """Whether a forecaster string names a checkpoint file (``*.pt``, from ``chico-hrc
    forecaster train``) rather than a registered name."""
    return isinstance(name, str) and name.endswith(".pt")


def check(name: str, checkpoints: bool = True) -> str:
    """``name`` if it is a registered name (or, with ``checkpoints``, a ``*.pt`` path).

    Raises:
        ForecasterError: naming the valid choices.
    """
    if name in REGISTRY or (checkpoints and is_checkpoint_path(name)):
        return name
    tail = " or a checkpoint path ending in .pt" if checkpoints else ""
    raise ForecasterError(f"unknown forecaster {name!r}; valid: {choices(NAMES)}{tail}")


def describe() -> str:
    """``name: description`` lines of every forecaster (for help texts)."""
    return "; ".join(f"{i.name}: {i.description}" for i in REGISTRY.values())


def _asset(filename: str) -> Path:
    """Where a shipped file of ``assets/`` lives (found through importlib.resources)."""
    try:
        return Path(str(resources.files("hrc_env.assets").joinpath(filename)))
    except ModuleNotFoundError:  # forecaster used without hrc_env: look beside the repository
        return Path(__file__).resolve().parents[1] / "assets" / filename


def weights_path(name: str) -> Path | None:
    """Where the shipped weights of a learnt forecaster name live (the file may be missing);
    None for baselines, the oracle and unknown names."""
    info = REGISTRY.get(name)
    return _asset(info.weights) if info is not None and info.weights else None


def resolve(name_or_model, horizon: int = 25):
    """A ready forecaster from a registered name, a checkpoint path (``*.pt``, loaded on its
    fast path) or an object with ``predict`` (returned as it is).

    ``horizon`` is the oracle's forecast length in frames (the learnt models and baselines
    forecast 25 frames). Raises :class:`ForecasterError` for unknown names, missing weights and
    bad checkpoints.
    """
    if not isinstance(name_or_model, str):
        return name_or_model
    import forecaster

    if is_checkpoint_path(name_or_model):
        return forecaster.load(name_or_model)
    info = REGISTRY.get(check(name_or_model))
    if info.kind == "oracle":
        from hrc_env.safety.layer import OracleForecaster

        return OracleForecaster(horizon)
    if info.kind == "baseline":
        return forecaster.make(info.name)
    if info.name == "sesgcn":
        return forecaster.load_pretrained()
    weights = weights_path(info.name)
    if not weights.is_file():
        arch = f"{info.exact} --sensor-spread" if info.kind == "gated" else info.name
        raise ForecasterError(
            f"no trained {info.name} weights at {str(weights)!r}; train them with `chico-hrc "
            f"forecaster train --arch {arch} ...` and pass forecaster=forecaster.load(PATH)")
    if info.kind == "gated":
        from forecaster.gated import SensorGated

        return SensorGated(resolve(info.exact), forecaster.load(weights), name=info.name)
    return forecaster.load(weights)
