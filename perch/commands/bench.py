"""``perch bench``: the estimator's throughput against plain OpenCV, its accuracy and
detection range, the simulator's speed relative to real time (``perch sim`` with and
without its outputs), a small campaign's trials per hour (1 and 2 workers) and the 3-UAV
fleet-land's real-time factor with its default outputs and per-UAV cost against its first
UAV flown alone (median of 3 runs each), in one run.

OpenCV is held to one thread. ``--quick`` is a smoke run (fewer frames, a 20 s cut of the
paper scenario, a 2-trial smoke campaign, one 10 s cut of fleet-land). ``--json FILE``
also writes the figures as JSON (:func:`perch.evaluation.bench.bench_json`) so that a
regression is visible. Exit status 0;
2 for a ``--json`` path that cannot be written (refused before anything is measured).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "bench", help="benchmarks: estimator speed, accuracy, detection range, simulator "
                      "speed, campaign trials per hour, fleet speed",
        description="Print the estimator's throughput and its ratio to plain OpenCV, the "
                    "accuracy table, the detection range, the simulator's speed relative "
                    "to real time with and without its outputs, a small campaign's "
                    "trials per hour at 1 and 2 workers and the 3-UAV fleet-land's "
                    "real-time factor and per-UAV cost (docs/evaluation.md).")
    p.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write the figures to FILE as JSON (schema perch-bench/1)")
    p.set_defaults(func=run)


def _json_refusal(path: Path) -> str:
    """Why ``path`` cannot take the JSON document ("" if it can)."""
    if path.is_dir():
        return f"--json {path}: is a folder, not a file"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"--json {path}: the folder {parent} does not exist"
    try:
        with path.open("a", encoding="utf-8"):
            pass
    except OSError as exc:
        return f"--json {path}: cannot be written ({exc.strerror or exc})"
    return ""


def run(args: argparse.Namespace) -> int:
    import os

    from perch.evaluation.bench import bench_json, run_all

    if args.json is not None and (refusal := _json_refusal(args.json)):
        print(f"perch bench: {refusal}", file=sys.stderr)
        return 2
    print(f"# perch bench{' --quick' if args.quick else ''}: {platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}\n", flush=True)
    results = run_all(quick=args.quick, echo=lambda text: print(text, flush=True))
    if args.json is not None:
        document = bench_json(results)
        args.json.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
        print(f"\nwrote {args.json}")
    return 0
