"""The fleet ground station (perch.groundstation.fleet) through FastAPI's test client: one
page for every vehicle, a command that reaches only its vehicle, one token for all."""

from __future__ import annotations

import warnings
from typing import Any

import pytest
from test_groundstation import flying

from perch.groundstation import ControllerSession
from perch.groundstation.fleet import create_fleet_app
from perch.groundstation.server import generate_token
from perch.mission import HighLevelController

with warnings.catch_warnings():  # recent Starlette would rather have httpx2 than httpx
    warnings.filterwarnings("ignore", message=".*httpx2")
    from fastapi.testclient import TestClient

IDS = ("uav-1", "uav-2", "uav-3")
PLAN = {"vehicles": [{"id": vid, "x_m": 2.0 * k, "y_m": 0.0, "z_m": 2.5 + 2 * k}
                     for k, vid in enumerate(IDS)],
        "robots": [{"robot": "robot-1", "of": "uav-1", "x_m": 0.3, "y_m": 0.1}],
        "separation": {"min_m": 2.0, "closest_m": 2.0, "close_now": []}}


@pytest.fixture
def fleet() -> tuple[TestClient, dict[str, ControllerSession], str]:
    sessions = {vid: ControllerSession(HighLevelController(), info={"vehicle": vid})
                for vid in IDS}
    for session in sessions.values():  # in the air, ready for commands
        session.step(0.0, None, flying(0.0))
        session.step(0.05, None, flying(0.05))
    token = generate_token()
    app = create_fleet_app(sessions, token, plan=lambda: PLAN)
    return TestClient(app, base_url="http://127.0.0.1"), sessions, token


def _take_control(ws: Any, token: str) -> None:
    ws.send_json({"type": "auth", "token": token})
    assert ws.receive_json()["ok"] is True
    ws.send_json({"type": "take_control"})
    assert ws.receive_json()["in_control"] is True


def test_the_page_and_the_fleet_snapshot_list_every_vehicle(fleet: Any) -> None:
    client, _, _ = fleet
    page = client.get("/")
    assert page.status_code == 200 and "perch fleet" in page.text
    assert "/static/fleet.js" in page.text
    assert client.get("/static/fleet.js").status_code == 200
    data = client.get("/api/fleet").json()
    assert [v["id"] for v in data["vehicles"]] == list(IDS)
    assert [v["info"]["vehicle"] for v in data["vehicles"]] == list(IDS)
    assert all(v["state"] == "teleop" for v in data["vehicles"])
    assert data["plan"] == PLAN
    with client.websocket_connect("ws://127.0.0.1/ws/fleet") as ws:
        pushed = ws.receive_json()
    assert pushed["type"] == "fleet" and [v["id"] for v in pushed["vehicles"]] == list(IDS)
    # each vehicle's own telemetry, under its id
    assert client.get("/vehicles/uav-2/api/telemetry").json()["info"] == {"vehicle": "uav-2"}


def test_a_command_reaches_only_its_vehicle(fleet: Any) -> None:
    client, sessions, token = fleet
    with client.websocket_connect("ws://127.0.0.1/vehicles/uav-2/ws/control") as ws:
        _take_control(ws, token)
        ws.send_json({"type": "set_mode", "mode": "autonomous"})
        result = ws.receive_json()
    assert result["type"] == "result" and result["accepted"] is True, result
    modes = {vid: s.controller.mode.value for vid, s in sessions.items()}
    assert modes == {"uav-1": "teleoperated", "uav-2": "autonomous", "uav-3": "teleoperated"}
    last = {vid: s.telemetry().last_command for vid, s in sessions.items()}
    assert last["uav-2"]["accepted"] and last["uav-1"] is None and last["uav-3"] is None
    # control of uav-2 is not control of uav-1: its POST needs its own control link
    with client.websocket_connect("ws://127.0.0.1/vehicles/uav-2/ws/control") as ws:
        ws.send_json({"type": "auth", "token": token})
        operator_id = ws.receive_json()["operator_id"]
        ws.send_json({"type": "take_control"})
        ws.receive_json()
        r = client.post("/vehicles/uav-1/api/command", json={"type": "hold"},
                        headers={"Authorization": f"Bearer {token}",
                                 "X-Perch-Operator": operator_id})
        assert r.status_code == 409 and r.json()["error"] == "not_in_control"
        r = client.post("/vehicles/uav-2/api/command", json={"type": "hold"},
                        headers={"Authorization": f"Bearer {token}",
                                 "X-Perch-Operator": operator_id})
        assert r.status_code == 200 and r.json()["accepted"] is True, r.json()
    assert sessions["uav-1"].telemetry().last_command is None


def test_a_command_without_the_token_or_to_no_vehicle_is_refused(fleet: Any) -> None:
    client, sessions, token = fleet
    r = client.post("/vehicles/uav-1/api/command", json={"type": "land"})
    assert r.status_code == 401 and r.json()["error"] == "unauthorized"
    r = client.post("/vehicles/uav-1/api/command", json={"type": "land"},
                    headers={"Authorization": "Bearer " + "x" * 32})
    assert r.status_code == 403 and r.json()["error"] == "forbidden"
    with client.websocket_connect("ws://127.0.0.1/vehicles/uav-3/ws/control") as ws:
        ws.send_json({"type": "auth", "token": "not-the-token-at-all"})
        assert ws.receive_json()["error"] == "forbidden"
    r = client.post("/vehicles/uav-9/api/command", json={"type": "land"},
                    headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 404 and "no vehicle 'uav-9'" in r.json()["reason"]
    assert "uav-1, uav-2, uav-3" in r.json()["reason"]
    assert all(s.controller.state == "teleop" for s in sessions.values())
    # the host check of the single-vehicle station holds for the fleet's too
    other = TestClient(client.app, base_url="http://evil.example")
    assert other.get("/api/fleet").status_code == 400


def test_a_broken_plan_is_shown_not_raised_and_bad_ids_are_refused() -> None:
    session = ControllerSession(HighLevelController())

    def broken() -> dict[str, Any]:
        raise RuntimeError("no positions yet")

    client = TestClient(create_fleet_app({"uav-1": session}, generate_token(), plan=broken),
                        base_url="http://127.0.0.1")
    assert client.get("/api/fleet").json()["plan"] == {
        "error": "RuntimeError: no positions yet"}
    with pytest.raises(ValueError, match="vehicle id 'uav 1'"):
        create_fleet_app({"uav 1": session}, generate_token())
    with pytest.raises(ValueError, match="at least one vehicle"):
        create_fleet_app({}, generate_token())
