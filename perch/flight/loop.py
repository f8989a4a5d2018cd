"""The onboard control step that the simulator and a real flight share.

:class:`FlightLoop` is the glue between the boxes of the pipeline (``DESIGN.md``)::

    camera frame (image, capture time) --> process_frame: attitude_at(capture time) + estimator
                                                                   |
    autopilot.status() --> step(t_s, newest estimate) --> HighLevelController.step --> apply
                                                                                         |
                        TAKEOFF -> arm_and_takeoff, SEND_VELOCITY -> send_velocity,       v
                        LAND -> land, HOLD -> hold, NONE -> nothing                  Autopilot

It knows nothing of where frames, estimates or the autopilot come from: the
closed-loop simulator (:mod:`perch.sim.runner`, with a
:class:`~perch.sim.autopilot.SimAutopilot` or a
:class:`~perch.autopilot.mavlink.MavlinkAutopilot` on loopback) and ``perch fly``
(a camera and a real vehicle) run this same code. Times are seconds on the
autopilot adapter's clock (``Autopilot.time_s``): the capture times of frames,
the control step times and ``VehicleStatus.t_s`` must all be on it.

Frames: :meth:`FlightLoop.process_frame` pairs the image with
``autopilot.attitude_at(capture time)``; a frame without an attitude there (too
old for the history, or newer than the last sample that arrived) gives no
estimate, and says so (an event once per run of such frames; every
:class:`FrameEstimate` carries the reason); so does a lookup that raises (the
adapter's error is in the reason: a frame is skipped, the flight goes on).

Commands: the controller's action is applied at once. A refused command
(:class:`~perch.autopilot.base.AutopilotError`) becomes an event, once per
distinct refusal, and the step reports what was applied and what was sent.
A real autopilot's take-off blocks until the height is reached (seconds); with
``background_commands=True`` take-off and LAND run on a worker thread while the
loop goes on stepping (velocity set-points are not sent meanwhile, and a LAND
asked for during a take-off follows it). The simulator keeps them synchronous,
so its runs stay deterministic.

:meth:`FlightLoop.shutdown` leaves the vehicle in a safe mode: it stops
commanding and either holds (a zero set-point; over MAVLink the vehicle is then
released to the autopilot's position hold, see ``perch fly``) or lands.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from perch.autopilot.base import Autopilot, AutopilotError
from perch.messages import Attitude, PoseEstimate, VehicleStatus, VelocitySetpoint
from perch.mission.types import Action, ControllerOutput
from perch.vision import FrameResult, PoseEstimator

__all__ = ["ControllerLike", "FlightEvent", "FlightLoop", "FlightStep", "FrameEstimate"]

_log = logging.getLogger(__name__)

#: How long :meth:`FlightLoop.shutdown` waits for a command running in the background (s).
_SHUTDOWN_WAIT_S = 5.0


class ControllerLike(Protocol):
    """What :class:`FlightLoop` needs of a controller
    (:class:`~perch.mission.controller.HighLevelController` is one)."""

    def step(self, t_s: float, estimate: PoseEstimate | None,
             vehicle: VehicleStatus) -> ControllerOutput: ...


@dataclass(frozen=True)
class FlightEvent:
    """Something to log and show: ``source`` is ``controller``, ``autopilot`` or ``camera``."""

    t_s: float
    source: str
    text: str


@dataclass(frozen=True)
class FrameEstimate:
    """One camera frame through the estimator.

    t_capture_s : the image's capture time (adapter clock, s).
    attitude : roll/pitch paired with it (``attitude_at(t_capture_s)``), None if missing.
    result : the estimator's result, None when it did not run (no attitude).
    reason : why there is no estimate ("" when there is one).
    """

    t_capture_s: float
    attitude: Attitude | None
    result: FrameResult | None
    reason: str = ""

    @property
    def estimate(self) -> PoseEstimate | None:
        return self.result.estimate if self.result is not None else None


@dataclass(frozen=True)
class FlightStep:
    """One control step: the status read, the controller's decision, what was done.

    applied : the action carried out (``Action.NONE`` when refused, or skipped while a
        background command runs).
    sent : the velocity set-point handed to the autopilot this step (``s``, FLU): the
        controller's for ``SEND_VELOCITY``, zero for ``HOLD``; None otherwise.
    error : the autopilot's refusal of this step's command, or None.
    """

    t_s: float
    status: VehicleStatus
    output: ControllerOutput
    applied: Action
    sent: VelocitySetpoint | None
    error: str | None


class FlightLoop:
    """Controller + autopilot + estimator, stepped by whoever owns the clock.

    controller : a :class:`~perch.mission.controller.HighLevelController` (anything with
        its ``step(t_s, estimate, status)``).
    autopilot : the vehicle (:class:`~perch.autopilot.base.Autopilot`).
    estimator : the pose estimator for :meth:`process_frame` (None: frames not used).
    background_commands : run take-off and LAND on a worker thread (real autopilots,
        whose take-off blocks until the height is reached); False: synchronous.
    on_event : called with every :class:`FlightEvent`, on the thread that steps the
        loop; None keeps them for :meth:`drain_events`.

    Not thread-safe: one thread steps it (the background command thread only calls
    the autopilot).
    """

    def __init__(self, controller: ControllerLike, autopilot: Autopilot,
                 estimator: PoseEstimator | None = None, *, background_commands: bool = False,
                 on_event: Callable[[FlightEvent], None] | None = None) -> None:
        self.controller = controller
        self.autopilot = autopilot
        self.estimator = estimator
        self.background_commands = background_commands
        self._on_event = on_event
        self._kept: deque[FlightEvent] = deque(maxlen=10000)
        self._last_error = ""
        self._attitude_missing = False
        self._worker: threading.Thread | None = None
        self._worker_what = ""
        self._worker_error: BaseException | None = None
        self._queued: ControllerOutput | None = None
        self._skipped_said = False
        self._stopped = False
        #: The newest :class:`FlightStep` (None before the first step).
        self.last_step: FlightStep | None = None

    # ------------------------------------------------------------------ events

    def event(self, t_s: float, source: str, text: str) -> None:
        """Report an event (to ``on_event``, or kept for :meth:`drain_events`)."""
        e = FlightEvent(t_s, source, text)
        _log.info("%.3f %s: %s", t_s, source, text)
        if self._on_event is not None:
            self._on_event(e)
        else:
            self._kept.append(e)

    def drain_events(self) -> list[FlightEvent]:
        """The kept events (only without ``on_event``), oldest first, and forget them."""
        out = list(self._kept)
        self._kept.clear()
        return out

    def _adapter_events(self) -> None:
        """The autopilot adapter's own events (MAVLink: link lost, pilot override, ...)."""
        events = getattr(self.autopilot, "events", None)
        if events is None:
            return
        for e in events():
            kind = getattr(getattr(e, "kind", None), "value", "")
            text = f"{kind}: {e.message}" if kind else str(e.message)
            self.event(float(e.t_s), "autopilot", text)

    # ------------------------------------------------------------------ frames

    def process_frame(self, image: NDArray[np.uint8], t_capture_s: float) -> FrameEstimate:
        """Run the estimator on ``image`` (captured at ``t_capture_s``, adapter clock) with
        the autopilot's attitude at that time. No attitude there, or a lookup that raised:
        no estimate, said once per run of such frames (the reason is on the result).
        ``ValueError`` from the estimator (an image of the wrong size) propagates."""
        if self.estimator is None:
            raise ValueError("FlightLoop.process_frame needs an estimator")
        lookup_error = ""
        try:
            attitude = self.autopilot.attitude_at(t_capture_s)
        except Exception as exc:  # the adapter's lookup failed: this frame has no attitude
            _log.debug("attitude_at(%.3f) failed", t_capture_s, exc_info=True)
            attitude, lookup_error = None, f"{type(exc).__name__}: {exc}"
        if attitude is None:
            reason = (f"the attitude lookup at the capture time {t_capture_s:.3f} s failed "
                      f"({lookup_error}): no estimate" if lookup_error else
                      f"no attitude at the capture time {t_capture_s:.3f} s (outside the "
                      f"autopilot's attitude history): no estimate")
            if not self._attitude_missing:
                self._attitude_missing = True
                self.event(t_capture_s, "camera", f"frame at {t_capture_s:.3f} s: {reason}")
            return FrameEstimate(t_capture_s, None, None, reason)
        if self._attitude_missing:
            self._attitude_missing = False
            self.event(t_capture_s, "camera", "the attitude at the frames' capture time is "
                                              "known again")
        result = self.estimator.process(image, attitude, t_capture_s)
        reason = "" if result.estimate is not None else (result.reason or "no estimate")
        return FrameEstimate(t_capture_s, attitude, result, reason)

    # ------------------------------------------------------------------ control

    def status(self) -> VehicleStatus:
        """The autopilot's latest status."""
        return self.autopilot.status()

    def decide(self, t_s: float, estimate: PoseEstimate | None,
               status: VehicleStatus) -> ControllerOutput:
        """Step the controller at ``t_s`` with the newest estimate that arrived since the
        last step (or None) and ``status``; its events are reported."""
        self._adapter_events()
        self._collect_worker(t_s)
        out = self.controller.step(t_s, estimate, status)
        for text in out.events:
            self.event(t_s, "controller", text)
        return out

    def apply(self, out: ControllerOutput) -> tuple[Action, VelocitySetpoint | None, str | None]:
        """Carry out ``out.action`` on the autopilot; returns (applied, sent, error).
        A refusal is an event once per distinct message (and ``applied`` is NONE)."""
        if self._stopped:
            return Action.NONE, None, None
        action = out.action
        if self._worker is not None and self._worker.is_alive():
            if action in (Action.TAKEOFF, Action.LAND):
                self._queued = out
            elif action is not Action.NONE and not self._skipped_said:
                self._skipped_said = True
                self.event(out.t_s, "autopilot", f"{action.value} not sent: "
                                                 f"{self._worker_what} in progress")
            return Action.NONE, None, None
        if self._queued is not None and action is Action.NONE:
            out, self._queued = self._queued, None
            action = out.action
        sent: VelocitySetpoint | None = None
        ap = self.autopilot
        try:
            if action is Action.SEND_VELOCITY and out.setpoint is not None:
                ap.send_velocity(out.setpoint)
                sent = out.setpoint
            elif action is Action.TAKEOFF and out.takeoff_height_m is not None:
                height = out.takeoff_height_m
                if self.background_commands:
                    self._start_worker(f"take-off to {height:g} m",
                                       lambda: ap.arm_and_takeoff(height))
                else:
                    ap.arm_and_takeoff(height)
            elif action is Action.LAND:
                if self.background_commands:
                    self._start_worker("LAND", ap.land)
                else:
                    ap.land()
            elif action is Action.HOLD:
                ap.hold()
                sent = VelocitySetpoint.zero(out.t_s)
            else:
                action = Action.NONE
            self._last_error = ""
            return action, sent, None
        except AutopilotError as exc:
            self._refused(out.t_s, str(exc))
            return Action.NONE, None, str(exc)

    def step(self, t_s: float, estimate: PoseEstimate | None = None,
             status: VehicleStatus | None = None) -> FlightStep:
        """One control step: status (read now unless given), decide, apply."""
        if status is None:
            status = self.status()
        out = self.decide(t_s, estimate, status)
        applied, sent, error = self.apply(out)
        self.last_step = FlightStep(t_s, status, out, applied, sent, error)
        return self.last_step

    def _refused(self, t_s: float, text: str) -> None:
        if text != self._last_error:
            self.event(t_s, "autopilot", text)
        self._last_error = text

    # ------------------------------------------------------------------ background commands

    @property
    def pending(self) -> str:
        """The command running in the background ("" when none)."""
        return self._worker_what if self._worker is not None and self._worker.is_alive() \
            else ""

    def wait_pending(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the background command; True if none is running."""
        worker = self._worker
        if worker is not None:
            worker.join(timeout_s)
        return self.pending == ""

    def _start_worker(self, what: str, fn: Callable[[], None]) -> None:
        def run() -> None:
            try:
                fn()
            except BaseException as exc:  # reported by the loop's thread
                self._worker_error = exc

        self._worker_error = None
        self._worker_what = what
        self._skipped_said = False
        self._worker = threading.Thread(target=run, name="perch-flight-command", daemon=True)
        self._worker.start()

    def _collect_worker(self, t_s: float) -> None:
        worker = self._worker
        if worker is None or worker.is_alive():
            return
        self._worker = None
        error, self._worker_error = self._worker_error, None
        if isinstance(error, AutopilotError):
            self._refused(t_s, f"{self._worker_what}: {error}")
        elif error is not None:
            self.event(t_s, "autopilot", f"{self._worker_what} failed: {error!r}")

    # ------------------------------------------------------------------ shutdown

    def shutdown(self, t_s: float, land: bool = False) -> str:
        """Stop commanding and leave the vehicle safe: LAND if ``land`` (and it is in the
        air), else hold (a zero set-point). Returns what was done; refusals are events.
        After this, :meth:`apply` sends nothing."""
        self._stopped = True
        worker = self._worker
        if worker is not None and worker.is_alive():
            worker.join(_SHUTDOWN_WAIT_S if self._worker_what == "LAND" else 0.0)
        ap = self.autopilot
        try:
            status = ap.status()
        except AutopilotError as exc:
            self.event(t_s, "autopilot", f"shutdown: no status: {exc}")
            return "nothing (no status)"
        if not status.in_air:
            return "nothing (on the ground)"
        try:
            if land:
                ap.land()
                done = "LAND"
            else:
                ap.hold()
                done = "hold"
        except AutopilotError as exc:
            self.event(t_s, "autopilot", f"shutdown: {exc}")
            return f"nothing ({exc})"
        self.event(t_s, "autopilot", f"shutdown: {done}")
        return done


