"""The onboard loop of ``perch fly`` with a camera, an attitude lookup and an estimator that
fail: a bad frame is skipped, counted and said, never the end of the flight; when the camera
does end, the reason is said and a failure is marked as one; scheduled commands the flight
ended before are said (which, how many) on the console and in the flight log."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perch.flight.onboard import OnboardConfig, OnboardLoop, ScheduledCommand
from perch.flight.record import FlightRecorder
from perch.logs import TOPICS, FlightLogReader, FlightLogWriter
from perch.messages import Attitude, VehicleStatus, VelocitySetpoint
from perch.mission import Action, ControllerOutput, Land, Mode, TakeOff
from perch.mission.commands import Command, CommandResult
from perch.sources import SourceError
from perch.sources.base import RawFrame, SourceBase

W, H = 32, 24


class _Frames(SourceBase):
    """Frames 0..n-1, 0.01 s apart on the autopilot's clock, delivered at that pace;
    ``broken`` indexes give no image (corrupt); after the last one: the end, or
    ``fail_with`` raised."""

    def __init__(self, n: int, *, broken: tuple[int, ...] = (),
                 fail_with: BaseException | None = None) -> None:
        super().__init__("cam", size=(W, H), rate_hz=100.0, clock="monotonic")
        self.n, self.broken, self.fail_with = n, broken, fail_with
        self.k = 0
        self.t0 = time.monotonic()

    def _next(self, timeout_s: float) -> RawFrame | None:
        if self.k >= self.n:
            if self.fail_with is not None:
                raise self.fail_with
            return None
        k, self.k = self.k, self.k + 1
        time.sleep(max(0.0, self.t0 + 0.01 * k - time.monotonic()))  # a live camera's pace
        image = None if k in self.broken else np.full((H, W), k % 256, np.uint8)
        return RawFrame(image, self.t0 + 0.01 * k, k)


class _Autopilot:
    """On the ground; ``attitude_at`` raises for the frames in ``raise_at``, returns None for
    those in ``none_at`` (frame k is captured at ``t0 + 0.01 k``)."""

    def __init__(self, t0: float, raise_at: tuple[int, ...] = (),
                 none_at: tuple[int, ...] = ()) -> None:
        self.t0, self.raise_at, self.none_at = t0, raise_at, none_at

    def _k(self, t_s: float) -> int:
        return round((t_s - self.t0) / 0.01)

    def time_s(self) -> float:
        return time.monotonic()

    def status(self) -> VehicleStatus:
        return VehicleStatus(self.time_s(), False, False, True, True, None, None, None, None)

    def attitude_at(self, t_s: float) -> Attitude | None:
        k = self._k(t_s)
        if k in self.raise_at:
            raise IndexError("attitude history index out of range")
        return None if k in self.none_at else Attitude(t_s, 0.0, 0.0)

    def arm_and_takeoff(self, height_m: float) -> None: ...
    def send_velocity(self, setpoint: VelocitySetpoint) -> None: ...
    def land(self) -> None: ...
    def hold(self) -> None: ...


class _Estimator:
    """Raises ValueError on ``bad_image`` frames and RuntimeError on ``crash`` frames (the
    frame's pixels are its index); otherwise no estimate."""

    def __init__(self, bad_image: tuple[int, ...] = (), crash: tuple[int, ...] = ()) -> None:
        self.bad_image, self.crash = bad_image, crash
        self.seen: list[int] = []

    def process(self, image: np.ndarray, attitude: Attitude, t_s: float) -> Any:
        k = int(image[0, 0])
        if k in self.bad_image:
            raise ValueError(f"image {k} cannot be used")
        if k in self.crash:
            raise RuntimeError(f"OpenCV failed on {k}")
        self.seen.append(k)

        class Result:
            estimate = None
            reason = "pattern not seen"
            detections = ()
        return Result()


class _Controller:
    def __init__(self) -> None:
        self.commands: list[Command] = []

    def step(self, t_s: float, estimate: Any, vehicle: VehicleStatus) -> ControllerOutput:
        return ControllerOutput(t_s, Action.NONE, None, Mode.TELEOPERATED, "idle")

    def command(self, command: Command, t_s: float) -> CommandResult:
        self.commands.append(command)
        return CommandResult(True)


def _loop(source: _Frames, autopilot: _Autopilot, estimator: _Estimator, said: list[str],
          **kwargs: Any) -> OnboardLoop:
    config = OnboardConfig(control_dt_s=0.01, attitude_wait_s=0.01, frame_timeout_s=0.05,
                           max_time_s=kwargs.pop("max_time_s", 5.0))
    return OnboardLoop(source, autopilot, estimator, _Controller(), config,  # type: ignore[arg-type]
                       say=said.append, **kwargs)


def test_every_kind_of_bad_frame_is_skipped_counted_and_said_and_the_flight_goes_on() -> None:
    source = _Frames(12, broken=(5,))
    autopilot = _Autopilot(source.t0, raise_at=(1, 7), none_at=(2,))
    estimator = _Estimator(bad_image=(3,), crash=(4, 8))
    said: list[str] = []
    loop = _loop(source, autopilot, estimator, said)
    why = loop.run(threading.Event())
    # Every frame after a failure was still used: only the end of the stream ended it.
    assert estimator.seen == [0, 6, 9, 10, 11]
    assert why == "the camera ended: cam: end of the stream" and loop.failure is None
    assert loop.frames_skipped == {"no attitude": 3, "unusable image": 1, "frame error": 2,
                                   "corrupt frame": 1}
    text = "\n".join(said)
    assert "IndexError: attitude history index out of range" in text
    assert "frame 3 not used: image 3 cannot be used" in text
    assert "frame 4 not used: RuntimeError: OpenCV failed on 4" in text
    assert "cam (frame 5): corrupt frame dropped" in text
    # The first of each kind is said, the rest counted; the counts at the end.
    assert text.count("OpenCV failed") == 1
    assert "frames not used: " in text and "2 frame error" in text and "3 no attitude" in text
    # Frames without attitude are recorded (no estimate), the others are not.
    assert loop.frames_processed == 8


@pytest.mark.parametrize("error, reason", [
    (SourceError("cam: capture failed: device unplugged"), "cam: capture failed: device "
                                                           "unplugged"),
    (TypeError("grab() returned garbage"), "cam: reading raised TypeError: grab() returned "
                                           "garbage"),
])
def test_a_camera_lost_ends_the_flight_as_a_failure_that_says_why(
        error: BaseException, reason: str) -> None:
    source = _Frames(3, fail_with=error)
    said: list[str] = []
    loop = _loop(source, _Autopilot(source.t0), _Estimator(), said)
    why = loop.run(threading.Event())
    assert why == f"the camera ended: the camera failed: {reason}"
    assert loop.failure == f"the camera failed: {reason}"
    assert any(f"ended (the camera ended: the camera failed: {reason})" in s for s in said)


def test_commands_still_pending_at_max_time_are_said_which_and_how_many(tmp_path: Path) -> None:
    source = _Frames(10_000)  # delivers for longer than the flight
    said: list[str] = []
    recorder = FlightRecorder(FlightLogWriter(tmp_path / "f.mcap"))
    commands = [ScheduledCommand(0.0, TakeOff(1.0)), ScheduledCommand(30.0, Land()),
                ScheduledCommand(45.5, Land())]
    loop = _loop(source, _Autopilot(source.t0), _Estimator(), said, max_time_s=0.2,
                 commands=commands, recorder=recorder)
    why = loop.run(threading.Event())
    assert why == "--max-time 0.2 s reached" and loop.failure is None
    assert [c.at_s for c in loop.unsent] == [30.0, 45.5]
    line = next(s for s in said if "not sent" in s)
    assert "2 scheduled command(s) not sent" in line
    assert "Land at 30 s, Land at 45.5 s" in line and "--max-time 0.2 s reached" in line
    with FlightLogReader(tmp_path / "f.mcap") as reader:
        events = [e.text for e in reader.values(TOPICS["events"])]
    assert any("commands: 2 scheduled command(s) not sent" in e for e in events)
