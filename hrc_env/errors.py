"""The package's exception hierarchy: one root, one subclass per kind of problem.

Every error raised on bad input is an :class:`HRCError`; messages name what was wrong and,
where there is a fixed set of choices, list the valid ones.
"""

from __future__ import annotations


class HRCError(Exception):
    """Root of every error raised by chico-hrc."""


class MotionError(HRCError, ValueError):
    """A motion file, spec string or array is missing, malformed or out of range."""


class ConfigError(HRCError, ValueError):
    """A configuration value or keyword argument is invalid."""


class PlannerError(HRCError, RuntimeError):
    """The trajectory generator rejected an input (the env turns this into a safe stop)."""


class ActionError(HRCError, ValueError):
    """An env action is not one real number (a string, a complex number, an object, a wrong
    shape); NaN is not an error: it stops the robot and is flagged in ``info``."""


class ForecastError(HRCError, ValueError):
    """A forecaster returned output of the wrong shape or with non-finite values."""


class RenderError(HRCError, RuntimeError):
    """No OpenGL backend can render (headless, without a working EGL or OSMesa)."""


def choices(options) -> str:
    """Format a collection of valid options for an error message."""
    return ", ".join(repr(o) for o in sorted(options))
