"""perch pattern --design: k patterns that cannot be confused (issue 16, part 1)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perch.camera import CameraModel
from perch.cli import main
from perch.evaluation.pattern_range import measure_pattern
from perch.pattern import PAPER_PATTERN, load_pattern
from perch.pattern_design import (
    MERGE_GAP_PX,
    DesignRequest,
    PatternDesignError,
    design_patterns,
    hamming_distance,
    merge_altitude_m,
    min_gap_m,
    mission_heights_m,
    mission_heights_problem,
    view_height_m,
    write_pattern,
)

CAMERA = CameraModel.paper_default()
FOCAL_PX = float(max(CAMERA.camera_matrix[0, 0], CAMERA.camera_matrix[1, 1]))


def _bits(dictionary: str, marker_id: int) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[marker_id:marker_id + 1],
                                                    d.markerSize)


def _distance(dictionary: str, a: int, b: int) -> int:
    """Bits differing between a and each rotation of b, the smallest (ArUco's rule)."""
    bits_a, bits_b = _bits(dictionary, a), _bits(dictionary, b)
    return min(int((bits_a != np.rot90(bits_b, r)).sum()) for r in range(4))


def _check_design(request: DesignRequest) -> None:
    design = design_patterns(request, CAMERA)
    assert len(design.patterns) == request.count
    ids = [i for p in design.patterns for i in p.ids]
    assert len(ids) == len(set(ids)) == request.count * request.markers  # disjoint
    distances = [_distance(request.dictionary, a, b)
                 for k, a in enumerate(ids) for b in ids[k + 1:]]
    if distances:
        assert min(distances) >= request.min_hamming
        assert min(distances) == design.min_hamming
    bound_m = request.gap_px * request.max_altitude_m / FOCAL_PX
    for pattern in design.patterns:
        assert pattern.dictionary == request.dictionary
        assert len(pattern.markers) == request.markers
        assert pattern.narrow_gaps() == []  # every gap >= one module of the smaller
        if request.markers > 1:
            assert min_gap_m(pattern)[0] >= bound_m - 1e-9
            assert merge_altitude_m(pattern, CAMERA) >= request.gap_px * request.max_altitude_m
        x0, y0, x1, y1 = pattern.bounds_m()
        half_x, half_y = request.platform_m[0] / 2, request.platform_m[1] / 2
        assert -half_x + request.edge_m - 1e-9 <= x0 and x1 <= half_x - request.edge_m + 1e-9
        assert -half_y + request.edge_m - 1e-9 <= y0 and y1 <= half_y - request.edge_m + 1e-9
        # the largest marker keeps 1.75 px modules at the top altitude
        cells = pattern.marker_bits + 2
        largest = max(m.side_m for m in pattern.markers)
        assert largest * FOCAL_PX / request.max_altitude_m / cells >= 1.75 - 1e-9
    # Same layout for every robot: only the ids differ.
    layouts = {tuple((m.side_m, m.x_m, m.y_m) for m in p.markers) for p in design.patterns}
    assert len(layouts) == 1


def test_hamming_distance_is_arucos_over_rotations():
    for a, b in [(0, 1), (55, 168), (227, 946), (3, 979), (10, 10)]:
        assert hamming_distance("DICT_4X4_1000", a, b) == _distance("DICT_4X4_1000", a, b)
        assert hamming_distance("DICT_4X4_1000", a, b) == hamming_distance("DICT_4X4_1000", b, a)
    assert hamming_distance("DICT_5X5_250", 7, 7) == 0


def test_three_designed_patterns_meet_the_request():
    _check_design(DesignRequest(3))
    _check_design(DesignRequest(3, min_hamming=6, max_altitude_m=10.0))
    _check_design(DesignRequest(2, markers=5, dictionary="DICT_5X5_250", min_hamming=8))


@settings(derandomize=True, deadline=None, max_examples=30)
@given(count=st.integers(1, 5), markers=st.integers(1, 6),
       max_altitude_m=st.floats(1.0, 16.0), min_altitude_m=st.floats(0.2, 0.9),
       width=st.floats(0.2, 1.2), length=st.floats(0.2, 1.2), min_hamming=st.integers(1, 6))
def test_any_design_is_valid_or_refused_with_a_reason(count, markers, max_altitude_m,
                                                      min_altitude_m, width, length,
                                                      min_hamming):
    request = DesignRequest(count, min_altitude_m=min_altitude_m,
                            max_altitude_m=max_altitude_m, platform_m=(width, length),
                            markers=markers, min_hamming=min_hamming)
    try:
        _check_design(request)
    except PatternDesignError as exc:
        assert any(option in str(exc) for option in
                   ("--max-altitude", "--min-altitude", "--min-hamming", "--platform"))


def test_designed_files_load_without_a_warning(tmp_path):
    design = design_patterns(DesignRequest(3), CAMERA)
    for k, pattern in enumerate(design.patterns):
        path = write_pattern(pattern, tmp_path / f"p{k}.yaml", comment="designed\nfor a test")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert load_pattern(path) == pattern


@pytest.mark.parametrize("changes, option", [
    ({"max_altitude_m": 30.0}, "--max-altitude"),
    ({"min_altitude_m": 0.2}, "--min-altitude"),
    ({"count": 20, "min_hamming": 7}, "--min-hamming"),
    ({"platform_m": (0.05, 0.05)}, "--platform"),
])
def test_an_impossible_request_is_refused_naming_the_option(changes, option):
    with pytest.raises(PatternDesignError, match=option):
        design_patterns(DesignRequest(**{"count": 3, **changes}), CAMERA)


@pytest.mark.parametrize("changes", [{"count": 0}, {"markers": 0}, {"min_hamming": 17},
                                     {"min_altitude_m": 7.0}, {"platform_m": (0.5, math.nan)},
                                     {"dictionary": "DICT_9X9"}, {"gap_px": -1.0}])
def test_a_bad_request_value_is_named(changes):
    with pytest.raises(PatternDesignError):
        DesignRequest(**{"count": 3, **changes})


def test_table_1_merges_where_the_issue_says_and_a_design_does_not():
    # Table 1's 2.95 mm between 55 and 168 is one pixel at f * 2.95 mm: about 1.84 m.
    gap, a, b = min_gap_m(PAPER_PATTERN)
    assert (a, b) == (55, 168) and gap == pytest.approx(0.00295)
    assert merge_altitude_m(PAPER_PATTERN, CAMERA) == pytest.approx(
        FOCAL_PX * 0.00295 / MERGE_GAP_PX)
    assert 1.7 < merge_altitude_m(PAPER_PATTERN, CAMERA) < 1.95
    designed = design_patterns(DesignRequest(3), CAMERA).patterns[0]
    # Rendered with blur and noise, Table 1's two are lost together above the rule's
    # height (found at 1.6 m, not at 2.9 m, for every seed tried); the design's closest two
    # are still both found at 2.9 m, and both patterns give a pose throughout.
    heights = (1.6, 2.9)
    paper = measure_pattern(PAPER_PATTERN, camera=CAMERA, heights_m=heights)
    ours = measure_pattern(designed, camera=CAMERA, heights_m=heights)
    assert paper.pair_seen_up_to_m == 1.6
    assert ours.pair_seen_up_to_m == 2.9
    assert paper.posed_heights_m == ours.posed_heights_m == heights


def test_a_design_gives_a_pose_over_its_altitude_range():
    request = DesignRequest(1, min_altitude_m=0.5, max_altitude_m=6.0)
    pattern = design_patterns(request, CAMERA).patterns[0]
    measured = measure_pattern(pattern, camera=CAMERA, heights_m=(0.5, 6.0))
    assert measured.posed_heights_m == (0.5, 6.0)


def test_perch_pattern_design_writes_files_perch_pattern_prints(tmp_path, capsys):
    out = tmp_path / "fleet"
    assert main(["pattern", "--design", "2", "--out", str(out), "--no-measure"]) == 0
    text = capsys.readouterr().out
    assert "fleet-1.yaml" in text and "Table 1" in text and "merge above 1.84 m" in text
    first, second = load_pattern(tmp_path / "fleet-1.yaml"), load_pattern(tmp_path / "fleet-2.yaml")
    heights = mission_heights_m(first, CAMERA)  # what to fly them with, said
    assert (f"mission: {{marker_min_height_m: {max(heights['marker_min_height_m'], 0.35):g}, "
            f"final_gate_height_m: {max(heights['final_gate_height_m'], 0.5):g}}}") in text
    assert not set(first.ids) & set(second.ids)
    assert main(["pattern", "--pattern", str(tmp_path / "fleet-1.yaml"),
                 "--out", str(tmp_path / "sheet"), "--dpi", "50"]) == 0
    assert (tmp_path / "sheet.pdf").exists()
    # An existing design is not replaced without --overwrite.
    assert main(["pattern", "--design", "2", "--out", str(out), "--no-measure"]) == 2
    assert "fleet-1.yaml" in capsys.readouterr().err
    assert main(["pattern", "--design", "2", "--out", str(out), "--no-measure",
                 "--overwrite"]) == 0


@pytest.mark.parametrize("argv, said", [
    (["--min-altitude", "1"], "--min-altitude: only with --design"),
    (["--design", "2", "--paper", "a4"], "--paper do not apply to --design"),
    (["--design", "2", "--dpi", "50"], "--dpi do not apply to --design"),
    (["--design", "0"], "count must be a whole number >= 1"),
    (["--design", "2", "--max-altitude", "40"], "--max-altitude 40 m needs"),
    (["--design", "2", "--min-altitude", "3", "--max-altitude", "2"],
     "min_altitude_m 3 must be under max_altitude_m 2"),
])
def test_bad_design_options_exit_2_with_one_line(tmp_path, capsys, argv, said):
    assert main(["pattern", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------- the heights a pattern allows

FLEET_1 = load_pattern(Path(__file__).parent.parent / "perch/data/patterns/fleet-1.yaml")


def _poses(pattern, height_m: float, aside_xy_m: tuple[float, float] = (0.0, 0.0),
           yaw_deg: float = 0.0) -> bool:
    """A level view rendered at ``height_m`` above the pattern, the camera ``aside_xy_m``
    from its origin and turned ``yaw_deg``: does the estimator give a pose?"""
    from scipy.spatial.transform import Rotation

    from perch.geometry import transform_from
    from perch.messages import Attitude
    from perch.sim.render import Renderer
    from perch.vision import PoseEstimator

    renderer = Renderer(CAMERA, pattern, platform_size_m=(0.5, 0.56))
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.4])
    R_w_b = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T_w_b = transform_from(R_w_b, [aside_xy_m[0], aside_xy_m[1], 0.4 + height_m])
    image = renderer.render_from_body(T_w_b, T_w_p, rng=np.random.default_rng(0),
                                      noise_sigma=0.0)
    return PoseEstimator(CAMERA, pattern).process(image, Attitude(0.0, 0.0, 0.0)).estimate \
        is not None


@pytest.mark.parametrize("pattern", [PAPER_PATTERN, FLEET_1], ids=["table1", "fleet-1"])
def test_view_height_is_where_the_rendered_pattern_starts_giving_a_pose(pattern) -> None:
    # The independent truth: perch's renderer and estimator. Level and centred, a pose 5 %
    # above the height, none 10 % below it (no marker is whole in the image there).
    h = view_height_m(pattern, CAMERA)
    assert _poses(pattern, 1.05 * h)
    assert not _poses(pattern, 0.9 * h)
    # 8 cm off, in any of eight directions and with the UAV turned along either of the
    # pattern's axes: a pose at the height for that offset (a bound, the narrower half
    # of the view both ways: along the wider one the pattern is seen lower).
    h8 = view_height_m(pattern, CAMERA, offset_m=0.08)
    assert h8 > h + 0.15
    sides = [(0.08 * math.cos(a), 0.08 * math.sin(a)) for a in np.radians(range(0, 360, 45))]
    assert all(_poses(pattern, h8, aside, yaw) for aside in sides for yaw in (0.0, 90.0))
    assert not all(_poses(pattern, 0.6 * h8, aside) for aside in sides)


def test_the_mission_heights_of_table_1_are_perchs_defaults_and_the_fleets_higher() -> None:
    from perch.mission.config import MissionConfig

    defaults = MissionConfig()
    table1 = mission_heights_m(PAPER_PATTERN, CAMERA)
    assert table1["marker_min_height_m"] <= defaults.marker_min_height_m
    assert table1["final_gate_height_m"] <= defaults.final_gate_height_m
    assert mission_heights_problem(PAPER_PATTERN, CAMERA, defaults) == ""
    assert mission_heights_m(FLEET_1, CAMERA) == {"marker_min_height_m": 0.45,
                                                  "final_gate_height_m": 0.7}
    problem = mission_heights_problem(FLEET_1, CAMERA, defaults)
    assert "marker_min_height_m 0.35 m is below 0.44 m" in problem
    assert "final_gate_height_m 0.5 m is below 0.65 m" in problem
    assert problem.endswith("set mission: {marker_min_height_m: 0.45, final_gate_height_m: 0.7}")
    # Without back-ups the gate is not climbed back to: only the lowest height is checked.
    no_backups = MissionConfig(final_backups_max=0, marker_min_height_m=0.45)
    assert mission_heights_problem(FLEET_1, CAMERA, no_backups) == ""
    raised = MissionConfig(marker_min_height_m=0.45, final_gate_height_m=0.7)
    assert mission_heights_problem(FLEET_1, CAMERA, raised) == ""
    # Measured from the landing point: landing off the origin, on the side away from the
    # markers, needs more height.
    far = MissionConfig(marker_min_height_m=0.45, final_gate_height_m=0.7, land_y_m=0.2)
    assert "marker_min_height_m 0.45 m is below" in mission_heights_problem(FLEET_1, CAMERA, far)
