"""The fleet ground station: every vehicle of a fleet on one page (``docs/fleet.md``).

:func:`create_fleet_app` serves, with one operator token for the whole fleet:

- ``GET /``: the fleet page (``static/fleet.html``, ``fleet.js``): a plan view with every
  UAV and every robot a camera sees, and one card per vehicle (state, mode, link,
  height, camera, events) with its commands.
- ``GET /api/fleet``: the fleet snapshot (JSON): ``vehicles`` (``id`` and the vehicle's
  telemetry, as ``GET /api/telemetry`` of the single-vehicle station), ``plan`` (what
  the flight says of the plan frame: positions of UAVs and robots, separation).
- ``WS /ws/fleet``: that snapshot pushed at ``telemetry_rate_hz``.
- ``/vehicles/<id>/...``: vehicle ``<id>``'s own ground station API (the single-vehicle
  app of :func:`perch.groundstation.server.create_app` on its session, the same token):
  ``api/telemetry``, ``api/camera.jpg``, ``api/command``, ``ws/telemetry``,
  ``ws/camera``, ``ws/control``. A command sent there reaches that vehicle only; one
  operator is in control of a vehicle at a time (each vehicle's control link is its own).

Security is the single-vehicle station's (``docs/groundstation.md``): viewing is open,
commanding needs the token, the host header must be one of ``allowed_hosts``, request
bodies are limited; an unknown vehicle is 404 ``not_found``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from fastapi import FastAPI, WebSocket
from fastapi.middleware.trustedhost import TrustedHostMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from perch.groundstation.message import MAX_MESSAGE_BYTES
from perch.groundstation.server import (
    LOCAL_HOSTS,
    STATIC_DIR,
    BodySizeLimit,
    _AsciiJSONResponse,
    _clean,
    _error,
    _stream_json,
    create_app,
)
from perch.groundstation.session import FlightSession

__all__ = ["create_fleet_app", "fleet_snapshot"]

_POLICY_VIOLATION = 1008
#: A vehicle id as the fleet file allows it (it is a URL path segment here).
_ID_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_")


def fleet_snapshot(sessions: Mapping[str, FlightSession],
                   plan: Callable[[], Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The fleet page's data: each vehicle's telemetry (its id first) and the plan."""
    vehicles = [{"id": vid, **session.telemetry().as_dict()} for vid, session in
                sessions.items()]
    plan_data: Any = {}
    if plan is not None:
        try:
            plan_data = dict(plan())
        except Exception as exc:  # the flight's bug must not take the page down
            plan_data = {"error": f"{type(exc).__name__}: {exc}"}
    return _clean({"vehicles": vehicles, "plan": plan_data})


def create_fleet_app(sessions: Mapping[str, FlightSession], token: str, *,
                     plan: Callable[[], Mapping[str, Any]] | None = None,
                     info: Mapping[str, Any] | None = None,
                     allowed_hosts: Sequence[str] | None = LOCAL_HOSTS,
                     telemetry_rate_hz: float = 5.0, camera_rate_hz: float = 10.0) -> FastAPI:
    """The fleet ground station app (see the module docstring).

    sessions : vehicle id -> its :class:`~perch.groundstation.session.FlightSession`, in
        the fleet's priority order (the page lists them so). Ids: 1-32 letters, digits,
        ``-`` or ``_``.
    token : the one command token of the fleet (at least 16 characters).
    plan : the flight's plan view (:meth:`perch.flight.fleet.FleetFlight.snapshot`), or None.
    info : static facts shown on the page.
    allowed_hosts, telemetry_rate_hz, camera_rate_hz : as :func:`create_app`.
    """
    if not sessions:
        raise ValueError("a fleet ground station needs at least one vehicle")
    for vid in sessions:
        if not (isinstance(vid, str) and 0 < len(vid) <= 32 and set(vid) <= _ID_CHARS):
            raise ValueError(f"vehicle id {vid!r}: expected 1-32 letters, digits, '-' or '_'")
    if not (math.isfinite(telemetry_rate_hz) and 0 < telemetry_rate_hz <= 100):
        raise ValueError(f"telemetry_rate_hz must be in (0, 100] Hz, got {telemetry_rate_hz!r}")
    app = FastAPI(title="perch fleet ground station", docs_url=None, redoc_url=None,
                  openapi_url=None)
    if allowed_hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(allowed_hosts))
    app.add_middleware(BodySizeLimit, max_bytes=MAX_MESSAGE_BYTES)
    static = dict(info or {})
    period_s = 1.0 / telemetry_rate_hz

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "fleet.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/fleet")
    def fleet() -> JSONResponse:
        return _AsciiJSONResponse({**fleet_snapshot(sessions, plan), "info": _clean(static)})

    @app.websocket("/ws/fleet")
    async def fleet_ws(websocket: WebSocket) -> None:
        await _stream_json(websocket, lambda: {"type": "fleet", **fleet_snapshot(sessions, plan),
                                               "info": _clean(static)}, period_s)

    for vid, session in sessions.items():  # before the catch-all below: routes match in order
        app.mount(f"/vehicles/{vid}", create_app(
            session, token, allowed_hosts=None, telemetry_rate_hz=telemetry_rate_hz,
            camera_rate_hz=camera_rate_hz))

    @app.api_route("/vehicles/{vehicle}/{rest:path}", methods=["GET", "POST"],
                   include_in_schema=False)
    def unknown_vehicle(vehicle: str, rest: str) -> JSONResponse:
        return _error(404, "not_found", f"no vehicle {vehicle!r} in this fleet; vehicles: "
                                        f"{', '.join(sessions)}")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app
