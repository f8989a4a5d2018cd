"""Generated textures kept between runs: the simulator's ground tile and platform texture.

Both are pure functions of their arguments and of the code that draws them, and take a
noticeable part of a run's setup (the 2048 x 2048 ground about 1.1 s, the platform about
0.4 s). :func:`cached_array` keeps each in :func:`cache_dir` as a ``.npy`` file named by
a hash of its arguments (``key``), of the drawing module's source and of NumPy's, SciPy's
and OpenCV's versions: the same bytes, read in milliseconds. A file that cannot be read,
or is not the expected shape and type, is drawn again and replaced (said in the log); a
folder that cannot be written only costs the time. At most :data:`CACHE_MAX_FILES` are
kept, the least recently used going first (a campaign draws one ground per trial).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import scipy
from numpy.typing import NDArray

__all__ = ["CACHE_DIR_ENV", "CACHE_MAX_FILES", "cache_dir", "cached_array"]

_log = logging.getLogger(__name__)

#: Environment variable naming the folder textures are kept in between runs (default
#: ``$XDG_CACHE_HOME/perch``, else ``~/.cache/perch``); ``off``: none kept.
CACHE_DIR_ENV = "PERCH_CACHE_DIR"
#: Textures kept at most (4 MB for the default ground tile): the least recently used go
#: first.
CACHE_MAX_FILES = 16
#: The names :func:`cached_array` writes (``<prefix>-<20 hex digits>.npy``): only these
#: are ever removed, whatever else the folder holds.
_OWN_FILE = re.compile(r".+-[0-9a-f]{20}\.npy")


def cache_dir() -> Path | None:
    """The folder textures are kept in (:data:`CACHE_DIR_ENV`), or None when turned off."""
    named = os.environ.get(CACHE_DIR_ENV, "").strip()
    if named.lower() == "off":
        return None
    if named:
        return Path(named).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base) if base else Path.home() / ".cache") / "perch"


def _file_name(prefix: str, key: str, code: Path) -> str:
    versions = f"{np.__version__}|{scipy.__version__}|{cv2.__version__}"
    digest = hashlib.sha256(code.read_bytes() + f"|{key}|{versions}".encode()).hexdigest()
    return f"{prefix}-{digest[:20]}.npy"


def cached_array(prefix: str, key: str, code: Path, shape: tuple[int, ...],
                 make: Callable[[], NDArray[np.uint8]], folder: Path | None
                 ) -> NDArray[np.uint8]:
    """``make()`` (a uint8 array of ``shape``), kept in ``folder`` (None: not kept) as
    ``<prefix>-<hash>.npy``, the hash of ``key`` (every argument that decides the bytes),
    of the source file ``code`` that draws it and of the libraries' versions."""
    if folder is None:
        return make()
    path = folder / _file_name(prefix, key, code)
    try:
        image = np.load(path, allow_pickle=False)
        if image.shape == shape and image.dtype == np.uint8:
            _touch(path)
            return np.asarray(image)
        _log.warning("texture %s: shape %s %s, not %s uint8: drawing it again", path,
                     image.shape, image.dtype, shape)
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:
        _log.warning("texture %s unreadable (%s): drawing it again", path, exc)
    array = make()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, suffix=".npy.tmp", delete=False) as f:
            np.save(f, array, allow_pickle=False)
        os.chmod(f.name, 0o644)
        os.replace(f.name, path)
        _evict(folder)
    except OSError as exc:
        _log.info("texture not kept in %s (%s); set %s", folder, exc, CACHE_DIR_ENV)
    return array


def _touch(path: Path) -> None:
    """Mark ``path`` used now (its modification time: the eviction's order)."""
    try:
        os.utime(path)
    except OSError:
        pass


def _evict(folder: Path) -> None:
    """Keep the :data:`CACHE_MAX_FILES` most recently used textures in ``folder`` (its
    other files are never touched)."""
    def used(p: Path) -> float:
        try:
            return p.stat().st_mtime
        except OSError:
            return 0.0
    kept = sorted((p for p in folder.glob("*.npy") if _OWN_FILE.fullmatch(p.name)),
                  key=used, reverse=True)
    for old in kept[CACHE_MAX_FILES:]:
        try:
            old.unlink()
        except OSError:
            pass
