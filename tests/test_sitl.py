"""perch against ArduPilot's own ArduCopter SITL, not perch's endpoint playing it.

Every other MAVLink test flies perch's ArduCopter-like endpoint, so a misreading of
ArduPilot shared by the adapter and the endpoint would pass them all. These tests start
the user's ``arducopter`` SITL binary (``PERCH_SITL_BINARY``; defaults file
``PERCH_SITL_DEFAULTS``, ArduPilot's ``Tools/autotest/default_params/copter.parm``;
``PERCH_SITL_SPEEDUP``, default 1) once per test, each on its own instance number
(``-I k``: MAVLink on TCP 5760 + 10 k) in its own temporary working directory (a fresh
``eeprom.bin``), and fly shipped scenarios through ``perch sim --vehicle external``'s
code path (the CLI, or :func:`perch.sim.external.run_external`). They assert what the
built-in simulator's tests assert: landed on the platform, touchdown under 5 cm, follow
RMS under 15 cm where the scenario follows. Without ``PERCH_SITL_BINARY`` they are
skipped, with one reason. Slow: SITL needs about 42 s of vehicle time before it can arm
in GUIDED (an EKF position), and the scenarios fly in vehicle time.

perch never builds or ships ArduPilot: the user points these tests at their own SITL
(docs/mavlink.md, "perch's SITL tests").
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

from perch.autopilot.mavlink import MavlinkAutopilot
from perch.cli import main as cli_main
from perch.flight.precland import PRECLAND_PARAMS
from perch.messages import PoseEstimate
from perch.sim.external import run_external
from perch.sim.scenario import load_scenario, scenario_from_dict
from perch.sim.sitl import (
    SitlError,
    SitlProcess,
    default_defaults_file,
    listening_tcp_ports,
    sitl_port,
)

BINARY_ENV = "PERCH_SITL_BINARY"
DEFAULTS_ENV = "PERCH_SITL_DEFAULTS"
SPEEDUP_ENV = "PERCH_SITL_SPEEDUP"
SKIP_REASON = f"SITL tests skipped: set {BINARY_ENV}=/path/to/arducopter (docs/mavlink.md)"
#: Instances tried (ports 5760 + 10 k); low ones are left to a user's own SITL.
INSTANCES = range(5, 10)

if not os.environ.get(BINARY_ENV):
    pytest.skip(SKIP_REASON, allow_module_level=True)  # one line in the summary, not five

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


@dataclass(frozen=True)
class Sitl:
    """One running ArduCopter SITL. url : perch's ``--connect``; speedup : its
    ``--speedup``; workdir : its working directory (eeprom.bin, logs)."""

    url: str
    instance: int
    speedup: float
    workdir: Path
    log: Path


_taken: set[int] = set()


def _free_instance() -> int:
    busy = listening_tcp_ports()
    for k in INSTANCES:
        if k not in _taken and not any(sitl_port(k) + i in busy for i in range(4)):
            _taken.add(k)
            return k
    raise RuntimeError(f"no free SITL instance in {INSTANCES} (TCP 5760 + 10 k all in use)")


def _defaults(binary: Path) -> Path:
    named = os.environ.get(DEFAULTS_ENV)
    path = Path(named) if named else default_defaults_file(binary)
    if not path.is_file():
        pytest.fail(f"{DEFAULTS_ENV}: no such file {str(path)!r} (set it to "
                                f"ArduPilot's Tools/autotest/default_params/copter.parm)")
    return path


def _speedup() -> float:
    text = os.environ.get(SPEEDUP_ENV, "1")
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 10:
        pytest.fail(f"{SPEEDUP_ENV} must be a number in (0, 10], got {text!r}")
    return value


def _start(tmp_path: Path, params: dict[str, float]) -> Iterator[Sitl]:
    """A fresh ArduCopter SITL (``--model +``), its MAVLink port listening; always stopped."""
    binary = Path(os.environ[BINARY_ENV])
    if not os.access(binary, os.X_OK):
        pytest.fail(f"{BINARY_ENV}: {str(binary)!r} is not an executable file")
    instance = _free_instance()
    workdir = tmp_path / f"sitl-{instance}"
    proc = SitlProcess(binary, workdir, instance, defaults=_defaults(binary),
                       speedup=_speedup(), params=params)
    try:
        try:
            proc.start()
        except SitlError as exc:
            pytest.fail(str(exc))
        yield Sitl(url=proc.url, instance=instance, speedup=proc.speedup, workdir=workdir,
                   log=proc.log_path)
    finally:
        proc.stop()
        _taken.discard(instance)


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[Sitl]:
    yield from _start(tmp_path, {})


@pytest.fixture
def sitl_plnd(tmp_path: Path) -> Iterator[Sitl]:
    """SITL booted with precision landing on LANDING_TARGET (PLND_ENABLED=1, PLND_TYPE=1)."""
    yield from _start(tmp_path, dict(PRECLAND_PARAMS))


def _landed_well(metrics: Mapping[str, object], sitl: Sitl | None = None) -> None:
    """``metrics``: metrics.json's dict, or a run's typed SimMetrics (read as a mapping)."""
    if sitl is not None:  # kept for the measurements table (docs/mavlink.md)
        (sitl.workdir / "metrics.json").write_text(json.dumps(dict(metrics), indent=1))
        print(f"SITL metrics: {sitl.workdir / 'metrics.json'}")
    assert metrics["vehicle"] == "external"
    assert metrics["landed_on_platform"] is True
    touchdown = metrics["touchdown_error_m"]
    assert isinstance(touchdown, float) and touchdown < 0.05


def test_sitl_land_static_through_the_cli(sitl: Sitl, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "land-static", "--vehicle", "external",
                     "--connect", sitl.url, "--out", str(out), "--no-video",
                     "--quiet"]) == 0
    err = capsys.readouterr().err
    # SITL's own readiness: the pre-arm bit (STABILIZE) first, then the EKF position.
    assert "pre-arm checks failing" in err and "the vehicle is ready to arm" in err
    metrics = json.loads((out / "metrics.json").read_text())
    _landed_well(metrics)
    assert metrics["follow_rms_error_m"] is None  # the robot never moved


def test_sitl_paper_scenario_follows_the_circle_and_lands(sitl: Sitl) -> None:
    # Take-off, approach p_a, p_f over the robot's front, a 4 m circle at 0.5 m/s, land.
    result = run_external(load_scenario("paper"), sitl.url)
    _landed_well(result.metrics, sitl)
    rms = result.metrics["follow_rms_error_m"]
    assert isinstance(rms, float) and rms < 0.15


def test_sitl_follow_circle_at_1_m_s(sitl: Sitl) -> None:
    result = run_external(load_scenario("follow-circle"), sitl.url)
    _landed_well(result.metrics, sitl)
    rms = result.metrics["follow_rms_error_m"]
    assert isinstance(rms, float) and rms < 0.15


def test_sitl_answers_timesync_and_perch_uses_it(sitl: Sitl) -> None:
    if sitl.speedup != 1:
        pytest.skip("TIMESYNC against the companion clock needs SITL in real time "
                    f"(--speedup 1, {SPEEDUP_ENV}=1)")
    with MavlinkAutopilot(sitl.url) as ap:  # clock="companion": it sends TIMESYNC
        deadline = time.monotonic() + 10.0
        while ap.clock_sync().source != "timesync" and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.5)  # a few round trips, and ATTITUDE for the filter
        sync = ap.clock_sync()
        filtered = ap._clock.offset_s
        counters = ap.counters()
    assert sync.source == "timesync", "ArduCopter SITL did not answer TIMESYNC"
    assert sync.rtt_s is not None and 0 <= sync.rtt_s < 0.05
    # Both estimates relate the same clocks: they agree within a few ms (SITL's clock
    # follows the wall clock in steps of its 400 Hz loop; measured: the filter 4.6 ms
    # below the round trips, RTT 2.8 ms).
    assert sync.offset_s is not None and filtered is not None
    assert abs(filtered - sync.offset_s) < 0.02, (filtered - sync.offset_s, sync)
    assert counters["dropped_not_for_us"] == 0


def _sitl_param(url: str, name: str) -> float:
    with MavlinkAutopilot(url) as ap:
        return ap.get_param(name)


def test_sitl_real_land_flies_in_the_scenarios_wind(sitl: Sitl) -> None:
    # SITL cannot start in the air: perch arms and takes off to 2 m first, off-centre.
    # real-land's 2 m/s breeze with 0.3 m/s turbulence, as SIM_WIND_* before take-off.
    result = run_external(load_scenario("real-land"), sitl.url)
    _landed_well(result.metrics, sitl)
    assert any(e.text.startswith("SITL wind: SIM_WIND_SPD=2,") for e in result.events)
    assert _sitl_param(sitl.url, "SIM_WIND_SPD") == pytest.approx(2.0)
    assert _sitl_param(sitl.url, "SIM_WIND_TURB") == pytest.approx(0.3)


def test_sitl_precland_is_refused_until_plnd_is_enabled_at_boot(
        sitl: Sitl, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--scenario", "land-static", "--vehicle", "external",
                     "--connect", sitl.url, "--guidance", "precland", "--out",
                     str(tmp_path / "run"), "--no-video", "--no-log", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "PLND_ENABLED=0, PLND_TYPE=0" in err and "reboot the autopilot" in err
    # ArduPilot took both (PLND_TYPE appears once PLND_ENABLED is 1): a reboot is left.
    assert _sitl_param(sitl.url, "PLND_ENABLED") == 1.0
    assert _sitl_param(sitl.url, "PLND_TYPE") == 1.0


def _landed_precisely(metrics: Mapping[str, object], sitl: Sitl) -> None:
    """ArduPilot's own precision landing: on the platform, under 10 cm (the campaign's
    success bound; its LAND descends at LAND_SPEED and corrects as it goes)."""
    (sitl.workdir / "metrics.json").write_text(json.dumps(dict(metrics), indent=1))
    print(f"SITL metrics: {sitl.workdir / 'metrics.json'}")
    assert metrics["guidance"] == "precland"
    assert metrics["landed_on_platform"] is True
    touchdown = metrics["touchdown_error_m"]
    assert isinstance(touchdown, float) and touchdown < 0.10
    sent = metrics["landing_targets_sent"]
    assert isinstance(sent, int) and sent > 50


def test_sitl_precland_land_static_through_the_cli(sitl_plnd: Sitl, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "land-static", "--vehicle", "external",
                     "--connect", sitl_plnd.url, "--guidance", "precland", "--out", str(out),
                     "--no-video", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    _landed_precisely(metrics, sitl_plnd)
    events = [json.loads(line)["text"] for line in (out / "events.jsonl").open()]
    assert any("PrecLand: Target Found" in e for e in events)  # ArduPilot took the targets
    assert any("mode GUIDED -> LAND" in e for e in events)


def test_sitl_precland_real_land(sitl_plnd: Sitl) -> None:
    result = run_external(load_scenario("real-land"), sitl_plnd.url, guidance="precland")
    _landed_precisely(result.metrics, sitl_plnd)


@pytest.fixture
def sitl_plnd_retry(tmp_path: Path) -> Iterator[Sitl]:
    """PLND with retries possible without a rangefinder: ArduPilot judges the target "in
    range" only between PLND_ALT_MIN and PLND_ALT_MAX by rangefinder; both 0 = always."""
    yield from _start(tmp_path, {**PRECLAND_PARAMS, "PLND_ALT_MIN": 0.0, "PLND_ALT_MAX": 0.0,
                                 "PLND_TIMEOUT": 1.0})


#: Land from 3 m: LAND at 0.5 m/s takes 6 s, time for ArduPilot to notice the loss
#: (2 s without a target) and retry (PLND_TIMEOUT, 1 s here) before touching down.
LAND_FROM_3M = {
    "name": "land-from-3m", "duration_s": 90,
    "timeline": [
        {"at_s": 1.0, "command": {"type": "takeoff", "height_m": 3.0}},
        {"when": "reached", "delay_s": 1.0, "command": {"type": "set_mode",
                                                         "mode": "autonomous"}},
        {"delay_s": 0.5, "command": {"type": "goto", "x_m": 0.0, "y_m": 0.0, "z_m": 3.0,
                                     "yaw_deg": 0}},
        {"when": "reached", "delay_s": 1.0, "command": "land"},
        {"when": "landed"}],
    "end": {"when": "landed", "delay_s": 1.0}}


def test_sitl_precland_retries_when_the_target_stops(
        sitl_plnd_retry: Sitl, monkeypatch: pytest.MonkeyPatch) -> None:
    # The LANDING_TARGETs stop for 7 s once LAND began (as when perch loses the pattern):
    # with PLND_STRICT 1 ArduPilot descends for PLND_TIMEOUT, then retries: back over
    # where it last saw the target, 1.5 m higher, then down again; the targets come back
    # meanwhile and it lands on them.
    send = MavlinkAutopilot.send_landing_target
    dropped: list[float] = []

    def intermittent(self: MavlinkAutopilot, estimate: PoseEstimate) -> None:
        if self.mode == "LAND":
            start = dropped[0] if dropped else estimate.t_s
            if estimate.t_s - start < 7.0:
                dropped.append(estimate.t_s)
                return
        send(self, estimate)

    monkeypatch.setattr(MavlinkAutopilot, "send_landing_target", intermittent)
    result = run_external(scenario_from_dict(LAND_FROM_3M), sitl_plnd_retry.url,
                          guidance="precland")
    texts = [e.text for e in result.events]
    (sitl_plnd_retry.workdir / "events.txt").write_text("\n".join(texts))
    assert len(dropped) > 50
    assert any("PrecLand: Retrying" in t for t in texts), texts
    _landed_precisely(result.metrics, sitl_plnd_retry)
