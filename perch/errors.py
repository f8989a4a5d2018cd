"""The root of perch's own errors (a foundation module: it imports nothing of perch).

Every error perch raises on purpose derives from :class:`PerchError`, and
also from the builtin it narrows (``class PatternError(PerchError,
ValueError)``), so ``except ValueError`` around a loader keeps working while
``perch``'s entry point (:func:`perch.cli.main`) turns any uncaught
``PerchError`` into exit status 2 and one line ``perch <cmd>: <message>``.
The message names the file, field or value at fault.
"""

from __future__ import annotations

__all__ = ["ConfigError", "PerchError"]


class PerchError(Exception):
    """An error perch raised on purpose; its message names what was wrong."""


class ConfigError(PerchError, ValueError):
    """A configuration value or file is invalid (the message names the file, field and value)."""
