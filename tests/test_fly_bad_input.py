"""``perch fly`` (and the shared CLI argument types) with bad input: every error a user can
cause exits with status 2 and a one-line reason naming the file, field or value; nothing is
replaced, leaked or silently ignored."""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import pytest

from perch.cli import main as cli_main
from perch.cli import port
from perch.commands import fly
from perch.flight.onboard import CommandsFileError, load_commands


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


# --------------------------------------------------------------------------- files

FLY = ["fly", "--connect", "udpout:127.0.0.1:9", "--camera", "/nonexistent/camera.avi",
       "--no-ground-station"]


def _refused(argv: list[str], capfd: pytest.CaptureFixture[str],
             everything: list[str] | None = None) -> str:
    """Run ``perch`` with ``argv``; it must refuse with exit status 2 and a one-line reason
    (no traceback); returns that line (and appends all it wrote to ``everything``)."""
    rc = cli_main(argv)
    out, err = capfd.readouterr()
    assert rc == 2, out + err
    lines = [line for line in err.splitlines() if line.startswith("perch fly: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    if everything is not None:
        everything.append(out + err)
    return lines[0]


def test_an_existing_log_is_never_replaced_without_overwrite(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "yesterday.mcap"
    log.write_bytes(b"an earlier flight")
    line = _refused([*FLY, "--log", str(log)], capfd)
    assert str(log) in line and "exists" in line and "--overwrite" in line
    assert log.read_bytes() == b"an earlier flight"
    # With --overwrite it goes on (here to the camera, which is missing).
    line = _refused([*FLY, "--log", str(log), "--overwrite"], capfd)
    assert "camera '/nonexistent/camera.avi'" in line


@pytest.mark.parametrize("name", ["notes.txt", "flight.mcap.bak", "flight"])
def test_a_log_that_is_not_an_mcap_file_is_refused_and_left_alone(
        tmp_path: Path, name: str, capfd: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / name
    path.write_text("my notes")
    line = _refused([*FLY, "--log", str(path), "--overwrite"], capfd)
    assert str(path) in line and ".mcap" in line
    assert path.read_text() == "my notes"


def test_log_options_that_contradict_each_other_are_refused(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli_main([*FLY, "--log", str(tmp_path / "f.mcap"), "--no-log"])
    assert exit_.value.code == 2 and "not allowed with argument" in capfd.readouterr().err
    line = _refused([*FLY, "--no-log", "--overwrite"], capfd)
    assert "--overwrite" in line and "--no-log" in line


@pytest.mark.parametrize("flag, name", [("--commands", "commands.yaml"),
                                        ("--mission", "mission.yaml"),
                                        ("--control", "control.toml"),
                                        ("--pattern", "pattern.yaml"),
                                        ("--calibration", "camera.yaml")])
def test_a_file_that_is_not_utf8_is_refused_naming_it(
        tmp_path: Path, flag: str, name: str, capfd: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / name
    path.write_bytes(b"\xff\xfe\x00 not text \x81")
    line = _refused([*FLY, "--no-log", flag, str(path)], capfd)
    assert str(path) in line and ("UTF-8" in line or "text" in line), line


def test_a_commands_file_the_controller_would_refuse_is_refused_at_load(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """A take-off to 300 m is refused when the file is read (exit 2, naming the entry),
    not minutes later in flight; so is a file of more entries than a mission has."""
    high = tmp_path / "high.yaml"
    high.write_text("- {at_s: 0.5, command: {type: takeoff, height_m: 300}}\n")
    line = _refused([*FLY, "--no-log", "--commands", str(high)], capfd)
    assert str(high) in line and "entry 0" in line and "300" in line, line
    from perch.mission.commands import MAX_SCHEDULED_COMMANDS

    many = tmp_path / "many.json"
    many.write_text("[" + ",".join(['{"at_s": 1, "command": "land"}']
                                   * (MAX_SCHEDULED_COMMANDS + 1)) + "]")
    line = _refused([*FLY, "--no-log", "--commands", str(many)], capfd)
    assert str(many) in line and "entries" in line, line


XML = """<?xml version="1.0"?>
<opencv_storage>
<image_width>848</image_width><image_height>480</image_height>
<camera_matrix type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt>
  <data>{k}</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix"><rows>1</rows><cols>5</cols><dt>d</dt>
  <data>{d}</data></distortion_coefficients>
</opencv_storage>
"""


@pytest.mark.parametrize("k, d", [("600 0 424 0 600 240 0 0", "0 0 0 0 0"),  # 8 of 9
                                  ("600 0 424 0 600 240 0 0 1", "0 0 zero 0 0"),
                                  ("600 0 424 0 600 240 0 0 1 5", "0 0 0 0 0")])
def test_a_calibration_xml_with_wrong_or_non_numeric_data_is_refused_naming_it(
        tmp_path: Path, k: str, d: str, capfd: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "camera.xml"
    path.write_text(XML.format(k=k, d=d))
    line = _refused([*FLY, "--no-log", "--calibration", str(path)], capfd)
    assert str(path) in line


def test_the_camera_password_is_never_printed(capfd: pytest.CaptureFixture[str]) -> None:
    for url in ("rtsp://admin:secret@127.0.0.1:9/stream",
                "http://pilot:secret@127.0.0.1:9/video.mjpg"):
        everything: list[str] = []  # all the process wrote to fds 1 and 2, FFmpeg's too
        line = _refused(["fly", "--connect", "udpout:127.0.0.1:9", "--camera", url,
                         "--no-ground-station", "--no-log"], capfd, everything)
        assert ":***@127.0.0.1:9" in line and "cannot open" in line
        assert "secret" not in everything[0]


def test_the_commands_loader_names_a_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_bytes(b"- {at_s: 1, command: land}\n# \xe9t\xe9\n")
    with pytest.raises(CommandsFileError,
                       match=r"c\.yaml: not UTF-8 text \(byte 0xe9 at offset 29"):
        load_commands(path)


def test_a_flight_ended_by_a_failure_exits_1_and_says_why(
        capsys: pytest.CaptureFixture[str]) -> None:
    ended = SimpleNamespace(frames_skipped={"corrupt frame": 3}, unsent=(), failure=None)
    assert fly._warnings(ended, None) == 0
    assert "frames not used: 3 corrupt frame" in capsys.readouterr().err
    lost = SimpleNamespace(frames_skipped={}, unsent=(),
                           failure="the camera failed: cam: capture failed: unplugged")
    assert fly._warnings(lost, None) == fly.EXIT_FAILED == 1
    assert ("the flight ended by a failure: the camera failed: cam: capture failed: "
            "unplugged") in capsys.readouterr().err
