"""The web ground station: a page in the operator's browser to watch and direct a flight.

:mod:`perch.groundstation.session` bridges a flight's thread and the web server
(:class:`ControllerSession`, one operator in control at a time);
:mod:`perch.groundstation.message` is the wire format (every refusal says why);
:mod:`perch.groundstation.server` is the FastAPI
app (:func:`create_app`) and a uvicorn runner (:class:`BackgroundServer`).
``docs/groundstation.md`` documents the page, the API and the security choices.
The server is imported lazily: ``import perch.groundstation`` stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from perch.groundstation.session import (
    CommandError,
    ControllerSession,
    EventRecord,
    FlightSession,
    Telemetry,
    parse_command,
)

if TYPE_CHECKING:
    from perch.groundstation.server import BackgroundServer, create_app, generate_token

__all__ = [
    "BackgroundServer",
    "CommandError",
    "ControllerSession",
    "EventRecord",
    "FlightSession",
    "Telemetry",
    "create_app",
    "generate_token",
    "parse_command",
]


def __getattr__(name: str) -> Any:
    if name in ("BackgroundServer", "create_app", "generate_token"):
        from perch.groundstation import server

        return getattr(server, name)
    raise AttributeError(f"module 'perch.groundstation' has no attribute {name!r}")
