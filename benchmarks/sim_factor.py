"""The simulator's real-time factor as a user sees it: ``perch sim`` from start to exit,
with its default outputs (camera video and MCAP log) and with ``--no-video --no-log``.

Run: ``python benchmarks/sim_factor.py [--scenario paper] [--seed 0] [--repeats 3]
[--baseline DIR]``. Each run is its own process
(:func:`perch.evaluation.bench.measure_sim_factor`); the factors are simulated seconds
per wall second and per CPU second (user + sys: the figure to trust on a shared
machine). ``--baseline DIR`` (another checkout, e.g. ``git archive OLD | tar -x -C DIR``)
runs its code too, interleaved with this one's (baseline, this, baseline, this, ...), so
that a change of load affects both alike; medians of ``--repeats``. ``--jobs N`` keeps N
runs going at once (in that interleaved order): on a loaded machine the CPU factors
are what to compare then.
"""

from __future__ import annotations

import argparse
import os
import statistics
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from perch.evaluation.bench import SimFactor, measure_sim_factor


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
    runs: dict[tuple[str, bool], list[SimFactor]] = {}
    order = [(k, name, path, outputs) for k in range(args.repeats)
             for name, path in codes.items() for outputs in (True, False)]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(measure_sim_factor, args.scenario, args.seed, outputs=outputs,
                               pythonpath=path) for _, _, path, outputs in order]
        for (k, name, _, outputs), future in zip(order, futures, strict=True):
            r = future.result()
            runs.setdefault((name, outputs), []).append(r)
            print(f"run {k + 1} {name:8s} {'outputs' if outputs else 'bare':7s} "
                  f"wall {r.wall_s:6.1f} s ({r.realtime_factor:5.1f}x) "
                  f"cpu {r.cpu_s:6.1f} s ({r.cpu_realtime_factor:5.1f}x)", flush=True)
    print(f"\n{args.scenario}, seed {args.seed}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}; medians of {args.repeats}")
    print("| code | outputs | wall s | wall factor | CPU s | CPU factor |")
    print("|---|---|---|---|---|---|")
    for (name, outputs), rs in runs.items():
        wall = statistics.median(r.wall_s for r in rs)
        cpu = statistics.median(r.cpu_s for r in rs)
        sim = rs[0].sim_time_s
        print(f"| {name} | {'video + log' if outputs else '--no-video --no-log'} | "
              f"{wall:.1f} | {sim / wall:.1f}x | {cpu:.1f} | {sim / cpu:.1f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
