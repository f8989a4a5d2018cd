"""``perch fly --guidance precland`` against perch's ArduCopter-like endpoint: LANDING_TARGET
from every estimate, LAND handed to the autopilot on Land; refused (one line, exit 2)
when the autopilot's precision landing is not enabled at boot."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from test_fly_cli import _world, frames  # noqa: F401  (frames is a fixture)

from perch.cli import main as cli_main
from perch.logs import TOPICS, FlightLogReader
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint

COMMANDS = """
- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}
- {at_s: 2.5, command: {type: set_mode, mode: autonomous}}
- {at_s: 2.7, command: {type: goto, x_m: 0, y_m: 0, z_m: 1.5}}
- {at_s: 3.0, command: land}
"""


def _endpoint(params: dict[str, float]) -> Iterator[MavlinkSimEndpoint]:
    with MavlinkSimEndpoint(_world(), config=EndpointConfig(params=params)) as ep:
        ep.start(1.0)
        yield ep


@pytest.fixture()
def plnd() -> Iterator[MavlinkSimEndpoint]:
    yield from _endpoint({"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0})


@pytest.fixture()
def no_plnd() -> Iterator[MavlinkSimEndpoint]:
    yield from _endpoint({})


def test_fly_precland_sends_targets_and_hands_the_landing_to_land(
        tmp_path: Path, frames: Path, plnd: MavlinkSimEndpoint,  # noqa: F811
        capsys: pytest.CaptureFixture[str]) -> None:
    commands = tmp_path / "commands.yaml"
    commands.write_text(COMMANDS)
    log = tmp_path / "flight.mcap"
    rc = cli_main(["fly", "--connect", plnd.connect_url, "--camera", str(frames),
                   "--camera-rate", "10", "--commands", str(commands), "--log", str(log),
                   "--guidance", "precland", "--no-ground-station"])
    out = capsys.readouterr().out
    assert "--guidance precland: PLND_ENABLED=1, PLND_TYPE=1" in out
    assert rc == 3, out  # goal not met: the recorded camera ended before the touchdown
    assert plnd.mode == "LAND"  # perch's Land became the autopilot's LAND
    assert len(plnd.landing_targets) >= 10 and plnd.landing_targets_used >= 10
    assert {int(m.frame) for m in plnd.landing_targets} == {12}
    with FlightLogReader(log) as reader:
        states = [o.state for o in reader.values(TOPICS["mode"])]
    assert "precland" in states and "land_descend" not in states


def test_fly_precland_refused_when_plnd_is_not_enabled(
        frames: Path, no_plnd: MavlinkSimEndpoint,  # noqa: F811
        capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["fly", "--connect", no_plnd.connect_url, "--camera", str(frames),
                   "--guidance", "precland", "--no-ground-station", "--no-log"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("perch fly: --guidance precland needs PLND_ENABLED=1")
    assert no_plnd.params["PLND_ENABLED"] == 1.0 and no_plnd.accepted_targets == []
