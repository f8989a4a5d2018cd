"""The simulated world: ground, ground robot, multirotor and wind in lockstep.

The world is the multirotor's :class:`~perch.sim.multirotor.Surface`: under a
point it reports the robot's platform (its top height, the velocity of that
point of the robot and the robot's yaw rate) when the point lies over the
platform's rectangle, else flat ground at z = 0. One :meth:`World.step` advances
the wind, then the robot, then the vehicle (which so sees the platform where it
now is) by the common physics step ``dt_s``.

Frames: w is ENU (simulator only); p the pattern frame on the platform; s the
UAV's stabilized frame (body origin, level, UAV heading). The ground truth of
the relative pose is given in both views of ``docs/conventions.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from perch.geometry import (
    invert_transform,
    pattern_yaw_from_robot_heading,
    relative_pose_from_transform,
    rotate_planar_inverse,
    transform_from_relative_pose,
    wrap_angle,
)
from perch.messages import RelativePose
from perch.sim.multirotor import (
    FlightMode,
    Multirotor,
    MultirotorConfig,
    SurfaceSample,
    Touchdown,
    check_rate_divides,
)
from perch.sim.robot import Robot
from perch.sim.wind import Wind

__all__ = ["World"]

_GROUND = SurfaceSample(height_m=0.0, name="ground")


class World:
    """Robot, vehicle and wind stepped together at the vehicle's physics rate.

    robot, wind : built with ``dt_s`` equal to ``vehicle_config.dt_s`` (checked).
    vehicle_rng : generator of the vehicle's attitude-report noise and bias.
    vehicle_position_w : initial body origin in w; default: over the pattern
        origin, standing on the platform (z is set by the surface unless airborne).
    vehicle_yaw_rad : initial heading in w; default: the robot's heading.
    airborne : start hovering in GUIDED at ``vehicle_position_w`` instead of landed.
    """

    def __init__(self, vehicle_config: MultirotorConfig, robot: Robot, wind: Wind,
                 vehicle_rng: np.random.Generator,
                 vehicle_position_w: tuple[float, float, float] | None = None,
                 vehicle_yaw_rad: float | None = None, airborne: bool = False) -> None:
        dt = vehicle_config.dt_s
        for name, other in (("robot", robot.dt_s), ("wind", wind.dt_s)):
            if abs(other - dt) > 1e-12:
                raise ValueError(f"{name} dt_s = {other!r} differs from the vehicle's physics "
                                 f"step {dt!r} (physics_rate_hz = "
                                 f"{vehicle_config.physics_rate_hz})")
        if abs(robot.t_s - wind.t_s) > 1e-9:
            raise ValueError(f"robot t_s = {robot.t_s!r} and wind t_s = {wind.t_s!r} differ")
        self.dt_s = dt
        self.robot = robot
        self.wind = wind
        if vehicle_position_w is None:
            vehicle_position_w = robot.pattern_origin_w()
        if vehicle_yaw_rad is None:
            vehicle_yaw_rad = robot.heading_rad
        self.vehicle = Multirotor(vehicle_config, vehicle_rng, surface=self,
                                  position_w=vehicle_position_w, yaw_rad=vehicle_yaw_rad,
                                  airborne=airborne, t_s=robot.t_s)
        #: The other robots of a fleet (:mod:`perch.sim.fleet`): their platforms are
        #: surfaces too (``"other platform"``: touching down there is not landing on the
        #: own robot, and the vehicle is not carried).
        self.other_robots: tuple[Robot, ...] = ()
        self._touchdown_in_pattern: RelativePose | None = None
        self._seen_touchdown: Touchdown | None = self.vehicle.touchdown
        # A vehicle landed on the platform is held rigidly at (x, y, yaw) in p.
        self._attached: tuple[float, float, float] | None = None
        if self.vehicle.landed and self._over_platform():
            self._attach()

    # ------------------------------------------------------------------ Surface

    def surface_at(self, x_m: float, y_m: float) -> SurfaceSample:
        """The platform under (x, y) of w if there is one (the own robot's first, then
        :attr:`other_robots`'), else the ground (z = 0)."""
        robot = self.robot
        if robot.platform_contains(x_m, y_m):
            vx, vy = robot.point_velocity_w(x_m, y_m)
            return SurfaceSample(height_m=robot.config.platform_height_m, vx_m_s=vx, vy_m_s=vy,
                                 wz_rad_s=robot.yaw_rate_rad_s, name="platform")
        for other in self.other_robots:
            if other.platform_contains(x_m, y_m):
                vx, vy = other.point_velocity_w(x_m, y_m)
                return SurfaceSample(height_m=other.config.platform_height_m, vx_m_s=vx,
                                     vy_m_s=vy, wz_rad_s=other.yaw_rate_rad_s,
                                     name="other platform")
        return _GROUND

    # ------------------------------------------------------------------ stepping

    def steps_per(self, rate_hz: float, name: str = "rate_hz") -> int:
        """Physics steps per period of a loop at ``rate_hz`` (which must divide the
        physics rate; :func:`~perch.sim.multirotor.check_rate_divides`)."""
        return check_rate_divides(self.vehicle.config.physics_rate_hz, rate_hz, name)

    def step(self) -> None:
        """Advance the wind, the robot and the vehicle by one physics step."""
        wind_w = self.wind.step()
        self.robot.step()
        vehicle = self.vehicle
        vehicle.step(wind_w)
        touchdown = vehicle.touchdown
        if touchdown is not self._seen_touchdown:
            self._seen_touchdown = touchdown
            self._touchdown_in_pattern = None if touchdown is None else self.uav_in_pattern()
            if touchdown is not None and touchdown.surface == "platform":
                self._attach()
        if not vehicle.landed:
            self._attached = None
        elif self._attached is not None:
            self._carry()

    def _over_platform(self) -> bool:
        x, y, _ = self.vehicle.position_w
        return self.robot.platform_contains(x, y)

    def _attach(self) -> None:
        rel = self.uav_in_pattern()
        self._attached = (rel.x_m, rel.y_m, rel.yaw_rad)

    def _carry(self) -> None:
        """Move the landed vehicle with the platform, exactly (rigid attachment)."""
        assert self._attached is not None
        xp, yp, yaw_p = self._attached
        robot = self.robot
        ox, oy, oz = robot.pattern_origin_w()
        psi = pattern_yaw_from_robot_heading(robot.heading_rad)  # yaw of p in w
        c, s = math.cos(psi), math.sin(psi)
        x, y = ox + c * xp - s * yp, oy + s * xp + c * yp
        vx, vy = robot.point_velocity_w(x, y)
        self.vehicle.carry((x, y, oz + self.vehicle.config.gear_height_m), psi + yaw_p,
                           (vx, vy, 0.0), robot.yaw_rate_rad_s)

    def advance(self, duration_s: float) -> None:
        """Step for ``duration_s``, a whole number of physics steps."""
        steps = duration_s / self.dt_s
        n = round(steps)
        if n < 0 or abs(steps - n) > 1e-6:
            raise ValueError(f"duration_s = {duration_s!r} is not a whole number of "
                             f"physics steps of {self.dt_s!r} s")
        for _ in range(n):
            self.step()

    # ------------------------------------------------------------------ ground truth

    @property
    def t_s(self) -> float:
        return self.vehicle.t_s

    def T_w_s(self) -> NDArray[np.float64]:
        """Pose of the UAV's stabilized frame s in w (level, UAV heading), 4x4."""
        x, y, z = self.vehicle.position_w
        return transform_from_relative_pose(RelativePose(x, y, z, self.vehicle.yaw_rad))

    def uav_in_pattern(self) -> RelativePose:
        """True ``T_p_s`` (commanded view): the UAV in the pattern frame, z = height
        of the body origin above the pattern. Both frames are level, so this is a planar
        transform, written with plain floats (it is computed for every log row)."""
        ox, oy, oz = self.robot.pattern_origin_w()
        yaw_p = pattern_yaw_from_robot_heading(self.robot.heading_rad)
        x, y, z = self.vehicle.position_w
        return RelativePose(*rotate_planar_inverse(x - ox, y - oy, yaw_p), z - oz,
                            float(wrap_angle(self.vehicle.yaw_rad - yaw_p)))

    def pattern_in_stabilized(self) -> RelativePose:
        """True ``T_s_p`` (measured view): the pattern in s, z < 0 above it."""
        return relative_pose_from_transform(invert_transform(self.T_w_s()) @ self.robot.T_w_p())

    @property
    def touchdown_in_pattern(self) -> RelativePose | None:
        """``T_p_s`` at the moment of the last touchdown (None before one, or after a
        new take-off); its horizontal norm is the touchdown error from the pattern centre."""
        if self.vehicle.mode is not FlightMode.LANDED:
            return None
        return self._touchdown_in_pattern

    @property
    def landed_on_platform(self) -> bool:
        td = self.vehicle.touchdown
        return self.vehicle.landed and td is not None and td.surface == "platform"

    def touchdown_error_m(self) -> float | None:
        """Horizontal distance of the touchdown point from the pattern origin (m)."""
        rel = self.touchdown_in_pattern
        return None if rel is None else math.hypot(rel.x_m, rel.y_m)

    def touchdown_yaw_error_rad(self, commanded_yaw_rad: float) -> float | None:
        """Touchdown yaw in p minus the commanded landing yaw, wrapped (rad)."""
        rel = self.touchdown_in_pattern
        return None if rel is None else float(wrap_angle(rel.yaw_rad - commanded_yaw_rad))
