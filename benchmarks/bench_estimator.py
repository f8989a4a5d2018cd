"""Estimator benchmark: throughput, accuracy and detection range (issues 2 and 14).

Run by hand: ``python benchmarks/bench_estimator.py [--quick]``. A thin wrapper
around :mod:`perch.evaluation.bench` (``perch bench`` runs these and the
simulator's speed in one go).
"""

from __future__ import annotations

import argparse
import os
import time

import cv2

from perch.evaluation.bench import (
    RANGE_HEIGHTS_M,
    SEQUENCES,
    format_accuracy,
    format_range,
    format_throughput,
    measure_accuracy,
    measure_detection_range,
    measure_throughput,
)
from perch.evaluation.views import ViewRenderer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    parser.add_argument("--cpu-time", action="store_true",
                        help="time each frame with this thread's CPU time (time.thread_time) "
                             "instead of the wall clock: on a shared, busy machine it leaves "
                             "out the time spent waiting for a core")
    parser.add_argument("--throughput-only", action="store_true",
                        help="only the two throughput sequences (no accuracy or range)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    q = args.quick
    views = ViewRenderer()
    clock = time.thread_time if args.cpu_time else time.perf_counter
    thr = [measure_throughput(views, 60 if q else 300, 1 if q else 3, name, clock)
           for name in SEQUENCES]
    print(f"clock: {'thread CPU time' if args.cpu_time else 'wall clock'}; OpenCV "
          f"{cv2.__version__}; load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"at the end")
    print(format_throughput(thr) + "\n")
    if args.throughput_only:
        return
    print(format_accuracy(measure_accuracy(views, 10 if q else 60)) + "\n")
    print(format_range(measure_detection_range(views, 5 if q else 20, RANGE_HEIGHTS_M)))


if __name__ == "__main__":
    main()
