"""``perch replay`` on logs written here from rendered frames with known truth."""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.cli import main
from perch.geometry import invert_transform, relative_pose_from_transform
from perch.logs import FlightLogWriter
from perch.messages import Attitude
from perch.vision import PoseEstimator

#: (height m, x m, y m, yaw rad, roll rad, pitch rad); the 4th sees no pattern (5 m aside).
POSES = [(1.5, 0.10, -0.05, 0.2, 0.04, -0.03), (1.8, -0.05, 0.10, -0.3, -0.06, 0.05),
         (2.1, 0.00, 0.20, 0.6, 0.08, 0.02), (1.6, 5.00, 0.00, 0.0, 0.0, 0.0),
         (2.4, 0.15, 0.05, -0.1, -0.03, -0.07), (2.7, -0.10, -0.10, 1.0, 0.05, 0.06)]
DT_S = 0.1


@lru_cache(maxsize=1)
def _views() -> tuple[tuple[float, object], ...]:
    return tuple((1.0 + k * DT_S, render_view(h, x_m=x, y_m=y, yaw_rad=yaw, roll_rad=r,
                                              pitch_rad=p, noise_sigma=2.0, seed=k,
                                              t_s=1.0 + k * DT_S))
                 for k, (h, x, y, yaw, r, p) in enumerate(POSES))


def _write_log(path: Path, *, attitudes: bool = True, camera: bool = True,
               frames: bool = True) -> None:
    cam = CameraModel.paper_default()
    estimator = PoseEstimator(cam)
    with FlightLogWriter(path, camera=cam if camera else None, clock="sim") as log:
        for t, view in _views():
            att: Attitude = view.attitude  # type: ignore[attr-defined]
            if attitudes:  # around the frame: replay must interpolate back to att at t
                log.write_attitude(Attitude(t - 0.01, att.roll_rad - 0.01, att.pitch_rad + 0.02))
                log.write_attitude(Attitude(t + 0.01, att.roll_rad + 0.01, att.pitch_rad - 0.02))
            if not frames:
                continue
            image = view.image  # type: ignore[attr-defined]
            log.write_frame(t, image)
            result = estimator.process(image, att, t_s=t)
            if result.estimate is not None:
                log.write_estimate(result.estimate)
            true = relative_pose_from_transform(invert_transform(view.T_s_p))  # type: ignore[attr-defined]
            log.write_truth(t, {"uav_in_pattern": true.as_dict(), "height_m": true.z_m})


def _replay_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:  # type: ignore[type-arg]
    assert main(["replay", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_replay_reproduces_the_recorded_estimates_and_the_truth(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "flight.mcap"
    _write_log(path)
    report = _replay_json(capsys, str(path))
    assert report["frames"] == 6
    assert report["recorded_detected"] == report["replayed_detected"] == 5
    assert report["replayed_detection_fraction"] == pytest.approx(5 / 6)
    assert report["frames_outside_attitude"] == 0
    vs_rec = report["replayed_vs_recorded"]
    assert vs_rec["pairs"] == 5
    # Recorded from the raw image, replayed from its JPEG: close, not identical.
    assert 0 < vs_rec["rms_position_m"] < 0.005 and vs_rec["rms_yaw_deg"] < 0.2
    vs_truth = report["replayed_vs_truth"]
    assert vs_truth["pairs"] == 5
    assert vs_truth["rms_position_m"] < 0.02 and vs_truth["rms_yaw_deg"] < 0.5
    assert report["recorded_vs_truth"]["rms_position_m"] < 0.02


def test_the_attitude_at_each_frame_is_used(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    with_att, without = tmp_path / "with.mcap", tmp_path / "without.mcap"
    _write_log(with_att)
    _write_log(without, attitudes=False)
    good = _replay_json(capsys, str(with_att))["replayed_vs_truth"]
    level = _replay_json(capsys, str(without))
    assert level["frames_outside_attitude"] == 6
    # Up to 0.08 rad of roll/pitch taken as level moves the pose by ~ tilt x height.
    assert level["replayed_vs_truth"]["rms_position_m"] > 5 * good["rms_position_m"]


def test_table_output_and_the_paper_method(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "flight.mcap"
    _write_log(path)
    assert main(["replay", str(path), "--method", "paper"]) == 0
    out = capsys.readouterr().out
    assert "6 frames, method paper" in out
    assert "poses recorded 5 (83.3 %), replayed 5 (83.3 %)" in out
    rows = {line.split("  ")[1].strip(): line for line in out.splitlines()
            if "vs" in line}
    assert set(rows) == {"replayed vs recorded", "replayed vs truth", "recorded vs truth"}
    pairs = int(rows["replayed vs truth"].split()[3])
    assert pairs == 5
    rms_yaw_deg = float(rows["replayed vs truth"].split()[-1])
    assert math.isfinite(rms_yaw_deg) and rms_yaw_deg < 1.0


def test_bad_logs_exit_2_with_a_message(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "absent.mcap")]) == 2
    assert "perch replay: " in capsys.readouterr().err

    path = tmp_path / "flight.mcap"
    _write_log(path)
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(path.read_bytes()[:-200])
    assert main(["replay", str(cut)]) == 2
    assert "crashed.mcap: truncated or corrupt MCAP" in capsys.readouterr().err

    no_camera = tmp_path / "no_camera.mcap"
    _write_log(no_camera, camera=False)
    assert main(["replay", str(no_camera)]) == 2
    assert "the log has no camera model; give --camera FILE" in capsys.readouterr().err

    no_frames = tmp_path / "no_frames.mcap"
    _write_log(no_frames, frames=False)
    assert main(["replay", str(no_frames)]) == 2
    assert "no camera frames (/camera/image) in the log" in capsys.readouterr().err


def test_a_frame_the_estimator_refuses_is_reported_and_the_replay_goes_on(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A half-size frame among good ones: it used to stop the replay (exit 2, no report)."""
    path = tmp_path / "mixed.mcap"
    cam = CameraModel.paper_default()
    with FlightLogWriter(path, camera=cam, clock="sim") as log:
        for k, (t, view) in enumerate(_views()[:3]):
            log.write_attitude(view.attitude)  # type: ignore[attr-defined]
            image = view.image  # type: ignore[attr-defined]
            log.write_frame(t, image[::2, ::2] if k == 1 else image)
    assert main(["replay", str(path), "--json"]) == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["frames"] == 3 and report["replayed_detected"] == 2
    (failed,) = report["failed_frames"]
    assert failed["index"] == 1 and failed["t_s"] == pytest.approx(1.1)
    assert "424x240" in failed["error"] and "848x480" in failed["error"]
    assert "mixed.mcap: frame 1 at 1.100 s: image is 424x240" in captured.err
    assert main(["replay", str(path)]) == 1
    out = capsys.readouterr().out
    assert "1 frame(s) failed (no replayed pose):" in out and "frame 1 at 1.100 s" in out


@pytest.mark.parametrize("content, says", [
    (b"", "not an MCAP file (the file is empty)"),
    (b"\x89MC", "not an MCAP file (it starts with b'\\x89MC'"),
    (b"PK\x03\x04" + bytes(100), "not an MCAP file (it starts with b'PK\\x03\\x04"),
    (b"\x89MCAP0\r\n", "truncated or corrupt MCAP"),
    (b"\x89MCAP0\r\n" + b"garbage", "truncated or corrupt MCAP"),
])
def test_files_that_are_not_mcap_exit_2_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, says: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    assert main(["replay", str(path)]) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.strip().splitlines()
    assert line.startswith(f"perch replay: {path}: ") and says in line, line
    assert "Traceback" not in captured.err and captured.out == ""


def test_a_cut_log_names_the_recover_flag(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "flight.mcap"
    _write_log(path)
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    assert main(["replay", str(cut)]) == 2
    err = capsys.readouterr().err
    assert "perch replay --recover reads what was written" in err
    assert "recover=True" not in err
    # With the flag the cut log is read up to where it stops (here: before the first
    # complete chunk of frames).
    assert main(["replay", str(cut), "--recover"]) == 2
    assert "no camera frames (/camera/image) in the log" in capsys.readouterr().err


def test_an_image_message_with_no_data_exits_2_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from perch.logs import TOPICS

    path = tmp_path / "empty_image.mcap"
    with FlightLogWriter(path, camera=CameraModel.paper_default(), clock="sim") as log:
        log._write(TOPICS["image"], 10**9,  # a writer bug or a corrupt record
                   CompressedImage(format="jpeg", data=b"").SerializeToString(),
                   CompressedImage)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert str(path) in line and "/camera/image" in line and "no data (0 bytes)" in line
