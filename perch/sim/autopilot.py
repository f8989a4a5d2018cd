"""The :class:`~perch.autopilot.base.Autopilot` of the built-in simulator.

:class:`SimAutopilot` wraps a :class:`perch.sim.world.World` and talks to its
:class:`~perch.sim.multirotor.Multirotor` the way the MAVLink adapter talks to
ArduCopter in GUIDED mode: velocity and yaw-rate set-points in the stabilized
frame ``s`` (FLU), a take-off to a height, LAND, and a status stream. Flight
code given a ``SimAutopilot`` cannot tell it from a real vehicle: nothing it
returns is in the world frame ``w``.

Attitude as the companion computer receives it: the multirotor samples its
roll and pitch at ``attitude_rate_hz``, with a constant bias and white noise,
and each sample arrives ``attitude_latency_s`` after it was taken (parameters
of :class:`~perch.sim.multirotor.MultirotorConfig`). :meth:`SimAutopilot.poll`
(called by the simulator after every physics step) appends the samples that
have arrived to a history of ``history_s`` seconds; :meth:`attitude_at`
interpolates it linearly and returns None outside it, exactly as an estimator
on a real vehicle finds the attitude at an image's capture time.

Times are seconds on the simulator's clock (``World.t_s``).
"""

from __future__ import annotations

import math

from perch.autopilot.base import AutopilotError
from perch.checks import is_finite_number, positive
from perch.geometry import AttitudeHistory
from perch.messages import STATUS_FIELDS, Attitude, VehicleStatus, VelocitySetpoint
from perch.sim.multirotor import FlightMode
from perch.sim.world import World

__all__ = ["SimAutopilot"]


class SimAutopilot:
    """An autopilot in GUIDED mode over the simulated multirotor of ``world``.

    world : the simulated world; this adapter commands ``world.vehicle`` and
        never steps the world (the simulator does, then calls :meth:`poll`).
    history_s : how much attitude history :meth:`attitude_at` keeps (s, > 0);
        it must cover the estimator's processing delay.

    Errors follow the protocol: a command the vehicle refuses raises
    :class:`~perch.autopilot.base.AutopilotError` saying why.
    """

    def __init__(self, world: World, history_s: float = 2.0) -> None:
        self._world = world
        self._vehicle = world.vehicle
        self._history = AttitudeHistory(positive("SimAutopilot.history_s", history_s))
        self._sent = 0
        self.poll()

    # ------------------------------------------------------------------ clock and sensing

    def time_s(self) -> float:
        """The simulator's time now (s)."""
        return self._world.t_s

    def poll(self) -> None:
        """Take in the attitude sample that has arrived by now, if it is new, and
        drop samples older than ``history_s``. Call after every physics step."""
        self._history.append(self._vehicle.reported_attitude())

    def attitude_at(self, t_s: float) -> Attitude | None:
        """Roll and pitch (FLU, :class:`~perch.messages.Attitude`) at ``t_s``, linear
        between the reported samples around it; None outside the arrived history
        (too old, or newer than the latest sample that has arrived)."""
        return self._history.at(t_s)

    def latest_attitude(self) -> Attitude | None:
        """The newest attitude sample that has arrived (its ``t_s`` is its sample time)."""
        return self._history.latest

    def status(self) -> VehicleStatus:
        """Flight state, velocity in ``s``, yaw rate, height above the take-off point
        and the latest attitude report, as the autopilot would stream them."""
        vehicle = self._vehicle
        state = vehicle.state
        mode = state.mode
        latest = self.latest_attitude()
        ages = dict.fromkeys(STATUS_FIELDS, 0.0)  # the simulator's truth is always current
        ages["attitude"] = math.inf if latest is None else max(state.t_s - latest.t_s, 0.0)
        return VehicleStatus(
            t_s=state.t_s,
            armed=state.armed,
            in_air=not state.landed,
            landed=state.landed,
            guided=mode is not FlightMode.LAND,
            velocity_s=state.velocity_s,
            yaw_rate_rad_s=state.yaw_rate_rad_s,
            altitude_m=vehicle.height_above_home_m,
            attitude=latest,
            ages_s=ages,
        )

    def counters(self) -> dict[str, int]:
        """Messages dropped by reason, as :meth:`perch.autopilot.mavlink.MavlinkAutopilot.counters`
        reports them; the simulated autopilot receives no messages: empty."""
        return {}

    @property
    def flight_mode(self) -> FlightMode:
        """The simulated autopilot's own mode (for logs; flight code uses :meth:`status`)."""
        return self._vehicle.mode

    @property
    def setpoints_sent(self) -> int:
        """How many velocity set-points the vehicle has accepted."""
        return self._sent

    # ------------------------------------------------------------------ commands

    def arm_and_takeoff(self, height_m: float) -> None:
        """Arm and climb to ``height_m`` above the take-off point (GUIDED take-off)."""
        if not (is_finite_number(height_m) and height_m > 0):
            raise AutopilotError(f"take-off height_m must be a finite number > 0, "
                                 f"got {height_m!r}")
        if not self._vehicle.takeoff(float(height_m)):
            raise AutopilotError(f"take-off refused: the vehicle is {self._vehicle.mode.value}, "
                                 f"not landed")

    def send_velocity(self, setpoint: VelocitySetpoint) -> None:
        """A velocity + yaw-rate set-point in ``s`` (FLU); it holds until the next one or
        the guided timeout. Refused in LAND or on the ground."""
        if not isinstance(setpoint, VelocitySetpoint):
            raise AutopilotError(f"send_velocity needs a VelocitySetpoint, "
                                 f"got {type(setpoint).__name__}")
        if not self._vehicle.command_velocity(setpoint):
            raise AutopilotError(f"velocity set-point refused: the vehicle is "
                                 f"{self._vehicle.mode.value}")
        self._sent += 1

    def land(self) -> None:
        """Switch to LAND (hold the horizontal position, descend, disarm on touchdown).
        Already landed: nothing to do."""
        self._vehicle.land()

    def hold(self) -> None:
        """Stop and hold: a zero velocity set-point in GUIDED. On the ground or in
        LAND there is nothing to hold, and nothing is sent."""
        if self._vehicle.mode in (FlightMode.GUIDED, FlightMode.TAKEOFF):
            self._vehicle.command_velocity(VelocitySetpoint.zero(self._world.t_s))
