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
_UNIT_STEP = float(_UNIT[1] - _UNIT[0])
_NEXT = np.array([1, 2, 3, 0])  # corner k+1 (np.roll(-1) over the 4 corners, without its cost)
_PREV = np.array([3, 0, 1, 2])  # corner k-1
_NORMAL_SIGN = np.array([-1.0, 1.0])[:, None, None]  # (x, y) -> (-y, x): the left normal
# Flat indices of the first sample of each profile, by number of profiles (cached).
_ROW_STARTS: dict[int, NDArray[np.intp]] = {}


def _row_starts(n_profiles: int) -> NDArray[np.intp]:
    starts = _ROW_STARTS.get(n_profiles)
    if starts is None:
        starts = np.arange(n_profiles, dtype=np.intp) * _N_OFFSETS
        starts.setflags(write=False)
        if len(_ROW_STARTS) < 1024:
            _ROW_STARTS[n_profiles] = starts
    return starts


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
    # Coordinates first: (2, n, 4) and deeper, so that one NumPy call does x and y
    # (the cost of this function is the number of calls, not their size).
    C = np.ascontiguousarray(c.transpose(2, 0, 1))
    E = C[:, :, _NEXT] - C  # edge k runs from corner k to corner k+1
    length = np.sqrt(E[0] * E[0] + E[1] * E[1])  # (n, 4)
    side = length.sum(axis=1) / 4.0  # (n,) (np.mean's overhead is most of its cost here)
    cell = side / cells
    reach = np.minimum(0.5 * cell, _MAX_REACH_PX)
    N = E[::-1] / length * _NORMAL_SIGN  # unit normal (-y, x) of each edge, (2, n, 4)
    mid = C + 0.5 * E - C.sum(axis=2, keepdims=True) / 4.0  # edge midpoint from the centre
    N *= np.where(N[0] * mid[0] + N[1] * mid[1] >= 0, 1.0, -1.0)  # outwards
    B = C[..., None] + _FRACTIONS * E[..., None]  # points along each edge, (2, n, 4, m)
    n_off = _N_OFFSETS
    offsets = _UNIT * reach[:, None]  # (n, s)
    maps = np.empty((*B.shape, n_off), dtype=np.float32)  # (2, n, 4, m, s)
    np.add(B[..., None], offsets[:, None, None, :] * N[..., None, None], out=maps,
           casting="same_kind")
    m = len(_FRACTIONS)
    n_profiles = n_markers * 4 * m
    profile = cv2.remap(gray, maps[0].reshape(n_profiles, n_off),
                        maps[1].reshape(n_profiles, n_off), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    # Means of two samples written out.
    dark = (profile[:, 0] + profile[:, 1]) / 2.0
    light = (profile[:, -2] + profile[:, -1]) / 2.0
    level = (dark + light) / 2.0
    idx = np.argmax(profile >= level[:, None], axis=1)  # first dark-to-light crossing
    valid = ((light - dark) > 20.0) & (idx > 0)
    i1 = np.maximum(idx, 1)
    flat = _row_starts(n_profiles) + i1
    p1 = profile.take(flat)
    p0 = profile.take(flat - 1)
    frac = (level - p0) / np.maximum(p1 - p0, 1e-9)
    # The crossing's offset across the edge (px): unit[i - 1] reach + frac (step reach).
    r = reach[:, None, None]
    s = (_UNIT.take(i1 - 1).reshape(n_markers, 4, m) * r
         + frac.reshape(n_markers, 4, m) * (_UNIT_STEP * r))
    w = valid.reshape(n_markers, 4, m).astype(np.float64)
    P = B + s * N[..., None]  # the crossings, (2, n, 4, m)
    count = w.sum(axis=-1)  # (n, 4)
    # The sum over the samples in their order (accumulate: the sum the per-marker
    # version made, to the bit; a contiguous sum pairs them differently).
    mean = np.add.accumulate(P * w, axis=-1)[..., -1] / np.maximum(count, 1.0)  # (2, n, 4)
    d = (P - mean[..., None]) * w
    cxx = (d[0] * d[0]).sum(axis=-1)
    cyy = (d[1] * d[1]).sum(axis=-1)
    cxy = (d[0] * d[1]).sum(axis=-1)
    angle = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
    L = np.empty_like(mean)  # each edge's line direction, (2, n, 4)
    np.cos(angle, out=L[0])
    np.sin(angle, out=L[1])
    # Corner k is where edge k-1 (from corner k-1 to k) meets edge k.
    p, dp = mean[:, :, _PREV], L[:, :, _PREV]
    det = L[0] * dp[1] - dp[0] * L[1]
    rhs = mean - p
    t = (L[0] * rhs[1] - rhs[0] * L[1]) / np.where(np.abs(det) < 1e-6, 1.0, det)
    refined = p + t * dp
    ok = ((cell >= 1.5) & (count.min(axis=1) >= 4) & (np.abs(det).min(axis=1) >= 1e-6)
          & (np.abs(refined - C).max(axis=(0, 2)) <= np.maximum(1.5, 0.5 * cell)))
    return np.where(ok[:, None, None], refined.transpose(1, 2, 0), c)
