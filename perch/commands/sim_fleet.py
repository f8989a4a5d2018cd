"""``perch sim --scenario fleet-*``: fly a fleet scenario (several UAVs and robots in one
world, :mod:`perch.sim.fleet`) and write its outputs.

``--out DIR`` (default ``runs/NAME-SEED``) gets the fleet's ``metrics.json``
(:func:`perch.sim.fleet.fleet_metrics`) and one folder per UAV with that UAV's
``metrics.json``, ``log.csv``, ``frames.csv``, ``events.jsonl`` and ``figure.png``, as a
single run writes them. The UAVs' cameras and estimators run on as many threads as
there are UAVs and cores (:func:`perch.sim.fleet.run_fleet` ``threads``: the same run
whatever the number). A fleet run writes no camera video and no MCAP flight log (it
says so unless ``--no-video --no-log``); it runs in perch's own simulator only. Exit
status as ``perch sim``: 0 every UAV met its goal, 3 one did not, 2 a bad scenario or
option. ``--ground-station`` flies the fleet in real time instead, every UAV on the fleet
ground station's page (:func:`perch.sim.live_fleet.serve_live_fleet`), until Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from perch.commands.outputs import OutputError, prepare_output_folder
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
    if args.log_image_rate is not None or args.log_jpeg_quality is not None:
        return "a fleet run writes no flight log: the --log-* options do not apply"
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
    if not (args.no_video and args.no_log):
        print("perch sim: a fleet run writes no camera video and no flight log (yet): "
              "only metrics and each UAV's log, frames, events and figure", file=sys.stderr)
    from perch.sim.fleet import run_fleet
    from perch.sim.outputs import OUTPUT_NAMES, run_summary, write_outputs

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
    try:
        result = run_fleet(fleet, seed, progress=not args.quiet, threads=threads)
    except ValueError as exc:  # rates that differ between the UAVs, or do not divide
        print(f"perch sim: {fleet.source}: {exc}", file=sys.stderr)
        return 2
    for name, res in result.results.items():
        write_outputs(res, out_dir / name)
        print(f"{name}: {run_summary(res)}")
    (out_dir / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n",
                                          encoding="utf-8")
    m = result.metrics
    print(f"fleet {fleet.name} (seed {seed}): all landed on their own robot: "
          f"{m['all_landed_on_own_robot']}, min separation {m['min_separation_m']} m, "
          f"time to land all {m['time_to_land_all_s']} s, {m['realtime_factor']}x real time")
    print(f"outputs in {out_dir}/: metrics.json and "
          f"{', '.join(mb.name + '/' for mb in fleet.members)}")
    if not m["goal_met"]:
        failed = [f"{n} ({r.metrics.goal_reason})" for n, r in result.results.items()
                  if not r.metrics.goal_met]
        print(f"perch sim: goal not met: {'; '.join(failed)}", file=sys.stderr)
        return EXIT_GOAL_NOT_MET
    return 0
