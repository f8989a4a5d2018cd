"""The renderer draws the pattern where cv2.projectPoints says it is."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import R_B_C_DOWNWARD, invert_transform, transform_from
from perch.pattern import PAPER_PATTERN, Marker, Pattern
from perch.sim.render import Renderer

CAMERA = CameraModel.paper_default()
#: Detected corners agree with projectPoints within this RMS (px) per marker.
CORNER_RMS_TOL_PX = 0.5


_RENDERERS: dict[int, Renderer] = {}


def _renderer(pattern: Pattern = PAPER_PATTERN) -> Renderer:
    """One renderer per pattern for the whole module (building one takes ~0.5 s)."""
    key = id(pattern)
    if key not in _RENDERERS:
        _RENDERERS[key] = Renderer(CAMERA, pattern)
    return _RENDERERS[key]


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return _renderer()


def _camera_pose(p_w_c: np.ndarray, yaw_rad: float, roll_rad: float, pitch_rad: float,
                 ) -> np.ndarray:
    """Camera pose of a UAV at ``p_w_c`` with the given yaw, roll, pitch (body FLU)."""
    R_w_b = Rotation.from_euler("ZYX", [yaw_rad, pitch_rad, roll_rad]).as_matrix()
    return transform_from(R_w_b @ R_B_C_DOWNWARD, p_w_c)


def _detect(image: np.ndarray, pattern: Pattern) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(pattern.aruco_dictionary(), params)
    corners, ids, _ = detector.detectMarkers(image)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners, strict=True)}


def _expected_corners(T_w_c: np.ndarray, T_w_p: np.ndarray, marker: Marker) -> np.ndarray:
    T_c_p = invert_transform(T_w_c) @ T_w_p
    rvec, _ = cv2.Rodrigues(T_c_p[:3, :3])
    pts, _ = cv2.projectPoints(marker.corners_p(), rvec, T_c_p[:3, 3], CAMERA.camera_matrix,
                               CAMERA.distortion)
    return pts.reshape(4, 2)


def _random_view(rng: np.random.Generator, altitude_m: float,
                 pattern: Pattern = PAPER_PATTERN) -> tuple[np.ndarray, np.ndarray]:
    """A camera above a randomly placed, randomly turned platform, pattern in view."""
    p_w_p = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), 0.3])
    T_w_p = transform_from(Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix(),
                           p_w_p)
    tilt = math.radians(20.0)
    corners_p = np.vstack([m.corners_p() for m in pattern.markers])
    centre_p = corners_p.mean(axis=0)
    for _ in range(200):
        roll, pitch = rng.uniform(-tilt, tilt, size=2)
        yaw = rng.uniform(-np.pi, np.pi)
        R_w_c = _camera_pose(np.zeros(3), yaw, roll, pitch)[:3, :3]
        # Optical axis through a point near the pattern's centre, altitude_m above it.
        target_w = T_w_p[:3, :3] @ centre_p + p_w_p
        target_w[:2] += rng.uniform(-0.15, 0.15, size=2) * altitude_m
        axis_w = R_w_c[:, 2]
        T_w_c = transform_from(R_w_c, target_w - axis_w * altitude_m / -axis_w[2])
        T_c_p = invert_transform(T_w_c) @ T_w_p
        pts = CAMERA.project(corners_p @ T_c_p[:3, :3].T + T_c_p[:3, 3])
        margin = 10
        if (pts.min(axis=0) > margin).all() and (
                pts.max(axis=0) < [CAMERA.width_px - margin, CAMERA.height_px - margin]).all():
            return T_w_c, T_w_p
    raise AssertionError("no view with the pattern inside the image")


#: The paper's markers moved apart (same ids and sizes), so that no corner has
#: another marker within the detector's refinement window.
SPACED_PATTERN = Pattern(markers=(
    Marker(55, 0.06, -0.07, 0.18), Marker(168, 0.084, -0.07, 0.07),
    Marker(227, 0.147, 0.08, 0.09), Marker(946, 0.207, 0.0, -0.11)))
#: Corners are compared only for markers at least this large in the image (px):
#: below it cv2's corner refinement, not the renderer, limits the agreement.
MIN_SIDE_PX = 40.0


def _side_px(corners: np.ndarray) -> float:
    return float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))


@pytest.mark.parametrize("altitude_m", [0.5, 0.8, 1.2, 2.0, 3.0, 4.5, 6.0])
@pytest.mark.parametrize("pattern", [PAPER_PATTERN, SPACED_PATTERN], ids=["paper", "spaced"])
def test_detected_corners_match_projectpoints(pattern: Pattern, altitude_m: float) -> None:
    renderer = _renderer(pattern)
    # In the paper's pattern, markers 55 and 168 are 2.95 mm apart (DESIGN.md,
    # errata): their facing corners are pulled by the neighbour in the detector.
    checked_ids = set(pattern.ids) - ({55, 168} if pattern is PAPER_PATTERN else set())
    rng = np.random.default_rng(round(altitude_m * 10))
    n_checked = 0
    for _ in range(4):
        T_w_c, T_w_p = _random_view(rng, altitude_m, pattern)
        image = renderer.render(T_w_c, T_w_p)
        detected = _detect(image, pattern)
        # The solar farm's clutter may decode as other ids (the estimator ignores
        # them); none may take a pattern id far from its marker (checked below).
        detected = {i: c for i, c in detected.items() if i in pattern.ids}
        assert 946 in detected, f"large marker lost at {altitude_m} m: {sorted(detected)}"
        for marker_id, corners in detected.items():
            expected = _expected_corners(T_w_c, T_w_p, pattern.by_id[marker_id])
            assert np.abs(corners - expected).max() < 5.0, (marker_id, altitude_m)
            if marker_id not in checked_ids or _side_px(expected) < MIN_SIDE_PX:
                continue
            rms = float(np.sqrt(np.mean(np.sum((corners - expected) ** 2, axis=1))))
            assert rms < CORNER_RMS_TOL_PX, (marker_id, altitude_m, rms)
            n_checked += 1
    if altitude_m <= 2.0:
        assert n_checked >= 6, n_checked
    elif altitude_m <= 3.0:
        assert n_checked >= 1


def test_homography_matches_projectpoints(renderer: Renderer) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        T_w_c, T_w_p = _random_view(rng, rng.uniform(0.5, 6.0))
        H = renderer.image_from_plane(T_w_c, T_w_p)
        for marker in PAPER_PATTERN.markers:
            corners = marker.corners_p()
            q = np.column_stack([corners[:, :2], np.ones(4)]) @ H.T
            np.testing.assert_allclose(q[:, :2] / q[:, 2:3],
                                       _expected_corners(T_w_c, T_w_p, marker), atol=1e-6)
