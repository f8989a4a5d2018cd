"""Every ``perch <command> --help`` reads as written: argparse %-formats argument help
(where ``%%`` is a literal %) but prints a description or epilog as given, so a ``%%``
there would show doubled."""

from __future__ import annotations

import argparse

import pytest

from perch.cli import build_parser, main


def _subcommands() -> list[str]:
    parser = build_parser()
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert actions, "perch has no subcommands"
    return sorted(actions[0].choices)


@pytest.mark.parametrize("argv", [[]] + [[name] for name in _subcommands()],
                         ids=lambda argv: " ".join(argv) or "perch")
def test_help_shows_no_doubled_percent(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "usage: perch" in out
    assert "%%" not in out


@pytest.mark.parametrize(("command", "text"), [("pattern", "Print at 100 % and check"),
                                               ("campaign", "Wilson 95 % interval")])
def test_help_percent_signs_print_single(capsys, command, text):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    # argparse wraps the description: compare with the whitespace folded
    assert text in " ".join(capsys.readouterr().out.split())
