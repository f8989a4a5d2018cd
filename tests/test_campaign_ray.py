"""``perch campaign --backend ray``: the same trials on a Ray cluster give the process
backend's outcomes (docs/evaluation.md, "Scaling"). Skipped, saying why, without Ray
(``pip install 'perch[ray]'``). The cluster is ``RAY_ADDRESS``'s, else the newest one
``ray start`` started here, else a local one Ray starts for the test."""

from __future__ import annotations

import signal
from typing import Any

import pytest

from perch.evaluation.campaign import (
    CampaignConfig,
    TrialOutcome,
    aggregate,
    load_scenario_data,
    run_campaign,
)

ray = pytest.importorskip(
    "ray", reason="Ray is not installed: pip install 'perch[ray]' runs the 3-trial campaign "
                  "on a local Ray cluster")

#: Metrics that time the run (wall clock), not its outcome.
TIMING = ("wall_time_s", "setup_time_s", "realtime_factor")


def _outcome(o: TrialOutcome) -> tuple[Any, ...]:
    metrics = {k: v for k, v in o.metrics.items() if k not in TIMING}
    return o.index, o.seed, metrics, o.error, o.parameters


def _report(outcomes: list[TrialOutcome]) -> dict[str, Any]:
    return {k: v for k, v in aggregate(outcomes).items() if k not in TIMING}


@pytest.mark.slow  # a Ray cluster's start, then 3 short trials
def test_a_campaign_on_ray_gives_the_process_backends_outcomes() -> None:
    data, _ = load_scenario_data("smoke")
    base = dict(data, duration_s=2.0)
    config = CampaignConfig(scenario="smoke", trials=3, seed=11, workers=1)
    _, on_processes = run_campaign(config, base=base)

    def campaign_handler(signum: int, frame: object) -> None:  # perch campaign's, in effect
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, campaign_handler)
    try:
        _, on_ray = run_campaign(config, base=base, backend="ray")
        # ray.init replaces the driver's SIGTERM handler; the campaign's must survive it
        # (it writes the partial report).
        assert signal.getsignal(signal.SIGTERM) is campaign_handler
    finally:
        signal.signal(signal.SIGTERM, before)
    assert [o.error for o in on_ray] == [None, None, None]
    assert [_outcome(o) for o in on_ray] == [_outcome(o) for o in on_processes]
    assert _report(on_ray) == _report(on_processes)
    assert not ray.is_initialized()  # the campaign disconnected from the cluster
