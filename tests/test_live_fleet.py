"""A fleet scenario in real time for the fleet ground station (perch.sim.live_fleet,
``perch sim --scenario fleet-* --ground-station``): every UAV's own session, the plan
view from the simulator's truth, a command that reaches only its UAV."""

from __future__ import annotations

import math
import warnings

import pytest
from test_fleet_sim import _fleet

from perch.groundstation.fleet import create_fleet_app
from perch.groundstation.server import generate_token
from perch.mission import Mode, SetMode
from perch.sim.fleet_scenario import fleet_from_dict
from perch.sim.live_fleet import LiveFleet

with warnings.catch_warnings():  # recent Starlette would rather have httpx2 than httpx
    warnings.filterwarnings("ignore", message=".*httpx2")
    from fastapi.testclient import TestClient


def _live(**kwargs) -> LiveFleet:
    return LiveFleet(fleet_from_dict(_fleet(2, duration_s=60.0)), seed=0, speedup=math.inf,
                     **kwargs)


def test_every_uav_in_its_own_session_the_plan_at_their_heights_commands_to_one_uav():
    live = _live(render=False)
    try:
        assert live.run(max_time_s=6.0) >= 6.0 - 1e-9
        plan = live.plan()
        assert [v["id"] for v in plan["vehicles"]] == ["uav-1", "uav-2"]
        assert [v["priority"] for v in plan["vehicles"]] == [1, 2]
        assert all(v["in_air"] and v["failed"] is None for v in plan["vehicles"])
        # take-off to 1.5 m and 3.5 m above the robots' platforms
        heights = [v["z_m"] for v in plan["vehicles"]]
        assert 1.0 < heights[0] < heights[1] - 1.5, heights
        assert [r["of"] for r in plan["robots"]] == ["uav-1", "uav-2"]
        assert plan["robots"][1]["x_m"] == 1.2  # the fleet file's robot
        # on the ground 1.2 m apart at the start; 2 m layers apart in the air now
        separation = plan["separation"]
        assert separation["min_m"] == 2.0 and separation["close_now"] == []
        assert abs(separation["closest_m"] - 1.2) < 0.05
        for name, session in live.sessions.items():
            telemetry = session.telemetry().as_dict()
            assert telemetry["t_s"] >= 5.9 and telemetry["info"]["vehicle"] == name
            assert telemetry["mode"] == "autonomous"
        # a command from the page reaches only its UAV
        assert live.sessions["uav-2"].submit(SetMode(Mode.TELEOPERATED)).accepted
        live.run(max_time_s=6.5)
        assert [v["mode"] for v in live.plan()["vehicles"]] == ["autonomous", "teleoperated"]
    finally:
        live.stop()


@pytest.mark.slow
def test_the_fleet_page_serves_the_live_fleet_with_its_camera_images():
    live = _live()
    try:
        live.run(max_time_s=1.5)
        app = create_fleet_app(live.sessions, generate_token(), plan=live.plan)
        client = TestClient(app, base_url="http://127.0.0.1")
        data = client.get("/api/fleet").json()
        assert [v["id"] for v in data["vehicles"]] == ["uav-1", "uav-2"]
        assert data["plan"]["frame"].startswith("w") and len(data["plan"]["vehicles"]) == 2
        for vid in ("uav-1", "uav-2"):  # each UAV's own camera, as the single station's
            image = client.get(f"/vehicles/{vid}/api/camera.jpg")
            assert image.status_code == 200 and image.content[:2] == b"\xff\xd8"
    finally:
        live.stop()
