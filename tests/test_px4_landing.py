"""Landing on PX4 (issue 17): PX4's land detector reports the touchdown only while the
velocity set-point points down (``MulticopterLandDetector``: ground contact needs a
commanded descent >= 1.1 ``LNDMC_Z_VEL_MAX``), so perch's final phase on PX4 never holds
its height (``MissionConfig.final_min_descent_m_s``, set by
:func:`perch.autopilot.mavlink.px4_mission_config`) and waits long enough for PX4's
hysteresis (``final_timeout_s``). The default (0: off) keeps every other run unchanged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_mission import _descending, _final, _gust, fly

from perch.autopilot.mavlink import (
    PX4_FINAL_MIN_DESCENT_M_S,
    PX4_FINAL_TIMEOUT_S,
    px4_mission_config,
)
from perch.mission import Action
from perch.mission.config import MissionConfig, MissionConfigError

#: PX4's default LNDMC_Z_VEL_MAX (m/s); its ground contact needs a descent >= 1.1 x this.
LNDMC_Z_VEL_MAX = 0.25


def test_px4_mission_config_keeps_the_final_descent_above_px4s_threshold() -> None:
    cfg = px4_mission_config(MissionConfig())
    assert cfg.final_min_descent_m_s == PX4_FINAL_MIN_DESCENT_M_S > 1.1 * LNDMC_Z_VEL_MAX
    assert cfg.final_timeout_s == PX4_FINAL_TIMEOUT_S > MissionConfig().final_timeout_s
    assert MissionConfig().final_min_descent_m_s == 0.0  # off unless flying PX4
    slow = px4_mission_config(MissionConfig(final_descent_speed_m_s=0.3))
    assert slow.final_min_descent_m_s == 0.3  # never above the final descent speed
    user = px4_mission_config(MissionConfig(final_timeout_s=10.0))
    assert user.final_timeout_s == 10.0  # a longer user value is kept


def test_final_phase_with_a_minimum_descent_keeps_descending_while_off_centre() -> None:
    ctrl, plant, _ = _final(MissionConfig(final_min_descent_m_s=PX4_FINAL_MIN_DESCENT_M_S))
    log = _gust(ctrl, plant, (0.4, 0.0), 0.3)  # a late gust: 12 cm off
    final = [o.setpoint for o in log.outputs if o.state == "land_final"]
    assert final and all(sp is not None and sp.vz_m_s <= -PX4_FINAL_MIN_DESCENT_M_S
                         for sp in final)  # the default holds height here (test_mission)
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"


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


@pytest.mark.parametrize("value", [-0.1, 0.6, float("nan")])
def test_final_min_descent_out_of_range_is_refused_with_its_name(value: float) -> None:
    with pytest.raises(MissionConfigError, match="final_min_descent_m_s"):
        MissionConfig(final_min_descent_m_s=value)
