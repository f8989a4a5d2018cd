"""The onboard loop of a real flight: camera -> estimator -> flight loop -> autopilot.

:class:`OnboardLoop` is what ``perch fly`` runs (``docs/flying.md``):

- a **camera thread** reads the source, stamps each frame on the autopilot
  adapter's clock (a live source's ``time.monotonic()`` capture time is
  already on it; a recorded one, a folder or a video file, is played at its own
  rate and stamped when it is read), waits briefly for the attitude at the
  capture time to arrive, and runs the estimator through
  :meth:`perch.flight.loop.FlightLoop.process_frame`. A camera that stops
  delivering is said (once per outage); a frame that cannot be used (corrupt,
  stale, no attitude at its capture time, an exception from the attitude
  lookup, the stamping or the estimator) is skipped and counted by kind
  (:attr:`OnboardLoop.frames_skipped`; the first of each kind is an event, the
  counts are said at the end) and never ends the flight; the controller then
  sees no fresh estimate and does what its target-loss rules say.
- the **control loop** (the calling thread) steps the
  :class:`~perch.flight.loop.FlightLoop` at the controller's rate with the
  newest estimate, sends the scheduled commands (``--commands``) when due,
  records everything (:class:`~perch.flight.record.FlightRecorder`) and feeds
  the ground station's session.

It ends when ``stop`` is set (Ctrl-C, SIGTERM), after ``max_time_s``, when a
recorded source ends, or when the camera fails for good (a lost device: then
:attr:`OnboardLoop.failure` says why; the reason is in ``ended_because`` in every
case). Scheduled commands not yet sent are said (which, how many:
:attr:`OnboardLoop.unsent`). It always leaves the vehicle safe
(:meth:`OnboardLoop.shutdown`): it stops commanding and holds (zero set-point,
then the adapter is released), switches to LOITER, or lands, as ``on_exit`` says.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from perch.autopilot.base import Autopilot, AutopilotError
from perch.checks import is_finite_number
from perch.errors import ConfigError
from perch.flight.loop import ControllerLike, FlightEvent, FlightLoop, FrameEstimate
from perch.flight.record import FlightRecorder
from perch.messages import PoseEstimate
from perch.mission.commands import Command, CommandResult
from perch.mission.config import MissionConfig
from perch.sources.base import (
    CorruptFrameError,
    Frame,
    FrameSource,
    SourceError,
    SourceTimeout,
    StaleFrameError,
)
from perch.sources.redact import redact_credentials
from perch.vision import PoseEstimator
from perch.vision.draw import draw_markers

_log = logging.getLogger(__name__)

__all__ = ["ON_EXIT", "CommandsFileError", "OnboardConfig", "OnboardLoop", "ScheduledCommand",
           "annotate", "load_commands"]

#: What the vehicle is left doing when the loop ends.
ON_EXIT = ("hold", "loiter", "land")


class CommandsFileError(ConfigError):
    """A commands file cannot be read; the message names the file and the entry."""


@dataclass(frozen=True)
class ScheduledCommand:
    """A command sent ``at_s`` seconds after the control loop starts."""

    at_s: float
    command: Command


def load_commands(path: str | Path,
                  limits: MissionConfig | None = None) -> tuple[ScheduledCommand, ...]:
    """Scheduled commands from a YAML, TOML (``commands = [...]``) or JSON file::

        - {at_s: 0.5, command: {type: takeoff, height_m: 1.5}}
        - {at_s: 6, command: {type: set_mode, mode: autonomous}}
        - {at_s: 7, command: {type: goto, x_m: 0, y_m: 0, z_m: 1.2, yaw_deg: 0}}
        - {at_s: 15, command: land}

    Commands have the scenario timeline's (and the ground station's) form
    (:func:`perch.mission.parse.parse_command`); times must not decrease. With
    ``limits``, a command the controller would refuse in flight (a take-off to
    300 m) is refused here, naming its entry. The file is read as every perch
    config file is (:func:`perch.configfile.read_text`: UTF-8, at most
    ``MAX_CONFIG_BYTES``; YAML 1.2 numbers, no duplicate keys) and holds at most
    :data:`~perch.mission.commands.MAX_SCHEDULED_COMMANDS` entries.
    """
    from perch.configfile import load_json, load_yaml, read_text
    from perch.mission.commands import MAX_SCHEDULED_COMMANDS
    from perch.mission.parse import CommandFormError, parse_command

    p = Path(path)
    try:
        text = read_text(p, CommandsFileError)
    except OSError as exc:
        raise CommandsFileError(f"{p}: cannot read: {exc.strerror}") from None
    try:
        if p.suffix.lower() == ".json":
            data: Any = load_json(text)
        elif p.suffix.lower() == ".toml":
            data = tomllib.loads(text).get("commands")
        else:
            data = load_yaml(text)
    except (ValueError, tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise CommandsFileError(f"{p}: cannot parse: {exc}") from None
    if not isinstance(data, list):
        raise CommandsFileError(f"{p}: expected a list of {{at_s, command}} entries")
    if len(data) > MAX_SCHEDULED_COMMANDS:
        raise CommandsFileError(f"{p}: {len(data)} entries, more than the "
                                f"{MAX_SCHEDULED_COMMANDS} a commands file may have")
    out: list[ScheduledCommand] = []
    for i, entry in enumerate(data):
        where = f"{p}: entry {i}"
        if not isinstance(entry, dict) or set(entry) != {"at_s", "command"}:
            raise CommandsFileError(f"{where}: expected {{at_s: seconds, command: ...}}, "
                                    f"got {entry!r}")
        at = entry["at_s"]
        if not (is_finite_number(at) and at >= 0):
            raise CommandsFileError(f"{where}: at_s must be a number >= 0, got {at!r}")
        if out and at < out[-1].at_s:
            raise CommandsFileError(f"{where}: at_s {at} is before the previous entry's "
                                    f"{out[-1].at_s}")
        try:
            command = parse_command(f"{where}.command", entry["command"], limits)
        except CommandFormError as exc:
            raise CommandsFileError(str(exc)) from None
        out.append(ScheduledCommand(float(at), command))
    return tuple(out)


@dataclass(frozen=True)
class OnboardConfig:
    """How :class:`OnboardLoop` runs. Times in seconds (wall clock unless said).

    control_dt_s : control period (the controller's ``dt_s``).
    frames_on_autopilot_clock : the source's capture times are on the adapter's clock
        (a live source, ``time.monotonic()``, with ``MavlinkConfig.clock="companion"``);
        False: frames are stamped when read and a recorded source is played at its rate.
    attitude_wait_s : how long a frame waits for the attitude at its capture time.
    frame_timeout_s : a live source silent this long is reported as stopped.
    max_time_s : end the flight after this long (None: until stopped).
    on_exit : ``hold``, ``loiter`` or ``land`` (:data:`ON_EXIT`).
    publish_rate_hz : annotated camera images to the ground station at most this often.
    """

    control_dt_s: float
    frames_on_autopilot_clock: bool = True
    attitude_wait_s: float = 0.2
    frame_timeout_s: float = 1.0
    max_time_s: float | None = None
    on_exit: str = "hold"
    publish_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        for name in ("control_dt_s", "attitude_wait_s", "frame_timeout_s", "publish_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"OnboardConfig.{name} must be > 0, got {value!r}")
        if self.max_time_s is not None and not (math.isfinite(self.max_time_s)
                                                and self.max_time_s > 0):
            raise ValueError(f"OnboardConfig.max_time_s must be > 0, got {self.max_time_s!r}")
        if self.on_exit not in ON_EXIT:
            raise ValueError(f"OnboardConfig.on_exit must be one of {ON_EXIT}, "
                             f"got {self.on_exit!r}")


def annotate(image: NDArray[np.uint8], frame: FrameEstimate, state: str,
             scale: float = 0.75) -> NDArray[np.uint8]:
    """The camera image in colour with the detected markers and a caption (time, state,
    estimated height), resized by ``scale``, for the ground station."""
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    result = frame.result
    if result is not None:
        draw_markers(bgr, result.detections)
    if scale != 1.0:
        bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    est = frame.estimate
    seen = f"h {est.uav_in_pattern.z_m:4.2f} m" if est is not None else "no pattern"
    caption = f"t {frame.t_capture_s:8.2f} s  {state}  {seen}"
    for color, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(bgr, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, color, width,
                    cv2.LINE_AA)
    return np.asarray(bgr, dtype=np.uint8)


class OnboardLoop:
    """One flight (see the module docstring).

    source : the camera (opened; its first frame may be handed in as ``first_frame``).
    autopilot : the vehicle (connected).
    estimator : the pose estimator for the source's camera.
    controller : the high-level controller, or a ground station session wrapping it (its
        ``step`` is called; commands go through ``submit`` when it has one).
    recorder : the flight log (closed by :meth:`run`), or None.
    commands : sent when due (seconds after the start).
    session : the ground station's session (frames and events are published to it).
    say : where human-readable progress goes (default: print).
    """

    def __init__(self, source: FrameSource, autopilot: Autopilot, estimator: PoseEstimator,
                 controller: ControllerLike, config: OnboardConfig, *,
                 recorder: FlightRecorder | None = None,
                 commands: Sequence[ScheduledCommand] = (), session: Any = None,
                 first_frame: Frame | None = None,
                 say: Callable[[str], None] = print) -> None:
        self.source = source
        self.autopilot = autopilot
        self.controller = controller
        self.config = config
        self.recorder = recorder
        self.commands = list(commands)
        self.session = session
        self.say = say
        self._first_frame = first_frame
        self._events: queue.SimpleQueue[FlightEvent] = queue.SimpleQueue()
        self._frames: queue.Queue[tuple[NDArray[np.uint8], FrameEstimate]] = queue.Queue(8)
        self.flight = FlightLoop(controller, autopilot, estimator, background_commands=True,
                                 on_event=self._events.put)
        self._camera_done = threading.Event()
        self._stop_camera = threading.Event()
        self._t0_wall = 0.0
        self._t_last = -math.inf
        self._elapsed_s = 0.0
        self.frames_processed = 0
        self.estimates = 0
        self.steps = 0
        self.ended_because = ""
        #: Frames not used, by kind ("corrupt frame", "no attitude", "frame error", ...).
        self.frames_skipped: dict[str, int] = {}
        #: Why the camera thread ended ("" while it runs).
        self.camera_ended = ""
        #: What ended the flight when it was a failure (the camera lost), else None.
        self.failure: str | None = None
        #: The scheduled commands the flight ended before sending.
        self.unsent: tuple[ScheduledCommand, ...] = ()

    # ------------------------------------------------------------------ events

    def _event(self, source: str, text: str, t_s: float | None = None) -> None:
        self._events.put(FlightEvent(self.autopilot.time_s() if t_s is None else t_s,
                                     source, text))

    def _drain_events(self) -> None:
        while True:
            try:
                e = self._events.get_nowait()
            except queue.Empty:
                return
            self.say(f"{time.monotonic() - self._t0_wall:8.2f} s  {e.source}: {e.text}")
            if self.recorder is not None:
                self.recorder.event(e.t_s, e.source, e.text)
            # The session already has the controller's events (its step records them).
            if self.session is not None and e.source != "controller":
                self.session.add_event(e.t_s, e.source, e.text)

    # ------------------------------------------------------------------ camera thread

    def _camera(self) -> None:
        why, failed = "the camera thread ended without a reason", True
        try:
            why, failed = self._read_frames()
        except Exception as exc:  # a bug outside the per-frame guard: say it, end failed
            _log.exception("the camera thread failed")
            why = f"the camera thread failed: {type(exc).__name__}: {exc}"
        finally:  # why (and whether it failed) is known before the loop sees it ended
            self.camera_ended = redact_credentials(why)
            if failed:
                self.failure = self.camera_ended
            self._camera_done.set()

    def _skip(self, kind: str, text: str, *, say: bool = True) -> None:
        """Count a frame not used, of ``kind``; the first of each kind is an event unless
        ``say`` is False (already said elsewhere); the counts are said when the flight ends."""
        self.frames_skipped[kind] = self.frames_skipped.get(kind, 0) + 1
        _log.debug("frame skipped (%s): %s", kind, text)
        if say and self.frames_skipped[kind] == 1:
            self._event("camera", f"{text} (the first {kind}; the others are counted)")

    def _read_frames(self) -> tuple[str, bool]:
        """Read, stamp and estimate frames until the source ends or the loop stops.
        Returns why reading ended and whether that is a failure. A frame that cannot be
        used (corrupt, stale, no attitude, an exception while stamping or estimating it)
        is skipped and counted (:attr:`frames_skipped`); it never ends the flight."""
        cfg = self.config
        timed_out = False
        play0: tuple[float, float] | None = None  # (source t of the first frame, wall then)
        pending = self._first_frame
        frame: Frame | None
        while not self._stop_camera.is_set():
            if pending is not None:
                frame, pending = pending, None
            else:
                try:
                    frame = self.source.read(timeout_s=cfg.frame_timeout_s)
                except SourceTimeout as exc:
                    if not timed_out:
                        timed_out = True
                        self._event("camera", f"{exc}: the camera stopped delivering")
                    continue
                except CorruptFrameError as exc:
                    self._skip("corrupt frame", str(exc))
                    continue
                except StaleFrameError as exc:
                    self._skip("stale frame", str(exc))
                    continue
                except SourceError as exc:
                    return f"the camera failed: {exc}", True
                except Exception as exc:  # the source's own bug or backend error
                    _log.exception("reading %s failed", self.source.name)
                    return (f"the camera failed: {self.source.name}: reading raised "
                            f"{type(exc).__name__}: {redact_credentials(str(exc))}"), True
            if frame is None:
                return f"{self.source.name}: end of the stream", False
            if timed_out:
                timed_out = False
                self._event("camera", "the camera delivers again")
            try:
                if cfg.frames_on_autopilot_clock:
                    t_capture = frame.t_s
                else:
                    now = time.monotonic()
                    if play0 is None:
                        play0 = (frame.t_s, now)
                    due = play0[1] + (frame.t_s - play0[0])
                    if due > now and self._stop_camera.wait(due - now):
                        break
                    t_capture = self.autopilot.time_s()
                self._wait_for_attitude(t_capture)
                result = self.flight.process_frame(frame.image, t_capture)
            except ValueError as exc:  # an image the estimator cannot take
                self._skip("unusable image", f"frame {frame.index} not used: {exc}")
                continue
            except Exception as exc:  # a bug, an OpenCV or adapter error: never end the flight
                _log.exception("frame %d: not used", frame.index)
                self._skip("frame error", f"frame {frame.index} not used: "
                                          f"{type(exc).__name__}: {exc}")
                continue
            if result.attitude is None:  # recorded without an estimate; FlightLoop said why
                self._skip("no attitude", f"frame {frame.index}: {result.reason}", say=False)
            self.frames_processed += 1
            while True:
                try:
                    self._frames.put_nowait((frame.image, result))
                    break
                except queue.Full:  # the control loop is behind: drop the oldest
                    try:
                        self._frames.get_nowait()
                    except queue.Empty:
                        pass
        return "stopped", False

    def _wait_for_attitude(self, t_s: float) -> None:
        """Until the attitude at ``t_s`` has arrived (or ``attitude_wait_s`` passed, or the
        lookup raises: :meth:`FlightLoop.process_frame` then says why)."""
        deadline = time.monotonic() + self.config.attitude_wait_s
        while time.monotonic() < deadline:
            try:
                if self.autopilot.attitude_at(t_s) is not None:
                    return
            except Exception:
                return
            if self._stop_camera.wait(0.005):
                return

    # ------------------------------------------------------------------ control loop

    def _take_frames(self, newest: PoseEstimate | None, state: str,
                     published: float) -> tuple[PoseEstimate | None, float]:
        while True:
            try:
                image, fe = self._frames.get_nowait()
            except queue.Empty:
                return newest, published
            est = fe.estimate
            if est is not None:
                newest = est
                self.estimates += 1
            if self.recorder is not None:
                self.recorder.frame(fe.t_capture_s, image, fe.attitude, est)
            now = time.monotonic()
            if self.session is not None and now - published >= 1.0 / self.config.publish_rate_hz:
                published = now
                self.session.publish_frame(annotate(image, fe, state))

    def _send_commands(self, elapsed_s: float, t_s: float) -> None:
        while self.commands and self.commands[0].at_s <= elapsed_s:
            command = self.commands.pop(0).command
            result: CommandResult
            if self.session is not None:
                result = self.session.submit(command)  # says so on the page and in events
            else:
                result = self.controller.command(command, t_s)  # type: ignore[attr-defined]
            verdict = "accepted" if result.accepted else "refused"
            reason = f" ({result.reason})" if result.reason else ""
            self._event("commands", f"{type(command).__name__}: {verdict}{reason}", t_s)

    def _now(self) -> float:
        """The adapter's clock, strictly increasing from step to step."""
        t = self.autopilot.time_s()
        if t <= self._t_last:
            t = self._t_last + 1e-6
        self._t_last = t
        return t

    def _wait_until(self, t_s: float, stop: threading.Event) -> None:
        """Until the adapter's clock reaches ``t_s`` (it is the vehicle's own for SITL run
        faster than real time), ``stop``, or twice the control period of wall time without
        the clock moving (a dead link: step anyway, the flight loop reports it)."""
        wall_limit = time.monotonic() + max(2.0 * self.config.control_dt_s, 0.5)
        while self.autopilot.time_s() < t_s and time.monotonic() < wall_limit:
            if stop.wait(0.001):
                return

    def run(self, stop: threading.Event) -> str:
        """Fly until ``stop``, ``max_time_s`` or a camera failure; leave the vehicle safe,
        close the log. Returns why it ended. The loop is paced, and the commands and
        ``max_time_s`` are timed, on the autopilot adapter's clock."""
        cfg = self.config
        self._t0_wall = time.monotonic()
        camera = threading.Thread(target=self._camera, name="perch-camera", daemon=True)
        camera.start()
        newest: PoseEstimate | None = None
        mailbox: PoseEstimate | None = None
        published = -math.inf
        t_start = self.autopilot.time_s()
        next_t = t_start
        state = "?"
        why = ""
        try:
            while True:
                if stop.is_set():
                    why = "stopped"
                    break
                elapsed = self.autopilot.time_s() - t_start
                if cfg.max_time_s is not None and elapsed >= cfg.max_time_s:
                    why = f"--max-time {cfg.max_time_s:g} s reached"
                    break
                if self._camera_done.is_set() and self._frames.empty():
                    why = f"the camera ended: {self.camera_ended}"
                    break
                self._wait_until(next_t, stop)
                if stop.is_set():
                    continue
                t = self._now()
                self._elapsed_s = t - t_start
                next_t = max(next_t + cfg.control_dt_s, t)
                before = newest
                newest, published = self._take_frames(newest, state, published)
                if newest is not before:
                    mailbox = newest
                self._send_commands(t - t_start, t)
                step = self.flight.step(t, mailbox)
                mailbox = None
                state = step.output.state
                self.steps += 1
                if self.recorder is not None:
                    self.recorder.step(step.output, step.sent, step.status)
                self._drain_events()
        finally:
            self.ended_because = why or "interrupted"
            self._stop_camera.set()
            self._say_unsent()
            self.shutdown()
            camera.join(2.0)
            self._say_skipped()
            self._drain_events()
            if self.recorder is not None:
                self.recorder.close()
        return self.ended_because

    def _say_unsent(self) -> None:
        """The scheduled commands never sent (the flight ended first): which and how many."""
        self.unsent, self.commands = tuple(self.commands), []
        if self.unsent:
            which = ", ".join(f"{type(c.command).__name__} at {c.at_s:g} s"
                              for c in self.unsent)
            self._event("commands", f"{len(self.unsent)} scheduled command(s) not sent: the "
                                    f"flight ended ({self.ended_because}) at "
                                    f"{self._elapsed_s:.1f} s, before {which}")

    def _say_skipped(self) -> None:
        if self.frames_skipped:
            counts = ", ".join(f"{n} {kind}" for kind, n in self.frames_skipped.items())
            self._event("camera", f"frames not used: {counts}")

    def shutdown(self) -> str:
        """Stop commanding and leave the vehicle as ``on_exit`` says (see the module doc)."""
        on_exit = self.config.on_exit
        t = self._now()
        done = self.flight.shutdown(t, land=on_exit == "land")
        release = getattr(self.autopilot, "release", None)
        if release is not None and on_exit != "land":
            try:
                release("LOITER" if on_exit == "loiter" and done == "hold" else None)
                if on_exit == "loiter" and done == "hold":
                    done = "LOITER"
            except (AutopilotError, ValueError) as exc:
                self._event("autopilot", f"shutdown: LOITER refused ({exc}); the vehicle "
                                         f"holds in GUIDED")
        self._event("flight", f"ended ({self.ended_because}); vehicle left: {done}", t)
        return done
