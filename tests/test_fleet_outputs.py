"""A fleet run's camera videos and MCAP flight logs (issue 16): one output worker writes
every UAV's files, each named per UAV in the run directory, the same bytes as written in
process; a file that fails is named and the run goes on."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest
import yaml

from perch.camera import CameraModel
from perch.cli import main
from perch.logs import TOPICS, FlightLogReader, FlightLogWriter
from perch.messages import Attitude, RelativePose
from perch.pattern import load_pattern
from perch.sim.fleet import FleetRun
from perch.sim.fleet_scenario import fleet_from_dict
from perch.sim.output_worker import OutputWorker, RemoteCameraVideo
from perch.sim.outputs import CameraVideo
from perch.sim.results import FrameRecord
from perch.sim.video import VideoError

CAMERA = CameraModel.paper_default()
PATTERNS = Path(__file__).resolve().parents[1] / "perch" / "data" / "patterns"


def _images(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(n)]


def _records(n: int, seed: int) -> list[FrameRecord]:
    truth = RelativePose(0.0, 0.0, 1.5, 0.0)
    return [FrameRecord(k / 14.0, k / 14.0 + 0.07, image, None, None, truth, "follow", CAMERA)
            for k, image in enumerate(_images(n, seed))]


def _log_calls(writer: Any, seed: int) -> None:
    for k, image in enumerate(_images(10, seed)):
        t = k / 14.0
        writer.write_frame(t, image)
        writer.write_attitude(Attitude(t, 0.01 * k * seed, -0.02 * k))
        writer.write_event(t, f"sim: uav {seed} step {k}")


def _log_options(seed: int) -> dict[str, Any]:
    return {"camera": CAMERA, "clock": "sim", "jpeg_quality": 60, "image_rate_hz": 3.5,
            "metadata": {"scenario": "t", "uav": f"uav-{seed}"}}


def test_one_worker_writes_two_vehicles_files_from_two_threads_byte_for_byte(
        tmp_path: Path) -> None:
    for seed in (1, 2):  # each UAV's files written in process, for reference
        video = CameraVideo(tmp_path / f"here-{seed}.mp4", every=2)
        for record in _records(9, seed):
            video(record)
        video.close(end_s=0.8)
        log = FlightLogWriter(tmp_path / f"here-{seed}.mcap", **_log_options(seed))
        _log_calls(log, seed)
        log.close()
    with OutputWorker() as worker:
        videos = {seed: worker.camera_video(tmp_path / f"there-{seed}.mp4", key=f"uav-{seed}",
                                            every=2) for seed in (1, 2)}
        logs = {seed: worker.flight_log_writer(tmp_path / f"there-{seed}.mcap",
                                               key=f"uav-{seed}", **_log_options(seed))
                for seed in (1, 2)}

        def fly(seed: int) -> None:  # one vehicle's calls, from its own thread
            for record in _records(9, seed):
                videos[seed](record)
            _log_calls(logs[seed], seed)

        threads = [threading.Thread(target=fly, args=(seed,)) for seed in (1, 2)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        for seed in (1, 2):
            assert videos[seed].close(end_s=0.8) == tmp_path / f"there-{seed}.mp4"
            logs[seed].close()
        for key in ("", "uav:1"):  # a key is a name: the protocol's names are kind:key
            with pytest.raises(ValueError, match=f"an output key must be a non-empty name "
                                                 f"without ':', got {key!r}"):
                worker.camera_video(tmp_path / "v.mp4", key=key)
    for seed in (1, 2):
        for ext in ("mp4", "mcap"):
            there = (tmp_path / f"there-{seed}.{ext}").read_bytes()
            assert there == (tmp_path / f"here-{seed}.{ext}").read_bytes(), (seed, ext)
    assert (tmp_path / "there-1.mp4").read_bytes() != (tmp_path / "there-2.mp4").read_bytes()


def _fleet_file(tmp_path: Path, duration_s: float = 1.2) -> Path:
    members = [{"name": f"uav-{k + 1}", "pattern": f"fleet-{k + 1}.yaml",
                "robot": {"x_m": 1.2 * k, "y_m": 0.0},
                "vehicle": {"airborne": True, "height_m": 1.5 + 2.0 * k},
                "timeline": [{"at_s": 0.1, "command": {"type": "set_mode",
                                                       "mode": "autonomous"}}]}
               for k in range(2)]
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({"name": "tiny", "duration_s": duration_s, "goal": "none",
                                    "mission": {"marker_max_height_m": 8.0,
                                                "marker_min_height_m": 0.45,
                                                "final_gate_height_m": 0.7},
                                    "fleet": members}))
    return path


def test_recorders_for_a_uav_not_in_the_fleet_are_refused(tmp_path: Path) -> None:
    fleet = fleet_from_dict(yaml.safe_load(_fleet_file(tmp_path).read_text()), "tiny.yaml")
    with pytest.raises(ValueError, match=r"recorders for \['uav-9'\]: no such UAV in the "
                                         r"fleet \(uav-1, uav-2\)"):
        FleetRun(fleet, recorders={"uav-9": None})  # type: ignore[dict-item]


@pytest.mark.slow
def test_perch_sim_writes_each_uavs_video_and_log_in_its_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["sim", "--scenario", str(_fleet_file(tmp_path)), "--out", str(out),
                 "--quiet", "--log-image-rate", "all"]) == 0
    said = capsys.readouterr()
    assert "no camera video" not in said.err
    assert "(each: camera.mp4, events.jsonl, figure.png, frames.csv, log.csv, log.mcap, " \
           "metrics.json)" in said.out
    for k, name in enumerate(("uav-1", "uav-2")):
        folder = out / name
        frames = json.loads((folder / "metrics.json").read_text())["estimator_frames"]
        assert frames >= 12 and (folder / "figure.png").stat().st_size > 0
        with av.open(str(folder / "camera.mp4")) as container:  # its camera, every 2nd frame
            decoded = list(container.decode(video=0))
        assert len(decoded) == (frames + 1) // 2
        assert (decoded[0].width, decoded[0].height) == (424, 240)
        with FlightLogReader(folder / "log.mcap") as log:
            assert log.info["uav"] == name and log.info["scenario"] == "tiny"
            own = load_pattern(PATTERNS / f"fleet-{k + 1}.yaml")
            assert log.pattern is not None
            ids = [m.marker_id for m in log.pattern.markers]
            assert ids == [m.marker_id for m in own.markers]  # its own robot's pattern
            assert log.message_counts[TOPICS["image"]] == frames  # --log-image-rate all
    videos = [(out / n / "camera.mp4").read_bytes() for n in ("uav-1", "uav-2")]
    assert videos[0] != videos[1]


@pytest.mark.slow
def test_a_fleet_video_that_fails_is_named_and_the_other_files_are_written(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    real_call = RemoteCameraVideo.__call__

    def failing(self: RemoteCameraVideo, record: FrameRecord) -> None:
        if self.path.parent.name == "uav-2":
            raise VideoError(f"{self.path}: No space left on device")
        real_call(self, record)

    monkeypatch.setattr(RemoteCameraVideo, "__call__", failing)
    out = tmp_path / "run"
    assert main(["sim", "--scenario", str(_fleet_file(tmp_path, 0.8)), "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"perch sim: the camera video is incomplete: {out}/uav-2/camera.mp4: "
                   f"No space left on device"]
    assert (out / "uav-1" / "camera.mp4").stat().st_size > 0
    for name in ("uav-1", "uav-2"):
        assert (out / name / "log.mcap").stat().st_size > 0
        assert (out / name / "metrics.json").exists()
    assert (out / "metrics.json").exists()


def test_log_options_with_no_log_are_refused_for_a_fleet(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for extra, said in ((["--no-log", "--log-image-rate", "2"],
                         "--log-image-rate: there is no flight log to tune (--no-log)"),
                        (["--log-jpeg-quality", "0"], "--log-jpeg-quality")):
        assert main(["sim", "--scenario", "fleet-land", "--out", str(tmp_path / "r"),
                     *extra]) == 2
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_an_interrupted_fleet_run_finishes_every_uavs_video_and_log(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from perch.sim.fleet_outputs import FleetOutputs

    real_on_frame = FleetOutputs.on_frame
    seen: list[str] = []

    def ctrl_c_after_a_few_frames(self: FleetOutputs, name: str, record: FrameRecord) -> None:
        real_on_frame(self, name, record)
        seen.append(name)
        if len(seen) == 8:
            raise KeyboardInterrupt  # as Ctrl-C would, mid-run

    monkeypatch.setattr(FleetOutputs, "on_frame", ctrl_c_after_a_few_frames)
    out = tmp_path / "run"
    assert main(["sim", "--scenario", str(_fleet_file(tmp_path, 5.0)), "--out", str(out),
                 "--quiet"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"perch sim: interrupted by SIGINT; in {out}/: each UAV's camera.mp4, "
                       f"log.mcap finished up to there, no metrics")
    assert not (out / "metrics.json").exists()
    for name in ("uav-1", "uav-2"):
        info = json.loads((out / name / "interrupted.json").read_text())
        assert info["interrupted_by"] == "SIGINT" and info["complete"] is False
        assert info["files"] == ["camera.mp4", "log.mcap"]
        with av.open(str(out / name / "camera.mp4")) as container:
            assert len(list(container.decode(video=0))) >= 1
        with FlightLogReader(out / name / "log.mcap") as log:  # finished: no recover needed
            events = list(log.messages([TOPICS["events"]]))
        assert "interrupted by SIGINT" in str(events[-1])
        assert not (out / name / "metrics.json").exists()


def test_an_interrupt_while_the_outputs_are_written_exits_130_with_one_line(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    # Ctrl-C after the flight ended, while the tables are written and the worker finishes
    # the videos: the status of an interruption and one line, not a traceback and 1.
    from perch.sim.fleet_outputs import FleetOutputs

    def ctrl_c(self: FleetOutputs, name: str, result: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(FleetOutputs, "write_tables", ctrl_c)
    out = tmp_path / "run"
    assert main(["sim", "--scenario", str(_fleet_file(tmp_path, 0.8)), "--out", str(out),
                 "--quiet"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("perch sim: interrupted by SIGINT while writing the outputs")
    assert "(the flight had ended)" in err[-1]
    assert not (out / "metrics.json").exists()
