"""Opening the MAVLink link: every bad ``--connect`` is a clear AutopilotError naming the
string and why (never a traceback), and a UDP port another listener holds is refused."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from perch.autopilot.base import AutopilotError
from perch.autopilot.link import (
    BadConnectionString,
    ConnectionFailed,
    PortInUse,
    check_udp_port_free,
    udp_port_owner,
)
from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig, mavutil
from perch.cli import main as cli_main

QUICK = MavlinkConfig(connect_timeout_s=0.5)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(("url", "why"), [
    ("/dev/ttyS99:57600", "does not exist"),
    ("COM3", "Windows serial port"),
    ("/dev/null:57600", "cannot open the serial port"),
    ("udp:256.1.1.1:14550", "not a valid IPv4 address"),
])
def test_bad_connect_strings_name_the_url_and_why(url: str, why: str) -> None:
    if url == "COM3" and os.name == "nt":  # pragma: no cover - a real port name there
        pytest.skip("COM3 is a real port name on Windows")
    with pytest.raises(AutopilotError, match=why) as exc:
        MavlinkAutopilot(url, QUICK)
    assert url.split(":")[0] in str(exc.value) or url in str(exc.value)


def test_refused_tcp_says_so_quickly() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))  # bound, never listening: connecting is refused
        port = s.getsockname()[1]
        with pytest.raises(ConnectionFailed, match=rf"tcp:127.0.0.1:{port}: connection refused"):
            MavlinkAutopilot(f"tcp:127.0.0.1:{port}", QUICK)


def test_a_bad_address_is_also_a_value_error() -> None:
    with pytest.raises(ValueError, match=r"256\.1\.1\.1"):
        MavlinkAutopilot("udpout:256.1.1.1:14550", QUICK)
    assert issubclass(BadConnectionString, AutopilotError)


def test_a_second_listener_on_the_same_udp_port_is_refused_naming_port_and_process() -> None:
    port = free_udp_port()
    first = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")  # as another perch opens it
    try:
        with pytest.raises(PortInUse, match=rf"UDP port {port} is already in use") as exc:
            MavlinkAutopilot(f"udpin:127.0.0.1:{port}", QUICK)
        assert exc.value.port == port
        assert exc.value.owner.startswith(f"pid {os.getpid()}")  # this test holds it
        assert f"pid {os.getpid()}" in str(exc.value)
    finally:
        first.close()
    check_udp_port_free("udpin", "127.0.0.1", port)  # free again: no error


def test_port_owner_is_empty_when_it_cannot_be_told(tmp_path: Path) -> None:
    assert udp_port_owner(free_udp_port(), proc=tmp_path) == ""


@pytest.mark.parametrize("url", ["/dev/ttyS99:57600", "udp:256.1.1.1:14550"])
def test_fly_exits_2_with_one_line(url: str, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    images = tmp_path / "frames"
    images.mkdir()
    import cv2
    import numpy as np
    cv2.imwrite(str(images / "000000.png"), np.zeros((480, 848, 3), np.uint8))
    code = cli_main(["fly", "--connect", url, "--camera", str(images), "--no-log",
                     "--no-ground-station", "--connect-timeout", "0.5"])
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and url in lines[0] and "Traceback" not in err
