"""The vehicle part of the simulation loop: what flies, and where the camera is.

A :class:`SimVehicle` is what differs between the modes of ``perch sim`` besides the
clock (:mod:`perch.sim.clock`): the adapter the flight loop commands, the physics
step, the pose the camera is rendered from and the truth the run is scored against.

- :class:`BuiltinVehicle`: perch's simulated multirotor in its :class:`~perch.sim.world.World`
  (wind, robot, vehicle), commanded through :class:`~perch.sim.autopilot.SimAutopilot`
  (``perch sim``, the live ground-station mode).
- :class:`LoopbackVehicle`: the same world behind a MAVLink endpoint, perch's MAVLink
  adapter connected to it on loopback (:class:`~perch.sim.loopback.MavlinkLoopback`,
  ``perch sim --autopilot mavlink``).
- :class:`perch.sim.external.ExternalVehicle`: an external vehicle (ArduPilot SITL);
  only the robot is simulated, the camera is rendered from the reported pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from perch.autopilot.base import Autopilot
from perch.camera import CameraModel
from perch.messages import RelativePose, VehicleStatus
from perch.sim.autopilot import SimAutopilot
from perch.sim.multirotor import FlightMode, T_w_b_from_attitude
from perch.sim.pipeline import image_motion_px
from perch.sim.records import Touchdown, VehicleRow
from perch.sim.world import World

if TYPE_CHECKING:
    from perch.sim.loopback import MavlinkLoopback

__all__ = ["BuiltinVehicle", "LoopbackVehicle", "SimVehicle"]


class SimVehicle(Protocol):
    """What the simulation loop needs of the vehicle.

    autopilot : the adapter :class:`~perch.flight.loop.FlightLoop` commands.
    background_commands : take-off and LAND block on this adapter (run them on a worker).
    """

    autopilot: Autopilot
    background_commands: bool

    def now_s(self) -> float:
        """The loop's time now (s): the time of the last physics step."""
        ...

    def start(self) -> None:
        """Before the first control step (over MAVLink: take control of a flying vehicle)."""
        ...

    def step(self, n: int) -> float:
        """Advance to physics step ``n`` (one step after the last); returns its time (s)."""
        ...

    def sync(self) -> None:
        """Take in the telemetry streamed up to now, before the flight code reads the
        adapter (an estimate's attitude, a control step's status)."""
        ...

    def climbed(self, pending: str) -> bool:
        """The take-off climb is over; ``pending`` is the flight loop's background command."""
        ...

    def camera_pose(self, t_s: float) -> tuple[NDArray[np.float64], RelativePose]:
        """``T_w_b`` to render the frame at ``t_s`` from, and the UAV in ``p`` then (the
        truth the frame is scored against)."""
        ...

    def blur_px(self, t_s: float, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                exposure_s: float) -> tuple[float, float]:
        """Image motion (px) over the exposure ending at ``t_s``."""
        ...

    def log_state(self, t_s: float, status: VehicleStatus, *, landing: bool,
                  flown: bool) -> VehicleRow:
        """The vehicle's part of the log row at the control step at ``t_s``
        (``landing``: a Land was accepted; ``flown``: it has been in the air)."""
        ...

    def touchdown(self, landing_yaw_rad: float | None, flown: bool) -> Touchdown | None:
        """Where it touched down (None: it did not land after flying)."""
        ...

    def close(self) -> None:
        """The run is over (close links; idempotent)."""
        ...


class BuiltinVehicle:
    """perch's simulated multirotor in ``world``, commanded through :class:`SimAutopilot`.

    world : wind, robot and vehicle, stepped together at the physics rate.
    camera : the camera model (its mounting, for the motion blur).
    """

    background_commands = False

    def __init__(self, world: World, camera: CameraModel) -> None:
        self.world = world
        self.camera = camera
        self.sim_autopilot = SimAutopilot(world)
        self.autopilot: Autopilot = self.sim_autopilot

    def now_s(self) -> float:
        return self.world.t_s

    def start(self) -> None:
        pass

    def step(self, n: int) -> float:
        self.world.step()
        self.sim_autopilot.poll()
        return self.world.t_s

    def sync(self) -> None:
        pass

    def climbed(self, pending: str) -> bool:
        return self.world.vehicle.mode is FlightMode.GUIDED

    def camera_pose(self, t_s: float) -> tuple[NDArray[np.float64], RelativePose]:
        """The simulated vehicle's true state now."""
        st = self.world.vehicle.state
        return (T_w_b_from_attitude(st.yaw_rad, st.pitch_rad, st.roll_rad, st.position_w),
                self.world.uav_in_pattern())

    def blur_px(self, t_s: float, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                exposure_s: float) -> tuple[float, float]:
        """:func:`image_motion_px`, the pose at the exposure's start extrapolated from the
        vehicle's velocity and angular rates."""
        s = self.world.vehicle.state
        e = exposure_s
        T_w_b_then = T_w_b_from_attitude(
            s.yaw_rad - s.yaw_rate_rad_s * e, s.pitch_rad - s.pitch_rate_rad_s * e,
            s.roll_rad - s.roll_rate_rad_s * e,
            np.asarray(s.position_w) - e * np.asarray(s.velocity_w))
        return image_motion_px(self.camera, self.world.robot, T_w_b, T_w_b_then, T_w_p, e)

    def log_state(self, t_s: float, status: VehicleStatus, *, landing: bool,
                  flown: bool) -> VehicleRow:
        s = self.world.vehicle.state
        return VehicleRow(self.world.uav_in_pattern(), s.mode.value,
                          (*s.position_w, s.yaw_rad, *s.velocity_w, s.roll_rad, s.pitch_rad),
                          self.world.wind.velocity_w)

    def touchdown(self, landing_yaw_rad: float | None, flown: bool) -> Touchdown | None:
        world = self.world
        td = world.vehicle.touchdown
        if not (world.vehicle.landed and td is not None and flown):
            return None
        error = world.touchdown_error_m()
        yaw_error = None
        if landing_yaw_rad is not None:
            value = world.touchdown_yaw_error_rad(landing_yaw_rad)
            yaw_error = None if value is None else float(abs(value))
        return Touchdown(t_s=td.t_s, on_platform=bool(world.landed_on_platform),
                         error_m=None if error is None else float(error),
                         yaw_error_rad=yaw_error,
                         vertical_speed_m_s=float(td.vertical_speed_m_s))

    def close(self) -> None:
        pass


class LoopbackVehicle(BuiltinVehicle):
    """The simulated multirotor behind a MAVLink endpoint that behaves like ArduCopter,
    perch's MAVLink adapter connected to it over UDP on loopback and stepped in lockstep
    (:class:`~perch.sim.loopback.MavlinkLoopback`; the same outcome, not bit for bit).
    Connecting steps the world (its time is then past 0).

    airborne : the scenario starts in the air (perch takes control of the flying vehicle
        before the first control step).
    """

    background_commands = True

    def __init__(self, world: World, camera: CameraModel, airborne: bool) -> None:
        from perch.sim.loopback import MavlinkLoopback

        super().__init__(world, camera)
        self.airborne = airborne
        self.link: MavlinkLoopback = MavlinkLoopback(world)
        self.autopilot = self.link.autopilot

    def start(self) -> None:
        if self.airborne:
            self.link.take_control()  # the vehicle flies in GUIDED: perch takes it over

    def step(self, n: int) -> float:
        self.link.step()
        return self.world.t_s

    def sync(self) -> None:
        self.link.sync()

    def close(self) -> None:
        self.link.close()
