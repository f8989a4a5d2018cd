"""The ``perch`` command line: one subcommand per user job.

Each subcommand lives in ``perch/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a
callable taking the parsed arguments and returning the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from perch import __version__
from perch.errors import PerchError

__all__ = ["COMMANDS", "PerchParser", "build_parser", "main", "one_line", "port"]

#: Subcommand modules under perch.commands, in the order ``perch --help`` lists them.
COMMANDS = ("sim", "fly", "pattern", "estimate", "profile", "replay", "campaign", "experiment",
            "bench")


def port(text: str) -> int:
    """An argparse ``type`` for a TCP/UDP port: an integer 1..65535 (a bad one is a usage
    error, exit status 2, naming the value, instead of an OverflowError when binding)."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} is outside 1..65535")
    return value


class PerchParser(argparse.ArgumentParser):
    """perch's parser (and, through ``add_subparsers``, every subcommand's): it knows the
    shared argument types by name, so a subcommand can say ``type="port"`` without
    importing this module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register("type", "port", port)


def one_line(exc: BaseException) -> str:
    """An error's message on one line (its lines joined by "; "), for ``perch <cmd>: ...``."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return "; ".join(lines) or type(exc).__name__


def build_parser() -> argparse.ArgumentParser:
    parser = PerchParser(
        prog="perch",
        description="Follow a moving ground robot with a multirotor and land on it, "
                    "from a downward camera and an ArUco marker pattern.",
    )
    parser.add_argument("--version", action="version", version=f"perch {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"perch.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"perch.commands.{name}":
                continue  # not built yet
            raise
        module.register(subparsers)
    return parser


def _warning_line(command: str, default: Any) -> Any:
    """A ``warnings.formatwarning`` that prints perch's own warnings (a scenario's, a
    pattern's) as one line naming the command, without Python's source line."""
    def formatwarning(message: Warning | str, category: type[Warning], filename: str,
                      lineno: int, line: str | None = None) -> str:
        if category.__module__.split(".")[0] == "perch":
            return f"perch {command}: warning: {message}\n"
        return str(default(message, category, filename, lineno, line))
    return formatwarning


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    default_format = warnings.formatwarning
    warnings.formatwarning = _warning_line(args.command, default_format)
    try:
        return int(args.func(args))
    except PerchError as exc:
        # the one catch-all for perch's own errors (a command may handle its own first)
        print(f"perch {args.command}: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("perch: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (e.g. `perch ... | head`): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    finally:
        warnings.formatwarning = default_format


if __name__ == "__main__":
    sys.exit(main())
