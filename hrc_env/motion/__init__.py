"""Operator motion: the :class:`Motion` type and the spec-string registry of its sources.

``load(spec)`` turns a spec into a Motion::

    load("procedural:hammer:3")                 # embedded generator, action and seed
    load("chico:/data/chico/S02/hammer")        # CHICO pickle (safe loader), mm -> m
    load("bvh:/data/cmu/62_07.bvh")             # CMU-style BVH, placed at the workbench
    load("vicon:/data/hra/CollaborativeHammering/0.csv")   # Vicon Tracker CSV export

Each source module registers itself with :func:`register_source`.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module

from hrc_env.errors import MotionError, choices
from hrc_env.motion.base import CHICO_FPS, Motion

__all__ = ["Motion", "CHICO_FPS", "load", "register_source", "sources"]

Loader = Callable[[str], Motion]
_LOADERS: dict[str, Loader] = {}
# Source name -> module that registers it when imported (keeps `import hrc_env` light).
_SOURCE_MODULES = {
    "procedural": "hrc_env.motion.procedural",
    "chico": "hrc_env.motion.chico",
    "bvh": "hrc_env.motion.bvh",
    "vicon": "hrc_env.motion.vicon",
}


def register_source(name: str, loader: Loader) -> None:
    """Make ``load(f"{name}:{argument}")`` call ``loader(argument)``."""
    _LOADERS[name] = loader


def sources() -> tuple[str, ...]:
    """Names of every known source."""
    return tuple(sorted(set(_SOURCE_MODULES) | set(_LOADERS)))


def load(spec: "str | Motion") -> Motion:
    """Load one operator motion from a spec string (``"source:argument"``) or pass a Motion."""
    if isinstance(spec, Motion):
        return spec
    if not isinstance(spec, str):
        raise MotionError(f"a motion spec must be a string or a Motion, got {type(spec).__name__}")
    name, sep, argument = spec.partition(":")
    if not sep:
        raise MotionError(
            f"motion spec {spec!r} has no source prefix; write 'SOURCE:ARGUMENT' with SOURCE one "
            f"of {choices(sources())}"
        )
    if name not in _LOADERS and name in _SOURCE_MODULES:
        import_module(_SOURCE_MODULES[name])
    if name not in _LOADERS:
        raise MotionError(f"unknown motion source {name!r} in {spec!r}; valid: {choices(sources())}")
    motion = _LOADERS[name](argument)
    return motion
