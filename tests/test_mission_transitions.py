"""The documented transition lists (the controller's docstring, docs/mission.md) are
the entry-guard table's edges, no more and no less; the guards judge what they say."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_mission import DT, P_A, P_F, Plant, airborne

import perch.mission.controller as controller_module
from perch.mission import (
    AbortLanding,
    Failsafe,
    GoTo,
    HighLevelController,
    Hold,
    Land,
    LandStrictness,
    MissionConfig,
    Mode,
    SetMode,
)
from perch.mission.guards import (
    ENTRY_GUARDS,
    Facts,
    TransitionError,
    check_entry,
    edges,
    may_enter,
)
from perch.mission.landing import Aborting, Aligning, Descending, Final
from perch.mission.states import AIRBORNE, State

DOCS = Path(__file__).resolve().parents[1] / "docs" / "mission.md"

#: Words of the documented lists that stand for several states.
_ALIASES: dict[str, frozenset[State]] = {
    "any airborne": AIRBORNE,
    "land_*": frozenset({State.LAND_ALIGN, State.LAND_DESCEND, State.LAND_FINAL,
                         State.LAND_ABORT}),
    "lost_*": frozenset({State.LOST_COAST, State.LOST_SEARCH}),
    "the state it left": frozenset({State.GOTO, State.LAND_ALIGN, State.LAND_ABORT}),
}
_FAILED = "failed attempt"  # a pseudo-state: its sources' edges go to its targets


def _states(text: str) -> frozenset[State]:
    """The states a side of a documented edge names: ``a/b``, ``a | b``, aliases."""
    out: set[State] = set()
    for part in re.split(r"\s*[/|]\s*", text.strip()):
        if part in _ALIASES:
            out |= _ALIASES[part]
        else:
            out.add(State(part))  # raises on a name that is not a state
    return frozenset(out)


def _documented_lines(text: str) -> list[str]:
    """The transition list: after 'States and transitions', the lines indented by
    exactly 4 spaces up to the next blank line, each with its continuation lines
    (indented further) joined."""
    lines: list[str] = []
    for raw in text.split("States and transitions", 1)[1].splitlines():
        if re.match(r"    \S", raw):
            lines.append(raw.strip())
        elif lines and raw.startswith("     "):
            lines[-1] += " " + raw.strip()
        elif lines:
            break
    return lines


def parse_transitions(text: str) -> frozenset[tuple[State, State]]:
    """(from, to) pairs of a documented list ``source --condition--> target (note)``."""
    into_failed: set[State] = set()
    out_of_failed: set[State] = set()
    pairs: set[tuple[State, State]] = set()
    for line in _documented_lines(text):
        source, rest = re.split(r"\s*-{2,}", line, maxsplit=1)
        target = rest.rsplit(">", 1)[-1]  # the arrow is the last ">"
        target = re.sub(r"\(.*?\)", "", target).strip()
        source = re.sub(r",.*$", "", source.strip())  # "failed attempt, strictness ..."
        if target == _FAILED:
            into_failed |= _states(source)
        elif source == _FAILED:
            out_of_failed |= _states(target)
        else:
            pairs |= {(s, t) for s in _states(source) for t in _states(target)}
    pairs |= {(s, t) for s in into_failed for t in out_of_failed}
    return frozenset((s, t) for s, t in pairs if s is not t)  # re-entries are no transitions


def _diff(documented: frozenset[tuple[State, State]]) -> str:
    table = edges()
    only_doc = sorted(f"{s.value} -> {t.value}" for s, t in documented - table)
    only_table = sorted(f"{s.value} -> {t.value}" for s, t in table - documented)
    return f"documented only: {only_doc}; in ENTRY_GUARDS only: {only_table}"


@pytest.mark.parametrize("where", ["docstring", "docs/mission.md"])
def test_documented_transitions_are_the_entry_guard_table(where: str) -> None:
    text = controller_module.__doc__ if where == "docstring" else DOCS.read_text("utf-8")
    assert text is not None
    documented = parse_transitions(text)
    assert documented == edges(), _diff(documented)


def test_a_documented_list_missing_or_adding_an_edge_differs_from_the_table() -> None:
    text = controller_module.__doc__
    assert text is not None
    line = next(x for x in text.splitlines() if x.startswith("    landed       --TakeOff"))
    missing = parse_transitions(text.replace(line + "\n", ""))
    assert edges() - missing == {(State.LANDED, State.TAKING_OFF)}
    extra = parse_transitions(text.replace("    lost_coast   --coast_s elapsed",
                                           "    failsafe/lost_coast --coast_s elapsed", 1))
    assert extra - edges() == {(State.FAILSAFE, State.LOST_SEARCH)}


def test_every_state_has_an_entry_and_every_state_is_reachable() -> None:
    assert set(ENTRY_GUARDS) == set(State)
    reached = {State.ON_GROUND}
    for _ in State:
        reached |= {t for s, t in edges() if s in reached}
    assert reached == set(State)


CFG = MissionConfig()


@pytest.mark.parametrize(("state", "holds", "fails"), [
    (State.GOTO, Facts(CFG, mode=Mode.AUTONOMOUS, pattern_in_view=True),
     Facts(CFG, mode=Mode.AUTONOMOUS, pattern_in_view=False)),
    (State.LAND_ALIGN, Facts(CFG, mode=Mode.AUTONOMOUS, pattern_in_view=True),
     Facts(CFG, mode=Mode.TELEOPERATED, pattern_in_view=True)),
    (State.LAND_DESCEND, Facts(CFG, aligned_s=CFG.land_dwell_s),
     Facts(CFG, aligned_s=CFG.land_dwell_s - 0.01)),
    (State.LAND_FINAL, Facts(CFG, height_m=CFG.final_gate_height_m + 0.05),
     Facts(CFG, height_m=CFG.final_gate_height_m + 0.06)),
    (State.LOST_COAST, Facts(CFG, pattern_in_view=False), Facts(CFG, pattern_in_view=True)),
    (State.LOST_SEARCH, Facts(CFG, lost_s=CFG.coast_s + 0.01), Facts(CFG, lost_s=CFG.coast_s)),
    (State.LANDED, Facts(CFG, landed=True), Facts(CFG, landed=False)),
    (State.ON_GROUND, Facts(CFG, in_air=False, takeoff_s=CFG.takeoff_timeout_s + 0.1),
     Facts(CFG, in_air=True, takeoff_s=CFG.takeoff_timeout_s + 0.1)),
    (State.TELEOP, Facts(CFG, mode=Mode.TELEOPERATED), Facts(CFG, mode=Mode.AUTONOMOUS)),
    (State.HOLD, Facts(CFG, mode=Mode.AUTONOMOUS), Facts(CFG, mode=Mode.TELEOPERATED)),
    (State.FAILSAFE, Facts(CFG), Facts(MissionConfig(failsafe=Failsafe.TELEOPERATED))),
    (State.AUTOPILOT_LAND, Facts(MissionConfig(land_strictness=LandStrictness.LAND_ANYWAY)),
     Facts(CFG)),
])
def test_entry_guards_judge_their_condition(state: State, holds: Facts, fails: Facts) -> None:
    assert may_enter(state, holds)
    assert not may_enter(state, fails)
    assert not may_enter(state, Facts(CFG)) or state in (State.FAILSAFE, State.TAKING_OFF)


def test_a_transition_not_in_the_table_or_against_its_guard_raises() -> None:
    with pytest.raises(TransitionError, match="no transition on_ground -> land_final"):
        check_entry(State.ON_GROUND, State.LAND_FINAL, Facts(CFG, height_m=0.3))
    with pytest.raises(TransitionError, match="aligned for land_dwell_s"):
        check_entry(State.LAND_ALIGN, State.LAND_DESCEND, Facts(CFG, aligned_s=0.1))
    check_entry(State.LAND_ALIGN, State.LAND_DESCEND, Facts(CFG, aligned_s=CFG.land_dwell_s))
    check_entry(State.HOLD, State.HOLD, Facts(CFG, mode=Mode.AUTONOMOUS))  # a re-entry



def test_a_real_flight_controller_says_a_refused_transition_and_never_raises() -> None:
    """perch fly builds its controller with strict_transitions=False: a transition the
    table refuses (a perch defect) is said as one and taken, so it cannot end a flight;
    the default (tests, the simulator) raises."""
    for strict in (True, False):
        ctrl = HighLevelController(CFG, strict_transitions=strict)
        if strict:
            with pytest.raises(TransitionError):
                ctrl._enter(State.LAND_FINAL, "forced by the test")
            continue
        ctrl._enter(State.LAND_FINAL, "forced by the test")
        assert ctrl.state == State.LAND_FINAL.value
        said = [e for e in ctrl._events if "perch defect" in e]
        assert said and "on_ground -> land_final" in said[0], said

# -- in closed loop: every transition taken is in the table, each phase has its data -------

_PHASE_OF = {"land_align": Aligning, "land_descend": Descending, "land_final": Final,
             "land_abort": Aborting}
_COMMANDS = [Land(), AbortLanding(), Hold(), GoTo(P_A), GoTo(P_F),
             SetMode(Mode.TELEOPERATED), SetMode(Mode.AUTONOMOUS)]
_AIRBORNE: tuple[HighLevelController, Plant] | None = None


def _airborne_copy() -> tuple[HighLevelController, Plant]:
    global _AIRBORNE
    if _AIRBORNE is None:
        _AIRBORNE = airborne()
    return copy.deepcopy(_AIRBORNE)


def _check_phases(states: list[str], phases: list[object]) -> None:
    for state, phase in zip(states, phases, strict=True):
        if state in _PHASE_OF:
            assert isinstance(phase, _PHASE_OF[state]), (state, phase)
        elif not state.startswith("lost_"):
            assert phase is None, (state, phase)


@settings(derandomize=True, deadline=None, max_examples=8)
@given(plan=st.lists(st.tuples(st.integers(0, 60), st.sampled_from(_COMMANDS),
                               st.booleans()), min_size=1, max_size=5))
def test_random_commands_and_occlusions_only_take_table_transitions(
        plan: list[tuple[int, object, bool]]) -> None:
    ctrl, plant = _airborne_copy()
    previous = ctrl.state
    states: list[str] = []
    phases: list[object] = []
    for steps, cmd, occluded in plan:
        plant.occluded = occluded
        ctrl.command(cmd, plant.t_s)  # refused or not: both are fine here
        for _ in range(steps):
            plant.advance(DT)
            out = ctrl.step(plant.t_s, plant.estimate(), plant.status())  # raises if not
            plant.apply(out)
            states.append(out.state)
            phases.append(ctrl.landing_phase)
    for state in states:
        if state != previous:
            assert (State(previous), State(state)) in edges() or any(
                (State(previous), s) in edges() and (s, State(state)) in edges()
                for s in State), (previous, state)  # two transitions in one step
            previous = state
    _check_phases(states, phases)


def test_each_landing_state_holds_only_its_own_data() -> None:
    ctrl, plant = _airborne_copy()
    assert ctrl.command(Land(), plant.t_s).accepted
    states: list[str] = []
    phases: list[object] = []
    while ctrl.state != "landed" and len(states) < 500:
        plant.advance(DT)
        out = ctrl.step(plant.t_s, plant.estimate(), plant.status())
        plant.apply(out)
        states.append(out.state)
        phases.append(ctrl.landing_phase)
    assert {"land_align", "land_descend", "land_final", "landed"} <= set(states)
    _check_phases(states, phases)
    aligning = [p for s, p in zip(states, phases, strict=True) if s == "land_align"]
    assert isinstance(aligning[-1], Aligning) and len(aligning[-1].samples) > 1
    final = next(p for s, p in zip(states, phases, strict=True) if s == "land_final")
    assert isinstance(final, Final) and final.t0_s > 0.0
