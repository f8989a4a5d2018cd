"""The tracked window's small dictionary (issue 14, fourth pass): a window looks up
only the pattern's ids (and the other robots' patterns'), not the 1000 of
DICT_4X4_1000. It must find exactly what the whole dictionary finds for those ids,
and it is refused where it would not (error correction, a marker that is a
rotation of another)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.pattern import PAPER_PATTERN
from perch.pattern_design import DesignRequest, design_patterns
from perch.sim.render import Renderer
from perch.vision.detect import MarkerDetector, window_dictionary

CAMERA = CameraModel.paper_default()


def _pattern_only(found: tuple[list[np.ndarray], list[int]], ids) -> list[tuple[int, bytes]]:
    return sorted((i, c.tobytes()) for c, i in zip(*found, strict=True) if i in ids)


@pytest.mark.parametrize("height_m", [0.5, 1.0, 2.0, 3.0, 5.0, 8.0])
def test_the_window_finds_what_the_whole_dictionary_finds(height_m):
    detector = MarkerDetector(PAPER_PATTERN)
    assert detector._window_ids is not None and detector._window_ids.tolist() == [
        55, 168, 227, 946]
    view = render_view(height_m, x_m=0.03, yaw_rad=0.7, roll_rad=0.04, noise_sigma=2.0,
                       seed=int(10 * height_m))
    found = 0
    for perimeter_px, first_window_px, passes in ((16.0, 3, 2), (30.0, 5, 1), (60.0, 13, 1)):
        whole = detector._run(view.image, perimeter_px, first_window_px, passes)
        small = detector._run(view.image, perimeter_px, first_window_px, passes, window=True)
        assert _pattern_only(small, PAPER_PATTERN.ids) == _pattern_only(whole,
                                                                         PAPER_PATTERN.ids)
        assert set(small[1]) <= set(PAPER_PATTERN.ids)
        found += len(small[1])
    assert found > 0


def test_the_window_reports_the_other_robots_markers():
    a, b = design_patterns(DesignRequest(2), CAMERA).patterns
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.4])
    T_w_other = transform_from(np.eye(3), [0.0, 0.7, 0.4])
    T_w_b = transform_from(np.eye(3), [0.0, 0.35, 2.9])
    image = Renderer(CAMERA, a).render_from_body(
        T_w_b, T_w_p, rng=np.random.default_rng(0), noise_sigma=2.0,
        others=[(Renderer(CAMERA, b), T_w_other)])
    with_foreign = MarkerDetector(a, also_ids=b.ids)._run(image, 20.0, window=True)[1]
    own_only = MarkerDetector(a)._run(image, 20.0, window=True)[1]
    whole = MarkerDetector(a)._run(image, 20.0)[1]
    assert set(b.ids) & set(whole)  # the other robot's markers are in view
    assert sorted(with_foreign) == sorted(whole)
    assert sorted(own_only) == sorted(i for i in whole if i in a.ids)


def test_refused_where_it_would_identify_differently():
    d4 = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000)
    assert window_dictionary(d4, [55, 946], 0.6) is not None
    # Error correction (DICT_6X6_250 corrects bits): a candidate nearer to another id
    # could be taken for a pattern id by the small dictionary.
    d6 = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    assert d6.maxCorrectionBits > 0
    assert window_dictionary(d6, [1, 2], 0.6) is None
    assert window_dictionary(d6, [1, 2], 0.0) is not None  # exact identification
    # A marker that is another's rotation: the whole dictionary returns the lower id.
    bits = (np.random.default_rng(0).random((4, 4)) > 0.5).astype(np.uint8)
    other = (np.random.default_rng(1).random((4, 4)) > 0.5).astype(np.uint8)
    for turns in (1, 2, 3):  # each rotation (OpenCV stores them one after the other)
        rows = [cv2.aruco.Dictionary.getByteListFromBits(np.ascontiguousarray(b))
                for b in (np.rot90(bits, turns), other, bits)]
        collide = cv2.aruco.Dictionary(np.concatenate(rows), 4, 0)
        assert window_dictionary(collide, [2], 0.6) is None, turns
        assert window_dictionary(collide, [0], 0.6) is None, turns
        assert window_dictionary(collide, [1], 0.6) is not None
        small, ids = window_dictionary(collide, [1], 0.6)  # type: ignore[misc]
        assert ids.tolist() == [1]
        assert np.array_equal(np.asarray(small.bytesList)[0], np.asarray(collide.bytesList)[1])
    # DICT_4X4_1000 has no two markers that are rotations of each other: no id refused.
    assert all(window_dictionary(d4, [i], 0.6) is not None for i in range(1000))
    # Ids outside the dictionary, or none.
    assert window_dictionary(d4, [1000], 0.6) is None
    assert window_dictionary(d4, [], 0.6) is None


def test_a_tracked_estimator_keeps_its_poses():
    # The same frames through an estimator with the small window dictionary and one
    # without (the whole dictionary everywhere): the same poses, to the bit.
    from perch.vision import PoseEstimator
    fast, plain = PoseEstimator(CAMERA), PoseEstimator(CAMERA)
    plain.detector._window_detector = plain.detector._detector
    plain.detector._window_ids = None
    strategies = set()
    for k in range(12):
        view = render_view(2.0 + 0.05 * k, x_m=0.01 * k, yaw_rad=0.1 * k,
                           roll_rad=0.03 * math.sin(k), noise_sigma=2.0, seed=k)
        a, b = fast.process(view.image, view.attitude), plain.process(view.image, view.attitude)
        strategies.add(a.detections.strategy)
        assert a.detections.strategy == b.detections.strategy
        assert a.estimate == b.estimate
    assert strategies & {"roi", "roi-up", "roi-down"}
