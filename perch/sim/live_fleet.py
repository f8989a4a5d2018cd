"""A fleet scenario in real time, directed from the fleet ground station (``perch sim
--scenario fleet-* --ground-station``, ``docs/fleet.md``).

:class:`LiveFleet` flies a fleet on the same stepping as the batch run
(:class:`perch.sim.fleet.FleetRun`: one world, every UAV's own loop, the landing order
and the separation monitor), paced to the wall clock
(:class:`~perch.sim.clock.WallClock`, ``speedup`` times faster if asked). Each UAV gets
its own :class:`~perch.groundstation.session.ControllerSession`, as a single live run
does (:class:`perch.sim.live.LiveSimulation`): its annotated camera frames, its control
steps, estimates and events. Commands from the page reach that UAV's controller between
control steps, under its session's lock, which its control steps also hold. A command
from the page is the operator's: it is not held by the landing order (the scenario's
timeline's Land is).

:meth:`LiveFleet.plan` is the fleet page's plan view, from the simulator's truth (the
world frame ``w``): every UAV (its robot, priority, state, mode, height above the ground,
why it failed, whether the landing order holds its Land) and every robot, and the
separation (closest approach so far, the pairs closer than the minimum now). Like a
single live run, it keeps only the newest records and goes on past the scenario's end
until stopped.

:func:`serve_live_fleet` is ``perch sim --scenario fleet-* --ground-station``: the fleet
in this thread, the web server in another, until Ctrl-C.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

from perch.camera import CameraModel
from perch.checks import is_number
from perch.fleet import LandingPhase
from perch.groundstation.session import DEFAULT_DEADMAN_S, ControllerSession
from perch.mission.types import ControllerOutput
from perch.sim.clock import WallClock
from perch.sim.fleet import FleetRun
from perch.sim.fleet_scenario import FleetScenario
from perch.sim.live import _KEEP_ROWS, _MAX_LAG_S, BackgroundRun, serve_until_stopped
from perch.sim.outputs import annotate_frame
from perch.sim.results import FrameRecord, SimEvent

__all__ = ["LiveFleet", "serve_live_fleet"]


class LiveFleet(BackgroundRun):
    """``fleet`` flown in real time; :attr:`sessions` (UAV name -> its session, in the
    fleet's order) and :meth:`plan` are what the fleet ground station serves.

    seed : default the fleet's. speedup : simulated seconds per wall second (> 0;
    ``math.inf``: unpaced). frame_scale : size of the published camera images relative to
    the camera's. deadman_s : each session's dead-man time (wall clock, s). render : False
    publishes no images and gives no estimates (tests of the plumbing). threads : the
    cameras' threads (:func:`perch.sim.fleet.run_fleet`).
    """

    def __init__(self, fleet: FleetScenario, seed: int | None = None, *, speedup: float = 1.0,
                 frame_scale: float = 0.5, deadman_s: float = DEFAULT_DEADMAN_S,
                 camera: CameraModel | None = None, render: bool = True, threads: int = 1,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        if not (is_number(speedup) and speedup > 0 and not math.isnan(speedup)):
            raise ValueError(f"speedup must be > 0 (inf: unpaced), got {speedup!r}")
        if not (is_number(frame_scale) and 0.1 <= frame_scale <= 1.0):
            raise ValueError(f"frame_scale must be in [0.1, 1], got {frame_scale!r}")
        self.fleet = fleet
        self.speedup = float(speedup)
        self.frame_scale = float(frame_scale)
        self._stop = threading.Event()
        self._clock = WallClock(self.speedup, wall_clock, self._stop.wait, _MAX_LAG_S)
        self._run = FleetRun(fleet, seed, camera=camera, on_frame=self._on_frame,
                             threads=threads, keep_records=_KEEP_ROWS, render=render)
        self.seed = self._run.seed
        self.sessions: dict[str, ControllerSession] = {}
        for k, (member, loop) in enumerate(zip(fleet.members, self._run.loops, strict=True)):
            session = ControllerSession(
                loop.controller, deadman_s=deadman_s,
                on_accepted=loop.timeline.command_accepted, wall_clock=wall_clock,
                info={"flight": "simulator (fleet)", "fleet": fleet.name, "vehicle": member.name,
                      "priority": k + 1, "seed": self.seed, "speedup": self.speedup})
            self.sessions[member.name] = session
            loop.records.add_listener(self._publisher(session))
            loop.around_control = self._controlled(session, loop)
        self._clock.on_event = self._run.loops[0].event
        self._plan_lock = threading.Lock()
        self._plan: dict[str, Any] = {}
        self._update_plan()
        self._thread = None
        self._error = None

    _thread_name = "perch-live-fleet"

    # -- what the ground station reads ------------------------------------------------------
    def plan(self) -> dict[str, Any]:
        """The plan view of the newest control step (JSON-able; see the module docstring)."""
        with self._plan_lock:
            return dict(self._plan)

    @property
    def t_s(self) -> float:
        """Simulated time of the last physics step (s)."""
        return self._run.now_s()

    @property
    def lag_restarts(self) -> int:
        """Times the fleet fell more than 0.5 s behind the wall clock (too slow a machine)."""
        return self._clock.lag_restarts

    def _on_frame(self, name: str, record: FrameRecord) -> None:
        self.sessions[name].publish_frame(annotate_frame(record, self.frame_scale))

    @staticmethod
    def _publisher(session: ControllerSession) -> Callable[[SimEvent], None]:
        def publish(event: SimEvent) -> None:
            session.add_event(event.t_s, event.source, event.text)
        return publish

    @staticmethod
    def _controlled(session: ControllerSession, loop: Any) -> Callable[
            [float, Callable[[], ControllerOutput]], None]:
        def control_step(t: float, step: Callable[[], ControllerOutput]) -> None:
            with session.lock:
                session.set_time(t)
                session.check_deadman()
                out = step()
                session.record_step(out, loop.newest, events=False)
        return control_step

    def _update_plan(self) -> None:
        run = self._run
        vehicles, robots = [], []
        for k, (member, world) in enumerate(zip(run.members, run.worlds, strict=True)):
            state = world.vehicle.state
            x, y, z = state.position_w
            phase = run.coordinator.phases[k]
            session = self.sessions[member.name]
            robot = self.fleet.members[k].robot_name or \
                self.fleet.members[k].pattern_source.rsplit("/", 1)[-1]
            failed = run.coordinator.reasons[k] or "failed" if phase is LandingPhase.FAILED \
                else None
            with session.lock:
                controller = member.loop.controller
                row = {"id": member.name, "robot": robot, "priority": k + 1,
                       "state": controller.state, "mode": controller.mode.value,
                       "link_ok": True, "in_air": not state.landed, "x_m": x, "y_m": y,
                       "z_m": z, "yaw_rad": state.yaw_rad, "failed": failed,
                       "held_land": bool(member.held_for)}
            vehicles.append(row)
            rx, ry, _ = world.robot.pattern_origin_w()
            robots.append({"robot": robot, "of": member.name, "x_m": rx, "y_m": ry})
        monitor = run.monitor
        close_now = sorted({(v.a, v.b) for v in monitor.all_violations() if v.t_end_s is None})
        closest = monitor.closest_m
        plan = {"frame": "w (the simulator's truth)", "t_s": run.now_s(), "vehicles": vehicles,
                "robots": robots,
                "separation": {"min_m": monitor.min_separation_m,
                               "closest_m": closest if math.isfinite(closest) else None,
                               "close_now": [[run.members[a].name, run.members[b].name]
                                             for a, b in close_now]}}
        with self._plan_lock:
            self._plan = plan

    # -- running ----------------------------------------------------------------------------
    def run(self, max_time_s: float | None = None) -> float:
        """Fly until :meth:`stop` (or ``max_time_s`` simulated, or the fleet's
        ``duration_s``), paced to the wall clock; returns the simulated time reached."""
        run, clock = self._run, self._clock
        clock.begin(run.now_s())
        while not self._stop.is_set() and not run.done(to_end=False):
            t = run.step()
            if run.n % run.control_steps == 0:
                self._update_plan()
                clock.after_control(t)
            if max_time_s is not None and t >= max_time_s - 1e-9:
                break
        return run.now_s()

    def _failed(self, exc: BaseException) -> None:  # on every vehicle's page
        for session in self.sessions.values():
            session.add_event(self.t_s, "world", f"the simulation stopped: {exc!r}")

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the run (wait for the background thread) and the UAVs' vehicles."""
        super().stop(timeout_s)
        self._run.close()


def serve_live_fleet(fleet: FleetScenario, seed: int | None = None, *,
                     host: str = "127.0.0.1", port: int = 8765, speedup: float = 1.0,
                     out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> int:
    """``perch sim --scenario fleet-* --ground-station``: fly ``fleet`` in real time and
    serve the fleet ground station on ``host:port`` until Ctrl-C. Prints the page's
    address with the token once. Returns the exit status (2: the port cannot be opened)."""
    from perch.groundstation.fleet import create_fleet_app
    from perch.groundstation.server import LOCAL_HOSTS, generate_token

    live = LiveFleet(fleet, seed, speedup=speedup, threads=len(fleet.members))
    token = generate_token()
    app = create_fleet_app(live.sessions, token, plan=live.plan,
                           info={"flight": "simulator (fleet)", "fleet": fleet.name,
                                 "seed": live.seed, "speedup": speedup},
                           allowed_hosts=LOCAL_HOSTS if host in LOCAL_HOSTS else None)
    return serve_until_stopped(
        live, app, token, host, port, "fleet ground station",
        f"flying {fleet.name!r} ({len(fleet.members)} UAVs, seed {live.seed}) at "
        f"{speedup:g}x real time", out, err)
