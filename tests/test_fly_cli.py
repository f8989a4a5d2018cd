"""``perch fly`` against perch's ArduCopter-like MAVLink endpoint on loopback: it starts,
commands, logs, serves the ground station and shuts down cleanly (also on SIGTERM);
it refuses to start without a camera, with a calibration of another size, or without
an autopilot. And the onboard loop closing the loop through the camera over MAVLink."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from perch.autopilot.mavlink import MavlinkAutopilot
from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.control import ControlConfig
from perch.flight.onboard import OnboardConfig, OnboardLoop, ScheduledCommand, load_commands
from perch.flight.record import FlightRecorder
from perch.logs import TOPICS, FlightLogReader, FlightLogWriter
from perch.messages import RelativePose
from perch.mission import GoTo, HighLevelController, Land, Mode, SetMode
from perch.pattern import PAPER_PATTERN
from perch.sim.loopback import LOOPBACK_CONFIG
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import FlightMode, MultirotorConfig, T_w_b_from_attitude
from perch.sim.render import Renderer
from perch.sim.robot import Robot, RobotConfig
from perch.sim.source import SimulatedSource
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World
from perch.vision import PoseEstimator

COMMANDS = """
- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}
- {at_s: 3.0, command: {type: set_mode, mode: autonomous}}
- {at_s: 3.2, command: {type: goto, x_m: 0, y_m: 0, z_m: 1.5}}
"""


def _world(airborne_m: float | None = None) -> World:
    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s)
    position = None
    if airborne_m is not None:
        x, y, z = robot.pattern_origin_w()
        position = (x + 0.15, y - 0.1, z + airborne_m)
    return World(cfg, robot, Wind(WindConfig(), cfg.dt_s, np.random.default_rng(0)),
                 np.random.default_rng(1), vehicle_position_w=position,
                 airborne=airborne_m is not None)


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """40 rendered images of the pattern from 1.5 m (a recorded camera)."""
    folder = tmp_path_factory.mktemp("frames")
    world = _world()
    renderer = Renderer(CameraModel.paper_default(), PAPER_PATTERN)
    T_w_p = world.robot.T_w_p()
    for k in range(40):
        T_w_b = T_w_b_from_attitude(0.3, 0.0, 0.0, (T_w_p[0, 3] + 0.1 + 0.002 * k,
                                                    T_w_p[1, 3], T_w_p[2, 3] + 1.5))
        cv2.imwrite(str(folder / f"frame_{k:03d}.png"), renderer.render_from_body(T_w_b, T_w_p))
    return folder


@pytest.fixture()
def endpoint() -> Iterator[MavlinkSimEndpoint]:
    with MavlinkSimEndpoint(_world()) as ep:
        ep.start(1.0)
        yield ep


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_fly_starts_commands_logs_serves_and_lands_on_exit(
        tmp_path: Path, frames: Path, endpoint: MavlinkSimEndpoint,
        capsys: pytest.CaptureFixture[str]) -> None:
    commands = tmp_path / "commands.yaml"
    commands.write_text(COMMANDS)
    log = tmp_path / "flight.mcap"
    port = _free_port()
    seen: dict[str, object] = {}

    def ground_station() -> None:  # what the page sees while the flight runs
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/telemetry",
                                            timeout=1.0) as r:
                    data = json.loads(r.read())
                if data.get("state") == "goto":
                    seen.update(data)
                    return
            except OSError:
                pass
            time.sleep(0.1)

    watcher = threading.Thread(target=ground_station, daemon=True)
    watcher.start()
    rc = cli_main(["fly", "--connect", endpoint.connect_url, "--camera", str(frames),
                   "--camera-rate", "10", "--commands", str(commands), "--log", str(log),
                   "--on-exit", "land", "--gs-port", str(port)])
    watcher.join(1.0)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert re.search(r"ground station: http://127\.0\.0\.1:\d+/#token=\S+", out)
    assert out.count("command token (printed once)") == 1
    assert "control_taken" in out and "GoTo: accepted" in out
    assert "vehicle left: LAND" in out
    # The page followed the flight.
    assert seen.get("mode") == "autonomous" and seen.get("info", {}).get("flight") == "real"
    # It flew: took off (ArduCopter NAV_TAKEOFF), streamed set-points, and lands on exit.
    assert len(endpoint.accepted_targets) > 10
    assert endpoint.mode == "LAND"
    assert endpoint.state().position_w[2] > 1.2  # still descending from ~1.6 m
    with FlightLogReader(log) as reader:  # closed properly: no recovery needed
        assert reader.clock == "monotonic" and reader.camera is not None
        images = list(reader.values(TOPICS["image"]))
        estimates = list(reader.values(TOPICS["estimate_detail"]))
        setpoints = list(reader.values(TOPICS["setpoint"]))
        states = [o.state for o in reader.values(TOPICS["mode"])]
        events = [e.text for e in reader.values(TOPICS["events"])]
    assert len(images) == 40 and len(estimates) == 40 and len(setpoints) > 5
    assert estimates[0].uav_in_pattern.z_m == pytest.approx(1.5, abs=0.05)
    assert "taking_off" in states and states[-1] == "goto"
    assert any(re.search(r"ended \(the camera ended: frames\d*: end of the stream\); "
                         r"vehicle left: LAND", e) for e in events)


def test_fly_sigterm_stops_commanding_holds_and_closes_the_log(
        tmp_path: Path, frames: Path, endpoint: MavlinkSimEndpoint) -> None:
    commands = tmp_path / "commands.yaml"
    commands.write_text("- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}\n")
    log = tmp_path / "flight.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    home_z = endpoint.state().position_w[2]
    proc = subprocess.Popen(
        [sys.executable, "-m", "perch", "fly", "--connect", endpoint.connect_url, "--camera",
         str(frames), "--camera-rate", "4", "--commands", str(commands), "--log", str(log),
         "--no-ground-station"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=env)
    try:
        deadline = time.monotonic() + 20.0
        while endpoint.state().position_w[2] < home_z + 0.4:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "SIGTERM: stopping" in err
    assert "ended (stopped); vehicle left: hold" in out
    # Left in GUIDED, braking to a hover: the last target is zero velocity.
    assert endpoint.mode == "GUIDED"
    assert endpoint.accepted_targets[-1][3] == (0.0, 0.0, 0.0)
    n = len(endpoint.accepted_targets)
    time.sleep(0.3)
    assert len(endpoint.accepted_targets) == n  # nothing commanded any more
    with FlightLogReader(log) as reader:
        events = [e.text for e in reader.values(TOPICS["events"])]
    assert any("vehicle left: hold" in e for e in events)


# --------------------------------------------------------------------------- refusals


def test_fly_refuses_without_a_camera(capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["fly", "--connect", "udpout:127.0.0.1:9", "--camera",
                   "/nonexistent/camera.avi", "--no-ground-station", "--no-log"])
    assert rc == 2
    assert "camera '/nonexistent/camera.avi'" in capsys.readouterr().err


def test_fly_refuses_a_calibration_of_another_size(
        tmp_path: Path, frames: Path, capsys: pytest.CaptureFixture[str]) -> None:
    calibration = tmp_path / "cam.yaml"
    calibration.write_text("image_width: 640\nimage_height: 480\n"
                           "camera_matrix: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n")
    rc = cli_main(["fly", "--connect", "udpout:127.0.0.1:9", "--camera", str(frames),
                   "--calibration", str(calibration), "--no-ground-station", "--no-log"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "delivers 848x480 frames" in err and "is for 640x480" in err
    rc = cli_main(["fly", "--connect", "udpout:127.0.0.1:9", "--camera", str(frames),
                   "--calibration", str(tmp_path / "missing.yaml"), "--no-ground-station"])
    assert rc == 2 and "missing.yaml" in capsys.readouterr().err


def test_fly_refuses_without_an_autopilot(frames: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))  # a silent peer
        port = s.getsockname()[1]
        rc = cli_main(["fly", "--connect", f"udpout:127.0.0.1:{port}", "--camera", str(frames),
                       "--connect-timeout", "0.3", "--no-ground-station", "--no-log"])
    assert rc == 2
    assert "no HEARTBEAT" in capsys.readouterr().err
    rc = cli_main(["fly", "--connect", "bluetooth:x", "--camera", str(frames),
                   "--no-ground-station", "--no-log"])
    assert rc == 2 and "not understood" in capsys.readouterr().err


def test_fly_refuses_a_vehicle_it_does_not_fly(frames: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with MavlinkSimEndpoint(_world(), config=EndpointConfig(mav_type=1)) as ep:  # fixed wing
        ep.start(1.0)
        rc = cli_main(["fly", "--connect", ep.connect_url, "--camera", str(frames),
                       "--no-ground-station", "--no-log"])
    assert rc == 2
    assert "is not supported" in capsys.readouterr().err


def test_commands_file_errors_name_the_entry(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("- {at_s: 1, command: {type: fly_away}}\n")
    with pytest.raises(ValueError, match=r"entry 0.*unknown command 'fly_away'"):
        load_commands(path)
    path.write_text("- {at_s: 2, command: land}\n- {at_s: 1, command: hold}\n")
    with pytest.raises(ValueError, match="entry 1: at_s 1 is before"):
        load_commands(path)
    path.write_text(COMMANDS)
    assert [c.at_s for c in load_commands(path)] == [0.2, 3.0, 3.2]


# --------------------------------------------------------------------------- the loop closed


def test_onboard_loop_lands_by_vision_over_mavlink_on_the_vehicle_clock(tmp_path: Path) -> None:
    """The simulated camera renders from the endpoint's vehicle pose at each frame time of
    the vehicle's clock; the endpoint runs 3x faster than real time, so the onboard loop
    must pace itself and stamp frames on the vehicle's clock (as with SITL)."""
    world = _world(airborne_m=1.2)
    camera = CameraModel.paper_default()
    with MavlinkSimEndpoint(world) as ep:
        ep.start(3.0)

        def pose_at(t_s: float) -> tuple[np.ndarray, np.ndarray]:
            deadline = time.monotonic() + 5.0
            while ep.t_s < t_s and time.monotonic() < deadline:
                time.sleep(0.001)
            st = ep.state()
            return (T_w_b_from_attitude(st.yaw_rad, st.pitch_rad, st.roll_rad,
                                        st.position_w), world.robot.T_w_p())

        with MavlinkAutopilot(ep.connect_url, LOOPBACK_CONFIG) as ap:
            ap.take_control()
            source = SimulatedSource(Renderer(camera, PAPER_PATTERN), pose_at, 15.0,
                                     start_s=math.ceil(ap.time_s() * 15.0) / 15.0)
            controller = HighLevelController()
            commands = [ScheduledCommand(0.1, SetMode(Mode.AUTONOMOUS)),
                        ScheduledCommand(0.5, GoTo(RelativePose(0.0, 0.0, 1.0, 0.0))),
                        ScheduledCommand(3.0, Land())]
            recorder = FlightRecorder(FlightLogWriter(tmp_path / "f.mcap", camera=camera))
            loop = OnboardLoop(source, ap, PoseEstimator(camera, PAPER_PATTERN), controller,
                               OnboardConfig(control_dt_s=ControlConfig().dt_s,
                                             max_time_s=40.0),  # a cap: it stops when landed
                               recorder=recorder, commands=commands, say=lambda s: None)
            stop = threading.Event()

            def stop_when_landed() -> None:
                while not stop.wait(0.05):
                    if world.vehicle.mode is FlightMode.LANDED:
                        stop.set()

            threading.Thread(target=stop_when_landed, daemon=True).start()
            why = loop.run(stop)
            stop.set()
    assert why == "stopped", why
    assert world.landed_on_platform
    assert world.touchdown_error_m() < 0.08
    assert loop.estimates > 30
    with FlightLogReader(tmp_path / "f.mcap") as reader:
        states = [o.state for o in reader.values(TOPICS["mode"])]
    assert "land_descend" in states and states[-1] in ("land_final", "landed")


# --------------------------------------------------------------------------- what it never does


class _TcpCamera:
    """A network camera: serves a video file's bytes to one client over TCP, then hangs up
    (the stream then stops delivering: the flight goes on, without frames)."""

    def __init__(self, data: bytes) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.server.getsockname()[1])
        self.thread = threading.Thread(target=self._serve, args=(data,), daemon=True)
        self.thread.start()

    def _serve(self, data: bytes) -> None:
        conn, _ = self.server.accept()
        with conn:
            conn.sendall(data)

    def close(self) -> None:
        self.thread.join(5)
        self.server.close()


def test_fly_never_shows_the_camera_password_replaces_a_log_only_when_told_and_says_unsent(
        tmp_path: Path, frames: Path, endpoint: MavlinkSimEndpoint,
        capfd: pytest.CaptureFixture[str]) -> None:
    video = tmp_path / "camera.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (848, 480))
    for path in sorted(frames.glob("*.png")):
        writer.write(cv2.imread(str(path)))
    writer.release()
    camera = _TcpCamera(video.read_bytes())
    log = tmp_path / "flight.mcap"
    log.write_bytes(b"an earlier flight")
    commands = tmp_path / "commands.yaml"
    commands.write_text("- {at_s: 0, command: hold}\n- {at_s: 100, command: land}\n")
    try:
        rc = cli_main(["fly", "--connect", endpoint.connect_url, "--camera",
                       f"tcp://pilot:hunter2@127.0.0.1:{camera.port}", "--commands",
                       str(commands), "--log", str(log), "--overwrite", "--max-time", "0.6",
                       "--no-ground-station"])
    finally:
        camera.close()
    out, err = capfd.readouterr()  # everything written to fds 1 and 2 (FFmpeg's too)
    assert rc == 0, err
    assert f"camera tcp://pilot:***@127.0.0.1:{camera.port} 848x480" in out
    assert "--max-time 0.6 s reached" in out
    assert "1 scheduled command(s) never sent (the flight ended first): Land at 100 s" in err
    data = log.read_bytes()
    assert b"an earlier flight" not in data  # replaced, as --overwrite asked
    for text in (out, err):
        assert "hunter2" not in text
    assert b"hunter2" not in data
    with FlightLogReader(log) as reader:
        assert reader.info["camera_source"] == f"tcp://pilot:***@127.0.0.1:{camera.port}"
        events = [e.text for e in reader.values(TOPICS["events"])]
    assert any("1 scheduled command(s) not sent" in e and "Land at 100 s" in e
               for e in events)


@pytest.mark.parametrize("kind", ["ardupilot", "px4"])
def test_fly_says_mission_heights_lower_than_its_pattern_allows(
        kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    from types import SimpleNamespace

    from perch.autopilot.mavlink import AutopilotKind
    from perch.commands.fly import _controller
    from perch.mission.config import MissionConfig
    from perch.pattern import load_pattern

    designed = load_pattern(Path(__file__).parent.parent / "perch/data/patterns/fleet-1.yaml")
    vehicle = SimpleNamespace(kind=AutopilotKind(kind))
    args = SimpleNamespace(guidance="perch")
    camera = CameraModel.paper_default()
    for pattern, mission, said in (
            (PAPER_PATTERN, MissionConfig(), False),  # Table 1: perch's defaults suit it
            (designed, MissionConfig(), True),
            (designed, MissionConfig(marker_min_height_m=0.45, final_gate_height_m=0.7), False)):
        _controller(args, vehicle, {"mission": mission, "control": ControlConfig(),
                                    "pattern": pattern}, camera)
        err = capsys.readouterr().err
        assert ("perch fly: warning: mission: marker_min_height_m 0.35 m is below 0.44 m"
                in err) is said, err
        if said and kind == "ardupilot":  # PX4 never backs up: the gate is not checked
            assert "final_gate_height_m 0.5 m is below 0.65 m" in err
        if said and kind == "px4":
            assert "final_gate_height_m" not in err.split("set mission")[0]
