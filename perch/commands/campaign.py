"""``perch campaign``: many randomized simulator runs of one scenario, and a report.

``perch campaign --trials 200 --workers 2`` flies 200 randomized variants of
``real-land`` (wind up to 5 m/s with gusts, sensor noise, estimator rate and
delay, start offset, robot path when the robot moves) on 2 processes and
writes ``report.json``, ``summary.md``, ``trials.csv``, the touchdown error
histogram and each trial's scenario file (``docs/evaluation.md``); a fleet
scenario (``--scenario fleet-land``) flies fleet trials, each UAV randomized, success
judged for the whole fleet (:func:`perch.evaluation.campaign.fleet_failure_reason`).
``--out`` is
checked before the first trial (an earlier campaign there is refused unless
``--overwrite``: :mod:`perch.commands.outputs`); each finished trial is appended
to ``trials.jsonl`` at once; Ctrl-C or SIGTERM stops the workers and writes the
report of the finished trials, marked partial. Exit status: 0 when the campaign
ran (and its success rate is at least ``--min-success``, if given); 3 when it ran
and its success rate is below ``--min-success`` (for CI); 2 for a bad option,
scenario or output folder; 130 (Ctrl-C) or 143 (SIGTERM) when stopped early, with
the partial report written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from perch.commands.interrupt import exit_status, signal_name, sigterm_as_interrupt
from perch.commands.outputs import OutputError, prepare_output_folder

#: Exit status of a campaign whose success rate is below ``--min-success``.
EXIT_BELOW_MIN_SUCCESS = 3


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "campaign", help="Monte Carlo: many randomized simulator runs and a report",
        description="Fly N randomized trials of a scenario in parallel and report the "
                    "success rate (Wilson 95 % interval), touchdown error percentiles, "
                    "following error, time to land and the worst trials' seeds.",
        epilog="exit status: 0 the campaign ran (success rate >= --min-success, if given); "
               "3 its success rate is below --min-success; 2 bad option, scenario or "
               "output folder; 130/143 stopped by Ctrl-C/SIGTERM (partial report written)")
    p.add_argument("--trials", type=int, default=200, metavar="N", help="trials (default 200)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="worker processes (default: all cores)")
    p.add_argument("--scenario", default="real-land", metavar="NAME|FILE",
                   help="base scenario, a shipped name or a file (default: real-land)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="report folder (default: runs/campaign-<scenario>-<seed>); one that "
                        "already holds a campaign is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the campaign already in the report folder: all of perch's "
                        "files there are removed first (files perch did not write are left)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--method", choices=("board", "paper"), default=None,
                   help="estimator fusion method for every trial (default: the scenario's)")
    p.add_argument("--max-wind", type=float, default=5.0, metavar="M_S",
                   help="highest mean wind speed drawn, m/s (default 5)")
    p.add_argument("--robot-path", choices=("scenario", "random"), default="scenario",
                   help="a moving robot drives the scenario's own path with its speed "
                        "jittered (default), or one random straight line, arc or circle "
                        "per trial; a stopped robot stays stopped either way")
    p.add_argument("--max-error", type=float, default=0.10, metavar="M",
                   help="success: touchdown error below this, m (default 0.10)")
    p.add_argument("--min-success", type=float, default=None, metavar="RATE",
                   help="for CI: exit 3 when the success rate (0..1) is below RATE "
                        "(default: exit 0 whatever the rate)")
    p.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="process pool on this machine (default) or a Ray cluster "
                        "(pip install 'perch[ray]'; RAY_ADDRESS names the cluster)")
    sitl = p.add_argument_group("trials on ArduCopter SITL (docs/evaluation.md)")
    sitl.add_argument("--vehicle", choices=("sim", "external"), default="sim",
                      help="sim: perch's simulated multirotor (default); external: each trial "
                           "on its own ArduCopter SITL started from --sitl-binary")
    sitl.add_argument("--sitl-binary", type=Path, default=None, metavar="PATH",
                      help="--vehicle external: your arducopter SITL binary")
    sitl.add_argument("--sitl-defaults", type=Path, default=None, metavar="FILE",
                      help="its copter.parm (default: Tools/autotest/default_params/"
                           "copter.parm in the binary's ArduPilot tree)")
    sitl.add_argument("--speedup", type=float, default=1.0, metavar="X",
                      help="SITL's --speedup (default 1: real time; faster was unreliable "
                           "on a loaded machine, docs/mavlink.md)")
    sitl.add_argument("--sitl-instance", type=int, default=1, metavar="K",
                      help="worker w runs SITL instance K + w (-I, TCP 5760 + 10 (K + w)); "
                           "default 1 (0 is left to your own SITL)")
    sitl.add_argument("--guidance", choices=("perch", "precland"), default="perch",
                      help="perch lands itself (default) or precland: ArduPilot's precision "
                           "landing on perch's LANDING_TARGET (SITL booted with PLND_*)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _sitl_refusal(args: argparse.Namespace) -> str:
    """Why the SITL options do not go together ("" when they do)."""
    if args.vehicle == "external":
        if args.sitl_binary is None:
            return "--vehicle external needs --sitl-binary PATH (your arducopter SITL)"
        if args.backend != "process":
            return "--vehicle external runs SITL on this machine: --backend process"
        return ""
    given = [flag for flag, value, default in (
        ("--sitl-binary", args.sitl_binary, None), ("--sitl-defaults", args.sitl_defaults, None),
        ("--speedup", args.speedup, 1.0), ("--sitl-instance", args.sitl_instance, 1),
        ("--guidance", args.guidance, "perch")) if value != default]
    return f"{', '.join(given)}: for --vehicle external" if given else ""


def run(args: argparse.Namespace) -> int:
    from perch.evaluation.campaign import (
        REPORT_NAMES,
        CampaignConfig,
        CampaignError,
        Randomization,
        SitlVehicle,
        TrialLog,
        TrialOutcome,
        check_backend,
        load_scenario_data,
        make_trials,
        run_trials,
        write_report,
        write_trial_scenarios,
    )
    from perch.sim.scenario import ScenarioError

    if args.min_success is not None and not 0.0 <= args.min_success <= 1.0:
        print(f"perch campaign: --min-success must be a success rate within 0..1, got "
              f"{args.min_success}", file=sys.stderr)
        return 2
    if refusal := _sitl_refusal(args):
        print(f"perch campaign: {refusal}", file=sys.stderr)
        return 2
    try:
        randomization = Randomization(wind_speed_m_s=(0.0, args.max_wind), method=args.method,
                                      robot_path=args.robot_path)
        sitl = None if args.vehicle != "external" else SitlVehicle(
            str(args.sitl_binary),
            None if args.sitl_defaults is None else str(args.sitl_defaults),
            speedup=args.speedup, first_instance=args.sitl_instance, guidance=args.guidance)
        config = CampaignConfig(scenario=args.scenario, trials=args.trials, seed=args.seed,
                                max_error_m=args.max_error, workers=args.workers,
                                randomization=randomization, sitl=sitl)
        check_backend(args.backend)
        base, _ = load_scenario_data(args.scenario)
        specs = make_trials(base, config)
    except (CampaignError, ScenarioError) as exc:
        print(f"perch campaign: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out if args.out is not None else \
        Path("runs") / f"campaign-{base['name']}-{args.seed}"
    try:  # before the first trial: a campaign must not be lost to its report folder
        prepared = prepare_output_folder(out, REPORT_NAMES, overwrite=args.overwrite)
        write_trial_scenarios(out, specs)
    except OutputError as exc:
        print(f"perch campaign: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"perch campaign: cannot write {exc.filename or out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    if note := prepared.note("perch campaign"):
        print(note, file=sys.stderr)

    workers = args.workers or (1 if args.vehicle == "external" else os.cpu_count() or 1)
    finished: list[TrialOutcome] = []
    interrupted: KeyboardInterrupt | None = None
    t0 = time.perf_counter()
    with sigterm_as_interrupt(), TrialLog(out / "trials.jsonl") as trial_log:
        def on_outcome(outcome: TrialOutcome) -> None:
            trial_log.append(outcome)
            finished.append(outcome)

        try:
            run_trials(specs, config, progress=not args.quiet, backend=args.backend,
                       on_outcome=on_outcome)
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: report what finished
            interrupted = exc
        except (CampaignError, ScenarioError) as exc:
            print(f"perch campaign: {exc}", file=sys.stderr)
            return 2
    wall = time.perf_counter() - t0
    outcomes = sorted(finished, key=lambda o: o.index)
    report = write_report(out, config, specs, outcomes, wall_time_s=wall,
                          workers=None if args.backend == "ray" else workers,
                          interrupted_by=None if interrupted is None
                          else signal_name(interrupted))
    if interrupted is not None:
        print(f"perch campaign: interrupted by {signal_name(interrupted)} after "
              f"{len(outcomes)} of {len(specs)} trials; partial report in {out}/",
              file=sys.stderr)
        if not outcomes:
            return exit_status(interrupted)
    td = report["touchdown_error_m"]
    low, high = report["success_rate_ci95"]

    def cm(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} cm"

    print(f"{report['successes']}/{report['trials']} trials succeeded "
          f"({100 * report['success_rate']:.1f} %, 95 % CI {100 * low:.1f}-{100 * high:.1f} %); "
          f"touchdown error{' (every UAV)' if report.get('fleet') else ''} "
          f"p50 {cm(td['p50'])}, p95 {cm(td['p95'])}, max {cm(td['max'])}; "
          f"{wall:.0f} s on {workers} workers")
    if report.get("fleet"):
        sep = report["min_separation_m"]
        print(f"fleet: all UAVs on their own robot in {report['all_landed_on_own_robot']} "
              f"trials, separation kept in {report['separation_kept']}; minimum separation "
              f"per trial: min {sep['min']} m, p5 {sep['p5']} m, p50 {sep['p50']} m")
    failures = [w for w in report["worst"] if not w["reason"].startswith("success")]
    for w in failures[:5]:
        print(f"  seed {w['seed']}: {w['reason']}")
    print(f"report in {out}/ (replay a trial: {report['replay']})")
    if interrupted is not None:
        return exit_status(interrupted)
    if args.min_success is not None and report["success_rate"] < args.min_success:
        print(f"perch campaign: success rate {100 * report['success_rate']:.1f} % is below "
              f"--min-success {100 * args.min_success:g} %", file=sys.stderr)
        return EXIT_BELOW_MIN_SUCCESS
    return 0
