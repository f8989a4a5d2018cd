"""Campaign trials per hour: the process backend at 1 and 2 workers, and Ray.

Run: ``python benchmarks/campaign_scaling.py [--scenario smoke] [--trials 4] [--repeats 1]
[--ray]``. Each configuration flies the same trials
(:func:`perch.evaluation.bench.measure_campaign_rate`), interleaved over the repeats;
``--ray`` adds the Ray backend on the cluster ``RAY_ADDRESS`` names (``ray start --head``;
docs/evaluation.md, "Scaling").
"""

from __future__ import annotations

import argparse
import os
import statistics

from perch.evaluation.bench import CampaignRate, format_campaign_rates, measure_campaign_rate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="smoke")
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--ray", action="store_true", help="also on Ray (RAY_ADDRESS)")
    args = parser.parse_args()
    configs: list[tuple[str, int | None]] = [("process", 1), ("process", 2)]
    if args.ray:
        configs.append(("ray", None))
    runs: dict[tuple[str, int | None], list[CampaignRate]] = {c: [] for c in configs}
    for k in range(args.repeats):
        for backend, workers in configs:
            r = measure_campaign_rate(args.scenario, args.trials, workers=workers,
                                      backend=backend)
            runs[(backend, workers)].append(r)
            print(f"run {k + 1}: {backend} {workers or 'cluster'}: {r.wall_s:.1f} s, "
                  f"{r.trials_per_hour:.0f} trials/h", flush=True)
    medians = [min(rs, key=lambda r: abs(r.wall_s - statistics.median(x.wall_s for x in rs)))
               for rs in runs.values()]
    print(f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; the run of "
          f"median wall time of {args.repeats}")
    print(format_campaign_rates(medians))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
