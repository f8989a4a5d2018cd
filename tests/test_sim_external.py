"""``perch sim --vehicle external``: an external MAVLink vehicle flies the scenario while
perch simulates the robot and renders the camera from the vehicle's reported pose.

perch's own ArduCopter-like endpoint plays the external vehicle (ArduPilot SITL is not
on this machine): a bare simulated multirotor on its own ground, served on TCP as SITL
serves 5760, running on its own thread faster than real time, refusing to arm for its
first seconds as SITL does until GPS and EKF are ready.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from perch.autopilot.mavlink import LocalPose, MavlinkAutopilot, mavlink
from perch.cli import main as cli_main
from perch.logs import TOPICS, FlightLogReader
from perch.sim.external import (
    EXTERNAL_MAVLINK_CONFIG,
    ExternalConfig,
    ExternalVehicleError,
    anchor_for,
    run_external,
    wait_until_armable,
    world_pose,
)
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import Multirotor, MultirotorConfig
from perch.sim.robot import Robot, RobotConfig
from perch.sim.scenario import scenario_from_dict

#: Vehicle seconds per wall second of the endpoint (SITL's --speedup).
SPEEDUP = 2.0

TAKEOFF_AND_LAND = {
    "name": "external-takeoff", "duration_s": 40,
    "reach": {"xy_m": 0.1, "z_m": 0.1, "yaw_deg": 5, "dwell_s": 0.3},
    "timeline": [
        {"label": "up", "at_s": 0.5, "command": {"type": "takeoff", "height_m": 1.5}},
        {"when": "reached", "command": {"type": "set_mode", "mode": "autonomous"}},
        {"delay_s": 0.3, "command": {"type": "goto", "x_m": 0, "y_m": 0, "z_m": 1.2}},
        {"label": "land", "when": "reached", "command": "land"},
        {"when": "landed"}],
    "end": {"when": "landed", "delay_s": 0.3}}


def _vehicle(airborne: bool = False, yaw_rad: float = 0.7) -> Multirotor:
    return Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                      position_w=(3.0, -2.0, 1.5 if airborne else 0.0), yaw_rad=yaw_rad,
                      airborne=airborne)


@pytest.fixture
def sitl() -> Iterator[MavlinkSimEndpoint]:
    """The external vehicle: landed, heading 40 degrees, ready to arm after 3 s."""
    endpoint = MavlinkSimEndpoint(_vehicle(), "tcpin:127.0.0.1:0",
                                  EndpointConfig(prearm_ready_after_s=3.0))
    endpoint.start(speedup=SPEEDUP)
    try:
        yield endpoint
    finally:
        endpoint.close()


def test_anchor_places_the_vehicle_where_the_scenario_starts_it() -> None:
    robot = Robot(RobotConfig(), 1 / 240, (), 1.0, 2.0, 0.3)
    scenario = scenario_from_dict({**TAKEOFF_AND_LAND, "vehicle": {
        "airborne": True, "height_m": 2.0, "offset_x_m": 0.2, "offset_y_m": -0.1,
        "yaw_deg": 30}})
    here = LocalPose(t_s=5.0, x_e_m=10.0, y_n_m=-4.0, z_u_m=0.02, vx_e_m_s=1.0, vy_n_m_s=0.0,
                     vz_u_m_s=0.5, yaw_enu_rad=-2.0, yaw_rate_rad_s=0.1)
    anchor = anchor_for(scenario, robot, here)
    start = world_pose(anchor, here)
    # Under the start point (offset in the pattern frame), standing on the platform's top.
    T_w_p = robot.T_w_p()
    expected = T_w_p @ np.array([0.2, -0.1, 0.0, 1.0])
    assert (start.x_m, start.y_m) == pytest.approx((expected[0], expected[1]), abs=1e-9)
    gear = scenario.vehicle.config.gear_height_m
    assert start.z_m == pytest.approx(robot.config.platform_height_m + gear)
    assert start.yaw_rad == pytest.approx(0.3 - 0.5 * math.pi + math.radians(30))
    # The vehicle's own east velocity turns with its heading into the scenario's world.
    speed = math.hypot(start.vx_m_s, start.vy_m_s)
    assert speed == pytest.approx(1.0) and start.vz_m_s == 0.5
    heading_of_east = math.atan2(start.vy_m_s, start.vx_m_s)
    assert heading_of_east == pytest.approx(anchor.rotation_rad)
    # 1 m up and 1 m forward in the vehicle's frame: 1 m up and 1 m along its heading in w.
    c, s = math.cos(here.yaw_enu_rad), math.sin(here.yaw_enu_rad)
    moved = world_pose(anchor, LocalPose(6.0, 10.0 + c, -4.0 + s, 1.02, 0.0, 0.0, 0.0, -2.0, 0.0))
    assert moved.z_m == pytest.approx(start.z_m + 1.0)
    assert math.atan2(moved.y_m - start.y_m, moved.x_m - start.x_m) == pytest.approx(
        start.yaw_rad)


def test_local_pose_is_the_reported_position_in_enu(sitl: MavlinkSimEndpoint) -> None:
    with MavlinkAutopilot(sitl.connect_url, EXTERNAL_MAVLINK_CONFIG) as ap:
        deadline = time.monotonic() + 5.0
        while (pose := ap.local_pose()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pose is not None
        # Relative to where the vehicle started (its EKF origin), heading as reported,
        # stamped on the vehicle's clock.
        assert (pose.x_e_m, pose.y_n_m, pose.z_u_m) == pytest.approx((0, 0, 0), abs=1e-6)
        assert pose.yaw_enu_rad == pytest.approx(0.7, abs=1e-6)
        # time_boot_ms is the vehicle's time rounded to whole ms: up to 0.5 ms ahead of it
        assert 0 < pose.t_s <= sitl.t_s + 0.0005


def test_external_vehicle_flies_a_scenario_on_its_own_clock(
        sitl: MavlinkSimEndpoint, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "takeoff.yaml"
    path.write_text(yaml.safe_dump(TAKEOFF_AND_LAND))
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", str(path), "--vehicle", "external", "--connect",
                     sitl.connect_url, "--out", str(out), "--no-video", "--quiet"]) == 0
    captured = capsys.readouterr()
    # It waited for the pre-arm checks (not a fixed sleep) and said so.
    assert "waiting for the vehicle to be ready to arm" in captured.err
    assert "pre-arm checks failing" in captured.err
    assert "the vehicle is ready to arm" in captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["vehicle"] == "external" and "not ground truth" in metrics["pose_source"]
    assert metrics["landed_on_platform"] is True
    assert metrics["touchdown_error_m"] < 0.1
    # It started only once the vehicle could arm (after 3 s of vehicle time).
    assert metrics["t0_s"] >= 3.0
    # Paced by the vehicle's clock, which runs SPEEDUP times faster than the wall clock.
    assert metrics["sim_time_s"] > 1.3 * metrics["loop_wall_time_s"]
    assert metrics["estimator_frames"] > 10 and metrics["estimate_rms_error_m"] < 0.05
    # The vehicle really flew: its own take-off (NAV_TAKEOFF), perch's BODY_NED velocity
    # set-points, touchdown on its ground (the platform plane), then it disarmed.
    assert metrics["touchdown_vertical_speed_m_s"] < 0.5
    assert not sitl.armed and sitl.state().position_w[2] == pytest.approx(0.15)
    assert len([t for t in sitl.accepted_targets if t[1] == 8]) > 50
    for name in ("figure.png", "log.csv", "frames.csv", "events.jsonl", "log.mcap"):
        assert (out / name).is_file(), name
    with FlightLogReader(out / "log.mcap") as log:
        states = [o.state for o in log.values(TOPICS["mode"])]
    assert "taking_off" in states and states[-1] == "landed"
    # Rows on the vehicle's clock, from t0.
    rows = (out / "log.csv").read_text().splitlines()
    first_t = float(rows[1].split(",")[0])
    assert first_t == pytest.approx(metrics["t0_s"], abs=1e-6)


def test_waiting_for_armable_reports_progress_and_gives_up() -> None:
    with MavlinkSimEndpoint(_vehicle(), "tcpin:127.0.0.1:0",
                            EndpointConfig(prearm_ready_after_s=1e6)) as endpoint:
        endpoint.start(speedup=SPEEDUP)
        said: list[str] = []
        with MavlinkAutopilot(endpoint.connect_url) as ap:
            with pytest.raises(ExternalVehicleError, match=r"not ready to arm within 1\.5 s"):
                wait_until_armable(ap, ExternalConfig(armable_timeout_s=1.5,
                                                      progress_every_s=0.5), said.append)
            assert ap.prearm_ok is False
    assert len(said) >= 3 and "pre-arm checks failing" in said[-1]  # repeated, with why


def test_refuses_a_vehicle_already_in_the_air() -> None:
    with MavlinkSimEndpoint(_vehicle(airborne=True), "tcpin:127.0.0.1:0") as endpoint:
        endpoint.start(speedup=SPEEDUP)
        scenario = scenario_from_dict(TAKEOFF_AND_LAND)
        with pytest.raises(ExternalVehicleError, match="already in the air"):
            run_external(scenario, endpoint.connect_url, render=False)
        assert endpoint.accepted_targets == []  # perch never commanded it


@pytest.mark.parametrize(("argv", "message"), [
    (["--vehicle", "external"], "needs --connect URL"),
    (["--connect", "tcp:127.0.0.1:5760"], "--connect is for --vehicle external"),
    (["--vehicle", "external", "--connect", "tcp:127.0.0.1:5760", "--ground-station"],
     "--ground-station"),
    (["--vehicle", "external", "--connect", "tcp:127.0.0.1:5760", "--autopilot", "mavlink"],
     "always flown over MAVLink"),
])
def test_cli_refuses_incompatible_options(argv: list[str], message: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--scenario", "smoke", *argv]) == 2
    assert message in capsys.readouterr().err


def test_prearm_bit_mirrors_arducopter() -> None:
    """SYS_STATUS: PREARM_CHECK present and enabled; healthy once ready (or armed)."""
    with MavlinkSimEndpoint(_vehicle(), "tcpin:127.0.0.1:0",
                            EndpointConfig(prearm_ready_after_s=3.0)) as endpoint:
        # ready 1.5 s (wall) after start: long enough for the adapter to connect and see
        # the not-ready bit first on a loaded machine (0.5 s raced it)
        endpoint.start(speedup=SPEEDUP)
        with MavlinkAutopilot(endpoint.connect_url) as ap:
            ap.set_message_interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 20.0)
            states = []
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and True not in states:
                states.append(ap.prearm_ok)
                time.sleep(0.01)
    assert False in states and states[-1] is True
