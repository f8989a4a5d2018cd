"""Camera sources: files, streams, folders, the simulator, and how each one fails."""

from __future__ import annotations

import itertools
import json
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.sim.render import Renderer
from perch.sim.source import SimulatedSource
from perch.sources import (
    CorruptFrameError,
    FolderSource,
    Frame,
    FrameSource,
    OpenCVSource,
    SourceBase,
    SourceError,
    SourceOpenError,
    SourceTimeout,
    StaleFrameError,
    open_source,
    parse_spec,
    redact_credentials,
)
from perch.sources.base import RawFrame

W, H = 64, 48


def _frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Distinct frames: a flat level that steps per frame plus seeded texture."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        img = np.full((H, W, 3), (10 + 20 * k) % 250, np.uint8)
        img[:, : W // 2] = rng.integers(0, 255, (H, W // 2, 3), dtype=np.uint8)
        out.append(img)
    return out


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 20.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path


def _read_all(source: SourceBase) -> tuple[list[Frame], list[SourceError]]:
    frames: list[Frame] = []
    errors: list[SourceError] = []
    while True:
        try:
            frame = source.read(timeout_s=1.0)
        except (CorruptFrameError, StaleFrameError) as exc:
            errors.append(exc)
            continue
        if frame is None:
            return frames, errors
        frames.append(frame)


# -- video files ------------------------------------------------------------------------------


def test_video_file_frames_come_back_in_order_with_media_timestamps(tmp_path: Path) -> None:
    written = _frames(12)
    path = _write_video(tmp_path / "flight.avi", written, fps=20.0)
    with OpenCVSource(str(path)) as source:
        assert isinstance(source, FrameSource)
        assert source.size == (W, H)
        assert source.rate_hz == pytest.approx(20.0)
        assert source.clock == "media"
        frames, errors = _read_all(source)
        assert source.read() is None  # stays at the end
        assert source.stats.delivered == 12
    assert not errors
    assert [f.index for f in frames] == list(range(12))
    np.testing.assert_allclose([f.t_s for f in frames], np.arange(12) / 20.0, atol=1e-6)
    assert all(f.source == "flight.avi" for f in frames)
    for frame, original in zip(frames, written, strict=True):
        assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
        # JPEG is lossy: compare the flat half, whose level identifies the frame.
        assert abs(float(frame.image[:, W // 2 + 4:].mean()) - float(original[0, -1, 0])) < 3


def test_truncated_video_file_is_reported_not_ended_silently(tmp_path: Path) -> None:
    path = _write_video(tmp_path / "cut.avi", _frames(30))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with OpenCVSource(str(path)) as source:
        with pytest.raises(SourceError, match=r"cut.avi: the video ended after \d+ of 30"):
            _read_all(source)
        assert source.read() is None
        assert 0 < source.stats.delivered < 30


def test_video_file_of_another_size_than_required_is_refused(tmp_path: Path) -> None:
    path = _write_video(tmp_path / "small.avi", _frames(2))
    with pytest.raises(SourceOpenError, match=r"small.avi: gives 64x48 frames, expected 848x480"):
        OpenCVSource(str(path), size=(848, 480)).open()


def test_missing_and_undecodable_inputs_have_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(SourceOpenError, match=r"/dev/video_perch_none: no such video device"):
        OpenCVSource("/dev/video_perch_none").open()
    with pytest.raises(SourceOpenError, match=r"nothing.mp4: no such video file"):
        open_source(str(tmp_path / "nothing.mp4")).open()
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video " * 50)
    with pytest.raises(SourceOpenError, match=r"junk.avi: cannot open"):
        OpenCVSource(str(junk)).open()
    with pytest.raises(SourceOpenError, match=r"gstreamer pipeline: (this OpenCV build has no "
                                              r"GStreamer support|it must end in an appsink)"):
        OpenCVSource("videotestsrc ! videoconvert ! fakesink").open()


def test_specs_are_classified() -> None:
    assert parse_spec(0).kind == "device"
    assert parse_spec("2").target == 2
    assert parse_spec("/dev/video0").kind == "device"
    stream = parse_spec("rtsp://user:secret@10.0.0.2:8554/cam")
    assert stream.kind == "stream" and "secret" not in stream.name
    assert parse_spec("v4l2src ! videoconvert ! appsink").kind == "gstreamer"
    assert parse_spec("runs/flight.mp4").kind == "file"
    with pytest.raises(SourceOpenError, match="empty"):
        parse_spec("  ")


# -- a live network stream that stalls ----------------------------------------------------


class _StreamServer:
    """Serves a video file's bytes over TCP: ``first`` bytes, then the rest on ``resume``."""

    def __init__(self, data: bytes, first: int) -> None:
        self.data, self.first = data, first
        self.resume = threading.Event()
        self.done = threading.Event()
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = f"tcp://127.0.0.1:{self.server.getsockname()[1]}"
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        with conn:
            conn.sendall(self.data[: self.first])
            if self.resume.wait(20):
                conn.sendall(self.data[self.first:])
            self.done.wait(20)

    def close(self) -> None:
        self.resume.set()
        self.done.set()
        self.thread.join(5)
        self.server.close()


@pytest.fixture
def stalled_stream(tmp_path: Path) -> Iterator[_StreamServer]:
    data = _write_video(tmp_path / "live.avi", _frames(30)).read_bytes()
    server = _StreamServer(data, len(data) // 2)
    yield server
    server.close()


def test_stream_that_stops_delivering_times_out_with_the_sources_name(
        stalled_stream: _StreamServer) -> None:
    with OpenCVSource(stalled_stream.url, stream_timeout_s=1.0) as source:
        assert source.clock == "monotonic"
        first = source.read(timeout_s=10.0)
        assert first is not None and first.image.shape == (H, W, 3)
        frames = [first]
        with pytest.raises(SourceTimeout, match=rf"{stalled_stream.url}: no new frame for 0.30 s"):
            while True:  # the first half's frames, then nothing
                frame = source.read(timeout_s=0.3)
                assert frame is not None
                frames.append(frame)
        assert source.stats.timeouts == 1
        assert source.stats.delivered + source.stats.dropped < 20  # only the first half came
    assert all(b.index > a.index and b.t_s > a.t_s for a, b in itertools.pairwise(frames))


def test_stream_repeating_the_same_image_is_stale_not_new(tmp_path: Path) -> None:
    same = _frames(1)[0]
    data = _write_video(tmp_path / "frozen.avi", [same] * 20).read_bytes()
    server = _StreamServer(data, len(data) // 2)
    try:
        with OpenCVSource(server.url) as source:
            assert source.read(timeout_s=10.0) is not None
            server.resume.set()
            with pytest.raises(StaleFrameError, match="the same pixels as the previous frame"):
                source.read(timeout_s=10.0)
            assert source.stats.stale == 1 and source.stats.delivered == 1
    finally:
        server.close()


# -- folders of images ------------------------------------------------------------------------


def _write_folder(folder: Path, n: int) -> list[np.ndarray]:
    folder.mkdir()
    images = [f[:, :, 0].copy() for f in _frames(n)]
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"frame_{k}.png"), img)  # frame_10 sorts after frame_9
    return images


def test_folder_with_a_rate_in_natural_order(tmp_path: Path) -> None:
    images = _write_folder(tmp_path / "imgs", 12)
    with FolderSource(tmp_path / "imgs", rate_hz=10.0, start_s=5.0) as source:
        frames, errors = _read_all(source)
    assert not errors
    assert [f.index for f in frames] == list(range(12))
    np.testing.assert_allclose([f.t_s for f in frames], 5.0 + np.arange(12) / 10.0)
    for frame, img in zip(frames, images, strict=True):
        np.testing.assert_array_equal(frame.image, img)  # PNG: lossless


@pytest.mark.parametrize("kind", ["csv_named", "csv_list", "json_map", "json_list"])
def test_folder_with_a_timestamp_sidecar(tmp_path: Path, kind: str) -> None:
    folder = tmp_path / "imgs"
    _write_folder(folder, 4)
    times = [0.0, 0.031, 0.070, 0.101]
    names = [f"frame_{k}.png" for k in range(4)]
    if kind == "csv_named":  # rows out of order: matched by name
        rows = [f"{n},{t}" for n, t in reversed(list(zip(names, times, strict=True)))]
        (folder / "timestamps.csv").write_text("file,t_s\n" + "\n".join(rows) + "\n")
    elif kind == "csv_list":
        (folder / "timestamps.csv").write_text("t_s\n" + "\n".join(map(str, times)) + "\n")
    elif kind == "json_map":
        (folder / "timestamps.json").write_text(json.dumps(dict(zip(names, times, strict=True))))
    else:
        (folder / "timestamps.json").write_text(json.dumps(times))
    with FolderSource(folder) as source:
        frames, _ = _read_all(source)
        assert source.rate_hz == pytest.approx(3 / 0.101)
    assert [f.t_s for f in frames] == times


def test_folder_sidecar_errors_name_the_file_and_entry(tmp_path: Path) -> None:
    folder = tmp_path / "imgs"
    _write_folder(folder, 3)
    sidecar = folder / "timestamps.json"
    sidecar.write_text(json.dumps({"frame_0.png": 0.0, "frame_1.png": 0.1}))
    with pytest.raises(SourceOpenError, match=r"timestamps.json: no time for 1 image.*frame_2"):
        FolderSource(folder)
    sidecar.write_text(json.dumps([0.0, 0.2, 0.1]))
    with pytest.raises(SourceOpenError, match=r"time of frame_2.png \(0.1\) does not increase"):
        FolderSource(folder)
    sidecar.unlink()
    with pytest.raises(SourceOpenError, match="no timestamps: give rate_hz or a sidecar"):
        FolderSource(folder)
    with pytest.raises(SourceOpenError, match="no such folder"):
        FolderSource(tmp_path / "absent", rate_hz=1.0)


def test_corrupt_and_wrong_size_images_are_reported_and_the_rest_read(tmp_path: Path) -> None:
    folder = tmp_path / "imgs"
    _write_folder(folder, 6)
    good = (folder / "frame_2.png").read_bytes()
    (folder / "frame_2.png").write_bytes(good[: len(good) // 3])  # truncated PNG
    cv2.imwrite(str(folder / "frame_4.png"), np.zeros((10, 10), np.uint8))
    with FolderSource(folder, rate_hz=10.0) as source:
        frames, errors = _read_all(source)
        assert source.stats.corrupt == 2 and source.stats.delivered == 4
    assert [f.index for f in frames] == [0, 1, 3, 5]
    assert all(isinstance(e, CorruptFrameError) for e in errors)
    assert "frame_2.png (frame 2): corrupt frame dropped: no image (decode failure)" \
        in str(errors[0])
    assert "frame_4.png (frame 4): corrupt frame dropped: size 10x10, expected 64x48" \
        in str(errors[1])


def test_open_source_reads_a_folder(tmp_path: Path) -> None:
    _write_folder(tmp_path / "imgs", 2)
    with open_source(str(tmp_path / "imgs"), rate_hz=30.0) as source:
        assert isinstance(source, FolderSource)
        assert source.read() is not None


# -- the shared checks --------------------------------------------------------------------


class _Scripted(SourceBase):
    """A source that delivers a given list of raw frames (exercises the shared checks)."""

    def __init__(self, raws: list[RawFrame]) -> None:
        super().__init__("scripted", size=(W, H), rate_hz=None, clock="sim")
        self.raws = list(raws)

    def _next(self, timeout_s: float) -> RawFrame | None:
        return self.raws.pop(0) if self.raws else None


def test_repeated_index_or_time_and_bad_arrays_are_never_delivered() -> None:
    img = np.zeros((H, W), np.uint8)
    source = _Scripted([
        RawFrame(img, 0.0, 0),
        RawFrame(img, 0.1, 0),  # same index
        RawFrame(img, 0.0, 1),  # time did not increase
        RawFrame(img.astype(np.uint16), 0.2, 2),
        RawFrame(np.zeros((0, W), np.uint8), 0.3, 3),
        RawFrame(img, float("nan"), 4),
        RawFrame(img, 0.5, 5),
    ])
    with source:
        frames, errors = _read_all(source)
    assert [(f.index, f.t_s) for f in frames] == [(0, 0.0), (5, 0.5)]
    assert [type(e) for e in errors] == [StaleFrameError, StaleFrameError, CorruptFrameError,
                                         CorruptFrameError, CorruptFrameError]
    assert "index 0 after 0" in str(errors[0])
    assert "does not increase" in str(errors[1])
    assert "dtype uint16" in str(errors[2])
    assert source.stats.stale == 2 and source.stats.corrupt == 3
    with pytest.raises(SourceError, match="scripted: the source is closed"):
        source.read()


# -- the simulator ----------------------------------------------------------------------------


def test_simulated_source_renders_the_pose_at_each_frame_time() -> None:
    camera = CameraModel.from_fov(160, 120, 69.0, 54.0)
    renderer = Renderer(camera)
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.4])
    times: list[float] = []

    def pose_at(t_s: float) -> tuple[np.ndarray, np.ndarray]:
        times.append(t_s)
        return transform_from(np.eye(3), [0.0, 0.0, 0.4 + 1.0 + t_s]), T_w_p

    with SimulatedSource(renderer, pose_at, rate_hz=10.0, start_s=1.0, n_frames=3) as source:
        frames, errors = _read_all(source)
        assert source.size == (160, 120) and source.clock == "sim"
    assert not errors
    assert times == pytest.approx([1.0, 1.1, 1.2])
    assert [f.t_s for f in frames] == pytest.approx([1.0, 1.1, 1.2])
    T_w_b = pose_at(1.0)[0]
    np.testing.assert_array_equal(frames[0].image, renderer.render_from_body(T_w_b, T_w_p))
    # The platform fills less of the image as the UAV climbs (board brighter than ground
    # at the centre): the frames are of the poses asked for, not one image repeated.
    assert not np.array_equal(frames[0].image, frames[2].image)


def test_simulated_source_reports_a_bad_pose() -> None:
    renderer = Renderer(CameraModel.from_fov(80, 60, 69.0, 54.0))
    with SimulatedSource(renderer, lambda t: (np.full((4, 4), np.nan), None), 5.0) as source:
        with pytest.raises(CorruptFrameError, match=r"simulated camera .*cannot render"):
            source.read()


# -- credentials are never shown ------------------------------------------------------------


@pytest.mark.parametrize("spec, shown", [
    ("rtsp://admin:secret@10.0.0.2:554/stream", "rtsp://admin:***@10.0.0.2:554/stream"),
    ("http://pilot:hunter2@cam.local/video.mjpg", "http://pilot:***@cam.local/video.mjpg"),
    ("rtsp://admin:p@ss-secret@10.0.0.2/x", "rtsp://admin:***@10.0.0.2/x"),  # a raw '@'
    ("rtsp://secret-token@10.0.0.2/x", "rtsp://***@10.0.0.2/x"),
    ("rtsp://10.0.0.2/x?user=admin&password=secret&channel=1",
     "rtsp://10.0.0.2/x?user=admin&password=***&channel=1"),
    ("rtspsrc location=rtsp://u:secret@h/x user-id=u user-pw=secret ! decodebin ! appsink",
     "rtspsrc location=rtsp://u:***@h/x user-id=u user-pw=*** ! decodebin ! appsink"),
])
def test_redaction_removes_every_kind_of_camera_credential(spec: str, shown: str) -> None:
    assert redact_credentials(spec) == shown
    assert redact_credentials(f"camera {spec!r}: cannot open") == f"camera {shown!r}: cannot open"


@pytest.mark.parametrize("text", ["/dev/video0", "camera 2", "runs/flight.mp4",
                                  "udp://0.0.0.0:5600", "tcp://127.0.0.1:5760",
                                  "v4l2src ! videoconvert ! appsink key-int-max=3"])
def test_redaction_leaves_text_without_credentials_alone(text: str) -> None:
    assert redact_credentials(text) == text


def test_a_sources_name_and_errors_never_carry_its_password(tmp_path: Path) -> None:
    url = "rtsp://admin:secret@127.0.0.1:9/stream"
    source = OpenCVSource(url)
    assert "secret" not in source.name and source.spec.target == url  # opened as given
    with pytest.raises(ValueError) as bad:  # a bad argument names the source
        OpenCVSource(url, latency_s=-1.0)
    assert "admin:***@" in str(bad.value) and "secret" not in str(bad.value)
    with pytest.raises(SourceError) as error:  # an error built from the raw URL
        raise SourceTimeout(f"{url}: no new frame")
    assert "secret" not in str(error.value) and "admin:***@" in str(error.value)

    class Named(SourceBase):
        def _next(self, timeout_s: float) -> RawFrame | None:
            return RawFrame(None, 0.0, 0)

    named = Named("http://pilot:hunter2@cam/video", size=None, rate_hz=None, clock="media")
    assert named.name == "http://pilot:***@cam/video"
    with pytest.raises(CorruptFrameError) as corrupt:
        named.read()
    assert "hunter2" not in str(corrupt.value)
