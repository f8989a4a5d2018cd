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
from perch.sim.ground import GroundError, GroundTexture, default_ground, make_ground
from perch.sim.render import Renderer, RenderError, motion_blur_kernel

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


# ---------------------------------------------------------------------------
# Exact geometry of the warped textures, checked on the images themselves


SQUARE_M = 0.16


def _checker_ground(square_texels: int = 16, squares: int = 8) -> GroundTexture:
    """A black-and-white checkerboard tile, 1 cm texels, squares 0.16 m, corners at
    multiples of 0.16 m in the world."""
    n = square_texels * squares
    idx = np.arange(n) // square_texels
    board = ((idx[:, None] + idx[None, :]) % 2 * 200 + 28).astype(np.uint8)
    return GroundTexture(board, 0.01)


@pytest.mark.parametrize("altitude_m", [0.7, 1.5, 3.0])
def test_ground_checker_corners_are_where_projectpoints_puts_them(altitude_m: float) -> None:
    # Far from the origin (wrapping many tiles), turned and tilted; at these
    # altitudes the ground is drawn on a 2x or 4x coarser canvas and upsampled.
    renderer = Renderer(CAMERA, ground=_checker_ground())
    rng = np.random.default_rng(7)
    for _ in range(3):
        T_w_c = _camera_pose(np.array([1234.5, -987.6, altitude_m]), rng.uniform(-np.pi, np.pi),
                             *np.radians(rng.uniform(-15, 15, size=2)))
        image = renderer.render(T_w_c, None)
        # World checker corners in view, at least 6 px from the image border.
        T_c_w = invert_transform(T_w_c)
        centre_w = T_w_c[:3, 3] + T_w_c[:3, 2] * altitude_m
        grid = np.arange(-25, 26) * SQUARE_M
        gx, gy = np.meshgrid(np.round(centre_w[0] / SQUARE_M) * SQUARE_M + grid,
                             np.round(centre_w[1] / SQUARE_M) * SQUARE_M + grid)
        points_w = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        points_c = points_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        expected = CAMERA.project(points_c[points_c[:, 2] > 0])
        inside = ((expected > 12) & (expected < [CAMERA.width_px - 13, CAMERA.height_px - 13]))
        expected = expected[inside.all(axis=1)]
        assert len(expected) >= 10
        # The refinement window must cover the corner's blur (a magnified texel).
        half_window = max(4, round(1.5 * 0.01 * CAMERA.camera_matrix[0, 0] / altitude_m))
        found = cv2.cornerSubPix(image, expected.astype(np.float32).reshape(-1, 1, 2).copy(),
                                 (half_window, half_window), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
        error = np.linalg.norm(found.reshape(-1, 2) - expected, axis=1)
        assert np.median(error) < 0.06 and error.max() < 0.25, (altitude_m, error.max())


def _edge_offsets_px(image: np.ndarray, H: np.ndarray, marker: Marker) -> np.ndarray:
    """Signed distance (px) from each projected edge of a marker to the image's
    mid-gray crossing, sampled along the edge's normal at 7 points per edge."""
    from scipy.ndimage import map_coordinates

    def project(p: np.ndarray) -> np.ndarray:
        q = H @ np.array([p[0], p[1], 1.0])
        return q[:2] / q[2]

    corners = marker.corners_p()[:, :2]
    offsets = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        normal_p = np.array([b[1] - a[1], a[0] - b[0]]) / np.linalg.norm(b - a)
        for t in np.linspace(0.2, 0.8, 7):
            p0 = project(a + t * (b - a))
            direction = project(a + t * (b - a) + 1e-3 * normal_p) - p0
            direction /= np.linalg.norm(direction)
            s = np.linspace(-4.0, 4.0, 161)
            pts = p0 + s[:, None] * direction
            profile = map_coordinates(image.astype(float), [pts[:, 1], pts[:, 0]], order=1)
            mid = (25.0 + 230.0) / 2.0  # ink and board gray levels
            crossings = np.nonzero(np.diff(np.sign(profile - mid)))[0]
            j = crossings[np.argmin(np.abs(s[crossings]))]
            step = (mid - profile[j]) / (profile[j + 1] - profile[j]) * (s[1] - s[0])
            offsets.append(s[j] + step)
    return np.array(offsets)


def test_marker_edges_lie_on_their_projected_lines() -> None:
    renderer = Renderer(CAMERA, ground=GroundTexture.uniform(128))
    rng = np.random.default_rng(3)
    marker = PAPER_PATTERN.by_id[946]
    for altitude_m in (0.5, 1.0, 2.0, 4.0):
        for _ in range(2):
            T_w_c, T_w_p = _random_view(rng, altitude_m)
            image = renderer.render(T_w_c, T_w_p)
            offsets = _edge_offsets_px(image, renderer.image_from_plane(T_w_c, T_w_p), marker)
            assert abs(offsets.mean()) < 0.08 and np.abs(offsets).max() < 0.2, (
                altitude_m, offsets.mean(), np.abs(offsets).max())


# ---------------------------------------------------------------------------
# Poses the simulator will produce: horizon in view, platform behind the camera


def test_horizon_in_view_gives_sky_and_ground(renderer: Renderer) -> None:
    # Nose down 80 deg: the downward camera looks backwards, just below the horizon.
    T_w_c = _camera_pose(np.array([5.0, 5.0, 2.0]), 0.3, math.radians(80.0), 0.1)
    T_w_p = transform_from(np.eye(3), [5.0, 3.0, 0.3])
    image = renderer.render(T_w_c, T_w_p)
    assert image.shape == (CAMERA.height_px, CAMERA.width_px) and image.dtype == np.uint8
    sky = image == renderer.sky_gray
    assert 0.2 < sky.mean() < 0.8
    # Straight up: only sky.
    T_up = _camera_pose(np.array([5.0, 5.0, 2.0]), 0.0, math.radians(180.0), 0.0)
    assert np.all(renderer.render(T_up, T_w_p) == renderer.sky_gray)


def test_platform_behind_the_camera_is_not_drawn(renderer: Renderer) -> None:
    T_w_c = _camera_pose(np.array([0.0, 0.0, 2.0]), 0.0, math.radians(60.0), 0.0)
    # The camera looks backwards (-x): a platform far ahead (+x) is behind it.
    T_w_p = transform_from(np.eye(3), [5.0, 0.0, 0.3])
    np.testing.assert_array_equal(renderer.render(T_w_c, T_w_p), renderer.render(T_w_c, None))


def test_platform_partly_behind_the_camera_is_clipped_exactly() -> None:
    ground = GroundTexture.uniform(60)
    tiny = Pattern(markers=(Marker(946, 0.01, 0.2, 0.2),))  # a tiny marker in a corner
    renderer = Renderer(CAMERA, tiny, ground=ground, board_gray=230, sky_gray=200)
    rng = np.random.default_rng(5)
    for _ in range(5):
        # Camera 5 cm above the board's top, pitched 50-80 deg: the board reaches
        # behind the camera.
        T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.3])
        T_w_c = _camera_pose(np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.35]),
                             rng.uniform(-np.pi, np.pi), math.radians(rng.uniform(50, 80)), 0.0)
        image = renderer.render(T_w_c, T_w_p)
        # Expected: a pixel shows the board where its ray meets the board's plane
        # in front of the camera inside the board, else the ground.
        T_p_c = invert_transform(T_w_p) @ T_w_c
        xs, ys = np.meshgrid(np.arange(CAMERA.width_px), np.arange(CAMERA.height_px))
        rays_c = np.stack([xs, ys, np.ones_like(xs)], axis=-1) @ np.linalg.inv(
            CAMERA.camera_matrix).T
        rays_p = rays_c @ T_p_c[:3, :3].T
        lam = -T_p_c[2, 3] / rays_p[..., 2]
        hit = T_p_c[:3, 3] + lam[..., None] * rays_p
        board = (lam > 0) & (np.abs(hit[..., 0]) < 0.25) & (np.abs(hit[..., 1]) < 0.28)
        ground_hit = (rays_c @ T_w_c[:3, :3].T)[..., 2] < 0
        # Away from outlines (2 px), pixels are exactly board, ground or sky.
        def away(mask: np.ndarray) -> np.ndarray:
            return cv2.erode(mask.astype(np.uint8), np.ones((5, 5))) > 0

        near_marker = (np.abs(hit[..., 0] - 0.2) < 0.02) & (np.abs(hit[..., 1] - 0.2) < 0.02)
        assert away(board).any()
        assert np.all(image[away(board & ~near_marker)] == 230)
        assert np.all(image[away(~board & ground_hit)] == 60)
        assert np.all(image[away(~board & ~ground_hit)] == 200)


def test_camera_below_the_platform_and_ground_is_sane(renderer: Renderer) -> None:
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.3])
    T_w_c = _camera_pose(np.array([0.0, 0.0, 0.2]), 0.0, 0.0, 0.0)  # under the board's top
    image = renderer.render(T_w_c, T_w_p)
    np.testing.assert_array_equal(image, renderer.render(T_w_c, None))
    underground = renderer.render(_camera_pose(np.array([0.0, 0.0, -1.0]), 0.0, 0.0, 0.0), None)
    assert np.all(underground == round(renderer.ground.mean_gray))


def test_render_from_body_uses_the_camera_mounting(renderer: Renderer) -> None:
    T_w_b = transform_from(Rotation.from_euler("ZYX", [0.4, 0.1, -0.05]).as_matrix(),
                           [1.0, 2.0, 2.5])
    T_w_p = transform_from(np.eye(3), [1.1, 2.0, 0.3])
    np.testing.assert_array_equal(renderer.render_from_body(T_w_b, T_w_p),
                                  renderer.render(T_w_b @ CAMERA.T_b_c, T_w_p))


# ---------------------------------------------------------------------------
# Lens distortion


def test_distorted_camera_corners_match_projectpoints() -> None:
    K = CAMERA.camera_matrix
    camera = CameraModel(K, np.array([-0.12, 0.05, 0.001, -0.0008, 0.0]), 848, 480)
    renderer = Renderer(camera, SPACED_PATTERN)
    rng = np.random.default_rng(11)
    n_checked = 0
    for altitude_m in (0.6, 1.0, 1.5):
        for _ in range(3):
            T_w_c, T_w_p = _random_view(rng, altitude_m, SPACED_PATTERN)
            image = renderer.render(T_w_c, T_w_p)
            T_c_p = invert_transform(T_w_c) @ T_w_p
            rvec, _ = cv2.Rodrigues(T_c_p[:3, :3])
            for marker_id, corners in _detect(image, SPACED_PATTERN).items():
                expected, _ = cv2.projectPoints(SPACED_PATTERN.by_id[marker_id].corners_p(),
                                                rvec, T_c_p[:3, 3], K, camera.distortion)
                expected = expected.reshape(4, 2)
                if _side_px(expected) < MIN_SIDE_PX:
                    continue
                rms = float(np.sqrt(np.mean(np.sum((corners - expected) ** 2, axis=1))))
                assert rms < CORNER_RMS_TOL_PX, (marker_id, altitude_m, rms)
                n_checked += 1
    assert n_checked >= 15


def test_distorted_lens_map_round_trips_through_projectpoints_without_undistortpointsiter(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # OpenCV 5 has no cv2.undistortPointsIter: the renderer must not need it.
    monkeypatch.delattr(cv2, "undistortPointsIter", raising=False)
    distortion = np.array([-0.2, 0.04, 0.001, -0.0008, 0.0])
    camera = CameraModel(CAMERA.camera_matrix, distortion, 848, 480)
    renderer = Renderer(camera)
    assert renderer._remap is not None
    ideal = cv2.convertMaps(*renderer._remap, cv2.CV_32FC2)[0].astype(np.float64)
    # Each distorted pixel's ideal position, distorted again by OpenCV's own model,
    # lands back on that pixel (to the map's 1/32 px fixed point).
    rays = np.column_stack([ideal.reshape(-1, 2), np.ones(ideal.size // 2)]) \
        @ np.linalg.inv(renderer._K_ideal).T
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera.camera_matrix,
                                distortion)
    xs, ys = np.meshgrid(np.arange(848.0), np.arange(480.0))
    error = np.linalg.norm(back.reshape(-1, 2) - np.column_stack([xs.ravel(), ys.ravel()]),
                           axis=1)
    assert error.max() < 0.05, error.max()


def test_distortion_bends_the_ground_as_projectpoints_says() -> None:
    # Checker corners over the whole image, the periphery included, where a
    # k1 = -0.2 lens moves them by up to ~25 px.
    distortion = np.array([-0.2, 0.04, 0.0, 0.0, 0.0])
    camera = CameraModel(CAMERA.camera_matrix, distortion, 848, 480)
    renderer = Renderer(camera, ground=_checker_ground())
    altitude_m = 2.0
    T_w_c = _camera_pose(np.array([10.03, 20.05, altitude_m]), 0.2, 0.05, -0.03)
    image = renderer.render(T_w_c, None)
    T_c_w = invert_transform(T_w_c)
    grid = np.arange(-30, 31) * SQUARE_M
    gx, gy = np.meshgrid(10.08 + grid, 20.0 + grid)
    points_c = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)]) @ T_c_w[:3, :3].T \
        + T_c_w[:3, 3]
    expected = camera.project(points_c)
    ideal = CAMERA.project(points_c)
    inside = ((expected > 12) & (expected < [camera.width_px - 13, camera.height_px - 13]))
    expected, ideal = expected[inside.all(axis=1)], ideal[inside.all(axis=1)]
    assert np.linalg.norm(expected - ideal, axis=1).max() > 15.0  # the lens matters here
    found = cv2.cornerSubPix(image, expected.astype(np.float32).reshape(-1, 1, 2).copy(),
                             (5, 5), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
    error = np.linalg.norm(found.reshape(-1, 2) - expected, axis=1)
    assert np.median(error) < 0.06 and error.max() < 0.25, error.max()


# ---------------------------------------------------------------------------
# Effects


def test_effects_are_deterministic_for_a_seed(renderer: Renderer) -> None:
    T_w_c, T_w_p = _random_view(np.random.default_rng(2), 2.0)
    kwargs = {"noise_sigma": 4.0, "motion_blur_px": (5.0, -2.0), "exposure_gain": 1.3,
              "exposure_offset": -10.0}
    a = renderer.render(T_w_c, T_w_p, rng=np.random.default_rng(42), **kwargs)
    b = renderer.render(T_w_c, T_w_p, rng=np.random.default_rng(42), **kwargs)
    c = renderer.render(T_w_c, T_w_p, rng=np.random.default_rng(43), **kwargs)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_noise_has_the_requested_sigma(renderer: Renderer) -> None:
    flat = np.full((480, 848), 120, np.uint8)
    noisy = renderer.apply_effects(flat, rng=np.random.default_rng(0), noise_sigma=5.0)
    residual = noisy.astype(float) - 120.0
    assert abs(residual.mean()) < 0.05
    assert abs(residual.std() - math.sqrt(5.0**2 + 1.0 / 12.0)) < 0.05  # + rounding


def test_exposure_scales_offsets_and_saturates(renderer: Renderer) -> None:
    ramp = np.tile(np.arange(256, dtype=np.uint8), (4, 1))
    out = renderer.apply_effects(ramp, exposure_gain=2.0, exposure_offset=-20.0)
    expected = np.clip(np.arange(256) * 2.0 - 20.0, 0, 255)
    np.testing.assert_array_equal(out[0], expected.astype(np.uint8))
    np.testing.assert_array_equal(renderer.apply_effects(ramp), ramp)


@pytest.mark.parametrize("blur_px", [(6.0, 0.0), (0.0, 3.5), (4.0, -3.0)])
def test_motion_blur_spreads_a_dot_along_the_vector(renderer: Renderer,
                                                    blur_px: tuple[float, float]) -> None:
    kernel = motion_blur_kernel(blur_px)
    assert abs(float(kernel.sum()) - 1.0) < 1e-6
    dot = np.zeros((61, 61), np.uint8)
    dot[30, 30] = 255
    blurred = renderer.apply_effects(dot, motion_blur_px=blur_px).astype(float)
    ys, xs = np.mgrid[:61, :61]
    w = blurred / blurred.sum()
    cx, cy = (w * xs).sum(), (w * ys).sum()
    assert abs(cx - 30) < 0.15 and abs(cy - 30) < 0.15
    d = np.array(blur_px) / np.linalg.norm(blur_px)
    along = (xs - cx) * d[0] + (ys - cy) * d[1]
    across = -(xs - cx) * d[1] + (ys - cy) * d[0]
    length = float(np.linalg.norm(blur_px))
    # A uniform segment of length L has variance L^2 / 12 (+ bilinear spread).
    assert abs(math.sqrt((w * along**2).sum()) - length / math.sqrt(12)) < 0.35
    assert math.sqrt((w * across**2).sum()) < 0.6


# ---------------------------------------------------------------------------
# Bad input


def test_bad_settings_are_refused_with_the_field_named() -> None:
    with pytest.raises(RenderError, match="platform_size_m"):
        Renderer(CAMERA, platform_size_m=(0.2, 0.2))
    with pytest.raises(RenderError, match="board_gray"):
        Renderer(CAMERA, board_gray=300)
    with pytest.raises(RenderError, match="pattern_m_per_texel"):
        Renderer(CAMERA, pattern_m_per_texel=0.0)


def test_bad_requests_are_refused(renderer: Renderer) -> None:
    T_w_c, T_w_p = _random_view(np.random.default_rng(0), 2.0)
    with pytest.raises(RenderError, match="rng"):
        renderer.render(T_w_c, T_w_p, noise_sigma=2.0)
    with pytest.raises(RenderError, match="noise_sigma"):
        renderer.render(T_w_c, T_w_p, rng=np.random.default_rng(0), noise_sigma=-1.0)
    with pytest.raises(RenderError, match="motion_blur_px"):
        renderer.render(T_w_c, T_w_p, motion_blur_px=(math.nan, 0.0))
    with pytest.raises(ValueError, match="transform"):
        renderer.render(np.eye(3), T_w_p)


# ---------------------------------------------------------------------------
# Ground textures


@pytest.mark.parametrize("kind", ["solar_farm", "grass"])
def test_ground_is_seeded_and_tiles_seamlessly(kind: str) -> None:
    a = make_ground(kind, np.random.default_rng(0), size_m=5.12)  # type: ignore[arg-type]
    b = make_ground(kind, np.random.default_rng(0), size_m=5.12)  # type: ignore[arg-type]
    c = make_ground(kind, np.random.default_rng(1), size_m=5.12)  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.image, b.image)
    assert not np.array_equal(a.image, c.image)
    image = a.image.astype(float)
    # The step across the seam is no larger than steps inside the tile.
    for axis in (0, 1):
        inside = np.abs(np.diff(image, axis=axis)).mean()
        seam = np.abs(np.take(image, 0, axis=axis) - np.take(image, -1, axis=axis)).mean()
        assert seam < 1.3 * inside, (axis, seam, inside)
    assert a.size_m == pytest.approx((5.12, 5.12))


def test_solar_farm_has_dark_panels_and_light_ground() -> None:
    ground = default_ground("solar_farm", seed=0)
    image = ground.image.astype(float)
    y_m = ground.size_m[1] - (np.arange(image.shape[0]) + 0.5) * ground.m_per_texel
    in_row = np.mod(y_m - 0.3 * 5.12, 5.12) < 2.0  # rows start 0.3 pitch north of y = 0
    assert image[in_row].mean() < 80 < image[~in_row].mean()


def test_bad_ground_is_refused() -> None:
    with pytest.raises(GroundError, match="size_m"):
        make_ground("grass", np.random.default_rng(0), size_m=0.05)
    with pytest.raises(GroundError, match="kind"):
        make_ground("sand", np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(GroundError, match="m_per_texel"):
        GroundTexture(np.zeros((4, 4), np.uint8), -1.0)
