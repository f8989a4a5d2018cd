"""What ArduCopter SITL showed that perch's endpoint did not do, now played by it, so
the fast tests cover it (docs/mavlink.md, "perch's SITL tests": differences found).

SITL's SYS_STATUS pre-arm bit (judged in the boot mode, STABILIZE) comes up at ~23 s,
but LOCAL_POSITION_NED only once the EKF has an origin (~42 s), and until then arming
in GUIDED is refused with "PreArm: Need Position Estimate".
"""

from __future__ import annotations

import numpy as np
import pytest

from perch.autopilot.mavlink import CommandRefused, MavlinkAutopilot, MavlinkConfig
from perch.sim.external import ExternalConfig, wait_until_armable
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import Multirotor, MultirotorConfig


def _vehicle() -> Multirotor:
    return Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                      position_w=(0.0, 0.0, 0.0), yaw_rad=0.0, airborne=False)


def test_the_pre_arm_bit_comes_before_the_position_and_perch_waits_for_both() -> None:
    config = EndpointConfig(prearm_ready_after_s=1.0, position_ready_after_s=3.0)
    with MavlinkSimEndpoint(_vehicle(), "tcpin:127.0.0.1:0", config) as ep:
        ep.start(speedup=4.0)
        said: list[str] = []
        with MavlinkAutopilot(ep.connect_url, MavlinkConfig(clock="vehicle")) as ap:
            wait_until_armable(ap, ExternalConfig(progress_every_s=0.2), said.append)
            assert ep.t_s >= 3.0 and ap.local_pose() is not None
    text = "\n".join(said)
    assert "pre-arm checks failing" in text
    # The pre-arm bit healthy, the position still missing: perch says so and waits.
    assert any("no local position yet" in s and "pre-arm" not in s for s in said), text


def test_arming_in_guided_needs_a_position_estimate() -> None:
    config = EndpointConfig(position_ready_after_s=1e6)
    with MavlinkSimEndpoint(_vehicle(), "udpin:127.0.0.1:0", config) as ep:
        ep.start(speedup=4.0)
        with MavlinkAutopilot(ep.connect_url, MavlinkConfig(arm_timeout_s=0.5)) as ap:
            assert ap.local_pose() is None
            with pytest.raises(CommandRefused, match="Need Position Estimate"):
                ap.arm_and_takeoff(2.0)
