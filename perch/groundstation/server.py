"""The web ground station: a FastAPI app over a :class:`~perch.groundstation.session.FlightSession`.

Endpoints (``docs/groundstation.md`` gives the message formats):

- ``GET /``: the page (``static/index.html``, ``app.js``, ``style.css``; nothing
  fetched from elsewhere).
- ``GET /api/telemetry``: a telemetry snapshot (JSON).
- ``GET /api/camera.jpg``: the newest annotated camera image (``X-Frame-Seq`` header).
- ``POST /api/command``: one command (JSON), needs ``Authorization: Bearer <token>``
  and ``X-Perch-Operator: <id>`` of the control link in control.
- ``WS /ws/telemetry``: snapshots pushed at ``telemetry_rate_hz``.
- ``WS /ws/camera``: JPEG frames (binary messages) as they are published.
- ``WS /ws/control``: authenticate with the first message (the reply names the
  link: ``operator``, ``operator_id``), ``take_control``, then commands (the
  page's teleoperation stream). One operator is in control at a time; closing
  the link in control releases it and zeroes a moving teleop set-point.

Input is limited at the door: request bodies by :class:`BodySizeLimit` (a
Content-Length over the limit is refused before the body is read, a streamed
body as soon as it passes it), websocket messages by uvicorn's ``ws_max_size``
(:class:`BackgroundServer`: close 1009), and what gets through by
:mod:`perch.groundstation.message` (binary websocket messages, non-ASCII tokens,
deep nesting are refused with a reason).

Security: viewing (telemetry, camera) is open, commanding needs the token
(compared in constant time); the host header must be one of ``allowed_hosts``
(defeats DNS rebinding against a localhost server) and a browser's websocket must
come from the page's own origin. Every refusal is JSON ``{"error": kind,
"reason": text}``: kinds ``unauthorized`` (401, no token), ``forbidden`` (403,
wrong token), ``malformed`` (400 not JSON, 422 not a valid command),
``too_large`` (413), ``not_in_control`` (409), ``not_found`` (404).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import secrets
import socket
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import uvicorn
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.trustedhost import TrustedHostMiddleware
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from perch.groundstation.message import (
    MAX_MESSAGE_BYTES,
    CommandError,
    ControlRequest,
    MessageError,
    parse_command,
    parse_link_message,
    parse_message,
)
from perch.groundstation.session import FlightSession

# The ASGI interface's types (the ASGI spec's; starlette.types spells them the same), so
# that perch imports only FastAPI, which it declares, not its undeclared starlette.
Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

__all__ = [
    "LOCAL_HOSTS",
    "MAX_MESSAGE_BYTES",
    "OPERATOR_HEADER",
    "BackgroundServer",
    "BodySizeLimit",
    "create_app",
    "generate_token",
    "parse_message",
]

STATIC_DIR = Path(__file__).with_name("static")
#: Host names a server bound to localhost answers to.
LOCAL_HOSTS = ("127.0.0.1", "localhost")
#: The header naming the control link a POSTed command comes from (its ``operator_id``).
OPERATOR_HEADER = "X-Perch-Operator"
#: Seconds a control websocket has to send its auth message.
_AUTH_TIMEOUT_S = 5.0
#: Websocket close codes (RFC 6455): a policy violation, data of a kind not accepted.
_POLICY_VIOLATION = 1008
_UNSUPPORTED_DATA = 1003


def generate_token() -> str:
    """A fresh command token (``secrets.token_urlsafe``, 32 characters)."""
    return secrets.token_urlsafe(24)


class _AsciiJSONResponse(JSONResponse):
    """JSON with every non-ASCII character escaped: a reason quoting a lone surrogate
    (``"\\ud800"`` in a refused message) still encodes."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, allow_nan=False, separators=(",", ":")).encode("ascii")


def _error(status: int, kind: str, reason: str, headers: dict[str, str] | None = None
           ) -> JSONResponse:
    return _AsciiJSONResponse({"error": kind, "reason": reason}, status_code=status,
                              headers=headers)


class _BodyTooLarge(Exception):
    def __init__(self, received: int) -> None:
        super().__init__(received)
        self.received = received


class BodySizeLimit:
    """ASGI middleware: an HTTP request body over ``max_bytes`` gets 413 ``too_large``.

    A ``Content-Length`` over the limit is refused before anything is read; a body
    without one (chunked) is counted as it streams in and refused as soon as it passes
    the limit, so no more than ``max_bytes`` (plus one chunk) is ever held. The
    response closes the connection (the rest of the body is not worth reading).
    """

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, status: int,
                      kind: str, reason: str) -> None:
        await _error(status, kind, reason, {"Connection": "close"})(scope, receive, send)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = [v for k, v in scope.get("headers", []) if k.lower() == b"content-length"]
        if declared:
            try:
                length = int(declared[0])
            except ValueError:
                length = -1
            if length < 0:
                await self._refuse(scope, receive, send, 400, "malformed",
                                   f"Content-Length {declared[0][:40]!r} is not a byte count")
                return
            if length > self.max_bytes:
                await self._refuse(scope, receive, send, 413, "too_large",
                                   f"message of {length} bytes > {self.max_bytes}")
                return
        received = 0
        started = False

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge(received)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except _BodyTooLarge as exc:
            if started:  # pragma: no cover - no endpoint answers before reading its body
                raise
            await self._refuse(scope, receive, send, 413, "too_large",
                               f"streamed message of at least {exc.received} bytes > "
                               f"{self.max_bytes}")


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


async def _stream_json(websocket: WebSocket, message: Callable[[], Any],
                       period_s: float) -> None:
    """Send ``message()`` as JSON every ``period_s`` until the client leaves (a browser only
    from the page's own origin)."""
    if not _origin_ok(websocket):
        await websocket.close(code=_POLICY_VIOLATION, reason="cross-origin")
        return
    await websocket.accept()
    with contextlib.suppress(WebSocketDisconnect, RuntimeError, ConnectionError):
        while True:
            await websocket.send_text(_json_text(message()))
            await asyncio.sleep(period_s)


class _Auth:
    def __init__(self, token: str) -> None:
        if not isinstance(token, str) or len(token) < 16:
            raise ValueError("token must be a text of at least 16 characters "
                             "(use generate_token())")
        self._token = token.encode()

    def refusal(self, candidate: object) -> str | None:
        """None when ``candidate`` is the token, else why not (compared in constant time)."""
        if not isinstance(candidate, str):
            return f"the token must be a text, got {type(candidate).__name__}"
        if not (candidate.isascii() and candidate.isprintable()):
            return "wrong token (not printable ASCII, which every perch token is)"
        if not secrets.compare_digest(candidate.encode("ascii"), self._token):
            return "wrong token"
        return None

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
        refused = self.refusal(value.strip())
        if refused is not None:
            return _error(403, "forbidden", refused)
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
    links = _Links()
    app = FastAPI(title="perch ground station", docs_url=None, redoc_url=None,
                  openapi_url=None)
    if allowed_hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(allowed_hosts))
    app.add_middleware(BodySizeLimit, max_bytes=MAX_MESSAGE_BYTES)  # outermost
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    telemetry_period_s = 1.0 / telemetry_rate_hz
    camera_period_s = 1.0 / camera_rate_hz

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/telemetry")
    def telemetry() -> JSONResponse:
        return _AsciiJSONResponse(_clean(session.telemetry().as_dict()))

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
        body = await request.body()  # BodySizeLimit stops it at MAX_MESSAGE_BYTES
        try:
            data = parse_message(body)
        except MessageError as exc:
            return _error(400, "malformed", f"the body is not a JSON command: {exc}")
        try:
            cmd = parse_command(data)
        except CommandError as exc:
            return _error(422, "malformed", str(exc))
        operator = links.name(request.headers.get(OPERATOR_HEADER))
        if operator is None:
            return _error(409, "not_in_control",
                          f"no open control link named: send the header '{OPERATOR_HEADER}: "
                          f"<operator_id>' of a /ws/control link that took control")
        not_in_control = session.control_refusal(operator)
        if not_in_control is not None:
            return _error(409, "not_in_control", not_in_control)
        result = await run_in_threadpool(session.submit, cmd, operator)
        snap = session.telemetry()
        return _AsciiJSONResponse(_clean({"accepted": result.accepted, "reason": result.reason,
                                          "t_s": snap.t_s, "mode": snap.mode,
                                          "state": snap.state, "operator": snap.operator}))

    @app.websocket("/ws/telemetry")
    async def telemetry_ws(websocket: WebSocket) -> None:
        await _stream_json(websocket, lambda: {"type": "telemetry",
                                               **_clean(session.telemetry().as_dict())},
                           telemetry_period_s)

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
        link: tuple[str, str] | None = None
        try:
            if await _authenticate(websocket, auth):
                link = links.open()
                await _control_link(websocket, session, link)
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            pass
        finally:
            if link is not None:
                links.close(link[0])
                await run_in_threadpool(session.release_control, link[1],
                                        "its control link closed")

    return app


class _Links:
    """The open, authenticated control links: a secret id (for ``X-Perch-Operator``) and a
    name shown to every viewer (``operator 1``, ``operator 2``, ...)."""

    def __init__(self) -> None:
        self._numbers = itertools.count(1)
        self._names: dict[str, str] = {}
        self._lock = threading.Lock()

    def open(self) -> tuple[str, str]:
        with self._lock:
            link_id, name = secrets.token_urlsafe(12), f"operator {next(self._numbers)}"
            self._names[link_id] = name
            return link_id, name

    def close(self, link_id: str) -> None:
        with self._lock:
            self._names.pop(link_id, None)

    def name(self, link_id: str | None) -> str | None:
        if not link_id:
            return None
        with self._lock:
            return self._names.get(link_id.strip())


def _json_text(data: Any) -> str:
    """Strict JSON, non-ASCII escaped (a lone surrogate quoted in a reason still encodes)."""
    return json.dumps(data, allow_nan=False)


async def _send_error(websocket: WebSocket, kind: str, reason: str) -> None:
    await websocket.send_text(_json_text({"type": "error", "error": kind, "reason": reason}))


async def _receive(websocket: WebSocket) -> str | bytes:
    """The next message: text, or bytes for a binary one (refused by the callers)."""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000), message.get("reason"))
    text = message.get("text")
    if text is not None:
        return str(text)
    return bytes(message.get("bytes") or b"")


_BINARY_REASON = "binary messages are not accepted: send JSON text"


async def _refuse_link(websocket: WebSocket, kind: str, reason: str, code: int) -> None:
    await _send_error(websocket, kind, reason)
    await websocket.close(code=code, reason=reason[:120])


async def _authenticate(websocket: WebSocket, auth: _Auth) -> bool:
    """The control websocket's first message must carry the token; False: refused, closed."""
    try:
        first = await asyncio.wait_for(_receive(websocket), _AUTH_TIMEOUT_S)
    except TimeoutError:
        await _refuse_link(websocket, "unauthorized",
                           f"no auth message within {_AUTH_TIMEOUT_S:g} s", _POLICY_VIOLATION)
        return False
    if isinstance(first, bytes):
        await _refuse_link(websocket, "unauthorized", _BINARY_REASON, _UNSUPPORTED_DATA)
        return False
    try:
        hello = parse_message(first)
    except MessageError as exc:
        await _refuse_link(websocket, "unauthorized", f'the first message must be '
                           f'{{"type": "auth", "token": "<token>"}}: {exc}', _POLICY_VIOLATION)
        return False
    if not isinstance(hello, dict) or hello.get("type") != "auth" or "token" not in hello:
        await _refuse_link(websocket, "unauthorized", 'the first message must be '
                           '{"type": "auth", "token": "<token>"}', _POLICY_VIOLATION)
        return False
    refused = auth.refusal(hello["token"])
    if refused is not None:
        await _refuse_link(websocket, "forbidden", refused, _POLICY_VIOLATION)
        return False
    return True


async def _control_link(websocket: WebSocket, session: FlightSession,
                        link: tuple[str, str]) -> None:
    """The control websocket's protocol after the auth: control requests and commands."""
    link_id, name = link
    await websocket.send_text(_json_text({"type": "auth", "ok": True, "operator": name,
                                          "operator_id": link_id}))
    while True:
        raw = await _receive(websocket)
        if isinstance(raw, bytes):
            await _send_error(websocket, "malformed", _BINARY_REASON)
            continue
        try:
            message = parse_link_message(raw)
        except (MessageError, CommandError) as exc:
            await _send_error(websocket, "malformed", str(exc))
            continue
        if message is ControlRequest.TAKE:
            text = await run_in_threadpool(session.take_control, name)
            await websocket.send_text(_json_text({"type": "control", "operator": name,
                                                  "in_control": True, "reason": text}))
            continue
        if message is ControlRequest.RELEASE:
            released = await run_in_threadpool(session.release_control, name, "released")
            await websocket.send_text(_json_text({
                "type": "control", "operator": name, "in_control": False,
                "reason": "released" if released else f"{name} was not in control"}))
            continue
        result = await run_in_threadpool(session.submit, message, name)
        await websocket.send_text(_json_text({"type": "result", "accepted": result.accepted,
                                              "reason": result.reason,
                                              "command": raw[:200]}))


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
        # ws_max_size: a websocket message over the limit closes the link (1009) before
        # it is buffered (uvicorn's default would take 16 MiB from anyone, token or not)
        config = uvicorn.Config(app, log_level=log_level, lifespan="off",
                                ws_max_size=MAX_MESSAGE_BYTES)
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
