"""The overwrite rule (perch.commands.outputs) and SIGTERM as Ctrl-C (perch.commands.interrupt),
and ``perch sim`` under both."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

from perch.cli import main as cli_main
from perch.commands.interrupt import Terminated, exit_status, sigterm_as_interrupt
from perch.commands.outputs import OutputError, prepare_output_files, prepare_output_folder
from perch.logs import TOPICS, FlightLogReader

SHORT = ("name: short\nduration_s: 0.5\nvehicle: {airborne: true, height_m: 1}\n"
         "timeline: [{at_s: 0.1, command: hold}]\n")


# --------------------------------------------------------------------------- the helper


def test_folder_missing_is_created_and_a_foreign_file_is_fine(tmp_path: Path) -> None:
    folder = tmp_path / "a" / "b"
    prepared = prepare_output_folder(folder, ["metrics.json"], overwrite=False)
    assert folder.is_dir() and prepared.removed == () and prepared.others == ()
    (folder / "notes.txt").write_text("mine")
    prepared = prepare_output_folder(folder, ["metrics.json"], overwrite=False)
    assert prepared.others == ("notes.txt",) and prepared.note("perch x") == ""


def test_folder_with_outputs_is_refused_then_cleared_keeping_foreign_files(
        tmp_path: Path) -> None:
    (tmp_path / "scenarios").mkdir()
    for name in ("report.json", "scenarios/seed-1.yaml", "scenarios/seed-2.yaml", "notes.txt"):
        (tmp_path / name).write_text("old")
    names = ["report.json", "summary.md", "scenarios/seed-*.yaml"]
    with pytest.raises(OutputError, match=r"already holds perch's outputs.*report\.json.*"
                                          r"--overwrite"):
        prepare_output_folder(tmp_path, names, overwrite=False)
    assert (tmp_path / "report.json").read_text() == "old"  # refused: nothing touched
    prepared = prepare_output_folder(tmp_path, names, overwrite=True)
    assert sorted(p.name for p in prepared.removed) == ["report.json", "seed-1.yaml",
                                                        "seed-2.yaml"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]  # scenarios/ emptied
    assert "notes.txt" in prepared.note("perch campaign")


def test_a_foreign_file_in_an_output_subfolder_keeps_it(tmp_path: Path) -> None:
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "seed-1.yaml").write_text("old")
    (tmp_path / "scenarios" / "mine.yaml").write_text("mine")
    prepare_output_folder(tmp_path, ["scenarios/seed-*.yaml"], overwrite=True)
    assert [p.name for p in (tmp_path / "scenarios").iterdir()] == ["mine.yaml"]


def test_unusable_folders_are_refused(tmp_path: Path) -> None:
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(OutputError, match=r"--out .*file is a file, not a folder"):
        prepare_output_folder(afile, ["a"], overwrite=True)
    with pytest.raises(OutputError, match=r"cannot create the folder --out .*file/sub"):
        prepare_output_folder(afile / "sub", ["a"], overwrite=True)
    (tmp_path / "run" / "metrics.json").mkdir(parents=True)
    with pytest.raises(OutputError, match=r"metrics\.json is a folder where perch writes"):
        prepare_output_folder(tmp_path / "run", ["metrics.json"], overwrite=True)
    assert (tmp_path / "run" / "metrics.json").is_dir()


def test_output_files(tmp_path: Path) -> None:
    pdf, png = tmp_path / "t.pdf", tmp_path / "t.png"
    prepare_output_files([pdf, png], overwrite=False)
    png.write_text("someone's picture")
    with pytest.raises(OutputError, match=r"t\.png already exist"):
        prepare_output_files([pdf, png], overwrite=False)
    prepare_output_files([pdf, png], overwrite=True)
    assert png.read_text() == "someone's picture"  # the command replaces it, not the check
    with pytest.raises(OutputError, match="is a folder, not a file"):
        prepare_output_files([tmp_path], overwrite=True)
    with pytest.raises(OutputError, match="does not exist"):
        prepare_output_files([tmp_path / "no" / "t.pdf"], overwrite=True)


def test_sigterm_raises_terminated_and_the_handler_is_restored() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as caught, sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # the handler runs at the next bytecode
    assert isinstance(caught.value, KeyboardInterrupt) and exit_status(caught.value) == 143
    assert exit_status(KeyboardInterrupt()) == 130
    assert signal.getsignal(signal.SIGTERM) is before


# --------------------------------------------------------------------------- perch sim


def test_sim_refuses_an_earlier_run_and_overwrite_replaces_all_of_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SHORT)
    out = tmp_path / "run"
    out.mkdir()
    # An earlier run with video and log (seed 0), and a file of the user's.
    for name in ("log.mcap", "camera.mp4", "metrics.json", "log.csv", "figure.png"):
        (out / name).write_text("seed 0")
    (out / "notes.txt").write_text("mine")
    argv = ["sim", "--scenario", str(scenario), "--seed", "1", "--out", str(out), "--no-video",
            "--no-log", "--quiet"]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds perch's outputs" in err and "--overwrite" in err
    assert len(err.strip().splitlines()) == 1
    assert (out / "metrics.json").read_text() == "seed 0"
    assert cli_main([*argv, "--overwrite"]) == 0
    assert "left what perch did not write: notes.txt" in capsys.readouterr().err
    assert not (out / "log.mcap").exists() and not (out / "camera.mp4").exists()
    assert json.loads((out / "metrics.json").read_text())["seed"] == 1
    assert (out / "notes.txt").read_text() == "mine"


def test_sim_default_folder_twice_is_refused_with_a_hint(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SHORT)
    monkeypatch.chdir(tmp_path)
    argv = ["sim", "--scenario", str(scenario), "--no-video", "--no-log", "--quiet"]
    assert cli_main(argv) == 0
    assert (tmp_path / "runs" / "short-0" / "metrics.json").exists()
    capsys.readouterr()
    assert cli_main(argv) == 2
    assert "runs/short-0 already holds" in capsys.readouterr().err


def test_sim_out_that_is_a_file_is_refused(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "x"
    afile.write_text("mine")
    assert cli_main(["sim", "--scenario", "smoke", "--out", str(afile), "--quiet"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert afile.read_text() == "mine"


def test_ground_station_refuses_out_and_overwrite(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--ground-station", "--overwrite"]) == 2
    assert "--ground-station writes no output folder" in capsys.readouterr().err


def test_sim_stopped_by_sigterm_finishes_its_log_and_video(tmp_path: Path) -> None:
    scenario = tmp_path / "hover.yaml"
    scenario.write_text("name: hover\nduration_s: 120\nvehicle: {airborne: true, height_m: 1.2}\n"
                        "timeline: [{at_s: 0.1, command: hold}]\n")
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "perch", "sim", "--scenario", str(scenario), "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 30.0
        while not (out / "camera.mp4").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)  # a few frames more
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM" in err
    status = json.loads((out / "interrupted.json").read_text())
    assert status["interrupted_by"] == "SIGTERM" and status["complete"] is False
    assert status["files"] == ["camera.mp4", "log.mcap"]
    assert not (out / "metrics.json").exists()
    with FlightLogReader(out / "log.mcap") as log:  # finished: no recover=True needed
        frames = list(log.values(TOPICS["image"]))
        events = [e.text for e in log.values(TOPICS["events"])]
    assert len(frames) > 0
    assert events[-1] == "perch: interrupted by SIGTERM: the run did not end"
    video = cv2.VideoCapture(str(out / "camera.mp4"))
    try:
        assert video.isOpened()
        ok, image = video.read()
        assert ok and image is not None and image.size > 0
    finally:
        video.release()
