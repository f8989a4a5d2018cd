"""The :class:`Autopilot` protocol and the vehicle status it reports."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from perch.messages import Attitude, VelocitySetpoint

__all__ = ["STATUS_FIELDS", "Autopilot", "AutopilotError", "VehicleStatus"]


class AutopilotError(RuntimeError):
    """The autopilot refused a command or the link to it failed."""


@dataclass(frozen=True)
class VehicleStatus:
    """What the autopilot reports about the vehicle, at time ``t_s``.

    armed, in_air, landed : flight state (landed = on a surface, motors idle or off).
    guided : the autopilot is in the mode that accepts perch's set-points
        (ArduPilot GUIDED, PX4 OFFBOARD); False when a pilot took over.
    velocity_s : (vx_m_s, vy_m_s, vz_m_s) velocity in the stabilized frame (FLU),
        as the autopilot estimates it; None if unknown.
    yaw_rate_rad_s : yaw rate, positive counter-clockwise seen from above.
    altitude_m : height above the take-off point (the autopilot's own estimate,
        not the height above the robot), None if unknown.
    attitude : the latest roll/pitch (FLU, see :class:`perch.messages.Attitude`).
    ages_s : how old each field's data is, by field name (``"armed"``, ``"in_air"``,
        ``"landed"``, ``"guided"``, ``"velocity_s"``, ``"yaw_rate_rad_s"``,
        ``"altitude_m"``, ``"attitude"``): seconds since the message it comes from
        arrived (``math.inf`` for a field never received). A field older than the
        adapter's limit is reported as missing (None) and its age kept here, so
        "missing" and "stale" can be told apart (``docs/mavlink.md``, Freshness).
        Empty (the default) when the source does not say: then every field is as
        current as ``t_s``. Read it with :meth:`age_s`.
    """

    t_s: float
    armed: bool
    in_air: bool
    landed: bool
    guided: bool
    velocity_s: tuple[float, float, float] | None
    yaw_rate_rad_s: float | None
    altitude_m: float | None
    attitude: Attitude | None
    ages_s: dict[str, float] = field(default_factory=dict, hash=False)

    def age_s(self, name: str) -> float:
        """The age (s) of field ``name``'s data; 0.0 when the source gave no ages."""
        if name not in STATUS_FIELDS:
            raise ValueError(f"VehicleStatus has no field {name!r}; fields with an age: "
                             f"{', '.join(STATUS_FIELDS)}")
        return self.ages_s.get(name, 0.0)


#: The :class:`VehicleStatus` fields that carry an age in ``VehicleStatus.ages_s``.
STATUS_FIELDS: tuple[str, ...] = ("armed", "in_air", "landed", "guided", "velocity_s",
                                  "yaw_rate_rad_s", "altitude_m", "attitude")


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
