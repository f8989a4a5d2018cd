"""The high-level controller's states, their groups, and what a unit asks for.

:class:`State` is the value of ``HighLevelController.state``. The two units the
controller delegates to (:mod:`perch.mission.landing`, :mod:`perch.mission.target_loss`)
do not fly the vehicle themselves: each step they return a :class:`Decision`
(what to send, which state to enter and why), which the controller applies
(ArduPilot's split: ``AC_PrecLand_StateMachine`` decides, the flight mode acts on
its status).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from perch.messages import RelativePose, VelocitySetpoint

__all__ = [
    "AIRBORNE",
    "GROUNDED",
    "LANDING",
    "LOST",
    "NEEDS_VEHICLE_DATA",
    "Decision",
    "Fly",
    "State",
]


class State(enum.Enum):
    """The controller's states (``HighLevelController.state`` is the value)."""

    ON_GROUND = "on_ground"
    TAKING_OFF = "taking_off"
    TELEOP = "teleop"
    HOLD = "hold"
    GOTO = "goto"
    LAND_ALIGN = "land_align"
    LAND_DESCEND = "land_descend"
    LAND_FINAL = "land_final"
    LAND_ABORT = "land_abort"
    AUTOPILOT_LAND = "autopilot_land"
    LOST_COAST = "lost_coast"
    LOST_SEARCH = "lost_search"
    FAILSAFE = "failsafe"
    LANDED = "landed"


GROUNDED = frozenset({State.ON_GROUND, State.LANDED, State.TAKING_OFF})
AIRBORNE = frozenset(State) - GROUNDED
LANDING = frozenset({State.LAND_ALIGN, State.LAND_DESCEND, State.LAND_FINAL})
LOST = frozenset({State.LOST_COAST, State.LOST_SEARCH})
#: Airborne states whose set-points rely on the vehicle's own data (velocity, attitude).
NEEDS_VEHICLE_DATA = frozenset({State.HOLD, State.GOTO, State.LAND_ABORT, *LANDING, *LOST})


class Fly(enum.Enum):
    """What a unit asks the controller to send this step."""

    GENERATOR = "generator"  # the set-point generator's speeds of this step
    COAST = "coast"  # the last generator speeds, height held (vz = 0)
    SETPOINT = "setpoint"  # ``Decision.setpoint``, computed by the unit
    HOLD = "hold"  # ``Action.HOLD``: the autopilot's own position hold
    LAND = "land"  # ``Action.LAND``: the autopilot's own landing
    LOSE = "lose"  # the pattern is lost here: start the target-loss policy
    FAILSAFE = "failsafe"  # the target-loss policy gave up: the configured failsafe


@dataclass(frozen=True)
class Decision:
    """One step's request of a unit to the controller, applied in this order:

    ``reset_generator`` (the generator's integrators and target), ``replan``
    (the generator replans its current target from where the UAV is),
    ``generator_target`` (a new set-point for the generator, commanded view:
    the UAV in the pattern frame, m and rad), ``events`` (said in order),
    ``enter`` (the state entered, said with ``why``; checked against
    :data:`perch.mission.guards.ENTRY_GUARDS`, with ``height_m``, ``aligned_s``,
    ``lost_s``, ``pattern_in_view`` and ``backed_up`` as the facts it judges), then ``fly``.
    """

    fly: Fly
    setpoint: VelocitySetpoint | None = None
    enter: State | None = None
    why: str = ""
    generator_target: RelativePose | None = None
    reset_generator: bool = False
    replan: bool = False
    events: tuple[str, ...] = ()
    height_m: float | None = None
    aligned_s: float | None = None
    lost_s: float | None = None
    pattern_in_view: bool | None = None
    backed_up: bool | None = None
