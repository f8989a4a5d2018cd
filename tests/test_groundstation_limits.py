"""The ground station refuses bad input at the door, on a real uvicorn server on 127.0.0.1.

Oversized bodies and websocket messages are stopped by the transport (uvicorn's
``ws_max_size``, :class:`~perch.groundstation.server.BodySizeLimit`) before they are
buffered; binary frames, tokens that are not ASCII and deep nesting get a reason, never a
500 or a dead server. Every test ends by checking the server still answers.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Iterator, MutableMapping, Sequence
from typing import Any

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from perch.groundstation import ControllerSession
from perch.groundstation.message import MAX_MESSAGE_BYTES, MAX_NESTING
from perch.groundstation.server import (
    BackgroundServer,
    BodySizeLimit,
    create_app,
    generate_token,
)
from perch.mission import HighLevelController

TIMEOUT_S = 5.0
Served = tuple[BackgroundServer, str, ControllerSession]


@pytest.fixture
def server() -> Iterator[Served]:
    session = ControllerSession(HighLevelController())
    token = generate_token()
    with BackgroundServer(create_app(session, token)) as running:
        yield running, token, session
        # whatever the test sent, the server still answers
        r = httpx.get(running.url + "api/telemetry", timeout=TIMEOUT_S)
        assert r.status_code == 200 and r.json()["mode"] == "teleoperated"


def ws_url(server: BackgroundServer) -> str:
    return f"ws://{server.host}:{server.port}/ws/control"


def close_code(ws: Any) -> tuple[int, str]:
    """Read until the server closes the link; its close code and reason."""
    with pytest.raises(ConnectionClosed) as info:
        for _ in range(10):
            ws.recv(timeout=TIMEOUT_S)
    assert info.value.rcvd is not None, "closed without a close frame"
    return info.value.rcvd.code, info.value.rcvd.reason


def raw_http(server: BackgroundServer, head: bytes, chunks: Sequence[bytes] = ()) -> bytes:
    """Send ``head`` then ``chunks`` on a raw socket (stopping when the server answers); the
    response, read until the server closes. The request is never completed: a server that
    waits for the rest of the body times the test out."""
    with socket.create_connection((server.host, server.port), timeout=TIMEOUT_S) as sock:
        sock.sendall(head)
        for chunk in chunks:
            try:
                sock.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                break
        response = b""
        while True:
            try:
                data = sock.recv(65536)
            except ConnectionResetError:
                break
            if not data:
                break
            response += data
        return response


def status_and_json(response: bytes) -> tuple[int, dict[str, str]]:
    head, _, body = response.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


# --------------------------------------------------------------------------- transport limits


def test_an_oversized_first_websocket_message_is_refused_by_the_transport(server: Served) -> None:
    running, _, _ = server
    with connect(ws_url(running), open_timeout=TIMEOUT_S, max_size=None) as ws:
        ws.send("x" * (16 * MAX_MESSAGE_BYTES))  # uvicorn's default takes up to 16 MiB
        code, reason = close_code(ws)
    assert code == 1009, (code, reason)  # message too big, before the app sees it


def test_a_declared_oversized_body_is_refused_before_it_is_read(server: Served) -> None:
    running, token, _ = server
    head = (f"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {token}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {50 * 1024 * 1024}\r\n\r\n").encode()
    status, body = status_and_json(raw_http(running, head))  # no body sent at all
    assert status == 413 and body["error"] == "too_large"
    assert f"{50 * 1024 * 1024} bytes > {MAX_MESSAGE_BYTES}" in body["reason"]


def test_a_chunked_body_cannot_get_past_the_limit(server: Served) -> None:
    running, token, _ = server
    head = (f"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {token}\r\nContent-Type: application/json\r\n"
            f"Transfer-Encoding: chunked\r\n\r\n").encode()
    chunk = b"400\r\n" + b" " * 1024 + b"\r\n"  # 1 KiB each, never the final 0-chunk
    status, body = status_and_json(raw_http(running, head, [chunk] * 64))
    assert status == 413 and body["error"] == "too_large" and "streamed" in body["reason"]


def test_a_content_length_that_is_not_a_count_is_refused() -> None:
    """uvicorn refuses it before the app; the middleware does too, for any other server."""
    sent: list[MutableMapping[str, Any]] = []

    async def app(scope: Any, receive: Any, send: Any) -> None:
        raise AssertionError("the app must not be called")

    async def send(message: MutableMapping[str, Any]) -> None:
        sent.append(message)

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    scope = {"type": "http", "method": "POST", "path": "/api/command",
             "headers": [(b"content-length", b"-5")]}
    asyncio.run(BodySizeLimit(app)(scope, receive, send))
    assert sent[0]["status"] == 400
    assert json.loads(sent[1]["body"])["reason"] == "Content-Length b'-5' is not a byte count"


# --------------------------------------------------------------------------- refused with a reason


def test_a_binary_first_message_closes_the_link_with_a_reason(server: Served) -> None:
    running, _, _ = server
    with connect(ws_url(running), open_timeout=TIMEOUT_S) as ws:
        ws.send(b'{"type": "auth"}')
        msg = json.loads(ws.recv(timeout=TIMEOUT_S))
        assert msg["error"] == "unauthorized" and "binary" in msg["reason"]
        assert close_code(ws)[0] == 1003  # unsupported data


def test_a_binary_command_is_refused_and_the_link_stays_open(server: Served) -> None:
    running, token, _ = server
    with connect(ws_url(running), open_timeout=TIMEOUT_S) as ws:
        ws.send(json.dumps({"type": "auth", "token": token}))
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["ok"] is True
        ws.send(b"\x00\x01binary")
        msg = json.loads(ws.recv(timeout=TIMEOUT_S))
        assert msg == {"type": "error", "error": "malformed",
                       "reason": "binary messages are not accepted: send JSON text"}
        ws.send(json.dumps({"type": "take_control"}))
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["in_control"] is True


@pytest.mark.parametrize("bad", ["\ud800", "é" * 32, 12345, None])
def test_a_token_that_cannot_be_ours_is_refused_with_a_reason(server: Served, bad: object) -> None:
    running, _, _ = server
    with connect(ws_url(running), open_timeout=TIMEOUT_S) as ws:
        ws.send(json.dumps({"type": "auth", "token": bad}))  # "\ud800" goes as an escape
        msg = json.loads(ws.recv(timeout=TIMEOUT_S))
        assert msg["error"] == "forbidden" and msg["reason"], msg
        assert close_code(ws)[0] == 1008


def test_a_non_ascii_bearer_header_is_refused(server: Served) -> None:
    running, _, _ = server
    head = (b"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Authorization: Bearer \xff\xfe-not-a-token-0123456789\r\n"
            b"Connection: close\r\nContent-Length: 16\r\n\r\n{\"type\": \"land\"}")
    status, body = status_and_json(raw_http(running, head))
    assert status == 403 and body["error"] == "forbidden" and "ASCII" in body["reason"]


def test_deep_nesting_is_refused_with_a_reason(server: Served) -> None:
    running, token, _ = server
    deep = "[" * 1000 + "]" * 1000  # Python's JSON reader would hit its recursion limit
    r = httpx.post(running.url + "api/command", content=deep.encode(),
                   headers={"Authorization": f"Bearer {token}"}, timeout=TIMEOUT_S)
    assert r.status_code == 400 and r.json()["error"] == "malformed"
    assert f"nested 1000 deep > {MAX_NESTING}" in r.json()["reason"]
    with connect(ws_url(running), open_timeout=TIMEOUT_S) as ws:
        ws.send(json.dumps({"type": "auth", "token": token}))
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["ok"] is True
        ws.send('{"type": "land", "x": ' + deep + "}")
        msg = json.loads(ws.recv(timeout=TIMEOUT_S))
        assert msg["error"] == "malformed" and "nested 1001 deep" in msg["reason"]
