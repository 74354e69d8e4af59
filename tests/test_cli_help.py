"""A CLI that explains itself (issue 13): every option of every subcommand has help text with its default.

The parser is walked, not listed by hand, so a subcommand or option added later is held to the
same rule: ``smcgen --help`` names every command and the exit codes; ``smcgen COMMAND --help``
shows every option with its help text (the default in it, for options), and the exit codes.
"""

from __future__ import annotations

import argparse
import re

import pytest

from smcgen import __version__
from smcgen.cli import _parser, main


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _help_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _squash(text: str) -> str:
    return re.sub(r"\s+", "", text)


SUBCOMMANDS = sorted(_subparsers(_parser()))


def test_top_level_help_lists_commands_exit_codes_and_version(capsys):
    out = _help_of([], capsys)
    for name in _subparsers(_parser()):
        assert name in out
    choices = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    for ch in choices._choices_actions:
        assert ch.help and _squash(ch.help) in _squash(out), ch.dest
    for code in ("0 done", "1 a verification", "2 invalid spec", "3 the simulation", "4 an I/O", "70 a bug"):
        assert _squash(code) in _squash(out)
    assert "--version" in out
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"smcgen {__version__}"


def test_there_are_subcommands():
    assert {"generate", "verify", "simulate", "plot", "paper", "sweep", "export"} <= set(SUBCOMMANDS)


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_option_has_help_and_its_default(command, capsys):
    sub = _subparsers(_parser())[command]
    out = _help_of([command], capsys)
    formatter = sub._get_formatter()
    assert sub.description, f"smcgen {command}: no description"
    assert _squash("exit status: 0 done") in _squash(out), f"smcgen {command} --help: no exit codes"
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        name = "/".join(action.option_strings) or action.metavar or action.dest
        assert action.help and action.help != argparse.SUPPRESS, f"smcgen {command} {name}: no help text"
        text = formatter._expand_help(action)
        assert _squash(text) in _squash(out), f"smcgen {command} {name}: help text not shown"
        for opt in action.option_strings:
            assert opt in out
        if action.option_strings:  # an option says what happens without it
            assert "default" in text, f"smcgen {command} {name}: the help does not give the default"
            if action.default not in (None, False, [], argparse.SUPPRESS):
                shown = re.search(r"default: ([^),;]+)", text)
                assert shown, (command, name, text)
                if isinstance(action.default, (int, float)):
                    assert float(shown.group(1).split()[0]) == action.default, (command, name, text)
                else:
                    assert shown.group(1).startswith(str(action.default)), (command, name, text)


def test_the_command_runs_one_blas_thread_unless_told_otherwise():
    """smcgen.cli sets OPENBLAS_NUM_THREADS=1 before NumPy is imported, and keeps a value the user set."""
    import os
    import subprocess
    import sys

    code = "import smcgen.cli, os, numpy; print(os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OPENBLAS_NUM_THREADS": "3"}, capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == "3"
