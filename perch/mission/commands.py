"""Commands a ground station (or a scenario) sends to the high-level controller.

All poses are in the pattern frame as users type them: the UAV's stabilized
frame in the pattern frame, ``(x, y, height z, yaw)``, metres and radians.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from perch.messages import RelativePose

__all__ = [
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
]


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
