"""Landing on PX4 (issue 17): PX4's land detector reports the touchdown only while the
velocity set-point points down and the thrust is low (``MulticopterLandDetector``), which
perch's final phase (height held while off-centre, horizontal corrections on the ground)
never gave it on SIH. On PX4 (:func:`perch.autopilot.mavlink.px4_mission_config`) perch
hands the centred final phase, or its timeout, to the autopilot's own landing
(``MissionConfig.final_handoff_xy_m``). The default (0: off) keeps every other run
unchanged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import test_mission
from test_mission import Log, Plant, _descending, fly

from perch.autopilot.mavlink import (
    PX4_FINAL_COMMIT_HEIGHT_M,
    PX4_FINAL_HANDOFF_XY_M,
    PX4_FINAL_TIMEOUT_S,
    PX4_LAND_GAINS,
    px4_mission_config,
)
from perch.messages import VehicleStatus
from perch.mission import Action, HighLevelController
from perch.mission.config import MissionConfig, MissionConfigError


def test_px4_mission_config_hands_the_touchdown_to_px4() -> None:
    cfg = px4_mission_config(MissionConfig())
    assert cfg.final_handoff_xy_m == PX4_FINAL_HANDOFF_XY_M < MissionConfig().final_xy_max_m
    assert cfg.final_timeout_s == PX4_FINAL_TIMEOUT_S > MissionConfig().final_timeout_s
    assert MissionConfig().final_handoff_xy_m == 0.0  # off unless flying PX4
    user = px4_mission_config(MissionConfig(final_timeout_s=10.0, final_handoff_xy_m=0.05))
    assert (user.final_timeout_s, user.final_handoff_xy_m) == (10.0, 0.05)  # kept


def test_px4_lands_with_the_gains_flown_on_sih_unless_the_config_sets_others() -> None:
    # the damped, stiffer defaults were never flown on PX4; PX4's drifting velocity
    # estimate would bias the damping term
    cfg = px4_mission_config(MissionConfig())
    assert (cfg.land_kp_xy_per_s, cfg.land_ki_xy_per_s2, cfg.land_kd_xy) == PX4_LAND_GAINS
    assert PX4_LAND_GAINS[2] == 0.0 < MissionConfig().land_kd_xy
    user = px4_mission_config(MissionConfig(land_kd_xy=0.1))
    assert (user.land_kp_xy_per_s, user.land_ki_xy_per_s2, user.land_kd_xy) == (
        MissionConfig().land_kp_xy_per_s, MissionConfig().land_ki_xy_per_s2, 0.1)  # kept


def test_px4_hands_the_centred_final_phase_to_the_autopilots_landing() -> None:
    ctrl, plant, log = _descending(px4_mission_config(MissionConfig()))
    log = fly(ctrl, plant, 15.0, until="landed", log=log)
    assert ctrl.state == "landed"
    assert "autopilot_land" in log.states and "land_abort" not in log.states
    assert any("the autopilot lands the rest" in e for e in log.events)
    assert [o.action for o in log.outputs].count(Action.LAND) == 1


def test_px4_final_phase_timeout_hands_over_instead_of_climbing_away() -> None:
    # never centred to 1 um: the hand-off comes at final_timeout_s (PX4 had not said landed)
    cfg = replace(px4_mission_config(MissionConfig()), final_handoff_xy_m=1e-6)
    ctrl, plant, log = _descending(cfg)
    plant.detect_touchdown = False  # the vehicle does not report landed by itself
    plant.drift_w = np.array([0.0, 0.3])  # a steady push: never centred to 1 um
    log = fly(ctrl, plant, 20.0, until="autopilot_land", log=log)
    assert ctrl.state == "autopilot_land" and "land_abort" not in log.states
    assert any("no touchdown reported within final_timeout_s" in e for e in log.events)


@pytest.mark.parametrize("value", [-0.1, 0.09, float("nan")])
def test_final_handoff_out_of_range_is_refused_with_its_name(value: float) -> None:
    with pytest.raises(MissionConfigError, match="final_handoff_xy_m"):
        MissionConfig(final_handoff_xy_m=value)


class _GroundedPlant(Plant):
    """PX4 on SIH: on the ground its velocity estimate still drifts (0.1 m/s here) and
    its vertical speed reads 0 (``on_ground_velocity_s``)."""

    on_ground_velocity_s: tuple[float, float, float] = (0.1, 0.0, 0.0)

    def status(self) -> VehicleStatus:
        st = super().status()
        if self.uav_w[2] <= 1e-9:
            st = replace(st, velocity_s=self.on_ground_velocity_s)
        return st


def _vz_on_the_ground(ctrl: HighLevelController, plant: Plant, log: Log,
                      state: str | None = None) -> list[float]:
    """Fly 8 s with the pattern unseen below 0.30 m: the vertical set-points sent while the
    UAV stands on the platform (those of ``state`` only, if given)."""
    on_ground: list[float] = []
    for _ in range(160):
        plant.occluded = plant.uav_in_pattern().z_m < 0.30
        n = len(log.outputs)
        log = fly(ctrl, plant, 0.05, log=log)
        if plant.uav_w[2] <= 1e-9:
            on_ground += [o.setpoint.vz_m_s for o in log.outputs[n:]
                          if o.setpoint is not None and state in (None, o.state)]
    return on_ground


def test_px4_final_phase_keeps_descending_blind_on_the_platform(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # SIH: the pattern leaves the view at ~0.3 m of vision's height and vision reads the
    # gear on the platform 0.12 m higher than it is, so the blind height stays above the
    # default final_commit_height_m (0.25 m); with the drifting velocity estimate the
    # predicted offset grew and perch held its height (0 m/s) on the ground, where PX4's
    # land detector never fired. On PX4 the final phase commits below 0.32 m.
    assert px4_mission_config(MissionConfig()).final_commit_height_m == \
        PX4_FINAL_COMMIT_HEIGHT_M
    assert px4_mission_config(MissionConfig(marker_min_height_m=0.3)
                              ).final_commit_height_m == 0.3
    monkeypatch.setattr(test_mission, "Plant", _GroundedPlant)
    before = replace(px4_mission_config(MissionConfig()), final_commit_height_m=0.25)
    for config, held in ((before, True), (px4_mission_config(MissionConfig()), False)):
        ctrl, plant, log = _descending(replace(config, final_handoff_xy_m=1e-6))
        plant.detect_touchdown = False  # PX4 reports landed only after a commanded descent
        plant.pattern_w[2] = -0.27  # vision: 0.27 m high with the gear on the platform
        on_ground = _vz_on_the_ground(ctrl, plant, log)
        assert len(on_ground) > 20
        assert (min(abs(v) for v in on_ground) < 0.05) is held
        if not held:
            assert all(v == pytest.approx(-0.5) for v in on_ground)


@pytest.mark.parametrize("value", [1, "yes", None])
def test_final_commit_latch_not_a_bool_is_refused_with_its_name(value: object) -> None:
    with pytest.raises(MissionConfigError, match="final_commit_latch must be true or false"):
        MissionConfig(final_commit_latch=value)  # type: ignore[arg-type]


class _RisingPlant(_GroundedPlant):
    """PX4 on SIH standing on the platform: its velocity estimate drifts sideways
    (0.1 m/s) and its estimated height rises (0.2 m/s: run 57 rose 0.13 m)."""

    on_ground_velocity_s = (0.1, 0.0, 0.2)


def test_px4_final_phase_stays_committed_when_the_height_read_rises(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Run 57: committed below 0.32 m, then PX4's estimated height rose on the platform,
    # the blind height went back above the commit height and the final phase held 0 m/s
    # on the ground (PX4's land detector needs a commanded descent). Latched: it stays.
    monkeypatch.setattr(test_mission, "Plant", _RisingPlant)
    assert px4_mission_config(MissionConfig()).final_commit_latch is True
    assert MissionConfig().final_commit_latch is False  # off unless flying PX4
    px4 = replace(px4_mission_config(MissionConfig()), final_handoff_xy_m=1e-6)
    for config, held in ((replace(px4, final_commit_latch=False), True), (px4, False)):
        ctrl, plant, log = _descending(config)
        plant.detect_touchdown = False  # PX4 reports landed only after a commanded descent
        on_ground = _vz_on_the_ground(ctrl, plant, log, state="land_final")
        assert len(on_ground) > 20
        assert (min(abs(v) for v in on_ground) < 0.05) is held
        if not held:
            assert all(v == pytest.approx(-0.5) for v in on_ground)
