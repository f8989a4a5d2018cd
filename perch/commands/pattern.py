"""``perch pattern``: write the marker pattern as a print-ready PDF and PNG at true scale.

``--out FILE`` names both files (FILE.pdf and FILE.png); an existing one is not replaced
without ``--overwrite`` and a folder is refused (:mod:`perch.commands.outputs`). FILE.pdf
is one page of the sheet's size (for a plotter), or with ``--paper a4|letter|a3`` the
sheet tiled over pages of that paper with an assembly guide first
(:func:`perch.pattern.tile_sheet`); FILE.png is always the whole sheet. Exit status: 0,
1 for a file that cannot be written, 2 for a bad option, pattern file or output name.

``--design K`` designs K patterns that cannot be confused instead (disjoint ids far apart,
sized for ``--min-altitude``/``--max-altitude`` on ``--platform``,
:mod:`perch.pattern_design`), writes them as pattern files ``FILE-1.yaml`` ...
``FILE-K.yaml`` and prints each one's measured detection range and the height at which
its closest markers merge (:mod:`perch.evaluation.pattern_range`; ``--no-measure`` skips
it), beside Table 1's. Each file prints with ``perch pattern --pattern FILE-1.yaml``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from perch.commands.outputs import OutputError, prepare_output_files
from perch.pattern import (
    PAPER_PATTERN,
    PAPER_SIZES_M,
    PatternError,
    load_pattern,
    print_sheet,
    sheet_paths,
    tile_sheet,
)

#: The options of ``--design`` only (argparse dests).
DESIGN_OPTIONS = ("min_altitude", "max_altitude", "platform", "markers", "dictionary",
                  "min_hamming", "gap_px", "no_measure")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "pattern",
        help="write a print-ready marker pattern (PDF and PNG, true scale)",
        description="Write the marker pattern at true scale with its origin cross (red x and "
                    "y axes), a 10 cm scale bar and a caption. Both FILE.pdf (vector, page = "
                    "physical size) and FILE.png (at --dpi, DPI in the metadata) are written, "
                    "whatever extension FILE has (.pdf or .png is replaced, any other is kept). "
                    "Print at 100 % and check the scale bar. The sheet fits no common "
                    "paper: --paper tiles it over A4, Letter or A3 pages that overlap, with "
                    "alignment crosses, a scale bar on every page and an assembly guide.",
    )
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="output name; FILE.pdf and FILE.png are both written (not a "
                             "folder); existing ones are refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace FILE.pdf and FILE.png if they exist")
    parser.add_argument("--pattern", type=Path, metavar="FILE",
                        help="pattern file (YAML, JSON or CSV: id, side_m, x_m, y_m); "
                             "default: the paper's Table 1")
    parser.add_argument("--dpi", type=int, default=None,
                        help="resolution of the PNG in dots per inch (default: 300)")
    parser.add_argument("--margin-mm", type=float, default=None, metavar="M",
                        help="white margin around the markers in millimetres (default: 10)")
    parser.add_argument("--paper", choices=tuple(PAPER_SIZES_M), default=None,
                        help="tile the sheet over pages of this paper (FILE.pdf: an assembly "
                             "guide, then the tiles); default: one page of the sheet's own "
                             "size, for a plotter")
    parser.add_argument("--overlap-mm", type=float, default=None, metavar="MM",
                        help="with --paper: how much neighbouring pages overlap, 10 to 50 "
                             "(default: 15)")
    design = parser.add_argument_group(
        "designing patterns (--design K writes FILE-1.yaml ... FILE-K.yaml, no sheet)")
    design.add_argument("--design", type=int, default=None, metavar="K",
                        help="design K patterns with disjoint marker ids, at least "
                             "--min-hamming bits apart, for one robot each")
    design.add_argument("--min-altitude", type=float, default=None, metavar="M",
                        help="lowest height above the platform with a pose, m (default: 0.5)")
    design.add_argument("--max-altitude", type=float, default=None, metavar="M",
                        help="highest height above the platform with a pose and no two "
                             "markers merged, m (default: 6)")
    design.add_argument("--platform", type=float, nargs=2, default=None,
                        metavar=("X", "Y"),
                        help="platform size along pattern x and y (y: the robot's forward), m "
                             "(default: 0.50 0.56, the paper's)")
    design.add_argument("--markers", type=int, default=None, metavar="N",
                        help="markers per pattern (default: 4)")
    design.add_argument("--dictionary", default=None, metavar="NAME",
                        help="ArUco dictionary (default: DICT_4X4_1000)")
    design.add_argument("--min-hamming", type=int, default=None, metavar="BITS",
                        help="smallest distance between any two ids of all patterns, bits, "
                             "over rotations (default: 3)")
    design.add_argument("--gap-px", type=float, default=None, metavar="PX",
                        help="smallest white gap between markers in the image at "
                             "--max-altitude, pixels (default: 2; under 1 they merge)")
    design.add_argument("--no-measure", action="store_true",
                        help="do not render and measure the designed patterns")
    parser.set_defaults(func=run)


def _output_paths(out: str) -> tuple[Path, Path]:
    """FILE.pdf and FILE.png for ``--out FILE`` (:func:`perch.pattern.sheet_paths`, the
    names :meth:`PrintSheet.save` writes). Raises :class:`OutputError` for a folder
    (``.``, ``sub/``, an existing folder)."""
    if out.endswith(("/", os.sep)) or Path(out).is_dir() or Path(out).name in ("", ".", ".."):
        raise OutputError(f"--out {out} is a folder; give a file name (FILE.pdf and FILE.png "
                          f"are written), e.g. --out {os.path.join(out, 'pattern')}")
    return sheet_paths(out)


def run(args: argparse.Namespace) -> int:
    if args.design is not None:
        from perch.commands.pattern_design import run_design

        return run_design(args)
    stray = [f"--{name.replace('_', '-')}" for name in DESIGN_OPTIONS
             if getattr(args, name) not in (None, False)]
    if stray:
        print(f"perch pattern: {', '.join(stray)}: only with --design K", file=sys.stderr)
        return 2
    if args.dpi is None:
        args.dpi = 300
    if args.margin_mm is None:
        args.margin_mm = 10.0
    if args.overlap_mm is not None and args.paper is None:
        print("perch pattern: --overlap-mm is for tiled pages; give --paper a4, letter or a3",
              file=sys.stderr)
        return 2
    try:
        paths = _output_paths(args.out)
        prepare_output_files(paths, overwrite=args.overwrite)
    except OutputError as exc:
        print(f"perch pattern: {exc}", file=sys.stderr)
        return 2
    try:
        pattern = PAPER_PATTERN if args.pattern is None else load_pattern(args.pattern)
    except PatternError as exc:
        print(f"perch pattern: {exc}", file=sys.stderr)
        return 2
    margin_mm = float(args.margin_mm)
    if not (math.isfinite(margin_mm) and 0.0 <= margin_mm <= 1000.0):
        print(f"perch pattern: --margin-mm must be from 0 to 1000, got {args.margin_mm}",
              file=sys.stderr)
        return 2
    try:
        sheet = print_sheet(pattern, dpi=args.dpi, margin_m=margin_mm / 1000.0)
    except ValueError as exc:
        print(f"perch pattern: --{exc}", file=sys.stderr)
        return 2
    tiled = None
    if args.paper is not None:
        overlap_mm = 15.0 if args.overlap_mm is None else float(args.overlap_mm)
        try:
            tiled = tile_sheet(sheet, args.paper, overlap_m=overlap_mm / 1000.0)
        except ValueError as exc:
            option = "--overlap-mm" if str(exc).startswith("overlap") else "--paper"
            print(f"perch pattern: {option}: {exc}", file=sys.stderr)
            return 2
    try:
        pdf_path, png_path = sheet.save(paths[0])
        if tiled is not None:
            tiled.save(pdf_path)  # replaces the single page just written
    except OSError as exc:
        print(f"perch pattern: cannot write {exc.filename or args.out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    width_px, height_px = sheet.size_px
    if tiled is None:
        pdf_what = f"{sheet.width_m * 1000:.1f} x {sheet.height_m * 1000:.1f} mm"
    else:
        pdf_what = (f"an assembly guide and {len(tiled.tiles)} tiles on {args.paper} "
                    f"({tiled.rows} rows x {tiled.cols} cols, overlap {overlap_mm:g} mm) of "
                    f"the {sheet.width_m * 1000:.1f} x {sheet.height_m * 1000:.1f} mm sheet")
    print(f"wrote {pdf_path} and {png_path}: {pdf_what}, PNG {width_px} x {height_px} px at "
          f"{sheet.dpi} dpi, markers {', '.join(str(i) for i in pattern.ids)} of "
          f"{pattern.dictionary}. Print at 100 % and check that the scale bar is 10 cm.")
    return 0
