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

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["refine_corners_from_edges"]

_FRACTIONS = np.linspace(0.12, 0.88, 16)


def refine_corners_from_edges(gray: NDArray[np.uint8], corners_px: NDArray[np.float64],
                              cells: int = 6) -> NDArray[np.float64]:
    """Refine one marker's corners (4, 2) from its 4 edges; returns (4, 2).

    cells : marker cells per side including the black border (6 for 4x4).
    The search across each edge reaches half a cell inwards and outwards, so
    it stays inside the black border and inside the white gap; a marker too
    small (cells under 1.5 px) or an edge with no contrast keeps its corners.
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    side = float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).mean())
    cell = side / cells
    if cell < 1.5:
        return c
    reach = 0.5 * cell
    offsets = np.linspace(-reach, reach, max(int(4 * reach) + 1, 7))
    step = offsets[1] - offsets[0]
    a = c
    b = np.roll(c, -1, axis=0)  # edge k runs from corner k to corner k+1
    direction = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    normal = np.column_stack([-direction[:, 1], direction[:, 0]])
    outwards = np.einsum("ij,ij->i", normal, (a + b) / 2 - c.mean(axis=0)) >= 0
    normal[~outwards] *= -1.0
    base = a[:, None, :] + _FRACTIONS[None, :, None] * (b - a)[:, None, :]  # (4, m, 2)
    pts = base[:, :, None, :] + offsets[None, None, :, None] * normal[:, None, None, :]
    m, n = len(_FRACTIONS), len(offsets)
    flat = pts.reshape(4 * m, n, 2).astype(np.float32)
    profile = cv2.remap(gray, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).astype(np.float64)  # (4m, n)
    dark = profile[:, :2].mean(axis=1)
    light = profile[:, -2:].mean(axis=1)
    level = (dark + light) / 2.0
    idx = np.argmax(profile >= level[:, None], axis=1)  # first dark-to-light crossing
    valid = ((light - dark) > 20.0) & (idx > 0)
    rows = np.arange(4 * m)
    i1 = np.maximum(idx, 1)
    p0 = profile[rows, i1 - 1]
    p1 = profile[rows, i1]
    frac = (level - p0) / np.maximum(p1 - p0, 1e-9)
    s = offsets[i1 - 1] + frac * step
    edge_pts = base.reshape(4 * m, 2) + s[:, None] * np.repeat(normal, m, axis=0)
    lines = []
    for k in range(4):
        sel = valid[k * m:(k + 1) * m]
        if sel.sum() < 4:
            return c
        e = edge_pts[k * m:(k + 1) * m][sel]
        mean = e.mean(axis=0)
        _, _, vt = np.linalg.svd(e - mean)
        lines.append((mean, vt[0]))
    refined = np.empty((4, 2))
    for k in range(4):
        # Corner k is where edge k-1 (from corner k-1 to k) meets edge k.
        (p, d), (q, e) = lines[k - 1], lines[k]
        A = np.column_stack([d, -e])
        if abs(np.linalg.det(A)) < 1e-6:
            return c
        t = np.linalg.solve(A, q - p)
        refined[k] = p + t[0] * d
    if np.abs(refined - c).max() > max(1.5, 0.5 * cell):
        return c  # the edges disagree with the detection; keep it
    return refined
