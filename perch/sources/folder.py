"""A folder of images as a camera source.

Images (``.png``, ``.jpg``, ``.jpeg``, ``.bmp``, ``.tif``, ``.tiff``,
``.pgm``, ``.ppm``) are read in natural order of their names
(``frame_2.png`` before ``frame_10.png``). Timestamps come from, in order:

1. ``timestamps`` given explicitly, or a sidecar ``timestamps.csv`` /
   ``timestamps.json`` in the folder:
   - CSV: a header with ``file`` and ``t_s`` columns, one row per image;
     or one ``t_s`` column, one row per image in reading order;
   - JSON: ``{"frame_0001.png": 0.033, ...}`` or a list of times in reading
     order;
   every image must have one, and they must increase in reading order;
2. ``rate_hz``: ``t_s = start_s + index / rate_hz``.

The clock is ``"sidecar"``: whatever the sidecar's times are on. A file that
cannot be decoded, or whose size differs from the first image's, raises
:class:`~perch.sources.base.CorruptFrameError` naming it; the next read goes
on with the next file.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perch.sources.base import RawFrame, SourceBase, SourceOpenError

__all__ = ["IMAGE_SUFFIXES", "SIDECAR_NAMES", "FolderSource", "load_timestamps"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
SIDECAR_NAMES = ("timestamps.csv", "timestamps.json")


def _natural_key(path: Path) -> list[Any]:
    return [int(part) if part.isdigit() else part.lower()
            for part in re.split(r"(\d+)", path.name)]


def _times_from_rows(rows: list[Any], files: list[Path], where: str) -> list[float]:
    names = [f.name for f in files]
    if rows and isinstance(rows[0], tuple):  # (name, t) pairs
        by_name: dict[str, Any] = {}
        for name, value in rows:
            if name in by_name:
                raise SourceOpenError(f"{where}: {name} is listed twice")
            by_name[name] = value
        unknown = sorted(set(by_name) - set(names))
        if unknown:
            raise SourceOpenError(f"{where}: times for files that are not images in the "
                                  f"folder: {unknown[:5]}")
        missing = [n for n in names if n not in by_name]
        if missing:
            raise SourceOpenError(f"{where}: no time for {len(missing)} image(s), "
                                  f"e.g. {missing[:3]}")
        values = [by_name[n] for n in names]
    else:
        if len(rows) != len(files):
            raise SourceOpenError(f"{where}: {len(rows)} times for {len(files)} images")
        values = rows
    times: list[float] = []
    for name, value in zip(names, values, strict=True):
        try:
            t = float(value)
        except (TypeError, ValueError):
            raise SourceOpenError(f"{where}: time of {name} is not a number: {value!r}") from None
        if not math.isfinite(t):
            raise SourceOpenError(f"{where}: time of {name} is not finite: {value!r}")
        if times and t <= times[-1]:
            raise SourceOpenError(f"{where}: time of {name} ({t}) does not increase "
                                  f"(previous {times[-1]}); times must follow the names' order")
        times.append(t)
    return times


def load_timestamps(path: str | Path, files: list[Path]) -> list[float]:
    """The capture time (s) of each of ``files`` from a CSV or JSON sidecar."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SourceOpenError(f"{where}: cannot read the timestamps: {exc.strerror}") from None
    rows: list[Any]
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SourceOpenError(f"{where}: not valid JSON: {exc}") from None
        if isinstance(data, dict):
            rows = list(data.items())
        elif isinstance(data, list):
            rows = data
        else:
            raise SourceOpenError(f"{where}: expected a mapping file -> t_s or a list of t_s")
    else:
        table = list(csv.reader(line for line in text.splitlines() if line.strip()))
        if not table:
            raise SourceOpenError(f"{where}: empty")
        header = [h.strip().lower() for h in table[0]]
        if header == ["file", "t_s"] or header == ["t_s", "file"]:
            i_file, i_t = header.index("file"), header.index("t_s")
            rows = []
            for number, row in enumerate(table[1:], start=2):
                if len(row) != 2:
                    raise SourceOpenError(f"{where}: line {number}: expected file,t_s, "
                                          f"got {row!r}")
                rows.append((row[i_file].strip(), row[i_t].strip()))
        elif header == ["t_s"]:
            rows = [row[0] if len(row) == 1 else row for row in table[1:]]
        else:
            raise SourceOpenError(f"{where}: the header must be 'file,t_s' or 't_s', "
                                  f"got {table[0]!r}")
    return _times_from_rows(rows, files, where)


class FolderSource(SourceBase):
    """Images of a folder, in natural name order (see the module docstring).

    folder : the folder.
    rate_hz : nominal rate; used for timestamps when there is no sidecar.
    timestamps : a sidecar file (default: ``timestamps.csv`` or ``.json`` in the folder).
    start_s : time of the first image when timestamps come from ``rate_hz``.
    size : ``(width_px, height_px)`` every image must have (default: the first
        readable image's).
    """

    def __init__(self, folder: str | Path, *, rate_hz: float | None = None,
                 timestamps: str | Path | None = None, start_s: float = 0.0,
                 size: tuple[int, int] | None = None) -> None:
        self.folder = Path(folder)
        super().__init__(self.folder.name or str(self.folder), size=size, rate_hz=rate_hz,
                         clock="sidecar")
        if not self.folder.is_dir():
            raise SourceOpenError(f"{self.folder}: no such folder")
        self.files = sorted((f for f in self.folder.iterdir()
                             if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES),
                            key=_natural_key)
        if not self.files:
            raise SourceOpenError(f"{self.folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        sidecar = Path(timestamps) if timestamps is not None else next(
            (self.folder / n for n in SIDECAR_NAMES if (self.folder / n).is_file()), None)
        if sidecar is not None:
            self.times_s = load_timestamps(sidecar, self.files)
            self.timestamps_from = str(sidecar)
        elif rate_hz is not None:
            if not math.isfinite(start_s):
                raise ValueError(f"{self.folder}: start_s must be finite, got {start_s!r}")
            self.times_s = [start_s + i / rate_hz for i in range(len(self.files))]
            self.timestamps_from = f"{rate_hz:g} Hz"
        else:
            raise SourceOpenError(f"{self.folder}: no timestamps: give rate_hz or a sidecar "
                                  f"({' or '.join(SIDECAR_NAMES)} in the folder)")
        if self._rate_hz is None and len(self.times_s) > 1:
            self._rate_hz = (len(self.times_s) - 1) / (self.times_s[-1] - self.times_s[0])
        self._position = 0

    def __len__(self) -> int:
        return len(self.files)

    def _next(self, timeout_s: float) -> RawFrame | None:
        if self._position >= len(self.files):
            return None
        index = self._position
        self._position += 1
        path = self.files[index]
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is not None and image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        if image is not None and image.ndim == 3 and image.shape[2] == 1:
            image = np.ascontiguousarray(image[:, :, 0])
        return RawFrame(image, self.times_s[index], index, what=path.name)
