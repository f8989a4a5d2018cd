"""``perch pattern --paper``: the tiled pages put back together give the single sheet.

Each page is rendered (Agg) at a known resolution, its alignment crosses are found from
their blue pixels alone, neighbouring pages are placed by their shared crosses, cut
along the cut lines and pasted as a user would tape them; the markers OpenCV detects on
the result must sit where they sit on the single-sheet image, within 0.2 mm.
"""

from __future__ import annotations

import dataclasses
import io
import re

import cv2
import numpy as np
import pytest
from PIL import Image

from perch.cli import main
from perch.pattern import (
    PAPER_PATTERN,
    PAPER_SIZES_M,
    Marker,
    Pattern,
    TiledSheet,
    print_sheet,
    tile_sheet,
)

INCH_M = 0.0254
DPI = 150
M_PER_PX = INCH_M / DPI


def rgb_of(figure, dpi: int = DPI) -> np.ndarray:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert("RGB"))


def cross_centres_px(rgb: np.ndarray) -> list[tuple[float, float]]:
    """(u, v) of each blue alignment cross: the blueness-weighted centroid of a blob."""
    r, _g, b = (rgb[..., k].astype(float) for k in range(3))
    blueness = np.clip((b - r) / 255.0, 0.0, 1.0)
    count, labels = cv2.connectedComponents((blueness > 0.15).astype(np.uint8), connectivity=8)
    centres = []
    for label in range(1, count):
        v, u = np.nonzero(labels == label)
        w = blueness[v, u]
        if len(u) > 30:  # a cross, not a stray anti-aliased pixel
            centres.append((float(np.average(u, weights=w)), float(np.average(v, weights=w))))
    return centres


def marker_corners_px(gray: np.ndarray, pattern: Pattern) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(pattern.aruco_dictionary(), params)
    corners, ids, _ = detector.detectMarkers(gray)
    assert ids is not None, "no marker detected"
    return {int(i): c.reshape(4, 2).astype(float) for c, i in zip(corners, ids.ravel(),
                                                                   strict=True)}


def stitch(tiled: TiledSheet) -> np.ndarray:
    """The tiles cut and laid on each other, placed by their crosses only (gray image)."""
    pages = {(t.row, t.col): rgb_of(t.figure) for t in tiled.tiles}
    crosses = {key: cross_centres_px(rgb) for key, rgb in pages.items()}
    page_h_px = next(iter(pages.values())).shape[0]
    bx, by, bw, bh = (value / M_PER_PX for value in tiled.content_box_m)
    box_left, box_top = bx, page_h_px - (by + bh)  # the content box in page pixels
    step = ((bw * M_PER_PX - tiled.overlap_m) / M_PER_PX,
            (bh * M_PER_PX - tiled.overlap_m) / M_PER_PX)
    offsets: dict[tuple[int, int], np.ndarray] = {(0, 0): np.zeros(2)}
    for r in range(tiled.rows):
        for c in range(tiled.cols):
            if (r, c) == (0, 0):
                continue
            base = (r, c - 1) if c > 0 else (r - 1, c)
            nominal = np.array([step[0], 0.0]) if c > 0 else np.array([0.0, step[1]])
            # a cross at pB on this page is the cross at pA = pB + nominal on the base page
            pairs = [(np.array(a), np.array(b)) for b in crosses[(r, c)] for a in crosses[base]
                     if np.linalg.norm(np.array(a) - np.array(b) - nominal) < 3e-3 / M_PER_PX]
            assert pairs, f"no shared cross between {base} and {(r, c)}"
            offsets[(r, c)] = offsets[base] + np.mean([a - b for a, b in pairs], axis=0)
    size = (int(box_top + tiled.rows * bh + 10), int(box_left + tiled.cols * bw + 10))
    canvas = np.full((*size, 3), 255, dtype=np.uint8)
    cut = tiled.overlap_m / 2 / M_PER_PX
    for (r, c), rgb in sorted(pages.items()):
        u0 = round(box_left + (cut if c > 0 else 0))
        v0 = round(box_top + (cut if r > 0 else 0))
        u1, v1 = round(box_left + bw), round(box_top + bh)
        du, dv = (round(x) for x in offsets[(r, c)])
        canvas[v0 + dv:v1 + dv, u0 + du:u1 + du] = rgb[v0:v1, u0:u1]
    return cv2.cvtColor(canvas, cv2.COLOR_RGB2GRAY)


def assert_reassembles(pattern: Pattern, paper: str, margin_m: float = 0.01,
                       overlap_m: float = 0.015) -> TiledSheet:
    sheet = print_sheet(pattern, dpi=DPI, margin_m=margin_m)
    tiled = tile_sheet(sheet, paper, overlap_m=overlap_m)
    # white paper around the single sheet: a marker at its very edge is found too
    single_gray = np.pad(cv2.cvtColor(rgb_of(sheet.figure), cv2.COLOR_RGB2GRAY), 40,
                         constant_values=255)
    single = marker_corners_px(single_gray, pattern)
    stitched = marker_corners_px(stitch(tiled), pattern)
    assert sorted(stitched) == sorted(pattern.ids) == sorted(single)
    shift = np.mean([stitched[i] - single[i] for i in pattern.ids], axis=(0, 1))
    for marker_id in pattern.ids:
        error_m = np.linalg.norm(stitched[marker_id] - shift - single[marker_id], axis=1)
        assert error_m.max() * M_PER_PX < 0.2e-3, (paper, marker_id, error_m * M_PER_PX)
    return tiled


@pytest.mark.parametrize("paper", ["a4", pytest.param("letter", marks=pytest.mark.slow),
                                   "a3"])
def test_tiles_reassemble_to_the_sheet_within_0_2_mm(paper):
    tiled = assert_reassembles(PAPER_PATTERN, paper)
    assert (tiled.rows, tiled.cols) == {"a4": (2, 2), "letter": (2, 2), "a3": (2, 1)}[paper]
    for tile in tiled.tiles:  # every page shares at least one cross with each neighbour
        assert tile.crosses_m


def test_tiles_without_margin_reassemble():
    # --margin-mm 0: markers reach the sheet's edge; the seams still end in white frame
    assert_reassembles(PAPER_PATTERN, "a4", margin_m=0.0, overlap_m=0.02)


def test_the_pdf_pages_are_the_paper_at_true_scale(tmp_path, capsys):
    assert main(["pattern", "--out", str(tmp_path / "p"), "--paper", "a4", "--dpi", "50"]) == 0
    out = capsys.readouterr().out
    assert "an assembly guide and 4 tiles on a4 (2 rows x 2 cols, overlap 15 mm)" in out
    data = (tmp_path / "p.pdf").read_bytes()
    boxes = re.findall(rb"/MediaBox\s*\[\s*0\s+0\s+([\d.]+)\s+([\d.]+)\s*\]", data)
    assert len(boxes) == 5  # the guide and 4 tiles
    width_pt, height_pt = (v / INCH_M * 72 for v in PAPER_SIZES_M["a4"])
    for w, h in boxes:
        assert (float(w), float(h)) == pytest.approx((width_pt, height_pt), abs=0.01)
    assert (tmp_path / "p.png").is_file()  # the whole sheet, as without --paper


def test_every_page_has_its_label_and_scale_bar():
    tiled = tile_sheet(print_sheet(PAPER_PATTERN, dpi=50), "a4")
    for tile in tiled.tiles:
        texts = [t.get_text() for ax in tile.figure.axes for t in ax.texts]
        assert f"row {tile.row + 1}, col {tile.col + 1}" in texts
        assert "10 cm" in texts and "0" in texts and "5" in texts
    guide = " ".join(t.get_text() for ax in tiled.guide.axes for t in ax.texts)
    assert "assembly guide (2 x 2 pages of A4)" in guide
    assert all(f"row {r}, col {c}" in guide for r in (1, 2) for c in (1, 2))
    assert "100 %" in guide


def test_the_single_sheet_stays_the_default(tmp_path):
    assert main(["pattern", "--out", str(tmp_path / "p"), "--dpi", "50"]) == 0
    boxes = re.findall(rb"/MediaBox", (tmp_path / "p.pdf").read_bytes())
    assert len(boxes) == 1


def test_crosses_never_touch_a_marker():
    sheet = print_sheet(PAPER_PATTERN, dpi=50)
    for paper in PAPER_SIZES_M:
        for tile in tile_sheet(sheet, paper).tiles:
            for x, y in tile.crosses_m:
                for m in PAPER_PATTERN.markers:
                    gap_x = abs(x - m.x_m) - m.side_m / 2
                    gap_y = abs(y - m.y_m) - m.side_m / 2
                    assert max(gap_x, gap_y) >= 4e-3 + 3e-3 - 1e-9


@pytest.mark.parametrize(("argv", "message"), [
    (["--paper", "a5"], "invalid choice: 'a5'"),
    (["--paper", "a4", "--overlap-mm", "5"], "--overlap-mm: overlap must be from 10 to 50 mm"),
    (["--paper", "a4", "--overlap-mm", "nan"], "--overlap-mm: overlap must be from 10 to 50"),
    (["--overlap-mm", "20"], "--overlap-mm is for tiled pages; give --paper"),
])
def test_bad_tiling_options_are_refused(tmp_path, capsys, argv, message):
    try:
        status = main(["pattern", "--out", str(tmp_path / "p"), "--dpi", "50", *argv])
    except SystemExit as exc:  # argparse's own refusal
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "p.pdf").exists()


def test_a_seam_inside_a_big_marker_gets_no_cross_but_every_page_some():
    big = Pattern((Marker(1, 0.6, 0.0, 0.0),), dictionary="DICT_4X4_50")
    sheet = print_sheet(big, dpi=20, margin_m=0.0)
    tiled = tile_sheet(sheet, "a3")
    assert (tiled.rows, tiled.cols) == (2, 3)
    assert all(tile.crosses_m for tile in tiled.tiles)  # the frame's ends of the seams
    middle = {(t.row, t.col): t for t in tiled.tiles}
    seam_y = middle[(0, 1)].window_m[1] + tiled.overlap_m / 2  # rows 1 and 2 of col 2
    assert not [p for p in middle[(0, 1)].crosses_m if abs(p[1] - seam_y) < 1e-9]


def test_a_page_with_no_white_spot_is_refused_by_name():
    sheet = print_sheet(PAPER_PATTERN, dpi=20)
    inked = dataclasses.replace(sheet, ink_m=((-1.0, -1.0, 1.0, 1.0),))  # ink everywhere
    with pytest.raises(ValueError, match=r"no white spot .* page of row 1, col 1; use a "):
        tile_sheet(inked, "a4")
