"""Textures kept between runs (perch.sim.texture_cache): the ground tile
(perch.sim.ground.cached_ground) and the platform's, the same bytes as drawing them, a bad
file drawn again, nothing kept when turned off, only the most recently used kept."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from perch.sim.ground import cached_ground, make_ground
from perch.sim.texture_cache import CACHE_DIR_ENV, cache_dir

# A small tile (64 texels of 5 cm) keeps the test fast; the code path is the default's.
ARGS = ("solar_farm", 3, 3.2, 0.05)


def _fresh() -> np.ndarray:
    kind, seed, size_m, m_per_texel = ARGS
    return make_ground(kind, np.random.default_rng(seed), size_m, m_per_texel).image


def test_a_kept_texture_is_the_generated_one_byte_for_byte(tmp_path: Path) -> None:
    first = cached_ground(*ARGS, tmp_path)
    files = list(tmp_path.glob("ground-solar_farm-3-*.npy"))
    assert len(files) == 1 and not list(tmp_path.glob("*.tmp"))
    assert np.array_equal(first.image, _fresh())
    again = cached_ground(*ARGS, tmp_path)  # read from the file this time
    assert np.array_equal(again.image, _fresh()) and not again.image.flags.writeable
    assert again.m_per_texel == 0.05
    # Another seed or size is another file, not the first one's bytes.
    other = cached_ground("solar_farm", 4, 3.2, 0.05, tmp_path)
    assert len(list(tmp_path.glob("*.npy"))) == 2
    assert not np.array_equal(other.image, first.image)


@pytest.mark.parametrize("bad", [b"not a numpy file", "wrong shape"])
def test_a_bad_file_is_generated_again_and_replaced(tmp_path: Path, bad, caplog) -> None:
    cached_ground(*ARGS, tmp_path)
    (path,) = tmp_path.glob("*.npy")
    if bad == "wrong shape":
        np.save(path, np.zeros((8, 8), np.uint8))
    else:
        path.write_bytes(bad)
    with caplog.at_level(logging.WARNING, logger="perch.sim.texture_cache"):
        ground = cached_ground(*ARGS, tmp_path)
    assert np.array_equal(ground.image, _fresh())
    assert str(path) in caplog.text and "drawing it again" in caplog.text
    assert np.array_equal(np.load(path), _fresh())  # replaced


def test_a_folder_that_cannot_be_written_still_gives_the_texture(tmp_path: Path) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    assert np.array_equal(cached_ground(*ARGS, blocked).image, _fresh())


def test_the_folder_comes_from_the_environment(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    monkeypatch.setenv(CACHE_DIR_ENV, "off")
    assert cache_dir() is None
    assert np.array_equal(cached_ground(*ARGS, cache_dir()).image, _fresh())
    monkeypatch.delenv(CACHE_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "perch"


def test_only_the_most_recently_used_textures_are_kept(tmp_path: Path, monkeypatch) -> None:
    import os

    import perch.sim.texture_cache as texture_cache

    monkeypatch.setattr(texture_cache, "CACHE_MAX_FILES", 3)
    mine = tmp_path / "results.npy"  # a user's own file in the folder: never removed
    np.save(mine, np.arange(3))
    os.utime(mine, (0, 0))
    for seed in range(3):
        cached_ground("grass", seed, 3.2, 0.05, tmp_path)
    first = next(tmp_path.glob("ground-grass-0-*.npy"))
    os.utime(first, (1, 1))  # seed 0 used long ago ...
    cached_ground("grass", 1, 3.2, 0.05, tmp_path)  # ... seed 1 just now, read from its file
    cached_ground("grass", 9, 3.2, 0.05, tmp_path)  # a fourth: the least recently used goes
    names = sorted(p.name.split("-")[2] for p in tmp_path.glob("ground-*.npy"))
    assert names == ["1", "2", "9"]
    assert np.array_equal(np.load(mine), np.arange(3))
    assert all(p.stat().st_mode & 0o777 == 0o644 for p in tmp_path.glob("ground-*.npy"))


def test_the_platform_texture_kept_is_the_drawn_one(tmp_path: Path, monkeypatch) -> None:
    from perch.pattern import PAPER_PATTERN
    from perch.sim import render

    args = (PAPER_PATTERN, (0.5, 0.56), 0.002, 235, 20, 4)
    monkeypatch.setenv(CACHE_DIR_ENV, "off")
    render._platform_plane.cache_clear()
    drawn = render._platform_plane(*args)
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path))
    for _ in range(2):  # drawn and kept, then read from the file
        render._platform_plane.cache_clear()
        kept = render._platform_plane(*args)
        assert len(list(tmp_path.glob("platform-*.npy"))) == 1
        assert len(kept.levels) == len(drawn.levels)
        assert all(np.array_equal(a, b) for a, b in zip(kept.levels, drawn.levels, strict=True))
        assert (kept.x_min_m, kept.y_max_m) == (drawn.x_min_m, drawn.y_max_m)
    render._platform_plane.cache_clear()
