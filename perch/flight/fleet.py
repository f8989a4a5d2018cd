"""Several vehicles flown by one process: ``perch fly --fleet FILE`` (``docs/fleet.md``).

Each vehicle is flown exactly as ``perch fly`` flies one: its own camera, adapter,
estimator (which knows the other robots' patterns as foreign), controller and
:class:`~perch.flight.onboard.OnboardLoop`, each loop on its own thread. On top,
:class:`FleetFlight` (the calling thread, at ``supervise_rate_hz``) keeps the fleet's
rules of :mod:`perch.fleet`:

- **separation**: the position in the plan frame (its ``origin_xy_m`` plus its
  autopilot's local position, :meth:`~perch.autopilot.mavlink.MavlinkAutopilot.local_pose`)
  of every UAV in the air goes to a :class:`~perch.fleet.SeparationMonitor` (UAVs parked
  side by side on the ground are not a conflict); two UAVs closer than the minimum is
  said (an event of both) when it starts and when it ends, and the closest approach is
  in :meth:`FleetFlight.snapshot` and the summary;
- **landing order** (:func:`~perch.fleet.landing_order`, priority = the vehicle's place
  in the fleet file): a Land for a UAV (scheduled or from the ground station) while a
  higher-priority UAV is still in the air within ``landing_radius_m`` of its landing
  point (its robot, seen by its camera, else the UAV itself) is accepted and held
  (:class:`FleetController`): the UAV keeps following and lands once those have landed
  or failed; another command meanwhile cancels the held Land;
- **a vehicle that fails** (its link lost: no HEARTBEAT; its flight ended: camera lost,
  a crash of its thread) is said once, naming it, and the others fly on; the landing
  order no longer waits for it. A link that comes back is said too.

It ends when ``stop`` is set (Ctrl-C), or when every vehicle's flight has ended; each
loop leaves its vehicle as ``on_exit`` says (:meth:`OnboardLoop.shutdown`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from perch.fleet import SeparationMonitor, landing_order
from perch.geometry import rotate_planar
from perch.messages import PoseEstimate, VehicleStatus
from perch.mission.commands import Command, CommandResult, Land
from perch.mission.types import ControllerOutput, Mode

__all__ = ["FleetController", "FleetFlight", "FleetVehicle", "LandingGate"]

_log = logging.getLogger(__name__)

#: An estimate older than this (s, adapter clock) no longer places the robot on the plan.
_ROBOT_FRESH_S = 1.0


class LandingGate:
    """Who may land now (see the module docstring): the fleet's state, written by the
    supervisor, read by every vehicle's :class:`FleetController`. Thread-safe.

    ids : the vehicles in priority order. radius_m : landings closer than this conflict.
    """

    def __init__(self, ids: Sequence[str], radius_m: float) -> None:
        self.ids = tuple(ids)
        self.radius_m = float(radius_m)
        self._lock = threading.Lock()
        n = len(self.ids)
        self._airborne = [False] * n
        self._failed = [False] * n
        self._point: list[tuple[float, float] | None] = [None] * n

    def update(self, index: int, *, airborne: bool, failed: bool,
               landing_xy_m: tuple[float, float] | None) -> None:
        """Vehicle ``index`` now: in the air, failed, its landing point in the plan frame."""
        with self._lock:
            self._airborne[index] = airborne
            self._failed[index] = failed
            self._point[index] = landing_xy_m

    def waiting_for(self, index: int) -> tuple[str, ...]:
        """The ids of the higher-priority UAVs vehicle ``index`` must let land first:
        in the air, not failed, their landing point within ``radius_m`` of its own (all
        of them in the air and not failed when its own point is unknown)."""
        with self._lock:
            others = [j for j in range(index) if self._airborne[j] and not self._failed[j]]
            own = self._point[index]
            if own is None:
                return tuple(self.ids[j] for j in others)
            near = []
            for j in others:
                point = self._point[j]
                if point is None:
                    near.append(j)
                    continue
                waits = landing_order([point, own], self.radius_m)[1]
                if waits:
                    near.append(j)
            return tuple(self.ids[j] for j in near)


class FleetController:
    """A vehicle's controller (anything with ``step`` and ``command``: the high-level
    controller, or the precision-landing guidance wrapping it) under the fleet's landing
    order: a Land the :class:`LandingGate` says must wait is held and given to the
    controller at the first step the gate allows it. Everything else is the controller's."""

    def __init__(self, controller: Any, gate: LandingGate, index: int) -> None:
        self.controller = controller
        self.gate = gate
        self.index = index
        self._held: Command | None = None
        self._held_said: tuple[str, ...] = ()
        #: The newest estimate the controller was given (the robot on the plan).
        self.newest: PoseEstimate | None = None

    def __getattr__(self, name: str) -> Any:
        if name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    @property
    def state(self) -> str:
        return str(self.controller.state)

    @property
    def held(self) -> bool:
        """A Land is waiting for the landing order."""
        return self._held is not None

    def command(self, cmd: Command, t_s: float) -> CommandResult:
        # Only a Land the controller would take is held (it takes one only in autonomous
        # mode); any other is its to refuse, with its reason, now.
        if isinstance(cmd, Land) and getattr(self.controller, "mode", None) is Mode.AUTONOMOUS:
            waiting = self.gate.waiting_for(self.index)
            if waiting:
                self._held, self._held_said = cmd, waiting
                return CommandResult(True, f"held: lands after {', '.join(waiting)} (landing "
                                           f"order: a lower layer within "
                                           f"{self.gate.radius_m:g} m lands first)")
        elif self._held is not None:
            self._held = None  # any other command replaces the held Land
            result: CommandResult = self.controller.command(cmd, t_s)
            note = "; the held Land is cancelled"
            return CommandResult(result.accepted, (result.reason + note) if result.reason
                                 else note.lstrip("; "))
        result = self.controller.command(cmd, t_s)
        return result

    def step(self, t_s: float, estimate: PoseEstimate | None,
             vehicle: VehicleStatus) -> ControllerOutput:
        if estimate is not None:
            self.newest = estimate
        events: list[str] = []
        if self._held is not None:
            waiting = self.gate.waiting_for(self.index)
            if not waiting:
                held, self._held = self._held, None
                result = self.controller.command(held, t_s)
                verdict = "accepted" if result.accepted else f"refused ({result.reason})"
                events.append(f"landing order: {', '.join(self._held_said)} landed or "
                              f"failed: the held Land is given: {verdict}")
        out: ControllerOutput = self.controller.step(t_s, estimate, vehicle)
        if events:
            out = dataclasses.replace(out, events=tuple(events) + out.events)
        return out


@dataclass
class FleetVehicle:
    """One vehicle of a fleet flight.

    id, robot : names. loop : its :class:`~perch.flight.onboard.OnboardLoop` (built on a
    :class:`FleetController`). controller : that FleetController. origin_xy_m : its EKF
    origin in the plan frame (east, north; m). session : its ground station session or
    None (fleet events go there too).
    """

    id: str
    robot: str
    loop: Any
    controller: FleetController
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    session: Any = None
    #: Set by :class:`FleetFlight`: why the vehicle failed ("" while it has not).
    failed: str = ""
    ended: str = ""


class FleetFlight:
    """Fly every vehicle of ``vehicles`` (priority order) together; see the module doc.

    separation_m : the minimum distance between two UAVs (m). say : progress lines.
    supervise_rate_hz : how often positions, links and the landing order are looked at.
    """

    def __init__(self, vehicles: Sequence[FleetVehicle], gate: LandingGate, *,
                 separation_m: float = 2.0, say: Callable[[str], None] = print,
                 supervise_rate_hz: float = 10.0) -> None:
        if not vehicles:
            raise ValueError("a fleet flight needs at least one vehicle")
        if not (math.isfinite(supervise_rate_hz) and supervise_rate_hz > 0):
            raise ValueError(f"supervise_rate_hz must be > 0, got {supervise_rate_hz!r}")
        self.vehicles = list(vehicles)
        self.gate = gate
        self.say = say
        self.monitor = SeparationMonitor(separation_m)
        self.period_s = 1.0 / supervise_rate_hz
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {"vehicles": [], "robots": [], "separation": {}}
        self._close_pairs: set[tuple[int, int]] = set()
        self._link_down: set[int] = set()
        self._t0 = time.monotonic()

    # ------------------------------------------------------------------ positions

    @staticmethod
    def _pose(ap: Any) -> Any:
        local_pose = getattr(ap, "local_pose", None)
        try:
            return local_pose() if local_pose is not None else None
        except Exception:  # an adapter without a position yet
            return None

    def _look(self, k: int, v: FleetVehicle) -> dict[str, Any]:
        """Vehicle ``k`` now, for the plan, the gate and the monitor."""
        ap = v.loop.autopilot
        row: dict[str, Any] = {"id": v.id, "robot": v.robot, "priority": k,
                               "state": v.controller.state, "held_land": v.controller.held,
                               "failed": v.failed or None, "ended": v.ended or None,
                               "link_ok": bool(getattr(ap, "link_ok", True)),
                               "mode": str(getattr(ap, "mode", "?"))}
        try:
            status = ap.status()
            row["in_air"], row["armed"] = bool(status.in_air), bool(status.armed)
        except Exception as exc:  # a lost link: shown, never raised
            row["in_air"], row["armed"], row["status_error"] = None, None, str(exc)
        pose = self._pose(ap)
        if pose is not None:
            ox, oy = v.origin_xy_m
            row.update(x_m=ox + pose.x_e_m, y_m=oy + pose.y_n_m, z_m=pose.z_u_m,
                       yaw_rad=pose.yaw_enu_rad)
        robot = None
        est = v.controller.newest
        if pose is not None and est is not None:
            now = ap.time_s()
            if now - est.t_s <= _ROBOT_FRESH_S:
                p = est.pattern_in_stabilized  # s: x forward, y left, heading of the body
                dx, dy = rotate_planar(p.x_m, p.y_m, pose.yaw_enu_rad)
                robot = {"robot": v.robot, "of": v.id, "x_m": row["x_m"] + dx,
                         "y_m": row["y_m"] + dy, "age_s": now - est.t_s}
        row["robot_xy"] = None if robot is None else (robot["x_m"], robot["y_m"])
        return row

    # ------------------------------------------------------------------ supervision

    def _say(self, k: int | None, text: str) -> None:
        self.say(f"fleet: {text}")
        targets = self.vehicles if k is None else [self.vehicles[k]]
        for v in targets:
            if v.session is not None:
                try:
                    v.session.add_event(v.loop.autopilot.time_s(), "fleet", text)
                except Exception:  # the page is not the flight
                    _log.exception("fleet event to %s's page failed", v.id)

    def supervise(self, threads: Sequence[threading.Thread]) -> dict[str, Any]:
        """One look at the fleet: links, ended flights, the gate, separation. Returns the
        snapshot (also kept for :meth:`snapshot`)."""
        rows = []
        for k, v in enumerate(self.vehicles):
            if not threads[k].is_alive() and not v.ended:
                v.ended = v.loop.ended_because or "ended"
                if v.loop.failure is not None and not v.failed:
                    v.failed = f"its flight ended: {v.loop.failure}"
                others = len(self.vehicles) - 1
                self._say(None, f"{v.id}: its flight ended ({v.ended})"
                                + (f"; the other {others} fly on" if others and any(
                                    t.is_alive() for t in threads) else ""))
            row = self._look(k, v)
            if not row["link_ok"] and k not in self._link_down:
                self._link_down.add(k)
                if not v.failed:
                    v.failed = "its link was lost (no HEARTBEAT)"
                self._say(None, f"{v.id}: link lost (no HEARTBEAT from its autopilot): it "
                                f"is no longer commanded; the others fly on and the landing "
                                f"order no longer waits for it")
            elif row["link_ok"] and k in self._link_down:
                self._link_down.discard(k)
                v.failed = ""
                self._say(None, f"{v.id}: link back")
            row["failed"] = v.failed or None
            rows.append(row)
            point = row["robot_xy"] or ((row["x_m"], row["y_m"]) if "x_m" in row else None)
            self.gate.update(k, airborne=bool(row["in_air"]), failed=bool(v.failed),
                             landing_xy_m=point)
        self._separation(rows)
        robots = [{"robot": r["robot"], "of": r["id"], "x_m": r["robot_xy"][0],
                   "y_m": r["robot_xy"][1]} for r in rows if r["robot_xy"] is not None]
        snap = {"t_s": time.monotonic() - self._t0, "vehicles": rows, "robots": robots,
                "separation": {"min_m": self.monitor.min_separation_m,
                               "closest_m": (None if math.isinf(self.monitor.closest_m)
                                             else self.monitor.closest_m),
                               "close_now": [[self.vehicles[a].id, self.vehicles[b].id]
                                             for a, b in sorted(self._close_pairs)]}}
        with self._lock:
            self._snapshot = snap
        return snap

    def _separation(self, rows: Sequence[dict[str, Any]]) -> None:
        placed = {k: (r["x_m"], r["y_m"], r["z_m"]) for k, r in enumerate(rows)
                  if "x_m" in r and r["link_ok"] and r["in_air"]}
        t = time.monotonic() - self._t0
        self.monitor.update(t, list(placed.values()))
        now: set[tuple[int, int]] = set()
        for a, pa in placed.items():
            for b, pb in placed.items():
                if b <= a:
                    continue
                d = math.dist(pa, pb)
                if d < self.monitor.min_separation_m:
                    now.add((a, b))
                    if (a, b) not in self._close_pairs:
                        ida, idb = self.vehicles[a].id, self.vehicles[b].id
                        for k in (a, b):
                            self._say(k, f"separation: {ida} and {idb} are {d:.2f} m apart, "
                                         f"under the {self.monitor.min_separation_m:g} m "
                                         f"minimum")
        for a, b in self._close_pairs - now:
            ida, idb = self.vehicles[a].id, self.vehicles[b].id
            for k in (a, b):
                self._say(k, f"separation: {ida} and {idb} are apart again")
        self._close_pairs = now

    def snapshot(self) -> dict[str, Any]:
        """The newest look at the fleet (the plan view's data, JSON-able): ``vehicles``
        (id, robot, priority, state, mode, link_ok, in_air, x_m/y_m/z_m/yaw_rad in the
        plan frame when known, failed), ``robots`` (x_m, y_m where a camera sees them),
        ``separation`` (min_m, closest_m, close_now)."""
        with self._lock:
            return dict(self._snapshot)

    # ------------------------------------------------------------------ the flight

    def run(self, stop: threading.Event) -> dict[str, str]:
        """Fly until ``stop`` or every vehicle's flight ended; returns why each ended."""
        stops = [threading.Event() for _ in self.vehicles]
        threads = []
        for v, own_stop in zip(self.vehicles, stops, strict=True):
            def fly(v: FleetVehicle = v, own_stop: threading.Event = own_stop) -> None:
                try:
                    v.loop.run(own_stop)
                except Exception as exc:  # one vehicle's crash is not the fleet's
                    _log.exception("%s: the flight failed", v.id)
                    v.failed = f"its flight failed: {type(exc).__name__}: {exc}"
                    v.loop.ended_because = v.failed

            thread = threading.Thread(target=fly, name=f"perch-fleet-{v.id}", daemon=True)
            threads.append(thread)
            thread.start()
        try:
            while any(t.is_alive() for t in threads):
                self.supervise(threads)
                if stop.wait(self.period_s):
                    break
        finally:
            for own_stop in stops:
                own_stop.set()
            for thread in threads:
                thread.join(15.0)
            self.supervise(threads)
        return {v.id: v.ended or v.loop.ended_because or "?" for v in self.vehicles}
