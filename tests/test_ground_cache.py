"""The ground texture kept between runs (perch.sim.ground.cached_ground): the same bytes as
generating it, a bad file generated again, nothing kept when turned off."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from perch.sim.ground import (
    CACHE_DIR_ENV,
    cached_ground,
    ground_cache_dir,
    make_ground,
)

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
    with caplog.at_level(logging.WARNING, logger="perch.sim.ground"):
        ground = cached_ground(*ARGS, tmp_path)
    assert np.array_equal(ground.image, _fresh())
    assert str(path) in caplog.text and "generating it again" in caplog.text
    assert np.array_equal(np.load(path), _fresh())  # replaced


def test_a_folder_that_cannot_be_written_still_gives_the_texture(tmp_path: Path) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    assert np.array_equal(cached_ground(*ARGS, blocked).image, _fresh())


def test_the_folder_comes_from_the_environment(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "mine"))
    assert ground_cache_dir() == tmp_path / "mine"
    monkeypatch.setenv(CACHE_DIR_ENV, "off")
    assert ground_cache_dir() is None
    assert np.array_equal(cached_ground(*ARGS, ground_cache_dir()).image, _fresh())
    monkeypatch.delenv(CACHE_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert ground_cache_dir() == tmp_path / "xdg" / "perch"
