"""Commands this package adds to ``chico-hrc`` (see ``hrc_env/cli.py``)."""

from __future__ import annotations


def register(groups) -> None:
    """Add this package's commands to the ``chico-hrc`` parser groups."""
