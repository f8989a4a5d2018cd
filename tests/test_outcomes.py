"""Outcomes a script and a person can trust: the scenario's goal and ``perch sim``'s exit
status 3, the summary's failure lines, the landing metrics, ``perch fly``'s and
``perch campaign``'s exit 3, the progress bar, the flight-log options."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perch.cli import main as cli_main
from perch.commands.fly import _landing_missed
from perch.flight.onboard import ScheduledCommand
from perch.mission.commands import Hold, Land
from perch.sim.metrics import evaluate_goal, landing_attempts, longest_gap_s
from perch.sim.records import landing_window
from perch.sim.runner import Table, run_scenario
from perch.sim.scenario import Goal, GoalKind, ScenarioError, scenario_from_dict

#: Land sent at once (refused: no estimate yet, resent after 1 s), too late to finish by
#: duration_s: the run ends unlanded.
LATE_LAND = ("name: late-land\nduration_s: 2\nvehicle: {airborne: true, height_m: 1.2}\n"
             "timeline: [{at_s: 0.0, command: {type: set_mode, mode: autonomous}},\n"
             "           {at_s: 0.0, command: land}]\nend: {when: landed}\n")


def _base(**extra: Any) -> dict[str, Any]:
    return {"name": "t", "timeline": [{"at_s": 0.1, "command": "hold"}], **extra}


# --------------------------------------------------------------------------- the goal


def test_goal_defaults_from_the_timeline_and_is_checked() -> None:
    assert scenario_from_dict(_base()).expected_goal == Goal(GoalKind.NONE)
    lands = _base(timeline=[{"at_s": 0.1, "command": "land"}])
    assert scenario_from_dict(lands).expected_goal == Goal(GoalKind.LAND)
    follow = scenario_from_dict(_base(goal={"type": "follow", "max_error_m": 0.3}))
    assert follow.expected_goal == Goal(GoalKind.FOLLOW, 0.3)
    assert scenario_from_dict(_base(goal="follow")).expected_goal.follow_max_error_m == 0.5
    assert scenario_from_dict({**lands, "goal": "none"}).expected_goal.kind is GoalKind.NONE
    for bad, match in (("fly", r"goal: unknown goal 'fly'; known: land, follow, none"),
                       ({"type": "land", "max_error_m": 1}, r"goal \(land\): unknown key"),
                       ({"type": "follow", "max_error_m": -1}, r"goal.max_error_m must be >"),
                       (3, r"goal: expected one of")):
        with pytest.raises(ScenarioError, match=match):
            scenario_from_dict(_base(goal=bad), "x.yaml")


def test_goal_verdicts_say_why() -> None:
    land = Goal(GoalKind.LAND)

    def judge(goal: Goal = land, **kw: Any) -> tuple[bool, str]:
        args: dict[str, Any] = {"landed": True, "landed_on_platform": True,
                                "touchdown_error_m": 0.008, "follow_max_error_m": None,
                                "end_condition_held": True, "duration_s": 60.0, **kw}
        return evaluate_goal(goal, **args)

    assert judge() == (True, "landed on the platform (0.8 cm from the centre)")
    assert judge(landed=False, landed_on_platform=False, touchdown_error_m=None,
                 end_condition_held=False) == (
        False, "did not land (the scenario's end condition did not hold by duration_s = 60 s)")
    assert judge(landed_on_platform=False, touchdown_error_m=0.31) == (
        False, "landed off the platform (0.31 m from the centre)")
    met, why = judge(end_condition_held=False)
    assert not met and "end condition did not hold" in why
    follow = Goal(GoalKind.FOLLOW, 0.3)
    assert judge(follow, landed=False, follow_max_error_m=0.2, end_condition_held=None)[0]
    assert judge(follow, follow_max_error_m=0.4) == (
        False, "follow error reached 0.400 m, over the goal's 0.3 m")
    assert not judge(follow, follow_max_error_m=None)[0]
    assert judge(Goal(GoalKind.NONE), landed=False, end_condition_held=None)[0]
    assert not judge(Goal(GoalKind.NONE), end_condition_held=False)[0]


def test_timeline_marks_read_as_words() -> None:
    scenario = scenario_from_dict(_base(timeline=[
        {"label": "d", "at_s": 0.1, "action": "start_robot"},
        {"label": "e", "when": "robot_done"}, {"label": "h", "when": "landed"},
        {"label": "r", "when": "reached"}, {"at_s": 2.0}]))
    assert [e.describe() for e in scenario.timeline] == [
        "d: robot starts", "e: robot stopped", "h: landed", "r: reached", "at 2 s"]


# --------------------------------------------------------------------------- metrics


def test_landing_attempts_count_land_and_retries_not_regained_losses() -> None:
    events = [("controller", "goto -> land_align: Land: aligning over (0.0, 0.0) at 1.50 m"),
              ("controller", "land_align -> lost_coast: pattern lost"),
              ("controller", "lost_coast -> land_align: pattern regained after 0.3 s"),
              ("controller", "land_final -> land_abort: landing attempt 1 failed (...)"),
              ("controller", "land_abort -> land_align: at the abort height: realigning"),
              ("timeline", "x -> land_align: not the controller's")]
    assert landing_attempts(events) == 2
    assert landing_attempts([]) == 0


def test_landing_window_longest_loss_and_detection_against_the_frames() -> None:
    # frames every 0.1 s from 10 s; blind from 11.0 to 13.4 s (not detected in between)
    t = np.round(np.arange(10.0, 15.0, 0.1), 6)
    detected = ((t < 11.0) | (t > 13.4)).astype(float)
    frames = Table({"t_capture_s": t, "detected": detected})
    fraction, loss = landing_window(10.5, frames, 14.0, now_s=lambda: 20.0)
    inside = (t >= 10.5) & (t <= 14.0)
    assert fraction == pytest.approx(detected[inside].mean())
    assert loss == pytest.approx(13.5 - 10.9)  # last seen 10.9 s, seen again 13.5 s
    # no touchdown: the window runs to the end of the run, the final blind time counts
    blind_end = Table({"t_capture_s": t, "detected": (t < 12.0).astype(float)})
    assert landing_window(10.5, blind_end, None, lambda: 20.0)[1] == pytest.approx(20.0 - 11.9)
    assert landing_window(None, frames, None, lambda: 20.0) == (None, None)
    assert longest_gap_s(np.zeros(0), 1.0, 3.5) == 2.5


# --------------------------------------------------------------------------- perch sim


def test_perch_sim_exits_3_when_the_run_ends_unlanded(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "late.yaml"
    scenario.write_text(LATE_LAND)
    out = tmp_path / "run"
    status = cli_main(["sim", "--scenario", str(scenario), "--out", str(out), "--quiet",
                       "--no-video", "--no-log"])
    captured = capsys.readouterr()
    assert status == 3
    assert "outcome            : did not land" in captured.out
    assert "goal               : land: NOT MET (did not land" in captured.out
    wrong = [line for line in captured.out.splitlines() if line.startswith("    ")]
    assert any("refusal  controller: refused Land" in line for line in wrong), captured.out
    assert any("timeout  world: the scenario's end condition did not hold by duration_s = 2 s"
               in line for line in wrong), captured.out
    assert captured.err.strip().splitlines() == [
        "perch sim: goal not met (land): did not land (the scenario's end condition did not "
        "hold by duration_s = 2 s)"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["goal"] == "land" and metrics["goal_met"] is False
    assert metrics["goal_reason"].startswith("did not land")
    assert metrics["landed"] is False and metrics["end_condition_held"] is False
    assert metrics["landing_attempts"] == 1 and metrics["robot_speed_at_touchdown_m_s"] is None
    # the landing window (from the accepted Land to the end of the run) against frames.csv
    land_t = next(json.loads(line)["t_s"] for line in (out / "events.jsonl").open()
                  if "land: accepted" in line)
    rows = [r for r in csv.DictReader((out / "frames.csv").open())
            if land_t <= float(r["t_capture_s"]) <= metrics["sim_time_s"]]
    seen = [float(r["t_capture_s"]) for r in rows if r["detected"] == "1"]
    assert metrics["landing_detection_fraction"] == pytest.approx(len(seen) / len(rows))
    gaps = np.diff([land_t, *seen, metrics["sim_time_s"]])
    assert metrics["landing_longest_loss_s"] == pytest.approx(gaps.max())


@pytest.mark.parametrize(("argv", "message"), [
    (["--log-image-rate", "fast"], "--log-image-rate must be a number of images a second > 0 "
                                   "or 'all', got 'fast'"),
    (["--log-image-rate", "0"], "--log-image-rate must be"),
    (["--log-jpeg-quality", "101"], "--log-jpeg-quality must be an integer 1..100, got '101'"),
    (["--no-log", "--log-jpeg-quality", "50"], "--log-jpeg-quality: there is no flight log "
                                               "to tune (--no-log)"),
])
def test_perch_sim_log_options_are_checked(argv: list[str], message: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--scenario", "smoke", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and not (tmp_path / "r").exists()


def test_perch_sim_log_options_reach_the_flight_log(monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path) -> None:
    import perch.sim.outputs as outputs
    from perch.logs import FlightLogError

    seen: dict[str, Any] = {}

    def refuse(*args: Any, **kwargs: Any) -> Any:
        seen.update(kwargs)
        raise FlightLogError("stop here")

    monkeypatch.setattr(outputs, "open_flight_log", refuse)
    argv = ["sim", "--scenario", "smoke", "--out", str(tmp_path / "r"), "--quiet"]
    assert cli_main([*argv, "--log-image-rate", "all", "--log-jpeg-quality", "80"]) == 2
    assert seen.pop("worker") is not None  # written by the output worker process
    assert seen == {"image_rate_hz": None, "jpeg_quality": 80}
    assert cli_main([*argv, "--overwrite"]) == 2
    assert seen.pop("worker") is not None
    assert seen == {"image_rate_hz": 3.5, "jpeg_quality": 60}


def test_progress_bar_ends_full_when_the_run_ends_early(monkeypatch: pytest.MonkeyPatch) -> None:
    import tqdm

    bars: list[Any] = []

    class Bar:
        def __init__(self, total: int, **kwargs: Any) -> None:
            self.total, self.n = total, 0
            bars.append(self)

        def update(self, n: int) -> None:
            self.n += n

        def close(self) -> None:
            pass

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    scenario = scenario_from_dict(_base(duration_s=6.0, vehicle={"airborne": True},
                                        timeline=[{"at_s": 0.1, "label": "m"}],
                                        end={"at_s": 1.5}))
    result = run_scenario(scenario, progress=True, render=False)
    assert result.sim_time_s == pytest.approx(1.5, abs=0.05)
    assert result.metrics["end_condition_held"] is True and result.metrics.goal_met
    assert [(b.total, b.n) for b in bars] == [(6, 6)]


def test_metrics_are_typed_and_read_as_the_mapping_they_were() -> None:
    scenario = scenario_from_dict(_base(duration_s=0.5, vehicle={"airborne": True}))
    m = run_scenario(scenario, render=False).metrics
    d = m.to_dict()
    assert list(d)[:3] == ["scenario", "seed", "landed"] and dict(m) == d
    assert m["goal"] == "none" and m.get("landing_attempts") == 0 and m.goal_met
    assert json.loads(json.dumps(d)) == d
    with pytest.raises(AttributeError):
        m.landed = True  # type: ignore[misc]
    changed = m.replace(landed=True, extra={"vehicle": "external"})
    assert changed["landed"] is True and list(changed)[-1] == "vehicle"


# --------------------------------------------------------------------------- fly, campaign


def test_perch_fly_goal_is_the_land_in_its_commands() -> None:
    land = [ScheduledCommand(1.0, Hold()), ScheduledCommand(5.0, Land())]
    assert _landing_missed(land, "landed") == ""
    assert "Land of --commands was sent but the vehicle was not landed" in \
        _landing_missed(land, "hold")
    assert _landing_missed([ScheduledCommand(1.0, Hold())], "hold") == ""
    assert _landing_missed([], "goto") == ""


def test_campaign_min_success(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "late.yaml"
    scenario.write_text(LATE_LAND)
    argv = ["campaign", "--scenario", str(scenario), "--trials", "1", "--workers", "1",
            "--quiet", "--out", str(tmp_path / "c")]
    assert cli_main([*argv, "--min-success", "1.5"]) == 2
    assert "--min-success must be a success rate within 0..1, got 1.5" in capsys.readouterr().err
    assert cli_main([*argv, "--min-success", "0.5"]) == 3
    assert "success rate 0.0 % is below --min-success 50 %" in capsys.readouterr().err
    report = json.loads((tmp_path / "c" / "report.json").read_text())
    assert report["successes"] == 0
    assert cli_main([*argv, "--overwrite", "--min-success", "0"]) == 0
