"""Procedural, seeded, tileable ground textures for the renderer.

A :class:`GroundTexture` is one square tile of the ground plane ``z_w = 0``
(world frame ``w``: ENU, z up), repeated without seams in x and y. Texel
``(u, v)`` (column, row) has its centre at ``x_w = (u + 0.5) * m_per_texel``,
``y_w = size_y_m - (v + 0.5) * m_per_texel`` (image rows go down, world +y
goes up: north is the top of the texture), the same convention as
:meth:`perch.pattern.Pattern.render`.

Two kinds: ``"solar_farm"`` (the paper's site: east-west rows of dark solar
modules with light frames and gaps, their shadows, on gravel and grass) and
``"grass"`` (natural ground only). Everything is periodic by construction
(spectral noise synthesised with the FFT, row and module pitches that divide
the tile), so the tile repeats seamlessly. The default tile is 2048 texels of
1 cm (20.48 m): a power of two, so the renderer can build exact mip levels
down to a few texels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.fft
from numpy.typing import NDArray

from perch.checks import is_finite_number
from perch.errors import ConfigError
from perch.sim.texture_cache import cache_dir, cached_array

__all__ = [
    "GROUND_KINDS",
    "GroundError",
    "GroundTexture",
    "cached_ground",
    "default_ground",
    "grass_ground",
    "make_ground",
    "solar_farm_ground",
]

GroundKind = Literal["solar_farm", "grass"]
#: The kinds :func:`make_ground` knows.
GROUND_KINDS: tuple[str, ...] = ("solar_farm", "grass")


class GroundError(ConfigError):
    """A ground texture description is invalid; the message names the field."""


@dataclass(frozen=True, eq=False)
class GroundTexture:
    """One tile of the ground plane, repeated infinitely in x and y.

    image : (rows, cols) uint8 grayscale; row 0 is the north (+y) edge.
    m_per_texel : size of one texel (m), square texels.
    The tile covers ``0 <= x_w < cols * m_per_texel``,
    ``0 <= y_w < rows * m_per_texel``; see the module docstring for texel centres.
    """

    image: NDArray[np.uint8]
    m_per_texel: float

    def __post_init__(self) -> None:
        image = np.asarray(self.image)
        if image.ndim != 2 or image.dtype != np.uint8 or min(image.shape) < 2:
            raise GroundError(f"image must be a 2-D uint8 array of at least 2x2 texels, got "
                              f"dtype {image.dtype} shape {image.shape}")
        if not (is_finite_number(self.m_per_texel) and self.m_per_texel > 0):
            raise GroundError(f"m_per_texel must be a positive number, got {self.m_per_texel!r}")
        image = np.ascontiguousarray(image)
        image.setflags(write=False)
        object.__setattr__(self, "image", image)
        object.__setattr__(self, "m_per_texel", float(self.m_per_texel))

    @property
    def size_m(self) -> tuple[float, float]:
        """Tile size ``(x, y)`` in metres."""
        rows, cols = self.image.shape
        return cols * self.m_per_texel, rows * self.m_per_texel

    @property
    def mean_gray(self) -> float:
        """Mean gray level (what the ground looks like from very far away)."""
        return float(self.image.mean())

    @classmethod
    def uniform(cls, gray: int = 128, texels: int = 64, m_per_texel: float = 0.32,
                ) -> GroundTexture:
        """A featureless ground of one gray level."""
        if not 0 <= gray <= 255:
            raise GroundError(f"gray must be within 0..255, got {gray!r}")
        return cls(np.full((texels, texels), gray, np.uint8), m_per_texel)


def _texel_count(size_m: float, m_per_texel: float) -> int:
    for name, value in (("size_m", size_m), ("m_per_texel", m_per_texel)):
        if not (is_finite_number(value) and value > 0):
            raise GroundError(f"{name} must be a positive number, got {value!r}")
    n = round(size_m / m_per_texel)
    if n < 16 or abs(n * m_per_texel - size_m) > 1e-6 * size_m:
        raise GroundError(f"size_m ({size_m!r}) must be a whole number (>= 16) of texels of "
                          f"m_per_texel ({m_per_texel!r})")
    if n > 8192:
        raise GroundError(f"size_m / m_per_texel = {n} texels is too large (max 8192)")
    return n


def _periodic_noise(rng: np.random.Generator, n: int, m_per_texel: float,
                    bands: tuple[tuple[float, float], ...]) -> NDArray[np.float32]:
    """Sum of periodic band-limited Gaussian noises, each of unit-free weight.

    ``bands`` holds ``(wavelength_m, weight)``: each band is white noise
    filtered by a Gaussian ring around spatial frequency ``1 / wavelength_m``
    (plus low frequencies for the longest band), then scaled to standard
    deviation ``weight``. Periodic with period ``n`` texels in both axes.
    """
    white = rng.standard_normal((n, n), dtype=np.float32)
    spectrum = scipy.fft.rfft2(white)
    fy = np.fft.fftfreq(n, d=m_per_texel)[:, None]
    fx = np.fft.rfftfreq(n, d=m_per_texel)[None, :]
    radius = np.sqrt(fx * fx + fy * fy)
    # Each rfft column but the first (and the last, n even) stands for two bins.
    multiplicity = np.full(fx.shape, 2.0)
    multiplicity[0, 0] = 1.0
    if n % 2 == 0:
        multiplicity[0, -1] = 1.0
    total = np.zeros(radius.shape)
    for wavelength_m, weight in bands:
        f0 = 1.0 / wavelength_m
        gain = np.exp(-0.5 * ((radius - f0) / (0.5 * f0)) ** 2)
        # Unit white noise filtered by gain has variance mean(gain**2) over all bins.
        std = math.sqrt(float((multiplicity * gain * gain).sum()) / (n * n))
        if std > 0:
            total += gain * (weight / std)
    return np.asarray(scipy.fft.irfft2(spectrum * total.astype(np.float32), s=(n, n)),
                      dtype=np.float32)


def _natural_ground(rng: np.random.Generator, n: int, m_per_texel: float,
                    mean_gray: float, contrast: float) -> NDArray[np.float32]:
    """Grass / gravel: patches of a few metres, tufts of decimetres, grain of texels."""
    field = _periodic_noise(rng, n, m_per_texel,
                            ((4.0, 12.0), (0.8, 10.0), (0.15, 10.0), (0.04, 9.0)))
    grain = rng.standard_normal((n, n), dtype=np.float32) * np.float32(7.0)
    return np.float32(mean_gray) + np.float32(contrast) * (field + grain)


def grass_ground(rng: np.random.Generator, size_m: float = 20.48,
                 m_per_texel: float = 0.01) -> GroundTexture:
    """Natural ground only: grass with darker and lighter patches, seeded by ``rng``."""
    n = _texel_count(size_m, m_per_texel)
    image = _natural_ground(rng, n, m_per_texel, mean_gray=110.0, contrast=1.0)
    return GroundTexture(np.clip(np.rint(image), 0, 255).astype(np.uint8), m_per_texel)


def solar_farm_ground(rng: np.random.Generator, size_m: float = 20.48,
                      m_per_texel: float = 0.01, row_pitch_m: float = 5.12,
                      row_depth_m: float = 2.048, module_width_m: float = 1.024,
                      ) -> GroundTexture:
    """Rows of solar modules running east-west (along x) over gravel and grass.

    Each row is ``row_depth_m`` deep (y) and made of two modules across its
    depth and modules ``module_width_m`` wide along it, each module a dark
    glass of 6 x 6 cells with thin lighter cell lines, a light aluminium frame
    and a light gap to its neighbours; a soft shadow lies north of each row.
    Pitches are rounded so that a whole number of rows and modules fits the
    tile (so the tile repeats seamlessly); seeded by ``rng``.
    """
    n = _texel_count(size_m, m_per_texel)
    for name, value in (("row_pitch_m", row_pitch_m), ("row_depth_m", row_depth_m),
                        ("module_width_m", module_width_m)):
        if not (is_finite_number(value) and value > 0):
            raise GroundError(f"{name} must be a positive number, got {value!r}")
    if row_depth_m >= row_pitch_m:
        raise GroundError(f"row_depth_m ({row_depth_m!r}) must be less than row_pitch_m "
                          f"({row_pitch_m!r})")
    tile_m = n * m_per_texel
    pitch_m = tile_m / max(1, round(tile_m / row_pitch_m))
    module_m = tile_m / max(1, round(tile_m / module_width_m))
    depth_m = min(row_depth_m, 0.9 * pitch_m)

    image = _natural_ground(rng, n, m_per_texel, mean_gray=120.0, contrast=1.0)
    x = ((np.arange(n, dtype=np.float64) + 0.5) * m_per_texel)[None, :]
    y = (tile_m - (np.arange(n, dtype=np.float64) + 0.5) * m_per_texel)[:, None]

    # Position within the row (0..depth is the row) and within the module; rows
    # start 0.3 pitch north of the tile's edge and modules 0.37 module east of
    # it, so that no line of the layout runs along the seam (any offset keeps
    # the tile periodic).
    y = y - 0.3 * pitch_m
    x = x - 0.37 * module_m
    y_row = np.mod(y, pitch_m)
    in_row = y_row < depth_m
    module_y_m = depth_m / 2.0
    y_mod = np.mod(y_row, module_y_m)
    x_mod = np.mod(x, module_m)
    row_index = np.floor(y / pitch_m).astype(np.int64) % round(tile_m / pitch_m)
    col_index = np.floor(x / module_m).astype(np.int64) % round(tile_m / module_m)
    half_index = (y_row >= module_y_m).astype(np.int64)

    # Shadow north of each row: darker ground, soft edge over ~0.3 m.
    shadow_depth_m = 0.35 * (pitch_m - depth_m)
    d_north = y_row - depth_m
    shadow = np.clip(1.0 - d_north / shadow_depth_m, 0.0, 1.0) * (d_north >= 0)
    shadow = np.minimum(1.0, 1.5 * shadow)
    image *= (1.0 - 0.45 * shadow).astype(np.float32)

    # Per-module glass brightness (sky reflection varies by module) and a gentle gradient.
    n_rows, n_cols = round(tile_m / pitch_m), round(tile_m / module_m)
    module_gray = 42.0 + 10.0 * rng.standard_normal((n_rows, 2, n_cols))
    glass = module_gray[row_index, half_index, col_index]
    glass = glass + 8.0 * np.sin(2.0 * np.pi * x / tile_m + 1.0) * np.cos(2.0 * np.pi * y / tile_m)
    glass = glass + 3.0 * rng.standard_normal((n, n))
    cell_x, cell_y = module_m / 6.0, module_y_m / 6.0
    # One texel wide lines: the texel whose centre is nearest each cell boundary.
    half = 0.5 * m_per_texel
    on_line = ((np.mod(x_mod + half, cell_x) < m_per_texel)
               | (np.mod(y_mod + half, cell_y) < m_per_texel))
    glass = np.where(on_line, glass + 30.0, glass)
    frame_m, gap_m = 0.03, 0.02
    dx = np.minimum(x_mod, module_m - x_mod)
    dy = np.minimum(y_mod, module_y_m - y_mod)
    edge = np.minimum(dx, dy)
    frame_gray = 175.0 + 6.0 * rng.standard_normal((n, n))
    panel = np.where(edge < frame_m, frame_gray, glass)
    gap = (dx < gap_m / 2.0) & in_row
    panel = np.where(gap, image * 0.7, panel)
    image = np.where(in_row, panel, image)
    return GroundTexture(np.clip(np.rint(image), 0, 255).astype(np.uint8), m_per_texel)


def make_ground(kind: GroundKind, rng: np.random.Generator, size_m: float = 20.48,
                m_per_texel: float = 0.01) -> GroundTexture:
    """A ground texture of the given kind (``"solar_farm"`` or ``"grass"``), seeded by ``rng``."""
    if kind == "solar_farm":
        return solar_farm_ground(rng, size_m, m_per_texel)
    if kind == "grass":
        return grass_ground(rng, size_m, m_per_texel)
    raise GroundError(f"unknown ground kind {kind!r}; use one of {', '.join(GROUND_KINDS)}")


def cached_ground(kind: GroundKind, seed: int, size_m: float, m_per_texel: float,
                  folder: Path | None) -> GroundTexture:
    """:func:`make_ground` with ``np.random.default_rng(seed)``, kept in ``folder`` (None:
    not kept; :func:`perch.sim.texture_cache.cached_array`): the same bytes as generating
    it (about 1 CPU s for the default tile), read in milliseconds."""
    n = _texel_count(size_m, m_per_texel)

    def make() -> NDArray[np.uint8]:
        return make_ground(kind, np.random.default_rng(seed), size_m, m_per_texel).image
    image = cached_array(f"ground-{kind}-{seed}", f"{kind}|{seed}|{size_m!r}|{m_per_texel!r}",
                         Path(__file__), (n, n), make, folder)
    return GroundTexture(image, m_per_texel)


@lru_cache(maxsize=8)
def default_ground(kind: GroundKind = "solar_farm", seed: int = 0, size_m: float = 20.48,
                   m_per_texel: float = 0.01) -> GroundTexture:
    """:func:`make_ground` with ``np.random.default_rng(seed)``, cached in the process (the
    texture is read-only, so sharing it is safe) and between runs in
    :func:`perch.sim.texture_cache.cache_dir` (:func:`cached_ground`)."""
    return cached_ground(kind, seed, size_m, m_per_texel, cache_dir())
