"""Fleet scenarios: several UAVs and robots in one simulated world (issue 16, part 3)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from perch.cli import main
from perch.pattern import PAPER_PATTERN
from perch.sim.fleet import run_fleet
from perch.sim.fleet_scenario import fleet_from_dict, is_fleet_scenario, load_fleet_scenario
from perch.sim.runner import run_scenario
from perch.sim.scenario import ScenarioError, list_scenarios, load_scenario

PATTERNS = Path(__file__).resolve().parents[1] / "perch" / "data" / "patterns"
#: The mission heights the designed patterns allow (docs/fleet.md).
FLEET_HEIGHTS = {"marker_min_height_m": 0.45, "final_gate_height_m": 0.7}


def _hover(height_m: float) -> list[dict]:
    return [{"at_s": 0.5, "command": {"type": "takeoff", "height_m": height_m}},
            {"when": "reached", "command": {"type": "set_mode", "mode": "autonomous"}},
            {"command": {"type": "goto", "x_m": 0.0, "y_m": 0.0, "z_m": height_m,
                         "yaw_deg": 0}}]


def _fleet(n: int = 2, duration_s: float = 7.0, **shared) -> dict:
    members = [{"name": f"uav-{k + 1}", "pattern": f"fleet-{k + 1}.yaml",
                "robot": {"x_m": 1.2 * k, "y_m": 0.0}, "timeline": _hover(1.5 + 2.0 * k)}
               for k in range(n)]
    return {"name": "tiny", "duration_s": duration_s, "goal": "none",
            "mission": {"marker_max_height_m": 8.0, **FLEET_HEIGHTS}, **shared,
            "fleet": members}


def test_the_shipped_fleet_scenarios_load_with_disjoint_patterns():
    for name, count in (("fleet-follow", 3), ("fleet-land", 3), ("fleet-swap", 2)):
        assert is_fleet_scenario(name)
        fleet = load_fleet_scenario(name)
        assert len(fleet.members) == count
        ids = [i for m in fleet.members for i in m.pattern.ids]
        assert len(ids) == len(set(ids))
        assert all(m.scenario.name == f"{name}-{m.name}" for m in fleet.members)
    assert not is_fleet_scenario("paper")
    listed = dict(list_scenarios())
    assert "fleet-land" in listed and "land on three moving robots" in listed["fleet-land"]


def test_mission_heights_below_what_the_pattern_allows_are_said_at_the_start(recwarn):
    for name in ("fleet-follow", "fleet-land", "fleet-swap"):
        for m in load_fleet_scenario(name).members:
            assert (m.scenario.mission.marker_min_height_m,
                    m.scenario.mission.final_gate_height_m) == (0.45, 0.7)
    data = _fleet(n=2, duration_s=0.2)
    data["mission"] = {"marker_max_height_m": 8.0}  # perch's defaults: Table 1's heights
    data["fleet"][1]["mission"] = FLEET_HEIGHTS
    with pytest.warns(UserWarning) as said:
        result = run_fleet(fleet_from_dict(data, "low.yaml"), 0)
    texts = [str(w.message) for w in said if "mission heights" in str(w.message)
             or "marker_min_height_m" in str(w.message)]
    assert len(texts) == 1 and texts[0].startswith("low.yaml: fleet[0] (uav-1): mission: "
                                                   "marker_min_height_m 0.35 m is below 0.44 m")
    assert texts[0].endswith("set mission: {marker_min_height_m: 0.45, "
                             "final_gate_height_m: 0.7}")
    first = result.results["uav-1"].events[0]
    assert (first.source, first.t_s) == ("mission", 0.0)
    assert first.text.startswith("heights for this pattern: marker_min_height_m 0.35 m")
    assert all(e.source != "mission" for e in result.results["uav-2"].events)


def test_the_cli_says_a_perch_warning_in_one_line(tmp_path):
    import subprocess
    import sys

    data = _fleet(n=1, duration_s=0.2)
    data["mission"] = {"marker_max_height_m": 8.0}
    (tmp_path / "low.yaml").write_text(yaml.safe_dump(data))
    run = subprocess.run([sys.executable, "-m", "perch", "sim", "--scenario",
                          str(tmp_path / "low.yaml"), "--no-video", "--no-log", "--quiet",
                          "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=120)
    said = [line for line in run.stderr.splitlines() if "marker_min_height_m" in line]
    assert len(said) == 1, run.stderr
    assert said[0].startswith("perch sim: warning: ") and "low.yaml" in said[0]
    assert "SimulationLoop(" not in run.stderr  # no Python source line


def test_a_single_uav_command_refuses_a_fleet_scenario_naming_it():
    with pytest.raises(ScenarioError, match="a fleet scenario"):
        load_scenario("fleet-land")


@pytest.mark.parametrize("change, message", [
    (lambda d: d["fleet"][1].update(pattern="fleet-1.yaml"),
     r"fleet\[1\] \(uav-2\)\.pattern: marker ids \[0, 1, 2, 3\] are also on uav-1's robot"),
    (lambda d: d["fleet"][1].update(name="uav-1"), r"fleet\[1\] \(uav-1\): name used by"),
    (lambda d: d["fleet"][0].update(duration_s=3), r"unknown key\(s\) \['duration_s'\] "
                                                   r"\(duration_s: the fleet's"),
    (lambda d: d["fleet"][0].pop("pattern"), "missing key 'pattern'"),
    (lambda d: d["fleet"][0].update(pattern="nope.yaml"), "no pattern file 'nope.yaml'"),
    (lambda d: d["fleet"][0]["timeline"][0].update(at_s=-1),
     r"fleet\[0\] \(uav-1\): timeline\[0\]"),
    (lambda d: d.update(fleet=[]), "fleet: expected a non-empty list"),
])
def test_a_bad_fleet_entry_is_named(change, message):
    data = _fleet()
    change(data)
    with pytest.raises(ScenarioError, match=message):
        fleet_from_dict(data, "f.yaml")


def test_a_pattern_beside_the_scenario_file_is_found_first(tmp_path):
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(PAPER_PATTERN.to_dict()))
    data = _fleet()
    data["fleet"][0]["pattern"] = "mine.yaml"
    (tmp_path / "f.yaml").write_text(yaml.safe_dump(data))
    with pytest.warns(UserWarning, match="55 and 168"):  # Table 1's narrow gap, said
        fleet = load_fleet_scenario(tmp_path / "f.yaml")
    assert fleet.members[0].pattern == PAPER_PATTERN
    assert fleet.members[0].pattern_source == str(tmp_path / "mine.yaml")


@pytest.mark.slow
def test_a_one_uav_fleet_flies_exactly_as_a_single_run():
    fleet = fleet_from_dict(_fleet(n=1, duration_s=5.0), "one.yaml")
    member = fleet.members[0]
    single = run_scenario(member.scenario, 0, pattern=member.pattern)
    flown = run_fleet(fleet, 0).results["uav-1"]
    assert list(single.log.columns) == list(flown.log.columns) and len(single.log) > 100
    for table in ("log", "frames"):
        a, b = getattr(single, table), getattr(flown, table)
        for name in a.columns:
            equal_nan = a[name].dtype != object
            assert np.array_equal(a[name], b[name], equal_nan=equal_nan), (table, name)


@pytest.mark.slow
def test_two_uavs_in_one_world_see_their_own_robot_and_keep_apart():
    fleet = fleet_from_dict(_fleet(n=2), "two.yaml")
    result = run_fleet(fleet, 0)
    m = result.metrics
    assert [v["id"] for v in m["vehicles"]] == ["uav-1", "uav-2"]
    assert [v["robot"] for v in m["vehicles"]] == ["fleet-1.yaml", "fleet-2.yaml"]
    for v, res in zip(m["vehicles"], result.results.values(), strict=True):
        assert v["estimator_frames"] > 20 and v["detection_fraction"] > 0.9
        used = {i for row in res.frames["marker_ids"] if row for i in str(row).split()}
        own = {str(i) for i in fleet.members[int(v["id"][-1]) - 1].pattern.ids}
        assert used and used <= own  # never another robot's markers
    # The robots are 1.2 m apart: each camera has the other platform in view.
    assert all(v["shared_view_frames"] > 0 for v in m["vehicles"])
    assert m["all_landed_on_own_robot"] is None  # nobody was to land
    # uav-1 hovers at 1.5 m, uav-2 at 3.5 m, 1.2 m aside: at least 2 m apart once up.
    assert 1.2 - 0.05 < m["min_separation_m"] < 2.4
    assert m["realtime_factor"] > 0 and m["goal_met"]


def test_perch_sim_refuses_what_a_fleet_cannot_do(tmp_path, capsys):
    for extra, said in ((["--ground-station"], "--ground-station"),
                        (["--autopilot", "mavlink"], "--autopilot")):
        assert main(["sim", "--scenario", "fleet-land", "--out", str(tmp_path / "r"),
                     *extra]) == 2
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_perch_sim_writes_a_fleet_run(tmp_path, capsys):
    (tmp_path / "f.yaml").write_text(yaml.safe_dump(_fleet(n=2, duration_s=3.0)))
    out = tmp_path / "run"
    assert main(["sim", "--scenario", str(tmp_path / "f.yaml"), "--out", str(out),
                 "--quiet", "--no-video", "--no-log"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"vehicles", "all_landed_on_own_robot", "min_separation_m", "time_to_land_all_s",
            "realtime_factor"} <= set(metrics)
    for name in ("uav-1", "uav-2"):
        assert (out / name / "log.csv").exists() and (out / name / "metrics.json").exists()
    assert "fleet tiny (seed 0)" in capsys.readouterr().out


def test_other_robots_are_the_worlds_robots_now_also_after_start_robot():
    # A timeline's start_robot replaces its world's robot: the other worlds' surfaces and
    # cameras must see the new one (a stale robot stays at its start position).
    from types import SimpleNamespace

    from perch.camera import CameraModel
    from perch.sim.fleet import _FleetRenderer, _link_robots
    from perch.sim.multirotor import T_w_b_from_attitude

    class Robot:
        heading_rad = 0.0

        def __init__(self, x_m):
            self.x_m = x_m

        def pattern_origin_w(self):
            return (self.x_m, 0.0, 0.4)

        def T_w_p(self):  # as perch.sim.robot.Robot.T_w_p: heading 0, pattern yaw -pi/2
            T = np.eye(4)
            T[:2, :2] = [[0.0, 1.0], [-1.0, 0.0]]
            T[:3, 3] = self.pattern_origin_w()
            return T

    worlds = [SimpleNamespace(robot=Robot(0.0), other_robots=()),
              SimpleNamespace(robot=Robot(30.0), other_robots=())]
    camera = CameraModel.paper_default()
    own = SimpleNamespace(camera=camera, render_from_body=lambda *a, **k: None)
    view = _FleetRenderer(own, [(None, worlds[1])])
    T_w_b = T_w_b_from_attitude(0.0, 0.0, 0.0, (0.0, 0.0, 2.4))
    view.render_from_body(T_w_b, np.eye(4))
    assert view.shared_view_frames == 0  # robot 2 far away
    worlds[1].robot = Robot(0.7)  # started: a new robot object, now beside robot 1
    _link_robots(worlds)
    assert worlds[0].other_robots == (worlds[1].robot,)
    view.render_from_body(T_w_b, np.eye(4))
    assert view.shared_view_frames == 1


@pytest.mark.slow
def test_the_cameras_on_two_threads_fly_the_same_fleet_run():
    fleet = fleet_from_dict(_fleet(n=2, duration_s=1.5), "two.yaml")
    one, two = run_fleet(fleet, 3), run_fleet(fleet, 3, threads=2)
    for name in ("uav-1", "uav-2"):
        a, b = one.results[name], two.results[name]
        assert len(a.frames) > 10
        for table in ("log", "frames"):
            x, y = getattr(a, table), getattr(b, table)
            assert list(x.columns) == list(y.columns)
            for column in x.columns:
                equal_nan = x[column].dtype != object
                assert np.array_equal(x[column], y[column], equal_nan=equal_nan), (
                    name, table, column)
    with pytest.raises(ValueError, match="threads must be a whole number >= 1"):
        run_fleet(fleet, 3, threads=0)
