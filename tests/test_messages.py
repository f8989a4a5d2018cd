"""The plain messages between pipeline stages: validation and sign conventions."""

from __future__ import annotations

import dataclasses
import math

import pytest

from perch.messages import Attitude, PoseEstimate, RelativePose, VelocitySetpoint


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["t_s", "roll_rad", "pitch_rad"])
def test_attitude_refuses_non_finite_naming_the_field(field, bad):
    values = {"t_s": 0.0, "roll_rad": 0.1, "pitch_rad": 0.2, field: bad}
    with pytest.raises(ValueError, match=f"Attitude.{field}"):
        Attitude(**values)


def test_attitude_from_autopilot_flips_pitch_only():
    attitude = Attitude.from_autopilot(t_s=2.0, roll_rad=0.1, pitch_rad=0.2)
    assert attitude == Attitude(t_s=2.0, roll_rad=0.1, pitch_rad=-0.2)
    with pytest.raises(ValueError, match="pitch_rad"):
        Attitude.from_autopilot(t_s=2.0, roll_rad=0.1, pitch_rad=math.nan)


def test_attitude_level_and_frozen():
    level = Attitude.level(t_s=3.0)
    assert (level.t_s, level.roll_rad, level.pitch_rad) == (3.0, 0.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        level.roll_rad = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("field", ["x_m", "y_m", "z_m", "yaw_rad"])
def test_relative_pose_refuses_non_finite(field):
    values = {"x_m": 0.0, "y_m": 0.0, "z_m": 1.0, "yaw_rad": 0.0, field: math.nan}
    with pytest.raises(ValueError, match=f"RelativePose.{field}"):
        RelativePose(**values)


def test_relative_pose_as_dict_uses_the_json_keys():
    pose = RelativePose(x_m=0.1, y_m=-0.2, z_m=3.0, yaw_rad=0.5)
    assert pose.as_dict() == {"x": 0.1, "y": -0.2, "z": 3.0, "yaw": 0.5}


@pytest.mark.parametrize("field", ["t_s", "vx_m_s", "vy_m_s", "vz_m_s", "wz_rad_s"])
def test_velocity_setpoint_refuses_non_finite(field):
    values = {"t_s": 0.0, "vx_m_s": 0.0, "vy_m_s": 0.0, "vz_m_s": 0.0, "wz_rad_s": 0.0,
              field: math.inf}
    with pytest.raises(ValueError, match=f"VelocitySetpoint.{field}"):
        VelocitySetpoint(**values)


def test_velocity_setpoint_zero():
    zero = VelocitySetpoint.zero(t_s=4.0)
    assert (zero.t_s, zero.vx_m_s, zero.vy_m_s, zero.vz_m_s, zero.wz_rad_s) == (
        4.0, 0.0, 0.0, 0.0, 0.0)


def test_pose_estimate_defaults():
    pose = RelativePose(0.0, 0.0, -2.0, 0.0)
    estimate = PoseEstimate(t_s=1.0, pattern_in_stabilized=pose,
                            uav_in_pattern=RelativePose(0.0, 0.0, 2.0, 0.0), method="paper",
                            marker_ids=(946,), marker_areas_px=(1000.0,),
                            reprojection_error_px=0.2)
    assert estimate.rejected_ids == ()
    assert estimate.per_marker == ()
