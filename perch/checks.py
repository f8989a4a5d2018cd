"""Checks of plain values at perch's boundaries (config files, dataclass fields, commands).

A foundation module: it imports nothing of perch. Each check raises the
caller's error class (``error``, a ``ValueError`` by default) with a message
that names the field (``name``, e.g. ``"MissionConfig.max_height_m"`` or
``"timeline[2].at_s"``) and quotes the value received, and returns the value
as the type it checked. A bool is never a number here (``True`` is an
``int`` to Python, never a height to perch). Why a small module rather than
a validation library: ``docs/architecture.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "angle_rad",
    "finite_number",
    "is_finite_number",
    "is_number",
    "keys",
    "positive",
    "whole_number",
]

_NUMBER = (int, float, np.integer, np.floating)


def is_number(value: Any) -> bool:
    """True for an int or float (numpy's too), False for a bool or anything else."""
    return not isinstance(value, bool) and isinstance(value, _NUMBER)


def is_finite_number(value: Any) -> bool:
    """True for a finite int or float (numpy's too); False for a bool, NaN, +-inf or a
    non-number."""
    return is_number(value) and math.isfinite(value)


def finite_number(name: str, value: Any, error: type[Exception] = ValueError, *,
                  minimum: float | None = None, strict: bool = False) -> float:
    """``value`` as a float, if it is a finite number (>= ``minimum``, or > it when
    ``strict``); else raises ``error("<name> must be a finite number, got <value>")``
    (or ``"<name> must be >= <minimum>, got <value>"``)."""
    if not is_finite_number(value):
        raise error(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and (value < minimum or (strict and value <= minimum)):
        raise error(f"{name} must be {'>' if strict else '>='} {minimum}, got {value!r}")
    return float(value)


def positive(name: str, value: Any, error: type[Exception] = ValueError) -> float:
    """``value`` as a float, if it is a finite number > 0; else raises
    ``error("<name> must be a finite number > 0, got <value>")``."""
    if not (is_finite_number(value) and value > 0):
        raise error(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def whole_number(name: str, value: Any, error: type[Exception] = ValueError, *,
                 minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int, if it is an integer (Python's or numpy's, not a bool, not a
    float) within ``minimum``..``maximum`` (each optional); else raises ``error`` with
    ``"<name> must be an integer >= <minimum>, got <value>"`` (or ``"<= <maximum>"``,
    or ``"<minimum>..<maximum>"`` when both are given)."""
    if minimum is not None and maximum is not None:
        wanted = f"an integer {minimum}..{maximum}"
    elif minimum is not None:
        wanted = f"an integer >= {minimum}"
    elif maximum is not None:
        wanted = f"an integer <= {maximum}"
    else:
        wanted = "an integer"
    if (isinstance(value, bool) or not isinstance(value, int | np.integer)
            or (minimum is not None and value < minimum)
            or (maximum is not None and value > maximum)):
        raise error(f"{name} must be {wanted}, got {value!r}")
    return int(value)


def keys(where: str, data: Any, allowed: Sequence[str], required: Sequence[str] = (),
         error: type[Exception] = ValueError) -> Mapping[str, Any]:
    """``data`` if it is a mapping with only ``allowed`` keys and every ``required`` one;
    else raises ``error`` naming ``where`` and the unknown or missing keys."""
    if not isinstance(data, Mapping):
        raise error(f"{where}: expected a mapping, got {data!r}")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    missing = [k for k in required if k not in data]
    if missing:
        raise error(f"{where}: missing {missing}")
    return data


def angle_rad(where: str, data: Mapping[str, Any], base: str,
              error: type[Exception] = ValueError, default: float | None = 0.0) -> float:
    """``data["<base>_rad"]`` or ``data["<base>_deg"]`` (not both) as radians; ``default``
    when neither is given (None: one of them is required)."""
    rad, deg = f"{base}_rad", f"{base}_deg"
    if rad in data and deg in data:
        raise error(f"{where}: give {rad} or {deg}, not both")
    if rad in data:
        return finite_number(f"{where}.{rad}", data[rad], error)
    if deg in data:
        return math.radians(finite_number(f"{where}.{deg}", data[deg], error))
    if default is None:
        raise error(f"{where}: missing {rad} (or {deg})")
    return default
