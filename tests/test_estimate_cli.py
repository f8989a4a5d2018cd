"""``perch estimate`` as a user runs it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scenes import render_view

from perch.cli import main
from perch.pattern import PAPER_PATTERN

SAMPLE = Path(__file__).resolve().parents[1] / "perch" / "data" / "sample_2m.png"


def _json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def test_sample_image_json_contract(capsys):
    assert main(["estimate", "--json", str(SAMPLE)]) == 0
    (obj,) = _json_lines(capsys.readouterr().out)
    assert obj["image"] == str(SAMPLE)
    assert obj["detected"] is True
    assert set(obj["markers"]) >= {227, 946}
    # The sample is rendered 2 m above the pattern, 0.10 m towards -x, yawed 35 deg.
    uav = obj["uav_in_pattern"]
    assert uav["z"] == pytest.approx(2.0, abs=0.02)
    assert uav["x"] == pytest.approx(-0.10, abs=0.01)
    assert uav["y"] == pytest.approx(0.0, abs=0.01)
    assert uav["yaw"] == pytest.approx(math.radians(35), abs=math.radians(0.5))
    pat = obj["pattern_in_stabilized"]
    assert pat["z"] == pytest.approx(-uav["z"]) and pat["yaw"] == pytest.approx(-uav["yaw"])
    assert set(pat) == {"x", "y", "z", "yaw"}


def test_roll_and_pitch_are_autopilot_degrees(tmp_path, capsys):
    """A view taken rolled 8 deg right-side-down and pitched 5 deg nose-up."""
    from perch.messages import Attitude

    att = Attitude.from_autopilot(0.0, math.radians(8), math.radians(5))
    view = render_view(2.5, roll_rad=att.roll_rad, pitch_rad=att.pitch_rad)
    path = tmp_path / "tilted.png"
    cv2.imwrite(str(path), view.image)
    assert main(["estimate", "--json", "--roll", "8", "--pitch", "5", str(path)]) == 0
    uav = _json_lines(capsys.readouterr().out)[0]["uav_in_pattern"]
    assert uav["x"] == pytest.approx(0.0, abs=0.03) and uav["y"] == pytest.approx(0.0, abs=0.03)
    assert main(["estimate", "--json", "--roll", "-8", "--pitch", "-5", str(path)]) == 0
    wrong = _json_lines(capsys.readouterr().out)[0]["uav_in_pattern"]
    assert math.hypot(wrong["x"], wrong["y"]) > 0.3


def test_colour_image_no_pattern_and_bad_files(tmp_path, capsys):
    colour = tmp_path / "colour.jpg"
    cv2.imwrite(str(colour), cv2.cvtColor(cv2.imread(str(SAMPLE)), cv2.COLOR_BGR2HSV))
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 848, 3), 90, np.uint8))
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not an image")
    good_colour = tmp_path / "good_colour.png"
    cv2.imwrite(str(good_colour), cv2.cvtColor(cv2.imread(str(SAMPLE), 0), cv2.COLOR_GRAY2BGR))
    status = main(["estimate", "--json", str(good_colour), str(garbage), str(blank),
                   str(tmp_path / "missing.png")])
    captured = capsys.readouterr()
    assert status != 0
    objs = _json_lines(captured.out)
    # One JSON object per image, as the README says: the unreadable ones carry "error".
    assert [o["image"] for o in objs] == [str(good_colour), str(garbage), str(blank),
                                          str(tmp_path / "missing.png")]
    assert objs[0]["detected"] is True and "error" not in objs[0]
    assert objs[1] == {"image": str(garbage), "detected": False, "markers": [],
                       "unknown_markers": [], "duplicates": [], "unsolved_markers": [],
                       "error": "not a readable image"}
    assert objs[2]["detected"] is False and objs[2]["markers"] == [] and "error" not in objs[2]
    assert objs[3]["error"] == "no such file"
    assert f"{garbage}: not a readable image" in captured.err
    assert f"{tmp_path / 'missing.png'}: no such file" in captured.err


def test_wrong_size_image_is_reported_by_name(tmp_path, capsys):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    assert main(["estimate", str(small), str(SAMPLE)]) == 1
    captured = capsys.readouterr()
    assert str(small) in captured.err and "320x240" in captured.err
    assert "UAV in p" in captured.out  # the good image still gave its table


def test_paper_method_and_bad_options(tmp_path, capsys):
    assert main(["estimate", "--json", "--method", "paper", str(SAMPLE)]) == 0
    assert _json_lines(capsys.readouterr().out)[0]["method"] == "paper"
    bad_pattern = tmp_path / "pattern.yaml"
    bad_pattern.write_text("markers:\n  - {id: 5, side_m: -1, x_m: 0, y_m: 0}\n")
    assert main(["estimate", "--pattern", str(bad_pattern), str(SAMPLE)]) == 2
    assert str(bad_pattern) in capsys.readouterr().err
    assert main(["estimate", "--roll", "nan", str(SAMPLE)]) == 2
    assert main(["estimate", "--camera", str(tmp_path / "none.yaml"), str(SAMPLE)]) == 2
    assert "none.yaml" in capsys.readouterr().err


@pytest.mark.parametrize("option, value", [("--roll", "1000"), ("--pitch", "-90"),
                                           ("--roll", "inf"), ("--pitch", "nan")])
def test_roll_and_pitch_must_be_finite_and_under_90_degrees(option, value, capsys):
    assert main(["estimate", option, value, str(SAMPLE)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert f"{option} must be a finite angle" in line and "< 90" in line and value in line
    assert main(["estimate", "--json", option, "-45", str(SAMPLE)]) == 0  # in range: runs
    assert _json_lines(capsys.readouterr().out)[0]["image"] == str(SAMPLE)


def test_a_wrong_size_image_gives_a_json_error_line(tmp_path, capsys):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    assert main(["estimate", "--json", str(small), str(SAMPLE)]) == 1
    first, second = _json_lines(capsys.readouterr().out)
    assert first["detected"] is False and "320x240" in first["error"]
    assert second["detected"] is True


def test_a_16_bit_image_with_one_hot_pixel_keeps_its_pattern(tmp_path, capsys):
    """A 12-bit sensor's frame in a 16-bit PNG with one saturated pixel: scaling by the
    maximum left the pattern in 16 gray levels and lost it."""
    view = render_view(2.0, yaw_rad=0.3)
    deep = view.image.astype(np.uint16) * 16  # 12-bit range
    deep[5, 7] = 65535
    path = tmp_path / "deep.png"
    assert cv2.imwrite(str(path), deep)
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert main(["estimate", "--json", str(path)]) == 0
    (obj,) = _json_lines(capsys.readouterr().out)
    assert obj["detected"] is True, obj
    assert obj["uav_in_pattern"]["z"] == pytest.approx(2.0, abs=0.02)
    assert set(obj["markers"]) >= {227, 946}


def test_duplicates_are_reported_in_json_and_the_table(tmp_path, capsys):
    view = render_view(3.0, yaw_rad=0.4, x_m=0.05)
    image = view.image.copy()
    marker = cv2.aruco.generateImageMarker(PAPER_PATTERN.aruco_dictionary(), 946, 96)
    image[10:130, 10:130] = 255
    image[22:118, 22:118] = marker
    path = tmp_path / "copy.png"
    cv2.imwrite(str(path), image)
    assert main(["estimate", "--json", str(path)]) == 0
    (obj,) = _json_lines(capsys.readouterr().out)
    assert obj["uav_in_pattern"]["z"] == pytest.approx(3.0, abs=0.05)
    (dup,) = obj["duplicates"]
    assert dup["id"] == 946 and len(dup["copies_px"]) == 2 and dup["kept_px"] is not None
    assert obj["unsolved_markers"] == []
    assert main(["estimate", str(path)]) == 0
    assert "note         : marker 946 seen 2 times: kept the copy" in capsys.readouterr().out
