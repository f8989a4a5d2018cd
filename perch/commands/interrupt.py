"""SIGTERM takes the same path as Ctrl-C, so that a stopped command finishes its files.

By default SIGTERM ends Python at once: no ``finally``, no closed MCAP log, no
playable video, no partial report. Inside :func:`sigterm_as_interrupt` it raises
:class:`Terminated`, a :class:`KeyboardInterrupt`, in the main thread, so the
code that already finishes its outputs on Ctrl-C does so on SIGTERM too.
:func:`exit_status` gives the shell's convention (128 + signal number).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["Terminated", "exit_status", "signal_name", "sigterm_as_interrupt"]


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived while :func:`sigterm_as_interrupt` was active."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` inside the block; the previous handler is
    restored after it. Outside the main thread (where Python cannot set handlers)
    it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def signal_name(exc: KeyboardInterrupt) -> str:
    """``"SIGTERM"`` for :class:`Terminated`, ``"SIGINT"`` (Ctrl-C) otherwise."""
    return "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"


def exit_status(exc: KeyboardInterrupt) -> int:
    """128 + the signal's number: 143 for SIGTERM, 130 for SIGINT."""
    return 128 + int(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
