"""``perch fly``: the onboard loop on a real vehicle (``docs/flying.md``).

``perch fly --connect URL --camera SOURCE`` connects to the autopilot over MAVLink,
opens the camera, and runs :class:`perch.flight.onboard.OnboardLoop` (camera ->
estimator with the attitude at each frame's capture time -> high-level
controller -> autopilot) at the controller's rate, recording an MCAP flight log
and serving the web ground station, until Ctrl-C or SIGTERM; then it stops
commanding and leaves the vehicle holding (or in LOITER, or landing:
``--on-exit``), and closes the log.

It refuses to start (exit status 2, a one-line reason, nothing commanded) when
an argument is out of range, a file cannot be read or parsed (not UTF-8, a bad
value: the message names the file), the flight log exists (unless
``--overwrite``) or is not a ``.mcap`` file, the camera cannot be opened or
delivers no frame, the calibration's image size differs from the camera's
frames, or no autopilot answers (no HEARTBEAT within ``--connect-timeout``) or
it is not a vehicle perch flies.

Camera credentials (``rtsp://user:password@...``) are never printed nor
recorded: the camera is named by :func:`perch.sources.redact_credentials`.

Exit status: 0 the flight ended as asked (Ctrl-C or SIGTERM, ``--max-time``,
the end of a recorded camera source); 1 it ended because of a failure (the
camera failed or was lost: the reason is printed); 2 it did not start (bad
input, see above); 3 a Land of ``--commands`` was sent and the vehicle was not
landed when the flight ended (the goal not met: the reason is printed; a flight
ended as asked before its Land was due is 0, the unsent Land said); 130 a second
Ctrl-C.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import AutopilotKind, px4_mission_config
from perch.errors import PerchError

__all__ = ["EXIT_FAILED", "EXIT_GOAL_NOT_MET", "EXIT_REFUSED", "FlyError", "register", "run"]

#: Exit status of a flight ended by a failure (the camera lost), and of a refusal to start.
EXIT_FAILED = 1
EXIT_REFUSED = 2
#: Exit status of a flight whose commands held a Land that did not end landed.
EXIT_GOAL_NOT_MET = 3


class FlyError(PerchError, ValueError):
    """``perch fly`` cannot start; the message says what is missing or wrong."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fly", help="fly a real vehicle: camera, estimator, controller, MAVLink autopilot",
        description="Run perch's onboard loop on a real vehicle (docs/flying.md): camera "
                    "frames with the autopilot's attitude at their capture time -> pose "
                    "estimator -> high-level controller -> velocity set-points over MAVLink "
                    "(ArduCopter GUIDED, PX4 OFFBOARD). Ctrl-C or SIGTERM stops commanding "
                    "and leaves the vehicle safe.",
        epilog="exit status: 0 ended as asked (Ctrl-C, SIGTERM, --max-time, end of a "
               "recorded camera); 1 ended by a failure (camera lost); 2 did not start "
               "(bad input: the reason is printed); 3 a Land of --commands was sent and "
               "the vehicle was not landed at the end (goal not met)")
    p.add_argument("--connect", metavar="URL",
                   help="MAVLink connection: /dev/ttyACM0:921600, udp:0.0.0.0:14550, "
                        "tcp:127.0.0.1:5760, ... (required, unless --fleet)")
    p.add_argument("--camera", metavar="SOURCE",
                   help="camera: a device index or path (/dev/video0), a video file, an "
                        "RTSP URL, a GStreamer pipeline, or a folder of images (required, "
                        "unless --fleet)")
    p.add_argument("--fleet", type=Path, metavar="FILE",
                   help="fly several vehicles at once: a fleet file (YAML) lists each one's "
                        "connect, system_id, camera, pattern, robot, ... (docs/fleet.md, "
                        "Fleet over MAVLink); replaces --connect, --camera and the per-vehicle "
                        "files; one ground station page shows them all")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="camera calibration (OpenCV/ROS YAML; default: the paper's camera, "
                        "848x480, only if the frames have that size)")
    p.add_argument("--pattern", type=Path, metavar="FILE",
                   help="marker pattern file (default: the paper's Table 1)")
    p.add_argument("--mission", type=Path, metavar="FILE",
                   help="high-level controller thresholds (perch.mission.MissionConfig)")
    p.add_argument("--control", type=Path, metavar="FILE",
                   help="set-point generator gains and limits (perch.control.ControlConfig)")
    p.add_argument("--commands", type=Path, metavar="FILE",
                   help="commands to send at given times after the start "
                        "(- {at_s: 1, command: {type: takeoff, height_m: 1.5}})")
    log = p.add_mutually_exclusive_group()
    log.add_argument("--log", type=Path, metavar="FILE.mcap",
                     help="flight log, a new .mcap file (default: "
                          "flights/perch-<date>-<time>.mcap)")
    log.add_argument("--no-log", action="store_true", help="record no flight log")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the flight log if it exists (default: refuse to start)")
    p.add_argument("--on-exit", choices=("hold", "loiter", "land"), default="hold",
                   help="what the vehicle does when perch stops: hold (zero set-point in "
                        "GUIDED, default), loiter (switch to LOITER) or land")
    p.add_argument("--guidance", choices=("perch", "precland"), default="perch",
                   help="perch: perch lands with its own set-points (default); precland: perch "
                        "sends LANDING_TARGET from its estimates and, on Land, commands LAND: "
                        "ArduPilot's precision landing lands the vehicle (PLND_ENABLED=1, "
                        "PLND_TYPE=1 at boot; checked, set if not, then refused: reboot)")
    p.add_argument("--take-control", action="store_true",
                   help="if the vehicle is already flying, switch it to GUIDED (OFFBOARD) "
                        "and command it at once")
    p.add_argument("--max-time", type=float, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the autopilot's HEARTBEAT (default 10 s)")
    p.add_argument("--camera-rate", type=float, metavar="HZ",
                   help="frame rate to request from a device, or of a folder without "
                        "timestamps (default: the source's, 30 Hz for a folder)")
    p.add_argument("--ground-station", action=argparse.BooleanOptionalAction, default=True,
                   help="serve the web ground station (default: on, localhost)")
    p.add_argument("--gs-host", default="127.0.0.1",
                   help="address the ground station listens on (default 127.0.0.1)")
    p.add_argument("--gs-port", type="port", default=8765, metavar="PORT",
                   help="its port, 1..65535 (default 8765)")
    p.set_defaults(func=run)


def _read(flag: str, path: Path, loader: Callable[[Path], Any]) -> Any:
    """``loader(path)``; whatever it raises for a bad file becomes a :class:`FlyError`
    naming ``flag`` and the file (UnicodeDecodeError, the loaders' ValueError subclasses,
    OSError, OpenCV's parse errors)."""
    import re

    import cv2

    try:
        return loader(path)
    except UnicodeDecodeError as exc:
        raise FlyError(f"{flag} {path}: not UTF-8 text (byte {exc.start}: {exc.reason})") \
            from None
    except ValueError as exc:
        text = str(exc)
        raise FlyError(text if str(path) in text else f"{flag} {path}: {text}") from None
    except OSError as exc:
        raise FlyError(f"{flag} {exc.filename or path}: {exc.strerror or exc}") from None
    except cv2.error as exc:  # an OpenCV file (XML calibration) its parser refused
        last = (str(exc).strip().splitlines() or ["?"])[-1]
        found = re.search(r"error: \([^)]*\)\s*(.+)", last)  # OpenCV's own words
        why = found.group(1) if found else last
        raise FlyError(f"{flag} {path}: OpenCV cannot read it: {why}") from None


def _log_path(args: argparse.Namespace) -> Path | None:
    """The flight log to create (None: ``--no-log``): a ``.mcap`` file that does not
    exist, unless ``--overwrite``. An existing file is never replaced silently."""
    if args.no_log:
        if args.overwrite:
            raise FlyError("--overwrite: there is no flight log to replace (--no-log)")
        return None
    path: Path = args.log if args.log is not None else (
        Path("flights") / time.strftime("perch-%Y%m%d-%H%M%S.mcap"))
    if path.suffix.lower() != ".mcap":
        raise FlyError(f"--log {path}: a flight log is an .mcap file (refusing to write "
                       f"over anything else)")
    if path.is_dir():
        raise FlyError(f"--log {path}: is a folder")
    if path.exists() and not args.overwrite:
        raise FlyError(f"--log {path}: exists; refusing to replace it (--overwrite "
                       f"replaces it, or choose another --log)")
    return path


def _load(args: argparse.Namespace) -> dict[str, Any]:
    """Every file and argument, checked, before anything is opened."""
    from perch.camera import CameraModel, load_camera
    from perch.control.config import ControlConfig, load_control_config
    from perch.flight.onboard import load_commands
    from perch.mission.config import MissionConfig, load_mission_config
    from perch.pattern import PAPER_PATTERN, load_pattern

    for name, value in (("--max-time", args.max_time), ("--connect-timeout",
                                                         args.connect_timeout),
                        ("--camera-rate", args.camera_rate)):
        if value is not None and not (value > 0 and value < float("inf")):
            raise FlyError(f"{name} must be a number > 0, got {value}")
    out: dict[str, Any] = {"log": _log_path(args)}
    out["camera"] = (_read("--calibration", args.calibration, load_camera)
                     if args.calibration else CameraModel.paper_default())
    out["pattern"] = (_read("--pattern", args.pattern, load_pattern) if args.pattern
                      else PAPER_PATTERN)
    out["mission"] = (_read("--mission", args.mission, load_mission_config) if args.mission
                      else MissionConfig())
    out["control"] = (_read("--control", args.control, load_control_config) if args.control
                      else ControlConfig())
    mission = out["mission"]
    out["commands"] = (_read("--commands", args.commands,
                             lambda path: load_commands(path, mission)) if args.commands
                       else ())
    return out


def _open_camera(args: argparse.Namespace, camera: Any) -> tuple[Any, Any]:
    """The opened source and its first frame, of the calibration's size."""
    from perch.sources import SourceError, open_source, redact_credentials

    shown = redact_credentials(args.camera)
    rate = args.camera_rate
    if rate is None and Path(args.camera).is_dir():
        rate = 30.0
    spec: str | int = int(args.camera) if args.camera.isdigit() else args.camera
    try:
        source = open_source(spec, rate_hz=rate)
        source.open()
    except (SourceError, ValueError) as exc:
        raise FlyError(f"camera {shown!r}: {exc}") from None
    try:
        frame = None
        last: SourceError | None = None
        deadline = time.monotonic() + 5.0
        while frame is None and time.monotonic() < deadline:
            try:
                frame = source.read(timeout_s=1.0)
            except SourceError as exc:
                last = exc
                continue
            if frame is None:
                raise FlyError(f"camera {shown!r}: delivered no frame (empty stream)")
        if frame is None:
            raise FlyError(f"camera {shown!r}: no frame within 5 s ({last})")
        size = (camera.width_px, camera.height_px)
        if frame.size != size:
            which = f"{args.calibration}" if args.calibration else "the default (paper) camera"
            raise FlyError(f"the camera delivers {frame.size[0]}x{frame.size[1]} frames but "
                           f"the calibration ({which}) is for {size[0]}x{size[1]}: calibrate "
                           f"this camera at this resolution (docs/flying.md)")
    except BaseException:
        source.close()
        raise
    return source, frame


def _connect(args: argparse.Namespace) -> Any:
    from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig

    try:
        config = MavlinkConfig(connect_timeout_s=args.connect_timeout)
        return MavlinkAutopilot(args.connect, config)
    except ValueError as exc:
        raise FlyError(f"--connect {args.connect!r}: {exc}") from None
    except AutopilotError as exc:
        raise FlyError(str(exc)) from None


def _serve(args: argparse.Namespace, session: Any) -> Any:
    """The ground station's server, started, or None (after saying why)."""
    try:
        from perch.groundstation.server import LOCAL_HOSTS, create_app, generate_token
    except ImportError as exc:  # pragma: no cover - the ground station is part of perch
        print(f"perch fly: no ground station ({exc})", file=sys.stderr)
        return None
    token = generate_token()
    local = args.gs_host in LOCAL_HOSTS
    app = create_app(session, token, allowed_hosts=LOCAL_HOSTS if local else None)
    return _start_server(args, app, token, "ground station")


def _start_server(args: argparse.Namespace, app: Any, token: str, name: str) -> Any:
    """Serve ``app`` on ``--gs-host``/``--gs-port`` in the background and print its URL
    with the ``token`` once (a warning when it listens beyond localhost)."""
    from perch.groundstation.server import LOCAL_HOSTS, BackgroundServer

    try:
        server = BackgroundServer(app, args.gs_host, args.gs_port)
    except OSError as exc:
        raise FlyError(f"the ground station cannot listen on {args.gs_host}:{args.gs_port}: "
                       f"{exc} (--gs-port, or --no-ground-station)") from None
    if args.gs_host not in LOCAL_HOSTS:
        print(f"perch fly: WARNING: the ground station listens on {args.gs_host}, not on "
              f"localhost: the token is all that guards the controls", file=sys.stderr)
    server.start()
    print(f"{name}: {server.url}#token={token}")
    print(f"command token (printed once): {token}", flush=True)
    return server


def run(args: argparse.Namespace) -> int:
    from perch.sources import redact_credentials

    try:
        if args.fleet is not None:
            from perch.commands.fly_fleet import fly_fleet

            return fly_fleet(args)
        if args.connect is None or args.camera is None:
            raise FlyError("--connect URL and --camera SOURCE are required (or --fleet FILE "
                           "for several vehicles)")
        return _fly(args)
    except FlyError as exc:
        print(f"perch fly: {redact_credentials(str(exc))}", file=sys.stderr)
        return EXIT_REFUSED


def _fly(args: argparse.Namespace) -> int:
    """The flight; a :class:`FlyError` before the first control step (nothing opened is
    left open)."""
    from perch.flight.onboard import OnboardConfig, OnboardLoop
    from perch.sources import redact_credentials
    from perch.vision import PoseEstimator

    stack: list[Any] = []  # closed in reverse order
    recorder: Any = None
    connect = redact_credentials(args.connect)
    try:
        loaded = _load(args)
        camera = loaded["camera"]
        source, first = _open_camera(args, camera)
        stack.append(source)
        autopilot = _connect(args)
        stack.append(autopilot)
        print(f"perch fly: camera {source.name} {first.size[0]}x{first.size[1]}; autopilot "
              f"{autopilot.kind.value if autopilot.kind else '?'} on {connect} "
              f"(mode {autopilot.mode})", flush=True)
        controller = _controller(args, autopilot, loaded, camera)
        estimator = PoseEstimator(camera, loaded["pattern"])
        config = OnboardConfig(
            control_dt_s=loaded["control"].dt_s,
            frames_on_autopilot_clock=source.clock == "monotonic", max_time_s=args.max_time,
            on_exit=args.on_exit)
        session: Any = None
        if args.ground_station:
            from perch.groundstation.session import ControllerSession

            session = ControllerSession(controller, autopilot=autopilot, info={
                "flight": "real", "vehicle": connect, "camera": source.name})
            server = _serve(args, session)
            if server is not None:
                stack.append(server)
        if loaded["log"] is not None:
            recorder = _open_log(args, loaded["log"], camera, loaded["pattern"], source.name)
            stack.append(recorder)
        if args.take_control and autopilot.status().in_air:
            try:
                autopilot.take_control()
            except AutopilotError as exc:
                raise FlyError(f"--take-control: {exc}") from None
    except BaseException as exc:  # nothing opened stays open; a refusal leaves no log
        for item in reversed(stack):
            _close(item)
        if recorder is not None:
            recorder.writer.path.unlink(missing_ok=True)
        if isinstance(exc, FlyError):
            raise
        if isinstance(exc, ValueError | OSError | AutopilotError):
            raise FlyError(str(exc) or type(exc).__name__) from None
        raise
    if recorder is not None:
        stack.remove(recorder)  # the loop closes it
    loop = OnboardLoop(source, autopilot, estimator,
                       session if session is not None else controller, config,
                       recorder=recorder, commands=loaded["commands"], session=session,
                       first_frame=first, say=lambda text: print(text, flush=True))
    stop = threading.Event()
    previous = _install_signals(stop)
    try:
        print(f"flying; Ctrl-C stops (the vehicle then does: {args.on_exit})", flush=True)
        why = loop.run(stop)
    finally:
        _restore_signals(previous)
        for item in reversed(stack):
            _close(item)
    print(f"perch fly: {why}; {loop.steps} control steps, {loop.frames_processed} frames, "
          f"{loop.estimates} estimates" + (f"; log {recorder.writer.path}" if recorder else ""))
    status = _warnings(loop, recorder)
    if status == 0:
        sent = [c for c in loaded["commands"] if c not in loop.unsent]
        missed = _landing_missed(sent, controller.state)
        if missed:
            print(f"perch fly: goal not met: {missed}", file=sys.stderr)
            return EXIT_GOAL_NOT_MET
    return status


def _controller(args: argparse.Namespace, autopilot: Any, loaded: dict[str, Any], camera: Any,
                prefix: str = "perch fly: ") -> Any:
    """The vehicle's high-level controller (PX4: its mission config's AUTO.LAND hand-off;
    ``--guidance precland``: wrapped in the precision-landing guidance, its parameters
    checked); what it does is said on stdout (each line starts with ``prefix``)."""
    from perch.mission.controller import HighLevelController

    mission = loaded["mission"]
    if autopilot.kind is AutopilotKind.PX4:  # PX4's land detector needs a commanded descent
        mission = px4_mission_config(mission)
        print(f"{prefix}PX4: the centred final phase hands the touchdown to AUTO.LAND "
              f"(final_handoff_xy_m {mission.final_handoff_xy_m} m, final_timeout_s "
              f"{mission.final_timeout_s} s; docs/mavlink.md)", flush=True)
    from perch.pattern_design import mission_heights_problem

    problem = mission_heights_problem(loaded["pattern"], camera, mission)
    if problem:  # flown as asked: the operator's mission, said before the flight
        print(f"{prefix}warning: mission: {problem}", file=sys.stderr, flush=True)
    controller: Any = HighLevelController(mission, control=loaded["control"],
                                          strict_transitions=False,  # never ends it
                                          camera=camera)
    if args.guidance == "precland":
        from perch.flight.precland import PrecisionLandingGuidance, check_precland_params

        found = check_precland_params(autopilot)
        print(f"{prefix}--guidance precland: {found}; perch sends LANDING_TARGET and "
              f"hands the landing to LAND", flush=True)
        controller = PrecisionLandingGuidance(controller, autopilot.send_landing_target)
    return controller


def _landing_missed(commands: Any, state: str) -> str:
    """Why a flight whose scheduled ``commands`` sent a Land did not meet that goal (the
    controller's ``state`` at the end is not ``landed``); "" when it did or sent none."""
    from perch.mission.commands import Land

    if not any(isinstance(c.command, Land) for c in commands) or state == "landed":
        return ""
    return f"a Land of --commands was sent but the vehicle was not landed at the end " \
           f"(controller state {state})"


def _warnings(loop: Any, recorder: Any, prefix: str = "perch fly: ") -> int:
    """What the user must know about the flight just ended, on stderr (each line starts
    with ``prefix``); the exit status."""
    if loop.frames_skipped:
        counts = ", ".join(f"{n} {kind}" for kind, n in loop.frames_skipped.items())
        print(f"{prefix}warning: frames not used: {counts}", file=sys.stderr)
    if loop.unsent:
        which = ", ".join(f"{type(c.command).__name__} at {c.at_s:g} s" for c in loop.unsent)
        print(f"{prefix}warning: {len(loop.unsent)} scheduled command(s) never sent "
              f"(the flight ended first): {which}", file=sys.stderr)
    if recorder is not None and recorder.failed:
        print(f"{prefix}warning: the flight log is incomplete: {recorder.failed}",
              file=sys.stderr)
    if loop.failure is not None:
        print(f"{prefix}the flight ended by a failure: {loop.failure}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def _open_log(args: argparse.Namespace, path: Path, camera: Any, pattern: Any,
              camera_name: str) -> Any:
    """The flight log on ``path`` (checked by :func:`_log_path`), created exclusively
    unless ``--overwrite``: a file that appeared meanwhile is not replaced either."""
    import os

    from perch.flight.record import FlightRecorder
    from perch.logs import FlightLogError, FlightLogWriter
    from perch.sources import redact_credentials

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if not args.overwrite:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        writer = FlightLogWriter(path, camera=camera, pattern=pattern, clock="monotonic",
                                 metadata={"connect": redact_credentials(args.connect),
                                           "camera_source": camera_name})
    except FileExistsError:
        raise FlyError(f"--log {path}: exists; refusing to replace it (--overwrite "
                       f"replaces it, or choose another --log)") from None
    except (FlightLogError, OSError) as exc:
        raise FlyError(f"flight log: {exc}") from None
    return FlightRecorder(writer)


def _close(item: Any) -> None:
    for name in ("stop", "close"):
        fn = getattr(item, name, None)
        if fn is not None:
            try:
                fn()
            except Exception as exc:  # closing must not hide the flight's outcome
                print(f"perch fly: closing {type(item).__name__}: {exc}", file=sys.stderr)
            return


def _install_signals(stop: threading.Event) -> dict[int, Any]:
    """SIGTERM and the first Ctrl-C set ``stop`` (the loop then ends safely); a second
    Ctrl-C raises KeyboardInterrupt as usual. Only in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum: int, frame: FrameType | None) -> None:
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        print(f"perch fly: {signal.Signals(signum).name}: stopping", file=sys.stderr,
              flush=True)
        stop.set()

    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)
