"""Poses in the simulator's world frame ``w``, with plain floats (they run every step).

The same transforms as :meth:`perch.sim.multirotor.Multirotor.T_w_b`,
:meth:`perch.sim.robot.Robot.T_w_p` and :meth:`perch.sim.world.World.uav_in_pattern`,
which build them through SciPy; these are the fast forms the simulation loop uses
(``tests/test_sim.py`` checks that both agree). Frames and conventions:
``docs/conventions.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from perch.geometry import pattern_yaw_from_robot_heading, rotate_planar_inverse, wrap_angle
from perch.messages import RelativePose
from perch.sim.robot import Robot
from perch.sim.world import World

__all__ = ["T_w_b_from_attitude", "T_w_p_from_robot", "uav_in_pattern_from_world"]


def uav_in_pattern_from_world(world: World) -> RelativePose:
    """True ``T_p_s`` (the UAV in the pattern frame) from the world poses (both level: a
    planar transform), as :meth:`World.uav_in_pattern` but with plain floats."""
    ox, oy, oz = world.robot.pattern_origin_w()
    yaw_p = pattern_yaw_from_robot_heading(world.robot.heading_rad)
    x, y, z = world.vehicle.position_w
    return RelativePose(*rotate_planar_inverse(x - ox, y - oy, yaw_p), z - oz,
                        float(wrap_angle(world.vehicle.yaw_rad - yaw_p)))


def T_w_b_from_attitude(yaw_rad: float, pitch_rad: float, roll_rad: float,
                        position_w: tuple[float, float, float] | NDArray[np.float64]
                        ) -> NDArray[np.float64]:
    """Body pose in w: ``Rz(yaw) Ry(pitch) Rx(roll)`` (``Attitude`` convention), 4x4,
    translation ``position_w`` (x, y, z; m), as :meth:`Multirotor.T_w_b`."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, position_w[0]],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, position_w[1]],
        [-sp, cp * sr, cp * cr, position_w[2]],
        [0.0, 0.0, 0.0, 1.0]])


def T_w_p_from_robot(robot: Robot) -> NDArray[np.float64]:
    """Pattern pose in w (4x4, as :meth:`Robot.T_w_p`)."""
    yaw = pattern_yaw_from_robot_heading(robot.heading_rad)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = robot.pattern_origin_w()
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])
