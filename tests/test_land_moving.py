"""Landing on a robot that still drives (issue 13): the shipped scenarios, end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_target_feedforward import Robot, fly

from perch.cli import main as cli_main
from perch.control import carried_velocity_s
from perch.sim.scenario import list_scenarios, load_scenario

MOVING = {"land-moving": 1.0, "land-moving-fast": 2.0, "land-moving-circle": 1.5,
          "land-moving-gusty": 1.5}


def test_moving_landing_scenarios_are_listed_with_a_description(capsys) -> None:
    listed = dict(list_scenarios())
    assert cli_main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    for name, speed in MOVING.items():
        assert name in listed and name in out
        scenario = load_scenario(name)
        assert scenario.description.strip()
        assert scenario.robot.segments[0].speed_m_s == speed
        assert scenario.expected_goal.kind.value == "land"
    fast = load_scenario("land-moving-fast")
    assert fast.robot.config.accel_max_m_s2 <= 1.0
    assert load_scenario("land-moving-circle").robot.segments[0].radius_m == 6.0
    assert load_scenario("land-moving-gusty").wind.speed_m_s == 5.0


@pytest.mark.slow
def test_perch_sim_lands_on_the_robot_while_it_drives(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "land-moving", "--seed", "0", "--out", str(out),
                     "--no-video", "--no-log", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["landed_on_platform"] is True and metrics["goal_met"] is True
    assert metrics["robot_speed_at_touchdown_m_s"] > 0.9  # it still drives at 1 m/s
    assert metrics["touchdown_error_m"] < 0.05
    assert metrics["landing_attempts"] == 1


def test_carried_velocity_is_the_feedforward_without_its_lead_on_a_turn() -> None:
    """The landing's look-ahead and blind prediction take the robot's motion under the UAV
    (``GeneratorOutput.carried_s``), not the feed-forward, whose lead points sideways."""
    run = fly(Robot(1.5, radius_m=6.0, accel_m_s2=1.0), feedforward=True, duration_s=12.0)
    o = run.outputs[-1]
    assert o.carried_s is not None and o.feedforward_s is not None and o.estimated is not None
    assert o.target_motion is not None and o.target_motion.ready
    expected = carried_velocity_s(o.target_motion, o.estimated, 2.5, 1.0, 0.0)
    carried = np.array([o.carried_s.vx_m_s, o.carried_s.vy_m_s])
    assert np.allclose(carried, expected[:2])
    ff = np.array([o.feedforward_s.vx_m_s, o.feedforward_s.vy_m_s])
    lead = 0.5 * (1.5 / 6.0) * 1.5  # lead_s w v, across the travel
    assert abs(float(np.linalg.norm(ff - carried)) - lead) < 0.05
    assert math.hypot(*carried) == pytest.approx(math.hypot(1.5, 0.25 * 0.5), abs=0.1)  # v + w x r


def test_a_vehicle_speed_limit_under_the_feedforward_limit_is_exit_2(tmp_path: Path,
                                                                      capsys) -> None:
    text = (Path(__file__).parents[1] / "perch/data/scenarios/land-moving.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("timeline:", "control: {max_speed_xy_m_s: 1.0}\ntimeline:", 1))
    assert cli_main(["sim", "--scenario", str(bad), "--no-video"]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: control: max_speed_xy_m_s (1.0) must be >= target.max_speed_m_s" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
