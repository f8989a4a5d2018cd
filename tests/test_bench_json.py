"""``perch bench --json FILE``: the document's schema on a tiny configuration, and a path
that cannot be written refused before anything is measured."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from perch.cli import main
from perch.evaluation.bench import BENCH_JSON_SCHEMA, BenchConfig, bench_json, run_all

TINY = BenchConfig(throughput_frames=2, throughput_repeats=1, accuracy_views=0, range_frames=0,
                   sim_scenario="smoke", sim_duration_s=0.3,
                   campaign_scenario="smoke", campaign_trials=1, campaign_duration_s=0.3,
                   campaign_workers=(1,))


def _positive(value: object) -> bool:
    return isinstance(value, float) and value > 0


@pytest.mark.slow  # ~8 CPU s: an estimator, two short perch sim processes, one trial
def test_the_bench_json_document_has_every_figure_the_issue_asks_for() -> None:
    printed: list[str] = []
    document = json.loads(json.dumps(bench_json(run_all(echo=printed.append, config=TINY))))
    assert document["schema"] == BENCH_JSON_SCHEMA
    assert document["config"]["throughput_frames"] == 2
    assert set(document["estimator"]) == {"descending", "following"}
    for sequence in document["estimator"].values():
        for key in ("mean_ratio", "p95_ratio", "perch_mean_ms", "perch_p95_ms",
                    "opencv_mean_ms", "opencv_p95_ms"):
            assert _positive(sequence[key]), key
        assert sequence["frames"] == 2 and len(sequence["mean_ratios"]) == 1
    sim = document["simulator"]
    assert sim["scenario"] == "smoke" and sim["sim_time_s"] == pytest.approx(0.3, abs=0.06)
    for outputs in ("with_outputs", "without_outputs"):
        for key in ("wall_s", "cpu_s", "realtime_factor", "cpu_realtime_factor"):
            assert _positive(sim[outputs][key]), (outputs, key)
    (run,) = document["campaign"]["runs"]
    assert run["backend"] == "process" and run["workers"] == 1 and run["trials"] == 1
    assert _positive(run["trials_per_hour"]) and run["failed_trials"] == 0
    assert any("trials per hour" in text for text in printed)


@pytest.mark.parametrize("make, reason", [
    (lambda tmp: tmp, "is a folder, not a file"),
    (lambda tmp: tmp / "missing" / "bench.json", "does not exist"),
])
def test_a_json_path_that_cannot_be_written_is_refused_first(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], make, reason: str) -> None:
    assert main(["bench", "--quick", "--json", str(make(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("perch bench: --json ") and reason in err and "Traceback" not in err
