"""The simulator's real-time factor as a user sees it: ``perch sim`` from start to exit,
with its default outputs (camera video and MCAP log) and with ``--no-video --no-log``.

Run: ``python benchmarks/sim_factor.py [--scenario paper] [--seed 0] [--repeats 3]
[--baseline DIR]``. Each run is its own process, timed as
:func:`perch.evaluation.bench.measure_sim_factor` times it (wall; user + sys CPU of the
command and of every process it waited for, the output worker's too), plus the CPU time
of the command's main thread (``time.thread_time()`` at its end, through a small wrapper
that calls ``perch.cli.main``): the simulation's critical path, what the wall time is
on an idle machine when the other threads and processes (x264, the flight log, the
output worker) keep up on the other cores. The factors are simulated seconds per wall
second, per CPU second (the figure to trust on a shared machine) and per main-thread
CPU second (since the frames are drawn on a thread beside the loop, ``render_ahead``,
the main thread is not the whole critical path: read the wall factor of an idle
machine). Each run's line ends with the load average (1 min) as it ended.
``--baseline DIR`` (another checkout, e.g. ``git archive OLD | tar -x -C
DIR``) runs its code too, interleaved with this one's (baseline, this, baseline, this,
...), so that a change of load affects both alike; medians of ``--repeats``. ``--jobs N``
keeps N runs going at once (in that interleaved order): on a loaded machine the CPU
factors are what to compare then.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

#: Runs ``perch sim`` (argv after the first argument) in this process, then writes the
#: main thread's CPU time (s) to the file named by the first argument.
_WRAPPER = """
import sys, time
from perch.cli import main
status = main(sys.argv[2:])
with open(sys.argv[1], "w") as f:
    f.write(repr(time.thread_time()))
sys.exit(status)
"""


@dataclass(frozen=True)
class Run:
    """One timed ``perch sim`` command (s): simulated, wall, CPU (user + sys, waited-for
    children included), main thread's CPU."""

    sim_time_s: float
    wall_s: float
    cpu_s: float
    main_thread_s: float


def measure(scenario: str, seed: int, *, outputs: bool, pythonpath: str) -> Run:
    """Run ``perch sim`` with ``pythonpath``'s perch in a child process and time it."""
    with tempfile.TemporaryDirectory(prefix="perch-factor-") as tmp:
        out, thread_file = Path(tmp) / "run", Path(tmp) / "main_thread_s"
        cmd = [sys.executable, "-c", _WRAPPER, str(thread_file), "sim", "--scenario", scenario,
               "--seed", str(seed), "--out", str(out), "--quiet"]
        cmd += [] if outputs else ["--no-video", "--no-log"]
        env = {**os.environ, "PYTHONPATH": pythonpath}
        wall0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                env=env, cwd=tmp)
        _, status, rusage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - wall0
        code = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        if code not in (0, 3) or not (out / "metrics.json").exists():
            raise RuntimeError(f"{' '.join(cmd[3:])}: exit status {code}: {err.strip()}")
        metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        return Run(float(metrics["sim_time_s"]), wall, rusage.ru_utime + rusage.ru_stime,
                   float(thread_file.read_text(encoding="utf-8")))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (default 1)")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="another checkout of perch to compare with (its folder)")
    args = parser.parse_args()
    here = str(Path(__file__).resolve().parent.parent)
    codes = {"this": here}
    if args.baseline is not None:
        codes = {"baseline": str(args.baseline.resolve()), **codes}
    runs: dict[tuple[str, bool], list[Run]] = {}
    order = [(k, name, path, outputs) for k in range(args.repeats)
             for name, path in codes.items() for outputs in (True, False)]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(measure, args.scenario, args.seed, outputs=outputs,
                               pythonpath=path) for _, _, path, outputs in order]
        for (k, name, _, outputs), future in zip(order, futures, strict=True):
            r = future.result()
            runs.setdefault((name, outputs), []).append(r)
            print(f"run {k + 1} {name:8s} {'outputs' if outputs else 'bare':7s} "
                  f"wall {r.wall_s:6.1f} s ({r.sim_time_s / r.wall_s:5.1f}x) "
                  f"cpu {r.cpu_s:6.1f} s ({r.sim_time_s / r.cpu_s:5.1f}x) "
                  f"main thread {r.main_thread_s:6.1f} s "
                  f"({r.sim_time_s / r.main_thread_s:5.1f}x) "
                  f"load {os.getloadavg()[0]:4.1f}", flush=True)
    print(f"\n{args.scenario}, seed {args.seed}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}; medians of {args.repeats}")
    print("| code | outputs | wall s | wall factor | CPU s | CPU factor | main thread CPU s "
          "| main-thread factor |")
    print("|---|---|---|---|---|---|---|---|")
    for (name, outputs), rs in runs.items():
        wall = statistics.median(r.wall_s for r in rs)
        cpu = statistics.median(r.cpu_s for r in rs)
        main = statistics.median(r.main_thread_s for r in rs)
        sim = rs[0].sim_time_s
        print(f"| {name} | {'video + log' if outputs else '--no-video --no-log'} | "
              f"{wall:.1f} | {sim / wall:.1f}x | {cpu:.1f} | {sim / cpu:.1f}x | "
              f"{main:.1f} | {sim / main:.1f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
