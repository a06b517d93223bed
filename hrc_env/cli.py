"""The ``chico-hrc`` command line.

Commands are grouped (``data``, ``bench``, ``eval``, ``train``, ``forecaster``) plus ``demo``.
Each package contributes its commands through a ``register(groups)`` function in its own
``cli`` module, so this file only builds the tree: the commands are thin wrappers over
functions that the tests call too. Heavy imports (torch, SB3) happen inside the commands.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from importlib import import_module
from pathlib import Path

#: Modules that add commands; each has ``register(groups: dict[str, argparse._SubParsersAction])``.
COMMAND_MODULES = (
    "hrc_env.commands",
    "hrc_env.motion.cli",
    "hrc_env.safety.cli",
    "forecaster.cli",
    "forecaster.calibration_cli",
    "agents.cli",
)

GROUPS = {
    "data": "inspect and validate operator motion data",
    "bench": "speed benchmarks (print JSON lines)",
    "eval": "evaluations: collision detection, safety-vs-throughput curves",
    "train": "train control policies",
    "forecaster": "train and evaluate the pose forecaster",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chico-hrc",
        description="Collision-aware cobot control beside a forecast human operator (CHICO).",
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups: dict[str, argparse._SubParsersAction] = {"": top}
    for name, help_text in GROUPS.items():
        group_parser = top.add_parser(name, help=help_text, description=help_text)
        groups[name] = group_parser.add_subparsers(dest="subcommand", metavar="SUBCOMMAND",
                                                   required=True)
    for module in COMMAND_MODULES:
        import_module(module).register(groups)
    return parser


def output_dir(path: str, option: str = "--out") -> Path:
    """The folder ``path``, created if needed and checked writable with a probe file, so a
    command fails in its first second rather than after minutes of simulation or training.

    Raises:
        ConfigError: ``path`` is an existing file, cannot be created, or cannot be written.
    """
    from hrc_env.errors import ConfigError

    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{option} {path!r} is an existing file; it must name a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder, prefix=".chico-hrc-probe-"):
            pass
    except OSError as exc:
        raise ConfigError(f"{option} {path!r} is not a writable folder "
                          f"({exc.strerror or exc})") from None
    return folder


def _os_message(exc: OSError) -> str:
    """``"PATH: reason"`` for an OSError, one line."""
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc) or type(exc).__name__


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at devnull so the interpreter's final flush does not
    fail again (the recipe of Python's ``signal`` documentation)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout without a file descriptor
        pass


def main(argv: list[str] | None = None) -> int:
    """Run one command. Exit status: 0 done, 1 an OS error (unreadable file, full disk, closed
    pipe), 2 bad input; either way the reason is one line on stderr, never a traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from forecaster.errors import ForecasterError
    from hrc_env.errors import HRCError

    try:
        result = args.func(args)
        sys.stdout.flush()  # a closed pipe (``| head``) surfaces here, not at exit
    except BrokenPipeError:
        _quiet_stdout()
        return 1
    except (HRCError, ForecasterError) as exc:  # bad input: one clear line, no traceback
        print(f"chico-hrc: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"chico-hrc: error: {_os_message(exc)}", file=sys.stderr)
        return 1
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
