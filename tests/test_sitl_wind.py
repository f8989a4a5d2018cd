"""The scenario's wind reaches an ArduPilot SITL as SIM_WIND_* (perch.sim.sitl_wind), set
by PARAM_SET before take-off in ``perch sim --vehicle external``; refused on a vehicle
that is not a SITL when the scenario is windy."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from perch.cli import main as cli_main
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import Multirotor, MultirotorConfig
from perch.sim.sitl_wind import (
    GUST_TC_S,
    GustSchedule,
    sitl_wind_dir_deg,
    sitl_wind_limits,
    sitl_wind_params,
)
from perch.sim.wind import Gust, WindConfig

WINDY = {
    "name": "windy-hover", "duration_s": 6,
    "wind": {"speed_m_s": 3.0, "direction_deg": 90.0, "turbulence_std_m_s": 0.4,
             "gusts": [{"start_s": 1.0, "duration_s": 2.0, "peak_m_s": 2.0,
                        "direction_deg": 90.0}]},
    "timeline": [{"at_s": 0.5, "command": {"type": "takeoff", "height_m": 1.0}}]}


@pytest.mark.parametrize(("toward_deg", "rotation_deg", "from_deg"), [
    (90.0, 0.0, 180.0),    # blowing toward w +y = north: it comes from the south
    (0.0, 0.0, 270.0),     # toward east: from the west
    (180.0, 0.0, 90.0),    # toward west: from the east
    (90.0, 90.0, 270.0),   # local ENU turned +90 deg into w: w's north is local west
    (-90.0, 0.0, 0.0),     # toward south: from the north
])
def test_sim_wind_dir_is_where_the_wind_comes_from(toward_deg: float, rotation_deg: float,
                                                   from_deg: float) -> None:
    d = math.radians(toward_deg)
    got = sitl_wind_dir_deg(math.cos(d), math.sin(d), math.radians(rotation_deg))
    assert min(abs(got - from_deg), 360 - abs(got - from_deg)) < 1e-9


def test_sim_wind_dir_matches_sitls_own_air_velocity() -> None:
    # SIM_Aircraft::update_wind: the air moves along -(cos DIR, sin DIR) in NED.
    rng = np.random.default_rng(0)
    for _ in range(20):
        toward, rotation = rng.uniform(-math.pi, math.pi, 2)
        vx, vy = math.cos(toward), math.sin(toward)  # w
        direction = math.radians(sitl_wind_dir_deg(vx, vy, rotation))
        n, e = -math.cos(direction), -math.sin(direction)  # NED air velocity in local
        c, s = math.cos(rotation), math.sin(rotation)       # local ENU -> w
        assert (c * e - s * n, s * e + c * n) == pytest.approx((vx, vy), abs=1e-9)


def test_params_and_what_sitl_cannot_model_are_said() -> None:
    wind = WindConfig(speed_m_s=2.0, direction_deg=45.0, turbulence_std_m_s=0.3,
                      gusts=(Gust(5.0, 2.0, 3.0, 0.0, vertical_peak_m_s=1.0),))
    p = sitl_wind_params(wind, 0.0)
    assert p == {"SIM_WIND_SPD": 2.0, "SIM_WIND_DIR": 225.0, "SIM_WIND_TURB": 0.3,
                 "SIM_WIND_TC": GUST_TC_S, "SIM_WIND_T": 1.0, "SIM_WIND_DIR_Z": 0.0}
    limits = " ".join(sitl_wind_limits(wind))
    assert "turbulence_time_s" in limits and "vertical_peak_m_s" in limits
    assert sitl_wind_limits(WindConfig()) == []
    assert sitl_wind_params(WindConfig(), 0.0)["SIM_WIND_SPD"] == 0.0


def test_gusts_are_played_by_changing_speed_and_direction() -> None:
    wind = WindConfig(speed_m_s=2.0, direction_deg=0.0,
                      gusts=(Gust(start_s=10.0, duration_s=2.0, peak_m_s=2.0,
                                  direction_deg=90.0),))
    g = GustSchedule(wind, 0.0, update_s=0.2)
    assert g.due(5.0) is None and g.due(10.0) is None  # not yet (1 - cos starts at 0)
    peak = g.due(11.0)
    assert peak is not None
    assert peak["SIM_WIND_SPD"] == pytest.approx(math.hypot(2.0, 2.0), abs=1e-3)
    assert peak["SIM_WIND_DIR"] == pytest.approx(225.0, abs=1e-3)  # from the south-west
    assert g.due(11.1) is None  # at most every update_s
    sent = [g.due(t) for t in np.arange(11.2, 13.0, 0.01)]
    assert sent[-1] is None
    after = [v for v in sent if v is not None][-1]
    assert after == {"SIM_WIND_SPD": 2.0, "SIM_WIND_DIR": 270.0}  # the mean, once more


# ------------------------------------------------------------------ against the endpoint


def _endpoint(sitl: bool) -> MavlinkSimEndpoint:
    vehicle = Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                         position_w=(0.0, 0.0, 0.0), yaw_rad=0.0)
    endpoint = MavlinkSimEndpoint(vehicle, "tcpin:127.0.0.1:0", EndpointConfig(sitl=sitl))
    endpoint.start(speedup=1.0)
    return endpoint


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "windy.yaml"
    path.write_text(yaml.safe_dump(WINDY))
    return path


@pytest.fixture
def sitl_like() -> Iterator[MavlinkSimEndpoint]:
    endpoint = _endpoint(sitl=True)
    try:
        yield endpoint
    finally:
        endpoint.close()


def test_the_scenarios_wind_is_set_on_sitl_before_take_off(
        sitl_like: MavlinkSimEndpoint, scenario_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", str(scenario_file), "--vehicle", "external",
                     "--connect", sitl_like.connect_url, "--out", str(out), "--no-video",
                     "--no-log", "--quiet"]) in (0, 1)  # no goal: it only hovers
    p = sitl_like.params
    assert p["SIM_WIND_TURB"] == pytest.approx(0.4) and p["SIM_WIND_T"] == 1.0
    assert p["SIM_WIND_TC"] == pytest.approx(GUST_TC_S)
    # The anchor turned the vehicle's north into w: the direction is in its frame.
    # The vehicle (heading east, yaw 0 ENU) stands where the robot (heading w +x) puts
    # it: local ENU = w, so the 90 deg (toward w +y, north) wind comes from 180.
    assert p["SIM_WIND_DIR"] == pytest.approx(180.0, abs=0.5)
    # The gust (1 to 3 s) raised SIM_WIND_SPD while it blew; the mean came back after.
    assert p["SIM_WIND_SPD"] == pytest.approx(3.0)
    speeds = [v for _t, name, v in sitl_like.param_sets if name == "SIM_WIND_SPD"]
    assert speeds[0] == pytest.approx(3.0) and max(speeds) > 4.5 and len(speeds) > 5
    events = [json.loads(line)["text"] for line in (out / "events.jsonl").open()]
    assert any(e.startswith("SITL wind: SIM_WIND_SPD=3") for e in events)
    assert any("turbulence_time_s" in e for e in events)  # what SITL models differently


def test_a_windy_scenario_is_refused_on_a_vehicle_that_is_not_sitl(
        scenario_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = _endpoint(sitl=False)
    try:
        assert cli_main(["sim", "--scenario", str(scenario_file), "--vehicle", "external",
                         "--connect", endpoint.connect_url, "--out", str(tmp_path / "run"),
                         "--no-video", "--no-log", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert "no SIM_WIND_SPD parameter" in err and "--external-wind off" in err
        assert endpoint.accepted_targets == [] and not endpoint.armed
        # With --external-wind off it flies, in the vehicle's own (here: calm) air.
        out = tmp_path / "run2"
        assert cli_main(["sim", "--scenario", str(scenario_file), "--vehicle", "external",
                         "--connect", endpoint.connect_url, "--out", str(out),
                         "--external-wind", "off", "--no-video", "--no-log",
                         "--quiet"]) in (0, 1)
        events = [json.loads(line)["text"] for line in (out / "events.jsonl").open()]
        assert any("--external-wind off" in e for e in events)
    finally:
        endpoint.close()


def test_external_wind_is_for_an_external_vehicle(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--scenario", "smoke", "--external-wind", "off"]) == 2
    assert "--external-wind is for --vehicle external" in capsys.readouterr().err
