"""The run's video and flight log written by a worker process (perch.sim.output_worker):
the same bytes as written in process, errors that surface naming the file, Ctrl-C and a
dead run that still leave finished files."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.logs import TOPICS, FlightLogError, FlightLogReader, FlightLogWriter
from perch.messages import Attitude, RelativePose
from perch.pattern import PAPER_PATTERN
from perch.sim.output_worker import OutputWorker, RemoteFlightLogWriter
from perch.sim.outputs import CameraVideo
from perch.sim.results import FrameRecord
from perch.sim.video import VideoError

CAMERA = CameraModel.paper_default()


def _images(n: int, shape: tuple[int, int] = (120, 160)) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


def _log_calls(writer: Any) -> None:
    """The same calls a flight makes: frames at 14 Hz (the log keeps 3.5 a second),
    attitude, truth, events."""
    for k, image in enumerate(_images(12)):
        t = k / 14.0
        writer.write_frame(t, image)
        writer.write_attitude(Attitude(t, 0.01 * k, -0.02 * k))
        writer.write_truth(t, {"uav_in_pattern": {"x": 0.1 * k, "y": 0.0, "z": 1.5, "yaw": 0.0}})
        writer.write_event(t, f"sim: step {k}")


def _options() -> dict[str, Any]:
    return {"camera": CAMERA, "pattern": PAPER_PATTERN, "clock": "sim", "jpeg_quality": 60,
            "image_rate_hz": 3.5, "metadata": {"scenario": "t", "seed": "0"}}


def test_the_worker_writes_the_log_byte_for_byte_as_in_process(tmp_path: Path) -> None:
    here = FlightLogWriter(tmp_path / "here.mcap", **_options())
    _log_calls(here)
    here.close()
    with OutputWorker() as worker:
        remote = worker.flight_log_writer(tmp_path / "there.mcap", **_options())
        _log_calls(remote)
        remote.close()
        assert remote.frames_left_out == here.frames_left_out == 9  # 3 of 12 kept
    assert (tmp_path / "there.mcap").read_bytes() == (tmp_path / "here.mcap").read_bytes()


def _records(n: int, shape: tuple[int, int] = (120, 160)) -> list[FrameRecord]:
    truth = RelativePose(0.0, 0.0, 1.5, 0.0)
    return [FrameRecord(k / 14.0, k / 14.0 + 0.07, image, None, None, truth, "follow", CAMERA)
            for k, image in enumerate(_images(n, shape))]


def test_the_worker_writes_the_video_byte_for_byte_as_in_process(tmp_path: Path) -> None:
    here = CameraVideo(tmp_path / "here.mp4", every=2)
    for record in _records(7):
        here(record)
    assert here.close(end_s=0.6) == tmp_path / "here.mp4"
    with OutputWorker() as worker:
        remote = worker.camera_video(tmp_path / "there.mp4", every=2)
        for record in _records(7):
            remote(record)
        assert remote.close(end_s=0.6) == tmp_path / "there.mp4"
        assert remote.frames_written == here.frames_written == 4
    assert (tmp_path / "there.mp4").read_bytes() == (tmp_path / "here.mp4").read_bytes()


def _wait_for_error(worker: OutputWorker, name: str) -> None:
    deadline = time.monotonic() + 30.0
    while worker.error(name) is None:
        assert time.monotonic() < deadline, f"no error of the {name} came back"
        time.sleep(0.01)


def test_a_video_the_worker_cannot_write_raises_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "camera.mp4"
    with OutputWorker() as worker:
        video = worker.camera_video(path, every=1)
        video(_records(1)[0])
        video(_records(2, (100, 160))[1])  # another size: the worker's encoder refuses it
        _wait_for_error(worker, "video")
        with pytest.raises(VideoError, match=r"camera\.mp4: frame of 80x50 px in a video of "
                                             r"80x60 px"):
            video(_records(1)[0])
        with pytest.raises(VideoError, match=r"camera\.mp4"):
            video.close()


def test_a_killed_worker_is_an_error_of_the_log_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    with OutputWorker() as worker:
        log = worker.flight_log_writer(path, **_options())
        assert worker.pid is not None
        os.kill(worker.pid, signal.SIGKILL)
        _wait_for_error(worker, "log")
        with pytest.raises(FlightLogError, match=r"log\.mcap: the output worker \(pid \d+\) "
                                                 r"stopped \(exit code -9\)"):
            log.write_frame(0.0, _images(1)[0])  # an image goes at once: checked then
        with pytest.raises(FlightLogError, match=r"log\.mcap"):
            log.close()


def test_bad_log_options_and_an_uncreatable_log_are_refused_at_once(tmp_path: Path) -> None:
    with OutputWorker() as worker:
        with pytest.raises(FlightLogError, match=r"jpeg_quality must be an integer 1\.\.100, "
                                                 r"got 0"):
            RemoteFlightLogWriter(worker, tmp_path / "a.mcap", jpeg_quality=0)
        with pytest.raises(FlightLogError, match=r"nowhere/a\.mcap: cannot create the log"):
            worker.flight_log_writer(tmp_path / "nowhere" / "a.mcap")
        with pytest.raises(ValueError, match="every must be an integer >= 1, got 0"):
            worker.camera_video(tmp_path / "v.mp4", every=0)


def test_perch_sim_exits_2_naming_the_log_when_the_worker_fails_to_write_it(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    original = RemoteFlightLogWriter.write_truth

    def nan_truth(self: RemoteFlightLogWriter, t_s: float, values: Any) -> None:
        original(self, t_s, {"uav_in_pattern": {"x": math.nan}})  # the worker refuses NaN

    monkeypatch.setattr(RemoteFlightLogWriter, "write_truth", nan_truth)
    out = tmp_path / "run"
    status = cli_main(["sim", "--scenario", "smoke", "--out", str(out), "--quiet",
                       "--no-video"])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = [line for line in err.splitlines() if "incomplete" in line]
    assert len(lines) == 1
    assert lines[0].startswith(f"perch sim: the flight log is incomplete: {out / 'log.mcap'}: "
                               f"/sim/truth: not JSON-serializable finite values")
    assert (out / "metrics.json").exists()  # the run itself went on and was written


_RUN_THEN_DIE = textwrap.dedent("""
    import os, signal, sys, time
    import numpy as np
    from perch.sim.output_worker import OutputWorker
    from perch.camera import CameraModel
    from perch.messages import RelativePose
    from perch.sim.results import FrameRecord
    worker = OutputWorker()
    log = worker.flight_log_writer(sys.argv[1], image_rate_hz=None, clock="sim")
    video = worker.camera_video(sys.argv[2], every=1)
    camera = CameraModel.paper_default()
    for k in range(5):
        image = np.full((60, 80), 40 * k, np.uint8)
        log.write_frame(k * 0.1, image)
        log.write_event(k * 0.1, f"frame {k}")
        video(FrameRecord(k * 0.1, k * 0.1, image, None, None, RelativePose(0, 0, 1, 0),
                          "hold", camera))
    worker.flush()
    while not worker._queue.empty():  # sent (the pipe holds it): then die
        time.sleep(0.01)
    time.sleep(0.3)
    print(worker.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_the_worker_finishes_the_log_and_the_video_when_the_run_dies(tmp_path: Path) -> None:
    path, video = tmp_path / "log.mcap", tmp_path / "camera.mp4"
    proc = subprocess.run([sys.executable, "-c", _RUN_THEN_DIE, str(path), str(video)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    pid = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 20.0
    while _alive(pid):
        assert time.monotonic() < deadline, "the worker did not end"
        time.sleep(0.05)
    with FlightLogReader(path) as log:  # finished: no recover=True needed
        assert len(list(log.values(TOPICS["image"]))) == 5
        assert [e.text for e in log.values(TOPICS["events"])][-1] == "frame 4"
    import av

    with av.open(str(video)) as container:  # finished too: its index written
        assert sum(1 for _ in container.decode(video=0)) == 5


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (its parent is gone: init reaps it soon) counts as ended
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_process_group_finishes_the_log_and_the_video(
        tmp_path: Path, signum: signal.Signals) -> None:
    # SIGINT: a terminal's Ctrl-C; SIGTERM to the group: GNU timeout, systemd's stop.
    scenario = tmp_path / "hover.yaml"
    scenario.write_text("name: hover\nduration_s: 120\nvehicle: {airborne: true, height_m: 1.2}\n"
                        "timeline: [{at_s: 0.1, command: hold}]\n")
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "perch", "sim", "--scenario", str(scenario), "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 60.0
        while not (out / "camera.mp4").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)  # a few frames more
        os.killpg(proc.pid, signum)  # the whole group: the worker gets it too
        _, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + int(signum), err
    assert f"interrupted by {name}" in err and "Traceback" not in err
    status = json.loads((out / "interrupted.json").read_text())
    assert status["files"] == ["camera.mp4", "log.mcap"]
    with FlightLogReader(out / "log.mcap") as log:  # finished: no recover=True needed
        events = [e.text for e in log.values(TOPICS["events"])]
    assert events[-1] == f"perch: interrupted by {name}: the run did not end"
    import av

    with av.open(str(out / "camera.mp4")) as container:
        assert sum(1 for _ in container.decode(video=0)) > 0


def test_a_script_without_a_main_guard_starts_the_worker(tmp_path: Path) -> None:
    # The worker is a new Python running perch.sim.output_worker.serve_main: the caller's
    # script is not imported again (multiprocessing's spawn would, and fail, without an
    # ``if __name__ == "__main__"`` guard).
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent("""
        import sys
        import numpy as np
        from perch.sim.output_worker import OutputWorker
        with OutputWorker() as worker:
            log = worker.flight_log_writer(sys.argv[1], clock="sim")
            log.write_frame(0.0, np.zeros((60, 80), np.uint8))
            log.close()
        print("done")
    """))
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "log.mcap")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.split() == ["done"], proc.stderr
    with FlightLogReader(tmp_path / "log.mcap") as log:
        assert len(list(log.values(TOPICS["image"]))) == 1
