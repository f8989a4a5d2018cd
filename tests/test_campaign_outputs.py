"""``perch campaign`` keeps what finished: --out checked before the first trial, each trial
appended to trials.jsonl, a partial report on Ctrl-C or SIGTERM with the workers stopped;
its report's one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from perch.cli import main as cli_main
from perch.evaluation.campaign import (
    CampaignConfig,
    TrialOutcome,
    TrialSpec,
    run_trial,
    write_report,
)

HOVER = ("name: hover\nduration_s: 3\nvehicle: {airborne: true, height_m: 1.0}\n"
         "timeline: [{at_s: 0.1, command: hold}]\n")
# Two workers: when the first trial's line appears, two trials run and three have not started,
# so the signal always lands in an unfinished campaign however slow the machine is.
TRIALS = 6


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize(("signum", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_stopped_campaign_writes_a_partial_report_and_stops_its_workers(
        tmp_path: Path, signum: int, status: int) -> None:
    scenario = tmp_path / "hover.yaml"
    scenario.write_text(HOVER)
    out = tmp_path / "camp"
    proc = subprocess.Popen(
        [sys.executable, "-m", "perch", "campaign", "--scenario", str(scenario), "--trials",
         str(TRIALS), "--workers", "2", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 180.0
        jsonl = out / "trials.jsonl"
        while not (jsonl.exists() and jsonl.read_text().count("\n") >= 1):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        workers = _children(proc.pid)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:  # the test failed early: take the pool down with it
            workers = workers or _children(proc.pid)
            proc.kill()
            proc.wait()
            for pid in workers:
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
    # the pool's workers get SIGTERM on the way out; under load they may take a moment to go
    deadline = time.monotonic() + 20.0
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    orphans = [pid for pid in workers if _alive(pid)]
    for pid in orphans:
        os.kill(pid, signal.SIGKILL)
    assert proc.returncode == status, err
    assert workers and not orphans  # the pool's workers were terminated, not left running
    name = signal.Signals(signum).name
    assert f"interrupted by {name} after" in err
    report = json.loads((out / "report.json").read_text())
    lines = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert report["partial"] is True and report["interrupted_by"] == name
    assert report["trials_planned"] == TRIALS and 1 <= report["trials"] < TRIALS
    assert report["trials"] == len(lines)
    assert {line["seed"] for line in lines} <= {w["seed"] for w in report["worst"]}
    summary = (out / "summary.md").read_text()
    assert f"Partial: interrupted by {name} after {report['trials']} of {TRIALS} trials" in summary
    assert len(list((out / "scenarios").glob("seed-*.yaml"))) == TRIALS


def test_out_is_checked_before_the_first_trial(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    import perch.evaluation.campaign as campaign

    def no_trial(spec: TrialSpec) -> TrialOutcome:
        raise AssertionError("a trial was flown before --out was checked")

    monkeypatch.setattr(campaign, "run_trial", no_trial)
    afile = tmp_path / "report"
    afile.write_text("mine")
    argv = ["campaign", "--scenario", "smoke", "--trials", "20", "--workers", "1", "--quiet"]
    assert cli_main([*argv, "--out", str(afile)]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and len(err.strip().splitlines()) == 1
    assert afile.read_text() == "mine"
    assert cli_main([*argv, "--out", str(afile / "sub")]) == 2
    assert "cannot create the folder" in capsys.readouterr().err


def test_an_earlier_campaign_is_refused_then_replaced_whole(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "short.yaml"
    scenario.write_text(HOVER.replace("duration_s: 3", "duration_s: 0.3"))
    out = tmp_path / "camp"
    (out / "scenarios").mkdir(parents=True)
    (out / "report.json").write_text("{}")
    (out / "scenarios" / "seed-1.yaml").write_text("old")
    (out / "notes.md").write_text("mine")
    argv = ["campaign", "--scenario", str(scenario), "--trials", "1", "--workers", "1",
            "--out", str(out), "--quiet"]
    assert cli_main(argv) == 2
    assert "already holds perch's outputs" in capsys.readouterr().err
    assert (out / "scenarios" / "seed-1.yaml").exists()
    assert cli_main([*argv, "--overwrite"]) == 0
    names = sorted(p.name for p in (out / "scenarios").iterdir())
    assert names == [f"seed-{json.loads((out / 'report.json').read_text())['worst'][0]['seed']}"
                     ".yaml"]  # the earlier campaign's seed-1.yaml is gone
    assert (out / "notes.md").read_text() == "mine"
    assert json.loads((out / "report.json").read_text())["partial"] is False
    assert len((out / "trials.jsonl").read_text().splitlines()) == 1


def test_a_multi_line_trial_error_is_one_line_in_the_report(tmp_path: Path) -> None:
    import cv2

    # OpenCV's exception type is named "error": say cv2.error, not "error: error:".
    spec = TrialSpec(0, 7, {"name": "x", "duration_s": 1.0, "seed": 7,
                            "estimator": {"rate_hz": "fast"}})
    crashed = run_trial(spec)
    assert crashed.error is not None and "\n" not in crashed.error
    try:
        cv2.resize(None, (1, 1))  # type: ignore[call-overload]
    except cv2.error as exc:
        from perch.evaluation.campaign import _error_text

        text = _error_text(exc)
    assert text.startswith("cv2.error: ") and "\n" not in text
    outcome = TrialOutcome(0, 7, {}, "RuntimeError: first line\nsecond | line")
    write_report(tmp_path, CampaignConfig(trials=1), [spec], [outcome])
    rows = [line for line in (tmp_path / "summary.md").read_text().splitlines()
            if line.startswith("| 7 |")]
    assert rows == ["| 7 | 0 | error: RuntimeError: first line second \\| line |"]


def _slow_unless_first(spec: Any) -> Any:
    """A trial runner for the pool: trial 0 at once, the others take a minute."""
    from perch.evaluation.campaign import TrialOutcome

    if spec.index != 0:
        time.sleep(60.0)
    return TrialOutcome(spec.index, spec.seed, {})


def test_an_interrupted_pool_terminates_workers_in_the_middle_of_long_trials() -> None:
    # Python 3.11's shutdown() forgets the pool's processes: they were never terminated,
    # and a campaign of minute-long trials (SITL) hung after Ctrl-C until they ended.
    from perch.evaluation.campaign import TrialSpec, _run_pool

    def stop(_outcome: Any) -> None:
        raise KeyboardInterrupt

    specs = [TrialSpec(i, i, {}) for i in range(3)]
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        _run_pool(specs, 3, False, _slow_unless_first, stop)
    assert time.monotonic() - t0 < 20.0
    import multiprocessing

    alive = multiprocessing.active_children()  # joins the dead ones
    for process in alive:
        process.kill()
    assert alive == []  # terminated, not left sleeping (the interpreter would wait at exit)


def test_pool_workers_are_never_plain_forks_of_the_campaign() -> None:
    # A plain fork of a process whose OpenCV thread pool has run can deadlock in the
    # worker's first OpenCV call (seen: test_campaign_sitl after the precland tests, the
    # worker stuck in cv2.setNumThreads for 12 minutes). forkserver/spawn start clean.
    from perch.evaluation.campaign import _pool_context

    assert _pool_context().get_start_method() in ("forkserver", "spawn")
