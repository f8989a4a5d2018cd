"""``perch fly`` (and the shared CLI argument types) with bad input: every error a user can
cause exits with status 2 and a one-line reason naming the file, field or value; nothing is
replaced, leaked or silently ignored."""

from __future__ import annotations

import argparse

import pytest

from perch.cli import main as cli_main
from perch.cli import port


@pytest.mark.parametrize("text, value", [("1", 1), ("8765", 8765), ("65535", 65535)])
def test_port_type_takes_1_to_65535(text: str, value: int) -> None:
    assert port(text) == value


@pytest.mark.parametrize("text", ["0", "65536", "70000", "-1", "http", "80.5", "0x50", ""])
def test_port_type_refuses_anything_else_naming_it(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as error:
        port(text)
    message = str(error.value)
    assert repr(text) in message or f"port {text} is outside" in message


@pytest.mark.parametrize("argv", [
    ["fly", "--connect", "udpout:127.0.0.1:9", "--camera", "0", "--gs-port", "70000"],
    ["sim", "--ground-station", "--port", "70000"],
])
def test_out_of_range_ports_are_a_usage_error_not_an_overflow(
        argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli_main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "port 70000 is outside 1..65535" in err and "Traceback" not in err
