"""The high-level controller: modes, commands, landing, target loss, limits.

- :mod:`perch.mission.commands`: what a ground station sends (:data:`Command`, :class:`Mode`).
- :mod:`perch.mission.types`: what the controller outputs each step (:class:`ControllerOutput`).
- :mod:`perch.mission.config`: :class:`MissionConfig`, every threshold, validated, from a file.
- :mod:`perch.mission.controller`: :class:`HighLevelController`, the state machine.
- :mod:`perch.mission.landing`: the landing sequence (align, descend, final, abort, retry).
- :mod:`perch.mission.target_loss`: the target-loss policy (coast, search, failsafe).
- :mod:`perch.mission.guards`: the entry guards, one table for every state.
- :mod:`perch.mission.states`: :class:`State` and the units' :class:`Decision`.
- :mod:`perch.mission.prediction`: where the robot is while it is not seen.

States, transitions and the comparison with ArduPilot and PX4 precision landing:
``docs/mission.md``.

Importing this package is cheap (no NumPy/SciPy): :class:`HighLevelController`
and :class:`State` are loaded from :mod:`perch.mission.controller` on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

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
from perch.mission.types import Action, ControllerOutput

if TYPE_CHECKING:
    from perch.mission.controller import HighLevelController, State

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


def __getattr__(name: str) -> Any:
    if name in ("HighLevelController", "State"):
        from perch.mission import controller

        return getattr(controller, name)
    raise AttributeError(f"module 'perch.mission' has no attribute {name!r}")
