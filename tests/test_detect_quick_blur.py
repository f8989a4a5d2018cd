"""The quick full-image search under motion blur (issue 14): its one narrow threshold
window sees only a blurred marker's edges; ``quick_search_half_size`` adds a pass on
the half-size image, which finds what the full three-window search finds."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import T_w_p_default, renderer
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.vision import DetectorConfig, EstimatorConfig, PoseEstimator

CAMERA = CameraModel.paper_default()
# (height m, x m, y m, yaw rad, motion blur (dx, dy) px)
BLURRED = [(0.5, 0.0, 0.02, 0.4, (-2.4, 7.4)), (0.5, 0.03, 0.05, 2.0, (7.7, 7.7)),
           (0.8, -0.02, 0.0, 1.0, (5.4, 4.4)), (1.2, 0.01, 0.03, -1.0, (-4.9, 5.3)),
           (2.0, 0.0, 0.0, 0.3, (0.4, -5.3)), (2.0, -0.03, 0.06, -2.5, (-5.7, 6.4))]


def _blurred_view(k: int) -> np.ndarray:
    h, x, y, yaw, blur = BLURRED[k]
    T_w_p = T_w_p_default()
    T_p_s = transform_from(Rotation.from_euler("z", yaw).as_matrix(), [x, y, h])
    return renderer(CAMERA).render(T_w_p @ T_p_s @ CAMERA.T_b_c, T_w_p, motion_blur_px=blur,
                                   noise_sigma=2.0, rng=np.random.default_rng(k))


def _detector(**kw):
    return PoseEstimator(CAMERA, config=EstimatorConfig(detector=DetectorConfig(**kw))).detector


def test_half_size_pass_finds_blurred_markers_the_full_search_finds():
    plain, half = _detector(), _detector(quick_search_half_size=True)
    missed_plain = 0
    for k in range(len(BLURRED)):
        image = _blurred_view(k)
        full = set(plain.detect_full(image).ids)
        assert full, k  # every view has a marker the full search finds
        assert set(half.detect_quick(image).ids) & full, k
        missed_plain += not set(plain.detect_quick(image).ids)
    assert missed_plain >= 3  # the full-size pass alone misses half of these


def test_half_size_quick_search_gives_the_full_search_corners():
    # Both are refined from the edges at full resolution (within half a pixel under
    # 5 to 8 px of blur, which widens the edges). Markers 227 and 946 only:
    # 55 and 168 face each other across 2.95 mm (DESIGN.md, errata).
    half = _detector(quick_search_half_size=True)
    checked = 0
    for k in range(len(BLURRED)):
        image = _blurred_view(k)
        quick = {m.marker_id: m.corners_px for m in half.detect_quick(image).markers}
        full = {m.marker_id: m.corners_px for m in half.detect_full(image).markers}
        for marker_id in set(quick) & set(full) & {227, 946}:
            assert np.abs(quick[marker_id] - full[marker_id]).max() < 0.5, (k, marker_id)
            checked += 1
    assert checked >= 3


@pytest.mark.parametrize("value", [1, "yes", None])
def test_bad_half_size_setting_is_refused_by_name(value):
    with pytest.raises(ValueError, match="quick_search_half_size"):
        DetectorConfig(quick_search_half_size=value)
