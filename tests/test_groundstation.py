"""The ground station's API (FastAPI TestClient) and its session over a real controller.

The session wraps a real :class:`HighLevelController`; where the controller must be
airborne it is stepped with a flying :class:`VehicleStatus` (as the simulator or a
real autopilot reports it). The live simulation is run unpaced and unrendered.
"""

from __future__ import annotations

import contextlib
import math
import re
import warnings
from collections.abc import Iterator

import cv2
import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from perch.groundstation import CommandError, ControllerSession, parse_command
from perch.groundstation.server import MAX_MESSAGE_BYTES, STATIC_DIR, create_app, generate_token
from perch.messages import Attitude, RelativePose, VehicleStatus
from perch.mission import GoTo, HighLevelController, Land, Mode, SetMode, TakeOff, Teleop
from perch.sim.scenario import load_scenario

with warnings.catch_warnings():  # recent Starlette would rather have httpx2 than httpx
    warnings.filterwarnings("ignore", message=".*httpx2")
    from fastapi.testclient import TestClient
    from starlette.testclient import WebSocketTestSession

BASE = "http://127.0.0.1"
WS = "ws://127.0.0.1"


class FakeClock:
    """Wall clock the test advances by hand (the dead-man rule without sleeping)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def flying(t_s: float) -> VehicleStatus:
    return VehicleStatus(t_s, True, True, False, True, (0.0, 0.0, 0.0), 0.0, 2.0,
                         Attitude.level(t_s))


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def session(clock: FakeClock) -> ControllerSession:
    return ControllerSession(HighLevelController(), wall_clock=clock)


@pytest.fixture
def token() -> str:
    return generate_token()


@pytest.fixture
def client(session: ControllerSession, token: str) -> TestClient:
    return TestClient(create_app(session, token), base_url=BASE)


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@contextlib.contextmanager
def in_control(client: TestClient, token: str
               ) -> Iterator[tuple[WebSocketTestSession, dict[str, str]]]:
    """A control link that took control, and the headers that POST commands as it."""
    with client.websocket_connect(WS + "/ws/control") as ws:
        ws.send_json({"type": "auth", "token": token})
        hello = ws.receive_json()
        assert hello["type"] == "auth" and hello["ok"] is True
        ws.send_json({"type": "take_control"})
        reply = ws.receive_json()
        assert reply["type"] == "control" and reply["in_control"] is True, reply
        yield ws, {**auth(token), "X-Perch-Operator": hello["operator_id"]}


def airborne(session: ControllerSession) -> None:
    """Step the controller until it flies under teleoperation (state teleop)."""
    session.step(0.0, None, flying(0.0))
    session.step(0.05, None, flying(0.05))
    assert session.controller.state == "teleop"


# --------------------------------------------------------------------------- authentication


def test_command_without_token_is_refused_and_changes_nothing(client: TestClient,
                                                              session: ControllerSession
                                                              ) -> None:
    r = client.post("/api/command", json={"type": "set_mode", "mode": "autonomous"})
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    body = r.json()
    assert body["error"] == "unauthorized" and "missing token" in body["reason"]
    assert session.controller.mode is Mode.TELEOPERATED
    assert session.telemetry().last_command is None


@pytest.mark.parametrize(("header", "status", "kind"), [
    ("Bearer not-the-token-at-all-0123456789", 403, "forbidden"),
    ("Bearer ", 401, "unauthorized"),
    ("Basic dXNlcjpwYXNz", 401, "unauthorized"),
])
def test_command_with_a_wrong_token_is_refused(client: TestClient, session: ControllerSession,
                                               header: str, status: int, kind: str) -> None:
    r = client.post("/api/command", json={"type": "set_mode", "mode": "autonomous"},
                    headers={"Authorization": header})
    assert r.status_code == status
    assert r.json()["error"] == kind and r.json()["reason"]
    assert session.controller.mode is Mode.TELEOPERATED


def test_the_token_is_checked_before_the_body(client: TestClient) -> None:
    r = client.post("/api/command", content=b"{not json")
    assert r.status_code == 401


def test_a_short_token_is_refused(session: ControllerSession) -> None:
    with pytest.raises(ValueError, match="at least 16"):
        create_app(session, "secret")
    assert len(generate_token()) >= 32 and generate_token() != generate_token()


# --------------------------------------------------------------------------- malformed messages


@pytest.mark.parametrize(("body", "status", "reason"), [
    (b"{not json", 400, "not JSON"),
    (b'{"type": "goto", "x_m": NaN, "y_m": 0, "z_m": 1}', 400, "NaN"),
    (b'["land"]', 422, "expected a JSON object"),
    (b'{"kind": "land"}', 422, "type"),
    (b'{"type": "lnd"}', 422, "unknown command 'lnd'"),
    (b'{"type": "goto", "x_m": 0, "y_m": 0}', 422, r"missing \['z_m'\]"),
    (b'{"type": "goto", "x_m": "0", "y_m": 0, "z_m": 1}', 422, "x_m must be a finite number"),
    (b'{"type": "land", "now": true}', 422, r"unknown key\(s\) \['now'\]"),
    (b'{"type": "set_mode", "mode": "auto"}', 422, "unknown mode 'auto'"),
    (b'{"type": "takeoff", "height_m": -1}', 422, "height_m must be > 0"),
    (b'{"type": "teleop", "vx_m_s": 1e999, "vy_m_s": 0, "vz_m_s": 0, "wz_rad_s": 0}', 422,
     "vx_m_s must be a finite number"),
])
def test_malformed_commands_are_refused_with_a_reason(client: TestClient, token: str,
                                                      session: ControllerSession, body: bytes,
                                                      status: int, reason: str) -> None:
    r = client.post("/api/command", content=body, headers=auth(token))
    assert r.status_code == status
    assert r.json()["error"] == "malformed"
    assert re.search(reason, r.json()["reason"]), r.json()["reason"]
    assert session.telemetry().last_command is None  # never reached the controller


def test_an_oversized_message_is_refused(client: TestClient, token: str) -> None:
    body = b'{"type": "land", "pad": "' + b"x" * MAX_MESSAGE_BYTES + b'"}'
    r = client.post("/api/command", content=body, headers=auth(token))
    assert r.status_code == 413 and r.json()["error"] == "too_large"


def test_parse_command_gives_perch_commands() -> None:
    assert parse_command({"type": "land"}) == Land()
    assert parse_command({"type": "goto", "x_m": 0, "y_m": 0.5, "z_m": 3, "yaw_deg": 90}) == \
        GoTo(RelativePose(0.0, 0.5, 3.0, math.pi / 2))
    with pytest.raises(CommandError, match="expected a JSON object"):
        parse_command("land")


# --------------------------------------------------------------------------- commands


def test_a_valid_command_changes_the_controller_mode(client: TestClient, token: str,
                                                     session: ControllerSession) -> None:
    with in_control(client, token) as (_, headers):
        r = client.post("/api/command", json={"type": "set_mode", "mode": "autonomous"},
                        headers=headers)
    assert r.status_code == 200
    assert r.json()["accepted"] is True and r.json()["mode"] == "autonomous"
    assert session.controller.mode is Mode.AUTONOMOUS
    snap = client.get("/api/telemetry").json()
    assert snap["mode"] == "autonomous"
    assert snap["last_command"]["text"] == "mode autonomous"
    assert snap["last_command"]["accepted"] is True
    assert any("mode autonomous: accepted" in e["text"] for e in snap["events"])


def test_a_refused_command_returns_the_controller_reason(client: TestClient, token: str,
                                                         session: ControllerSession) -> None:
    with in_control(client, token) as (_, headers):
        r = client.post("/api/command", json={"type": "takeoff", "height_m": 99},
                        headers=headers)
    assert r.status_code == 200
    assert r.json()["accepted"] is False and "outside" in r.json()["reason"]
    assert session.controller.state == "on_ground"
    last = client.get("/api/telemetry").json()["last_command"]
    assert last["accepted"] is False and "max_height_m" in last["reason"]


def test_commands_carry_the_flight_time_of_the_last_step(session: ControllerSession) -> None:
    session.step(3.0, None, VehicleStatus(3.0, False, False, True, True, None, None, 0.0,
                                          Attitude.level(3.0)))
    assert session.submit(TakeOff(2.0)).accepted
    assert session.telemetry().last_command["t_s"] == 3.0  # type: ignore[index]
    out = session.step(3.05, None, VehicleStatus(3.05, False, False, True, True, None, None,
                                                 0.0, Attitude.level(3.05)))
    assert out.state == "taking_off" and out.takeoff_height_m == 2.0


# --------------------------------------------------------------------------- websockets


def test_telemetry_websocket_delivers_snapshots(client: TestClient, token: str,
                                                session: ControllerSession) -> None:
    airborne(session)
    with client.websocket_connect(WS + "/ws/telemetry") as ws, \
            in_control(client, token) as (_, headers):
        first = ws.receive_json()
        assert first["type"] == "telemetry"
        assert first["mode"] == "teleoperated" and first["state"] == "teleop"
        assert first["t_s"] == 0.05
        assert first["setpoint"] == {"vx_m_s": 0.0, "vy_m_s": 0.0, "vz_m_s": 0.0,
                                     "wz_rad_s": 0.0}
        assert client.post("/api/command", json={"type": "set_mode", "mode": "autonomous"},
                           headers=headers).json()["accepted"]
        session.step(0.1, None, flying(0.1))
        for _ in range(50):
            snap = ws.receive_json()
            if snap["t_s"] == 0.1:
                break
        assert snap["mode"] == "autonomous" and snap["state"] == "hold"


def test_control_websocket_needs_the_token_first(client: TestClient) -> None:
    with client.websocket_connect(WS + "/ws/control") as ws:
        ws.send_json({"type": "auth", "token": "wrong-token-0123456789abcdef"})
        assert ws.receive_json() == {"type": "error", "error": "forbidden",
                                     "reason": "wrong token"}
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
        assert info.value.code == 1008
    with client.websocket_connect(WS + "/ws/control") as ws:
        ws.send_json({"type": "land"})
        msg = ws.receive_json()
        assert msg["error"] == "unauthorized" and "first message" in msg["reason"]


def test_control_websocket_streams_teleop_and_zeroes_it_when_closed(
        client: TestClient, token: str, session: ControllerSession) -> None:
    airborne(session)
    with in_control(client, token) as (ws, _):
        ws.send_text("{oops")
        msg = ws.receive_json()
        assert msg["type"] == "error" and msg["error"] == "malformed"
        assert "not JSON" in msg["reason"]
        ws.send_json({"type": "teleop", "vx_m_s": 0.4, "vy_m_s": 0.0, "vz_m_s": 0.1,
                      "wz_rad_s": 0.0})
        msg = ws.receive_json()
        assert msg["type"] == "result" and msg["accepted"] is True
        out = session.step(0.1, None, flying(0.1))
        assert out.setpoint is not None and out.setpoint.vx_m_s == pytest.approx(0.4)
    # the link closed: the session zeroed the set-point
    out = session.step(0.15, None, flying(0.15))
    assert out.setpoint is not None and out.setpoint.vx_m_s == 0.0
    assert any("teleop released" in e.text for e in session.telemetry().events)
    assert session.operator() is None  # and control with it


def test_cross_origin_websockets_are_refused(client: TestClient) -> None:
    with pytest.raises(WebSocketDisconnect) as info, \
            client.websocket_connect(WS + "/ws/telemetry", headers={"origin": "http://evil.example"}):
        pass
    assert info.value.code == 1008


def test_a_foreign_host_header_is_refused(session: ControllerSession, token: str) -> None:
    """DNS rebinding: a page from elsewhere resolving its name to 127.0.0.1."""
    foreign = TestClient(create_app(session, token), base_url="http://evil.example:8765")
    assert foreign.get("/api/telemetry").status_code == 400
    assert TestClient(create_app(session, token, allowed_hosts=None),
                      base_url="http://evil.example").get("/api/telemetry").status_code == 200


# --------------------------------------------------------------------------- dead-man rule


def test_server_side_deadman_zeroes_teleop_after_half_a_second(session: ControllerSession,
                                                               clock: FakeClock) -> None:
    airborne(session)
    assert session.submit(Teleop(0.5, 0.0, 0.0, 0.2)).accepted
    clock.now += 0.3
    out = session.step(0.1, None, flying(0.1))  # flight clock: within the controller's 0.5 s
    assert out.setpoint is not None and out.setpoint.vx_m_s == 0.5
    clock.now += 0.3  # 0.6 s of wall time without input
    out = session.step(0.15, None, flying(0.15))
    assert out.setpoint is not None and out.setpoint.vx_m_s == 0.0 and out.setpoint.wz_rad_s == 0.0
    assert any("dead-man" in e.text and e.source == "groundstation"
               for e in session.telemetry().events)
    clock.now += 5.0
    assert session.check_deadman() is False  # said once, not every step


def test_a_teleop_stream_is_one_event(session: ControllerSession, clock: FakeClock) -> None:
    airborne(session)
    before = len(session.telemetry().events)
    for k in range(10):
        clock.now += 0.066
        assert session.submit(Teleop(0.1 * k, 0.0, 0.0, 0.0)).accepted
    assert len(session.telemetry().events) == before + 1
    assert session.telemetry().last_command["text"].startswith("teleop (0.9")  # type: ignore[index]


# --------------------------------------------------------------------------- camera and page


def test_camera_endpoint_serves_the_newest_frame(client: TestClient,
                                                 session: ControllerSession) -> None:
    r = client.get("/api/camera.jpg")
    assert r.status_code == 404 and r.json()["error"] == "not_found"
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    session.publish_frame(image)
    session.publish_frame(image[:, ::-1].copy())
    r = client.get("/api/camera.jpg")
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    assert r.headers["x-frame-seq"] == "2"
    decoded = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (48, 64, 3)
    with client.websocket_connect(WS + "/ws/camera") as ws:
        assert ws.receive_bytes() == r.content
    assert client.get("/api/telemetry").json()["frame_seq"] == 2


def test_the_page_and_its_files_are_served_locally(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    for element in ("camera", "mode", "state", "last-command", "token", "takeoff", "follow",
                    "land", "hold", "abort", "mode-teleoperated", "mode-autonomous",
                    "plot-pose", "plot-setpoint", "error-text", "sp-x", "sp-yaw"):
        assert f'id="{element}"' in page.text, element
    for name in ("index.html", "app.js", "style.css"):
        text = (STATIC_DIR / name).read_text(encoding="utf-8")
        assert not re.search(r"https?://[\w.-]", text), f"{name} refers to another site"
        assert client.get(f"/static/{name}").status_code == 200 or name == "index.html"


# --------------------------------------------------------------------------- live simulation


def test_live_simulation_flies_ground_station_commands() -> None:
    """Unpaced, unrendered: a take-off submitted through the session flies the simulator."""
    from perch.sim.live import LiveSimulation

    sim = LiveSimulation(load_scenario("empty"), speedup=math.inf, render=False)
    assert sim.run(max_time_s=0.5) == pytest.approx(0.5)
    assert sim.session.submit(SetMode(Mode.TELEOPERATED)).accepted
    assert sim.session.submit(TakeOff(1.5)).accepted
    sim.run(max_time_s=6.0)
    snap = sim.session.telemetry()
    assert snap.state == "teleop", [e.text for e in snap.events]
    assert sim._loop.world.vehicle.position_w[2] > 1.2
    assert snap.setpoint == {"vx_m_s": 0.0, "vy_m_s": 0.0, "vz_m_s": 0.0, "wz_rad_s": 0.0}
    texts = [e.text for e in snap.events]
    assert "take off to 1.5 m: accepted (taking off to 1.5 m)" in texts
    assert any("taking_off -> teleop" in t for t in texts)
    assert snap.frame_seq > 50  # black frames are still published at the estimator's rate


def test_live_simulation_checks_its_options() -> None:
    from perch.sim.live import LiveSimulation

    scenario = load_scenario("empty")
    with pytest.raises(ValueError, match="speedup"):
        LiveSimulation(scenario, speedup=0.0, render=False)
    with pytest.raises(ValueError, match="frame_scale"):
        LiveSimulation(scenario, frame_scale=3.0, render=False)


def test_perch_sim_ground_station_refuses_a_bad_speedup(capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    from perch.cli import main

    assert main(["sim", "--scenario", "empty", "--ground-station", "--speedup", "-1"]) == 2
    assert "--speedup must be > 0" in capsys.readouterr().err
