"""Camera sources: devices, video files, streams, folders of images (the simulated camera
is :class:`perch.sim.source.SimulatedSource`).

Every source follows :class:`FrameSource`: a context manager whose
``read(timeout_s)`` returns the next :class:`Frame` (image, capture time,
index, source name), None at the end, and raises a :class:`SourceError`
naming the source for a timeout, a corrupt frame or a stale (repeated) one.
:func:`open_source` turns what a user types (``--camera``) into a source.
"""

from __future__ import annotations

from pathlib import Path

from perch.sources.base import (
    Clock,
    CorruptFrameError,
    Frame,
    FrameSource,
    SourceBase,
    SourceError,
    SourceOpenError,
    SourceStats,
    SourceTimeout,
    StaleFrameError,
    check_image,
)
from perch.sources.folder import FolderSource, load_timestamps
from perch.sources.opencv import CaptureSpec, OpenCVSource, parse_spec
from perch.sources.redact import REDACTED, redact_credentials

__all__ = [
    "REDACTED",
    "CaptureSpec",
    "Clock",
    "CorruptFrameError",
    "FolderSource",
    "Frame",
    "FrameSource",
    "OpenCVSource",
    "SourceBase",
    "SourceError",
    "SourceOpenError",
    "SourceStats",
    "SourceTimeout",
    "StaleFrameError",
    "check_image",
    "load_timestamps",
    "open_source",
    "parse_spec",
    "redact_credentials",
]


def open_source(spec: str | int, *, size: tuple[int, int] | None = None,
                rate_hz: float | None = None) -> SourceBase:
    """The source a user means by ``spec``: a folder of images, or anything
    :class:`OpenCVSource` reads (device index or path, URL, pipeline, video file).

    size : ``(width_px, height_px)`` every frame must have (the calibration's).
    rate_hz : a device's requested rate, or a folder's rate when it has no sidecar.
    """
    if isinstance(spec, str) and Path(spec).is_dir():
        return FolderSource(spec, rate_hz=rate_hz, size=size)
    return OpenCVSource(spec, size=size, rate_hz=rate_hz)
