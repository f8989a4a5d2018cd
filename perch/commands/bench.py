"""``perch bench``: the estimator's throughput against plain OpenCV, its accuracy and
detection range, and the simulator's speed relative to real time, in one run.

OpenCV is held to one thread. ``--quick`` is a smoke run (fewer frames, a 20 s
cut of the paper scenario). Exit status 0.
"""

from __future__ import annotations

import argparse
import platform
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "bench", help="benchmarks: estimator speed, accuracy, detection range, simulator speed",
        description="Print the estimator's throughput and its ratio to plain OpenCV, the "
                    "accuracy table, the detection range and the simulator's speed relative "
                    "to real time (docs/evaluation.md).")
    p.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    from perch.evaluation.bench import run_all

    print(f"# perch bench{' --quick' if args.quick else ''}: {platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}\n", flush=True)
    run_all(quick=args.quick, echo=lambda text: print(text, flush=True))
    return 0
