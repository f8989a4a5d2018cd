"""Commands a ground station (or a scenario) sends to the high-level controller.

All poses are in the pattern frame as users type them: the UAV's stabilized
frame in the pattern frame, ``(x, y, height z, yaw)``, metres and radians.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from perch.checks import is_finite_number
from perch.messages import RelativePose
from perch.mission.config import MissionConfig

__all__ = [
    "MAX_SCHEDULED_COMMANDS",
    "AbortLanding",
    "Command",
    "CommandResult",
    "GoTo",
    "Hold",
    "Land",
    "Mode",
    "SetMode",
    "TakeOff",
    "Teleop",
    "limit_reason",
    "setpoint_limit_reason",
]

#: Most entries of a scheduled mission (a scenario's timeline, ``perch fly
#: --commands``): an hour with a command every 0.36 s. A real mission has tens.
MAX_SCHEDULED_COMMANDS = 10_000


class Mode(enum.Enum):
    """The two operating modes of the paper's figure 4."""

    TELEOPERATED = "teleoperated"
    AUTONOMOUS = "autonomous"


@dataclass(frozen=True)
class SetMode:
    mode: Mode


@dataclass(frozen=True)
class TakeOff:
    """Arm and climb to ``height_m`` above the take-off point."""

    height_m: float


@dataclass(frozen=True)
class GoTo:
    """Reach and then hold a relative pose set-point (follow: the same command)."""

    setpoint: RelativePose


@dataclass(frozen=True)
class Land:
    """Land on the platform (carried out once aligned, see the landing config)."""


@dataclass(frozen=True)
class Hold:
    """Stop where the UAV is (relative to the pattern if it is seen)."""


@dataclass(frozen=True)
class AbortLanding:
    """Abort a landing: climb back to the safe height above the robot."""


@dataclass(frozen=True)
class Teleop:
    """Speed set-point from the operator, stabilized frame (FLU), teleoperated mode only.

    vx_m_s forward, vy_m_s left, vz_m_s up, wz_rad_s counter-clockwise.
    """

    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    wz_rad_s: float


Command = SetMode | TakeOff | GoTo | Land | Hold | AbortLanding | Teleop


@dataclass(frozen=True)
class CommandResult:
    """Whether a command was accepted; ``reason`` says why not (or what it did)."""

    accepted: bool
    reason: str = ""


def limit_reason(command: Command, config: MissionConfig) -> str | None:
    """Why the high-level controller would refuse ``command`` by its limits, or None.

    The checks of :class:`perch.mission.controller.HighLevelController` that do
    not depend on the flight's state, so a scenario or commands file is refused
    at load instead of in flight: a TakeOff's height within ``[min_height_m,
    max_height_m]``; a GoTo's finite set-point with ``|x|, |y| <= max_xy_m`` and
    its height within ``[min_height_m, marker_max_height_m]``. Teleop speeds are
    clipped in flight, not refused; the other commands have no parameters.
    """
    cfg = config
    if isinstance(command, TakeOff):
        h = command.height_m
        if not is_finite_number(h):
            return f"height_m must be a finite number, got {h!r}"
        if not cfg.min_height_m <= h <= cfg.max_height_m:
            return (f"height_m {h!r} outside [{cfg.min_height_m}, {cfg.max_height_m}] m "
                    f"(min_height_m, max_height_m)")
        return None
    if isinstance(command, GoTo):
        return setpoint_limit_reason(command.setpoint, cfg)
    return None


def setpoint_limit_reason(sp: RelativePose, config: MissionConfig) -> str | None:
    """Why a GoTo set-point is outside the mission's limits, or None: finite, with
    ``|x|, |y| <= max_xy_m`` and its height within ``[min_height_m,
    marker_max_height_m]`` (the controller's own check, and :func:`limit_reason`'s)."""
    cfg = config
    values = {"x_m": sp.x_m, "y_m": sp.y_m, "z_m": sp.z_m, "yaw_rad": sp.yaw_rad}
    for key, value in values.items():
        if not is_finite_number(value):
            return f"setpoint.{key} must be a finite number, got {value!r}"
    for key in ("x_m", "y_m"):
        if abs(values[key]) > cfg.max_xy_m:
            return f"|setpoint.{key}| {values[key]!r} > max_xy_m {cfg.max_xy_m} m"
    if not cfg.min_height_m <= sp.z_m <= cfg.marker_max_height_m:
        return (f"setpoint.z_m {sp.z_m!r} outside [{cfg.min_height_m}, "
                f"{cfg.marker_max_height_m}] m (min_height_m, marker_max_height_m: "
                f"the markers are not seen higher)")
    return None
