"""Every ``chico-hrc`` subcommand's ``--help`` reads well: each option described, its default
stated once and truly, no ``%%`` escapes or ``None`` shown, nothing outside the repository named."""

from __future__ import annotations

import argparse
import re

import pytest

from hrc_env.cli import build_parser, main

NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")
OUTSIDE = ("../", "shared/", "FACTS.md", "/work/", "seed/paper")


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, path + (name,))


COMMANDS = dict(_commands(build_parser()))


def _options(parser):
    return [a for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


def _states_default(help_text: str, default) -> bool:
    """Whether ``help_text`` names ``default`` (numbers compared as numbers)."""
    if isinstance(default, bool) or default is None or isinstance(default, (list, tuple)):
        return True  # flags, "not given" and list defaults are described in words
    if isinstance(default, (int, float)):
        return any(float(n) == float(default) for n in NUMBER.findall(help_text))
    return str(default) in help_text


def test_every_subcommand_is_walked():
    names = {" ".join(p) for p in COMMANDS}
    assert {"demo", "data inspect", "bench env", "bench detector", "bench forecaster",
            "eval collisions", "eval curves", "train ppo", "forecaster train",
            "forecaster eval"} <= names


@pytest.mark.parametrize("path", sorted(COMMANDS), ids=lambda p: " ".join(p) or "chico-hrc")
def test_help_text(path, capsys):
    parser = COMMANDS[path]
    with pytest.raises(SystemExit) as exit_info:
        main([*path, "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: chico-hrc")
    assert "%%" not in text and "%(" not in text
    assert not re.search(r"\bNone\b", text), text
    for marker in OUTSIDE:
        assert marker not in text, f"{marker!r} in the help of {' '.join(path)}"
    formatter = parser._get_formatter()
    for action in _options(parser):
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help != argparse.SUPPRESS, f"{name} is not described"
        expanded = formatter._expand_help(action)
        assert len(re.findall(r"\bdefault\b", expanded)) <= 1, f"{name}: {expanded!r}"
        assert _states_default(expanded, action.default), f"{name}: {expanded!r}"
