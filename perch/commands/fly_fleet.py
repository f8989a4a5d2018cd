"""``perch fly --fleet FILE``: several vehicles from one process (``docs/fleet.md``).

Each vehicle of the fleet file (:mod:`perch.flight.fleet_file`) is set up exactly as
``perch fly`` sets up one (its files read by :func:`perch.commands.fly._read`, its camera
opened by ``_open_camera``, its controller built by ``_controller``, its flight log by
``_open_log``), connected on its own link or, with a ``system_id``, on its system's share
of a link several vehicles use (:class:`perch.flight.fleet_link.SharedLink`), and flown
by :class:`perch.flight.fleet.FleetFlight` with the fleet's separation monitor and
landing order. One ground station serves every vehicle on one page with one token
(:func:`perch.groundstation.fleet.create_fleet_app`).

It refuses to start (exit 2, one line naming the fleet file and the field, nothing
commanded, everything opened closed) on a bad fleet file, a file it names that cannot be
read, patterns that share marker ids or dictionaries that differ, a camera that cannot
be opened, or a vehicle that does not answer (``no HEARTBEAT from system 2 on ...``,
naming the systems heard there). Per-vehicle options (``--connect``, ``--camera``,
``--calibration``, ``--pattern``, ``--mission``, ``--control``, ``--commands``,
``--camera-rate``, ``--log``) belong in the fleet file and are refused with ``--fleet``.

Exit status as ``perch fly``: 0 every flight ended as asked; 1 a vehicle failed (its
camera or its link lost: said, naming it); 3 a vehicle's Land was sent and it was not
landed at the end; 2 it did not start.
"""

from __future__ import annotations

import argparse
import functools
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from perch.autopilot.base import AutopilotError
from perch.commands.fly import (
    EXIT_FAILED,
    EXIT_GOAL_NOT_MET,
    FlyError,
    _close,
    _controller,
    _install_signals,
    _landing_missed,
    _open_camera,
    _open_log,
    _read,
    _restore_signals,
    _start_server,
    _warnings,
)

__all__ = ["fly_fleet"]

#: Per-vehicle options of ``perch fly``: their values come from the fleet file.
_PER_VEHICLE = ("connect", "camera", "calibration", "pattern", "mission", "control",
                "commands", "camera_rate", "log")


def _check_args(args: argparse.Namespace) -> None:
    given = [f"--{name.replace('_', '-')}" for name in _PER_VEHICLE
             if getattr(args, name, None) is not None]
    if given:
        raise FlyError(f"--fleet {args.fleet}: {', '.join(given)} belong(s) in the fleet file "
                       f"(each vehicle's connect, camera, calibration, pattern, mission, "
                       f"control, commands, camera_rate_hz, log)")
    for name, value in (("--max-time", args.max_time),
                        ("--connect-timeout", args.connect_timeout)):
        if value is not None and not (value > 0 and value < float("inf")):
            raise FlyError(f"{name} must be a number > 0, got {value}")


def _log_path(args: argparse.Namespace, spec: Any, stamp: str) -> Path | None:
    """The vehicle's flight log (None with ``--no-log``): its ``log`` or
    ``flights/perch-<date>-<time>-<id>.mcap``; a new ``.mcap`` file unless ``--overwrite``."""
    if args.no_log:
        return None
    path: Path = spec.log if spec.log is not None else Path("flights") / f"perch-{stamp}-" \
        f"{spec.id}.mcap"
    if path.suffix.lower() != ".mcap":
        raise FlyError(f"{spec.where}.log: {path}: a flight log is an .mcap file")
    if path.is_dir():
        raise FlyError(f"{spec.where}.log: {path} is a folder")
    if path.exists() and not args.overwrite:
        raise FlyError(f"{spec.where}.log: {path} exists; refusing to replace it "
                       f"(--overwrite replaces it)")
    return path


def _load(args: argparse.Namespace, fleet: Any) -> list[dict[str, Any]]:
    """Every vehicle's files, read and checked (nothing opened yet)."""
    from perch.camera import CameraModel, load_camera
    from perch.control.config import ControlConfig, load_control_config
    from perch.flight.onboard import load_commands
    from perch.mission.config import MissionConfig, load_mission_config
    from perch.pattern import load_pattern

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out: list[dict[str, Any]] = []
    for spec in fleet.vehicles:
        w = spec.where
        item: dict[str, Any] = {"spec": spec, "log": _log_path(args, spec, stamp)}
        item["camera"] = (_read(f"{w}.calibration", spec.calibration, load_camera)
                          if spec.calibration else CameraModel.paper_default())
        item["pattern"] = _read(f"{w}.pattern", spec.pattern, load_pattern)
        item["mission"] = (_read(f"{w}.mission", spec.mission, load_mission_config)
                           if spec.mission else MissionConfig())
        item["control"] = (_read(f"{w}.control", spec.control, load_control_config)
                           if spec.control else ControlConfig())
        mission = item["mission"]
        item["commands"] = (_read(f"{w}.commands", spec.commands,
                                  functools.partial(load_commands, limits=mission))
                            if spec.commands else ())
        for other in out:
            o, p = other["pattern"], item["pattern"]
            if o.dictionary != p.dictionary:
                raise FlyError(f"{w}.pattern: {spec.pattern.name} is of {p.dictionary}, "
                               f"{other['spec'].id}'s of {o.dictionary}: a fleet's patterns "
                               f"share one dictionary")
            shared = sorted(set(o.ids) & set(p.ids))
            if shared:
                raise FlyError(f"{w}.pattern: marker ids {shared} are also on "
                               f"{other['spec'].id}'s robot ({other['spec'].pattern.name}): "
                               f"a fleet's patterns need disjoint ids (perch pattern --design)")
        out.append(item)
    return out


def _connect(args: argparse.Namespace, spec: Any, links: dict[str, Any]) -> Any:
    """The vehicle's adapter: on its own link, or on its system's share of a link."""
    from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig
    from perch.flight.fleet_link import SharedLink
    from perch.sources import redact_credentials

    config = MavlinkConfig(connect_timeout_s=args.connect_timeout)
    shown = redact_credentials(spec.connect)
    try:
        if spec.system_id is None:
            return MavlinkAutopilot(spec.connect, config)
        shared = links.get(spec.connect)
        if shared is None:
            shared = SharedLink(spec.connect, config.source_system, config.source_component,
                                config.connect_timeout_s)
            links[spec.connect] = shared
        share = shared.system(spec.system_id)
        try:
            return MavlinkAutopilot(f"{spec.connect} system {spec.system_id}", config,
                                    link=share)
        except AutopilotError as exc:
            heard = shared.others_heard(spec.system_id)
            also = (f"; heard there: system(s) {', '.join(map(str, heard))}" if heard
                    else "; nothing else heard there either")
            raise AutopilotError(f"{exc}{also}") from None
    except ValueError as exc:
        raise FlyError(f"{spec.where}.connect {shown!r}: {exc}") from None
    except AutopilotError as exc:
        raise FlyError(f"{spec.where}: {redact_credentials(str(exc))}") from None


def fly_fleet(args: argparse.Namespace) -> int:
    """The fleet's flight (see the module docstring); a :class:`FlyError` before it starts."""
    from perch.flight.fleet import FleetController, FleetFlight, FleetVehicle, LandingGate
    from perch.flight.fleet_file import FleetFileError, load_fleet_file
    from perch.flight.onboard import OnboardConfig, OnboardLoop
    from perch.sources import redact_credentials
    from perch.vision import PoseEstimator

    _check_args(args)
    try:
        fleet = load_fleet_file(args.fleet)
    except FleetFileError as exc:
        raise FlyError(str(exc)) from None
    stack: list[Any] = []  # closed in reverse order
    recorders: list[Any] = []
    links: dict[str, Any] = {}
    vehicles: list[FleetVehicle] = []
    parts: list[dict[str, Any]] = []
    gate = LandingGate([v.id for v in fleet.vehicles], fleet.landing_radius_m)
    try:
        loaded = _load(args, fleet)
        patterns = [item["pattern"] for item in loaded]
        for k, item in enumerate(loaded):
            spec = item["spec"]
            prefix = f"perch fly: {spec.id}: "
            camera = item["camera"]
            cam_args = argparse.Namespace(camera=spec.camera, camera_rate=spec.camera_rate_hz,
                                          calibration=spec.calibration)
            try:
                source, first = _open_camera(cam_args, camera)
            except FlyError as exc:
                raise FlyError(f"{spec.where}: {exc}") from None
            stack.append(source)
            autopilot = _connect(args, spec, links)
            stack.append(autopilot)
            print(f"{prefix}camera {source.name} {first.size[0]}x{first.size[1]}; autopilot "
                  f"{autopilot.kind.value if autopilot.kind else '?'} system "
                  f"{spec.system_id or '(the first heard)'} on "
                  f"{redact_credentials(spec.connect)} (mode {autopilot.mode}); robot "
                  f"{spec.robot} ({spec.pattern.name})", flush=True)
            controller = FleetController(_controller(args, autopilot, item, camera, prefix),
                                         gate, k)
            foreign = [p for j, p in enumerate(patterns) if j != k]
            estimator = PoseEstimator(camera, item["pattern"], foreign=foreign)
            recorder = None
            if item["log"] is not None:
                log_args = argparse.Namespace(connect=spec.connect, overwrite=args.overwrite)
                recorder = _open_log(log_args, item["log"], camera, item["pattern"],
                                     source.name)
                recorders.append(recorder)
                stack.append(recorder)
            parts.append({"spec": spec, "source": source, "first": first,
                          "autopilot": autopilot, "controller": controller,
                          "estimator": estimator, "recorder": recorder, "item": item})
        sessions: dict[str, Any] = {}
        if args.ground_station:
            from perch.groundstation.session import ControllerSession

            for part in parts:
                spec = part["spec"]
                sessions[spec.id] = ControllerSession(part["controller"],
                                                      autopilot=part["autopilot"], info={
                    "flight": "real", "fleet": str(args.fleet), "vehicle": spec.id,
                    "robot": spec.robot, "connect": part["autopilot"].url,
                    "camera": part["source"].name})
        for part in parts:
            spec, item = part["spec"], part["item"]
            config = OnboardConfig(control_dt_s=item["control"].dt_s,
                                   frames_on_autopilot_clock=part["source"].clock == "monotonic",
                                   max_time_s=args.max_time, on_exit=args.on_exit)
            session = sessions.get(spec.id)
            loop = OnboardLoop(part["source"], part["autopilot"], part["estimator"],
                               session if session is not None else part["controller"], config,
                               recorder=part["recorder"], commands=item["commands"],
                               session=session, first_frame=part["first"],
                               say=_sayer(f"[{spec.id}] "))
            vehicles.append(FleetVehicle(spec.id, spec.robot, loop, part["controller"],
                                         spec.origin_xy_m, session))
        flight = FleetFlight(vehicles, gate, separation_m=fleet.separation_m, say=_say_line)
        if sessions:
            server = _serve_fleet(args, sessions, flight)
            stack.append(server)
        if args.take_control:
            for part in parts:
                ap = part["autopilot"]
                if ap.status().in_air:
                    try:
                        ap.take_control()
                    except AutopilotError as exc:
                        raise FlyError(f"{part['spec'].where}: --take-control: {exc}") \
                            from None
    except BaseException as exc:  # nothing opened stays open; a refusal leaves no log
        for item_ in reversed(stack):
            _close(item_)
        for shared in links.values():
            shared.close()
        for recorder in recorders:
            recorder.writer.path.unlink(missing_ok=True)
        if isinstance(exc, FlyError):
            raise
        if isinstance(exc, ValueError | OSError | AutopilotError):
            raise FlyError(str(exc) or type(exc).__name__) from None
        raise
    for recorder in recorders:
        stack.remove(recorder)  # each loop closes its own
    stop = threading.Event()
    previous = _install_signals(stop)
    try:
        print(f"flying {len(vehicles)} vehicles; Ctrl-C stops (each vehicle then does: "
              f"{args.on_exit})", flush=True)
        ended = flight.run(stop)
    finally:
        _restore_signals(previous)
        for item_ in reversed(stack):
            _close(item_)
        for shared in links.values():
            shared.close()
    return _summary(vehicles, parts, ended, flight)


#: One line at a time on stdout: every vehicle's loop and the fleet's supervisor say things
#: from their own threads (print writes the text and its newline apart).
_LINES = threading.Lock()


def _say_line(text: str) -> None:
    with _LINES:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()


def _sayer(prefix: str) -> Callable[[str], None]:
    """Progress lines of one vehicle, each starting with ``prefix``."""
    def say(text: str) -> None:
        _say_line(prefix + text)
    return say


def _summary(vehicles: list[Any], parts: list[dict[str, Any]], ended: dict[str, str],
             flight: Any) -> int:
    """Each vehicle's outcome and the fleet's, said; the exit status."""
    status = 0
    missed_any = False
    for v, part in zip(vehicles, parts, strict=True):
        loop, recorder = v.loop, part["recorder"]
        prefix = f"perch fly: {v.id}: "
        print(f"{prefix}{ended[v.id]}; {loop.steps} control steps, {loop.frames_processed} "
              f"frames, {loop.estimates} estimates"
              + (f"; log {recorder.writer.path}" if recorder is not None else ""))
        if _warnings(loop, recorder, prefix) or v.failed:
            if v.failed and loop.failure is None:
                print(f"{prefix}failed: {v.failed}", file=sys.stderr)
            status = EXIT_FAILED
            continue
        sent = [c for c in part["item"]["commands"] if c not in loop.unsent]
        missed = _landing_missed(sent, v.controller.state)
        if missed:
            if v.controller.held:
                missed += "; its Land was still held by the landing order"
            print(f"{prefix}goal not met: {missed}", file=sys.stderr)
            missed_any = True
    m = flight.monitor
    closest = "n/a" if m.closest_t_s is None else f"{m.closest_m:.2f} m"
    print(f"perch fly: fleet: closest approach of two UAVs {closest} (minimum "
          f"{m.min_separation_m:g} m), {len(m.all_violations())} span(s) closer")
    if status == 0 and missed_any:
        return EXIT_GOAL_NOT_MET
    return status


def _serve_fleet(args: argparse.Namespace, sessions: dict[str, Any], flight: Any) -> Any:
    """The fleet ground station, started (one token for every vehicle)."""
    from perch.groundstation.fleet import create_fleet_app
    from perch.groundstation.server import LOCAL_HOSTS, generate_token

    token = generate_token()
    local = args.gs_host in LOCAL_HOSTS
    app = create_fleet_app(sessions, token, plan=flight.snapshot,
                           info={"fleet": str(args.fleet)},
                           allowed_hosts=LOCAL_HOSTS if local else None)
    return _start_server(args, app, token, "fleet ground station")
