"""Exact camera images of the marker pattern on its platform over a textured ground.

The scene is two planes: the ground ``z_w = 0`` (world frame ``w``: ENU, z
up), covered by a :class:`perch.sim.ground.GroundTexture` repeated
infinitely, and the top of the landing platform, the plane ``z_p = 0`` of the
pattern frame ``p``: a white board (default 0.50 m along x by 0.56 m along y,
centred on the pattern origin) carrying the markers. A plane seen by a pinhole
camera is a homography, so each plane is drawn with one
``cv2.warpPerspective`` of a pre-built texture: exact geometry, bilinear
sampling. Anti-aliasing comes from mip levels (exact 2x ``INTER_AREA``
halvings, which keep the texel-centre convention: level-k texel j has its
centre at ``x_min + (j + 0.5) * m_per_texel * 2**k``): each part of a plane
is warped from the level whose texel matches the pixel footprint there (the
footprint only depends on the depth, so the parts are bands between lines
parallel to the horizon). Parts of a plane behind the camera are clipped
(``z_c > near_m``); ground beyond the coarsest level fades to its mean gray,
and above the horizon is a uniform sky.

The marker texture is rasterised with exact area coverage (each texel holds
the fraction of it covered by white), so marker edges are exact to a small
fraction of a texel whatever the texture resolution, not rounded to texels.

With lens distortion, the ideal (undistorted) image is rendered on a canvas
large enough to hold every distorted pixel's ideal position, then resampled
with ``cv2.remap`` through a pre-computed map (``cv2.undistortImagePoints``, which
OpenCV 4.6+ and 5.x both have; 5.x dropped ``cv2.undistortPointsIter``).

Frames: camera ``c`` is OpenCV's (x right, y down, z optical axis);
``T_w_c`` is the camera pose in the world, ``T_w_p`` the pose of the pattern
frame (top of the platform, z up) in the world. See ``docs/renderer.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtri

from perch.camera import CameraModel
from perch.errors import PerchError
from perch.geometry import check_transform, invert_transform
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.ground import GroundTexture, default_ground
from perch.sim.texture_cache import cache_dir, cached_array

__all__ = ["RenderError", "Renderer", "motion_blur_kernel"]


#: Mip level k serves 2**(k - _MIP_SWITCH) to 2**(k + _MIP_SWITCH) level-0 texels per pixel.
_MIP_SWITCH = 0.5
#: A magnified ground is drawn on a coarser canvas (then upsampled) while that
#: canvas keeps at least 2 pixels per texel: with fewer, the bilinear
#: reconstruction of hard texel edges turns into visible steps.
_CANVAS_TEXELS_PER_PX = 0.5


class RenderError(PerchError, ValueError):
    """A renderer setting or a render request is invalid; the message names the field."""


# ---------------------------------------------------------------------------
# Small geometric helpers (pure functions)


def _clip_polygon(poly: NDArray[np.float64], values: NDArray[np.float64],
                  ) -> NDArray[np.float64]:
    """Sutherland-Hodgman: the part of a convex polygon where a linear function is >= 0.

    poly : (n, d) vertices in order; values : (n,) the function at each vertex.
    """
    out: list[NDArray[np.float64]] = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        fa, fb = values[i], values[(i + 1) % n]
        if fa >= 0:
            out.append(a)
        if (fa >= 0) != (fb >= 0):
            t = fa / (fa - fb)
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, poly.shape[1])


def _clip_halfplane(poly: NDArray[np.float64], line: NDArray[np.float64],
                    offset: float = 0.0) -> NDArray[np.float64]:
    """Part of a 2-D polygon where ``line @ (x, y, 1) >= offset``."""
    if len(poly) == 0:
        return poly
    values = poly @ line[:2] + line[2] - offset
    if np.all(values >= 0):
        return poly
    return _clip_polygon(poly, values)


def _rect_polygon(x0: float, y0: float, x1: float, y1: float) -> NDArray[np.float64]:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _plane_from_image(K_inv: NDArray[np.float64], T_q_c: NDArray[np.float64],
                      ) -> NDArray[np.float64]:
    """Homography from image pixels (homogeneous) to the plane ``z_q = 0``.

    The result maps ``(x_px, y_px, 1)`` to ``(x_q, y_q, 1) / z_c``: its third
    component is the inverse depth of the plane point along that pixel's ray,
    positive where the plane is in front of the camera, negative behind it.
    Needs the camera off the plane (``T_q_c[2, 3] != 0``).
    """
    R = T_q_c[:3, :3]
    C = T_q_c[:3, 3]
    S = np.array([[-C[2], 0.0, C[0]], [0.0, -C[2], C[1]], [0.0, 0.0, 1.0]])
    return np.asarray((S @ R @ K_inv) / -C[2])


def _translation(dx: float, dy: float) -> NDArray[np.float64]:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def motion_blur_kernel(blur_px: tuple[float, float]) -> NDArray[np.float32]:
    """Normalised kernel of a linear motion blur along the image vector ``(dx, dy)`` (px).

    The image moved by ``(dx, dy)`` pixels during the exposure, at constant
    speed; the kernel is the segment from ``-(dx, dy) / 2`` to ``+(dx, dy) / 2``,
    sampled finely and splatted bilinearly, centred on the kernel's centre.
    """
    dx, dy = float(blur_px[0]), float(blur_px[1])
    half = math.ceil(max(abs(dx), abs(dy)) / 2.0) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float64)
    n = max(2, math.ceil(4.0 * math.hypot(dx, dy)) + 1)
    t = np.linspace(-0.5, 0.5, n)
    xs, ys = half + t * dx, half + t * dy
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for ddx, ddy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                        (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + ddy, x0 + ddx), w)
    return (kernel / kernel.sum()).astype(np.float32)


# ---------------------------------------------------------------------------
# Textures with mip levels


@dataclass(frozen=True, eq=False)
class _MipPlane:
    """A plane texture with its exact mip levels.

    Level k is a (rows_k, cols_k[, channels]) array; its texel ``(j, i)`` (column,
    row, counted from the array's first texel after ``pad[k]`` texels of wrapped
    margin) has its centre at ``x = x_min_m + (j + 0.5) * m_per_texel * 2**k``,
    ``y = y_max_m - (i + 0.5) * m_per_texel * 2**k`` in the plane's frame.
    ``period`` (cols, rows) per level for a texture repeated infinitely, else None;
    then ``tiles`` holds each level without its margin (period-exact
    ``BORDER_WRAP``, for views that do not fit in the margin).
    """

    levels: tuple[NDArray[np.uint8], ...]
    m_per_texel: float
    x_min_m: float
    y_max_m: float
    pad: tuple[int, ...]
    period: tuple[tuple[int, int], ...] | None
    border_mode: int
    tiles: tuple[NDArray[np.uint8], ...] | None = None

    def __post_init__(self) -> None:
        for level in (*self.levels, *(self.tiles or ())):
            level.setflags(write=False)  # shared between renderers through the caches

    def texel_from_plane(self, k: int) -> NDArray[np.float64]:
        """(3, 3) affine map from plane ``(x, y, 1)`` to level-k array indices ``(u, v, 1)``."""
        s = 1.0 / (self.m_per_texel * 2.0**k)
        p = self.pad[k]
        return np.array([[s, 0.0, -self.x_min_m * s - 0.5 + p],
                         [0.0, -s, self.y_max_m * s - 0.5 + p],
                         [0.0, 0.0, 1.0]])


def _halvings(image: NDArray[np.uint8], min_texels: int) -> list[NDArray[np.uint8]]:
    """Exact 2x INTER_AREA halvings while both sides stay even and >= 2 * min_texels."""
    levels = [image]
    while (levels[-1].shape[0] % 2 == 0 and levels[-1].shape[1] % 2 == 0
           and min(levels[-1].shape[:2]) >= 2 * min_texels):
        prev = levels[-1]
        levels.append(np.asarray(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2),
                                            interpolation=cv2.INTER_AREA), dtype=np.uint8))
    return levels


@lru_cache(maxsize=4)
def _ground_plane(ground: GroundTexture, margin_m: float) -> _MipPlane:
    """Ground mip levels, each with a wrapped margin so that most views warp inside it.

    Level k gets ``min(tile, margin_m * 2**k)`` of margin on each side: a view
    whose footprint fits in twice that margin never reaches the array's border
    (``BORDER_WRAP`` takes OpenCV's slow path), and coarse levels are cheap.
    """
    raw = _halvings(ground.image, min_texels=4)
    levels: list[NDArray[np.uint8]] = []
    pads, periods = [], []
    for level in raw:
        rows, cols = level.shape
        pad = min(rows, cols, math.ceil(margin_m / ground.m_per_texel))  # margin_m * 2**k metres
        levels.append(np.asarray(cv2.copyMakeBorder(level, pad, pad, pad, pad, cv2.BORDER_WRAP),
                                 dtype=np.uint8))
        pads.append(pad)
        periods.append((cols, rows))
    rows0 = ground.image.shape[0]
    return _MipPlane(tuple(levels), ground.m_per_texel, 0.0, rows0 * ground.m_per_texel,
                     tuple(pads), tuple(periods), cv2.BORDER_WRAP, tuple(raw))


def _coverage_1d(edges_m: NDArray[np.float64], t0_m: float, texel_m: float, n: int,
                 ) -> NDArray[np.float64]:
    """(n, len(edges) - 1): fraction of texel t (covering ``t0 + [t, t+1) * texel``)
    inside each interval ``[edges[j], edges[j + 1])``."""
    lo = t0_m + np.arange(n)[:, None] * texel_m
    hi = lo + texel_m
    overlap = np.minimum(hi, edges_m[None, 1:]) - np.maximum(lo, edges_m[None, :-1])
    return np.asarray(np.clip(overlap, 0.0, None) / texel_m)


@lru_cache(maxsize=8)
def _platform_plane(pattern: Pattern, size_m: tuple[float, float], m_per_texel: float,
                    board_gray: int, ink_gray: int, n_levels: int) -> _MipPlane:
    """Premultiplied (gray * alpha, alpha) texture of the board and its markers.

    Cached, like :func:`_ground_plane`: renderers of the same scene share their
    (read-only) mip levels; the texture itself is also kept between runs
    (:func:`perch.sim.texture_cache.cached_array`).
    """
    align = 2 ** (n_levels - 1)
    half_x, half_y = size_m[0] / 2.0, size_m[1] / 2.0
    cols = math.ceil((2.0 * half_x / m_per_texel + 4) / align) * align
    rows = math.ceil((2.0 * half_y / m_per_texel + 4) / align) * align
    x_min, y_max = -cols * m_per_texel / 2.0, rows * m_per_texel / 2.0
    key = (f"{json.dumps(pattern.to_dict(), sort_keys=True)}|{size_m!r}|{m_per_texel!r}|"
           f"{board_gray}|{ink_gray}|{rows}|{cols}")
    texture_u8 = cached_array("platform", key, Path(__file__), (rows, cols, 2),
                              lambda: _platform_texture(pattern, size_m, m_per_texel,
                                                        board_gray, ink_gray, rows, cols),
                              cache_dir())
    levels = _halvings(texture_u8, min_texels=8)[:n_levels]
    return _MipPlane(tuple(levels), m_per_texel, x_min, y_max, (0,) * len(levels), None,
                     cv2.BORDER_CONSTANT)


def _platform_texture(pattern: Pattern, size_m: tuple[float, float], m_per_texel: float,
                      board_gray: int, ink_gray: int, rows: int, cols: int
                      ) -> NDArray[np.uint8]:
    """The board's premultiplied (gray * alpha, 255 * alpha) texture, (rows, cols, 2)
    uint8, centred on the pattern's origin."""
    half_x, half_y = size_m[0] / 2.0, size_m[1] / 2.0
    x_min, y_max = -cols * m_per_texel / 2.0, rows * m_per_texel / 2.0
    # Area coverage of the board (alpha) and of black ink, texel by texel.
    cov_x = _coverage_1d(np.array([-half_x, half_x]), x_min, m_per_texel, cols)[:, 0]
    # Rows go down: texel row v covers y in (y_max - (v + 1) t, y_max - v t]; use -y.
    cov_y = _coverage_1d(np.array([-half_y, half_y]), -y_max, m_per_texel, rows)[:, 0]
    alpha = np.outer(cov_y, cov_x)
    ink = np.zeros((rows, cols))
    dictionary = pattern.aruco_dictionary()
    cells = pattern.marker_bits + 2
    for m in pattern.markers:
        bits = cv2.aruco.generateImageMarker(dictionary, m.marker_id, cells, borderBits=1)
        black = (bits < 128).astype(np.float64)
        h = m.side_m / 2.0
        ex = np.linspace(m.x_m - h, m.x_m + h, cells + 1)
        # Marker row 0 is its top (+y): in -y order the top comes first.
        ey = np.linspace(-(m.y_m + h), -(m.y_m - h), cells + 1)
        u0 = max(0, math.floor((m.x_m - h - x_min) / m_per_texel) - 1)
        u1 = min(cols, math.ceil((m.x_m + h - x_min) / m_per_texel) + 1)
        v0 = max(0, math.floor((y_max - (m.y_m + h)) / m_per_texel) - 1)
        v1 = min(rows, math.ceil((y_max - (m.y_m - h)) / m_per_texel) + 1)
        cx = _coverage_1d(ex, x_min + u0 * m_per_texel, m_per_texel, u1 - u0)
        cy = _coverage_1d(ey, -y_max + v0 * m_per_texel, m_per_texel, v1 - v0)
        ink[v0:v1, u0:u1] += cy @ black @ cx.T
    ink = np.clip(ink, 0.0, 1.0)
    gray = board_gray + (ink_gray - board_gray) * ink
    # (gray * alpha, 255 * alpha), rounded and saturated channel by channel (no float64
    # stack of both: the same bytes, a third of the memory traffic).
    texture_u8 = np.empty((rows, cols, 2), np.uint8)
    for channel, value in enumerate((gray * alpha, 255.0 * alpha)):
        np.rint(value, out=value)
        texture_u8[..., channel] = np.clip(value, 0, 255)
    return texture_u8


# ---------------------------------------------------------------------------
# Drawing one plane


def _polygon_bbox(poly: NDArray[np.float64], width: int, height: int,
                  ) -> tuple[int, int, int, int] | None:
    """Integer pixel box ``(x0, y0, x1, y1)`` (exclusive ends) holding every pixel centre
    the polygon may cover, or None if it misses the image."""
    x0 = max(0, math.floor(poly[:, 0].min()))
    y0 = max(0, math.floor(poly[:, 1].min()))
    x1 = min(width, math.floor(poly[:, 0].max()) + 2)
    y1 = min(height, math.floor(poly[:, 1].max()) + 2)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _fill_mask(poly: NDArray[np.float64], box: tuple[int, int, int, int]) -> NDArray[np.uint8]:
    x0, y0, x1, y1 = box
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    points = np.rint((poly - (x0, y0)) * 16.0).astype(np.int32)
    cv2.fillConvexPoly(mask, points, 255, lineType=cv2.LINE_8, shift=4)
    return mask


def _draw_plane(out: NDArray[np.uint8], origin: tuple[int, int], plane: _MipPlane,
                G: NDArray[np.float64], region: NDArray[np.float64], region_is_exact: bool,
                lowest_inv_depth: float) -> None:
    """Warp a plane into ``out`` (a buffer whose pixel (0, 0) is image pixel ``origin``).

    G : image pixel -> plane homography from :func:`_plane_from_image` (third
        component = inverse depth).
    region : convex polygon (image pixels) where the plane is drawn.
    region_is_exact : True if the whole bounding box of ``region`` may be
        written (the region is the whole buffer, or the texture is transparent
        outside it); False masks the writes to the region's polygon.
    lowest_inv_depth : the coarsest level stops at this inverse depth (1/m).

    The footprint's area depends on the depth only, so bands of equal mip level
    (by the footprint's geometric mean, ``sqrt(det J)`` texels per pixel) lie
    between lines parallel to the horizon. They are drawn from the coarsest to
    the finest, each a little wider than its range so that they leave no gap.
    A band seen obliquely takes the level of its footprint's longer axis at its
    centroid (the largest singular value of ``J``), as GPU mip-mapping does,
    so that grazing views blur instead of aliasing.
    """
    height, width = out.shape[:2]
    ox, oy = origin
    local = region - (ox, oy)
    inv_depth = G[2] @ _translation(ox, oy)  # inverse depth as a function of buffer pixels
    values = local @ inv_depth[:2] + inv_depth[2]
    if values.max() <= lowest_inv_depth:
        return
    n_levels = len(plane.levels)
    det0 = abs(np.linalg.det(plane.texel_from_plane(0) @ G))
    root = math.sqrt(det0)
    # Footprint s (level-0 texels per pixel) = root * inv_depth**-1.5; level k for
    # s in [2**(k - .5), 2**(k + .5)): bounds on inverse depth:
    bounds = [(root / 2.0 ** (k + _MIP_SWITCH)) ** (2.0 / 3.0) for k in range(n_levels)]
    k_lo = 0
    while k_lo < n_levels - 1 and bounds[k_lo] >= values.max():
        k_lo += 1
    k_hi = k_lo
    lowest = max(lowest_inv_depth, float(values.min()))
    while k_hi < n_levels - 1 and bounds[k_hi] >= lowest:
        k_hi += 1
    slack = 2.0 * math.hypot(inv_depth[0], inv_depth[1])  # two pixels of inverse depth
    for band in range(k_hi, k_lo - 1, -1):
        k = band
        lower = max(lowest_inv_depth, bounds[k]) if k < n_levels - 1 else lowest_inv_depth
        upper = bounds[k - 1] + slack if k > 0 else math.inf
        poly = _clip_halfplane(local, inv_depth, lower)
        if k > 0:
            poly = _clip_halfplane(poly, -inv_depth, -upper)
        cut = bool(values.min() < lower or values.max() > upper)
        if len(poly) < 3:
            continue
        box = _polygon_bbox(poly, width, height)
        if box is None:
            continue
        bx0, by0, bx1, by1 = box
        centroid = poly.mean(axis=0) + np.array([ox, oy])
        k = max(k, _level_of_longer_axis(plane, G, centroid, n_levels))
        M = plane.texel_from_plane(k) @ G @ _translation(ox + bx0, oy + by0)
        source = plane.levels[k]
        if plane.period is not None and plane.tiles is not None:
            M, inside = _wrap_shift(M, poly - (bx0, by0), plane.period[k], source.shape)
            if not inside:  # wrap on the bare tile: exact period, OpenCV's slow path
                source = plane.tiles[k]
                M = _translation(-plane.pad[k], -plane.pad[k]) @ M
        warped = cv2.warpPerspective(source, M, (bx1 - bx0, by1 - by0),
                                     flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=plane.border_mode, borderValue=0)
        view = out[by0:by1, bx0:bx1]
        if cut or not region_is_exact:
            cv2.copyTo(warped, _fill_mask(poly, box), view)
        else:
            view[...] = warped


def _level_of_longer_axis(plane: _MipPlane, G: NDArray[np.float64], pixel: NDArray[np.float64],
                          n_levels: int) -> int:
    """Mip level for the longer axis of the footprint at an image pixel."""
    M = plane.texel_from_plane(0) @ G
    q = M @ np.array([pixel[0], pixel[1], 1.0])
    if q[2] <= 0:
        return n_levels - 1
    uv = q[:2] / q[2]
    J = (M[:2, :2] - np.outer(uv, M[2, :2])) / q[2]
    # The largest singular value of the 2x2 J in closed form (a tenth of an SVD's cost).
    (a, b), (c, d) = J.tolist()
    sigma_max = 0.5 * (math.hypot(a + d, c - b) + math.hypot(a - d, b + c))
    if sigma_max <= 0:
        return 0
    return int(min(n_levels - 1, max(0, math.floor(math.log2(sigma_max) + _MIP_SWITCH))))


def _wrap_shift(M: NDArray[np.float64], poly: NDArray[np.float64], period: tuple[int, int],
                shape: tuple[int, ...]) -> tuple[NDArray[np.float64], bool]:
    """Shift a periodic texture's coordinates by whole periods so that the polygon's
    texels start at the padded array's first texels (fast path of the warp, small ints).

    Returns the shifted map and whether all the polygon's texels (and their
    bilinear neighbours) then lie inside the padded array of ``shape``.
    """
    q = np.column_stack([poly, np.ones(len(poly))]) @ M.T
    uv = q[:, :2] / q[:, 2:3]
    shift = []
    inside = True
    for axis, size in ((0, shape[1]), (1, shape[0])):
        n = period[axis]
        lo, hi = float(uv[:, axis].min()), float(uv[:, axis].max())
        d = -math.floor((lo - 1.0) / n) * n  # the smallest lo + d >= 1 (bilinear neighbour)
        shift.append(d)
        inside = inside and lo + d >= 1.0 and hi + d <= size - 2.0
    return _translation(shift[0], shift[1]) @ M, inside


# ---------------------------------------------------------------------------


class Renderer:
    """Renders grayscale camera images of the platform and pattern over the ground.

    camera : the camera model (intrinsics, distortion, size; ``T_b_c`` for
        :meth:`render_from_body`).
    pattern : the markers on the platform (default: the paper's, Table 1).
    ground : the ground tile (default: the seeded solar farm of
        :func:`perch.sim.ground.default_ground`).
    platform_size_m : board size ``(x, y)`` in ``p`` (m), centred on the pattern
        origin; the paper's platform is 0.50 m wide (x) by 0.56 m long (y, the
        robot's forward direction).
    pattern_m_per_texel : finest texel of the board texture (m).
    board_gray, ink_gray : gray levels of the white board and the black ink.
    sky_gray : gray level above the horizon.
    near_m : planes closer than this to the camera (along z_c) are clipped.
    """

    def __init__(self, camera: CameraModel, pattern: Pattern = PAPER_PATTERN,
                 ground: GroundTexture | None = None, *,
                 platform_size_m: tuple[float, float] = (0.50, 0.56),
                 pattern_m_per_texel: float = 2.5e-4, board_gray: int = 230,
                 ink_gray: int = 25, sky_gray: int = 200, near_m: float = 1e-3,
                 ground_margin_m: float = 6.0, ground_max_downscale: int = 2) -> None:
        if not isinstance(camera, CameraModel):
            raise RenderError(f"camera must be a CameraModel, got {type(camera).__name__}")
        size = tuple(float(v) for v in platform_size_m)
        if len(size) != 2 or not all(math.isfinite(v) and v > 0 for v in size):
            raise RenderError(f"platform_size_m must be two positive numbers, "
                              f"got {platform_size_m!r}")
        x_min, y_min, x_max, y_max = pattern.bounds_m()
        if (x_min < -size[0] / 2 or x_max > size[0] / 2 or y_min < -size[1] / 2
                or y_max > size[1] / 2):
            raise RenderError(f"the pattern (x {x_min:.3f}..{x_max:.3f} m, y {y_min:.3f}.."
                              f"{y_max:.3f} m) does not fit on a platform_size_m of {size!r}")
        if not (math.isfinite(pattern_m_per_texel) and 1e-5 <= pattern_m_per_texel <= 0.01):
            raise RenderError(f"pattern_m_per_texel must be within 1e-5..0.01 m, "
                              f"got {pattern_m_per_texel!r}")
        for name, value in (("board_gray", board_gray), ("ink_gray", ink_gray),
                            ("sky_gray", sky_gray)):
            if not 0 <= value <= 255:
                raise RenderError(f"{name} must be within 0..255, got {value!r}")
        if not (math.isfinite(near_m) and near_m > 0):
            raise RenderError(f"near_m must be positive, got {near_m!r}")
        self.camera = camera
        self.pattern = pattern
        self.ground = ground if ground is not None else default_ground()
        self.platform_size_m = (size[0], size[1])
        self.sky_gray = int(sky_gray)
        if ground_max_downscale not in (0, 1, 2, 3):
            raise RenderError(f"ground_max_downscale must be 0 to 3, got {ground_max_downscale!r}")
        self.ground_max_downscale = int(ground_max_downscale)
        self.near_m = float(near_m)
        self._ground = _ground_plane(self.ground, ground_margin_m)
        self._platform = _platform_plane(pattern, self.platform_size_m, pattern_m_per_texel,
                                         int(board_gray), int(ink_gray), n_levels=8)
        self._ground_mean = round(self.ground.mean_gray)
        half_x, half_y = size[0] / 2.0, size[1] / 2.0
        self._board_corners_p = np.array([[-half_x, half_y, 0.0], [half_x, half_y, 0.0],
                                          [half_x, -half_y, 0.0], [-half_x, -half_y, 0.0]])
        self._setup_lens()
        self._noise_table = ndtri((np.arange(65536) + 0.5) / 65536.0).astype(np.float32)

    # -- lens ---------------------------------------------------------------

    def _setup_lens(self) -> None:
        cam = self.camera
        width, height = cam.width_px, cam.height_px
        self._remap: tuple[NDArray[np.int16], NDArray[np.uint16]] | None = None
        self._K_ideal: NDArray[np.float64]
        K = cam.camera_matrix
        if not cam.has_distortion:
            self._K_ideal = K
            self._ideal_size = (width, height)
        else:
            xs, ys = np.meshgrid(np.arange(width, dtype=np.float64),
                                 np.arange(height, dtype=np.float64))
            pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-6)
            # Pixel to ideal pixel (R = I, P = K): the same iteration, with the same
            # criteria, as the former cv2.undistortPointsIter (absent from OpenCV 5).
            ideal = cv2.undistortImagePoints(pts, K, cam.distortion, None, criteria)
            ideal = ideal.reshape(height, width, 2)
            if not np.all(np.isfinite(ideal)):
                raise RenderError("the camera's distortion cannot be inverted over the image")
            lo = np.floor(ideal.reshape(-1, 2).min(axis=0)) - 2
            hi = np.ceil(ideal.reshape(-1, 2).max(axis=0)) + 2
            off = np.maximum(0.0, -lo)
            size = np.maximum(hi + off + 1, (width, height)).astype(int)
            if size[0] > 4 * width or size[1] > 4 * height:
                raise RenderError(f"the camera's distortion maps the image to an ideal canvas "
                                  f"of {size[0]}x{size[1]} px; too strong to render")
            self._K_ideal = K.copy()
            self._K_ideal[0, 2] += off[0]
            self._K_ideal[1, 2] += off[1]
            self._ideal_size = (int(size[0]), int(size[1]))
            ideal_f = (ideal + off).astype(np.float32)
            map1, map2 = cv2.convertMaps(ideal_f, np.empty((0, 0), np.float32), cv2.CV_16SC2)
            self._remap = (np.asarray(map1, np.int16), np.asarray(map2, np.uint16))
        self._K_ideal_inv: NDArray[np.float64] = np.asarray(np.linalg.inv(self._K_ideal),
                                                            dtype=np.float64)

    # -- geometry -----------------------------------------------------------

    def image_from_plane(self, T_w_c: ArrayLike, T_w_q: ArrayLike) -> NDArray[np.float64]:
        """(3, 3) homography from the plane ``z_q = 0`` of frame ``q`` (``(x_q, y_q, 1)``,
        metres) to ideal (undistorted) image pixels of this camera."""
        T_c_q = invert_transform(check_transform(T_w_c)) @ check_transform(T_w_q)
        H = self.camera.camera_matrix @ T_c_q[:3, [0, 1, 3]]
        return np.asarray(H / H[2, 2]) if abs(H[2, 2]) > 1e-12 else np.asarray(H)

    # -- rendering ----------------------------------------------------------

    def render_clean(self, T_w_c: ArrayLike, T_w_p: ArrayLike | None, *,
                     others: Sequence[tuple[Renderer, ArrayLike]] = ()) -> NDArray[np.uint8]:
        """The noise-free image (H, W) uint8, before blur and exposure; ``T_w_p=None``
        draws the ground only. ``others``: more platforms in the scene (several robots),
        each ``(renderer of its pattern, its T_w_p)``, drawn before this one; their
        renderers must have this camera (RenderError otherwise)."""
        return self._render_clean(check_transform(T_w_c),
                                  None if T_w_p is None else check_transform(T_w_p),
                                  others)

    def _render_clean(self, T_w_c: NDArray[np.float64], T_w_p: NDArray[np.float64] | None,
                      others: Sequence[tuple[Renderer, ArrayLike]] = (),
                      others_checked: bool = False) -> NDArray[np.uint8]:
        """:meth:`render_clean` of poses already checked (:func:`check_transform`; the
        others' too with ``others_checked``)."""
        width, height = self._ideal_size
        image = np.empty((height, width), np.uint8)
        self._draw_ground(image, T_w_c)
        for k, (other, T_w_q) in enumerate(others):
            if other._ideal_size != self._ideal_size or not np.array_equal(
                    other._K_ideal, self._K_ideal):
                raise RenderError(f"others[{k}]: its renderer has another camera")
            other._draw_platform(image, T_w_c, np.asarray(T_w_q) if others_checked
                                 else check_transform(T_w_q))
        if T_w_p is not None:
            self._draw_platform(image, T_w_c, T_w_p)
        if self._remap is not None:
            image = np.asarray(cv2.remap(image, self._remap[0], self._remap[1],
                                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                               dtype=np.uint8)
        return image

    def render(self, T_w_c: ArrayLike, T_w_p: ArrayLike | None, *,
               rng: np.random.Generator | None = None, noise_sigma: float = 0.0,
               motion_blur_px: tuple[float, float] = (0.0, 0.0), exposure_gain: float = 1.0,
               exposure_offset: float = 0.0,
               others: Sequence[tuple[Renderer, ArrayLike]] = ()) -> NDArray[np.uint8]:
        """The grayscale camera image, shape (height_px, width_px), uint8.

        T_w_c : (4, 4) camera pose in the world (ENU, ground at z_w = 0), camera
            axes OpenCV's (x right, y down, z optical axis).
        T_w_p : (4, 4) pose of the pattern frame (top of the platform, z up) in
            the world, or None for no platform.
        motion_blur_px : image displacement ``(dx, dy)`` (px) during the exposure;
            linear blur along it.
        exposure_gain, exposure_offset : ``gray * gain + offset`` (gray levels),
            applied after the blur.
        noise_sigma : standard deviation (gray levels) of additive Gaussian
            sensor noise, drawn from ``rng`` (required when > 0); the result
            saturates at 0 and 255.
        others : more platforms in the scene (:meth:`render_clean`).
        The same inputs and the same generator state give the same image.
        """
        image = self.render_clean(T_w_c, T_w_p, others=others)
        return self.apply_effects(image, rng=rng, noise_sigma=noise_sigma,
                                  motion_blur_px=motion_blur_px, exposure_gain=exposure_gain,
                                  exposure_offset=exposure_offset)

    def render_from_body(self, T_w_b: ArrayLike, T_w_p: ArrayLike | None, *,
                         rng: np.random.Generator | None = None, noise_sigma: float = 0.0,
                         motion_blur_px: tuple[float, float] = (0.0, 0.0),
                         exposure_gain: float = 1.0, exposure_offset: float = 0.0,
                         others: Sequence[tuple[Renderer, ArrayLike]] = (),
                         poses_checked: bool = False) -> NDArray[np.uint8]:
        """:meth:`render` from the UAV body pose ``T_w_b`` (FLU) through the camera's
        mounting ``T_b_c``. ``poses_checked``: every pose (``T_w_b``, ``T_w_p``, the
        others') is already a float (4, 4) rigid transform, as the simulator makes them
        (:func:`~perch.geometry.check_transform` is not run again: the same image)."""
        if poses_checked:
            T_w_c = np.asarray(T_w_b) @ self.camera.T_b_c
            image = self._render_clean(T_w_c, None if T_w_p is None else np.asarray(T_w_p),
                                       others, others_checked=True)
            return self.apply_effects(image, rng=rng, noise_sigma=noise_sigma,
                                      motion_blur_px=motion_blur_px,
                                      exposure_gain=exposure_gain,
                                      exposure_offset=exposure_offset)
        # Each pose is checked once: T_w_b @ T_b_c is rigid when both are (T_b_c is the
        # camera model's, checked when it was made).
        T_w_c = check_transform(T_w_b) @ self.camera.T_b_c
        image = self._render_clean(T_w_c, None if T_w_p is None else check_transform(T_w_p),
                                   others)
        return self.apply_effects(image, rng=rng, noise_sigma=noise_sigma,
                                  motion_blur_px=motion_blur_px, exposure_gain=exposure_gain,
                                  exposure_offset=exposure_offset)

    def apply_effects(self, image: NDArray[np.uint8], *, rng: np.random.Generator | None = None,
                      noise_sigma: float = 0.0,
                      motion_blur_px: tuple[float, float] = (0.0, 0.0),
                      exposure_gain: float = 1.0, exposure_offset: float = 0.0,
                      ) -> NDArray[np.uint8]:
        """Motion blur, then exposure, then sensor noise and saturation (see :meth:`render`)."""
        blur = (float(motion_blur_px[0]), float(motion_blur_px[1]))
        if not all(math.isfinite(v) for v in blur):
            raise RenderError(f"motion_blur_px must be finite, got {motion_blur_px!r}")
        if not (math.isfinite(noise_sigma) and noise_sigma >= 0):
            raise RenderError(f"noise_sigma must be >= 0, got {noise_sigma!r}")
        if not (math.isfinite(exposure_gain) and exposure_gain >= 0):
            raise RenderError(f"exposure_gain must be >= 0, got {exposure_gain!r}")
        if not math.isfinite(exposure_offset):
            raise RenderError(f"exposure_offset must be finite, got {exposure_offset!r}")
        if noise_sigma > 0 and rng is None:
            raise RenderError("noise_sigma > 0 needs rng (a numpy.random.Generator)")
        if math.hypot(*blur) > 0.05:
            image = np.asarray(cv2.filter2D(image, -1, motion_blur_kernel(blur),
                                            borderType=cv2.BORDER_REPLICATE), dtype=np.uint8)
        if noise_sigma > 0:
            assert rng is not None
            index = rng.integers(0, 65536, size=image.shape, dtype=np.uint16)
            noise = (self._noise_table * np.float32(noise_sigma))[index]
            return np.asarray(cv2.addWeighted(image, exposure_gain, noise, 1.0,
                                              exposure_offset, dtype=cv2.CV_8U))
        if exposure_gain != 1.0 or exposure_offset != 0.0:
            return np.asarray(cv2.addWeighted(image, exposure_gain, image, 0.0,
                                              exposure_offset))
        return image

    # -- planes -------------------------------------------------------------

    def _draw_ground(self, image: NDArray[np.uint8], T_w_c: NDArray[np.float64]) -> None:
        height, width = image.shape
        if T_w_c[2, 3] <= self.near_m:
            image[...] = self._ground_mean
            return
        G = _plane_from_image(self._K_ideal_inv, T_w_c)
        rect = _rect_polygon(-0.5, -0.5, width - 0.5, height - 0.5)
        inv_depth = rect @ G[2, :2] + G[2, 2]
        plane = self._ground
        n = len(plane.levels)
        root = math.sqrt(abs(np.linalg.det(plane.texel_from_plane(0) @ G)))
        far = (root / 2.0 ** (n - 1 + _MIP_SWITCH)) ** (2.0 / 3.0)
        if inv_depth.min() > far:
            # Magnified ground (at least 2 pixels per texel even on a 2**j coarser
            # canvas): render it on that canvas, then upsample; nothing is lost.
            s_max = root * float(inv_depth.min()) ** -1.5
            j = 0
            limit = _CANVAS_TEXELS_PER_PX
            while j < self.ground_max_downscale and s_max * 2.0 ** (j + 1) <= limit:
                j += 1
            if j > 0:
                self._draw_ground_downscaled(image, G, 2**j)
                return
        else:
            image[...] = self._ground_mean
            sky = _clip_halfplane(rect, -G[2])
            if len(sky) >= 3:
                points = np.rint(sky * 16.0).astype(np.int32)
                cv2.fillConvexPoly(image, points, self.sky_gray, lineType=cv2.LINE_8, shift=4)
        _draw_plane(image, (0, 0), plane, G, rect, True, far)

    def _draw_ground_downscaled(self, image: NDArray[np.uint8], G: NDArray[np.float64],
                                factor: int) -> None:
        """The ground on a canvas ``factor`` times coarser, upsampled bilinearly.

        Canvas pixel i (with one pixel of margin) has its centre on image pixel
        ``factor * (i - 1) + (factor - 1) / 2``, which is the pixel-centre
        convention of ``cv2.resize``; the margin keeps the upsampling exact at
        the image borders.
        """
        height, width = image.shape
        w_low = -(-width // factor) + 2
        h_low = -(-height // factor) + 2
        off = (factor - 1) / 2.0 - factor
        S = np.array([[factor, 0.0, off], [0.0, factor, off], [0.0, 0.0, 1.0]])
        G_low = G @ S
        low = np.empty((h_low, w_low), np.uint8)
        rect = _rect_polygon(-0.5, -0.5, w_low - 0.5, h_low - 0.5)
        _draw_plane(low, (0, 0), self._ground, G_low, rect, True, 0.0)
        up = cv2.resize(low, (w_low * factor, h_low * factor), interpolation=cv2.INTER_LINEAR)
        image[...] = up[factor:factor + height, factor:factor + width]

    def _draw_platform(self, image: NDArray[np.uint8], T_w_c: NDArray[np.float64],
                       T_w_p: NDArray[np.float64]) -> None:
        height, width = image.shape
        T_p_c = invert_transform(T_w_p) @ T_w_c
        if T_p_c[2, 3] <= self.near_m:
            return  # camera at or below the board's top: its top face is not visible
        T_c_p = invert_transform(T_p_c)
        corners_c = self._board_corners_p @ T_c_p[:3, :3].T + T_c_p[:3, 3]
        clipped = corners_c[:, 2] <= self.near_m
        if np.all(clipped):
            return
        if np.any(clipped):
            corners_c = _clip_polygon(corners_c, corners_c[:, 2] - self.near_m)
        projected = corners_c @ self._K_ideal.T
        region = projected[:, :2] / projected[:, 2:3]
        region = _clip_halfplane(region, np.array([1.0, 0.0, 0.5]))
        region = _clip_halfplane(region, np.array([-1.0, 0.0, width - 0.5]))
        region = _clip_halfplane(region, np.array([0.0, 1.0, 0.5]))
        region = _clip_halfplane(region, np.array([0.0, -1.0, height - 0.5]))
        if len(region) < 3:
            return
        box = _polygon_bbox(region, width, height)
        if box is None:
            return
        x0, y0, x1, y1 = box
        buffer = np.zeros((y1 - y0, x1 - x0, 2), np.uint8)
        G = _plane_from_image(self._K_ideal_inv, T_p_c)
        _draw_plane(buffer, (x0, y0), self._platform, G, region, not np.any(clipped), 0.0)
        view = image[y0:y1, x0:x1]
        premultiplied, alpha = buffer[..., 0], buffer[..., 1]
        background = cv2.multiply(view, 255 - alpha, scale=1.0 / 255.0)
        view[...] = cv2.add(background, premultiplied)
