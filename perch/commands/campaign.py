"""``perch campaign``: many randomized simulator runs of one scenario, and a report.

``perch campaign --trials 200 --workers 2`` flies 200 randomized variants of
``real-land`` (wind up to 5 m/s with gusts, sensor noise, estimator rate and
delay, start offset, robot path when the robot moves) on 2 processes and
writes ``report.json``, ``summary.md``, ``trials.csv``, the touchdown error
histogram and each trial's scenario file (``docs/evaluation.md``). Exit
status: 0 when the campaign ran (whatever its success rate), 2 for a bad
option or scenario.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "campaign", help="Monte Carlo: many randomized simulator runs and a report",
        description="Fly N randomized trials of a scenario in parallel and report the "
                    "success rate (Wilson 95 %% interval), touchdown error percentiles, "
                    "following error, time to land and the worst trials' seeds.")
    p.add_argument("--trials", type=int, default=200, metavar="N", help="trials (default 200)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="worker processes (default: all cores)")
    p.add_argument("--scenario", default="real-land", metavar="NAME|FILE",
                   help="base scenario, a shipped name or a file (default: real-land)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="report folder (default: runs/campaign-<scenario>-<seed>)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--method", choices=("board", "paper"), default=None,
                   help="estimator fusion method for every trial (default: the scenario's)")
    p.add_argument("--max-wind", type=float, default=5.0, metavar="M_S",
                   help="highest mean wind speed drawn, m/s (default 5)")
    p.add_argument("--max-error", type=float, default=0.10, metavar="M",
                   help="success: touchdown error below this, m (default 0.10)")
    p.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="process pool on this machine (default) or a Ray cluster "
                        "(pip install 'perch[ray]'; RAY_ADDRESS names the cluster)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from perch.evaluation.campaign import (
        CampaignConfig,
        CampaignError,
        Randomization,
        load_scenario_data,
        run_campaign,
        write_report,
    )
    from perch.sim.scenario import ScenarioError

    try:
        randomization = Randomization(wind_speed_m_s=(0.0, args.max_wind), method=args.method)
        config = CampaignConfig(scenario=args.scenario, trials=args.trials, seed=args.seed,
                                max_error_m=args.max_error, workers=args.workers,
                                randomization=randomization)
        base, _ = load_scenario_data(args.scenario)
    except (CampaignError, ScenarioError) as exc:
        print(f"perch campaign: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out if args.out is not None else \
        Path("runs") / f"campaign-{base['name']}-{args.seed}"
    import os

    workers = args.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    try:
        specs, outcomes = run_campaign(config, progress=not args.quiet, backend=args.backend,
                                       base=base)
    except (CampaignError, ScenarioError) as exc:
        print(f"perch campaign: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    report = write_report(out, config, specs, outcomes, wall_time_s=wall,
                          workers=None if args.backend == "ray" else workers)
    td = report["touchdown_error_m"]
    low, high = report["success_rate_ci95"]

    def cm(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} cm"

    print(f"{report['successes']}/{report['trials']} trials succeeded "
          f"({100 * report['success_rate']:.1f} %, 95 % CI {100 * low:.1f}-{100 * high:.1f} %); "
          f"touchdown error p50 {cm(td['p50'])}, p95 {cm(td['p95'])}, max {cm(td['max'])}; "
          f"{wall:.0f} s on {workers} workers")
    failures = [w for w in report["worst"] if not w["reason"].startswith("success")]
    for w in failures[:5]:
        print(f"  seed {w['seed']}: {w['reason']}")
    print(f"report in {out}/ (replay a trial: {report['replay']})")
    return 0
