"""``--guidance precland``: perch follows, then sends LANDING_TARGET and commands LAND; the
autopilot (perch's ArduCopter-like endpoint with PLND enabled at boot) lands itself on it.

The endpoint models what matters of ArduPilot's AC_PrecLand_MAVLink: LANDING_TARGET read
in BODY_FRD, used only when PLND_ENABLED = PLND_TYPE = 1 at boot, a LAND that descends
toward the target. The same path on ArduCopter SITL is in tests/test_sitl.py.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig
from perch.cli import main as cli_main
from perch.flight.precland import PrecisionLandingGuidance, check_precland_params
from perch.messages import PoseEstimate, RelativePose, VehicleStatus
from perch.mission.commands import Land, Mode
from perch.mission.types import Action, ControllerOutput
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import Multirotor, MultirotorConfig

SPEEDUP = 1.0  # real time: a loaded machine stalling perch for 1.5 s hit GUID_TIMEOUT at 2
PLND_ON = {"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0}

#: Take off, hold 0.35 m beside the landing point, land: perch's Land would align over
#: (0, 0) first; with precland the autopilot's LAND must move there itself.
OFFSET_LAND = {
    "name": "precland-offset", "duration_s": 40,
    "reach": {"xy_m": 0.1, "z_m": 0.1, "yaw_deg": 5, "dwell_s": 0.3},
    "timeline": [
        {"label": "up", "at_s": 0.5, "command": {"type": "takeoff", "height_m": 1.5}},
        {"when": "reached", "command": {"type": "set_mode", "mode": "autonomous"}},
        {"delay_s": 0.3, "command": {"type": "goto", "x_m": 0.35, "y_m": 0.0, "z_m": 1.2}},
        {"label": "land", "when": "reached", "command": "land"},
        {"when": "landed"}],
    "end": {"when": "landed", "delay_s": 0.3}}


def _vehicle() -> Multirotor:
    return Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                      position_w=(3.0, -2.0, 0.0), yaw_rad=0.7)


def _endpoint(params: dict[str, float]) -> MavlinkSimEndpoint:
    endpoint = MavlinkSimEndpoint(_vehicle(), "tcpin:127.0.0.1:0",
                                  EndpointConfig(prearm_ready_after_s=1.0, params=params))
    endpoint.start(speedup=SPEEDUP)
    return endpoint


@pytest.fixture
def plnd_vehicle() -> Iterator[MavlinkSimEndpoint]:
    endpoint = _endpoint(PLND_ON)
    try:
        yield endpoint
    finally:
        endpoint.close()


def _scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "offset.yaml"
    path.write_text(yaml.safe_dump(OFFSET_LAND))
    return path


def test_precland_sends_landing_targets_and_the_autopilot_lands_on_them(
        plnd_vehicle: MavlinkSimEndpoint, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", str(_scenario_file(tmp_path)), "--vehicle",
                     "external", "--connect", plnd_vehicle.connect_url, "--guidance",
                     "precland", "--out", str(out), "--no-video", "--no-log",
                     "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["guidance"] == "precland"
    assert metrics["landed_on_platform"] is True
    # The goto left it 0.35 m off; the autopilot's LAND moved it onto the target.
    assert metrics["touchdown_error_m"] < 0.1
    targets = plnd_vehicle.landing_targets
    assert metrics["landing_targets_sent"] == len(targets) > 20
    assert plnd_vehicle.landing_targets_used == len(targets)
    assert {int(m.frame) for m in targets} == {12}  # MAV_FRAME_BODY_FRD
    assert all(int(m.position_valid) == 1 and m.distance > 0 for m in targets)
    # time_usec: capture times on the vehicle's boot clock, increasing, never ahead of it.
    stamps = [int(m.time_usec) for m in targets]
    assert stamps == sorted(stamps) and stamps[0] > 0
    assert stamps[-1] <= plnd_vehicle.t_s * 1e6
    # perch commanded LAND (no velocity set-points of its own after it), states logged.
    states = [line.split(",") for line in (out / "log.csv").read_text().splitlines()]
    column = states[0].index("state")
    seen = [row[column] for row in states[1:]]
    assert "precland" in seen and "land_descend" not in seen and seen[-1] == "landed"


@pytest.mark.parametrize("params", [PLND_ON, {}])
def test_land_moves_toward_a_fresh_target_only_with_plnd_enabled_at_boot(
        params: dict[str, float]) -> None:
    vehicle = Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                         position_w=(3.0, -2.0, 1.5), yaw_rad=0.7, airborne=True)
    with MavlinkSimEndpoint(vehicle, "tcpin:127.0.0.1:0",
                            EndpointConfig(params=params)) as endpoint:  # lockstep
        assert endpoint._set_mode("LAND") == 0  # MAV_RESULT_ACCEPTED
        endpoint.precland_target_w = (vehicle.t_s, 3.35, -2.0)  # 0.35 m east of it
        endpoint.advance(0.9)  # the target is still fresh (< 1 s)
        moved_m = endpoint.state().position_w[0] - 3.0
        endpoint.advance(1.5)  # stale now: straight down from here
        after_m = endpoint.state().position_w[0] - 3.0
    if params:
        assert 0.08 < moved_m < 0.36 and after_m < 0.37
    else:
        assert abs(moved_m) < 0.01 and abs(after_m) < 0.01


def test_precland_refused_until_plnd_is_enabled_at_boot(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    endpoint = _endpoint({})
    try:
        assert cli_main(["sim", "--scenario", str(_scenario_file(tmp_path)), "--vehicle",
                         "external", "--connect", endpoint.connect_url, "--guidance",
                         "precland", "--out", str(tmp_path / "run"), "--no-video",
                         "--no-log", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert "PLND_ENABLED=0, PLND_TYPE=0" in err[-1] and "reboot the autopilot" in err[-1]
        assert "Traceback" not in "\n".join(err)
        # perch set them, so a reboot is all that is left; it never commanded the vehicle.
        assert endpoint.params["PLND_ENABLED"] == 1.0 and endpoint.params["PLND_TYPE"] == 1.0
        assert not endpoint.precland_enabled  # read at boot only, as ArduPilot
        assert endpoint.accepted_targets == [] and not endpoint.armed
    finally:
        endpoint.close()


def test_guidance_precland_needs_an_external_vehicle(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    assert cli_main(["sim", "--scenario", "smoke", "--guidance", "precland"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--guidance precland is for --vehicle external" in err


def test_params_read_and_set_over_mavlink(plnd_vehicle: MavlinkSimEndpoint) -> None:
    with MavlinkAutopilot(plnd_vehicle.connect_url,
                          MavlinkConfig(command_timeout_s=0.3, command_retries=2)) as ap:
        assert ap.get_param("PLND_STRICT") == 1.0
        ap.set_param("PLND_RET_MAX", 2)
        assert plnd_vehicle.params["PLND_RET_MAX"] == 2.0
        check_precland_params(ap)  # 1 and 1: nothing to do
        with pytest.raises(AutopilotError, match="no PARAM_VALUE for NO_SUCH_PARAM"):
            ap.get_param("NO_SUCH_PARAM")
        with pytest.raises(ValueError, match="finite"):
            ap.set_param("PLND_LAG", math.nan)
        with pytest.raises(ValueError, match="1 to 16 ASCII"):
            ap.get_param("A_NAME_LONGER_THAN_16")


# ------------------------------------------------------------------ the wrapper alone


class _Controller:
    """Enters land_align at its 3rd step (a Land accepted), else goto."""

    def __init__(self) -> None:
        self.steps = 0
        self.mode = Mode.AUTONOMOUS
        self.state = "goto"

    def step(self, t_s: float, estimate: PoseEstimate | None,
             vehicle: VehicleStatus) -> ControllerOutput:
        self.steps += 1
        self.state = "landed" if vehicle.landed else ("land_align" if self.steps >= 3
                                                      else "goto")
        return ControllerOutput(t_s=t_s, action=Action.SEND_VELOCITY, setpoint=None,
                                mode=self.mode, state=self.state)

    def command(self, cmd: object, t_s: float) -> object:
        return "inner"


def _status(t_s: float, *, landed: bool = False) -> VehicleStatus:
    return VehicleStatus(t_s=t_s, armed=not landed, in_air=not landed, landed=landed,
                         guided=not landed, velocity_s=(0.0, 0.0, 0.0), yaw_rate_rad_s=0.0,
                         altitude_m=1.0, attitude=None)


def _estimate(t_s: float) -> PoseEstimate:
    p = RelativePose(0.1, 0.0, -1.0, 0.0)
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=p, uav_in_pattern=p, method="board",
                        marker_ids=(1,), marker_areas_px=(100.0,), reprojection_error_px=0.1)


def test_wrapper_hands_over_once_then_sends_nothing_until_landed() -> None:
    sent: list[float] = []
    inner = _Controller()
    g = PrecisionLandingGuidance(inner, lambda e: sent.append(e.t_s))
    outs = [g.step(0.1 * k, _estimate(0.1 * k - 0.05), _status(0.1 * k)) for k in range(1, 6)]
    assert [o.action for o in outs] == [Action.SEND_VELOCITY, Action.SEND_VELOCITY,
                                        Action.LAND, Action.NONE, Action.NONE]
    assert [o.state for o in outs][2:] == ["precland"] * 3 and g.state == "precland"
    assert inner.steps == 3  # not stepped while the autopilot lands
    assert len(sent) == 5  # every estimate, at its capture time
    assert not g.command(Land(), 0.6).accepted
    last = g.step(0.6, None, _status(0.6, landed=True))
    assert last.state == "landed" and inner.steps == 4 and g.command(Land(), 0.7) == "inner"


def test_wrapper_says_a_failed_target_once_and_flies_on() -> None:
    def refuse(_e: PoseEstimate) -> None:
        raise AutopilotError("LANDING_TARGET needs the attitude; no ATTITUDE received yet")

    g = PrecisionLandingGuidance(_Controller(), refuse)
    a = g.step(0.1, _estimate(0.05), _status(0.1))
    b = g.step(0.2, _estimate(0.15), _status(0.2))
    assert any("LANDING_TARGET not sent" in e for e in a.events)
    assert not any("LANDING_TARGET" in e for e in b.events) and g.targets_failed == 2
    assert b.action is Action.SEND_VELOCITY
