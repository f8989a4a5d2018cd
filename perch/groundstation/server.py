"""The web ground station: a FastAPI app over a :class:`~perch.groundstation.session.FlightSession`.

Endpoints (``docs/groundstation.md`` gives the message formats):

- ``GET /``: the page (``static/index.html``, ``app.js``, ``style.css``; nothing
  fetched from elsewhere).
- ``GET /api/telemetry``: a telemetry snapshot (JSON).
- ``GET /api/camera.jpg``: the newest annotated camera image (``X-Frame-Seq`` header).
- ``POST /api/command``: one command (JSON), needs ``Authorization: Bearer <token>``.
- ``WS /ws/telemetry``: snapshots pushed at ``telemetry_rate_hz``.
- ``WS /ws/camera``: JPEG frames (binary messages) as they are published.
- ``WS /ws/control``: authenticate with the first message, then commands (the
  page's teleoperation stream); closing it zeroes a moving teleop set-point.

Security: viewing (telemetry, camera) is open, commanding needs the token
(compared in constant time); the host header must be one of ``allowed_hosts``
(defeats DNS rebinding against a localhost server) and a browser's websocket must
come from the page's own origin. Every refusal is JSON ``{"error": kind,
"reason": text}``: kinds ``unauthorized`` (401, no token), ``forbidden`` (403,
wrong token), ``malformed`` (400 not JSON, 422 not a valid command),
``too_large`` (413), ``not_found`` (404).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import secrets
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import uvicorn
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.middleware.trustedhost import TrustedHostMiddleware

from perch.groundstation.session import CommandError, FlightSession, parse_command

__all__ = [
    "LOCAL_HOSTS",
    "MAX_MESSAGE_BYTES",
    "BackgroundServer",
    "create_app",
    "generate_token",
    "parse_message",
]

STATIC_DIR = Path(__file__).with_name("static")
#: Host names a server bound to localhost answers to.
LOCAL_HOSTS = ("127.0.0.1", "localhost")
#: A command message is a few dozen bytes: anything past this is refused.
MAX_MESSAGE_BYTES = 4096
#: Seconds a control websocket has to send its auth message.
_AUTH_TIMEOUT_S = 5.0
#: Websocket close code for a policy violation (RFC 6455).
_POLICY_VIOLATION = 1008


def generate_token() -> str:
    """A fresh command token (``secrets.token_urlsafe``, 32 characters)."""
    return secrets.token_urlsafe(24)


def _error(status: int, kind: str, reason: str, headers: dict[str, str] | None = None
           ) -> JSONResponse:
    return JSONResponse({"error": kind, "reason": reason}, status_code=status, headers=headers)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_message(raw: bytes | str) -> Any:
    """Decode one JSON message; raises ``ValueError`` (saying why) for anything else.

    NaN and Infinity (which Python's JSON reader would accept) are refused.
    """
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ValueError(f"message of {len(raw)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        return json.loads(raw, parse_constant=_reject_constant)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"not JSON: {exc}") from None


def _clean(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None (strict JSON for the browser)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _origin_ok(websocket: WebSocket) -> bool:
    """A browser's websocket must come from the page's own origin (no cross-site reads)."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True  # not a browser (scripts, tests)
    return urlsplit(origin).netloc == websocket.headers.get("host", "")


class _Auth:
    def __init__(self, token: str) -> None:
        if not isinstance(token, str) or len(token) < 16:
            raise ValueError("token must be a text of at least 16 characters "
                             "(use generate_token())")
        self._token = token.encode()

    def matches(self, candidate: object) -> bool:
        return isinstance(candidate, str) and secrets.compare_digest(candidate.encode(),
                                                                     self._token)

    def check_header(self, header: str | None) -> JSONResponse | None:
        """None when the header carries the token, else the refusal."""
        if not header:
            return _error(401, "unauthorized", "missing token: send the header "
                          "'Authorization: Bearer <token>' (the token perch printed at start)",
                          {"WWW-Authenticate": "Bearer"})
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not value.strip():
            return _error(401, "unauthorized", "the Authorization header must be "
                          "'Bearer <token>'", {"WWW-Authenticate": "Bearer"})
        if not self.matches(value.strip()):
            return _error(403, "forbidden", "wrong token")
        return None


def create_app(session: FlightSession, token: str, *,
               allowed_hosts: Sequence[str] | None = LOCAL_HOSTS,
               telemetry_rate_hz: float = 10.0, camera_rate_hz: float = 30.0) -> FastAPI:
    """The ground station app for ``session``.

    token : what commands must carry (:func:`generate_token`).
    allowed_hosts : host names the app answers to (None: any, for a server bound to a
        network interface on purpose).
    telemetry_rate_hz, camera_rate_hz : how often the websockets look for news.
    """
    for name, rate in (("telemetry_rate_hz", telemetry_rate_hz),
                       ("camera_rate_hz", camera_rate_hz)):
        if not (math.isfinite(rate) and 0 < rate <= 100):
            raise ValueError(f"{name} must be in (0, 100] Hz, got {rate!r}")
    auth = _Auth(token)
    app = FastAPI(title="perch ground station", docs_url=None, redoc_url=None,
                  openapi_url=None)
    if allowed_hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(allowed_hosts))
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    telemetry_period_s = 1.0 / telemetry_rate_hz
    camera_period_s = 1.0 / camera_rate_hz

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/telemetry")
    def telemetry() -> JSONResponse:
        return JSONResponse(_clean(session.telemetry().as_dict()))

    @app.get("/api/camera.jpg")
    def camera() -> Response:
        frame = session.frame_jpeg()
        if frame is None:
            return _error(404, "not_found", "no camera frame yet")
        seq, jpeg = frame
        return Response(jpeg, media_type="image/jpeg",
                        headers={"X-Frame-Seq": str(seq), "Cache-Control": "no-store"})

    @app.post("/api/command")
    async def command(request: Request) -> JSONResponse:
        refused = auth.check_header(request.headers.get("authorization"))
        if refused is not None:
            return refused
        body = await request.body()
        if len(body) > MAX_MESSAGE_BYTES:
            return _error(413, "too_large", f"message of {len(body)} bytes > "
                                            f"{MAX_MESSAGE_BYTES}")
        try:
            data = parse_message(body)
        except ValueError as exc:
            return _error(400, "malformed", f"the body is not a JSON command: {exc}")
        try:
            cmd = parse_command(data)
        except CommandError as exc:
            return _error(422, "malformed", str(exc))
        result = await run_in_threadpool(session.submit, cmd)
        snap = session.telemetry()
        return JSONResponse(_clean({"accepted": result.accepted, "reason": result.reason,
                                    "t_s": snap.t_s, "mode": snap.mode, "state": snap.state}))

    @app.websocket("/ws/telemetry")
    async def telemetry_ws(websocket: WebSocket) -> None:
        if not _origin_ok(websocket):
            await websocket.close(code=_POLICY_VIOLATION, reason="cross-origin")
            return
        await websocket.accept()
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, ConnectionError):
            while True:
                await websocket.send_text(json.dumps(
                    {"type": "telemetry", **_clean(session.telemetry().as_dict())},
                    allow_nan=False))
                await asyncio.sleep(telemetry_period_s)

    @app.websocket("/ws/camera")
    async def camera_ws(websocket: WebSocket) -> None:
        if not _origin_ok(websocket):
            await websocket.close(code=_POLICY_VIOLATION, reason="cross-origin")
            return
        await websocket.accept()
        last = 0
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, ConnectionError):
            while True:
                frame = session.frame_jpeg()
                if frame is not None and frame[0] != last:
                    last = frame[0]
                    await websocket.send_bytes(frame[1])
                await asyncio.sleep(camera_period_s)

    @app.websocket("/ws/control")
    async def control_ws(websocket: WebSocket) -> None:
        if not _origin_ok(websocket):
            await websocket.close(code=_POLICY_VIOLATION, reason="cross-origin")
            return
        await websocket.accept()
        try:
            await _control_link(websocket, session, auth)
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            pass
        finally:
            await run_in_threadpool(session.release_teleop, "control link closed")

    return app


async def _send_error(websocket: WebSocket, kind: str, reason: str) -> None:
    await websocket.send_json({"type": "error", "error": kind, "reason": reason})


async def _control_link(websocket: WebSocket, session: FlightSession, auth: _Auth) -> None:
    """The control websocket's protocol: auth first, then one command per message."""
    try:
        first = await asyncio.wait_for(websocket.receive_text(), _AUTH_TIMEOUT_S)
    except TimeoutError:
        await _send_error(websocket, "unauthorized",
                          f"no auth message within {_AUTH_TIMEOUT_S:g} s")
        await websocket.close(code=_POLICY_VIOLATION)
        return
    try:
        hello = parse_message(first)
    except ValueError as exc:
        hello = {"error": str(exc)}
    if not isinstance(hello, dict) or hello.get("type") != "auth" or "token" not in hello:
        await _send_error(websocket, "unauthorized", 'the first message must be '
                          '{"type": "auth", "token": "<token>"}')
        await websocket.close(code=_POLICY_VIOLATION)
        return
    if not auth.matches(hello["token"]):
        await _send_error(websocket, "forbidden", "wrong token")
        await websocket.close(code=_POLICY_VIOLATION)
        return
    await websocket.send_json({"type": "auth", "ok": True})
    while True:
        raw = await websocket.receive_text()
        try:
            cmd = parse_command(parse_message(raw))
        except (ValueError, CommandError) as exc:
            await _send_error(websocket, "malformed", str(exc))
            continue
        result = await run_in_threadpool(session.submit, cmd)
        await websocket.send_json({"type": "result", "accepted": result.accepted,
                                   "reason": result.reason, "command": raw[:200]})


class BackgroundServer:
    """Serves ``app`` with uvicorn in a daemon thread (the simulator and tests use it).

    host, port : where to listen (port 0: a free one; :attr:`port` tells which).
    Use as a context manager, or :meth:`start` and :meth:`stop`.
    """

    def __init__(self, app: FastAPI, host: str = "127.0.0.1", port: int = 0,
                 log_level: str = "warning") -> None:
        self._socket = socket.create_server((host, port), reuse_port=False)
        self.host = host
        self.port = int(self._socket.getsockname()[1])
        config = uvicorn.Config(app, log_level=log_level, lifespan="off")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._run, name="perch-groundstation",
                                        daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def _run(self) -> None:
        self._server.run(sockets=[self._socket])

    def start(self, timeout_s: float = 10.0) -> BackgroundServer:
        """Start serving; returns once the server accepts connections."""
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started and self._thread.is_alive() \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        if not self._server.started:
            raise RuntimeError(f"the ground station did not start on {self.url} "
                               f"within {timeout_s:g} s")
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        self._socket.close()

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
