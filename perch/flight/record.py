"""Recording a flight (simulated or real) to an MCAP flight log.

:class:`FlightRecorder` writes what the flight loop saw and did to a
:class:`perch.logs.FlightLogWriter` (channels: :mod:`perch.logs.mcap_log`):

- each camera frame the estimator consumed (``/camera/image`` at its capture
  time), the attitude paired with it (``/perch/attitude`` at the same time, so
  ``perch replay`` reruns the estimator with exactly that attitude), its
  estimate (``/perch/estimate``), and, in simulation, the truth at the capture
  time (``/sim/truth``, ``uav_in_pattern`` as ``{x, y, z, yaw}``);
- each control step: the controller's output (``/perch/mode``), the velocity
  set-point sent (``/perch/setpoint``), the autopilot's newest attitude sample
  when it is new (``/perch/attitude``);
- every event (``/perch/events``, ``"source: text"``).

A flight must not stop because its log failed (a full disk): the first
:class:`~perch.logs.FlightLogError` is kept in :attr:`FlightRecorder.failed`
and later writes are skipped.

By default the writes (JPEG encoding above all, about 2 ms a frame) happen on
one background thread, in the order they were asked for, so that the flight
loop does not wait for them; the queue is bounded (a full queue makes the
caller wait rather than lose records). :meth:`FlightRecorder.close` drains it.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.logs import FlightLogError, FlightLogWriter
from perch.messages import Attitude, PoseEstimate, VehicleStatus, VelocitySetpoint
from perch.mission.types import ControllerOutput

__all__ = ["FlightRecorder"]

_log = logging.getLogger(__name__)


class FlightRecorder:
    """Writes a flight to ``writer`` (see the module docstring); :meth:`close` closes it.

    Times (s) must be >= 0 on the log's clock (the simulator's, or the companion
    computer's monotonic clock).
    """

    def __init__(self, writer: FlightLogWriter, *, background: bool = True,
                 max_queue: int = 512) -> None:
        self.writer = writer
        #: The first write error (then nothing more is written), or None.
        self.failed: str | None = None
        self._last_attitude_t = -1.0
        self.frames = 0
        self.steps = 0
        self._queue: queue.Queue[tuple[Any, tuple[Any, ...]] | None] | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._queue = queue.Queue(maxsize=max_queue)
            self._thread = threading.Thread(target=self._drain, name="perch-flight-log",
                                            daemon=True)
            self._thread.start()

    def _write(self, fn: Any, args: tuple[Any, ...]) -> None:
        if self.failed is not None:
            return
        try:
            fn(*args)
        except FlightLogError as exc:
            self.failed = str(exc)
            _log.error("flight log: %s; no more is recorded", exc)

    def _drain(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._write(*item)

    def _guard(self, fn: Any, *args: Any) -> None:
        if self.failed is not None:
            return
        if self._queue is None:
            self._write(fn, args)
        else:
            self._queue.put((fn, args))

    def frame(self, t_capture_s: float, image: NDArray[np.uint8], attitude: Attitude | None,
              estimate: PoseEstimate | None, truth: Mapping[str, Any] | None = None) -> None:
        """A frame the estimator consumed, its paired attitude, its estimate, the truth."""
        # A copy: the caller may reuse its buffer before the background write.
        self._guard(self.writer.write_frame, t_capture_s,
                    image.copy() if self._queue is not None else image)
        if attitude is not None:
            self._guard(self.writer.write_attitude, Attitude(t_capture_s, attitude.roll_rad,
                                                             attitude.pitch_rad))
        if estimate is not None:
            self._guard(self.writer.write_estimate, estimate)
        if truth is not None:
            self._guard(self.writer.write_truth, t_capture_s, truth)
        self.frames += 1

    def step(self, output: ControllerOutput, sent: VelocitySetpoint | None,
             status: VehicleStatus | None = None) -> None:
        """One control step: the controller's output, the set-point sent, a new attitude."""
        self._guard(self.writer.write_controller, output)
        if sent is not None:
            self._guard(self.writer.write_setpoint, sent)
        att = status.attitude if status is not None else None
        if att is not None and att.t_s > self._last_attitude_t and att.t_s >= 0:
            self._last_attitude_t = att.t_s
            self._guard(self.writer.write_attitude, att)
        self.steps += 1

    def truth(self, t_s: float, values: Mapping[str, Any]) -> None:
        """Simulator truth at ``t_s``."""
        self._guard(self.writer.write_truth, t_s, values)

    def event(self, t_s: float, source: str, text: str) -> None:
        self._guard(self.writer.write_event, max(t_s, 0.0), f"{source}: {text}")

    def close(self) -> None:
        """Write what is queued, then close the log (writes its index; idempotent)."""
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
            self._queue = None
        try:
            self.writer.close()
        except (FlightLogError, OSError) as exc:
            self.failed = self.failed or str(exc)
