"""One operator at a time, and the autopilot's link-health counters in the telemetry.

At the session level (a real controller, a fake wall clock) and through the server
(FastAPI TestClient, several control websockets at once, as several browser tabs).
"""

from __future__ import annotations

import warnings

import pytest
from test_groundstation import FakeClock, flying

from perch.groundstation import ControllerSession
from perch.groundstation.server import create_app, generate_token
from perch.mission import HighLevelController, Land, Teleop

with warnings.catch_warnings():  # recent Starlette would rather have httpx2 than httpx
    warnings.filterwarnings("ignore", message=".*httpx2")
    from fastapi.testclient import TestClient
    from starlette.testclient import WebSocketTestSession

WS = "ws://127.0.0.1/ws/control"


def airborne(session: ControllerSession) -> None:
    session.step(0.0, None, flying(0.0))
    session.step(0.05, None, flying(0.05))
    assert session.controller.state == "teleop"


def vxy(session: ControllerSession, t_s: float) -> tuple[float, float]:
    out = session.step(t_s, None, flying(t_s))
    assert out.setpoint is not None
    return out.setpoint.vx_m_s, out.setpoint.vy_m_s


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def session(clock: FakeClock) -> ControllerSession:
    s = ControllerSession(HighLevelController(), wall_clock=clock)
    airborne(s)
    return s


# --------------------------------------------------------------------------- the session


def test_only_the_operator_in_control_commands(session: ControllerSession) -> None:
    forward, left = Teleop(0.5, 0.0, 0.0, 0.0), Teleop(0.0, 0.5, 0.0, 0.0)
    refused = session.submit(forward, "operator 1")
    assert not refused.accepted and refused.reason == "nobody is in control: take control first"
    assert session.take_control("operator 1") == "operator 1 took control"
    assert session.telemetry().operator == "operator 1"
    for k in range(3):  # two tabs streaming at once: the set-point no longer alternates
        assert session.submit(forward, "operator 1").accepted
        other = session.submit(left, "operator 2")
        assert not other.accepted
        assert other.reason == "operator 1 is in control: take control first"
        assert vxy(session, 0.1 + 0.05 * k) == (0.5, 0.0)
    land = session.submit(Land(), "operator 2")
    assert not land.accepted and "operator 1 is in control" in land.reason
    assert any(e.text == "land from operator 2: refused (operator 1 is in control: take "
                         "control first)" for e in session.telemetry().events)
    assert session.submit(left).accepted  # the flight's own process is not an operator


def test_an_idle_operator_leaving_leaves_the_one_in_control_alone(
        session: ControllerSession) -> None:
    session.take_control("operator 1")
    assert session.submit(Teleop(0.5, 0.0, 0.0, 0.0), "operator 1").accepted
    assert session.release_control("operator 3", "its control link closed") is False
    assert vxy(session, 0.1) == (0.5, 0.0)
    assert session.operator() == "operator 1"


def test_closing_the_link_in_control_releases_it_and_zeroes_teleop(
        session: ControllerSession) -> None:
    session.take_control("operator 1")
    assert session.submit(Teleop(0.5, 0.0, 0.0, 0.0), "operator 1").accepted
    assert session.release_control("operator 1", "its control link closed") is True
    assert session.operator() is None and vxy(session, 0.1) == (0.0, 0.0)
    texts = [e.text for e in session.telemetry().events]
    assert "operator 1 released control (its control link closed)" in texts


def test_taking_control_from_a_moving_operator_zeroes_its_teleop(
        session: ControllerSession) -> None:
    session.take_control("operator 1")
    assert session.submit(Teleop(0.5, 0.0, 0.0, 0.0), "operator 1").accepted
    text = session.take_control("operator 2")
    assert text == "operator 2 took control from operator 1 (operator 1's teleop zeroed)"
    assert vxy(session, 0.1) == (0.0, 0.0)
    assert not session.submit(Teleop(0.5, 0.0, 0.0, 0.0), "operator 1").accepted
    assert session.take_control("operator 2") == "operator 2 is already in control"
    with pytest.raises(ValueError, match="non-empty name"):
        session.take_control("")


def test_the_deadman_rule_releases_control(session: ControllerSession,
                                           clock: FakeClock) -> None:
    session.take_control("operator 1")
    assert session.submit(Teleop(0.5, 0.0, 0.0, 0.0), "operator 1").accepted
    clock.now += 0.6
    assert vxy(session, 0.1) == (0.0, 0.0)
    assert session.operator() is None
    assert any(e.text.endswith("zero speed; operator 1 is no longer in control")
               for e in session.telemetry().events)


# --------------------------------------------------------------------------- through the server


def connect_operator(client: TestClient, token: str, ws: WebSocketTestSession
                     ) -> dict[str, str]:
    ws.send_json({"type": "auth", "token": token})
    hello = ws.receive_json()
    assert hello["type"] == "auth" and hello["ok"] is True
    return hello


def test_two_tabs_one_operator_and_an_idle_third(session: ControllerSession) -> None:
    token = generate_token()
    client = TestClient(create_app(session, token), base_url="http://127.0.0.1")
    with client.websocket_connect(WS) as a, client.websocket_connect(WS) as b:
        hello_a = connect_operator(client, token, a)
        hello_b = connect_operator(client, token, b)
        assert (hello_a["operator"], hello_b["operator"]) == ("operator 1", "operator 2")
        a.send_json({"type": "take_control"})
        assert a.receive_json() == {"type": "control", "operator": "operator 1",
                                    "in_control": True, "reason": "operator 1 took control"}
        assert client.get("/api/telemetry").json()["operator"] == "operator 1"
        for k in range(3):
            a.send_json({"type": "teleop", "vx_m_s": 0.5, "vy_m_s": 0, "vz_m_s": 0,
                         "wz_rad_s": 0})
            assert a.receive_json()["accepted"] is True
            b.send_json({"type": "teleop", "vx_m_s": 0, "vy_m_s": 0.5, "vz_m_s": 0,
                         "wz_rad_s": 0})
            msg = b.receive_json()
            assert msg["type"] == "result" and msg["accepted"] is False
            assert msg["reason"] == "operator 1 is in control: take control first"
            assert vxy(session, 0.1 + 0.05 * k) == (0.5, 0.0)
        # POSTed commands: only as the link in control
        r = client.post("/api/command", json={"type": "land"},
                        headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 409 and r.json()["error"] == "not_in_control"
        assert "X-Perch-Operator" in r.json()["reason"]
        r = client.post("/api/command", json={"type": "land"}, headers={
            "Authorization": f"Bearer {token}", "X-Perch-Operator": hello_b["operator_id"]})
        assert r.status_code == 409 and r.json()["reason"].startswith("operator 1 is in control")
        # an idle third tab opens and closes: the operator's input stays
        with client.websocket_connect(WS) as c:
            assert connect_operator(client, token, c)["operator"] == "operator 3"
        assert vxy(session, 0.3) == (0.5, 0.0)
        # the second takes over explicitly; the first is refused from then on
        b.send_json({"type": "take_control"})
        assert b.receive_json()["in_control"] is True
        assert client.get("/api/telemetry").json()["operator"] == "operator 2"
        assert vxy(session, 0.35) == (0.0, 0.0)  # the first one's teleop was zeroed
        a.send_json({"type": "teleop", "vx_m_s": 0.5, "vy_m_s": 0, "vz_m_s": 0,
                     "wz_rad_s": 0})
        assert a.receive_json()["reason"] == "operator 2 is in control: take control first"
        r = client.post("/api/command", json={"type": "set_mode", "mode": "autonomous"},
                        headers={"Authorization": f"Bearer {token}",
                                 "X-Perch-Operator": hello_b["operator_id"]})
        assert r.status_code == 200 and r.json()["accepted"] is True
        assert r.json()["operator"] == "operator 2"
        b.send_json({"type": "release_control"})
        assert b.receive_json() == {"type": "control", "operator": "operator 2",
                                    "in_control": False, "reason": "released"}
    assert session.operator() is None
    # a closed link's id no longer names anyone
    r = client.post("/api/command", json={"type": "land"}, headers={
        "Authorization": f"Bearer {token}", "X-Perch-Operator": hello_a["operator_id"]})
    assert r.status_code == 409


# --------------------------------------------------------------------------- link health


class CountingAutopilot:
    """Stands in for the MAVLink adapter's ``counters()``."""

    def __init__(self) -> None:
        self.dropped_nan = 0

    def counters(self) -> dict[str, int]:
        return {"dropped_non_finite": self.dropped_nan, "dropped_foreign_component": 2,
                "dropped_stale": 0}


def test_the_telemetry_carries_the_autopilot_counters() -> None:
    autopilot = CountingAutopilot()
    session = ControllerSession(HighLevelController(), autopilot=autopilot)
    client = TestClient(create_app(session, generate_token()), base_url="http://127.0.0.1")
    autopilot.dropped_nan = 7
    expected = {"dropped_non_finite": 7, "dropped_foreign_component": 2, "dropped_stale": 0}
    assert client.get("/api/telemetry").json()["counters"] == expected
    with client.websocket_connect("ws://127.0.0.1/ws/telemetry") as ws:
        assert ws.receive_json()["counters"] == expected
    plain = ControllerSession(HighLevelController(), autopilot=object())
    assert plain.telemetry().counters == {} and plain.telemetry().as_dict()["counters"] == {}
    assert ControllerSession(HighLevelController()).telemetry().counters == {}


class BrokenAutopilot:
    def counters(self) -> object:
        return {"dropped": "many"}


def test_counters_that_are_not_integers_are_reported_once() -> None:
    session = ControllerSession(HighLevelController(), autopilot=BrokenAutopilot())
    for _ in range(3):
        assert session.telemetry().counters == {}
    texts = [e.text for e in session.telemetry().events if "counters" in e.text]
    assert texts == ["autopilot counters(): entry 'dropped': 'many' is not a name and an "
                     "integer: not shown"]
