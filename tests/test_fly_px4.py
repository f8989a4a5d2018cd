"""``perch fly`` on PX4, against perch's endpoint playing PX4 (``EndpointConfig(autopilot=
"px4")``): the mission gets PX4's hand-off of the centred final phase to AUTO.LAND
(:func:`perch.autopilot.mavlink.px4_mission_config`), ArduPilot's does not; and
``--guidance precland`` lands with PX4's AUTO.PRECLAND on LANDING_TARGETs in
MAV_FRAME_LOCAL_NED (PX4 reads no other frame)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_fly_cli import _world, frames  # noqa: F401  (frames is a fixture)

import perch.mission.controller as controller_module
from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import PX4_FINAL_HANDOFF_XY_M, PX4_FINAL_TIMEOUT_S, mavutil
from perch.cli import main as cli_main
from perch.flight.precland import PreclandNotEnabled, check_precland_params
from perch.mission.config import MissionConfig
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint

mavlink: Any = mavutil.mavlink
#: PX4's OFFBOARD take-off takes longer than ArduCopter's (1.1 s of set-points first)
PX4_COMMANDS = """
- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}
- {at_s: 4.0, command: {type: set_mode, mode: autonomous}}
- {at_s: 4.2, command: {type: goto, x_m: 0, y_m: 0, z_m: 1.5}}
- {at_s: 4.5, command: land}
"""


def _endpoint(autopilot: str) -> Iterator[MavlinkSimEndpoint]:
    config = EndpointConfig(autopilot=autopilot, heartbeat_rate_hz=4.0)
    with MavlinkSimEndpoint(_world(), config=config) as ep:
        ep.start(1.0)
        yield ep


@pytest.fixture()
def px4() -> Iterator[MavlinkSimEndpoint]:
    yield from _endpoint("px4")


@pytest.fixture()
def ardupilot() -> Iterator[MavlinkSimEndpoint]:
    yield from _endpoint("ardupilot")


@pytest.fixture()
def missions(monkeypatch: pytest.MonkeyPatch) -> list[MissionConfig]:
    """The MissionConfig every HighLevelController of the run was built with."""
    seen: list[MissionConfig] = []
    real = controller_module.HighLevelController

    def spy(config: MissionConfig | None = None, *args: Any, **kwargs: Any) -> Any:
        seen.append(config if config is not None else MissionConfig())
        return real(config, *args, **kwargs)

    monkeypatch.setattr(controller_module, "HighLevelController", spy)
    return seen


def _fly(url: str, frames_dir: Path, *extra: str, rate_hz: float = 10.0) -> int:
    return cli_main(["fly", "--connect", url, "--camera", str(frames_dir), "--camera-rate",
                     f"{rate_hz:g}", "--no-ground-station", "--no-log", *extra])


def test_fly_on_px4_hands_the_centred_final_phase_to_auto_land(
        frames: Path, px4: MavlinkSimEndpoint, missions: list[MissionConfig],  # noqa: F811
        capsys: pytest.CaptureFixture[str]) -> None:
    rc = _fly(px4.connect_url, frames)
    out = capsys.readouterr().out
    assert rc == 0, out  # the recorded camera ended: the flight ended as asked
    assert "autopilot px4" in out
    assert "PX4: the centred final phase hands the touchdown to AUTO.LAND" in out
    assert len(missions) == 1
    assert missions[0].final_handoff_xy_m == PX4_FINAL_HANDOFF_XY_M
    assert missions[0].final_timeout_s == PX4_FINAL_TIMEOUT_S


def test_fly_on_ardupilot_keeps_perchs_own_final_phase(
        frames: Path, ardupilot: MavlinkSimEndpoint, missions: list[MissionConfig],  # noqa: F811
        capsys: pytest.CaptureFixture[str]) -> None:
    rc = _fly(ardupilot.connect_url, frames)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "AUTO.LAND" not in out
    assert len(missions) == 1 and missions[0] == MissionConfig()  # unchanged: hand-off off


def test_fly_precland_on_px4_lands_with_auto_precland_on_local_ned_targets(
        tmp_path: Path, frames: Path, px4: MavlinkSimEndpoint,  # noqa: F811
        capsys: pytest.CaptureFixture[str]) -> None:
    commands = tmp_path / "commands.yaml"
    commands.write_text(PX4_COMMANDS)
    rc = _fly(px4.connect_url, frames, "--commands", str(commands), "--guidance", "precland",
              rate_hz=6.0)  # the 40 recorded frames last 6.7 s
    out = capsys.readouterr().out
    assert "--guidance precland: PX4: LANDING_TARGET in MAV_FRAME_LOCAL_NED, LAND is " \
           "AUTO.PRECLAND (PLD_HACC_RAD 0.2, PLD_BTOUT 5, PLD_FAPPR_ALT 0.1)" in out
    assert rc == 3, out  # goal not met: the recorded camera ended before the touchdown
    assert px4.mode == "PRECLAND", out  # perch's Land became PX4's precision landing
    assert px4.param_sets == []  # nothing to enable on PX4
    assert len(px4.landing_targets) >= 10 and px4.landing_targets_used >= 10
    assert px4.landing_targets_wrong_frame == 0
    assert {int(m.frame) for m in px4.landing_targets} == {mavlink.MAV_FRAME_LOCAL_NED}
    assert {int(m.position_valid) for m in px4.landing_targets} == {1}
    # the recorded camera saw the pattern from 1.5 m: the range PX4 is told
    assert all(1.3 < m.distance < 1.7 for m in px4.landing_targets)


class _Px4WithoutPrecland:
    """A PX4 that answers no PLD_* parameter (precision landing not in its firmware)."""

    kind = type("Kind", (), {"value": "px4"})()

    def __init__(self) -> None:
        self.precision = False

    def get_param(self, name: str) -> float:
        raise AutopilotError(f"reading {name}: no PARAM_VALUE for {name} after 3 tries")

    def set_param(self, name: str, value: float) -> None:
        raise AssertionError("nothing is set on PX4")

    def use_precision_landing(self) -> None:
        self.precision = True


def test_precland_on_a_px4_without_its_precision_landing_is_refused_by_name() -> None:
    ap = _Px4WithoutPrecland()
    with pytest.raises(PreclandNotEnabled, match=r"--guidance precland on PX4 needs its "
                                                 r"precision landing .*PLD_HACC_RAD"):
        check_precland_params(ap)
    assert not ap.precision  # LAND stays AUTO.LAND
