"""Flight logs: written with every channel, read back unchanged, valid MCAP for Foxglove."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from perch.camera import CameraModel
from perch.logs import (
    SCHEMAS,
    TOPICS,
    FlightLogError,
    FlightLogReader,
    FlightLogWriter,
    LogEvent,
    Truth,
    ns_from_s,
)
from perch.messages import Attitude, MarkerPose, PoseEstimate, RelativePose, VelocitySetpoint
from perch.mission.commands import Mode
from perch.mission.types import Action, ControllerOutput
from perch.pattern import PAPER_PATTERN
from perch.sources import Frame

H, W = 48, 64


def _estimate(t_s: float, rng: np.random.Generator) -> PoseEstimate:
    x, y, yaw = (float(v) for v in rng.normal(0.0, 0.3, 3))
    z = -float(rng.uniform(1.0, 3.0))
    s = RelativePose(x, y, z, yaw)
    u = RelativePose(-(math.cos(-yaw) * x - math.sin(-yaw) * y),
                     -(math.sin(-yaw) * x + math.cos(-yaw) * y), -z, -yaw)
    marker = MarkerPose(marker_id=55, position_s_m=(x, y, z), quaternion_xyzw=(0.0, 0.0, 0.1,
                        0.99498743710662), yaw_rad=yaw, area_px=812.5,
                        reprojection_error_px=0.21, rejected=False)
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=s, uav_in_pattern=u, method="board",
                        marker_ids=(55, 946), marker_areas_px=(812.5, 4031.25),
                        reprojection_error_px=0.3125, rejected_ids=(168,),
                        per_marker=(marker,))


def _run(rng: np.random.Generator, n: int = 6) -> list[tuple[str, float, Any]]:
    """A short run: (what, t_s, payload) in written order, with every channel."""
    steps: list[tuple[str, float, Any]] = [("event", 0.0, "armed")]
    for k in range(n):
        t = 0.1 + k / 30.0
        gray = rng.integers(0, 256, (H, W), dtype=np.uint8)
        steps.append(("attitude", t - 0.002, Attitude(t - 0.002, *map(float, rng.normal(0, 0.05,
                                                                                        2)))))
        steps.append(("frame", t, gray if k % 2 else np.dstack([gray, gray // 2, 255 - gray])))
        steps.append(("estimate", t, _estimate(t, rng)))
        sp = VelocitySetpoint(t + 0.001, *map(float, rng.normal(0, 0.4, 4)))
        steps.append(("controller", t + 0.001, ControllerOutput(
            t_s=t + 0.001, action=Action.SEND_VELOCITY, mode=Mode.AUTONOMOUS, state="follow",
            setpoint=sp, events=("target regained",) if k == 2 else ())))
        steps.append(("setpoint", t + 0.001, sp))
        steps.append(("truth", t, {"p_w_b": [float(v) for v in rng.normal(size=3)],
                                   "yaw_rad": float(rng.normal()), "in_view": True}))
    steps.append(("controller", 1.0, ControllerOutput(
        t_s=1.0, action=Action.LAND, mode=Mode.AUTONOMOUS, state="landing", setpoint=None,
        takeoff_height_m=None, events=("landing accepted",))))
    steps.append(("event", 1.0, "landed"))
    return steps


def _write(path: Path, steps: list[tuple[str, float, Any]], **kwargs: Any) -> None:
    with FlightLogWriter(path, camera=CameraModel.from_fov(W, H, 69.0, 54.0),
                         pattern=PAPER_PATTERN, clock="sim", **kwargs) as log:
        for what, t, payload in steps:
            if what == "frame":
                log.write_frame(t, payload)
            elif what == "attitude":
                log.write_attitude(payload)
            elif what == "estimate":
                log.write_estimate(payload)
            elif what == "setpoint":
                log.write_setpoint(payload)
            elif what == "controller":
                log.write_controller(payload)
            elif what == "truth":
                log.write_truth(t, payload)
            else:
                log.write_event(t, payload)


_TOPIC_OF = {"frame": TOPICS["image"], "attitude": TOPICS["attitude"],
             "estimate": TOPICS["estimate_detail"], "setpoint": TOPICS["setpoint"],
             "controller": TOPICS["mode"], "truth": TOPICS["truth"], "event": TOPICS["events"]}


def _assert_same(what: str, t: float, written: Any, read: Any) -> None:
    if what == "frame":
        assert isinstance(read, Frame)
        assert ns_from_s(read.t_s) == ns_from_s(t) and read.source == "log"  # ns resolution
        np.testing.assert_array_equal(read.image, written)  # PNG: lossless
    elif what == "truth":
        assert read == Truth(t, written)
    elif what == "event":
        assert read.text == written and ns_from_s(read.t_s) == ns_from_s(t)
    else:
        assert read == written  # frozen dataclasses: every field, floats exact


def test_every_channel_round_trips_values_times_and_order(tmp_path: Path) -> None:
    steps = _run(np.random.default_rng(0))
    path = tmp_path / "run.mcap"
    _write(path, steps, image_format="png")
    with FlightLogReader(path) as log:
        messages = list(log)
        assert log.clock == "sim"
        camera = log.camera
        assert camera is not None
        np.testing.assert_array_equal(camera.camera_matrix,
                                      CameraModel.from_fov(W, H, 69.0, 54.0).camera_matrix)
        np.testing.assert_array_equal(camera.T_b_c, CameraModel.paper_default().T_b_c)
        assert log.pattern == PAPER_PATTERN
        frames = list(log.values(TOPICS["image"]))
        assert log.message_counts[TOPICS["image"]] == 6
    assert [(m.topic, m.log_time_ns) for m in messages] == \
        [(_TOPIC_OF[w], ns_from_s(t)) for w, t, _ in steps]
    for (what, t, written), message in zip(steps, messages, strict=True):
        _assert_same(what, t, written, message.value)
    assert [f.index for f in frames] == list(range(6))


def test_log_time_order_sorts_by_time_keeping_ties_in_written_order(tmp_path: Path) -> None:
    path = tmp_path / "order.mcap"
    with FlightLogWriter(path) as log:
        log.write_event(2.0, "b")
        log.write_event(1.0, "a")
        log.write_event(2.0, "c")
    with FlightLogReader(path) as log:
        assert [m.value.text for m in log.messages()] == ["b", "a", "c"]
        assert [m.value.text for m in log.messages(order_by_time=True)] == ["a", "b", "c"]


def test_jpeg_frames_and_the_foxglove_pose_channel(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    gray = np.repeat(np.linspace(0, 255, W, dtype=np.uint8)[None, :], H, axis=0)
    est = _estimate(0.5, rng)
    path = tmp_path / "jpeg.mcap"
    with FlightLogWriter(path, jpeg_quality=95) as log:
        log.write_frame(0.5, gray)
        log.write_estimate(est)
    with FlightLogReader(path) as log:
        (frame,) = log.values(TOPICS["image"])
        (pose,) = log.values(TOPICS["estimate"])
    assert frame.image.shape == (H, W)
    assert np.abs(frame.image.astype(int) - gray).max() <= 4  # JPEG: lossy, close
    p = est.pattern_in_stabilized
    assert (pose.x_m, pose.y_m, pose.z_m) == (p.x_m, p.y_m, p.z_m)
    assert pose.yaw_rad == pytest.approx(p.yaw_rad, abs=1e-12)


def test_the_file_is_a_valid_mcap_with_foxglove_schemas(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write(path, _run(np.random.default_rng(2)))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding,
                            summary.schemas[c.schema_id].encoding)
                  for c in summary.channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        decoded = {}
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.encoding == "jsonschema":
                decoded.setdefault(channel.topic, json.loads(message.data))
                json.loads(schema.data)  # the schema itself is valid JSON
    assert {t: v[0] for t, v in topics.items()} == SCHEMAS  # every channel, named as listed
    for topic, (name, encoding, schema_encoding) in topics.items():
        if name.startswith("foxglove."):
            assert (encoding, schema_encoding) == ("protobuf", "protobuf"), topic
        else:
            assert (encoding, schema_encoding) == ("json", "jsonschema"), topic
    assert summary.statistics.message_count == sum(summary.statistics.channel_message_counts
                                                   .values())
    assert metadata["perch"]["clock"] == "sim"
    assert set(decoded[TOPICS["setpoint"]]) == {"t_s", "vx_m_s", "vy_m_s", "vz_m_s", "wz_rad_s"}


def test_truncated_file_gives_a_clear_error_and_recover_reads_what_was_written(
        tmp_path: Path) -> None:
    steps = _run(np.random.default_rng(3), n=10)
    path = tmp_path / "run.mcap"
    _write(path, steps, image_format="png", chunk_size_bytes=2048)
    data = path.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(FlightLogError, match=r"crashed.mcap: truncated or corrupt MCAP.*"
                                             r"recover=True"):
        FlightLogReader(cut)
    with FlightLogReader(cut, recover=True) as log:
        messages = list(log)
        assert log.clock == "sim"
        assert log.camera is not None
    assert 5 < len(messages) < len(steps)
    for (what, t, written), message in zip(steps, messages, strict=False):
        _assert_same(what, t, written, message.value)


def test_missing_or_foreign_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(FlightLogError, match=r"nothing.mcap: no such log file"):
        FlightLogReader(tmp_path / "nothing.mcap")
    junk = tmp_path / "photo.mcap"
    junk.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    with pytest.raises(FlightLogError, match=r"photo.mcap: not an MCAP file"):
        FlightLogReader(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(FlightLogError, match=r"empty.mcap: not an MCAP file"):
        FlightLogReader(empty)


def test_writer_refuses_bad_input_naming_the_file_and_channel(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    with FlightLogWriter(path) as log:
        with pytest.raises(FlightLogError, match=r"bad.mcap: /perch/events: .*>= 0, got -1.0"):
            log.write_event(-1.0, "before the epoch")
        with pytest.raises(FlightLogError, match=r"bad.mcap: frame at 0.1 s: dtype float64"):
            log.write_frame(0.1, np.zeros((H, W)))
        with pytest.raises(FlightLogError, match=r"/sim/truth: not JSON-serializable"):
            log.write_truth(0.2, {"x": float("nan")})
        log.write_event(0.3, "fine")
    with pytest.raises(FlightLogError, match="the log is closed"):
        log.write_event(0.4, "late")
    with pytest.raises(FlightLogError, match="image_format"):
        FlightLogWriter(tmp_path / "x.mcap", image_format="bmp")
    with pytest.raises(FlightLogError, match="cannot create the log"):
        FlightLogWriter(tmp_path / "no" / "such" / "dir.mcap")
    with FlightLogReader(path) as read:
        assert [m.value for m in read] == [LogEvent(0.3, "fine")]


def test_a_header_cut_short_is_a_truncated_log_not_a_struct_error(tmp_path: Path) -> None:
    """The mcap library lets struct.error through on a record cut short."""
    from perch.logs.mcap_log import MCAP_MAGIC, TruncatedLogError

    path = tmp_path / "cut.mcap"
    path.write_bytes(MCAP_MAGIC + b"\x01\x05")
    with pytest.raises(TruncatedLogError, match=r"cut.mcap: truncated or corrupt MCAP") as info:
        FlightLogReader(path)
    assert isinstance(info.value, FlightLogError) and info.value.path == path
    with FlightLogReader(path, recover=True) as log:
        assert list(log) == [] and log.camera is None


# -- image rate, JPEG quality, compression ----------------------------------------------------


def test_image_rate_keeps_at_most_that_many_frames_a_second(tmp_path: Path) -> None:
    path = tmp_path / "rate.mcap"
    rng = np.random.default_rng(0)
    times = [k / 14.0 for k in range(28)]  # 2 s of a 14 Hz camera
    with FlightLogWriter(path, image_rate_hz=3.5, jpeg_quality=60) as log:
        for t in times:
            log.write_frame(t, rng.integers(0, 256, (H, W), dtype=np.uint8))
            log.write_estimate(_estimate(t, rng))
    assert log.frames_left_out == 21
    with FlightLogReader(path) as reader:
        kept = [f.t_s for f in reader.values(TOPICS["image"])]
        assert reader.info["image_rate_hz"] == "3.5" and reader.info["jpeg_quality"] == "60"
        assert len(list(reader.values(TOPICS["estimate_detail"]))) == 28  # every estimate
    assert kept == pytest.approx(times[::4])


def test_every_frame_is_kept_by_default_and_chunks_are_zstd(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    rng = np.random.default_rng(1)
    with FlightLogWriter(path) as log:
        for k in range(5):
            log.write_frame(k / 30.0, rng.integers(0, 256, (H, W), dtype=np.uint8))
    assert log.frames_left_out == 0
    with FlightLogReader(path) as reader:
        assert reader.message_counts[TOPICS["image"]] == 5
        assert reader.info["image_rate_hz"] == "all"
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert chunks and {c.compression for c in chunks} == {"zstd"}


@pytest.mark.parametrize("rate", [0, -1.0, math.nan, math.inf, True, "3"])
def test_a_bad_image_rate_is_refused_naming_the_file(tmp_path: Path, rate: Any) -> None:
    with pytest.raises(FlightLogError, match=r"bad\.mcap: image_rate_hz must be a finite "
                                             r"number > 0 \(or None: every frame\), got"):
        FlightLogWriter(tmp_path / "bad.mcap", image_rate_hz=rate)
    assert not (tmp_path / "bad.mcap").exists()
