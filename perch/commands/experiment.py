"""``perch experiment NAME|all``: regenerate the paper's experiments with ground truth.

Names: ``pose`` (section 5.2, figures 10 and 11), ``range`` (detection range),
``flights`` (sections 5.3 and 5.4: figures 12, 15 and 17 in the simulator), or
``all``. Figures and tables go to ``--out`` (default ``runs/experiments``), one
folder per experiment (``docs/evaluation.md``); an experiment's folder that already
holds its outputs is refused, before anything runs, unless ``--overwrite``
(:mod:`perch.commands.outputs`). ``--quick`` runs a shortened form (CI; its numbers
are not the experiment's). Exit status: 0, or 2 for an unknown name or an output
folder refused.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from perch.commands.outputs import OutputError, prepare_output_folder

_NAMES = ("pose", "range", "flights")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "experiment", help="regenerate the paper's experiments (figures and tables)",
        description="Regenerate the paper's experiments with ground truth: pose (section "
                    "5.2, figures 10 and 11), range (detection range), flights (figures "
                    "12, 15 and 17 in the simulator), or all.")
    p.add_argument("name", metavar="NAME", help=f"one of {', '.join(_NAMES)}, or all")
    p.add_argument("--out", type=Path, default=Path("runs") / "experiments", metavar="DIR",
                   help="output folder, one sub-folder per experiment (default: "
                        "runs/experiments); earlier outputs are refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the experiments' earlier outputs in --out (files perch did "
                        "not write are left)")
    p.add_argument("--quick", action="store_true", help="a shortened form (CI)")
    p.set_defaults(func=run)


def _headline(name: str, summary: dict[str, Any]) -> str:
    if name == "pose":
        parts = []
        for motion, data in summary["motions"].items():
            rms = {r["source"]: r for r in data["rms"]}
            board, stack = rms["fused board"], rms["fused paper stack"]
            small = sum(rms[f"ippe {i}"].get("tilt_outliers", 0) for i in (55, 168))
            parts.append(f"{motion}: fused board RMS z {board.get('rms_z_cm', float('nan')):.2f}"
                         f" cm, yaw {board.get('rms_yaw_deg', float('nan')):.2f} deg; paper's "
                         f"stack {small} small-marker tilt outliers, fused roll RMS "
                         f"{stack.get('rms_roll_deg', float('nan')):.2f} deg")
        return "; ".join(parts)
    if name == "range":
        return f"pose in >= 90 % of frames from {summary['lowest_m']} m to {summary['highest_m']} m"
    return "; ".join(
        f"{k}: " + ("landed, %.1f cm" % (100 * m["touchdown_error_m"])
                    if m.get("landed_on_platform") and m.get("touchdown_error_m") is not None
                    else "no landing") +
        ("" if m.get("follow_rms_error_m") is None
         else f", follow RMS {m['follow_rms_error_m']:.3f} m")
        for k, m in summary.items())


def run(args: argparse.Namespace) -> int:
    names = list(_NAMES) if args.name == "all" else [args.name]
    if any(n not in _NAMES for n in names):
        print(f"perch experiment: unknown experiment {args.name!r}; known: "
              f"{', '.join(_NAMES)}, all", file=sys.stderr)
        return 2
    from perch.evaluation.experiments import output_names, run_experiment

    try:  # every folder before the first experiment runs
        prepare_output_folder(args.out, (), overwrite=args.overwrite)
        for name in names:
            prepared = prepare_output_folder(args.out / name, output_names(name),
                                             overwrite=args.overwrite)
            if note := prepared.note("perch experiment"):
                print(note, file=sys.stderr)
    except OutputError as exc:
        print(f"perch experiment: {exc}", file=sys.stderr)
        return 2
    for name in names:
        t0 = time.perf_counter()
        summary = run_experiment(name, args.out, quick=args.quick)
        print(f"{name}: {_headline(name, summary)} ({time.perf_counter() - t0:.0f} s; "
              f"{args.out / name}/)", flush=True)
    return 0
