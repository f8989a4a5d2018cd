"""The overwrite rule of perch's commands: an existing output is never silently replaced.

Every command that writes files checks them *before* it starts working
(a campaign before its first trial, a simulation before its first step):

- nothing of perch's outputs is there yet: it goes ahead (a missing folder is
  created; a folder holding only other files is fine, they are left alone);
- some are there: it refuses (exit status 2), naming the folder and the files,
  unless ``--overwrite`` is given; then *all* of perch's own outputs there
  (every name the command ever writes, not only those this run will write) are
  removed first, so that nothing of the earlier run is left beside the new one;
- a file perch did not write is never touched, even with ``--overwrite``: it is
  left where it is and the command says so (:attr:`PreparedFolder.others`);
- the place cannot be used (a file where a folder is needed, a folder where a
  file is needed, a folder that cannot be created or written): it refuses.

:func:`prepare_output_folder` is for a command writing a folder of files
(``perch sim``, ``perch campaign``, ``perch experiment``);
:func:`prepare_output_files` for one writing named files (``perch pattern``,
a flight log). Both raise :class:`OutputError` with a one-line message for the
command to print.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from perch.errors import PerchError

__all__ = ["OutputError", "PreparedFolder", "prepare_output_files", "prepare_output_folder"]


class OutputError(PerchError, ValueError):
    """An output place perch may not or cannot write; the message names it."""


@dataclass(frozen=True)
class PreparedFolder:
    """What :func:`prepare_output_folder` did.

    removed : perch's outputs of an earlier run it removed (``--overwrite``).
    others : entries of the folder perch did not write, left untouched, by name.
    """

    folder: Path
    removed: tuple[Path, ...]
    others: tuple[str, ...]

    def note(self, command: str) -> str:
        """A one-line note for stderr about an overwrite ("" if nothing was removed)."""
        if not self.removed:
            return ""
        text = (f"{command}: --overwrite: removed {len(self.removed)} file(s) of an earlier "
                f"run in {self.folder}")
        if self.others:
            text += f"; left what perch did not write: {_names(self.others)}"
        return text


def _names(names: Sequence[str], limit: int = 6) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _check_writable(folder: Path) -> None:
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise OutputError(f"cannot write in {folder}: {exc.strerror or exc}") from None


def prepare_output_folder(folder: Path, names: Iterable[str], *, overwrite: bool,
                          option: str = "--out") -> PreparedFolder:
    """Make ``folder`` ready for a command's outputs, by the rule in the module docstring.

    names : every file the command writes in ``folder``, relative to it; a name may be
        a glob pattern (``"scenarios/seed-*.yaml"``) and may lie in a subfolder (which
        is removed too when ``--overwrite`` leaves it empty).
    overwrite : the command's ``--overwrite``.
    option : the option naming the folder, for the messages.

    Creates the folder (and its parents) if missing and checks that it can be written.
    Raises :class:`OutputError` (the message names the folder and the files) when
    perch's outputs are there and ``overwrite`` is False, when one of them is a
    folder, or when the folder cannot be created or written.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the folder {option} {folder}: "
                          f"{exc.strerror or exc}") from None
    found: list[Path] = []
    for name in names:
        matches = sorted(folder.glob(name)) if any(c in name for c in "*?[") else \
            [folder / name]
        found += [p for p in matches if p.exists() or p.is_symlink()]
    found = sorted(set(found))
    dirs = [p for p in found if p.is_dir() and not p.is_symlink()]
    if dirs:
        raise OutputError(f"{dirs[0]} is a folder where perch writes a file; move it away "
                          f"or choose another {option}")
    if found and not overwrite:
        rel = [str(p.relative_to(folder)) for p in found]
        raise OutputError(f"{folder} already holds perch's outputs of an earlier run "
                          f"({_names(rel)}); add --overwrite to replace them, or choose "
                          f"another {option}")
    for path in found:
        try:
            path.unlink()
        except OSError as exc:
            raise OutputError(f"--overwrite: cannot remove {path}: "
                              f"{exc.strerror or exc}") from None
    for parent in sorted({p.parent for p in found if p.parent != folder}, reverse=True):
        try:
            parent.rmdir()  # only if now empty; a user's file in it keeps it
        except OSError:
            pass
    _check_writable(folder)
    others = tuple(sorted(p.name for p in folder.iterdir()))
    return PreparedFolder(folder, tuple(found), others)


def prepare_output_files(paths: Sequence[Path], *, overwrite: bool,
                         option: str = "--out") -> None:
    """Check that the files ``paths`` may be written (replaced only with ``overwrite``).

    Raises :class:`OutputError` naming the path when one is a folder, when one
    exists and ``overwrite`` is False (all existing ones are named), or when its
    folder is missing or cannot be written. Nothing is removed: the command
    replaces each file when it writes it.
    """
    for path in paths:
        if path.is_dir():
            raise OutputError(f"{option}: {path} is a folder, not a file")
    existing = [str(p) for p in paths if p.exists() or p.is_symlink()]
    if existing and not overwrite:
        raise OutputError(f"{_names(existing)} already exist(s); add --overwrite to "
                          f"replace, or choose another {option}")
    for parent in dict.fromkeys(p.parent for p in paths):
        if not parent.is_dir():
            raise OutputError(f"{option}: the folder {parent} does not exist")
        _check_writable(parent)
