"""Where a ``perch sim`` run's CPU time goes: physics, rendering, estimator, controller,
logging, video, setup, writing the outputs, other.

Run: ``python benchmarks/profile_sim.py [--scenario paper] [--seed 0] [--no-video --no-log]``.
The ``perch sim`` command runs in this process under :mod:`cProfile` with a CPU-time
timer (``time.process_time``: the whole process's user + sys, so that a loaded machine
does not inflate the figures); each part is the cumulative time of the functions that
are that part (:data:`PARTS`), and "other" is the rest (the loop itself, sensors,
bookkeeping, imports). The frames are drawn at the capture, on the main thread (``perch
sim`` draws them on a thread beside the loop, ``render_ahead``: the same CPU work, which
a process-wide CPU timer would count in whatever the main thread runs meanwhile;
``--render-ahead`` profiles that anyway). Profiling slows Python code more than OpenCV's
and x264's C code: the shares are the profile's; the real-time factors to quote come from
``perch bench`` (:func:`perch.evaluation.bench.measure_sim_factor`). The video, the
flight log and the figure are written by the output worker, another process
(:mod:`perch.sim.output_worker`) that this profile does not see: here "video" and
"logging" are what the run's own process spends handing them over; the worker's CPU
time is the difference of whole runs with and without them, and the main thread's CPU
time is the critical path (``benchmarks/sim_factor.py``). (Before the worker, the flight
log was written on a background thread and x264 encoded on its own threads, whose CPU
time landed on whatever the main thread ran.)
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

#: part -> (file suffix, function name) whose cumulative CPU time is the part's. Listed
#: from the innermost out: a part's time excludes the parts listed before it that run
#: inside it (video and logging run inside the records' frame row, rendering inside
#: nothing else, ...).
PARTS: dict[str, tuple[tuple[str, str], ...]] = {
    "rendering": (("perch/sim/pipeline.py", "render_frame"),),
    "estimator": (("perch/flight/loop.py", "process_frame"),),
    "controller": (("perch/flight/loop.py", "decide"),),
    "physics": (("perch/sim/vehicle.py", "step"),),
    "video": (("perch/sim/outputs.py", "__call__"), ("perch/sim/outputs.py", "close"),
              ("perch/sim/output_worker.py", "__call__")),
    "logging (MCAP)": (("perch/flight/record.py", "frame"), ("perch/flight/record.py", "step"),
                       ("perch/flight/record.py", "event"), ("perch/flight/record.py", "close"),
                       ("perch/sim/outputs.py", "open_flight_log")),
    "setup": (("perch/sim/loop.py", "__init__"), ("perch/sim/loop.py", "build_world")),
    "output files": (("perch/sim/outputs.py", "write_outputs"),
                     ("perch/sim/output_worker.py", "begin_draw"),
                     ("perch/sim/output_worker.py", "wait")),
    "output worker (start, stop)": (("perch/sim/output_worker.py", "__init__"),
                                    ("perch/sim/output_worker.py", "stop")),
}


def breakdown(stats: pstats.Stats) -> dict[str, float]:
    """CPU seconds per part (:data:`PARTS`) and ``"total"``."""
    raw = stats.stats  # type: ignore[attr-defined]
    parts = dict.fromkeys(PARTS, 0.0)
    for (filename, _line, name), (_cc, _nc, _tt, ct, _callers) in raw.items():
        path = filename.replace("\\", "/")
        for part, keys in PARTS.items():
            if any(path.endswith(suffix) and name == fn for suffix, fn in keys):
                parts[part] += ct
    total = stats.total_tt  # type: ignore[attr-defined]
    parts["other"] = total - sum(parts.values())
    parts["total"] = total
    return parts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-video", action="store_true")
    parser.add_argument("--no-log", action="store_true")
    parser.add_argument("--dump", type=Path, default=None, help="write the raw profile here")
    parser.add_argument("--render-ahead", action="store_true",
                        help="draw the frames on their thread as perch sim does (the profile's "
                             "CPU timer then counts that thread's time in whatever the main "
                             "thread runs meanwhile); default: at the capture")
    args = parser.parse_args()
    from perch.cli import main as perch_main

    if not args.render_ahead:  # every part on the main thread, seen alone by the profile
        from perch.sim.pipeline import EstimatorPipeline

        init = EstimatorPipeline.__init__

        def at_capture(self: EstimatorPipeline, *a: object, **k: object) -> None:
            k["render_ahead"] = False
            init(self, *a, **k)  # type: ignore[arg-type]

        EstimatorPipeline.__init__ = at_capture  # type: ignore[method-assign]

    with tempfile.TemporaryDirectory() as tmp:
        argv = ["sim", "--scenario", args.scenario, "--seed", str(args.seed), "--quiet",
                "--out", str(Path(tmp) / "run")]
        argv += ["--no-video"] * args.no_video + ["--no-log"] * args.no_log
        profiler = cProfile.Profile(time.process_time)
        profiler.enable()
        status = perch_main(argv)
        profiler.disable()
    stats = pstats.Stats(profiler, stream=sys.stderr)
    if args.dump is not None:
        stats.dump_stats(str(args.dump))
    parts = breakdown(stats)
    total = parts.pop("total")
    print(f"# perch sim --scenario {args.scenario} --seed {args.seed}"
          f"{' --no-video' * args.no_video}{' --no-log' * args.no_log}: {total:.1f} CPU s "
          f"under the profiler "
          f"(exit status {status})")
    print("| part | CPU s | share |")
    print("|---|---|---|")
    for part, seconds in parts.items():
        print(f"| {part} | {seconds:.2f} | {100 * seconds / total:.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
