"""The ground station end to end: Debian's chromium, headless, driven by Playwright
(the system browser, never a downloaded one), against a simulation running in real
time on 127.0.0.1.

The page must show the camera view changing, show the missing and wrong token
errors, and with the right token take control, switch to autonomous and start a
landing; a second tab watches (its commands refused, shown on its page); the keys and
a (scripted) gamepad teleoperate.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from perch.sim.scenario import scenario_from_dict

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
TIMEOUT_MS = 20_000

pytestmark = pytest.mark.slow

#: Hovering 1.2 m over the still robot, no flight command on the timeline.
HOVER = {
    "name": "e2e-hover",
    "description": "hover over the still robot",
    "duration_s": 600,
    "vehicle": {"airborne": True, "height_m": 1.2},
    "control": {"x": {"kp_per_s": 1.0, "ki_per_s2": 0.5},
                "y": {"kp_per_s": 1.0, "ki_per_s2": 0.5}},
    "timeline": [{"label": "start", "at_s": 0}],
}


def _chromium_or_skip() -> None:
    if os.path.exists(CHROMIUM) and shutil.which("chromium"):
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{CHROMIUM} is missing on CI (.ci/run installs Debian's chromium)")
    pytest.skip(f"{CHROMIUM} is not installed (apt-get install -y chromium)")


def open_page(browser: Any, url: str, *, viewport: dict[str, int] | None = None,
              init_script: str | None = None) -> Any:
    """A new tab of ``browser`` at ``url``, every wait and expectation timed at TIMEOUT_MS."""
    from playwright.sync_api import expect

    page = browser.new_page(**({} if viewport is None else {"viewport": viewport}))
    if init_script is not None:
        page.add_init_script(init_script)
    page.set_default_timeout(TIMEOUT_MS)
    expect.set_options(timeout=TIMEOUT_MS)
    page.goto(url)
    return page


@pytest.fixture
def flight() -> Iterator[tuple[str, str, object]]:
    from perch.groundstation.server import BackgroundServer, create_app, generate_token
    from perch.sim.live import LiveSimulation

    sim = LiveSimulation(scenario_from_dict(HOVER), seed=0, speedup=1.0)
    token = generate_token()
    server = BackgroundServer(create_app(sim.session, token)).start()
    sim.start()
    try:
        yield server.url, token, sim
    finally:
        sim.stop()
        server.stop()
    assert sim.error is None


def test_page_shows_the_camera_and_lands_the_uav(flight: tuple[str, str, object]) -> None:
    _chromium_or_skip()
    from playwright.sync_api import expect, sync_playwright

    from perch.sim.live import LiveSimulation

    url, token, sim = flight
    assert isinstance(sim, LiveSimulation)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = open_page(browser, url, viewport={"width": 1280, "height": 900})
            expect(page.locator("#link")).to_have_text("connected")
            expect(page.locator("#mode")).to_have_text("teleoperated")

            # The camera view updates: frames arrive and the picture changes.
            page.wait_for_function(
                "() => Number(document.getElementById('camera').dataset.frames || 0) >= 2 "
                "&& document.getElementById('camera').naturalWidth > 0")
            camera = page.locator("#camera")
            first = camera.screenshot()
            frames = int(camera.get_attribute("data-frames") or 0)
            page.wait_for_function(
                f"() => Number(document.getElementById('camera').dataset.frames) >= {frames + 5}")
            deadline = time.monotonic() + TIMEOUT_MS / 1000
            while camera.screenshot() == first:
                assert time.monotonic() < deadline, "the camera view did not change"
                page.wait_for_timeout(200)

            # No token: the page says so and nothing is sent.
            page.click("#mode-autonomous")
            expect(page.locator("#error-text")).to_contain_text("missing token")
            # A wrong token: refused by the server, shown on the page.
            page.fill("#token", "not-the-token-0123456789abcdef")
            page.click("#token-form button[type=submit]")
            page.click("#mode-autonomous")
            expect(page.locator("#error-text")).to_contain_text("forbidden (403): wrong token")
            assert sim.session.telemetry().mode == "teleoperated"

            # The right token but not in control: refused, shown on the page.
            page.fill("#token", token)
            page.click("#token-form button[type=submit]")
            expect(page.locator("#token-state")).to_have_text("token set")
            page.click("#mode-autonomous")
            expect(page.locator("#error-text")).to_contain_text("not_in_control (409)")
            assert sim.session.telemetry().mode == "teleoperated"

            # Take control (every viewer sees who has it), then autonomous, then land.
            page.click("#take-control")
            expect(page.locator("#control")).to_have_text("you (operator 1)")
            expect(page.locator("#control-state")).to_have_text("in control")
            watcher = browser.new_page()
            watcher.goto(f"{url}#token={token}")
            expect(watcher.locator("#control")).to_have_text("operator 1")
            expect(watcher.locator("#control-state")).to_have_text("watching as operator 2")
            watcher.click("#land")
            expect(watcher.locator("#error-text")).to_contain_text(
                "not_in_control (409): operator 1 is in control: take control first")
            watcher.close()
            page.click("#mode-autonomous")
            expect(page.locator("#mode")).to_have_text("autonomous")
            expect(page.locator("#state")).to_have_text("hold")
            page.click("#land")
            expect(page.locator("#state")).to_have_text(
                re.compile(r"land_(align|descend|final)|landed"))
            expect(page.locator("#last-command")).to_contain_text("land: accepted")
            assert sim.session.telemetry().state.startswith("land")
            expect(page.locator("#events")).to_contain_text("hold -> land_align")
        finally:
            browser.close()


def test_keyboard_teleop_from_the_page(flight: tuple[str, str, object]) -> None:
    """The token from the printed address (#token=...), W held: forward speed; released:
    zero at once (the page's one zero set-point after release)."""
    _chromium_or_skip()
    from playwright.sync_api import expect, sync_playwright

    from perch.sim.live import LiveSimulation

    url, token, sim = flight
    assert isinstance(sim, LiveSimulation)

    def vx() -> float | None:
        sp = sim.session.telemetry().setpoint
        return None if sp is None else sp["vx_m_s"]

    def wait_for(check: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + TIMEOUT_MS / 1000
        while not check():
            assert time.monotonic() < deadline, what
            time.sleep(0.05)

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = open_page(browser, f"{url}#token={token}")
            expect(page.locator("#token-state")).to_have_text("token set")
            assert "token" not in page.url  # taken out of the address bar
            expect(page.locator("#state")).to_have_text("teleop")
            page.locator("h1").click()
            page.keyboard.down("w")  # not in control: nothing sent, the page says why
            expect(page.locator("#error-text")).to_contain_text(
                "teleop: take control first (nobody is in control)")
            page.keyboard.up("w")
            assert vx() == 0.0
            page.click("#take-control")
            expect(page.locator("#control-state")).to_have_text("in control")
            page.fill("#teleop-speed", "0.5")
            page.locator("h1").click()  # focus away from the fields
            page.keyboard.down("w")
            wait_for(lambda: vx() == pytest.approx(0.5), "W did not give vx = 0.5 m/s")
            expect(page.locator("#teleop-state")).to_have_text("sending")
            expect(page.locator("#setpoint")).to_contain_text("vx 0.50")
            page.keyboard.up("w")
            wait_for(lambda: vx() == 0.0, "releasing W did not zero the speed")
            expect(page.locator("#teleop-state")).to_have_text("idle")

            # In autonomous mode the keys do nothing, and the page says why (once).
            page.click("#mode-autonomous")
            expect(page.locator("#state")).to_have_text("hold")
            page.locator("h1").click()
            page.keyboard.down("w")
            expect(page.locator("#error-text")).to_contain_text(
                "teleop: only in teleoperated mode while flying (mode autonomous")
            expect(page.locator("#teleop-state")).to_have_text("idle")
            page.keyboard.up("w")
            assert not any("refused Teleop" in e.text for e in sim.session.telemetry().events)
        finally:
            browser.close()


#: A gamepad the page reads through the Gamepad API, its axes set by the test
#: (standard mapping: 0/1 left stick x right / y down, 2/3 right stick x / y).
SCRIPTED_GAMEPAD = """
window.__pad = { axes: [0, 0, 0, 0] };
Object.defineProperty(navigator, "getGamepads", { configurable: true, value: () => [{
  id: "scripted pad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
  axes: window.__pad.axes.slice(), buttons: [], timestamp: performance.now() }] });
"""


def test_gamepad_teleop_from_the_page(flight: tuple[str, str, object]) -> None:
    """Left stick up and half left: forward at the speed field, left at half of it; the
    right stick inside the dead zone: no yaw; sticks centred: zero."""
    _chromium_or_skip()
    from playwright.sync_api import expect, sync_playwright

    from perch.sim.live import LiveSimulation

    url, token, sim = flight
    assert isinstance(sim, LiveSimulation)

    def setpoint() -> dict[str, float] | None:
        return sim.session.telemetry().setpoint

    def wait_for(check: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + TIMEOUT_MS / 1000
        while not check():
            assert time.monotonic() < deadline, f"{what}: {setpoint()}"
            time.sleep(0.05)

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = open_page(browser, f"{url}#token={token}", init_script=SCRIPTED_GAMEPAD)
            expect(page.locator("#state")).to_have_text("teleop")
            page.click("#take-control")
            expect(page.locator("#control-state")).to_have_text("in control")
            page.fill("#teleop-speed", "0.5")
            page.evaluate("window.__pad.axes = [-0.5, -1.0, 0.05, 0.0]")
            wait_for(lambda: (sp := setpoint()) is not None and sp["vx_m_s"] == pytest.approx(0.5)
                     and sp["vy_m_s"] == pytest.approx(0.25), "the stick did not give (0.5, 0.25)")
            sp = setpoint()
            assert sp is not None and sp["wz_rad_s"] == 0.0 and sp["vz_m_s"] == 0.0
            expect(page.locator("#gamepad-state")).to_contain_text("scripted pad")
            expect(page.locator("#teleop-state")).to_have_text("sending")
            page.evaluate("window.__pad.axes = [0, 0, 0, 0]")
            wait_for(lambda: (sp := setpoint()) is not None and sp["vx_m_s"] == 0.0
                     and sp["vy_m_s"] == 0.0, "centring the sticks did not zero the speed")
            expect(page.locator("#teleop-state")).to_have_text("idle")
        finally:
            browser.close()
