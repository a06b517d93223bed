"""Refusing what is not a regular file, from ``stat`` alone, before anything opens it.

Reading a named pipe blocks until some writer appears and a device may never end, so every
loader that takes a user's path checks it here first (the forecaster package, which does not
import ``hrc_env``, has its own check in ``forecaster.checkpoint``).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from hrc_env.errors import HRCError


def file_kind(mode: int) -> str:
    """What a non-regular ``st_mode`` is, for messages."""
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a folder" if stat.S_ISDIR(mode) else "not a regular file"


def regular_file(path: str | os.PathLike, what: str, error: type[HRCError] = HRCError,
                 missing: str | None = None) -> Path:
    """``path`` as a Path if it names a regular file (links followed); else ``error`` naming
    ``what`` and the path (``missing``: the message for a path that does not exist)."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise error(missing or f"{what} {str(p)!r} does not exist") from None
    except OSError as exc:
        raise error(f"cannot read {what} {str(p)!r}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise error(f"{what} {str(p)!r} is {file_kind(mode)}, not a regular file; refusing to "
                    "read it")
    return p
