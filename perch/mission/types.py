"""What the high-level controller outputs each control step."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from perch.messages import VelocitySetpoint
from perch.mission.commands import Mode

__all__ = ["Action", "ControllerOutput"]


class Action(enum.Enum):
    """What the autopilot adapter must do this step."""

    NONE = "none"  # nothing to send (on the ground, idle)
    SEND_VELOCITY = "send_velocity"  # send ``setpoint`` (stabilized frame, FLU)
    TAKEOFF = "takeoff"  # arm and climb to ``takeoff_height_m`` (sent once)
    LAND = "land"  # hand over to the autopilot's own landing (sent once)
    HOLD = "hold"  # stop and hold (zero velocity)


@dataclass(frozen=True)
class ControllerOutput:
    """One control step's decision.

    state : the state machine's state name (see perch.mission.controller).
    events : human-readable messages produced this step (mode changes, refusals,
        target lost/regained, landing accepted/aborted), for logs and the ground station.
    """

    t_s: float
    action: Action
    setpoint: VelocitySetpoint | None
    mode: Mode
    state: str
    takeoff_height_m: float | None = None
    events: tuple[str, ...] = ()
