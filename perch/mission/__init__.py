"""The high-level controller: modes, commands, landing, target loss, limits.

- :mod:`perch.mission.commands`: what a ground station sends (:data:`Command`, :class:`Mode`).
- :mod:`perch.mission.types`: what the controller outputs each step (:class:`ControllerOutput`).
- :mod:`perch.mission.config`: :class:`MissionConfig`, every threshold, validated, from a file.
- :mod:`perch.mission.controller`: :class:`HighLevelController`, the state machine.

States, transitions and the comparison with ArduPilot and PX4 precision landing:
``docs/mission.md``.
"""

from perch.mission.commands import (
    AbortLanding,
    Command,
    CommandResult,
    GoTo,
    Hold,
    Land,
    Mode,
    SetMode,
    TakeOff,
    Teleop,
)
from perch.mission.config import (
    Failsafe,
    LandStrictness,
    MissionConfig,
    MissionConfigError,
    load_mission_config,
)
from perch.mission.controller import HighLevelController, State
from perch.mission.types import Action, ControllerOutput

__all__ = [
    "AbortLanding",
    "Action",
    "Command",
    "CommandResult",
    "ControllerOutput",
    "Failsafe",
    "GoTo",
    "HighLevelController",
    "Hold",
    "Land",
    "LandStrictness",
    "MissionConfig",
    "MissionConfigError",
    "Mode",
    "SetMode",
    "State",
    "TakeOff",
    "Teleop",
    "load_mission_config",
]
