"""Clock offset from MAVLink ``TIMESYNC`` round trips, as MAVROS and MAVSDK measure it.

A request is ``TIMESYNC(tc1=0, ts1=t1)``, ``t1`` our clock in ns. ArduPilot answers
(``GCS_MAVLINK::handle_timesync``, ``libraries/GCS_MAVLink/GCS_Common.cpp``) with
``tc1`` = its boot clock in ns when the request arrived (``micros64() * 1000``) and
``ts1`` = the request's ``t1``, echoed; PX4 answers the same way. The reply arrives at
our ``t4``. Then ``rtt = t4 - t1`` and, taking the vehicle's stamp halfway through the
round trip, ``local = boot + offset`` with ``offset = (t1 + t4) / 2 - tc1``; its error
is at most ``rtt / 2`` (all of the delay on one leg). :class:`TimesyncEstimator` keeps
the last ``window`` samples and uses the one with the smallest round trip.

Pure: no link, no threads; the adapter (:mod:`perch.autopilot.mavlink`) sends the
requests and feeds the replies.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

__all__ = ["ClockSyncInfo", "TimesyncEstimator", "TimesyncReply", "TimesyncSample"]


class TimesyncReply(Enum):
    """What :meth:`TimesyncEstimator.reply` made of one TIMESYNC reply."""

    TAKEN = "taken"          # a round-trip sample
    NOT_OURS = "not_ours"    # ts1 is not one of our pending requests (another's, or old)
    BAD = "bad"              # tc1 <= 0, or a round trip < 0 or > max_rtt_s


@dataclass(frozen=True)
class TimesyncSample:
    """One round trip. offset_s : ``local - boot`` (s); rtt_s : round trip (s);
    local_s : when the reply arrived (our clock, s)."""

    offset_s: float
    rtt_s: float
    local_s: float


@dataclass(frozen=True)
class ClockSyncInfo:
    """How the adapter relates the autopilot's boot clock to its own.

    source : ``"timesync"`` (TIMESYNC round trips), ``"timestamps"`` (the minimum-delay
        filter over message timestamps: no TIMESYNC reply in the window), or ``"none"``
        (nothing received yet, or ``clock="vehicle"``: no offset is needed).
    offset_s : ``local = boot + offset_s`` (s), or None.
    rtt_s : the round trip of the TIMESYNC sample in use (s), None unless ``"timesync"``.
    """

    source: str
    offset_s: float | None
    rtt_s: float | None


class TimesyncEstimator:
    """The offset from the smallest-round-trip sample of the last ``window`` replies.

    window : replies kept (at one request a second, seconds of history).
    max_age_s : samples older than this (s, our clock) are not used: with none left,
        :meth:`best` is None and the caller falls back to its other estimate.
    max_rtt_s : a longer round trip is refused (``BAD``): an answer to a request lost
        in a queue tells nothing useful.
    pending_max : requests remembered while waiting for their replies.
    """

    def __init__(self, window: int = 10, max_age_s: float = 30.0, max_rtt_s: float = 1.0,
                 pending_max: int = 16) -> None:
        for name, value in (("window", window), ("pending_max", pending_max)):
            if int(value) != value or value < 1:
                raise ValueError(f"TimesyncEstimator.{name} must be a whole number >= 1, "
                                 f"got {value!r}")
        for name, fvalue in (("max_age_s", max_age_s), ("max_rtt_s", max_rtt_s)):
            if not (math.isfinite(fvalue) and fvalue > 0):
                raise ValueError(f"TimesyncEstimator.{name} must be > 0, got {fvalue!r}")
        self.max_age_s = float(max_age_s)
        self.max_rtt_s = float(max_rtt_s)
        self._samples: deque[TimesyncSample] = deque(maxlen=int(window))
        self._pending: deque[int] = deque(maxlen=int(pending_max))
        self._last_ts1 = 0

    def request(self, local_s: float) -> int:
        """The ``ts1`` (ns, > 0, increasing) to send now, at ``local_s``; remembered."""
        ts1 = max(round(local_s * 1e9), self._last_ts1 + 1, 1)
        self._last_ts1 = ts1
        self._pending.append(ts1)
        return ts1

    def reply(self, tc1_ns: int, ts1_ns: int, local_s: float) -> TimesyncReply:
        """Take one reply (``tc1`` != 0) that arrived at ``local_s``."""
        if ts1_ns not in self._pending:
            return TimesyncReply.NOT_OURS
        self._pending.remove(ts1_ns)
        t1 = ts1_ns * 1e-9
        rtt = local_s - t1
        if tc1_ns <= 0 or not (-1e-6 <= rtt <= self.max_rtt_s):  # ts1 is rounded to 1 ns
            return TimesyncReply.BAD
        rtt = max(rtt, 0.0)
        offset = 0.5 * (t1 + local_s) - tc1_ns * 1e-9
        self._samples.append(TimesyncSample(offset_s=offset, rtt_s=rtt, local_s=local_s))
        return TimesyncReply.TAKEN

    def best(self, local_s: float) -> TimesyncSample | None:
        """The smallest-round-trip sample no older than ``max_age_s`` at ``local_s``."""
        fresh = [s for s in self._samples if local_s - s.local_s <= self.max_age_s]
        return min(fresh, key=lambda s: s.rtt_s) if fresh else None

    def reset(self) -> None:
        """Forget every sample and pending request (the autopilot rebooted)."""
        self._samples.clear()
        self._pending.clear()
