"""The fleet ground station's page end to end: Debian's chromium, headless, driven by
Playwright, against a two-UAV fleet flying in real time on 127.0.0.1
(``perch sim --scenario fleet-* --ground-station``, perch.sim.live_fleet).

The page must list both UAVs with their own camera, draw both on the plan view, and
send a command from one UAV's card to that UAV only, with the fleet's one token."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from test_fleet_sim import _fleet
from test_groundstation_e2e import ARGS, CHROMIUM, _chromium_or_skip, open_page

from perch.sim.fleet_scenario import fleet_from_dict

pytestmark = pytest.mark.slow


@pytest.fixture
def fleet_page() -> Iterator[tuple[str, str, object]]:
    from perch.groundstation.fleet import create_fleet_app
    from perch.groundstation.server import BackgroundServer, generate_token
    from perch.sim.live_fleet import LiveFleet

    live = LiveFleet(fleet_from_dict(_fleet(2, duration_s=600.0)), seed=0, speedup=1.0)
    token = generate_token()
    server = BackgroundServer(create_fleet_app(live.sessions, token, plan=live.plan)).start()
    live.start()
    try:
        yield server.url, token, live
    finally:
        live.stop()
        server.stop()
    assert live.error is None


def test_the_fleet_page_shows_both_uavs_and_commands_one(
        fleet_page: tuple[str, str, object]) -> None:
    _chromium_or_skip()
    from playwright.sync_api import expect, sync_playwright

    from perch.sim.live_fleet import LiveFleet

    url, token, live = fleet_page
    assert isinstance(live, LiveFleet)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = open_page(browser, f"{url}#token={token}",
                             viewport={"width": 1280, "height": 900})
            expect(page.locator("#link")).to_have_text("live")
            expect(page.locator("#token-state")).to_have_text("token set")
            cards = page.locator("#vehicles .card")
            expect(cards).to_have_count(2)
            expect(cards.nth(0).locator(".vid")).to_have_text("uav-1")
            expect(cards.nth(1).locator(".vid")).to_have_text("uav-2")
            # each card's own camera, and both UAVs and robots on the plan view
            page.wait_for_function(
                "() => [...document.querySelectorAll('#vehicles .card .cam')]"
                ".every((img) => img.naturalWidth > 0)")
            expect(page.locator("#plan polygon")).to_have_count(2)
            expect(page.locator("#plan rect")).to_have_count(2)
            expect(page.locator("#separation")).to_contain_text("minimum 2 m")
            # in the air (the fleet's timelines), then "hold" from uav-2's card only
            expect(cards.nth(1).locator(".state")).to_contain_text("autonomous /")
            cards.nth(1).locator("button[data-cmd=hold]").click()
            expect(cards.nth(1).locator(".last")).to_contain_text("accepted")
            expect(cards.nth(1).locator(".state")).to_have_text("autonomous / hold")
            assert live.sessions["uav-2"].telemetry().as_dict()["state"] == "hold"
            last_1 = live.sessions["uav-1"].telemetry().as_dict()["last_command"]
            assert last_1 is None or "hold" not in last_1["text"]
        finally:
            browser.close()
