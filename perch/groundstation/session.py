"""The thread-safe bridge between the web ground station and a flight.

A flight (the real-time simulator, :mod:`perch.sim.live`, or a real flight's
control loop) runs in its own thread and owns a
:class:`~perch.mission.controller.HighLevelController`, which is not
thread-safe. :class:`ControllerSession` holds that controller behind one lock:

- the flight calls :meth:`ControllerSession.step` (or, when it steps the
  controller itself, holds :attr:`ControllerSession.lock` and calls
  :meth:`ControllerSession.record_step`) at its control rate, and
  :meth:`ControllerSession.publish_frame` with the annotated camera image;
- the web server calls :meth:`ControllerSession.submit` with a parsed
  command, :meth:`ControllerSession.telemetry` for a snapshot and
  :meth:`ControllerSession.frame_jpeg` for the newest camera JPEG.

Commands are applied at the flight time of the last control step (the
controller's clock, never the wall clock). The ground station's own dead-man
rule is kept here, on the wall clock: once a non-zero Teleop set-point is
older than ``deadman_s`` the session sends a zero one (the controller keeps
its own dead-man rule on the flight clock, ``MissionConfig.teleop_deadman_s``).

One operator at a time: a command submitted on behalf of an operator (the server
passes the name of the control link it came from) is accepted only from the
operator in control. :meth:`ControllerSession.take_control` hands control to an
operator (taking it from another one zeroes that one's moving teleop set-point);
:meth:`ControllerSession.release_control` gives it back (the server calls it when
that operator's link closes), and so does the dead-man rule when it fires. The
telemetry says who is in control (``operator``). Commands submitted without an
operator (the flight's own process: tests, an embedding script) are not subject
to the rule.

The web server only needs the :class:`FlightSession` protocol.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.checks import is_finite_number
from perch.groundstation.message import CommandError, parse_command
from perch.messages import PoseEstimate, VehicleStatus
from perch.mission.commands import Command, CommandResult, Teleop
from perch.mission.controller import HighLevelController
from perch.mission.types import Action, ControllerOutput

__all__ = [
    "DEFAULT_DEADMAN_S",
    "CommandError",
    "ControllerSession",
    "EventRecord",
    "FlightSession",
    "Telemetry",
    "encode_jpeg",
    "parse_command",  # re-exported from perch.groundstation.message
]

#: Ground-station dead-man time (s, wall clock): no Teleop input for this long means zero speed.
DEFAULT_DEADMAN_S = 0.5
#: Events kept for the telemetry snapshot (the newest).
_EVENTS_KEPT = 50
_ZERO_TELEOP = Teleop(0.0, 0.0, 0.0, 0.0)


def describe(command: Command) -> str:
    """Short human text of a command (``land``, ``go to (0, 0.5, 3 m, 90 deg)``)."""
    from perch.mission.parse import describe_command

    return describe_command(command)


def encode_jpeg(image: NDArray[np.uint8], quality: int = 80) -> bytes:
    """JPEG bytes of a gray (H, W) or BGR (H, W, 3) uint8 image."""
    ok, buf = cv2.imencode(".jpg", np.asarray(image), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"cannot encode an image of shape {np.shape(image)} as JPEG")
    return bytes(buf.tobytes())


@dataclass(frozen=True)
class EventRecord:
    """One event for the page: ``seq`` increases by one per event (the page keeps the
    ones it has not shown), ``t_s`` is flight time, ``source`` who said it
    (``controller``, ``groundstation``, ``timeline``, ``autopilot``, ``world``)."""

    seq: int
    t_s: float
    source: str
    text: str


@dataclass(frozen=True)
class Telemetry:
    """A snapshot of the flight for the page (``as_dict`` is the JSON of ``docs/groundstation.md``).

    t_s : flight time of the last control step (s).
    mode, state, action : the controller's mode, state and the last output's action.
    estimate : the newest pose estimate's ``uav_in_pattern`` (UAV in the pattern frame:
        ``x_m``, ``y_m``, ``z_m`` height, ``yaw_rad``), its capture time ``t_s``, its
        age at ``t_s`` (``age_s``) and ``marker_ids``; None before the first one.
    setpoint : the speed set-point sent at the last step (stabilized frame FLU:
        ``vx_m_s``, ``vy_m_s``, ``vz_m_s``, ``wz_rad_s``); None when none was sent.
    last_command : the last command the ground station submitted: ``text``,
        ``accepted``, ``reason``, ``t_s``; None before the first.
    events : the newest events, oldest first.
    frame_seq : counts the camera frames published (0: none yet).
    info : what the flight says about itself (e.g. ``{"flight": "sim", "scenario": ..}``).
    operator : the name of the operator in control (``"operator 2"``); None: nobody.
    counters : the autopilot link's health counters (``autopilot.counters()``: messages
        dropped for NaN/inf, foreign component, stale fields, ...); empty when the
        autopilot keeps none.
    """

    t_s: float
    mode: str
    state: str
    action: str
    estimate: dict[str, Any] | None
    setpoint: dict[str, float] | None
    last_command: dict[str, Any] | None
    events: tuple[EventRecord, ...]
    frame_seq: int
    info: dict[str, Any] = field(default_factory=dict)
    operator: str | None = None
    counters: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s, "mode": self.mode, "state": self.state, "action": self.action,
            "estimate": self.estimate, "setpoint": self.setpoint,
            "last_command": self.last_command,
            "events": [{"seq": e.seq, "t_s": e.t_s, "source": e.source, "text": e.text}
                       for e in self.events],
            "frame_seq": self.frame_seq, "info": dict(self.info),
            "operator": self.operator, "counters": dict(self.counters),
        }


@runtime_checkable
class FlightSession(Protocol):
    """What the web server needs from a flight (all methods thread-safe)."""

    def telemetry(self) -> Telemetry:
        """The newest snapshot."""
        ...

    def frame_jpeg(self) -> tuple[int, bytes] | None:
        """``(frame_seq, JPEG bytes)`` of the newest annotated camera image, None before one."""
        ...

    def submit(self, command: Command, operator: str | None = None) -> CommandResult:
        """Send ``command`` to the controller now, on behalf of ``operator`` (refused
        unless that operator is in control; None: the flight's own process); its verdict."""
        ...

    def take_control(self, operator: str) -> str:
        """``operator`` is in control from now on (taken from whoever had it); what happened."""
        ...

    def release_control(self, operator: str, why: str) -> bool:
        """``operator`` gives control back (its link closed, ...): zero speed if its teleop
        was moving. False (and nothing done) when ``operator`` was not in control."""
        ...

    def operator(self) -> str | None:
        """Who is in control (None: nobody)."""
        ...

    def control_refusal(self, operator: str) -> str | None:
        """Why ``operator`` may not command now (None: it is in control)."""
        ...


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


class ControllerSession:
    """:class:`FlightSession` around one :class:`HighLevelController` (see the module doc).

    controller : the flight's controller; every call into it goes through :attr:`lock`.
    deadman_s : wall-clock seconds without Teleop input after which the session sends a
        zero Teleop set-point (> 0; default 0.5).
    on_accepted : called (under the lock) with every accepted command and its flight time,
        for the flight's own bookkeeping.
    info : static facts for the page (``Telemetry.info``).
    wall_clock : monotonic seconds (tests pass a fake one).
    jpeg_quality : 1..100.
    autopilot : the flight's autopilot; when it has ``counters() -> dict[str, int]`` (the
        MAVLink adapter's link health), the telemetry carries them.
    """

    def __init__(self, controller: HighLevelController, *,
                 deadman_s: float = DEFAULT_DEADMAN_S,
                 on_accepted: Callable[[Command, float], None] | None = None,
                 info: Mapping[str, Any] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic,
                 jpeg_quality: int = 80, autopilot: object | None = None) -> None:
        if not (is_finite_number(deadman_s) and deadman_s > 0):
            raise ValueError(f"deadman_s must be a finite number > 0, got {deadman_s!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be in [1, 100], got {jpeg_quality!r}")
        #: Hold it around any direct use of the controller (reentrant).
        self.lock = threading.RLock()
        self._controller = controller
        self._deadman_s = float(deadman_s)
        self._on_accepted = on_accepted
        self._info = dict(info or {})
        self._clock = wall_clock
        self._quality = int(jpeg_quality)
        self._t_s = 0.0
        self._action = Action.NONE.value
        self._estimate: dict[str, Any] | None = None
        self._setpoint: dict[str, float] | None = None
        self._last_command: dict[str, Any] | None = None
        self._events: deque[EventRecord] = deque(maxlen=_EVENTS_KEPT)
        self._seq = 0
        self._frame: tuple[int, bytes] | None = None
        self._frame_seq = 0
        self._teleop_moving = False
        self._teleop_wall = -math.inf
        self._operator: str | None = None
        self._autopilot = autopilot
        self._counters_error: str | None = None

    # -- the flight's side -------------------------------------------------------------------
    @property
    def controller(self) -> HighLevelController:
        return self._controller

    @property
    def t_s(self) -> float:
        """Flight time of the last control step (s)."""
        with self.lock:
            return self._t_s

    def set_time(self, t_s: float) -> None:
        """The flight's clock now (s): commands submitted from now on carry it."""
        with self.lock:
            self._t_s = float(t_s)

    def add_event(self, t_s: float, source: str, text: str) -> None:
        """Record an event for the page."""
        with self.lock:
            self._seq += 1
            self._events.append(EventRecord(self._seq, float(t_s), source, text))

    def check_deadman(self) -> bool:
        """Apply the ground station's dead-man rule now; True if it sent a zero set-point.

        The flight calls it every control step, before stepping the controller.
        """
        with self.lock:
            if not self._teleop_moving or self._clock() - self._teleop_wall <= self._deadman_s:
                return False
            self._teleop_moving = False
            self._controller.command(_ZERO_TELEOP, self._t_s)
            released = ""
            if self._operator is not None:
                released = f"; {self._operator} is no longer in control"
                self._operator = None
            self.add_event(self._t_s, "groundstation",
                           f"dead-man: no teleop input for {self._deadman_s:g} s: zero speed"
                           f"{released}")
            return True

    def step(self, t_s: float, estimate: PoseEstimate | None, vehicle: VehicleStatus,
             newest: PoseEstimate | None = None) -> ControllerOutput:
        """Step the controller under the lock (dead-man first) and record the output.

        ``newest``: the newest estimate kept (for the telemetry; default ``estimate``).
        """
        with self.lock:
            self.set_time(t_s)
            self.check_deadman()
            out = self._controller.step(t_s, estimate, vehicle)
            self.record_step(out, newest if newest is not None else estimate)
            return out

    def record_step(self, out: ControllerOutput, newest: PoseEstimate | None,
                    events: bool = True) -> None:
        """Record a control step's output and the newest estimate (``events``: also the
        output's events; False when the flight forwards them itself with :meth:`add_event`)."""
        with self.lock:
            self._t_s = float(out.t_s)
            self._action = out.action.value
            sp = out.setpoint if out.action is Action.SEND_VELOCITY else None
            self._setpoint = None if sp is None else {
                "vx_m_s": sp.vx_m_s, "vy_m_s": sp.vy_m_s, "vz_m_s": sp.vz_m_s,
                "wz_rad_s": sp.wz_rad_s}
            if newest is not None:
                u = newest.uav_in_pattern
                self._estimate = {"t_s": newest.t_s, "age_s": _finite(out.t_s - newest.t_s),
                                  "x_m": u.x_m, "y_m": u.y_m, "z_m": u.z_m,
                                  "yaw_rad": u.yaw_rad, "marker_ids": list(newest.marker_ids)}
            elif self._estimate is not None:
                self._estimate = {**self._estimate,
                                  "age_s": _finite(out.t_s - self._estimate["t_s"])}
            if events:
                for text in out.events:
                    self.add_event(out.t_s, "controller", text)

    def publish_frame(self, image: NDArray[np.uint8]) -> int:
        """Publish the newest annotated camera image (gray or BGR uint8); its frame number."""
        jpeg = encode_jpeg(image, self._quality)  # outside the lock: the slow part
        with self.lock:
            self._frame_seq += 1
            self._frame = (self._frame_seq, jpeg)
            return self._frame_seq

    # -- the ground station's side ---------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        counters = self._counters()  # outside the lock: it calls into the autopilot
        with self.lock:
            c = self._controller
            return Telemetry(t_s=self._t_s, mode=c.mode.value, state=c.state,
                             action=self._action, estimate=self._estimate,
                             setpoint=self._setpoint, last_command=self._last_command,
                             events=tuple(self._events), frame_seq=self._frame_seq,
                             info=self._info, operator=self._operator, counters=counters)

    def _counters(self) -> dict[str, int]:
        """The autopilot's ``counters()`` ({} when it has none). One that fails or returns
        something else than names and integers gives {} and one event saying why."""
        get = getattr(self._autopilot, "counters", None)
        if get is None:
            return {}
        try:
            raw = get()
            if not isinstance(raw, Mapping):
                raise TypeError(f"returned {type(raw).__name__}, not a dict")
            counters: dict[str, int] = {}
            for name, value in raw.items():
                if not isinstance(name, str) or isinstance(value, bool) \
                        or not isinstance(value, int):
                    raise TypeError(f"entry {name!r}: {value!r} is not a name and an integer")
                counters[name] = value
            return counters
        except Exception as exc:  # an adapter's bug must not take the telemetry down
            why = f"autopilot counters(): {exc}"
            with self.lock:
                if why != self._counters_error:  # said once, not 10 times a second
                    self._counters_error = why
                    self.add_event(self._t_s, "groundstation", f"{why}: not shown")
            return {}

    def frame_jpeg(self) -> tuple[int, bytes] | None:
        with self.lock:
            return self._frame

    def operator(self) -> str | None:
        with self.lock:
            return self._operator

    def control_refusal(self, operator: str) -> str | None:
        """Why ``operator`` may not command now (None: it is in control)."""
        with self.lock:
            if self._operator == operator:
                return None
            if self._operator is None:
                return "nobody is in control: take control first"
            return f"{self._operator} is in control: take control first"

    def take_control(self, operator: str) -> str:
        if not isinstance(operator, str) or not operator:
            raise ValueError(f"operator must be a non-empty name, got {operator!r}")
        with self.lock:
            previous = self._operator
            if previous == operator:
                return f"{operator} is already in control"
            zeroed = ""
            if previous is not None and self._teleop_moving:
                self._teleop_moving = False
                self._controller.command(_ZERO_TELEOP, self._t_s)
                zeroed = f" ({previous}'s teleop zeroed)"
            self._operator = operator
            text = (f"{operator} took control" if previous is None
                    else f"{operator} took control from {previous}{zeroed}")
            self.add_event(self._t_s, "groundstation", text)
            return text

    def release_control(self, operator: str, why: str) -> bool:
        with self.lock:
            if operator != self._operator:
                return False
            self._operator = None
            self.add_event(self._t_s, "groundstation",
                           f"{operator} released control ({why})")
            self.release_teleop(why)
            return True

    def submit(self, command: Command, operator: str | None = None) -> CommandResult:
        with self.lock:
            t = self._t_s
            refusal = None if operator is None else self.control_refusal(operator)
            if refusal is not None:
                if not isinstance(command, Teleop):  # a refused stream is not 15 events/s
                    self.add_event(t, "groundstation",
                                   f"{describe(command)} from {operator}: refused ({refusal})")
                return CommandResult(False, refusal)
            result = self._controller.command(command, t)
            if isinstance(command, Teleop):
                moving = command != _ZERO_TELEOP
                if result.accepted:
                    self._teleop_moving = moving
                    self._teleop_wall = self._clock()
                last = self._last_command
                if last is not None and last["type"] == "teleop" \
                        and last["accepted"] == result.accepted and last["reason"] == result.reason:
                    # teleop streams at 10-20 Hz: update the record, no new event
                    self._last_command = {**last, "text": describe(command), "t_s": t}
                    return result
            text = describe(command)
            self._last_command = {"type": _type_name(command), "text": text,
                                  "accepted": result.accepted, "reason": result.reason,
                                  "t_s": t}
            verdict = "accepted" if result.accepted else "refused"
            reason = f" ({result.reason})" if result.reason else ""
            self.add_event(t, "groundstation", f"{text}: {verdict}{reason}")
            if result.accepted and self._on_accepted is not None:
                self._on_accepted(command, t)
            return result

    def release_teleop(self, why: str) -> None:
        with self.lock:
            if not self._teleop_moving:
                return
            self._teleop_moving = False
            self._controller.command(_ZERO_TELEOP, self._t_s)
            self.add_event(self._t_s, "groundstation", f"teleop released ({why}): zero speed")


def _type_name(command: Command) -> str:
    """The JSON ``type`` of a command (``set_mode``, ``goto``, ...)."""
    from perch.mission.commands import AbortLanding, GoTo, Hold, Land, SetMode, TakeOff

    names: dict[type, str] = {SetMode: "set_mode", TakeOff: "takeoff", GoTo: "goto",
                              Land: "land", Hold: "hold", AbortLanding: "abort_landing",
                              Teleop: "teleop"}
    return names[type(command)]
