"""Robots chosen at the start: a fleet scenario's ``robots`` list and ``robot: auto``."""

from __future__ import annotations

import pytest

from perch.evaluation.campaign import CampaignConfig, make_trials
from perch.sim.fleet import run_fleet
from perch.sim.fleet_scenario import fleet_from_dict, resolve_robots
from perch.sim.loop import RunSeeds, build_world
from perch.sim.scenario import ScenarioError


def _hover() -> list[dict]:
    return [{"at_s": 0.0, "command": {"type": "set_mode", "mode": "autonomous"}}]


def _choosing(starts=((5.5, 0.5), (0.5, -0.5)), robots=("auto", "auto")) -> dict:
    """Robots a (at the origin) and b (6 m east); uav-1 starts near b, uav-2 near a."""
    return {"name": "choose", "duration_s": 0.4, "goal": "none",
            "mission": {"marker_max_height_m": 8.0, "marker_min_height_m": 0.45,
                        "final_gate_height_m": 0.7},
            "vehicle": {"airborne": True, "height_m": 3.0},
            "robots": [{"name": "robot-a", "pattern": "fleet-1.yaml", "robot": {"x_m": 0.0}},
                       {"name": "robot-b", "pattern": "fleet-2.yaml",
                        "robot": {"x_m": 6.0, "heading_rad": 1.0}}],
            "fleet": [{"name": f"uav-{k + 1}", "robot": robot,
                       "start": {"x_m": x, "y_m": y}, "timeline": _hover()}
                      for k, ((x, y), robot) in enumerate(zip(starts, robots, strict=True))]}


def test_auto_uavs_get_the_robots_of_least_total_distance_and_start_where_they_said():
    fleet = fleet_from_dict(_choosing(), "choose.yaml")
    one, two = fleet.members
    assert (one.robot_name, two.robot_name) == ("robot-b", "robot-a")
    assert one.pattern_source.endswith("fleet-2.yaml")
    assert one.assignment == "auto: 0.71 m from its start (least total distance 1.41 m)"
    for member, start in zip(fleet.members, ((5.5, 0.5), (0.5, -0.5)), strict=True):
        world = build_world(member.scenario, RunSeeds.from_seed(0))
        x, y, z = world.vehicle.position_w
        assert (x, y) == pytest.approx(start, abs=1e-5)  # over its start, in w
        assert z == pytest.approx(3.0 + world.robot.config.platform_height_m, abs=1e-6)


def test_a_named_robot_is_kept_and_auto_takes_what_is_left():
    # uav-2 starts next to robot-a, but uav-1 names robot-a: uav-2 gets robot-b.
    data = _choosing(starts=((5.5, 0.5), (0.5, -0.5)), robots=("robot-a", "auto"))
    one, two = fleet_from_dict(data, "choose.yaml").members
    assert (one.robot_name, one.assignment) == ("robot-a", "named")
    assert two.robot_name == "robot-b" and two.assignment.startswith("auto: 5.52 m")
    resolved = resolve_robots(data)
    assert "robots" not in resolved
    assert [e["pattern"] for e in resolved["fleet"]] == ["fleet-1.yaml", "fleet-2.yaml"]


@pytest.mark.parametrize("change, message", [
    (lambda d: d["fleet"][0].pop("start"), r"fleet\[0\] \(uav-1\): robot auto needs start"),
    (lambda d: d["fleet"][0].update(robot="robot-z"),
     r"fleet\[0\] \(uav-1\)\.robot: expected a robot's name \(robot-a, robot-b\) or auto, "
     r"got 'robot-z'"),
    (lambda d: [e.update(robot="robot-a") for e in d["fleet"]],
     r"fleet\[1\] \(uav-2\)\.robot: robot-a is followed by fleet\[0\] too"),
    (lambda d: d["robots"].pop(), r"robots: 1 robots for 2 UAVs"),
    (lambda d: d["fleet"][0].update(pattern="fleet-3.yaml"),
     r"fleet\[0\] \(uav-1\)\.pattern: with a robots list"),
    (lambda d: d["fleet"][0].update(start={"x_m": 1.0}), r"\.start: expected \{x_m, y_m\}"),
    (lambda d: d["fleet"][0].update(vehicle={"airborne": False}),
     r"fleet\[0\] \(uav-1\)\.start: needs an airborne start"),
    (lambda d: d["fleet"][0].update(vehicle={"offset_x_m": 0.2}),
     r"start and vehicle\.offset_x_m: give one of them"),
    (lambda d: d["robots"][1].update(name="robot-a"), r"robots\[1\]: name 'robot-a' used"),
    (lambda d: d["robots"][0].pop("pattern"), r"robots\[0\] \(robot-a\): missing key"),
    (lambda d: d["robots"][0].update(colour="red"), r"robots\[0\]: unknown key\(s\)"),
])
def test_a_bad_robots_list_or_choice_is_named(change, message):
    data = _choosing()
    change(data)
    with pytest.raises(ScenarioError, match=message):
        fleet_from_dict(data, "choose.yaml")


@pytest.mark.slow
def test_the_run_says_the_assignment_in_events_and_metrics():
    result = run_fleet(fleet_from_dict(_choosing(), "choose.yaml"), 0)
    first = [e for e in result.results["uav-1"].events if e.source == "fleet"]
    assert first[0].t_s == 0.0 and first[0].text == (
        "follows robot-b (auto: 0.71 m from its start (least total distance 1.41 m))")
    assert result.metrics["assignment"] == {
        "uav-1": {"robot": "robot-b", "how": "auto: 0.71 m from its start (least total "
                                             "distance 1.41 m)"},
        "uav-2": {"robot": "robot-a", "how": "auto: 0.71 m from its start (least total "
                                             "distance 1.41 m)"}}
    assert [v["robot"] for v in result.metrics["vehicles"]] == ["fleet-2.yaml", "fleet-1.yaml"]


def test_a_campaign_flies_the_assignment_made_at_load_with_each_uavs_start_kept():
    (spec,) = make_trials(_choosing(), CampaignConfig(scenario="choose", trials=1))
    assert "robots" not in spec.data
    entries = spec.data["fleet"]
    assert [e["pattern"] for e in entries] == ["fleet-2.yaml", "fleet-1.yaml"]
    assert all("start" not in e for e in entries)
    fleet = fleet_from_dict(spec.data, "trial")
    for member, start in zip(fleet.members, ((5.5, 0.5), (0.5, -0.5)), strict=True):
        x, y, _ = build_world(member.scenario, RunSeeds.from_seed(0)).vehicle.position_w
        assert abs(x - start[0]) < 0.61 and abs(y - start[1]) < 0.61  # jittered <= 0.6 m
