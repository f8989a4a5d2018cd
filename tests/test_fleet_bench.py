"""``perch bench``'s fleet figures: the fleet's real-time factor and per-UAV cost."""

from __future__ import annotations

import json

import pytest

from perch.evaluation.bench import (
    FULL,
    QUICK,
    FleetFactor,
    SimFactor,
    _fleet_json,
    bench_json,
    format_fleet_factor,
    measure_fleet_factor,
)


def _run(sim_s: float, wall_s: float, cpu_s: float, uavs: int) -> SimFactor:
    return SimFactor("fleet-land", 0, True, sim_s, wall_s, cpu_s,
                     {"scenario": "fleet-land", "vehicles": [{}] * uavs})


def _factor() -> FleetFactor:
    fleet = (_run(72.0, 24.0, 36.0, 3), _run(72.0, 18.0, 30.0, 3), _run(72.0, 30.0, 40.0, 3))
    single = (_run(36.0, 4.0, 6.0, 1), _run(36.0, 5.0, 7.0, 1), _run(36.0, 6.0, 8.0, 1))
    return FleetFactor("fleet-land", 0, 3, fleet, single)


def test_the_fleet_figures_are_medians_against_the_lone_uav():
    r = _factor()
    assert r.realtime_factor == pytest.approx(72.0 / 24.0)  # median of 4, 3, 2.4
    assert r.single_realtime_factor == pytest.approx(36.0 / 5.0)
    assert r.cpu_s_per_sim_s_per_uav == pytest.approx(36.0 / 72.0 / 3)
    assert r.single_cpu_s_per_sim_s == pytest.approx(7.0 / 36.0)
    assert r.per_uav_cost_ratio == pytest.approx((36.0 / 216.0) / (7.0 / 36.0))
    assert r.meets_target  # 3.0x: the issue's >= 3x
    text = format_fleet_factor(r)
    assert "| fleet | 3 | 72.0 | 24.0 | 3.00x | 0.167 |" in text
    assert "| its first UAV alone | 1 | 36.0 | 5.0 | 7.20x | 0.194 |" in text
    assert "per-UAV cost in the fleet / alone: 0.86" in text
    assert "[pass] 3 UAVs >= 3x real time (3.00x)" in text
    document = json.loads(json.dumps(_fleet_json(r)))
    assert document["uavs"] == 3 and document["meets_target"] is True
    assert document["realtime_factor"] == pytest.approx(3.0)
    assert len(document["fleet_runs"]) == 3 and document["single_runs"][0]["sim_time_s"] == 36
    assert _fleet_json(None) is None


def test_perch_bench_measures_fleet_land_and_quick_cuts_it():
    assert FULL.fleet_scenario == "fleet-land" and FULL.fleet_repeats == 3
    assert FULL.fleet_duration_s is None
    assert QUICK.fleet_scenario == "fleet-land" and QUICK.fleet_repeats == 1
    assert QUICK.fleet_duration_s == 10.0


def test_a_bench_document_without_a_fleet_run_says_null():
    from perch.evaluation.bench import BenchConfig

    results = {"throughput": [], "accuracy": [], "range": [], "campaign": [],
               "sim": [_run(1.0, 1.0, 1.0, 1).__class__("smoke", 0, o, 1.0, 1.0, 1.0)
                       for o in (True, False)], "config": BenchConfig()}
    assert bench_json(results)["fleet"] is None


def test_a_scenario_that_is_not_a_fleet_is_refused_by_name():
    with pytest.raises(ValueError, match="not a fleet scenario"):
        measure_fleet_factor("smoke", repeats=1, duration_s=0.2)
    with pytest.raises(ValueError, match="repeats must be a whole number >= 1"):
        measure_fleet_factor("fleet-land", repeats=0)


def test_the_fleet_and_its_first_uav_alone_are_timed_alternately(monkeypatch):
    import yaml

    import perch.evaluation.bench as bench

    flown = []

    def fake(source, seed, *, outputs):  # the perch sim process, as measure_sim_factor runs it
        data = yaml.safe_load(open(source, encoding="utf-8"))
        flown.append(([e["name"] for e in data["fleet"]], data["duration_s"], outputs))
        n = len(data["fleet"])
        return _run(data["duration_s"], 1.0 * n, 2.0 * n, n)

    monkeypatch.setattr(bench, "measure_sim_factor", fake)
    r = measure_fleet_factor("fleet-land", repeats=2, duration_s=7.0)
    three, one = (["uav-1", "uav-2", "uav-3"], 7.0, True), (["uav-1"], 7.0, True)
    assert flown == [three, one, three, one]  # default outputs, alternated
    assert r.uavs == 3 and r.realtime_factor == pytest.approx(7.0 / 3.0)
    assert r.per_uav_cost_ratio == pytest.approx(1.0)
