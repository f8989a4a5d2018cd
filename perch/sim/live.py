"""The closed-loop simulator in real time, directed from the web ground station.

:class:`LiveSimulation` flies a scenario on the simulation loop every mode shares
(:class:`perch.sim.loop.SimulationLoop`: the same physics, camera, modelled estimator
and high-level controller as :func:`~perch.sim.runner.run_scenario`), the built-in
vehicle paced to the wall clock (:class:`~perch.sim.clock.WallClock`, ``speedup``
times faster if asked), and publishes to a :class:`~perch.groundstation.session.ControllerSession`:

- every frame the estimator consumed, annotated as in the run's video (markers,
  pattern axes, caption: :func:`perch.sim.outputs.annotate_frame`);
- every control step's output, the newest estimate and every event (timeline,
  controller, autopilot, world).

Commands come from the ground station (``session.submit``) in addition to the
scenario's timeline (``timeline=False`` ignores the timeline; the ``empty``
scenario has none: the UAV stands on the still robot). They are applied between
control steps at the time of the last step, under the session's lock, which
every control step also holds: the controller is never used by two threads at
once. Unlike :func:`~perch.sim.runner.run_scenario`, a live run does not stop
at the scenario's end trigger or duration unless ``stop_at_end`` is set, and
keeps only the newest records (it can run for hours).

:func:`serve_live` is ``perch sim --ground-station``: the simulation in this
thread, the web server in another, until Ctrl-C.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Self, TextIO

from perch.camera import CameraModel
from perch.checks import is_number
from perch.groundstation.session import DEFAULT_DEADMAN_S, ControllerSession
from perch.mission.types import ControllerOutput
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.clock import WallClock
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.outputs import annotate_frame
from perch.sim.results import FrameRecord, SimEvent
from perch.sim.scenario import Scenario
from perch.sim.vehicle import BuiltinVehicle

__all__ = ["BackgroundRun", "LiveSimulation", "serve_live", "serve_until_stopped"]

#: Records kept by a live run (rows of the runner's log, frames, events), the newest.
_KEEP_ROWS = 2000
#: Running behind the wall clock by more than this (s) restarts the pacing (no catch-up rush).
_MAX_LAG_S = 0.5


class BackgroundRun:
    """A live run that can fly in a daemon thread: :meth:`start`, :meth:`stop`,
    :attr:`error`, :attr:`running`, a context manager. A subclass sets ``_stop`` (a
    :class:`threading.Event` its :meth:`run` watches), ``_thread = None`` and
    ``_error = None``, and says a failure where its pages show it (:meth:`_failed`)."""

    _stop: threading.Event
    _thread: threading.Thread | None
    _error: BaseException | None
    _thread_name = "perch-live"

    def run(self, max_time_s: float | None = None) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _failed(self, exc: BaseException) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def t_s(self) -> float:  # pragma: no cover - abstract
        """Simulated time reached (s)."""
        raise NotImplementedError

    def start(self, max_time_s: float | None = None) -> Self:
        """Run in a daemon thread (:meth:`stop` ends it; :attr:`error` tells if it failed)."""
        if self._thread is not None:
            raise RuntimeError(f"this {type(self).__name__} was already started")

        def target() -> None:
            try:
                self.run(max_time_s)
            except BaseException as exc:  # reported by stop() and error
                self._error = exc
                self._failed(exc)

        self._thread = threading.Thread(target=target, name=self._thread_name, daemon=True)
        self._thread.start()
        return self

    @property
    def error(self) -> BaseException | None:
        """What ended the background run, if it failed."""
        return self._error

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the run (and wait for the background thread)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class LiveSimulation(BackgroundRun):
    """``scenario`` flown in real time; :attr:`session` is what the ground station serves.

    seed : default the scenario's.
    speedup : simulated seconds per wall second (> 0; ``math.inf``: as fast as it goes).
    timeline : follow the scenario's timeline (False: only the ground station commands).
    stop_at_end : stop at the scenario's end trigger or ``duration_s`` (default: run
        until :meth:`stop`).
    frame_scale : size of the published camera image relative to the camera's.
    deadman_s : the ground station's dead-man time (wall clock, s).
    render : False publishes no camera images and gives no estimates (tests of the plumbing).

    The run is :class:`perch.sim.loop.SimulationLoop` with the built-in vehicle and a
    :class:`~perch.sim.clock.WallClock`; every control step holds the session's lock.
    """

    def __init__(self, scenario: Scenario, seed: int | None = None, *, speedup: float = 1.0,
                 timeline: bool = True, stop_at_end: bool = False, frame_scale: float = 0.75,
                 deadman_s: float = DEFAULT_DEADMAN_S, camera: CameraModel | None = None,
                 pattern: Pattern = PAPER_PATTERN, render: bool = True,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        if not (is_number(speedup) and speedup > 0 and not math.isnan(speedup)):
            raise ValueError(f"speedup must be > 0 (inf: unpaced), got {speedup!r}")
        if not (is_number(frame_scale) and 0.1 <= frame_scale <= 1.0):
            raise ValueError(f"frame_scale must be in [0.1, 1], got {frame_scale!r}")
        seed = scenario.seed if seed is None else int(seed)
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed!r}")
        self.scenario = scenario
        self.seed = seed
        self.speedup = float(speedup)
        self.stop_at_end = stop_at_end
        self.frame_scale = float(frame_scale)
        self._stop = threading.Event()
        camera = camera if camera is not None else CameraModel.paper_default()
        world = build_world(scenario, RunSeeds.from_seed(seed))
        self._clock = WallClock(self.speedup, wall_clock, self._stop.wait, _MAX_LAG_S)
        loop = SimulationLoop(scenario, seed, world=world,
                              vehicle=BuiltinVehicle(world, camera), clock=self._clock,
                              camera=camera, pattern=pattern, render=render,
                              on_frame=self._on_frame, keep_records=_KEEP_ROWS)
        loop.timeline.enabled = timeline
        self._clock.on_event = loop.event
        self._loop = loop
        self.session = ControllerSession(
            loop.controller, deadman_s=deadman_s, on_accepted=loop.timeline.command_accepted,
            wall_clock=wall_clock,
            info={"flight": "simulator", "scenario": scenario.name, "seed": seed,
                  "speedup": self.speedup, "timeline": timeline})
        loop.records.add_listener(self._publish_event)
        loop.around_control = self._control_step
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    @property
    def t_s(self) -> float:
        """Simulated time of the last control step (s)."""
        return self.session.t_s

    @property
    def lag_restarts(self) -> int:
        """Times the run fell more than 0.5 s behind the wall clock (the machine is too slow)."""
        return self._clock.lag_restarts

    def _on_frame(self, record: FrameRecord) -> None:
        self.session.publish_frame(annotate_frame(record, self.frame_scale))

    def _publish_event(self, event: SimEvent) -> None:
        self.session.add_event(event.t_s, event.source, event.text)

    def _control_step(self, t: float, step: Callable[[], ControllerOutput]) -> None:
        """One control step under the session's lock (the ground station's commands are
        applied between steps under it too), published to the session."""
        session = self.session
        with session.lock:
            session.set_time(t)
            session.check_deadman()
            out = step()
            session.record_step(out, self._loop.newest, events=False)

    # -- running ----------------------------------------------------------------------------------
    def run(self, max_time_s: float | None = None) -> float:
        """Fly until :meth:`stop` (or ``max_time_s`` simulated, or the scenario's end if
        ``stop_at_end``), paced to the wall clock; returns the simulated time reached.
        A later call goes on from there."""
        self._loop.run(until_s=max_time_s, to_end=self.stop_at_end,
                       should_stop=self._stop.is_set)
        return self._loop.now_s()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the run, then end its drawing thread (a later :meth:`run` starts another)."""
        super().stop(timeout_s)
        if not self.running:
            self._loop.close()

    _thread_name = "perch-live-sim"

    def _failed(self, exc: BaseException) -> None:
        self.session.add_event(self.session.t_s, "world", f"the simulation stopped: {exc!r}")


def serve_live(scenario: Scenario, seed: int | None = None, *, host: str = "127.0.0.1",
               port: int = 8765, speedup: float = 1.0, out: TextIO = sys.stdout,
               err: TextIO = sys.stderr) -> int:
    """``perch sim --ground-station``: fly ``scenario`` in real time and serve the ground
    station on ``host:port`` until Ctrl-C. Prints the page's address with the token once.
    Returns the exit status (2: the port cannot be opened)."""
    from perch.groundstation.server import LOCAL_HOSTS, create_app, generate_token

    sim = LiveSimulation(scenario, seed, speedup=speedup)
    token = generate_token()
    app = create_app(sim.session, token,
                     allowed_hosts=LOCAL_HOSTS if host in LOCAL_HOSTS else None)
    return serve_until_stopped(
        sim, app, token, host, port, "ground station",
        f"flying {scenario.name!r} (seed {sim.seed}) at {speedup:g}x real time", out, err)


def serve_until_stopped(live: BackgroundRun, app: Any, token: str, host: str, port: int,
                        page: str, flying: str, out: TextIO, err: TextIO) -> int:
    """Serve ``app`` (the ground station of ``live``, ``page`` its name) on ``host:port``
    while ``live`` flies in this thread until Ctrl-C or SIGTERM; prints the page's address
    with ``token`` once, and ``flying``. Returns the exit status (2: the port cannot be
    opened; ``live`` is then stopped)."""
    from perch.groundstation.server import LOCAL_HOSTS, BackgroundServer

    try:
        server = BackgroundServer(app, host, port)
    except OSError as exc:
        live.stop()
        print(f"perch sim: cannot listen on {host}:{port}: {exc}", file=err)
        return 2
    if host not in LOCAL_HOSTS:
        print(f"perch sim: WARNING: the {page} listens on {host}, not on localhost: "
              f"anyone who can reach it sees the flight, and the token is all that stands "
              f"between them and the controls", file=err)
    server.start()
    restore = None
    if threading.current_thread() is threading.main_thread():  # stop cleanly on SIGTERM too
        restore = signal.signal(signal.SIGTERM, lambda *_: live._stop.set())
    print(f"{page}: {server.url}#token={token}", file=out)
    print(f"command token (printed once): {token}", file=out)
    print(f"{flying}; Ctrl-C stops", file=out, flush=True)
    try:
        live.run()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        live.stop()
        if restore is not None:
            signal.signal(signal.SIGTERM, restore)
    print(f"perch sim: stopped at {live.t_s:.1f} s simulated", file=err)
    return 0
