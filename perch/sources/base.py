"""What every camera source delivers, and how it fails.

A source is a context manager; :meth:`FrameSource.read` returns the next
:class:`Frame`, ``None`` at the end of a finite stream (a video file, a
folder, a simulation of fixed length), and raises a :class:`SourceError`
subclass for everything else:

- :class:`SourceOpenError`: the device, file, URL or pipeline cannot be opened;
- :class:`SourceTimeout`: no new frame within ``timeout_s`` (a live source
  stopped delivering); the source stays usable, the next read may succeed;
- :class:`CorruptFrameError`: a frame was dropped because it was missing,
  empty, of the wrong size or dtype, or could not be decoded; reading goes on
  with the next frame;
- :class:`StaleFrameError`: the source repeated a frame (same index, a
  timestamp that did not increase, or for a live source the very same
  pixels): a stale frame is never handed out as new.

Every message names the source, never its credentials
(:mod:`perch.sources.redact`). :attr:`FrameSource.stats` counts what
happened. Timestamps are seconds; which clock they are on is the source's
:attr:`FrameSource.clock`:

- ``"monotonic"``: ``time.monotonic()`` of this process when the frame was
  grabbed (live sources), the clock the flight code runs on;
- ``"media"``: the stream's own presentation time, from 0 at the first frame
  (video files);
- ``"sidecar"``: the times listed in a folder's timestamp file, or
  ``index / rate_hz`` from a nominal rate;
- ``"sim"``: the simulator's clock.
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from perch.errors import PerchError
from perch.sources.redact import redact_credentials

__all__ = [
    "Clock",
    "CorruptFrameError",
    "Frame",
    "FrameSource",
    "SourceBase",
    "SourceError",
    "SourceOpenError",
    "SourceStats",
    "SourceTimeout",
    "StaleFrameError",
    "check_image",
]

Clock = Literal["monotonic", "media", "sidecar", "sim"]


class SourceError(PerchError, RuntimeError):
    """A camera source failed; the message names the source (without credentials:
    every message goes through :func:`~perch.sources.redact.redact_credentials`)."""

    def __init__(self, message: str) -> None:
        super().__init__(redact_credentials(str(message)))


class SourceOpenError(SourceError):
    """The source cannot be opened (no such device or file, unsupported backend)."""


class SourceTimeout(SourceError):
    """No new frame arrived within the timeout."""


class CorruptFrameError(SourceError):
    """A frame was missing, empty, undecodable, or of the wrong size or dtype."""


class StaleFrameError(SourceError):
    """The source repeated a frame already delivered."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image.

    image : (H, W) gray or (H, W, 3) BGR, uint8 (OpenCV's layout).
    t_s : capture time, seconds, on the source's ``clock``.
    index : the frame's number in its stream, strictly increasing
        (gaps mean frames were dropped or skipped).
    source : the name of the source that delivered it.
    """

    image: NDArray[np.uint8]
    t_s: float
    index: int
    source: str

    @property
    def size(self) -> tuple[int, int]:
        """``(width_px, height_px)``."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass(frozen=True)
class SourceStats:
    """Counts since the source was opened."""

    delivered: int = 0
    corrupt: int = 0
    stale: int = 0
    timeouts: int = 0
    dropped: int = 0  # live sources: frames grabbed but replaced by a newer one before a read


@runtime_checkable
class FrameSource(Protocol):
    """What the flight code reads camera frames from (see the module docstring)."""

    @property
    def name(self) -> str:
        """A short human-readable name (device path, file name, URL without credentials)."""
        ...

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width_px, height_px)`` of every frame, or None until the first frame."""
        ...

    @property
    def rate_hz(self) -> float | None:
        """The nominal frame rate, or None when unknown."""
        ...

    @property
    def clock(self) -> Clock:
        """Which clock ``Frame.t_s`` is on."""
        ...

    @property
    def stats(self) -> SourceStats: ...

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame, None at the end of the stream; raises :class:`SourceError`."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> FrameSource: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None: ...


def check_image(image: Any, size: tuple[int, int] | None) -> str | None:
    """Why ``image`` is not a usable frame (None if it is).

    Usable: a numpy uint8 array, (H, W) or (H, W, 3), non-empty, and
    ``(W, H) == size`` when ``size`` is given.
    """
    if image is None:
        return "no image (decode failure)"
    if not isinstance(image, np.ndarray):
        return f"not an image array: {type(image).__name__}"
    if image.size == 0:
        return f"empty image of shape {image.shape}"
    if image.dtype != np.uint8:
        return f"dtype {image.dtype}, expected uint8"
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        return f"shape {image.shape}, expected (H, W) or (H, W, 3)"
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return f"size {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]}"
    return None


@dataclass(frozen=True, eq=False)
class RawFrame:
    """What a source implementation produces before the checks of :class:`SourceBase`."""

    image: Any
    t_s: float
    index: int
    what: str = ""  # where it came from, for messages (a file name)


class SourceBase(ABC):
    """Shared checks: open/closed state, corrupt and stale frames, statistics.

    Subclasses implement :meth:`_next` (one raw frame, None at the end) and
    optionally :meth:`_open` and :meth:`_close`; :meth:`read` validates what
    ``_next`` returns and raises the right :class:`SourceError`.
    """

    def __init__(self, name: str, *, size: tuple[int, int] | None, rate_hz: float | None,
                 clock: Clock, reject_identical: bool = False) -> None:
        name = redact_credentials(name)  # it is printed and recorded
        if size is not None:
            if (len(size) != 2 or not all(isinstance(v, int) and v > 0 for v in size)):
                raise ValueError(f"{name}: size must be (width_px, height_px) positive "
                                 f"integers, got {size!r}")
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"{name}: rate_hz must be a positive number, got {rate_hz!r}")
        self._name = name
        self._size = size
        self._rate_hz = rate_hz
        self._clock: Clock = clock
        self._reject_identical = reject_identical
        self._last_index: int | None = None
        self._last_t_s: float | None = None
        self._last_digest: bytes | None = None
        self._counts = {"delivered": 0, "corrupt": 0, "stale": 0, "timeouts": 0, "dropped": 0}
        self._is_open = False
        self._closed = False

    # -- the FrameSource properties ---------------------------------------------------------

    @property
    def name(self) -> str:
        return self._name

    @property
    def size(self) -> tuple[int, int] | None:
        return self._size

    @property
    def rate_hz(self) -> float | None:
        return self._rate_hz

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def stats(self) -> SourceStats:
        return SourceStats(**self._counts)

    # -- life cycle ----------------------------------------------------------------------------

    def open(self) -> None:
        """Open the underlying device or file (done by ``with`` and the first read)."""
        if self._closed:
            raise SourceError(f"{self._name}: the source is closed")
        if not self._is_open:
            self._open()
            self._is_open = True

    def close(self) -> None:
        if self._is_open:
            self._close()
        self._is_open = False
        self._closed = True

    def __enter__(self) -> SourceBase:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device; raise :class:`SourceOpenError` naming it."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the device."""

    @abstractmethod
    def _next(self, timeout_s: float) -> RawFrame | None:
        """The next raw frame, None at the end; may raise :class:`SourceError`."""

    # -- reading -------------------------------------------------------------------------------

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next valid frame; None at the end of a finite stream.

        timeout_s : how long to wait for a live source's next frame (s);
            finite sources return at once.
        Raises :class:`SourceTimeout`, :class:`CorruptFrameError`,
        :class:`StaleFrameError` (after which reading may go on) or
        :class:`SourceError`.
        """
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"{self._name}: timeout_s must be a non-negative number, "
                             f"got {timeout_s!r}")
        self.open()
        try:
            raw = self._next(timeout_s)
        except SourceTimeout:
            self._counts["timeouts"] += 1
            raise
        except CorruptFrameError:
            self._counts["corrupt"] += 1
            raise
        if raw is None:
            return None
        where = f"{self._name}{': ' + raw.what if raw.what else ''} (frame {raw.index})"
        reason = check_image(raw.image, self._size)
        if reason is None and not math.isfinite(raw.t_s):
            reason = f"timestamp {raw.t_s!r} is not finite"
        if reason is not None:
            self._counts["corrupt"] += 1
            raise CorruptFrameError(f"{where}: corrupt frame dropped: {reason}")
        stale = self._stale_reason(raw)
        if stale is not None:
            self._counts["stale"] += 1
            raise StaleFrameError(f"{where}: stale frame dropped: {stale}")
        image: NDArray[np.uint8] = raw.image
        if self._size is None:
            self._size = (int(image.shape[1]), int(image.shape[0]))
        self._last_index, self._last_t_s = raw.index, float(raw.t_s)
        self._counts["delivered"] += 1
        return Frame(image=image, t_s=float(raw.t_s), index=raw.index, source=self._name)

    def _stale_reason(self, raw: RawFrame) -> str | None:
        if self._last_index is not None and raw.index <= self._last_index:
            return f"index {raw.index} after {self._last_index}"
        if self._last_t_s is not None and raw.t_s <= self._last_t_s:
            return f"timestamp {raw.t_s:.6f} s does not increase (last {self._last_t_s:.6f} s)"
        if self._reject_identical:
            digest = _digest(raw.image)
            same = digest == self._last_digest
            self._last_digest = digest
            if same:
                return "the same pixels as the previous frame"
        return None


def _digest(image: NDArray[np.uint8]) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()
