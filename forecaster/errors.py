"""The forecaster's own error type (the model code does not import ``hrc_env``)."""

from __future__ import annotations


class ForecasterError(ValueError):
    """Bad input to a forecaster: wrong shape, non-finite values, unknown name, bad checkpoint."""


def choices(options) -> str:
    """Format a collection of valid options for an error message."""
    return ", ".join(repr(o) for o in sorted(options))
