"""Camera sources read through ``cv2.VideoCapture``.

One class for the four kinds of input users have, told apart by the spec:

- ``0``, ``"2"`` (an index) or ``/dev/video0``: a V4L2 device (``CAP_V4L2``);
- ``rtsp://...``, ``http(s)://...``, ``udp://...``, ``tcp://...``: a network
  stream (``CAP_FFMPEG``, with open and read timeouts);
- anything with ``" ! "`` ending in ``appsink``: a GStreamer pipeline
  (``CAP_GSTREAMER``; needs an OpenCV built with GStreamer, which the PyPI
  wheels are not);
- any other path: a video file (``CAP_FFMPEG``).

Live sources (devices, streams, pipelines) are grabbed continuously by a
background thread that keeps only the newest frame, so a slow reader gets
the latest image instead of an ever older buffered one (frames it never saw
are counted in ``stats.dropped``). Their ``t_s`` is ``time.monotonic()``
when ``grab()`` returned, minus ``latency_s``: an upper bound of the capture
time, on the clock the flight code uses. The drivers' own buffer timestamps
(``CAP_PROP_POS_MSEC`` on V4L2) are on clocks that differ between drivers and
backends, so they are not used. A frozen stream that repeats the very same
pixels is rejected as stale.

Video files are read frame by frame, never dropped; ``t_s`` is the frame's
presentation time (``CAP_PROP_POS_MSEC``, from 0), or ``index / fps`` where
the backend does not report it. A file that ends before the frame count in
its header raises one :class:`SourceError` (truncated or undecodable), then
reads return None.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2

from perch.sources.base import (
    RawFrame,
    SourceBase,
    SourceError,
    SourceOpenError,
    SourceTimeout,
)
from perch.sources.redact import redact_credentials

__all__ = ["CaptureSpec", "OpenCVSource", "parse_spec"]

Kind = Literal["device", "stream", "gstreamer", "file"]

_URL = re.compile(r"^(rtsp|rtsps|rtmp|http|https|udp|tcp|srt)://", re.IGNORECASE)


@dataclass(frozen=True)
class CaptureSpec:
    """What a spec string means: the kind of input, what to open (``target``, with any
    credentials), and how; ``name`` is what is shown, without credentials."""

    kind: Kind
    target: str | int
    api: int
    name: str

    @property
    def live(self) -> bool:
        return self.kind != "file"


def parse_spec(spec: str | int) -> CaptureSpec:
    """Classify a camera spec (see the module docstring); raises :class:`SourceOpenError`."""
    v4l2 = cv2.CAP_V4L2 if hasattr(cv2, "CAP_V4L2") else cv2.CAP_ANY
    if isinstance(spec, bool) or not isinstance(spec, int | str):
        raise SourceOpenError(f"camera spec must be a device index, path, URL or pipeline, "
                              f"got {spec!r}")
    if isinstance(spec, int) or spec.strip().isdigit():
        index = int(spec)
        return CaptureSpec("device", index, v4l2, f"camera {index}")
    text = spec.strip()
    if not text:
        raise SourceOpenError("camera spec is empty")
    if _URL.match(text):
        return CaptureSpec("stream", text, cv2.CAP_FFMPEG, redact_credentials(text))
    if " ! " in text or text.endswith("appsink") or "appsink" in text.split("!")[-1]:
        return CaptureSpec("gstreamer", text, cv2.CAP_GSTREAMER, "gstreamer pipeline")
    if text.startswith("/dev/"):
        return CaptureSpec("device", text, v4l2, text)
    return CaptureSpec("file", text, cv2.CAP_FFMPEG, redact_credentials(Path(text).name))


def _check_openable(spec: CaptureSpec) -> None:
    if spec.kind == "device" and isinstance(spec.target, str):
        if not Path(spec.target).exists():
            raise SourceOpenError(f"{spec.target}: no such video device (is the camera "
                                  f"connected? `v4l2-ctl --list-devices` lists them)")
    if spec.kind == "file":
        path = Path(str(spec.target))
        if not path.exists():
            raise SourceOpenError(f"{path}: no such video file")
        if path.is_dir():
            raise SourceOpenError(f"{path}: is a folder; read it with FolderSource "
                                  f"(perch.sources.open_source does)")
    if spec.kind == "gstreamer":
        if not cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
            raise SourceOpenError(
                "gstreamer pipeline: this OpenCV build has no GStreamer support "
                "(the opencv-python wheels from PyPI have none); use an OpenCV built "
                "with GStreamer, or give a device, file or URL")
        if "appsink" not in str(spec.target):
            raise SourceOpenError("gstreamer pipeline: it must end in an appsink "
                                  "(e.g. '... ! videoconvert ! appsink')")


class OpenCVSource(SourceBase):
    """A device, stream, GStreamer pipeline or video file (see the module docstring).

    spec : device index or path, URL, pipeline, or file path (:func:`parse_spec`).
    size : ``(width_px, height_px)`` to request from a device and to require of
        every frame (the calibration's size); None takes what the source gives.
    rate_hz : frame rate to request from a device; otherwise the source's own.
    latency_s : known delay from exposure to the end of ``grab()`` (s), subtracted
        from live timestamps.
    open_timeout_s, stream_timeout_s : network streams only: how long FFmpeg may
        wait to connect, and for data before it gives up on a stalled stream
        (a stalled stream is reported by :meth:`read` after its own ``timeout_s``
        anyway; this bounds how long the grab thread stays blocked).
    """

    def __init__(self, spec: str | int, *, size: tuple[int, int] | None = None,
                 rate_hz: float | None = None, latency_s: float = 0.0,
                 open_timeout_s: float = 10.0, stream_timeout_s: float = 2.0) -> None:
        self.spec = parse_spec(spec)
        if not (0.0 <= latency_s < 10.0):
            raise ValueError(f"{self.spec.name}: latency_s must be within 0..10 s, "
                             f"got {latency_s!r}")
        for label, value in (("open_timeout_s", open_timeout_s),
                             ("stream_timeout_s", stream_timeout_s)):
            if not (0.0 < value <= 600.0):
                raise ValueError(f"{self.spec.name}: {label} must be within 0..600 s, "
                                 f"got {value!r}")
        self._stream_params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, round(open_timeout_s * 1000),
                               cv2.CAP_PROP_READ_TIMEOUT_MSEC, round(stream_timeout_s * 1000)]
        super().__init__(self.spec.name, size=size, rate_hz=rate_hz,
                         clock="monotonic" if self.spec.live else "media",
                         reject_identical=self.spec.live)
        self._requested_size = size
        self._requested_rate_hz = rate_hz
        self._latency_s = float(latency_s)
        self._cap: Any = None
        # file state
        self._count = 0
        self._frames_expected = 0
        self._ended = False
        # live state, shared with the grab thread under _cond
        self._cond = threading.Condition()
        self._latest: RawFrame | None = None
        self._grab_failures = 0
        self._thread_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- open / close --------------------------------------------------------------------------

    def _open(self) -> None:
        spec = self.spec
        _check_openable(spec)
        if spec.kind == "stream":
            cap = cv2.VideoCapture(spec.target, spec.api, self._stream_params)
        else:
            cap = cv2.VideoCapture(spec.target, spec.api)
        if not cap.isOpened():
            cap.release()
            hint = {
                "device": " (busy, or no permission: is the user in the 'video' group?)",
                "stream": " (unreachable, wrong URL or credentials)",
                "gstreamer": " (check the pipeline with gst-launch-1.0)",
                "file": " (not a video OpenCV's FFmpeg can decode)",
            }[spec.kind]
            raise SourceOpenError(f"{spec.name}: cannot open{hint}")
        if spec.kind == "device":
            if self._requested_size is not None:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self._requested_size[0])
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self._requested_size[1])
            if self._requested_rate_hz is not None:
                cap.set(cv2.CAP_PROP_FPS, self._requested_rate_hz)
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if self._requested_size is not None and width > 0 and height > 0 \
                and (width, height) != self._requested_size:
            cap.release()
            raise SourceOpenError(
                f"{spec.name}: gives {width}x{height} frames, expected "
                f"{self._requested_size[0]}x{self._requested_size[1]} (the calibration's size)")
        if self._size is None and width > 0 and height > 0:
            self._size = (width, height)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if self._rate_hz is None and 0.0 < fps < 1000.0:
            self._rate_hz = fps
        self._frames_expected = max(0, int(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        self._cap = cap
        if spec.live:
            self._thread = threading.Thread(target=self._grab_loop, name=f"grab {spec.name}",
                                            daemon=True)
            self._thread.start()

    def _close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            # The thread owns the capture and releases it; a grab blocked on a dead
            # device is left to time out inside OpenCV rather than released under it.
            self._thread.join(timeout=2.0)
            self._thread = None
        elif self._cap is not None:
            self._cap.release()
        self._cap = None

    # -- files ---------------------------------------------------------------------------------

    def _next(self, timeout_s: float) -> RawFrame | None:
        if self.spec.live:
            return self._next_live(timeout_s)
        if self._ended:
            return None
        ok, image = self._cap.read()
        if not ok:
            self._ended = True
            # Frame counts from headers can be one off; more than that is a real loss.
            if self._frames_expected and self._count < self._frames_expected - 1:
                raise SourceError(f"{self.name}: the video ended after {self._count} of "
                                  f"{self._frames_expected} frames (truncated or undecodable)")
            return None
        index = self._count
        self._count += 1
        t_s = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
        if index > 0 and t_s <= 0.0 and self._rate_hz:
            t_s = index / self._rate_hz  # backend without presentation times
        return RawFrame(image, round(t_s, 9), index)

    # -- live ----------------------------------------------------------------------------------

    def _grab_loop(self) -> None:
        cap = self._cap
        seq = 0
        try:
            while not self._stop.is_set():
                ok = cap.grab()
                t_s = time.monotonic() - self._latency_s
                if not ok:
                    with self._cond:
                        self._grab_failures += 1
                        failures = self._grab_failures
                    time.sleep(min(0.005 * failures, 0.1))  # a dead device: do not spin
                    continue
                ok, image = cap.retrieve()
                with self._cond:
                    self._grab_failures = 0
                    if self._latest is not None:
                        self._counts["dropped"] += 1
                    self._latest = RawFrame(image if ok else None, t_s, seq)
                    seq += 1
                    self._cond.notify_all()
        except BaseException as exc:  # reported by the next read
            with self._cond:
                self._thread_error = exc
                self._cond.notify_all()
        finally:
            cap.release()

    def _next_live(self, timeout_s: float) -> RawFrame | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None and self._thread_error is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    failures = self._grab_failures
                    why = f"; the last {failures} grabs failed" if failures else ""
                    raise SourceTimeout(f"{self.name}: no new frame for {timeout_s:.2f} s{why}")
                self._cond.wait(remaining)
            if self._thread_error is not None:
                raise SourceError(f"{self.name}: capture failed: {self._thread_error!r}")
            raw, self._latest = self._latest, None
        return raw
