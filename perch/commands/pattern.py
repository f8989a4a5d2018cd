"""``perch pattern``: write the marker pattern as a print-ready PDF and PNG at true scale.

``--out FILE`` names both files (FILE.pdf and FILE.png); an existing one is not replaced
without ``--overwrite`` and a folder is refused (:mod:`perch.commands.outputs`). Exit
status: 0, 1 for a pattern file that cannot be read, 2 for a bad option or output name.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from perch.commands.outputs import OutputError, prepare_output_files
from perch.pattern import PAPER_PATTERN, PatternError, load_pattern, print_sheet


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "pattern",
        help="write a print-ready marker pattern (PDF and PNG, true scale)",
        description="Write the marker pattern at true scale with its origin cross (red x and "
                    "y axes), a 10 cm scale bar and a caption. Both FILE.pdf (vector, page = "
                    "physical size) and FILE.png (at --dpi, DPI in the metadata) are written, "
                    "whatever extension FILE has (.pdf or .png is replaced, any other is kept). "
                    "Print at 100 % and check the scale bar.",
    )
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="output name; FILE.pdf and FILE.png are both written (not a "
                             "folder); existing ones are refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace FILE.pdf and FILE.png if they exist")
    parser.add_argument("--pattern", type=Path, metavar="FILE",
                        help="pattern file (YAML, JSON or CSV: id, side_m, x_m, y_m); "
                             "default: the paper's Table 1")
    parser.add_argument("--dpi", type=int, default=300,
                        help="resolution of the PNG in dots per inch (default: 300)")
    parser.add_argument("--margin-mm", type=float, default=10.0, metavar="M",
                        help="white margin around the markers in millimetres (default: 10)")
    parser.set_defaults(func=run)


def _output_paths(out: str) -> tuple[Path, Path]:
    """FILE.pdf and FILE.png for ``--out FILE``, named as :meth:`PrintSheet.save` names
    them (a ``.pdf`` or ``.png`` suffix is replaced, any other kept). Raises
    :class:`OutputError` for a folder (``.``, ``sub/``, an existing folder)."""
    if out.endswith(("/", os.sep)) or Path(out).is_dir() or Path(out).name in ("", ".", ".."):
        raise OutputError(f"--out {out} is a folder; give a file name (FILE.pdf and FILE.png "
                          f"are written), e.g. --out {os.path.join(out, 'pattern')}")
    base = Path(out)
    if base.suffix.lower() in (".pdf", ".png"):
        base = base.with_suffix("")
    return base.with_name(base.name + ".pdf"), base.with_name(base.name + ".png")


def run(args: argparse.Namespace) -> int:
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
    try:
        pdf_path, png_path = sheet.save(paths[0])
    except OSError as exc:
        print(f"perch pattern: cannot write {exc.filename or args.out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    width_px, height_px = sheet.size_px
    print(f"wrote {pdf_path} and {png_path}: {sheet.width_m * 1000:.1f} x "
          f"{sheet.height_m * 1000:.1f} mm, PNG {width_px} x {height_px} px at {sheet.dpi} dpi, "
          f"markers {', '.join(str(i) for i in pattern.ids)} of {pattern.dictionary}. "
          f"Print at 100 % and check that the scale bar is 10 cm.")
    return 0
