"""``perch fly`` against a vehicle that misbehaves mid-flight (perch's ArduCopter-like
endpoint, scripted): NaN attitudes, a gimbal's telemetry on the same system, an
impostor's ACKs, and every stream stopping for 2.5 s while heartbeats go on. The
flight must hold while the data is stale, recover when it returns, and end only by its
own rule (``--max-time``), never because the camera thread or the link died."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.logs import TOPICS, FlightLogReader
from perch.pattern import PAPER_PATTERN
from perch.sim.mavlink_endpoint import MavlinkSimEndpoint
from perch.sim.multirotor import MultirotorConfig, T_w_b_from_attitude
from perch.sim.render import Renderer
from perch.sim.robot import Robot, RobotConfig
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World

COMMANDS = """
- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}
- {at_s: 2.5, command: {type: set_mode, mode: autonomous}}
- {at_s: 2.7, command: {type: goto, x_m: 0, y_m: 0, z_m: 1.5}}
"""
PAUSE_AT_S, PAUSE_S, MAX_TIME_S = 4.0, 2.5, 8.0


def _world() -> World:
    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s)
    return World(cfg, robot, Wind(WindConfig(), cfg.dt_s, np.random.default_rng(0)),
                 np.random.default_rng(1))


def _frames(folder: Path, n: int) -> Path:
    """``n`` rendered images of the pattern from 1.5 m (a recorded camera)."""
    world = _world()
    renderer = Renderer(CameraModel.paper_default(), PAPER_PATTERN)
    T_w_p = world.robot.T_w_p()
    for k in range(n):
        T_w_b = T_w_b_from_attitude(0.0, 0.0, 0.0,
                                    (T_w_p[0, 3] + 0.1, T_w_p[1, 3], T_w_p[2, 3] + 1.5))
        cv2.imwrite(str(folder / f"frame_{k:03d}.png"), renderer.render_from_body(T_w_b, T_w_p))
    return folder


@pytest.mark.slow
def test_fly_holds_through_bad_vehicle_data_and_ends_by_its_own_rule(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    _frames(frames, 45)  # 9 s at 5 Hz: longer than the flight
    commands = tmp_path / "commands.yaml"
    commands.write_text(COMMANDS)
    log = tmp_path / "flight.mcap"
    marks: dict[str, float] = {}
    with MavlinkSimEndpoint(_world()) as ep:
        ep.start(1.0)
        ep.impostor_component = 154  # a gimbal "accepts" every command first

        def misbehave() -> None:
            t0 = time.monotonic()
            time.sleep(PAUSE_AT_S - 0.6)
            ep.inject_nan_attitude(5)
            for _ in range(5):
                ep.send_as_component(154)
                time.sleep(0.1)
            time.sleep(max(0.0, PAUSE_AT_S - (time.monotonic() - t0)))
            marks["pause"] = ep.t_s
            ep.pause_streams()
            time.sleep(PAUSE_S)
            ep.resume_streams()
            marks["resume"] = ep.t_s

        script = threading.Thread(target=misbehave, daemon=True)
        script.start()
        rc = cli_main(["fly", "--connect", ep.connect_url, "--camera", str(frames),
                       "--camera-rate", "5", "--commands", str(commands), "--log", str(log),
                       "--no-ground-station", "--max-time", str(MAX_TIME_S)])
        script.join(5.0)
        out = capsys.readouterr().out
        targets = list(ep.accepted_targets)
        z_m = ep.state().position_w[2]
    assert rc == 0, out
    assert f"--max-time {MAX_TIME_S:g} s reached" in out, out
    assert "the camera ended" not in out and "link_lost" not in out
    assert "vehicle data missing or stale" in out and "vehicle data back: resuming" in out
    assert "failsafe" not in out
    # While the data was stale (the adapter's 1.5 s limit, then a control step or two),
    # every set-point was a hold; after it came back perch flew its GoTo again.
    stale = [v for t, _, _, v in targets
             if marks["pause"] + 1.8 <= t <= marks["resume"] - 0.05]
    assert stale and all(v == (0.0, 0.0, 0.0) for v in stale), stale
    after = [v for t, _, _, v in targets if t > marks["resume"] + 0.5]
    assert any(v != (0.0, 0.0, 0.0) for v in after)
    assert 0.7 < z_m < 2.5  # neither fell nor climbed away on the gimbal's "50 m"
    with FlightLogReader(log) as reader:
        states = [(o.t_s, o.state) for o in reader.values(TOPICS["mode"])]
    assert states[-1][1] == "goto"
