"""Videos that browsers and players open: H.264 in MP4, time-stamped frames.

:class:`VideoWriter` encodes BGR frames with PyAV (``av``: FFmpeg bindings whose
wheels bundle FFmpeg and libx264) as H.264 (:data:`VIDEO_CODEC`), pixel format
``yuv420p`` (what browsers decode), ``movflags=+faststart`` (the index at the
front: playback starts before the whole file is loaded), even width and height
(a frame of odd size is padded by one repeated row or column).

Each frame carries its time: frame k is shown from its ``t_s`` until the next
frame's, the last one until ``end_s`` given to :meth:`VideoWriter.close` (or
one median frame interval), the first from the video's start, ``start_s``. So
the video plays in real time whatever frames were left out, its clock is the
run's (at player time 12.3 s the video shows what happened at ``start_s`` +
12.3 s), and its duration is ``end_s - start_s``. Times are kept to the
millisecond (:data:`TIME_BASE_S`).
"""

from __future__ import annotations

import statistics
from collections import deque
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.checks import is_finite_number
from perch.errors import PerchError

__all__ = ["PIXEL_FORMAT", "TIME_BASE_S", "VIDEO_CODEC", "X264_PRESETS", "VideoError",
           "VideoWriter"]

#: The encoder (PyAV's wheels bundle libx264).
VIDEO_CODEC = "libx264"
#: 4:2:0 chroma: the H.264 profile browsers play.
PIXEL_FORMAT = "yuv420p"
#: x264's speed/size presets, fastest first (``medium`` is x264's default).
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                "slower", "veryslow", "placebo")
#: Frame time stamps are integers in this unit, s.
TIME_BASE_S = Fraction(1, 1000)


class VideoError(PerchError, ValueError):
    """A video cannot be written (bad frame, bad time, encoder failure); names the file."""


class VideoWriter:
    """Writes time-stamped BGR frames to an H.264 MP4 (see the module docstring).

    path : the ``.mp4`` file (created at the first frame; an existing one is replaced).
    crf : x264 constant rate factor, 0..51 (lower: better and bigger; 23 is x264's
        default).
    preset : x264 speed/size preset, one of :data:`X264_PRESETS` (``"medium"`` is x264's
        default).
    start_s : the time (s, the frames' clock) the video starts at.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | Path, *, crf: int = 23, preset: str = "medium",
                 start_s: float = 0.0) -> None:
        self.path = Path(path)
        if isinstance(crf, bool) or not (isinstance(crf, int) and 0 <= crf <= 51):
            raise VideoError(f"{self.path}: crf must be an integer 0..51, got {crf!r}")
        if preset not in X264_PRESETS:
            raise VideoError(f"{self.path}: preset must be one of {', '.join(X264_PRESETS)}, "
                             f"got {preset!r}")
        if not np.isfinite(start_s):
            raise VideoError(f"{self.path}: start_s must be finite, got {start_s!r}")
        self.crf = crf
        self.preset = preset
        self.start_s = float(start_s)
        self.frames_written = 0
        self._container: Any = None
        self._stream: Any = None
        self._size: tuple[int, int] | None = None  # (width, height) as given
        self._pending_frame: tuple[Any, int] | None = None  # (av frame, pts) not yet encoded
        self._pts: list[int] = []
        self._last_t_s: float | None = None
        self._duration_by_pts: dict[int, int] = {}
        self._packets: deque[Any] = deque()
        self._closed = False

    # -- life cycle ----------------------------------------------------------------------------

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _open(self, width: int, height: int) -> None:
        import av  # here, not at the top: PyAV loads FFmpeg, which a run without video skips

        try:
            self._container = av.open(str(self.path), "w", format="mp4",
                                      options={"movflags": "+faststart"})
            stream = self._container.add_stream(VIDEO_CODEC)
            stream.width, stream.height = width + width % 2, height + height % 2
            stream.pix_fmt = PIXEL_FORMAT
            stream.time_base = TIME_BASE_S
            stream.codec_context.time_base = TIME_BASE_S
            stream.options = {"crf": str(self.crf), "preset": self.preset}
            # No B-frames: decode order is display order, so MP4's sample durations
            # (taken from decode times) are the frames' own and the last one's is ours.
            stream.codec_context.max_b_frames = 0
            self._stream = stream
        except (av.FFmpegError, OSError, ValueError) as exc:
            self._abort()
            raise VideoError(f"{self.path}: cannot write an H.264 video: {exc}") from None

    def _abort(self) -> None:
        import av

        if self._container is not None:
            try:
                self._container.close()
            except (av.FFmpegError, OSError):
                pass
        self._container = None
        self._closed = True

    # -- frames --------------------------------------------------------------------------------

    def write(self, bgr: NDArray[np.uint8], t_s: float) -> None:
        """Add a frame (H, W, 3) BGR uint8 shown from ``t_s`` (s, the run's clock): times
        must increase by at least 1 ms and not precede ``start_s``."""
        import av

        if self._closed:
            raise VideoError(f"{self.path}: the video is closed")
        image = np.asarray(bgr)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 \
                or min(image.shape[:2]) < 2:
            raise VideoError(f"{self.path}: a frame must be (H >= 2, W >= 2, 3) BGR uint8, "
                             f"got {image.dtype} {image.shape}")
        if not (is_finite_number(t_s) and t_s >= self.start_s):
            raise VideoError(f"{self.path}: frame time must be finite and >= start_s "
                             f"({self.start_s} s), got {t_s!r}")
        height, width = image.shape[:2]
        if self._size is None:
            self._open(width, height)
            self._size = (width, height)
        elif self._size != (width, height):
            raise VideoError(f"{self.path}: frame of {width}x{height} px in a video of "
                             f"{self._size[0]}x{self._size[1]} px")
        pts = round((t_s - self.start_s) / TIME_BASE_S)
        if self._last_t_s is not None and pts <= round((self._last_t_s - self.start_s)
                                                       / TIME_BASE_S):
            raise VideoError(f"{self.path}: frame times must increase by >= 1 ms: {t_s!r} s "
                             f"after {self._last_t_s!r} s")
        self._last_t_s = float(t_s)
        if not self._pts:
            pts = 0  # the first frame is shown from the start
        if width % 2 or height % 2:
            image = np.asarray(cv2.copyMakeBorder(image, 0, height % 2, 0, width % 2,
                                                  cv2.BORDER_REPLICATE), dtype=np.uint8)
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")
        frame.pts = pts
        frame.time_base = TIME_BASE_S
        # The new frame is pending before the previous one goes to the encoder: a stop
        # (SIGTERM raises in Python code) between the two then never leaves a frame that
        # was already encoded pending, which close() would encode again (the same pts:
        # FFmpeg's "Invalid argument").
        previous, self._pending_frame = self._pending_frame, (frame, pts)
        self._pts.append(pts)
        self.frames_written += 1
        if previous is not None:
            self._duration_by_pts[previous[1]] = pts - previous[1]
            self._encode(previous[0])

    def _encode(self, frame: Any) -> None:
        import av

        try:
            self._packets.extend(self._stream.encode(frame))
            # A packet is muxed once its frame's duration (the next frame's time) is known.
            while self._packets and self._packets[0].pts in self._duration_by_pts:
                packet = self._packets.popleft()
                packet.duration = self._duration_by_pts[packet.pts]
                self._container.mux(packet)
        except (av.FFmpegError, OSError, ValueError) as exc:
            self._abort()
            raise VideoError(f"{self.path}: encoding failed: {exc}") from None

    @property
    def duration_s(self) -> float:
        """Playback length so far (s): start to the last frame's time."""
        return float(self._pts[-1] * TIME_BASE_S) if self._pts else 0.0

    def close(self, end_s: float | None = None) -> Path | None:
        """Finish the file; the last frame lasts until ``end_s`` (s, the run's clock; default:
        one median frame interval). Returns the path, None if no frame was written."""
        import av

        if self._closed:
            return self.path if self.frames_written else None
        if self._pending_frame is None:
            self._closed = True
            return None
        last = self._pts[-1]
        intervals = np.diff(self._pts)
        default = round(statistics.median(intervals.tolist())) if len(intervals) else 100
        if end_s is not None:
            end = round((end_s - self.start_s) / TIME_BASE_S)
            if not np.isfinite(end_s) or end <= last:
                self._abort()
                raise VideoError(f"{self.path}: end_s must be after the last frame "
                                 f"({float(last * TIME_BASE_S) + self.start_s} s), "
                                 f"got {end_s!r}")
            default = end - last
        self._duration_by_pts[last] = default
        self._encode(self._pending_frame[0])
        self._pending_frame = None
        self._encode(None)
        try:
            self._container.close()
        except (av.FFmpegError, OSError) as exc:
            raise VideoError(f"{self.path}: cannot finish the video: {exc}") from None
        finally:
            self._container = None
            self._closed = True
        return self.path
