"""``perch pattern --design K``: design K patterns that cannot be confused, write them as
pattern files and print what each one measures (see :mod:`perch.commands.pattern`)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from perch.commands.outputs import OutputError, prepare_output_files
from perch.pattern import PAPER_PATTERN, Pattern
from perch.pattern_design import (
    DesignRequest,
    PatternDesignError,
    design_patterns,
    hamming_distance,
    merge_altitude_m,
    min_gap_m,
    suggested_mission_heights_m,
    write_pattern,
)

#: Options of ``perch pattern`` a design has no use for (argparse dests), refused with it.
_SHEET_OPTIONS = ("pattern", "paper", "overlap_mm", "dpi", "margin_mm")


def _design_paths(out: str, count: int) -> list[Path]:
    """FILE-1.yaml ... FILE-K.yaml for ``--out FILE`` (a ``.yaml``/``.yml`` suffix is
    dropped first). Raises :class:`OutputError` for a folder."""
    if out.endswith(("/", os.sep)) or Path(out).is_dir() or Path(out).name in ("", ".", ".."):
        raise OutputError(f"--out {out} is a folder; give a file name (FILE-1.yaml ... are "
                          f"written), e.g. --out {os.path.join(out, 'fleet')}")
    base = Path(out)
    if base.suffix.lower() in (".yaml", ".yml"):
        base = base.with_suffix("")
    return [base.with_name(f"{base.name}-{k + 1}.yaml") for k in range(count)]


def _request(args: argparse.Namespace) -> DesignRequest:
    given: dict[str, Any] = {name: value for name, value in (
        ("count", args.design), ("min_altitude_m", args.min_altitude),
        ("max_altitude_m", args.max_altitude),
        ("platform_m", None if args.platform is None else tuple(args.platform)),
        ("markers", args.markers), ("dictionary", args.dictionary),
        ("min_hamming", args.min_hamming), ("gap_px", args.gap_px)) if value is not None}
    return DesignRequest(**given)


def _min_hamming(pattern: Pattern) -> int | None:
    ids = pattern.ids
    pairs = [hamming_distance(pattern.dictionary, a, b)
             for k, a in enumerate(ids) for b in ids[k + 1:]]
    return min(pairs) if pairs else None


def _describe(name: str, pattern: Pattern, request: DesignRequest, measure: bool) -> str:
    from perch.camera import CameraModel

    camera = CameraModel.paper_default()
    gap, a, b = min_gap_m(pattern)
    sides = ", ".join(f"{m.marker_id}: {m.side_m * 1000:.1f}" for m in pattern.markers)
    line = (f"{name}: ids {list(pattern.ids)}, sides mm {{{sides}}}, min Hamming "
            f"{_min_hamming(pattern)} bits; closest markers {a} and {b} {gap * 1000:.2f} mm "
            f"apart: merge above {merge_altitude_m(pattern, camera):.2f} m (gap < 1 px)")
    if not measure:
        return line
    from perch.evaluation.pattern_range import default_heights_m, measure_pattern

    measured = measure_pattern(pattern, camera=camera, platform_size_m=request.platform_m)
    if measured.lowest_pose_m is None or measured.highest_pose_m is None:
        return line + "; no pose at any height measured"
    seen = ("never both seen" if measured.pair_seen_up_to_m is None
            else f"both seen up to {measured.pair_seen_up_to_m:.2f} m")
    top = " (the highest measured)" if measured.highest_pose_m >= max(default_heights_m()) else ""
    return (line + f"; measured: pose from {measured.lowest_pose_m:.2f} to "
            f"{measured.highest_pose_m:.2f} m{top}, {a} and {b} {seen}")


def run_design(args: argparse.Namespace) -> int:
    stray = [f"--{name.replace('_', '-')}" for name in _SHEET_OPTIONS
             if getattr(args, name) is not None]
    if stray:
        print(f"perch pattern: {', '.join(stray)} do not apply to --design (print each "
              f"designed file with perch pattern --pattern FILE-1.yaml --out SHEET)",
              file=sys.stderr)
        return 2
    try:
        request = _request(args)
        paths = _design_paths(args.out, request.count)
        prepare_output_files(paths, overwrite=args.overwrite)
        design = design_patterns(request)
    except (OutputError, PatternDesignError) as exc:
        print(f"perch pattern: {exc}", file=sys.stderr)
        return 2
    others = ", ".join(str(p) for p in paths)
    names = ", ".join(p.name for p in paths)
    try:
        for k, (pattern, path) in enumerate(zip(design.patterns, paths, strict=True)):
            write_pattern(pattern, path, comment=(
                f"perch pattern --design {request.count}: pattern {k + 1} of "
                f"{request.count} ({names})\n"
                f"{request.min_altitude_m:g} to {request.max_altitude_m:g} m on a "
                f"{request.platform_m[0]:g} x {request.platform_m[1]:g} m platform; ids "
                f"disjoint from the others', any two at least {design.min_hamming} bits "
                f"apart"))
    except OSError as exc:
        print(f"perch pattern: cannot write {exc.filename or args.out}: "
              f"{exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"wrote {request.count} patterns ({others}): {request.markers} markers each of "
          f"{request.dictionary}, ids disjoint, any two ids at least {design.min_hamming} "
          f"bits apart, gaps at least {design.gap_m * 1000:.1f} mm")
    measure = not args.no_measure
    for pattern, path in zip(design.patterns, paths, strict=True):
        print("  " + _describe(f"{path.name}", pattern, request, measure))
    print("  " + _describe("Table 1 (for comparison)", PAPER_PATTERN,
                           DesignRequest(1), measure))
    from perch.camera import CameraModel
    from perch.mission.config import MissionConfig

    d = MissionConfig()
    heights = suggested_mission_heights_m(design.patterns[0], CameraModel.paper_default(), d)
    print(f"Land on them with the mission heights they allow (the paper's camera; the "
          f"defaults {d.marker_min_height_m:g} and {d.final_gate_height_m:g} m suit Table 1): "
          f"mission: {{marker_min_height_m: {heights['marker_min_height_m']:g}, "
          f"final_gate_height_m: {heights['final_gate_height_m']:g}}}")
    print(f"Print one with: perch pattern --pattern {paths[0]} --out SHEET")
    return 0
