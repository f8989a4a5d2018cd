"""The closed-loop simulator on the paper's scenario: speed and the issue's numbers.

Run: ``python benchmarks/bench_sim.py [--scenario paper] [--seeds 0 1 2]``.
Every frame the estimator consumes (14 Hz) is rendered and detected; OpenCV is
held to one thread, so the realtime factor is that of one core. For each seed
it prints the metrics and checks them against the targets of issue 4:

- lands on the platform, touchdown error < 5 cm, yaw error < 3 deg;
- follows the robot with horizontal RMS error < 15 cm;
- never loses the pattern for more than 1 s;
- runs at least 10x faster than real time (loop only; setup reported apart).
"""

from __future__ import annotations

import argparse
import math
import time

import cv2

from perch.sim.runner import run_scenario
from perch.sim.scenario import load_scenario

TARGETS = (
    ("landed_on_platform", lambda v: v is True, "lands on the platform"),
    ("touchdown_error_m", lambda v: v is not None and v < 0.05, "touchdown error < 0.05 m"),
    ("touchdown_yaw_error_rad", lambda v: v is not None and v < math.radians(3.0),
     "yaw error < 3 deg"),
    ("follow_rms_error_m", lambda v: v is not None and v < 0.15, "follow RMS < 0.15 m"),
    ("longest_loss_s", lambda v: v is not None and v <= 1.0, "longest loss <= 1 s"),
    ("loop_realtime_factor", lambda v: v >= 10.0, "loop >= 10x real time"),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    cv2.setNumThreads(1)
    scenario = load_scenario(args.scenario)
    failures = 0
    for seed in args.seeds:
        cpu0 = time.process_time()
        result = run_scenario(scenario, seed)
        cpu = time.process_time() - cpu0
        m = dict(result.metrics)
        loop_wall = m["wall_time_s"] - m["setup_time_s"]
        m["loop_realtime_factor"] = m["sim_time_s"] / loop_wall
        m["cpu_time_s"] = cpu
        m["cpu_realtime_factor"] = m["sim_time_s"] / cpu
        print(f"== {scenario.name}, seed {seed}")
        for key, value in m.items():
            shown = f"{value:.4f}" if isinstance(value, float) else str(value)
            print(f"  {key:30s} {shown}")
        timing = result.extra["timing_s"]
        per_s = ", ".join(f"{k} {1e3 * v / m['sim_time_s']:.1f}" for k, v in timing.items())
        print(f"  wall ms per simulated s: {per_s}")
        frames = max(m["estimator_frames"], 1)
        print(f"  per consumed frame: render {1e3 * timing['render'] / frames:.2f} ms, "
              f"estimator {1e3 * timing['estimator'] / frames:.2f} ms")
        for key, ok, text in TARGETS:
            passed = bool(ok(m[key]))
            failures += not passed
            print(f"  [{'pass' if passed else 'FAIL'}] {text}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
