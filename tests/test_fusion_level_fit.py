"""The gravity-aided board fit (``fit_level_pattern``): exact corners give the pose
back, and corners that cannot be fitted get a clear error, never a NaN pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.geometry import invert_transform, rotation_s_b, transform_from
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN
from perch.vision.fusion import fit_level_pattern, level_transform

CAMERA = CameraModel.paper_default()
POINTS_P = np.vstack([m.corners_p() for m in PAPER_PATTERN.markers])


def _corners_px(T_s_p: np.ndarray, T_s_c: np.ndarray) -> np.ndarray:
    T_c_p = invert_transform(T_s_c) @ T_s_p
    return CAMERA.project(POINTS_P @ T_c_p[:3, :3].T + T_c_p[:3, 3])


@pytest.mark.parametrize(("height_m", "yaw_rad", "roll_rad", "pitch_rad"),
                         [(0.6, 0.3, 0.0, 0.0), (2.0, -2.5, 0.1, -0.05), (8.0, 1.0, -0.2, 0.15)])
def test_exact_corners_give_the_pose_back(height_m, yaw_rad, roll_rad, pitch_rad):
    T_s_c = transform_from(rotation_s_b(Attitude(0.0, roll_rad, pitch_rad)),
                           [0.0, 0.0, 0.0]) @ CAMERA.T_b_c
    T_s_p = level_transform(yaw_rad, np.array([0.05 * height_m, -0.03, -height_m]))
    fitted, residuals_px = fit_level_pattern(POINTS_P, _corners_px(T_s_p, T_s_c), CAMERA, T_s_c)
    np.testing.assert_allclose(fitted, T_s_p, atol=1e-9)
    assert residuals_px.shape == (len(POINTS_P),) and residuals_px.max() < 1e-6


def test_corners_that_cannot_be_fitted_are_refused():
    T_s_c = transform_from(np.eye(3), [0.0, 0.0, 0.0]) @ CAMERA.T_b_c
    pixels = _corners_px(level_transform(0.2, np.array([0.0, 0.0, -2.0])), T_s_c)
    bad = pixels.copy()
    bad[3, 1] = math.nan
    with pytest.raises(ValueError, match="corner pixels must be finite"):
        fit_level_pattern(POINTS_P, bad, CAMERA, T_s_c)
    # The camera looking up (rolled 180 degrees): every ray points above the horizon.
    T_up = transform_from(rotation_s_b(Attitude(0.0, math.pi, 0.0)), [0.0, 0.0, 0.0]) @ CAMERA.T_b_c
    with pytest.raises(ValueError, match="below the horizon"):
        fit_level_pattern(POINTS_P, pixels, CAMERA, T_up)
