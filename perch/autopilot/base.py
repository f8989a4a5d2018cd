"""The :class:`Autopilot` protocol (the vehicle status it reports,
:class:`perch.messages.VehicleStatus`, is a message like the others)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from perch.errors import PerchError
from perch.messages import Attitude, VehicleStatus, VelocitySetpoint

__all__ = ["Autopilot", "AutopilotError"]


class AutopilotError(PerchError, RuntimeError):
    """The autopilot refused a command or the link to it failed."""


@runtime_checkable
class Autopilot(Protocol):
    """A vehicle perch can command (simulated, SITL or real).

    Times are seconds on the autopilot adapter's clock (the simulator's
    clock in simulation; the companion computer's monotonic clock, related to
    the autopilot's boot time, on a real vehicle).
    """

    def time_s(self) -> float:
        """The current time on this adapter's clock."""
        ...

    def status(self) -> VehicleStatus:
        """The latest vehicle status."""
        ...

    def attitude_at(self, t_s: float) -> Attitude | None:
        """Roll and pitch at time ``t_s`` (interpolated from the attitude
        history), or None if ``t_s`` is outside the known history."""
        ...

    def arm_and_takeoff(self, height_m: float) -> None:
        """Arm (in the guided mode) and climb to ``height_m`` above the take-off point."""
        ...

    def send_velocity(self, setpoint: VelocitySetpoint) -> None:
        """Command a speed set-point in the stabilized frame (FLU); it must be
        resent at the control rate (the autopilot stops when they stop)."""
        ...

    def land(self) -> None:
        """Switch to the autopilot's own landing (straight down)."""
        ...

    def hold(self) -> None:
        """Stop and hold position (zero velocity set-point in guided mode)."""
        ...
