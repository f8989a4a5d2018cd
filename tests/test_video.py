"""H.264 camera videos (perch.sim.video): codec, pixel format, real-time stamps, bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from perch.sim.outputs import CameraVideo
from perch.sim.runner import FrameRecord, run_scenario
from perch.sim.scenario import load_scenario
from perch.sim.video import VideoError, VideoWriter

TIMES_S = (0.0, 0.5, 0.75, 1.0, 1.5, 2.0)


def _frames(shape: tuple[int, int]) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (*shape, 3), dtype=np.uint8) for _ in TIMES_S]


def test_video_is_h264_yuv420p_with_the_given_frame_times(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    with VideoWriter(path) as video:
        for image, t in zip(_frames((240, 424)), TIMES_S, strict=True):
            video.write(image, t)
    assert video.close() == path  # closing again is harmless
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert (stream.width, stream.height) == (424, 240)
        times = [frame.time for frame in container.decode(video=0)]
        # the last frame lasts one median interval (0.5 s): 2.5 s in all
        assert container.duration / 1e6 == pytest.approx(2.5, abs=1e-3)
    assert times == pytest.approx(TIMES_S, abs=1e-3)
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == len(TIMES_S)
    assert path.read_bytes()[4:8] == b"ftyp" and path.read_bytes().find(b"moov") < \
        path.read_bytes().find(b"mdat")  # +faststart: the index before the data


def test_video_ends_at_end_s_and_pads_odd_sizes(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    video = VideoWriter(path, start_s=10.0)
    for image, t in zip(_frames((239, 423)), TIMES_S, strict=True):
        video.write(image, 10.0 + t)
    video.close(end_s=13.0)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert (stream.width, stream.height) == (424, 240)
        assert container.duration / 1e6 == pytest.approx(3.0, abs=1e-3)


@pytest.mark.parametrize(("image", "t_s", "match"), [
    (np.zeros((8, 8), np.uint8), 1.0, r"\(H >= 2, W >= 2, 3\) BGR uint8, got uint8 \(8, 8\)"),
    (np.zeros((8, 8, 3), np.float32), 1.0, "got float32"),
    (np.zeros((8, 8, 3), np.uint8), float("nan"), "finite and >= start_s"),
    (np.zeros((8, 8, 3), np.uint8), 0.5, "finite and >= start_s"),  # before the previous
])
def test_bad_frames_are_refused_naming_the_file(tmp_path: Path, image: np.ndarray, t_s: float,
                                                 match: str) -> None:
    video = VideoWriter(tmp_path / "v.mp4", start_s=0.5 if t_s == 0.5 else 0.0)
    if t_s == 0.5:
        video.write(np.zeros((8, 8, 3), np.uint8), 0.9)
        with pytest.raises(VideoError, match="increase by >= 1 ms"):
            video.write(image, 0.9)
        t_s = 0.4
    with pytest.raises(VideoError, match=match) as info:
        video.write(image, t_s)
    assert "v.mp4" in str(info.value)
    video.close()


def test_bad_settings_and_sizes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match=r"crf must be an integer 0\.\.51, got 60"):
        VideoWriter(tmp_path / "v.mp4", crf=60)
    video = VideoWriter(tmp_path / "v.mp4")
    video.write(np.zeros((8, 8, 3), np.uint8), 0.0)
    with pytest.raises(VideoError, match="frame of 10x8 px in a video of 8x8 px"):
        video.write(np.zeros((8, 10, 3), np.uint8), 1.0)
    with pytest.raises(VideoError, match="end_s must be after the last frame"):
        video.close(end_s=0.0)
    assert VideoWriter(tmp_path / "empty.mp4").close() is None
    assert not (tmp_path / "empty.mp4").exists()


def test_an_unknown_x264_preset_is_refused_naming_it(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match=r"v\.mp4: preset must be one of ultrafast, .*"
                                         r"got 'fastest'"):
        VideoWriter(tmp_path / "v.mp4", preset="fastest")
    with pytest.raises(VideoError, match="got 'fastest'"):
        CameraVideo(tmp_path / "camera.mp4", preset="fastest")


def test_camera_video_plays_in_real_time(tmp_path: Path) -> None:
    frames: list[FrameRecord] = []
    run_scenario(dataclasses.replace(load_scenario("smoke"), duration_s=1.5),
                 on_frame=frames.append)
    video = CameraVideo(tmp_path / "camera.mp4", every=3)
    for record in frames:
        video(record)
    end_s = frames[-1].t_capture_s + 0.1
    path = video.close(end_s)
    assert path is not None
    with av.open(str(path)) as container:
        assert container.streams.video[0].codec_context.name == "h264"
        times = [frame.time for frame in container.decode(video=0)]
        duration_s = container.duration / 1e6
    kept = [r.t_capture_s for r in frames[::3]]
    assert len(times) == len(kept) == video.frames_written
    assert times[1:] == pytest.approx(kept[1:], abs=1e-3)  # the first is shown from 0 s
    assert duration_s == pytest.approx(end_s, abs=1e-3)


@pytest.mark.slow
def test_the_camera_video_plays_in_chromium(tmp_path: Path) -> None:
    """The tool users open it with: Debian's chromium (headless, through Playwright) loads
    camera.mp4 from a local HTTP server, reports its duration and size, and plays it."""
    import functools
    import http.server
    import threading

    from test_groundstation_e2e import ARGS, CHROMIUM, _chromium_or_skip

    _chromium_or_skip()
    from playwright.sync_api import sync_playwright

    path = tmp_path / "camera.mp4"
    with VideoWriter(path) as video:
        for image, t in zip(_frames((240, 424)), TIMES_S, strict=True):
            video.write(image, t)
        video.close(end_s=3.0)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/camera.mp4"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=[
                *ARGS, "--autoplay-policy=no-user-gesture-required"])
            page = browser.new_page()
            page.set_content(f'<video id="v" src="{url}" muted preload="auto"></video>')
            page.wait_for_function("document.getElementById('v').readyState >= 2",
                                   timeout=15_000)
            page.evaluate("document.getElementById('v').play()")
            page.wait_for_function("document.getElementById('v').currentTime > 0.3",
                                   timeout=15_000)
            seen = page.evaluate("""(() => { const v = document.getElementById('v');
                return {duration: v.duration, width: v.videoWidth, height: v.videoHeight,
                        error: v.error ? v.error.code : null,
                        mp4: v.canPlayType('video/mp4; codecs="avc1.64001E"')}; })()""")
            browser.close()
    finally:
        server.shutdown()
    assert seen["error"] is None and seen["mp4"] in ("probably", "maybe"), seen
    assert (seen["width"], seen["height"]) == (424, 240)
    assert seen["duration"] == pytest.approx(3.0, abs=0.05)
