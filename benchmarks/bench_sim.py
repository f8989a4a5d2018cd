"""The closed-loop simulator on the paper's scenario: speed and the issue's numbers.

Run: ``python benchmarks/bench_sim.py [--scenario paper] [--seeds 0 1 2]``. A
thin wrapper around :func:`perch.evaluation.bench.measure_sim_speed`: every
frame the estimator consumes (14 Hz) is rendered and detected, OpenCV on one
thread, so the realtime factor is that of one core. For each seed it prints
the metrics and checks them against the targets of issue 4 (lands on the
platform, touchdown error < 5 cm, yaw error < 3 deg, follow RMS < 15 cm,
longest loss <= 1 s, loop >= 10x real time). Exit status 1 if a target fails.
"""

from __future__ import annotations

import argparse

import cv2

from perch.evaluation.bench import SIM_TARGETS, format_sim_speed, measure_sim_speed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    cv2.setNumThreads(1)
    failures = 0
    for seed in args.seeds:
        r = measure_sim_speed(args.scenario, seed)
        print(f"== {r.scenario}, seed {seed}")
        for key, value in r.metrics.items():
            shown = f"{value:.4f}" if isinstance(value, float) else str(value)
            print(f"  {key:30s} {shown}")
        print(format_sim_speed(r))
        failures += sum(not ok(r.metrics.get(key)) for key, ok, _ in SIM_TARGETS)
        failures += r.loop_realtime_factor < 10.0
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
