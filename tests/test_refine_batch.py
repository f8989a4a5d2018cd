"""The edge refinement of all corners of all markers in one batch (issue 14, fourth
pass) against a plain per-edge loop written from its description: half-level
crossings across each edge, a principal-axis line per edge, adjacent lines
intersected. The batch must give the loop's corners (to rounding) for any number
of markers, alone or together, and keep the corners where the loop does."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import invert_transform, rotation_s_b, transform_from
from perch.pattern import PAPER_PATTERN
from perch.vision.refine import refine_corners_from_edges, refine_markers_from_edges

CAMERA = CameraModel.paper_default()


def _loop_refine(gray: np.ndarray, corners: np.ndarray, cells: int = 6) -> np.ndarray:
    """One marker (4, 2), edge by edge, sample by sample."""
    fractions = np.linspace(0.12, 0.88, 16)
    unit = np.linspace(-1.0, 1.0, 17)
    side = np.mean([np.linalg.norm(corners[(k + 1) % 4] - corners[k]) for k in range(4)])
    cell = side / cells
    reach = min(0.5 * cell, 8.0)
    centre = corners.mean(axis=0)
    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        direction = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-direction[1], direction[0]])
        if normal @ ((a + b) / 2 - centre) < 0:
            normal = -normal
        points = []
        for f in fractions:
            base = a + f * (b - a)
            samples = (base + np.outer(unit * reach, normal)).astype(np.float32)
            profile = cv2.remap(gray, samples[:, 0:1], samples[:, 1:2], cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).ravel().astype(float)
            dark, light = profile[:2].mean(), profile[-2:].mean()
            level = (dark + light) / 2
            above = np.nonzero(profile >= level)[0]
            if light - dark <= 20 or above[0] == 0:
                continue
            i = above[0]
            frac = (level - profile[i - 1]) / max(profile[i] - profile[i - 1], 1e-9)
            points.append(base + (unit[i - 1] + frac * (unit[1] - unit[0])) * reach * normal)
        if len(points) < 4:
            return corners.copy()
        pts = np.array(points)
        mean = pts.mean(axis=0)
        _, vectors = np.linalg.eigh(np.cov((pts - mean).T))
        lines.append((mean, vectors[:, -1]))
    refined = np.empty((4, 2))
    for k in range(4):
        (p, dp), (q, dq) = lines[k - 1], lines[k]
        t = np.linalg.solve(np.column_stack([dp, -dq]), q - p)[0]
        refined[k] = p + t * dp
    if cell < 1.5 or np.abs(refined - corners).max() > max(1.5, 0.5 * cell):
        return corners.copy()
    return refined


def _true_corners(view) -> np.ndarray:
    T_s_c = transform_from(rotation_s_b(view.attitude), [0.0, 0.0, 0.0]) @ CAMERA.T_b_c
    T_c_p = invert_transform(T_s_c) @ view.T_s_p
    return np.array([CAMERA.project(m.corners_p() @ T_c_p[:3, :3].T + T_c_p[:3, 3])
                     for m in PAPER_PATTERN.markers])


@pytest.mark.parametrize(("height_m", "seed"), [(0.6, 0), (1.5, 1), (3.0, 2), (6.0, 3)])
def test_batch_gives_the_per_edge_loop_corners(height_m, seed):
    rng = np.random.default_rng(seed)
    view = render_view(height_m, x_m=0.01, y_m=-0.02, yaw_rad=0.4 + seed, roll_rad=0.05,
                       pitch_rad=-0.04, noise_sigma=2.0, seed=seed)
    truth = _true_corners(view)
    inside = [(c >= 10).all() and (c < (CAMERA.width_px - 10, CAMERA.height_px - 10)).all()
              for c in truth]
    start = truth[inside] + rng.normal(0.0, 1.0, truth[inside].shape)
    batch = refine_markers_from_edges(view.image, start, 6)
    moved = 0
    for k in range(len(start)):
        loop = _loop_refine(view.image, start[k])
        np.testing.assert_allclose(batch[k], loop, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(refine_corners_from_edges(view.image, start[k]), batch[k])
        moved += not np.array_equal(batch[k], start[k])
    assert moved >= 1  # the refinement did refine (not only kept the corners)


def test_kept_corners_too_small_or_flat():
    gray = np.full((60, 60), 128, np.uint8)  # no edge anywhere: no contrast
    square = np.array([[10.0, 10.0], [40.0, 10.0], [40.0, 40.0], [10.0, 40.0]])
    tiny = np.array([[5.0, 5.0], [7.0, 5.0], [7.0, 7.0], [5.0, 7.0]])  # cell 0.33 px
    out = refine_markers_from_edges(gray, np.array([square, tiny]), 6)
    np.testing.assert_array_equal(out, [square, tiny])
    assert refine_markers_from_edges(gray, np.zeros((0, 4, 2)), 6).shape == (0, 4, 2)


def test_batch_refines_towards_the_true_corners():
    view = render_view(1.2, yaw_rad=math.radians(25), noise_sigma=2.0, seed=7)
    truth = _true_corners(view)[[2, 3]]  # 227 and 946, white all around
    rng = np.random.default_rng(7)
    start = truth + rng.uniform(-2.0, 2.0, truth.shape)
    refined = refine_markers_from_edges(view.image, start, 6)
    assert np.abs(refined - truth).max() < 0.3 < np.abs(start - truth).max()
