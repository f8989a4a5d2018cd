"""Sub-pixel marker corners from their edges.

OpenCV's ``CORNER_REFINE_SUBPIX`` looks for a saddle point, but the outer
corner of a black square on white is not a saddle: on a blurred image its
estimate is pulled 0.2 to 0.4 px into the marker, which makes every marker
look smaller and the pattern farther (about 1 % of the height at 4 m).
``CORNER_REFINE_APRILTAG`` is unbiased but costs tens of milliseconds.

This module refines the four corners of a detected marker the way AprilTag
does, at a fraction of the cost: along each edge, sample the image across
the edge, find where the intensity crosses half-way between the black border
and the white surround (unbiased for any symmetric blur), fit a line to those
points, and intersect adjacent lines. Corners are in pixel-centre coordinates
(OpenCV).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["refine_corners_from_edges", "refine_markers_from_edges"]

_FRACTIONS = np.linspace(0.12, 0.88, 16)
# Samples across an edge, over +-reach: the reach is half a cell, at most
# _MAX_REACH_PX, so the samples are at most 1 px apart. (With 9 samples over half
# a cell they were 2.5 to 9 px apart below 1 m: the half-level crossing,
# interpolated between samples that far apart, depended on where the edge fell
# between them, corner RMS 0.3 px at 1 m and 1 to 2.7 px at 0.35 to 0.6 m.)
_N_OFFSETS = 17
_MAX_REACH_PX = 8.0
_UNIT = np.linspace(-1.0, 1.0, _N_OFFSETS)  # offsets across an edge, in units of its reach
_NEXT = np.array([1, 2, 3, 0])  # corner k+1 (np.roll(-1) over the 4 corners, without its cost)
_PREV = np.array([3, 0, 1, 2])  # corner k-1
_FRACTIONS_4D = _FRACTIONS[None, None, :, None]


def refine_corners_from_edges(gray: NDArray[np.uint8], corners_px: NDArray[np.float64],
                              cells: int = 6) -> NDArray[np.float64]:
    """Refine one marker's corners (4, 2) from its 4 edges; returns (4, 2).

    See :func:`refine_markers_from_edges`.
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(1, 4, 2)
    return refine_markers_from_edges(gray, c, cells)[0]


def refine_markers_from_edges(gray: NDArray[np.uint8], corners_px: NDArray[np.float64],
                              cells: int = 6) -> NDArray[np.float64]:
    """Refine the corners (n, 4, 2) of n markers from their edges; returns (n, 4, 2).

    cells : marker cells per side including the black border (6 for 4x4).
    The search across each edge reaches half a cell inwards and outwards (at
    most 8 px, sampled at most 1 px apart), so it stays inside the black border
    and inside the white gap; it converges from starting corners up to about
    3 px off (a window detected at a quarter of the resolution). A marker too
    small (cells under 1.5 px), with an edge of too little contrast, or whose
    refined corners move more than half a cell keeps its corners.
    All markers are sampled with one ``cv2.remap``.
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    n_markers = len(c)
    if n_markers == 0:
        return c.copy()
    b = c[:, _NEXT]  # edge k runs from corner k to corner k+1
    edge = b - c
    length = np.linalg.norm(edge, axis=2, keepdims=True)  # (n, 4, 1)
    side = length[..., 0].mean(axis=1)  # (n,)
    cell = side / cells
    reach = np.minimum(0.5 * cell, _MAX_REACH_PX)
    n_off = _N_OFFSETS
    unit = _UNIT
    direction = edge / length
    normal = np.stack([-direction[..., 1], direction[..., 0]], axis=-1)  # (n, 4, 2)
    centre = c.mean(axis=1, keepdims=True)
    outwards = np.einsum("nkj,nkj->nk", normal, (c + b) / 2 - centre) >= 0
    normal = np.where(outwards[..., None], normal, -normal)
    m = len(_FRACTIONS)
    base = c[:, :, None, :] + _FRACTIONS_4D * edge[:, :, None, :]
    offsets = unit[None, :] * reach[:, None]  # (n, s)
    pts = (base[:, :, :, None, :]
           + offsets[:, None, None, :, None] * normal[:, :, None, None, :])  # (n, 4, m, s, 2)
    flat = pts.reshape(-1, n_off, 2).astype(np.float32)
    # One (x, y) map (no strided copies). map2=None: OpenCV 4's stubs refuse it and
    # OpenCV 5's accept it, so the call goes through Any (no version-dependent ignore).
    remap: Any = cv2.remap
    profile = remap(gray, flat, None, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    profile = profile.reshape(n_markers, 4, m, n_off)
    # Means of two samples written out (np.mean's overhead is most of its cost here).
    dark = (profile[..., 0] + profile[..., 1]) / 2.0
    light = (profile[..., -2] + profile[..., -1]) / 2.0
    level = (dark + light) / 2.0
    idx = np.argmax(profile >= level[..., None], axis=-1)  # first dark-to-light crossing
    valid = ((light - dark) > 20.0) & (idx > 0)
    i1 = np.maximum(idx, 1)
    flat_profile = profile.reshape(-1, n_off)
    rows = np.arange(len(flat_profile))
    p0 = flat_profile[rows, i1.ravel() - 1].reshape(i1.shape)
    p1 = flat_profile[rows, i1.ravel()].reshape(i1.shape)
    frac = (level - p0) / np.maximum(p1 - p0, 1e-9)
    step = (unit[1] - unit[0]) * reach
    s = (unit[i1 - 1] * reach[:, None, None]) + frac * step[:, None, None]
    edge_pts = base + s[..., None] * normal[:, :, None, :]  # (n, 4, m, 2)
    w = valid.astype(np.float64)
    count = w.sum(axis=-1)  # (n, 4)
    mean = (edge_pts * w[..., None]).sum(axis=2) / np.maximum(count, 1)[..., None]
    d = (edge_pts - mean[:, :, None, :]) * w[..., None]
    cxx = (d[..., 0] ** 2).sum(axis=-1)
    cyy = (d[..., 1] ** 2).sum(axis=-1)
    cxy = (d[..., 0] * d[..., 1]).sum(axis=-1)
    angle = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    line_dir = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (n, 4, 2)
    # Corner k is where edge k-1 (from corner k-1 to k) meets edge k.
    p, dp = mean[:, _PREV], line_dir[:, _PREV]
    q, dq = mean, line_dir
    det = dp[..., 0] * (-dq[..., 1]) - (-dq[..., 0]) * dp[..., 1]
    rhs = q - p
    t = (rhs[..., 0] * (-dq[..., 1]) - (-dq[..., 0]) * rhs[..., 1]) / np.where(
        np.abs(det) < 1e-6, 1.0, det)
    refined = p + t[..., None] * dp
    ok = ((cell >= 1.5) & np.all(count >= 4, axis=1) & np.all(np.abs(det) >= 1e-6, axis=1)
          & (np.abs(refined - c).max(axis=(1, 2)) <= np.maximum(1.5, 0.5 * cell)))
    return np.where(ok[:, None, None], refined, c)
