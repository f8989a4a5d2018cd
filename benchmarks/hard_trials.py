"""A campaign's hardest trials, flown again with changed settings: a quick look before a
whole campaign.

Run: ``python benchmarks/hard_trials.py --scenario real-land --method paper --min-wind 3.5
[--trials 200] [--seed 0] [--workers 2] [--set mission.land_kd_xy=0.3 ...] [--json FILE]``.

It draws exactly the trial scenarios of ``perch campaign --scenario S --trials N --seed K``
(:func:`perch.evaluation.campaign.make_trials`), keeps those whose mean wind is at least
``--min-wind`` m/s (in campaign seed 0, 58 of 200 from 3.5 m/s: every miss of the
stopped-robot landing campaigns is among them), applies each ``--set KEY=VALUE`` to the
trial's scenario data (dotted keys into the scenario file's layout, the value as JSON:
``mission.land_kp_xy_per_s=1.5``, ``control.x.kp_per_s=1.0``) and flies them with
:func:`perch.evaluation.campaign.run_trial` as the campaign does. It prints how many land on
the platform within ``--max-error`` of the centre, the touchdown error's p50 / p95 / max,
the time from the Land command to the touchdown (p50 / p90) and how many needed more than
one attempt; ``--json FILE`` writes each trial's figures. The trials are the campaign's, so
a trial index here is the index in the campaign's ``trials.csv``.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from perch.evaluation.campaign import (
    CampaignConfig,
    Randomization,
    TrialSpec,
    load_scenario_data,
    make_trials,
    run_trial,
)


def apply_setting(data: dict[str, Any], setting: str) -> dict[str, Any]:
    """``data`` with ``KEY=VALUE`` applied (dotted key, JSON value); raises SystemExit
    naming the setting when it is malformed."""
    key, sep, text = setting.partition("=")
    if not sep or not key:
        raise SystemExit(f"hard_trials: --set {setting!r}: expected KEY=VALUE")
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"hard_trials: --set {setting!r}: the value is not JSON "
                         f"({exc})") from None
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise SystemExit(f"hard_trials: --set {setting!r}: {part!r} is not a section")
    node[parts[-1]] = value
    return data


def _one_thread() -> None:
    import cv2  # as the campaign's workers: one OpenCV thread per trial

    cv2.setNumThreads(1)


def _quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--method", choices=("board", "paper"), default=None)
    ap.add_argument("--min-wind", type=float, default=3.5, help="m/s (default 3.5)")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-error", type=float, default=0.10, help="m (default 0.10)")
    ap.add_argument("--set", dest="settings", action="append", default=[],
                    metavar="KEY=VALUE")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)

    base, _ = load_scenario_data(args.scenario)
    config = CampaignConfig(scenario=args.scenario, trials=args.trials, seed=args.seed,
                            randomization=Randomization(method=args.method))
    specs = []
    for spec in make_trials(base, config):
        if (spec.data.get("wind") or {}).get("speed_m_s", 0.0) < args.min_wind:
            continue
        data = copy.deepcopy(spec.data)
        for setting in args.settings:
            data = apply_setting(data, setting)
        specs.append(TrialSpec(spec.index, spec.seed, data))
    if not specs:
        print(f"hard_trials: no trial of {args.trials} has a wind of {args.min_wind} m/s "
              f"or more", file=sys.stderr)
        return 2
    with ProcessPoolExecutor(args.workers, initializer=_one_thread) as pool:
        outcomes = list(pool.map(run_trial, specs))

    rows = []
    for o in outcomes:
        m = o.metrics
        error = m.get("touchdown_error_m")
        good = bool(m.get("landed_on_platform")) and error is not None \
            and error < args.max_error
        rows.append({"index": o.index, "seed": o.seed, "success": good,
                     "touchdown_error_m": error, "time_to_land_s": m.get("time_to_land_s"),
                     "landing_attempts": m.get("landing_attempts"), "error": o.error})
    errors_cm = [100.0 * r["touchdown_error_m"] for r, o in zip(rows, outcomes, strict=True)
                 if r["touchdown_error_m"] is not None and o.metrics.get("landed_on_platform")]
    times = [r["time_to_land_s"] for r in rows if r["success"] and r["time_to_land_s"]]
    retried = sum(1 for r in rows if (r["landing_attempts"] or 0) > 1)
    ok = sum(r["success"] for r in rows)
    settings = ", ".join(args.settings) or "the defaults"
    print(f"{args.scenario}, trials with wind >= {args.min_wind} m/s, {settings}: "
          f"{ok}/{len(rows)} within {100 * args.max_error:.0f} cm")
    if errors_cm:
        print(f"  touchdown p50 / p95 / max {_quantile(errors_cm, 0.5):.1f} / "
              f"{_quantile(errors_cm, 0.95):.1f} / {max(errors_cm):.1f} cm")
    if times:
        print(f"  Land to touchdown p50 / p90 {statistics.median(times):.1f} / "
              f"{_quantile(times, 0.9):.1f} s; {retried} needed a second attempt")
    misses = [f"{r['index']} (seed {r['seed']})" for r in rows if not r["success"]]
    print(f"  misses: {', '.join(misses) or 'none'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
