"""Entry guards: for each state, where it may be entered from and the condition to
enter it, in one table (as PX4's ``PrecLand::check_state_conditions``).

:data:`ENTRY_GUARDS` is used by every transition of
:class:`~perch.mission.controller.HighLevelController`: the decisions that are a
state's condition (descend after the dwell, final below the height, search after
the coast) ask :func:`may_enter`, and every entry is checked with
:func:`check_entry`; an entry from a state not listed, or whose condition does
not hold, raises :class:`TransitionError` (a defect of perch, never of the input).
Re-entering the current state (a Hold while holding) is not a transition and only
its condition is checked. The transition list of the controller's docstring and of
``docs/mission.md`` is tested against :func:`edges`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from perch.mission.commands import Mode
from perch.mission.config import Failsafe, LandStrictness, MissionConfig
from perch.mission.states import AIRBORNE, LANDING, LOST, NEEDS_VEHICLE_DATA, State

__all__ = ["ENTRY_GUARDS", "FINAL_ENTRY_TOLERANCE_M", "Entry", "Facts", "TransitionError",
           "check_entry", "edges", "may_enter"]

#: The final phase starts once the estimated height is within this (m) of
#: ``final_gate_height_m`` (the generator's PI approaches its goal asymptotically).
FINAL_ENTRY_TOLERANCE_M = 0.05


class TransitionError(AssertionError):
    """A transition that :data:`ENTRY_GUARDS` does not allow (a defect of perch)."""


@dataclass(frozen=True)
class Facts:
    """What the entry guards judge (None: not known, the guard needing it refuses).

    ``cfg``: the mission config; ``mode``: the operating mode after the change;
    ``pattern_in_view``: a fresh estimate is kept (commands) or was seen this step;
    ``in_air``, ``landed``: as the vehicle reports them; ``takeoff_s``: time since
    the TakeOff (s); ``height_m``: the estimated height above the pattern (m);
    ``aligned_s``: how long the alignment errors stayed under their thresholds (s);
    ``lost_s``: how long the pattern has been lost (s); ``backed_up``: the final
    descent backs up to ``final_gate_height_m`` (an error ahead past ``final_xy_max_m``).
    """

    cfg: MissionConfig
    mode: Mode | None = None
    pattern_in_view: bool | None = None
    in_air: bool | None = None
    landed: bool | None = None
    takeoff_s: float | None = None
    height_m: float | None = None
    aligned_s: float | None = None
    lost_s: float | None = None
    backed_up: bool | None = None


@dataclass(frozen=True)
class Entry:
    """How a state is entered: from ``sources``, when ``guard`` holds (``condition``
    says it in words)."""

    sources: frozenset[State]
    condition: str
    guard: Callable[[Facts], bool]


def _takeoff_failed(f: Facts) -> bool:
    return f.in_air is False and f.takeoff_s is not None \
        and f.takeoff_s > f.cfg.takeoff_timeout_s


def _autonomous(f: Facts) -> bool:
    return f.mode is Mode.AUTONOMOUS


def _autonomous_in_view(f: Facts) -> bool:
    return f.mode is Mode.AUTONOMOUS and f.pattern_in_view is True


def _dwell_done(f: Facts) -> bool:
    return f.aligned_s is not None and f.aligned_s >= f.cfg.land_dwell_s


def _at_final_height(f: Facts) -> bool:
    return f.height_m is not None \
        and f.height_m <= f.cfg.final_gate_height_m + FINAL_ENTRY_TOLERANCE_M


def _coast_done(f: Facts) -> bool:
    return f.lost_s is not None and f.lost_s > f.cfg.coast_s


_RESUMABLE = frozenset({State.GOTO, State.LAND_ALIGN, State.LAND_ABORT})
_COMMANDABLE = frozenset({State.HOLD, State.GOTO, State.FAILSAFE, State.LAND_ABORT, *LOST})

#: For each state: the states it is entered from and the condition to enter it.
ENTRY_GUARDS: dict[State, Entry] = {
    State.ON_GROUND: Entry(
        frozenset({State.TAKING_OFF}),
        "still on the ground takeoff_timeout_s after the TakeOff", _takeoff_failed),
    State.TAKING_OFF: Entry(
        frozenset({State.ON_GROUND, State.LANDED}),
        "a TakeOff accepted on the ground (its height checked by the command)",
        lambda f: True),
    State.TELEOP: Entry(
        (AIRBORNE - {State.TELEOP}) | {State.ON_GROUND, State.TAKING_OFF},
        "teleoperated mode (SetMode, the failsafe, or airborne in that mode)",
        lambda f: f.mode is Mode.TELEOPERATED),
    State.HOLD: Entry(
        (AIRBORNE - {State.HOLD, State.AUTOPILOT_LAND}) | {State.ON_GROUND, State.TAKING_OFF},
        "autonomous mode", _autonomous),
    State.GOTO: Entry(
        (_COMMANDABLE - {State.GOTO}) | {State.LAND_ALIGN, State.LAND_DESCEND},
        "autonomous and the pattern in view", _autonomous_in_view),
    State.LAND_ALIGN: Entry(
        _COMMANDABLE,
        "autonomous and the pattern in view", _autonomous_in_view),
    State.LAND_DESCEND: Entry(
        frozenset({State.LAND_ALIGN, State.LAND_FINAL}),
        "aligned for land_dwell_s, or the final descent backed up",
        lambda f: _dwell_done(f) or f.backed_up is True),
    State.LAND_FINAL: Entry(
        frozenset({State.LAND_DESCEND}),
        "height <= final_gate_height_m + 0.05 m", _at_final_height),
    State.LAND_ABORT: Entry(
        LANDING | LOST,
        "autonomous (a failed attempt, or AbortLanding)", _autonomous),
    State.AUTOPILOT_LAND: Entry(
        NEEDS_VEHICLE_DATA,
        "land_strictness land_anyway (a failed attempt), failsafe land (search gave up, or "
        "vehicle data missing), or final_handoff_xy_m > 0 (the final phase handed over)",
        lambda f: f.cfg.land_strictness is LandStrictness.LAND_ANYWAY
        or f.cfg.failsafe is Failsafe.LAND or f.cfg.final_handoff_xy_m > 0.0),
    State.LOST_COAST: Entry(
        _RESUMABLE,
        "the pattern not in view", lambda f: f.pattern_in_view is False),
    State.LOST_SEARCH: Entry(
        frozenset({State.LOST_COAST}),
        "lost for more than coast_s", _coast_done),
    State.FAILSAFE: Entry(
        NEEDS_VEHICLE_DATA,
        "failsafe hover (search gave up, or vehicle data missing)",
        lambda f: f.cfg.failsafe is Failsafe.HOVER),
    State.LANDED: Entry(
        AIRBORNE,
        "the vehicle reports it landed", lambda f: f.landed is True),
}


def edges() -> frozenset[tuple[State, State]]:
    """Every (from, to) transition of :data:`ENTRY_GUARDS`."""
    return frozenset((src, dst) for dst, entry in ENTRY_GUARDS.items()
                     for src in entry.sources)


def may_enter(state: State, facts: Facts) -> bool:
    """Whether ``state``'s entry condition holds for ``facts``."""
    return ENTRY_GUARDS[state].guard(facts)


def check_entry(source: State, target: State, facts: Facts) -> None:
    """Raise :class:`TransitionError` unless ``source`` -> ``target`` is in the table
    and ``target``'s condition holds (re-entering ``source``: only the condition)."""
    entry = ENTRY_GUARDS[target]
    if target is not source and source not in entry.sources:
        raise TransitionError(f"no transition {source.value} -> {target.value} in "
                              f"ENTRY_GUARDS (enters from "
                              f"{sorted(s.value for s in entry.sources)})")
    if not entry.guard(facts):
        raise TransitionError(f"{source.value} -> {target.value}: the condition "
                              f"'{entry.condition}' does not hold ({facts})")
