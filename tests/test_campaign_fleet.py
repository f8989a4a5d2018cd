"""Fleet campaigns: ``perch campaign --scenario fleet-land`` (issue 16)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from perch.cli import main
from perch.evaluation.campaign import (
    CampaignConfig,
    CampaignError,
    Randomization,
    SitlVehicle,
    TrialOutcome,
    aggregate,
    failure_reason,
    load_scenario_data,
    make_trials,
    randomize_fleet_scenario,
    run_campaign,
    write_report,
)
from perch.pattern import PAPER_PATTERN
from perch.sim.fleet_scenario import fleet_from_dict, load_fleet_scenario
from perch.sim.scenario import ScenarioError


def _tiny_landing(n: int = 2, duration_s: float = 6.0) -> dict:
    """``n`` UAVs hovering 0.6 m over robots 6 m apart, landing at once."""
    timeline = [{"at_s": 0.0, "command": {"type": "set_mode", "mode": "autonomous"}},
                {"at_s": 0.1, "command": "land"}, {"when": "landed"}]
    return {"name": "tiny-land", "duration_s": duration_s,
            "vehicle": {"airborne": True, "height_m": 0.6},
            "mission": {"marker_max_height_m": 8.0, "marker_min_height_m": 0.45,
                        "final_gate_height_m": 0.7}, "end": {"when": "landed"},
            "fleet": [{"name": f"uav-{k + 1}", "pattern": f"fleet-{k + 1}.yaml",
                       "robot": {"x_m": 0.0, "y_m": 6.0 * k}, "timeline": timeline}
                      for k in range(n)]}


def test_a_fleet_trial_draws_one_wind_and_each_uavs_own_sensors_and_robot_speed():
    base = load_scenario_data("fleet-land")[0]
    r = Randomization()
    a, b = randomize_fleet_scenario(base, 7, r), randomize_fleet_scenario(base, 7, r)
    assert a == b  # pure
    assert a != randomize_fleet_scenario(base, 8, r)
    assert a["name"] == "fleet-land-7" and a["seed"] == 7
    assert a["wind"]["speed_m_s"] >= 0 and "gusts" in a["wind"]  # one wind, the world's
    assert all("wind" not in e and "estimator" not in e for e in a["fleet"])
    assert set(a["camera"]) == {"ground"}
    noise = [e["camera"]["noise_sigma"] for e in a["fleet"]]
    speeds = [e["robot"]["segments"][0]["speed_m_s"] for e in a["fleet"]]
    attitude = [e["vehicle"]["config"]["attitude_noise_std_deg"] for e in a["fleet"]]
    for values in (noise, speeds, attitude):
        assert len(set(values)) == 3  # each UAV its own draw
    assert all(0.45 <= s <= 0.55 for s in speeds)  # 0.5 m/s, jittered by 0.9-1.1
    fleet = fleet_from_dict(a, "trial")  # a valid fleet, each UAV its own camera noise
    assert [m.scenario.camera.noise_sigma for m in fleet.members] == noise
    assert len({m.scenario.wind for m in fleet.members}) == 1


def test_a_uav_may_set_its_own_camera_noise_but_not_the_worlds_camera():
    data = _tiny_landing()
    data["fleet"][1]["camera"] = {"noise_sigma": 3.0}
    fleet = fleet_from_dict(data, "f.yaml")
    assert [m.scenario.camera.noise_sigma for m in fleet.members] == [2.0, 3.0]
    data["fleet"][1]["camera"] = {"noise_sigma": 3.0, "ground": "grass"}
    with pytest.raises(ScenarioError, match=r"fleet\[1\] \(uav-2\)\.camera: \['ground'\] are "
                                            r"the fleet's"):
        fleet_from_dict(data, "f.yaml")


def test_a_pattern_beside_the_base_file_is_found_by_the_trials_scenario_files(tmp_path):
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(PAPER_PATTERN.to_dict()))
    data = _tiny_landing()
    data["fleet"][0]["pattern"] = "mine.yaml"
    (tmp_path / "f.yaml").write_text(yaml.safe_dump(data))
    with pytest.warns(UserWarning, match="55 and 168"):
        base = load_scenario_data(tmp_path / "f.yaml")[0]
        (spec,) = make_trials(base, CampaignConfig(scenario="f", trials=1))
    assert spec.data["fleet"][0]["pattern"] == str((tmp_path / "mine.yaml").resolve())
    assert spec.data["fleet"][1]["pattern"] == "fleet-2.yaml"  # shipped: by name
    elsewhere = tmp_path / "report" / "scenarios"
    elsewhere.mkdir(parents=True)
    (elsewhere / "seed-1.yaml").write_text(yaml.safe_dump(spec.data))
    with pytest.warns(UserWarning, match="55 and 168"):
        fleet = load_fleet_scenario(elsewhere / "seed-1.yaml")
    assert fleet.members[0].pattern == PAPER_PATTERN


def _vehicle(uav: str, error: float | None, own: bool = True) -> dict:
    return {"id": uav, "goal": "land", "landed": error is not None,
            "landed_on_platform": own and error is not None, "touchdown_error_m": error,
            "follow_rms_error_m": 0.1, "detection_fraction": 1.0, "time_to_land_s": 30.0}


def _outcome(index: int, vehicles: list[dict], separation: float) -> TrialOutcome:
    own = all(v["landed_on_platform"] for v in vehicles)
    return TrialOutcome(index, 100 + index, {
        "vehicles": vehicles, "all_landed_on_own_robot": own, "min_separation_m": separation,
        "min_separation_t_s": 12.5, "time_to_land_all_s": 60.0 if own else None,
        "realtime_factor": 3.0})


def test_the_fleet_success_rule_names_the_uav_and_the_separation():
    ok = _outcome(0, [_vehicle("uav-1", 0.01), _vehicle("uav-2", 0.02)], 5.0)
    assert failure_reason(ok, 0.10) is None
    close = _outcome(1, [_vehicle("uav-1", 0.01), _vehicle("uav-2", 0.02)], 1.95)
    assert failure_reason(close, 0.10) == "min separation 1.95 m < 2 m (at 12.5 s)"
    off = _outcome(2, [_vehicle("uav-1", 0.01), _vehicle("uav-2", 0.4, own=False)], 5.0)
    assert failure_reason(off, 0.10) == "uav-2: landed off the platform (0.400 m)"
    wide = _outcome(3, [_vehicle("uav-1", 0.12), _vehicle("uav-2", None)], 5.0)
    assert failure_reason(wide, 0.10) == ("uav-1: touchdown error 0.120 m >= 0.1 m; "
                                          "uav-2: did not land within the scenario's duration")
    crashed = TrialOutcome(4, 104, {}, "RuntimeError: boom")
    assert failure_reason(crashed, 0.10) == "error: RuntimeError: boom"

    report = aggregate([ok, close, off, wide, crashed], 0.10, fleet=True)
    assert report["successes"] == 1 and report["trials"] == 5 and report["uavs"] == 2
    assert report["separation_kept"] == 3 and report["all_landed_on_own_robot"] == 2
    assert report["min_separation_m"]["min"] == 1.95 and report["min_separation_m"]["n"] == 4
    assert report["touchdown_error_m"]["n"] == 7 and report["touchdown_error_m"]["max"] == 0.4
    assert report["max_touchdown_error_m"]["n"] == 4
    assert [w["index"] for w in report["worst"]] == [4, 2, 3, 1, 0]  # failures first
    assert report["worst"][-1]["reason"] == "success, worst touchdown error 0.020 m"


@pytest.mark.slow
def test_a_two_trial_fleet_campaign_flies_and_reports_the_fleet(tmp_path):
    # Light wind, no gusts, small start offsets and yaw: the 0.6 m hover sees its pattern
    # at once and lands in ~4 s.
    config = CampaignConfig(scenario="tiny-land", trials=2, workers=1, randomization=(
        Randomization(wind_speed_m_s=(0.0, 1.0), gusts=(0, 0), start_offset_m=(0.0, 0.05),
                      start_yaw_deg=5.0)))
    specs, outcomes = run_campaign(config, base=_tiny_landing())
    out = tmp_path / "c"
    report = write_report(out, config, specs, outcomes)
    assert report["fleet"] and report["trials"] == 2 and report["uavs"] == 2
    assert report["errors"] == 0
    # Both UAVs of both trials touched down on their own robots, 6 m apart all along.
    assert report["successes"] == 2, report["worst"]
    assert report["all_landed_on_own_robot"] == 2 and report["separation_kept"] == 2
    assert report["touchdown_error_m"]["n"] == 4 and report["touchdown_error_m"]["max"] < 0.1
    assert 5.0 < report["min_separation_m"]["min"] < 7.0
    assert "every UAV landed on its own robot" in report["success_criterion"]
    with (out / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["success"]) for r in rows] == [1, 1]
    for column in ("min_separation_m", "all_landed_on_own_robot", "uav-1.touchdown_error_m",
                   "uav-2.landed_on_platform", "uav-2.camera_noise_sigma", "wind_speed_m_s"):
        assert column in rows[0], column
    assert all(5.0 < float(r["min_separation_m"]) < 7.0 for r in rows)
    assert rows[0]["uav-1.camera_noise_sigma"] != rows[0]["uav-2.camera_noise_sigma"]
    assert "Minimum separation per trial (m): min" in (out / "summary.md").read_text()
    for row in rows:  # each trial replays as a fleet scenario of its own seed
        fleet = load_fleet_scenario(out / "scenarios" / f"seed-{row['seed']}.yaml")
        assert fleet.seed == int(row["seed"]) and len(fleet.members) == 2


def test_perch_campaign_runs_a_fleet_scenario_and_prints_the_fleet(tmp_path, capsys,
                                                                     monkeypatch):
    import perch.evaluation.campaign as campaign

    flown = []

    def fake_trial(spec):  # the command's path, without flying: the outcome of a good trial
        flown.append(spec)
        return _outcome(spec.index, [_vehicle("uav-1", 0.01), _vehicle("uav-2", 0.03)], 5.5)

    monkeypatch.setattr(campaign, "run_trial", fake_trial)
    out = tmp_path / "c"
    assert main(["campaign", "--scenario", "fleet-land", "--trials", "2", "--workers", "1",
                 "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert len(flown) == 2 and all(len(s.data["fleet"]) == 3 for s in flown)
    assert "2/2 trials succeeded" in printed and "touchdown error (every UAV)" in printed
    assert ("fleet: all UAVs on their own robot in 2 trials, separation kept in 2; minimum "
            "separation per trial: min 5.5 m") in printed
    assert sorted(p.name for p in (out / "scenarios").iterdir()) == sorted(
        f"seed-{s.seed}.yaml" for s in flown)


def test_a_fleet_campaign_refuses_sitl_with_one_line(tmp_path, capsys):
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    assert main(["campaign", "--scenario", "fleet-land", "--trials", "1", "--vehicle",
                 "external", "--sitl-binary", str(fake), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "a fleet scenario flies perch's own simulated vehicles" in err
    assert err.count("\n") == 1
    with pytest.raises(CampaignError, match="fleet scenario"):
        make_trials(load_scenario_data("fleet-land")[0], CampaignConfig(
            scenario="fleet-land", trials=1, sitl=SitlVehicle(str(fake))))


def test_the_shipped_fleet_land_base_keeps_its_shipped_pattern_names():
    base = load_scenario_data("fleet-land")[0]
    assert [e["pattern"] for e in base["fleet"]] == ["fleet-1.yaml", "fleet-2.yaml",
                                                     "fleet-3.yaml"]
    assert Path(load_fleet_scenario("fleet-land").members[0].pattern_source).is_file()
