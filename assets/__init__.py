"""Data files shipped with chico-hrc (installed as ``hrc_env.assets``).

Holds the trained SeS-GCN student checkpoint used by ``forecaster.load_pretrained()``.
Locate files with :func:`hrc_env.assets.path`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def path(name: str) -> Path:
    """Absolute path of the shipped asset ``name`` (which may not exist yet)."""
    return Path(str(resources.files(__name__).joinpath(name)))
