"""``perch pattern``: the printed sheet gives back the layout when detected."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from perch.cli import main
from perch.pattern import PAPER_PATTERN, Marker, Pattern, print_sheet

INCH_M = 0.0254


def pdf_page_size_pt(path: Path) -> tuple[float, float]:
    boxes = re.findall(rb"/MediaBox\s*\[\s*0\s+0\s+([\d.]+)\s+([\d.]+)\s*\]", path.read_bytes())
    assert len(boxes) == 1, f"expected one page, found {len(boxes)}"
    return float(boxes[0][0]), float(boxes[0][1])


def red_cross_origin_px(rgb: np.ndarray) -> tuple[float, float]:
    """Pixel (u, v) where the red x and y axes cross, from the red pixels alone."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    red = (r > 150) & (g < 90) & (b < 90)
    rows, cols = np.nonzero(red)
    # The horizontal axis fills one row band, the vertical axis one column band.
    row_counts = np.bincount(rows, minlength=rgb.shape[0])
    col_counts = np.bincount(cols, minlength=rgb.shape[1])
    band_rows = np.nonzero(row_counts > 0.5 * row_counts.max())[0]
    band_cols = np.nonzero(col_counts > 0.5 * col_counts.max())[0]
    v = np.average(band_rows, weights=row_counts[band_rows])
    u = np.average(band_cols, weights=col_counts[band_cols])
    return float(u), float(v)


def detect_layout(png: Path, pattern: Pattern, dpi: int,
                  ) -> tuple[dict[int, tuple[float, float, float]], tuple[float, float]]:
    """Each detected marker's centre (x, y) and side (m) relative to the red cross."""
    rgb = np.asarray(Image.open(png).convert("RGB"))
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(pattern.aruco_dictionary(), params)
    corners, ids, _ = detector.detectMarkers(gray)
    assert ids is not None, "no marker detected in the PNG"
    u0, v0 = red_cross_origin_px(rgb)
    m_per_px = INCH_M / dpi
    layout = {}
    for marker_corners, marker_id in zip(corners, ids.ravel(), strict=True):
        uv = marker_corners.reshape(4, 2).astype(float)
        x = (uv[:, 0] - u0) * m_per_px
        y = -(uv[:, 1] - v0) * m_per_px
        edges = np.linalg.norm(np.roll(uv, -1, axis=0) - uv, axis=1) * m_per_px
        layout[int(marker_id)] = (float(x.mean()), float(y.mean()), float(edges.mean()))
    return layout, (u0, v0)


@pytest.mark.parametrize("dpi", [pytest.param(300, marks=pytest.mark.slow), 150])
def test_printed_sheet_gives_back_the_layout(tmp_path, capsys, dpi):
    out = tmp_path / "sheet.pdf"
    argv = ["pattern", "--out", str(out)] + ([] if dpi == 300 else ["--dpi", str(dpi)])
    assert main(argv) == 0
    pdf, png = tmp_path / "sheet.pdf", tmp_path / "sheet.png"
    assert pdf.is_file() and png.is_file()
    assert f"wrote {pdf} and {png}" in capsys.readouterr().out

    # True scale: PDF page (points) and PNG (pixels at the DPI) are the same physical size.
    width_pt, height_pt = pdf_page_size_pt(pdf)
    with Image.open(png) as image:
        width_px, height_px = image.size
        # PNG stores whole pixels per metre: 150 dpi is kept as 5906 px/m = 150.012 dpi.
        assert image.info["dpi"] == pytest.approx((dpi, dpi), rel=1e-4)
    assert width_pt / 72 == pytest.approx(width_px / dpi, abs=1e-6)
    assert height_pt / 72 == pytest.approx(height_px / dpi, abs=1e-6)
    sheet = print_sheet(PAPER_PATTERN, dpi=dpi)
    assert width_pt / 72 * INCH_M == pytest.approx(sheet.width_m, abs=1e-7)
    assert height_pt / 72 * INCH_M == pytest.approx(sheet.height_m, abs=1e-7)

    layout, (u0, v0) = detect_layout(png, PAPER_PATTERN, dpi)
    assert sorted(layout) == sorted(PAPER_PATTERN.ids)
    for marker_id, (x, y, side) in layout.items():
        marker = PAPER_PATTERN.by_id[marker_id]
        assert abs(x - marker.x_m) < 0.5e-3, f"id {marker_id}: x {x} vs {marker.x_m}"
        assert abs(y - marker.y_m) < 0.5e-3, f"id {marker_id}: y {y} vs {marker.y_m}"
        assert abs(side - marker.side_m) < 0.5e-3, f"id {marker_id}: side {side}"
    # The red cross sits where the sheet says the origin is.
    x_min, _, _, y_max = sheet.extent_m
    m_per_px = INCH_M / dpi
    assert x_min + (u0 + 0.5) * m_per_px == pytest.approx(0.0, abs=0.5e-3)
    assert y_max - (v0 + 0.5) * m_per_px == pytest.approx(0.0, abs=0.5e-3)


def test_custom_pattern_file_and_any_extension(tmp_path):
    pattern_file = tmp_path / "mine.csv"
    pattern_file.write_text("id,side_m,x_m,y_m\n3,0.05,-0.04,0.0\n700,0.03,0.03,0.02\n")
    pattern = Pattern((Marker(3, 0.05, -0.04, 0.0), Marker(700, 0.03, 0.03, 0.02)))
    assert main(["pattern", "--out", str(tmp_path / "mine.v2"), "--pattern", str(pattern_file),
                 "--dpi", "200", "--margin-mm", "12"]) == 0
    png = tmp_path / "mine.v2.png"
    assert (tmp_path / "mine.v2.pdf").is_file() and png.is_file()
    layout, _ = detect_layout(png, pattern, 200)
    assert sorted(layout) == [3, 700]
    for marker_id, (x, y, side) in layout.items():
        marker = pattern.by_id[marker_id]
        assert (x, y, side) == pytest.approx((marker.x_m, marker.y_m, marker.side_m), abs=0.5e-3)
    # A small pattern still gets a sheet wide enough for the 10 cm scale bar.
    with Image.open(png) as image:
        assert image.size[0] / 200 * INCH_M > 0.12


def test_png_extension_writes_both(tmp_path):
    assert main(["pattern", "--out", str(tmp_path / "a.PNG"), "--dpi", "50"]) == 0
    assert (tmp_path / "a.pdf").is_file() and (tmp_path / "a.png").is_file()


def test_invalid_pattern_file_is_reported_by_name(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("markers:\n - {id: 5, side_m: 0.1, x_m: 0, y_m: 0}\n"
                   " - {id: 5, side_m: 0.1, x_m: 1, y_m: 0}\n")
    assert main(["pattern", "--out", str(tmp_path / "x"), "--pattern", str(bad)]) != 0
    err = capsys.readouterr().err
    assert str(bad) in err and "duplicate id" in err
    assert not (tmp_path / "x.pdf").exists() and not (tmp_path / "x.png").exists()


def test_missing_pattern_file_is_reported_by_name(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    assert main(["pattern", "--out", str(tmp_path / "x"), "--pattern", str(missing)]) != 0
    err = capsys.readouterr().err
    assert str(missing) in err and "cannot read" in err


@pytest.mark.parametrize(("option", "value", "match"),
                         [("--dpi", "5", "dpi"), ("--margin-mm", "-1", "margin-mm"),
                          ("--margin-mm", "nan", "margin-mm")])
def test_bad_options(tmp_path, capsys, option, value, match):
    assert main(["pattern", "--out", str(tmp_path / "x"), option, value]) == 2
    assert match in capsys.readouterr().err


def test_unwritable_output_is_reported(tmp_path, capsys):
    target = tmp_path / "no" / "such" / "dir" / "sheet"
    assert main(["pattern", "--out", str(target), "--dpi", "50"]) == 2
    assert f"the folder {target.parent} does not exist" in capsys.readouterr().err


def test_existing_files_are_not_replaced_without_overwrite(tmp_path, capsys):
    (tmp_path / "thesis.png").write_bytes(b"someone's figure")
    out = str(tmp_path / "thesis.pdf")
    assert main(["pattern", "--out", out, "--dpi", "50"]) == 2
    err = capsys.readouterr().err
    assert "thesis.png already exist" in err and "--overwrite" in err
    assert (tmp_path / "thesis.png").read_bytes() == b"someone's figure"
    assert not (tmp_path / "thesis.pdf").exists()
    assert main(["pattern", "--out", out, "--dpi", "50", "--overwrite"]) == 0
    assert (tmp_path / "thesis.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("name", [".", "sub/", "existing"])
def test_a_folder_as_out_is_refused(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "existing").mkdir()
    assert main(["pattern", "--out", name, "--dpi", "50"]) == 2
    err = capsys.readouterr().err
    assert f"--out {name} is a folder; give a file name" in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.glob("*.p*")) == []  # no sub.pdf beside the folder


def test_out_is_required(capsys):
    with pytest.raises(SystemExit) as info:
        main(["pattern"])
    assert info.value.code == 2
    assert "--out" in capsys.readouterr().err
