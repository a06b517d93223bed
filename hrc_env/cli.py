"""The ``chico-hrc`` command line.

Commands are grouped (``data``, ``bench``, ``eval``, ``train``, ``forecaster``) plus ``demo``.
Each package contributes its commands through a ``register(groups)`` function in its own
``cli`` module, so this file only builds the tree: the commands are thin wrappers over
functions that the tests call too. Heavy imports (torch, SB3) happen inside the commands.
"""

from __future__ import annotations

import argparse
import sys
from importlib import import_module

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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from forecaster.errors import ForecasterError
    from hrc_env.errors import HRCError

    try:
        result = args.func(args)
    except (HRCError, ForecasterError) as exc:  # bad input: one clear line, no traceback
        print(f"chico-hrc: error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
