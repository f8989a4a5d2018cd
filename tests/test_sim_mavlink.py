"""Scenarios flown over real MAVLink on loopback: the simulated multirotor behind the
ArduCopter-like endpoint, perch's MAVLink adapter and flight loop commanding it
(``perch sim --autopilot mavlink``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from perch.cli import main as cli_main
from perch.logs import TOPICS, FlightLogReader
from perch.sim.runner import run_scenario
from perch.sim.scenario import scenario_from_dict


def _events(out: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_smoke_scenario_lands_over_mavlink(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "smoke", "--autopilot", "mavlink", "--out", str(out),
                     "--no-video", "--quiet"]) == 0
    assert "outcome            : landed on the platform (" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["landed_on_platform"] is True
    assert metrics["touchdown_error_m"] < 0.05
    texts = [str(e["text"]) for e in _events(out) if e["source"] == "autopilot"]
    assert any(t.startswith("connected: connected to ardupilot") for t in texts)
    assert any(t.startswith("control_taken") for t in texts)
    with FlightLogReader(out / "log.mcap") as log:
        states = [o.state for o in log.values(TOPICS["mode"])]
        setpoints = list(log.values(TOPICS["setpoint"]))
    assert states[-1] == "landed" and "land_descend" in states and len(setpoints) > 50


def test_take_off_from_the_ground_over_mavlink_then_land() -> None:
    scenario = scenario_from_dict({
        "name": "mavlink-takeoff", "duration_s": 25,
        "reach": {"xy_m": 0.1, "z_m": 0.1, "yaw_deg": 5, "dwell_s": 0.3},
        "timeline": [
            {"label": "up", "at_s": 0.1, "command": {"type": "takeoff", "height_m": 1.5}},
            {"when": "reached", "command": {"type": "set_mode", "mode": "autonomous"}},
            {"delay_s": 0.3, "command": {"type": "goto", "x_m": 0, "y_m": 0, "z_m": 1.2}},
            {"label": "land", "when": "reached", "command": "land"},
            {"when": "landed"}],
        "end": {"when": "landed", "delay_s": 0.3}})
    result = run_scenario(scenario, autopilot="mavlink")
    m = result.metrics
    assert m["landed_on_platform"] is True and m["touchdown_error_m"] < 0.05
    autopilot = [e.text for e in result.events if e.source == "autopilot"]
    assert any("STABILIZE -> GUIDED" in t for t in autopilot)  # take_control before arming
    states = list(result.log["state"])
    assert "taking_off" in states and states[-1] == "landed"
    # The climb was ArduCopter's NAV_TAKEOFF to 1.5 m above home.
    assert np.nanmax(result.log["altitude_m"]) == pytest.approx(1.5, abs=0.2)


def test_ground_station_refuses_the_mavlink_autopilot(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    assert cli_main(["sim", "--ground-station", "--autopilot", "mavlink"]) == 2
    assert "--autopilot mavlink" in capsys.readouterr().err
