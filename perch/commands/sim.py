"""``perch sim``: fly a scenario in the closed-loop simulator and write its outputs.

``perch sim`` flies the paper's experiment (section 5.3); ``--list`` names the
shipped scenarios; ``--scenario FILE`` flies a scenario file. Outputs go to
``runs/<scenario>-<seed>/`` unless ``--out`` says otherwise (files:
``docs/simulator.md``); ``--ground-station`` flies it in real time from the web
ground station instead (``docs/groundstation.md``); ``--vehicle external --connect URL``
lets an external MAVLink vehicle (ArduPilot SITL) fly it while perch simulates the robot
and the camera (``docs/mavlink.md``, :mod:`perch.sim.external`). Exit status
(:data:`EXIT_STATUS`): 0 the run met the scenario's goal (``goal:``, by default from the
timeline: a Land command means landed on the platform; :mod:`perch.sim.metrics`); 3 it
completed but did not (it did not land, landed off the platform, followed outside the
bound, or the end condition did not hold by ``duration_s``: the summary and
``metrics.json``'s ``goal_reason`` say why); 2 a bad scenario or option, an output
folder that already holds a run without ``--overwrite`` (:mod:`perch.commands.outputs`),
or an output that could not be written whole (the camera video, the flight log or the
figure: one line each naming the file and the reason; the other files are written);
130 or 143 Ctrl-C or SIGTERM stopped the run (its log and video are finished,
``interrupted.json`` says so). The video, the log and the figure are written by a
worker process beside the run (:mod:`perch.sim.output_worker`).
"""

from __future__ import annotations

import argparse
import math
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from perch.commands.interrupt import exit_status, signal_name, sigterm_as_interrupt
from perch.commands.outputs import OutputError, prepare_output_folder
from perch.sim.fleet_scenario import is_fleet_scenario
from perch.sim.scenario import ScenarioError, format_scenario_list, load_scenario

__all__ = ["EXIT_GOAL_NOT_MET", "EXIT_STATUS", "register", "run"]

#: Exit status of a run that completed without meeting its scenario's goal.
EXIT_GOAL_NOT_MET = 3
#: Every exit status of ``perch sim`` (the ``--help`` epilog).
EXIT_STATUS = ("exit status: 0 the run met the scenario's goal (goal: land, follow or none; "
               "default from the timeline: a Land command means landed on the platform); "
               "3 it completed without meeting it (did not land, landed off the platform, "
               "followed outside the bound, or the end condition did not hold by "
               "duration_s; the reason is printed and in metrics.json); 2 bad scenario, "
               "option or output folder, or an output (video, log, figure) not written "
               "whole; 130/143 stopped by Ctrl-C/SIGTERM")
#: The flight log's defaults: camera images kept per second, their JPEG quality.
LOG_IMAGE_RATE_HZ = 3.5
LOG_JPEG_QUALITY = 60


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim", help="fly a scenario in the closed-loop simulator (the paper's by default)",
        description="Fly a scenario in perch's closed-loop simulator: the real estimator, "
                    "set-point generator and high-level controller fly a simulated "
                    "multirotor over a simulated ground robot from rendered camera images.",
        epilog=EXIT_STATUS)
    p.add_argument("--scenario", default="paper", metavar="NAME|FILE",
                   help="a shipped scenario name (see --list) or a .yaml/.toml file "
                        "(default: paper)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="random seed (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: runs/<scenario>-<seed>); one that already "
                        "holds a run is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run already in the output folder: all of perch's files "
                        "there are removed first (files perch did not write are left)")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    p.add_argument("--no-video", action="store_true", help="do not write the camera video")
    p.add_argument("--no-log", action="store_true",
                   help="do not write the MCAP flight log (log.mcap)")
    p.add_argument("--log-image-rate", default=None, metavar="HZ|all",
                   help=f"camera images a second kept in log.mcap, or 'all' (every frame the "
                        f"estimator consumed; default {LOG_IMAGE_RATE_HZ:g}); estimates, "
                        f"attitude and truth are kept for every frame")
    p.add_argument("--log-jpeg-quality", default=None, metavar="Q",
                   help=f"JPEG quality of the logged images, 1..100 (default "
                        f"{LOG_JPEG_QUALITY})")
    p.add_argument("--autopilot", choices=("sim", "mavlink"), default="sim",
                   help="sim: the simulator's own adapter (default, deterministic); mavlink: "
                        "the simulated multirotor behind an ArduCopter-like MAVLink endpoint, "
                        "flown by perch's MAVLink adapter over UDP on loopback "
                        "(docs/mavlink.md)")
    p.add_argument("--vehicle", choices=("sim", "external"), default="sim",
                   help="sim: perch's simulated multirotor (default); external: the vehicle on "
                        "--connect (ArduPilot SITL) flies, perch simulates the robot and "
                        "renders the camera from its reported pose (docs/mavlink.md)")
    p.add_argument("--connect", default=None, metavar="URL",
                   help="--vehicle external: its MAVLink connection (SITL: tcp:127.0.0.1:5760)")
    p.add_argument("--guidance", choices=("perch", "precland"), default="perch",
                   help="--vehicle external: perch lands with its own set-points (default), or "
                        "precland: perch sends LANDING_TARGET and commands LAND, the "
                        "autopilot lands itself (needs PLND_ENABLED=1, PLND_TYPE=1 at boot)")
    p.add_argument("--external-wind", choices=("sitl", "off"), default="sitl",
                   help="--vehicle external: set the scenario's wind on an ArduPilot SITL "
                        "(SIM_WIND_*, default), or off: the vehicle flies in its own wind")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    gs = p.add_argument_group("ground station (docs/groundstation.md)")
    gs.add_argument("--ground-station", action="store_true",
                    help="fly in real time, directed from the web ground station, until Ctrl-C "
                         "(no output folder); --scenario empty: an empty world")
    gs.add_argument("--host", default="127.0.0.1",
                    help="address the ground station listens on (default: 127.0.0.1)")
    gs.add_argument("--port", type="port", default=8765, help="its port (default: 8765)")
    gs.add_argument("--speedup", type=float, default=1.0, metavar="X",
                    help="simulated seconds per wall second (default: 1, real time)")
    p.set_defaults(func=run)


def _log_options(args: argparse.Namespace) -> tuple[float | None, int]:
    """(images a second kept in the log, None: all; JPEG quality) from the options.
    Raises ValueError naming the option and the value."""
    given = [name for name, value in (("--log-image-rate", args.log_image_rate),
                                      ("--log-jpeg-quality", args.log_jpeg_quality))
             if value is not None]
    if args.no_log and given:
        raise ValueError(f"{' and '.join(given)}: there is no flight log to tune (--no-log)")
    rate: float | None = LOG_IMAGE_RATE_HZ
    if args.log_image_rate is not None:
        text = args.log_image_rate.strip()
        if text == "all":
            rate = None
        else:
            try:
                rate = float(text)
            except ValueError:
                rate = math.nan
            if not (rate > 0 and math.isfinite(rate)):
                raise ValueError(f"--log-image-rate must be a number of images a second > 0 "
                                 f"or 'all', got {args.log_image_rate!r}")
    quality = LOG_JPEG_QUALITY
    if args.log_jpeg_quality is not None:
        try:
            quality = int(args.log_jpeg_quality, 10)
        except ValueError:
            quality = 0
        if not 1 <= quality <= 100:
            raise ValueError(f"--log-jpeg-quality must be an integer 1..100, got "
                             f"{args.log_jpeg_quality!r}")
    return rate, quality


def _vehicle_refusal(args: argparse.Namespace) -> str:
    """Why ``--vehicle``/``--connect`` cannot go with the other options ("" if they can)."""
    if args.vehicle != "external":
        if args.connect is not None:
            return "--connect is for --vehicle external"
        if args.guidance != "perch":
            return ("--guidance precland is for --vehicle external (an ArduPilot that lands "
                    "itself); perch's simulated vehicle has no precision landing")
        if args.external_wind != "sitl":
            return "--external-wind is for --vehicle external"
        return ""
    if not args.connect:
        return "--vehicle external needs --connect URL (ArduPilot SITL: tcp:127.0.0.1:5760)"
    if args.ground_station:
        return "--vehicle external runs a scenario in batch; --ground-station flies perch's " \
               "own simulated vehicle"
    if args.autopilot != "sim":
        return "--vehicle external is always flown over MAVLink; --autopilot is for perch's " \
               "own simulated vehicle"
    return ""


def run(args: argparse.Namespace) -> int:
    if args.list:
        print(format_scenario_list())
        return 0
    if is_fleet_scenario(args.scenario):  # several UAVs and robots: perch.sim.fleet
        from perch.commands.sim_fleet import run_fleet_command

        return run_fleet_command(args)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    if args.seed is not None and args.seed < 0:
        print(f"perch sim: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    if args.ground_station and args.autopilot != "sim":
        print("perch sim: --ground-station flies with the simulator's own adapter; "
              "--autopilot mavlink is for batch runs", file=sys.stderr)
        return 2
    refusal = _vehicle_refusal(args)
    if refusal:
        print(f"perch sim: {refusal}", file=sys.stderr)
        return 2
    try:
        log_image_rate_hz, log_jpeg_quality = _log_options(args)
    except ValueError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    if args.ground_station and (args.out is not None or args.overwrite
                                or args.log_image_rate is not None
                                or args.log_jpeg_quality is not None):
        print("perch sim: --ground-station writes no output folder; --out, --overwrite and "
              "the --log-* options are for batch runs", file=sys.stderr)
        return 2
    if args.ground_station:
        if not (args.speedup > 0 and args.speedup < float("inf")):
            print(f"perch sim: --speedup must be > 0, got {args.speedup}", file=sys.stderr)
            return 2
        from perch.sim.live import serve_live

        return serve_live(scenario, args.seed, host=args.host, port=args.port,
                          speedup=args.speedup)
    # Imported here: the runner pulls in OpenCV, SciPy and the controller.
    from perch.autopilot.base import AutopilotError
    from perch.camera import CameraModel
    from perch.logs import FlightLogError
    from perch.pattern import PAPER_PATTERN
    from perch.sim.output_worker import OutputWorker, OutputWorkerError
    from perch.sim.outputs import (
        OUTPUT_NAMES,
        open_flight_log,
        run_summary,
        video_end_s,
        write_interrupted,
        write_outputs,
    )
    from perch.sim.runner import FrameRecord, run_scenario
    from perch.sim.video import VideoError

    seed = scenario.seed if args.seed is None else args.seed
    out_dir: Path = args.out if args.out is not None else Path("runs") / f"{scenario.name}-{seed}"
    try:
        prepared = prepare_output_folder(out_dir, OUTPUT_NAMES, overwrite=args.overwrite)
    except OutputError as exc:
        print(f"perch sim: {exc}", file=sys.stderr)
        return 2
    if note := prepared.note("perch sim"):
        print(note, file=sys.stderr)
    camera = CameraModel.paper_default()
    log_path = None if args.no_log else out_dir / "log.mcap"
    with ExitStack() as stack:
        # The video and the log, and then the figure, are written by a worker process
        # beside the run (perch.sim.output_worker): the same files, the run does not wait
        # for them. Without either, the figure alone is drawn here: a worker's start
        # (its imports) would cost more CPU time than it saves wall time.
        worker: OutputWorker | None = None
        if not (args.no_video and args.no_log):
            try:
                worker = stack.enter_context(OutputWorker())
            except OutputWorkerError as exc:
                print(f"perch sim: {exc}", file=sys.stderr)
                return 2
        figure = None if worker is None else worker.figure(out_dir / "figure.png")
        try:
            recorder = None if log_path is None else open_flight_log(
                log_path, camera, PAPER_PATTERN, {"scenario": scenario.name, "seed": str(seed)},
                jpeg_quality=log_jpeg_quality, image_rate_hz=log_image_rate_hz, worker=worker)
        except FlightLogError as exc:
            print(f"perch sim: {exc}", file=sys.stderr)
            return 2
        video = None if args.no_video or worker is None else \
            worker.camera_video(out_dir / "camera.mp4")
        last_frame_t_s: list[float] = []  # the newest frame's capture time, for an interruption

        def on_frame(record: FrameRecord) -> None:
            last_frame_t_s[:] = [record.t_capture_s]
            if video is not None:
                video(record)

        interrupted: KeyboardInterrupt | None = None
        end_s: float | None = None  # the flight's last simulated time: the video lasts until it
        with sigterm_as_interrupt():  # SIGTERM finishes the log and the video, as Ctrl-C does
            try:
                if args.vehicle == "external":
                    from perch.sim.external import run_external

                    result = run_external(scenario, args.connect, seed, progress=not args.quiet,
                                          on_frame=on_frame, camera=camera, recorder=recorder,
                                          guidance=args.guidance,
                                          wind=args.external_wind == "sitl",
                                          on_progress=lambda text: print(f"perch sim: {text}",
                                                                         file=sys.stderr,
                                                                         flush=True))
                else:
                    result = run_scenario(scenario, seed, progress=not args.quiet,
                                          on_frame=on_frame, camera=camera, recorder=recorder,
                                          autopilot=args.autopilot)
                end_s = video_end_s(result.log, last_frame_t_s[0] if last_frame_t_s else None)
            except (ValueError, AutopilotError) as exc:  # a rate that does not divide the
                print(f"perch sim: {scenario.source}: {exc}", file=sys.stderr)  # physics
                return 2  # rate; a dead link; the video that failed
            except KeyboardInterrupt as exc:
                interrupted = exc
                if recorder is not None:
                    recorder.event(last_frame_t_s[0] if last_frame_t_s else 0.0, "perch",
                                   f"interrupted by {signal_name(exc)}: the run did not end")
            finally:
                # The worker finishes both files while this process writes the tables
                # and the figure; they are waited for below.
                if video is not None:
                    video.begin_close(end_s)
                begin_close = getattr(recorder.writer if recorder is not None else None,
                                      "begin_close", None)  # the worker's log writer has it
                if begin_close is not None:
                    begin_close()

        failures: list[str] = []

        def finish_outputs() -> Path | None:
            """Wait for the video and the log; the video's path (None: no frame)."""
            video_path = None
            if video is not None:
                try:
                    video_path = video.close(end_s)
                except VideoError as exc:
                    failures.append(f"the camera video is incomplete: {exc}")
            if recorder is not None:
                recorder.close()
                if recorder.failed:
                    failures.append(f"the flight log is incomplete: {recorder.failed}")
            return video_path

        if interrupted is not None:
            video_path = finish_outputs()
            kept = {name: path for name, path in (("flight_log", log_path),
                                                  ("video", video_path))
                    if path is not None and not any(path.name in f for f in failures)}
            t_s = last_frame_t_s[0] if last_frame_t_s else None
            write_interrupted(out_dir, signal_name(interrupted), t_s, kept)
            at = "" if t_s is None else f" at t = {t_s:.2f} s"
            for failure in failures:
                print(f"perch sim: {failure}", file=sys.stderr)
            print(f"perch sim: interrupted by {signal_name(interrupted)}{at}; in {out_dir}/: "
                  f"{', '.join(sorted(p.name for p in kept.values())) or 'nothing'} finished "
                  f"up to there, interrupted.json, no metrics", file=sys.stderr)
            return exit_status(interrupted)
        if figure is not None:  # drawn by the worker while the tables are written here
            figure.begin_draw(result)
        files = write_outputs(result, out_dir, figure=figure is None)
        if figure is not None:
            try:
                files["figure"] = figure.wait()
            except RuntimeError as exc:
                failures.append(f"the figure was not drawn: {exc}")
        video_path = finish_outputs()
    if video_path is not None:
        files["video"] = video_path
    if log_path is not None:
        files["flight_log"] = log_path
    print(run_summary(result))
    print(f"outputs in {out_dir}/: {', '.join(sorted(p.name for p in files.values()))}")
    if failures:  # one line each, naming the file and the reason
        for failure in failures:
            print(f"perch sim: {failure}", file=sys.stderr)
        return 2
    if not result.metrics.goal_met:
        print(f"perch sim: goal not met ({result.metrics.goal}): "
              f"{result.metrics.goal_reason}", file=sys.stderr)
        return EXIT_GOAL_NOT_MET
    return 0
