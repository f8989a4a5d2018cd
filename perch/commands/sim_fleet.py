"""``perch sim --scenario fleet-*``: fly a fleet scenario (several UAVs and robots in one
world, :mod:`perch.sim.fleet`) and write its outputs.

``--out DIR`` (default ``runs/NAME-SEED``) gets the fleet's ``metrics.json``
(:func:`perch.sim.fleet.fleet_metrics`) and one folder per UAV with that UAV's
``metrics.json``, ``log.csv``, ``frames.csv``, ``events.jsonl``, ``figure.png``,
``camera.mp4`` (its camera) and ``log.mcap`` (its MCAP flight log, its own pattern in
the metadata: ``perch replay`` reruns its estimator), as a single run writes them
(``--no-video``, ``--no-log``, ``--log-image-rate``, ``--log-jpeg-quality`` as for one
UAV). The videos, the logs and the figures are written by one output worker process
for the fleet (:class:`perch.sim.output_worker.OutputWorker`, each UAV's files under its
name: ``docs/fleet.md``). The UAVs' cameras and estimators run on as many threads as
there are UAVs and cores (:func:`perch.sim.fleet.run_fleet` ``threads``: the same run
whatever the number); it runs in perch's own simulator only. Exit status as ``perch
sim``: 0 every UAV met its goal, 3 one did not, 2 a bad scenario or option or an output
file that could not be written whole (one line each, naming the file), 130 / 143 Ctrl-C
/ SIGTERM (every video and log finished up to there, no metrics). ``--ground-station``
flies the fleet in real time instead, every UAV on the fleet ground station's page
(:func:`perch.sim.live_fleet.serve_live_fleet`), until Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from contextlib import ExitStack
from pathlib import Path

from perch.commands.interrupt import exit_status, signal_name, sigterm_as_interrupt
from perch.commands.outputs import OutputError, prepare_output_folder
from perch.commands.sim import _log_options
from perch.sim.fleet_scenario import load_fleet_scenario
from perch.sim.scenario import ScenarioError

EXIT_GOAL_NOT_MET = 3  # as perch.commands.sim


def _refusal(args: argparse.Namespace) -> str:
    """Why these options cannot fly a fleet ("" if they can)."""
    if args.ground_station and (args.out is not None or args.overwrite):
        return ("--ground-station writes no output folder; --out and --overwrite are for "
                "batch runs")
    if args.ground_station and not (0 < args.speedup < float("inf")):
        return f"--speedup must be > 0, got {args.speedup}"
    if args.autopilot != "sim" or args.vehicle != "sim":
        return ("a fleet scenario flies perch's own simulated vehicles; --autopilot and "
                "--vehicle are for one vehicle")
    return ""


def run_fleet_command(args: argparse.Namespace) -> int:
    try:
        fleet = load_fleet_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    refusal = _refusal(args)
    if refusal:
        print(f"perch sim: {fleet.name}: {refusal}", file=sys.stderr)
        return 2
    if args.seed is not None and args.seed < 0:
        print(f"perch sim: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    if args.ground_station:  # real time, every UAV on the fleet page
        from perch.sim.live_fleet import serve_live_fleet

        return serve_live_fleet(fleet, args.seed, host=args.host, port=args.port,
                                speedup=args.speedup)
    try:
        log_image_rate_hz, log_jpeg_quality = _log_options(args)
    except ValueError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    from perch.sim.fleet import run_fleet
    from perch.sim.fleet_outputs import FleetOutputs, OutputSetupError
    from perch.sim.outputs import OUTPUT_NAMES, run_summary

    seed = fleet.seed if args.seed is None else args.seed
    out_dir: Path = args.out if args.out is not None else Path("runs") / f"{fleet.name}-{seed}"
    names = ["metrics.json", *(f"{m.name}/{n}" for m in fleet.members for n in OUTPUT_NAMES)]
    try:
        prepared = prepare_output_folder(out_dir, names, overwrite=args.overwrite)
    except OutputError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    if note := prepared.note("perch sim"):
        print(note, file=sys.stderr)
    threads = min(len(fleet.members), os.cpu_count() or 1)  # the cameras at once
    with ExitStack() as stack:
        try:
            outputs = FleetOutputs.open(stack, fleet, seed, out_dir, video=not args.no_video,
                                        log=not args.no_log, log_image_rate_hz=log_image_rate_hz,
                                        log_jpeg_quality=log_jpeg_quality)
        except OutputSetupError as exc:
            print(f"perch sim: {exc}", file=sys.stderr)
            return 2
        interrupted: KeyboardInterrupt | None = None
        result = None
        with sigterm_as_interrupt():  # SIGTERM finishes the logs and the videos, as Ctrl-C
            try:
                result = run_fleet(fleet, seed, progress=not args.quiet, threads=threads,
                                   on_frame=outputs.on_frame, recorders=outputs.recorders)
            except ValueError as exc:  # rates that differ between the UAVs, or do not divide
                print(f"perch sim: {fleet.source}: {exc}", file=sys.stderr)
                return 2
            except KeyboardInterrupt as exc:
                interrupted = exc
                outputs.interrupted(signal_name(exc))
            finally:
                outputs.begin_close(result)  # None: interrupted, or refused
        if interrupted is not None:
            failures = outputs.finish()
            for failure in failures:
                print(f"perch sim: {failure}", file=sys.stderr)
            print(f"perch sim: interrupted by {signal_name(interrupted)}; in {out_dir}/: "
                  f"each UAV's {outputs.kept_text() or 'nothing'} finished up to there, "
                  f"no metrics", file=sys.stderr)
            return exit_status(interrupted)
        assert result is not None  # not interrupted, not refused: the run returned
        with sigterm_as_interrupt():
            try:
                for name, res in result.results.items():
                    outputs.write_tables(name, res)
                failures = outputs.finish()
            except KeyboardInterrupt as exc:  # the workers finish what they were sent
                print(f"perch sim: interrupted by {signal_name(exc)} while writing the "
                      f"outputs in {out_dir}/ (the flight had ended): tables, figures and "
                      f"videos may be incomplete, no metrics.json", file=sys.stderr)
                return exit_status(exc)
    for name, res in result.results.items():
        print(f"{name}: {run_summary(res)}")
    (out_dir / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n",
                                          encoding="utf-8")
    m = result.metrics
    print(f"fleet {fleet.name} (seed {seed}): all landed on their own robot: "
          f"{m['all_landed_on_own_robot']}, min separation {m['min_separation_m']} m, "
          f"time to land all {m['time_to_land_all_s']} s, {m['realtime_factor']}x real time")
    print(f"outputs in {out_dir}/: metrics.json and "
          f"{', '.join(mb.name + '/' for mb in fleet.members)} (each: "
          f"{', '.join(outputs.files_of(fleet.members[0].name))})")
    if failures:  # one line each, naming the file and the reason
        for failure in failures:
            print(f"perch sim: {failure}", file=sys.stderr)
        return 2
    if not m["goal_met"]:
        failed = [f"{n} ({r.metrics.goal_reason})" for n, r in result.results.items()
                  if not r.metrics.goal_met]
        print(f"perch sim: goal not met: {'; '.join(failed)}", file=sys.stderr)
        return EXIT_GOAL_NOT_MET
    return 0
