"""The marker pattern: Table 1, validation, file loading, rasterisation."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from perch.pattern import (
    DICTIONARIES,
    PAPER_PATTERN,
    Marker,
    Pattern,
    PatternError,
    PatternWarning,
    load_pattern,
    print_sheet,
    sheet_paths,
)

TABLE_1 = {  # id: (L_i, x_i, y_i), metres
    55: (0.06, -0.06175, 0.06175),
    168: (0.084, -0.0738, 0.1367),
    227: (0.147, 0.0735, 0.1053),
    946: (0.207, 0.0, -0.1035),
}


# --- the paper's pattern ----------------------------------------------------

def test_paper_pattern_is_table_1():
    assert PAPER_PATTERN.dictionary == "DICT_4X4_1000"
    assert PAPER_PATTERN.marker_bits == 4
    assert {m.marker_id: (m.side_m, m.x_m, m.y_m) for m in PAPER_PATTERN.markers} == TABLE_1
    assert PAPER_PATTERN.ids == (55, 168, 227, 946)
    assert PAPER_PATTERN.by_id[227].side_m == 0.147


def test_paper_pattern_gap_between_55_and_168():
    m55, m168 = PAPER_PATTERN.by_id[55], PAPER_PATTERN.by_id[168]
    top_55 = m55.corners_p()[:, 1].max()
    bottom_168 = m168.corners_p()[:, 1].min()
    assert top_55 == pytest.approx(0.09175)
    assert bottom_168 == pytest.approx(0.0947)
    assert bottom_168 - top_55 == pytest.approx(0.00295)


def test_paper_pattern_bounds():
    assert PAPER_PATTERN.bounds_m() == pytest.approx((-0.1158, -0.207, 0.147, 0.1788))


def test_corners_are_in_aruco_order():
    m = Marker(7, 0.1, 0.2, -0.3)
    corners = m.corners_p()
    # top-left, top-right, bottom-right, bottom-left of the printed marker (top = +y)
    np.testing.assert_allclose(corners, [[0.15, -0.25, 0], [0.25, -0.25, 0],
                                         [0.25, -0.35, 0], [0.15, -0.35, 0]])
    np.testing.assert_allclose(m.corners_i() + np.array([0.2, -0.3, 0.0]), corners)
    # Clockwise seen from above (+z): the signed area in the x-y plane is negative.
    x, y = corners[:, 0], corners[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(-0.01)


def test_corners_i_match_the_ippe_square_object_points():
    # SOLVEPNP_IPPE_SQUARE wants (-L/2, L/2), (L/2, L/2), (L/2, -L/2), (-L/2, -L/2).
    L = 0.084
    np.testing.assert_allclose(Marker(168, L, 0, 0).corners_i(),
                               [[-L / 2, L / 2, 0], [L / 2, L / 2, 0],
                                [L / 2, -L / 2, 0], [-L / 2, -L / 2, 0]])


def test_to_dict_round_trips_through_a_file(tmp_path):
    path = tmp_path / "paper.json"
    path.write_text(json.dumps(PAPER_PATTERN.to_dict()))
    with pytest.warns(PatternWarning, match="markers 55 and 168 are 2.95 mm apart"):
        assert load_pattern(path) == PAPER_PATTERN


def test_dictionaries_table():
    assert DICTIONARIES["DICT_4X4_1000"] == 1000
    assert DICTIONARIES["DICT_6X6_50"] == 50
    assert Pattern((Marker(3, 0.1, 0, 0),), "DICT_6X6_50").marker_bits == 6


# --- validation -------------------------------------------------------------

def two(a: Marker, b: Marker, dictionary: str = "DICT_4X4_1000") -> Pattern:
    return Pattern((a, b), dictionary)


def test_refuses_duplicate_ids():
    with pytest.raises(PatternError, match=r"marker #2 \(id 5\): duplicate id.*marker #1"):
        two(Marker(5, 0.1, 0, 0), Marker(5, 0.1, 1, 0))


@pytest.mark.parametrize(("marker_id", "dictionary"),
                         [(1000, "DICT_4X4_1000"), (-1, "DICT_4X4_1000"), (50, "DICT_4X4_50")])
def test_refuses_ids_outside_the_dictionary(marker_id, dictionary):
    with pytest.raises(PatternError, match=rf"\(id {marker_id}\): id outside {dictionary}"):
        two(Marker(1, 0.1, 0, 0), Marker(marker_id, 0.1, 1, 0), dictionary)


def test_refuses_non_integer_ids():
    with pytest.raises(PatternError, match="id must be an integer"):
        Pattern((Marker(1.5, 0.1, 0, 0),))  # type: ignore[arg-type]
    with pytest.raises(PatternError, match="id must be an integer"):
        Pattern((Marker(True, 0.1, 0, 0),))  # type: ignore[arg-type]


def test_refuses_overlapping_markers_naming_both():
    with pytest.raises(PatternError, match=r"id 3 and marker id 4 overlap by 10\.0 mm x 100\.0 mm"):
        two(Marker(3, 0.1, 0, 0), Marker(4, 0.1, 0.09, 0))


def test_refuses_markers_that_touch_or_are_closer_than_the_hard_minimum():
    # edge to edge, corner to corner, 0.5 mm apart: black borders merge, nothing is detected
    for b in (Marker(4, 0.1, 0.1, 0), Marker(4, 0.1, 0.1, 0.1), Marker(4, 0.1, 0.1005, 0)):
        with pytest.raises(PatternError, match=r"marker id 3 and marker id 4 are 0\.[0-5]0 mm "
                                               r"apart, under the 1 mm minimum"):
            two(Marker(3, 0.1, 0, 0), b)
    # 1 mm is accepted, but under one module (0.1 m / 6) it is reported as narrow
    pattern = two(Marker(3, 0.1, 0, 0), Marker(4, 0.05, 0.076, 0))
    ((a, b, gap, module),) = pattern.narrow_gaps()
    assert (a, b) == (3, 4) and gap == pytest.approx(0.001) and module == pytest.approx(0.05 / 6)
    assert two(Marker(3, 0.1, 0, 0), Marker(4, 0.05, 0.085, 0)).narrow_gaps() == []
    # diagonal neighbours: the gap is the distance between the squares' corners
    assert two(Marker(3, 0.1, 0, 0), Marker(4, 0.1, 0.1008, 0.1008)).ids == (3, 4)


def test_table_1_loads_and_reports_its_narrow_gap():
    """DESIGN.md erratum: 2.95 mm between 55 and 168, under 55's 10 mm module; still valid."""
    ((a, b, gap, module),) = PAPER_PATTERN.narrow_gaps()
    assert (a, b) == (55, 168)
    assert gap == pytest.approx(0.00295) and module == pytest.approx(0.01)


@pytest.mark.parametrize(("marker", "message"), [
    (Marker(4, 0.00001, 0.5, 0.5), r"side_m 1e-05 m is under the 10 mm"),   # 10 um
    (Marker(4, 0.009, 0.5, 0.5), r"side_m 0.009 m is under the 10 mm"),
    (Marker(4, 0.1, 3.0, 3.0), r"reaches 3.05 m from the origin, beyond the 2 m"),
    (Marker(4, 60.0, -61.75, 61.75), r"reaches 91.75 m"),                  # millimetres
])
def test_refuses_undetectable_or_implausibly_placed_markers(marker, message):
    with pytest.raises(PatternError, match=rf"marker #2 \(id 4\): {message}"):
        two(Marker(3, 0.1, 0, 0), marker)
    assert Pattern((Marker(4, 0.01, 1.995, -1.995),)).ids == (4,)  # the limits themselves


@pytest.mark.parametrize("side", [0.0, -0.1])
def test_refuses_non_positive_sizes(side):
    with pytest.raises(PatternError, match=r"marker #2 \(id 4\): side_m must be positive"):
        two(Marker(3, 0.1, 0, 0), Marker(4, side, 1, 0))


@pytest.mark.parametrize("field", ["side_m", "x_m", "y_m"])
def test_refuses_nan_and_infinite_numbers(field):
    values = {"side_m": 0.1, "x_m": 1.0, "y_m": 0.0}
    for bad in (float("nan"), float("inf")):
        values[field] = bad
        with pytest.raises(PatternError, match=rf"\(id 4\): {field} must be a finite number"):
            two(Marker(3, 0.1, 0, 0), Marker(4, **values))


def test_refuses_unknown_dictionary_and_empty_pattern():
    with pytest.raises(PatternError, match="unknown ArUco dictionary 'DICT_4X4_2000'"):
        Pattern((Marker(1, 0.1, 0, 0),), "DICT_4X4_2000")
    with pytest.raises(PatternError, match="unknown ArUco dictionary"):
        Pattern((Marker(1, 0.1, 0, 0),), ["DICT_4X4_50"])  # type: ignore[arg-type]
    with pytest.raises(PatternError, match="at least one marker"):
        Pattern(())


def test_pattern_error_is_a_value_error():
    assert issubclass(PatternError, ValueError)


# --- loading ----------------------------------------------------------------

YAML_TEXT = """\
dictionary: DICT_4X4_250
markers:
  - {id: 1, side_m: 0.1, x_m: 0.0, y_m: 0.0}
  - {id: 2, side_m: 0.05, x_m: 0.2, y_m: 0.0}
"""
EXPECTED = Pattern((Marker(1, 0.1, 0.0, 0.0), Marker(2, 0.05, 0.2, 0.0)), "DICT_4X4_250")


def test_load_yaml(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(YAML_TEXT)
    assert load_pattern(path) == EXPECTED


def test_load_json(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(EXPECTED.to_dict()))
    assert load_pattern(str(path)) == EXPECTED


def test_load_csv_with_default_dictionary(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("id,side_m,x_m,y_m\n1,0.1,0,0\n2,0.05,0.2,0\n")
    pattern = load_pattern(path)
    assert pattern == Pattern(EXPECTED.markers, "DICT_4X4_1000")
    assert all(isinstance(m.marker_id, int) for m in pattern.markers)


def test_yaml_without_dictionary_defaults_to_4x4_1000(tmp_path):
    path = tmp_path / "p.yml"
    path.write_text("markers:\n  - {id: 946, side_m: 0.2, x_m: 0, y_m: 0}\n")
    assert load_pattern(path).dictionary == "DICT_4X4_1000"


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("dup.yaml", "markers:\n - {id: 1, side_m: 0.1, x_m: 0, y_m: 0}\n"
                     " - {id: 1, side_m: 0.1, x_m: 1, y_m: 0}\n",
         r"marker #2 \(id 1\): duplicate id"),
        ("range.csv", "id,side_m,x_m,y_m\n1000,0.1,0,0\n", r"\(id 1000\): id outside"),
        ("overlap.json", json.dumps({"markers": [
            {"id": 1, "side_m": 0.1, "x_m": 0, "y_m": 0},
            {"id": 2, "side_m": 0.1, "x_m": 0.05, "y_m": 0.05}]}),
         "marker id 1 and marker id 2 overlap"),
        ("zero.yaml", "markers:\n - {id: 1, side_m: 0, x_m: 0, y_m: 0}\n",
         r"\(id 1\): side_m must be positive"),
        ("nan.yaml", "markers:\n - {id: 1, side_m: .nan, x_m: 0, y_m: 0}\n",
         r"\(id 1\): side_m must be a finite number"),
        ("key.yaml", "markers:\n - {id: 1, side_m: 0.1, x_m: 0, y_m: 0, z_m: 0}\n",
         r"marker #1: unknown key\(s\) \['z_m'\]"),
        ("missing.yaml", "markers:\n - {id: 1, side_m: 0.1, x_m: 0}\n",
         r"marker #1: missing key\(s\) \['y_m'\]"),
        ("top.yaml", "markers: []\ncolour: red\n", r"unknown key\(s\) \['colour'\]"),
        ("nomarkers.yaml", "dictionary: DICT_4X4_50\n", "expected a mapping with a 'markers'"),
        ("notlist.yaml", "markers: {id: 1}\n", "'markers' must be a list"),
        ("row.yaml", "markers:\n - 5\n", "marker #1: expected a mapping"),
        ("badid.csv", "id,side_m,x_m,y_m\nfive,0.1,0,0\n", "marker #1: invalid literal"),
        ("badnum.csv", "id,side_m,x_m,y_m\n5,wide,0,0\n", "marker #1: could not convert"),
        ("extra.csv", "id,side_m,x_m,y_m\n5,0.1,0,0,9\n", "marker #1: more values"),
        ("short.csv", "id,side_m,x_m,y_m\n5,0.1,0\n", "marker #1: "),
        ("empty.csv", "", "at least one marker"),
        ("empty.yaml", "", "expected a mapping"),
        ("garbage.yaml", "markers: [1, 2\n", "not valid YAML"),
        ("garbage.json", "{markers: ", "not valid JSON"),
        ("dict.yaml", "dictionary: DICT_9X9\nmarkers:\n - {id: 1, side_m: 0.1, x_m: 0, y_m: 0}\n",
         "unknown ArUco dictionary 'DICT_9X9'"),
    ],
)
def test_bad_files_are_refused_naming_file_and_entry(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(PatternError, match=match) as info:
        load_pattern(path)
    assert str(info.value).startswith(f"{path}: ")


def test_missing_and_binary_files(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(PatternError, match=f"{missing}: cannot read"):
        load_pattern(missing)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(PatternError, match=f"{binary}: not UTF-8 text"):
        load_pattern(binary)


# --- render -----------------------------------------------------------------

def test_render_pixel_convention():
    # 1 px = 1 mm; marker 60 mm (6 cells of 10 mm) centred at (0.04, 0.03).
    pattern = Pattern((Marker(946, 0.06, 0.04, 0.03),))
    image, extent = pattern.render(1000.0, extent_m=(0.0, 0.0, 0.1, 0.08))
    assert image.shape == (80, 100) and image.dtype == np.uint8
    assert extent == pytest.approx((0.0, 0.0, 0.1, 0.08))
    # x from 0.01 to 0.07 -> columns 10..69; y from 0 to 0.06 -> rows 20..79 (y_max = 0.08).
    dark = np.argwhere(image < 128)
    assert dark[:, 1].min() == 10 and dark[:, 1].max() == 69
    assert dark[:, 0].min() == 20 and dark[:, 0].max() == 79
    assert np.all(image[:, :10] == 255) and np.all(image[:, 70:] == 255)
    assert np.all(image[:20] == 255)
    # The black border is one cell (10 px) wide on every side.
    assert np.all(image[20:30, 10:70] == 0) and np.all(image[20:80, 60:70] == 0)
    # Pixel (u, v) centre at x = x_min + (u + 0.5) / px_per_m, y = y_max - (v + 0.5) / px_per_m:
    # the marker's inner bits match the dictionary's, top row first.
    bits = cv2.aruco.generateImageMarker(pattern.aruco_dictionary(), 946, 6, borderBits=1)
    np.testing.assert_array_equal(image[25:80:10, 15:70:10], bits)


def test_render_is_detected_with_the_right_corners():
    px_per_m = 4000.0
    image, (x0, _, _, y1) = PAPER_PATTERN.render(
        px_per_m, extent_m=(-0.15, -0.24, 0.18, 0.21))
    detector = cv2.aruco.ArucoDetector(PAPER_PATTERN.aruco_dictionary())
    corners, ids, _ = detector.detectMarkers(image)
    assert ids is not None and sorted(ids.ravel().tolist()) == sorted(PAPER_PATTERN.ids)
    for marker_corners, marker_id in zip(corners, ids.ravel(), strict=True):
        expected = PAPER_PATTERN.by_id[int(marker_id)].corners_p()[:, :2]
        # cv2 corners are on the outer boundary of the dark pixels' centres.
        uv = marker_corners.reshape(4, 2)
        xy = np.column_stack([x0 + (uv[:, 0] + 0.5) / px_per_m, y1 - (uv[:, 1] + 0.5) / px_per_m])
        np.testing.assert_allclose(xy, expected, atol=1.5 / px_per_m)


def test_render_default_extent_rounds_out_to_whole_pixels():
    image, extent = PAPER_PATTERN.render(1000.0)
    x0, y0, x1, y1 = extent
    assert (x0, y1) == pytest.approx((-0.1158, 0.1788))
    assert image.shape == (round((y1 - y0) * 1000), round((x1 - x0) * 1000))
    assert x1 >= 0.147 and y0 <= -0.207


def test_render_clips_and_skips_sub_pixel_markers():
    pattern = Pattern((Marker(1, 1.0, 0.0, 0.0), Marker(2, 0.01, 1.5, 0.0)))
    image, _ = pattern.render(50.0, extent_m=(0.0, -0.5, 1.7, 0.5))
    assert image.shape == (50, 85)
    # Only the right half of marker 1 is in view; its right border is x in [0.333, 0.5].
    assert np.all(image[:, 17:25] == 0)
    assert np.all(image[:, 25:] == 255)    # marker 2 is 0.5 px wide: not drawn


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_render_refuses_bad_scale(bad):
    with pytest.raises(ValueError, match="px_per_m"):
        PAPER_PATTERN.render(bad)


# --- print sheet (drawing; the command's test checks the files) -----------

def test_print_sheet_layout():
    sheet = print_sheet(PAPER_PATTERN, dpi=100, margin_m=0.01)
    x0, y0, x1, y1 = sheet.extent_m
    bx0, by0, bx1, by1 = PAPER_PATTERN.bounds_m()
    assert x0 == pytest.approx(bx0 - 0.01) and y1 == pytest.approx(by1 + 0.01)
    assert x1 >= bx1 + 0.01 and y0 < by0 - 0.05  # room for the scale bar and caption
    width_px, height_px = sheet.size_px
    assert width_px == pytest.approx(sheet.width_m / 0.0254 * 100, abs=1e-6)
    assert height_px == pytest.approx(sheet.height_m / 0.0254 * 100, abs=1e-6)
    w_in, h_in = sheet.figure.get_size_inches()
    assert (w_in * 0.0254, h_in * 0.0254) == pytest.approx((sheet.width_m, sheet.height_m))
    texts = "\n".join(t.get_text() for t in sheet.figure.axes[0].texts)
    assert "DICT_4X4_1000" in texts and "Print at 100 %" in texts and "10 cm" in texts
    for m in PAPER_PATTERN.markers:
        assert f"id {m.marker_id}: side {m.side_m * 1000:.2f} mm" in texts


@pytest.mark.parametrize(("dpi", "margin_m"),
                         [(0, 0.01), (5, 0.01), (300.5, 0.01), (True, 0.01),
                          (300, -0.001), (300, float("nan"))])
def test_print_sheet_refuses_bad_arguments(dpi, margin_m):
    with pytest.raises(ValueError, match=r"dpi|margin_m"):
        print_sheet(PAPER_PATTERN, dpi=dpi, margin_m=margin_m)


def test_print_sheet_covers_the_markers_not_the_origin():
    far = Pattern((Marker(7, 0.1, 1.5, 1.5),))  # one marker 2 m from the origin
    sheet = print_sheet(far, dpi=50)
    x0, y0, x1, y1 = sheet.extent_m
    assert x0 < 1.45 and x1 > 1.55 and y1 > 1.55 and y0 < 1.45  # the marker is on the page
    assert sheet.width_m < 0.2 and sheet.height_m < 0.3           # and the page is small
    assert not x0 <= 0.0 <= x1                                    # the origin is not
    texts = [t.get_text() for t in sheet.figure.axes[0].texts]
    assert any("origin is off this page" in t for t in texts)
    assert not sheet.figure.axes[0].lines  # no red axes drawn off the page
    paper = print_sheet(PAPER_PATTERN, dpi=50)  # Table 1 holds its origin: axes drawn
    assert paper.figure.axes[0].lines
    assert any("crossing at its origin" in t.get_text() for t in paper.figure.axes[0].texts)


def test_narrow_gap_in_a_file_warns_naming_the_file_and_markers(tmp_path):
    path = tmp_path / "close.yaml"
    path.write_text("markers:\n  - {id: 1, side_m: 0.06, x_m: 0, y_m: 0}\n"
                    "  - {id: 2, side_m: 0.06, x_m: 0.065, y_m: 0}\n")
    with pytest.warns(PatternWarning, match=rf"{path}: markers 1 and 2 are 5.00 mm apart, "
                                            r"under one module \(10.00 mm\)"):
        load_pattern(path)


@pytest.mark.parametrize(("base", "pdf", "png"), [
    ("sheet", "sheet.pdf", "sheet.png"), ("out/sheet.PDF", "out/sheet.pdf", "out/sheet.png"),
    ("a.png", "a.pdf", "a.png"), ("mine.v2", "mine.v2.pdf", "mine.v2.png")])
def test_sheet_paths_are_the_files_save_and_the_cli_write(base: str, pdf: str, png: str,
                                                           tmp_path: Path) -> None:
    from perch.commands.pattern import _output_paths

    assert sheet_paths(base) == (Path(pdf), Path(png)) == _output_paths(base)
    sheet = print_sheet(PAPER_PATTERN, dpi=20)
    (tmp_path / base).parent.mkdir(exist_ok=True)
    written = sheet.save(tmp_path / base)
    assert written == sheet_paths(tmp_path / base) and all(p.is_file() for p in written)
