"""Scenario validation: exposure bounded by the frame period, commands checked against the
mission limits at load (with their index), and the timeline's length bounded."""

from __future__ import annotations

import pytest

from perch.messages import RelativePose
from perch.mission import GoTo, MissionConfig, TakeOff
from perch.mission.commands import MAX_SCHEDULED_COMMANDS, limit_reason
from perch.mission.parse import CommandFormError, parse_command
from perch.sim.scenario import ScenarioError, load_scenario, scenario_from_dict


def _scenario(**extra):
    data = {"name": "t", "timeline": [{"at_s": 1.0, "command": "land"}]}
    data.update(extra)
    return scenario_from_dict(data, "t.yaml")


def test_exposure_must_be_shorter_than_a_frame_period():
    assert _scenario(camera={"exposure_s": 0.03, "rate_hz": 30}).camera.exposure_s == 0.03
    for camera in ({"exposure_s": 100}, {"exposure_s": 1 / 30}, {"exposure_s": 0.06,
                                                                 "rate_hz": 20}):
        with pytest.raises(ScenarioError, match=r"t.yaml: camera.exposure_s .* shorter than one "
                                                r"frame period"):
            _scenario(camera=camera)


def test_commands_are_checked_against_the_mission_limits_at_load():
    bad = [
        ({"type": "takeoff", "height_m": 300}, r"height_m 300.0 outside \[0.3, 30.0\] m"),
        ({"type": "goto", "x_m": 12, "y_m": 0, "z_m": 1.5}, r"\|setpoint.x_m\| 12.0 > max_xy_m"),
        ({"type": "goto", "x_m": 0, "y_m": 0, "z_m": 5}, r"setpoint.z_m 5.0 outside"),
        ({"type": "goto", "x_m": 0, "y_m": 0, "z_m": 0.1}, r"setpoint.z_m 0.1 outside"),
    ]
    for command, message in bad:
        timeline = [{"at_s": 0.5, "command": "hold"}, {"at_s": 1.0, "command": command}]
        with pytest.raises(ScenarioError, match=rf"t.yaml: timeline\[1\].command: .*{message}"):
            scenario_from_dict({"name": "t", "timeline": timeline}, "t.yaml")
    # the scenario's own mission config sets the limits
    s = _scenario(mission={"max_height_m": 400.0},
                  timeline=[{"at_s": 1.0, "command": {"type": "takeoff", "height_m": 300}}])
    assert s.timeline[0].command == TakeOff(300.0)
    # without limits (the ground station's form check) only the form is checked
    assert parse_command("c", {"type": "takeoff", "height_m": 300}) == TakeOff(300.0)
    with pytest.raises(CommandFormError, match="c: take off to 300 m: height_m"):
        parse_command("c", {"type": "takeoff", "height_m": 300}, MissionConfig())


def test_limit_reason_matches_the_controllers_own_refusals():
    """The load-time check and the controller refuse the same commands (no drift)."""
    from perch.mission import HighLevelController

    cfg = MissionConfig()
    for h in (0.1, 0.3, 2.0, 30.0, 30.01, 300.0):
        ctrl = HighLevelController(cfg)  # on the ground: only the limits can refuse
        accepted = ctrl.command(TakeOff(h), 0.0).accepted
        assert accepted == (limit_reason(TakeOff(h), cfg) is None), h
    for sp in (RelativePose(0, 0, 1.5, 0), RelativePose(10.5, 0, 1.5, 0),
               RelativePose(0, -10.5, 1.5, 0), RelativePose(0, 0, 4.5, 0),
               RelativePose(0, 0, 0.2, 0)):
        reason = limit_reason(GoTo(sp), cfg)
        ctrl_reason = HighLevelController(cfg)._check_setpoint(sp)
        assert reason == ctrl_reason, sp


def test_shipped_scenarios_pass_the_load_time_checks():
    for name in ("paper", "land-pa", "real-land", "follow-circle", "smoke"):
        assert load_scenario(name).timeline


def test_a_timeline_longer_than_the_limit_is_refused():
    timeline = [{"at_s": float(i), "command": "hold"} for i in range(MAX_SCHEDULED_COMMANDS + 1)]
    with pytest.raises(ScenarioError, match=f"10001 entries, more than the "
                                            f"{MAX_SCHEDULED_COMMANDS}"):
        scenario_from_dict({"name": "t", "timeline": timeline}, "t.yaml")
