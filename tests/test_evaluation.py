"""The evaluation suite: experiments in their quick form, campaign aggregation on known
trials, randomization, a tiny parallel campaign and the replay of one of its trials."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from perch.cli import main
from perch.evaluation.campaign import (
    CampaignConfig,
    CampaignError,
    Randomization,
    TrialOutcome,
    aggregate,
    load_scenario_data,
    randomize_scenario,
    trial_seed,
    wilson_interval,
)
from perch.sim.robot import Robot
from perch.sim.scenario import load_scenario, scenario_from_dict

# --------------------------------------------------------------------------- experiments


def _written_are_listed(folder: Path, name: str) -> None:
    """Every file experiment ``name`` wrote is in output_names (what --overwrite removes)."""
    from perch.evaluation.experiments import output_names

    written = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}
    assert written and written <= set(output_names(name))


def test_pose_experiment_quick_reproduces_the_small_marker_outliers(tmp_path: Path) -> None:
    assert main(["experiment", "pose", "--quick", "--out", str(tmp_path)]) == 0
    out = tmp_path / "pose"
    for name in ("fig10_position.png", "fig10_euler.png", "fig11_position.png",
                 "fig11_euler.png", "frames_fig10.csv", "frames_fig11.csv", "rms.md",
                 "summary.json"):
        assert (out / name).stat().st_size > 0, name
    _written_are_listed(out, "pose")
    summary = json.loads((out / "summary.json").read_text())
    for motion in ("fig10", "fig11"):
        rms = {r["source"]: r for r in summary["motions"][motion]["rms"]}
        board = rms["fused board"]
        assert board["estimates"] >= 0.8 * board["frames"]
        # Fused board: sub-centimetre position, yaw well under a degree.
        assert max(board["rms_x_cm"], board["rms_y_cm"], board["rms_z_cm"]) < 1.0
        assert board["rms_yaw_deg"] < 0.5
        # The paper's stack (best IPPE, no gravity check) tilts the small markers...
        small = rms["ippe 168"]["tilt_outliers"] + rms["ippe 55"]["tilt_outliers"]
        assert small > 0
        # ...far more than the large ones, and perch's gravity check removes some.
        assert rms["ippe 946"]["tilt_outliers"] + rms["ippe 227"]["tilt_outliers"] < small
        checked = rms["marker 168"]["tilt_outliers"] + rms["marker 55"]["tilt_outliers"]
        assert checked < small
        # The default fusion is more accurate than the paper's stack in z.
        assert board["rms_z_cm"] < rms["fused paper stack"]["rms_z_cm"] + 0.05


def test_range_experiment_quick(tmp_path: Path) -> None:
    assert main(["experiment", "range", "--quick", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "range" / "summary.json").read_text())
    assert (tmp_path / "range" / "range.png").stat().st_size > 0
    _written_are_listed(tmp_path / "range", "range")
    assert "| 4.00 |" in (tmp_path / "range" / "range.md").read_text()
    assert summary["lowest_m"] is not None and summary["lowest_m"] <= 1.0
    assert summary["highest_m"] is not None and summary["highest_m"] >= 4.0
    fractions = {r["height_m"]: r["fraction"] for r in summary["rows"]}
    assert fractions[0.2] < 0.9  # below the geometric limit: no pose


def test_flights_experiment_quick(tmp_path: Path) -> None:
    assert main(["experiment", "flights", "--quick", "--out", str(tmp_path)]) == 0
    out = tmp_path / "flights"
    assert (out / "flights.md").stat().st_size > 0
    for name in ("paper", "real-follow", "real-land"):
        assert (out / name / "figure.png").stat().st_size > 0
        assert (out / name / "metrics.json").exists()
    _written_are_listed(out, "flights")
    summary = json.loads((out / "summary.json").read_text())
    land = summary["real-land"]  # flown in full even in the quick form
    assert land["landed_on_platform"] is True
    assert 0.0 <= land["touchdown_error_m"] < 0.10
    assert summary["paper"]["sim_time_s"] == pytest.approx(6.0, abs=0.1)


def test_experiment_out_that_is_a_file_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "results"
    afile.write_text("mine")
    assert main(["experiment", "range", "--quick", "--out", str(afile)]) == 2
    err = capsys.readouterr().err
    assert f"--out {afile} is a file, not a folder" in err and len(err.strip().splitlines()) == 1


def test_experiment_refuses_earlier_outputs_before_running_any(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    import perch.evaluation.experiments as experiments

    ran: list[str] = []
    monkeypatch.setattr(experiments, "run_experiment",
                        lambda name, out, quick=False: ran.append(name) or {"lowest_m": 1,
                                                                            "highest_m": 2})
    (tmp_path / "range").mkdir()
    (tmp_path / "range" / "range.md").write_text("earlier")
    (tmp_path / "range" / "notes.txt").write_text("mine")
    assert main(["experiment", "all", "--quick", "--out", str(tmp_path)]) == 2
    assert "range.md" in capsys.readouterr().err and ran == []  # pose did not run either
    assert main(["experiment", "range", "--quick", "--out", str(tmp_path), "--overwrite"]) == 0
    assert ran == ["range"] and not (tmp_path / "range" / "range.md").exists()
    assert (tmp_path / "range" / "notes.txt").read_text() == "mine"


def test_experiment_rejects_an_unknown_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "nonsense", "--quick"]) == 2
    assert "nonsense" in capsys.readouterr().err


def test_shipped_real_world_scenarios_validate() -> None:
    land = load_scenario("real-land")
    follow = load_scenario("real-follow")
    assert land.vehicle.airborne and land.vehicle.height_m == 2.0
    assert (land.vehicle.offset_x_m, land.vehicle.offset_y_m) != (0.0, 0.0)
    assert land.wind.speed_m_s > 0 and follow.wind.speed_m_s > 0
    assert follow.vehicle.height_m == 3.5 and len(follow.robot.segments) >= 4


# --------------------------------------------------------------------------- aggregation


def _outcome(i: int, error: float | None, on_platform: bool = True,
             landed: bool = True, follow: float | None = None) -> TrialOutcome:
    return TrialOutcome(i, 1000 + i, {
        "landed": landed, "landed_on_platform": on_platform and landed,
        "touchdown_error_m": error if landed else None, "touchdown_yaw_error_rad": 0.01,
        "follow_rms_error_m": follow, "follow_max_error_m": None,
        "time_to_land_s": 10.0 + i if landed else None, "longest_loss_s": 0.1,
        "detection_fraction": 1.0, "realtime_factor": 5.0})


def _wilson_by_hand(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_aggregate_known_trials() -> None:
    errors = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08]
    outcomes = [_outcome(i, e, follow=0.1 * (i + 1)) for i, e in enumerate(errors)]
    outcomes.append(_outcome(8, 0.15))                      # on the platform, too far
    outcomes.append(_outcome(9, 0.40, on_platform=False))   # beside the platform
    outcomes.append(_outcome(10, None, landed=False))       # never landed
    report = aggregate(outcomes, max_error_m=0.10, worst=4)
    assert report["trials"] == 11 and report["successes"] == 8
    assert report["success_rate"] == pytest.approx(8 / 11)
    low, high = report["success_rate_ci95"]
    assert (low, high) == pytest.approx(_wilson_by_hand(8, 11), abs=1e-9)
    landed = [*errors, 0.15, 0.40]
    td = report["touchdown_error_m"]
    assert td["p50"] == pytest.approx(np.percentile(landed, 50))
    assert td["p95"] == pytest.approx(np.percentile(landed, 95))
    assert td["max"] == pytest.approx(0.40) and td["n"] == 10
    assert report["follow_rms_error_m"]["n"] == 8
    assert report["follow_rms_error_m"]["max"] == pytest.approx(0.8)
    assert report["time_to_land_s"]["n"] == 10
    worst = report["worst"]
    assert [w["seed"] for w in worst] == [1010, 1009, 1008, 1007]  # no landing, then largest
    assert "did not land" in worst[0]["reason"]
    assert "off the platform" in worst[1]["reason"]
    assert "0.150 m" in worst[2]["reason"]
    assert worst[3]["reason"].startswith("success")
    assert report["landed_on_platform"] == 9


def test_wilson_interval_edges() -> None:
    assert wilson_interval(200, 200)[1] == pytest.approx(1.0)
    assert wilson_interval(200, 200)[0] == pytest.approx(_wilson_by_hand(200, 200)[0])
    assert wilson_interval(0, 5)[0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_aggregate_counts_a_crashed_trial_as_a_failure() -> None:
    outcomes = [_outcome(0, 0.01), TrialOutcome(1, 77, {}, "RuntimeError: boom")]
    report = aggregate(outcomes)
    assert report["successes"] == 1 and report["errors"] == 1
    assert report["worst"][0] == {"seed": 77, "index": 1, "reason": "error: RuntimeError: boom",
                                  "touchdown_error_m": None}


# --------------------------------------------------------------------------- randomization


def test_randomization_is_seeded_valid_and_within_ranges() -> None:
    base, _ = load_scenario_data("real-land")
    r = Randomization(method="paper")
    seeds = [trial_seed(0, i) for i in range(20)]
    assert len(set(seeds)) == 20 and seeds == [trial_seed(0, i) for i in range(20)]
    for seed in seeds:
        d = randomize_scenario(base, seed, r)
        assert d == randomize_scenario(base, seed, r)
        s = scenario_from_dict(d)
        assert s.seed == seed and s.estimator.method == "paper"
        assert 0.0 <= s.wind.speed_m_s <= 5.0 and 1 <= len(s.wind.gusts) <= 3
        assert 10.0 <= s.estimator.rate_hz <= 20.0
        assert 0.04 <= s.estimator.delay_s <= 0.12
        assert 0.7 <= s.camera.exposure_gain <= 1.2
        assert -15.0 <= s.camera.exposure_offset <= 15.0
        assert math.hypot(s.vehicle.offset_x_m, s.vehicle.offset_y_m) <= 0.6 + 1e-3
        assert s.robot.segments == ()  # a stopped robot stays stopped
    assert randomize_scenario(base, seeds[0], r) != randomize_scenario(base, seeds[1], r)


def _robot_top_speed_m_s(scenario_name: str, seed: int, r: Randomization,
                         seconds: float = 12.0) -> float:
    """The fastest the randomized trial's robot drives in its first ``seconds``."""
    s = scenario_from_dict(randomize_scenario(load_scenario_data(scenario_name)[0], seed, r))
    robot = Robot(s.robot.config, 0.01, s.robot.segments)
    top = 0.0
    for _ in range(int(seconds / 0.01)):
        robot.step()
        top = max(top, abs(robot.state.speed_m_s))
    return top


def test_a_land_moving_fast_trial_keeps_its_path_and_drives_about_2_m_s() -> None:
    base, _ = load_scenario_data("land-moving-fast")
    ((seg_base,),) = [base["robot"]["segments"]]
    for i in range(8):
        d = randomize_scenario(base, trial_seed(0, i), Randomization())
        (seg,) = d["robot"]["segments"]
        assert seg["type"] == "straight" and seg["distance_m"] == seg_base["distance_m"]
        assert 0.9 * 2.0 <= seg["speed_m_s"] <= 1.1 * 2.0
        assert d["robot"]["config"] == base["robot"]["config"]  # its 1 m/s^2 acceleration
    # The robot itself drives at ~2 m/s (its top speed caps a jitter above it); the old
    # random paths drove at 0.3-1.0 m/s.
    speeds = [_robot_top_speed_m_s("land-moving-fast", trial_seed(0, i), Randomization())
              for i in range(3)]
    assert all(1.75 <= v <= 2.0 + 1e-9 for v in speeds), speeds


def test_a_circling_robot_keeps_its_circle_with_its_speed_jittered() -> None:
    base, _ = load_scenario_data("land-moving-circle")
    r = Randomization(robot_speed_scale=(0.8, 1.2))
    scales = set()
    for i in range(6):
        (seg,) = randomize_scenario(base, trial_seed(2, i), r)["robot"]["segments"]
        assert seg["radius_m"] == 6.0 and seg["laps"] == 4
        assert 1.2 - 1e-9 <= seg["speed_m_s"] <= 1.8 + 1e-9
        scales.add(seg["speed_m_s"])
    assert len(scales) == 6


def test_a_stopped_robot_trial_is_the_same_whatever_the_robot_path() -> None:
    base, _ = load_scenario_data("land-pa")
    for i in range(5):
        seed = trial_seed(0, i)
        assert (randomize_scenario(base, seed, Randomization())
                == randomize_scenario(base, seed, Randomization(robot_path="random",
                                                                 robot_speed_scale=(0.5, 2.0))))


def test_randomization_robot_path_random_gives_a_moving_robot_a_random_path() -> None:
    base, _ = load_scenario_data("paper")
    kinds = set()
    for i in range(12):
        s = scenario_from_dict(randomize_scenario(base, trial_seed(1, i),
                                                  Randomization(robot_path="random")))
        (segment,) = s.robot.segments
        kinds.add(type(segment).__name__)
        assert 0.3 <= abs(segment.speed_m_s) <= 1.0
        assert not s.vehicle.airborne  # the paper scenario takes off: no start offset
    assert len(kinds) >= 2


def test_campaign_settings_are_validated() -> None:
    with pytest.raises(CampaignError, match="wind_speed_m_s"):
        Randomization(wind_speed_m_s=(3.0, 1.0))
    with pytest.raises(CampaignError, match="trials"):
        CampaignConfig(trials=0)
    with pytest.raises(CampaignError, match="method"):
        Randomization(method="fancy")
    with pytest.raises(CampaignError, match=r"robot_path.*'spiral'"):
        Randomization(robot_path="spiral")
    with pytest.raises(CampaignError, match="robot_speed_scale"):
        Randomization(robot_speed_scale=(0.0, 1.1))


# --------------------------------------------------------------------------- a tiny campaign


def test_tiny_campaign_on_two_workers_and_replay(tmp_path: Path) -> None:
    out = tmp_path / "camp"
    assert main(["campaign", "--trials", "3", "--workers", "2", "--scenario", "smoke",
                 "--out", str(out), "--seed", "5", "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    for key in ("trials", "successes", "success_rate", "success_rate_ci95",
                "touchdown_error_m", "worst", "follow_rms_error_m", "time_to_land_s"):
        assert key in report
    assert report["trials"] == 3 and 0 <= report["successes"] <= 3
    low, high = report["success_rate_ci95"]
    assert 0.0 <= low <= report["success_rate"] <= high <= 1.0
    assert set(report["touchdown_error_m"]) >= {"p50", "p95", "max"}
    assert (out / "touchdown_error.png").stat().st_size > 0
    assert "Wilson" in (out / "summary.md").read_text()
    with (out / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["seed"]) for r in rows] == [trial_seed(5, i) for i in range(3)]
    # Replay the first trial from its written scenario file: the same touchdown.
    from perch.sim.runner import run_scenario

    seed = int(rows[0]["seed"])
    replay = run_scenario(load_scenario(out / "scenarios" / f"seed-{seed}.yaml"), seed)
    if rows[0]["touchdown_error_m"]:
        assert replay.metrics["touchdown_error_m"] == pytest.approx(
            float(rows[0]["touchdown_error_m"]), abs=1e-9)
    else:
        assert replay.metrics["touchdown_error_m"] is None


class _StopBeforeFlying(Exception):
    pass


@pytest.mark.parametrize("flag", ["scenario", "random"])
def test_campaign_robot_path_flag_chooses_what_a_moving_robot_drives(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, flag: str) -> None:
    """``--robot-path`` reaches the trials: the scenario's own 2 m/s straight line, or
    one random segment at the random range's 0.3-1.0 m/s."""
    import perch.evaluation.campaign as campaign

    made: list = []
    real_make_trials = campaign.make_trials

    def capture(base, config):
        made.extend(real_make_trials(base, config))
        raise _StopBeforeFlying  # only the trials are looked at

    monkeypatch.setattr(campaign, "make_trials", capture)
    with pytest.raises(_StopBeforeFlying):
        main(["campaign", "--trials", "4", "--scenario", "land-moving-fast", "--robot-path",
              flag, "--out", str(tmp_path / "c"), "--quiet"])
    speeds = [seg["speed_m_s"] for spec in made for seg in spec.data["robot"]["segments"]]
    assert len(made) == 4 and speeds
    if flag == "scenario":
        assert all(1.8 - 1e-9 <= v <= 2.2 + 1e-9 for v in speeds), speeds
    else:
        assert all(v <= 1.0 + 1e-9 for v in speeds), speeds
