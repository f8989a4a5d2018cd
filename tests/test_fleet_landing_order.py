"""The landing order at run time, and what a UAV does when another fails (issue 16)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from perch.fleet import LandingCoordinator, LandingPhase
from perch.mission.commands import Land
from perch.sim.fleet import _landing_phase, _Member, _update_landing, run_fleet
from perch.sim.fleet_scenario import fleet_from_dict
from perch.sim.scenario import ScenarioError

P = LandingPhase


def test_a_uav_waits_only_for_a_higher_priority_uav_still_to_land_near_it():
    c = LandingCoordinator(("uav-1", "uav-2", "uav-3"))
    near = [(0.0, 0.0), (1.5, 0.0), (0.0, 1.0)]  # all within 2 m of uav-1
    c.set_phase(0, P.TO_LAND)
    c.set_phase(1, P.LANDING)
    assert c.may_land(0, near) == (True, "")  # the highest priority never waits
    assert c.waits_for(1, near) == (0,)
    assert c.waits_for(2, near) == (0, 1)
    ok, why = c.may_land(2, near)
    assert not ok and why == ("uav-1 (to land), uav-2 (landing): higher priority, landing "
                              "point within 2 m (landing order)")
    assert c.waits_for(2, [(0.0, 0.0), (1.5, 0.0), (0.0, 2.0)]) == ()  # 2 m: not within
    assert c.waits_for(1, [(0.0, 0.0), (6.0, 0.0), (0.0, 1.0)]) == ()  # far apart
    c.set_phase(0, P.LANDED)
    assert c.waits_for(2, near) == (1,)
    c.set_phase(1, P.FAILED, "touched down on the ground")
    assert c.may_land(2, near) == (True, "")  # the order skips a failed UAV
    assert c.describe_release((0, 1)) == "uav-1 landed, uav-2 failed (touched down on the ground)"
    assert not c.set_phase(1, P.LANDING)  # failed stays failed
    assert c.phases[1] is P.FAILED


def test_a_uav_that_is_not_to_land_holds_nobody():
    c = LandingCoordinator(("uav-1", "uav-2"))
    assert c.phases == [P.NOT_LANDING, P.NOT_LANDING]
    assert c.may_land(1, [(0.0, 0.0), (0.5, 0.0)]) == (True, "")
    with pytest.raises(ValueError, match="distinct"):
        LandingCoordinator(("uav-1", "uav-1"))


def _fake_member(name: str, *, state: str = "hold", landed: bool = False,
                 surface: str = "platform", land_t: float | None = None,
                 pending_land: bool = False) -> _Member:
    events: list[tuple[str, str]] = []
    entries = [SimpleNamespace(command=Land())] if pending_land else []
    loop = SimpleNamespace(
        timeline=SimpleNamespace(flown=True, land_command_t=land_t, next_entry=0,
                                 scenario=SimpleNamespace(timeline=entries)),
        world=SimpleNamespace(vehicle=SimpleNamespace(
            landed=landed, touchdown=SimpleNamespace(surface=surface) if landed else None)),
        controller=SimpleNamespace(state=state),
        event=lambda source, text: events.append((source, text)), events=events)
    return _Member(name, loop)  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs, phase, reason", [
    ({"pending_land": True}, P.TO_LAND, ""),
    ({"land_t": 3.0}, P.LANDING, ""),
    ({}, P.NOT_LANDING, ""),
    ({"landed": True}, P.LANDED, ""),
    ({"landed": True, "surface": "ground"}, P.FAILED, "touched down on the ground"),
    ({"landed": True, "surface": "other platform"}, P.FAILED,
     "touched down on the other platform"),
    ({"state": "failsafe", "land_t": 3.0}, P.FAILED,
     "its target-loss policy gave up (failsafe: hovering)"),
    ({"state": "teleop", "land_t": 3.0}, P.FAILED,
     "control handed back to the operator (failsafe)"),
    ({"state": "teleop"}, P.NOT_LANDING, ""),  # flown by hand before any Land
    # The centred hand-off of the final metres (or the failsafe's autopilot landing):
    # still landing until the touchdown says where.
    ({"state": "autopilot_land", "land_t": 3.0}, P.LANDING, ""),
])
def test_what_counts_as_landed_landing_and_failed(kwargs, phase, reason):
    assert _landing_phase(_fake_member("uav-1", **kwargs), ended=False) == (phase, reason)


def test_a_run_that_ends_before_its_landing_is_a_failure():
    member = _fake_member("uav-1", land_t=3.0)
    assert _landing_phase(member, ended=True) == (P.FAILED, "its run ended before it landed")
    assert _landing_phase(_fake_member("uav-1"), ended=True) == (P.NOT_LANDING, "")


def test_when_a_uav_fails_the_others_are_told_and_keep_their_layers():
    members = [_fake_member("uav-1", state="failsafe", land_t=2.0),
               _fake_member("uav-2", pending_land=True), _fake_member("uav-3")]
    c = LandingCoordinator(("uav-1", "uav-2", "uav-3"))
    for k in range(3):
        _update_landing(c, members, k)
    assert c.phases == [P.FAILED, P.TO_LAND, P.NOT_LANDING]
    said = ("fleet", "uav-1 failed (its target-loss policy gave up (failsafe: hovering)): "
                     "keeping my layer; the landing order no longer waits for it")
    assert members[1].loop.events == [said] and members[2].loop.events == [said]  # type: ignore[attr-defined]
    assert members[0].loop.events == []  # type: ignore[attr-defined]
    _update_landing(c, members, 0)  # said once
    assert len(members[1].loop.events) == 1  # type: ignore[attr-defined]


def _near_pair(retry_s: float = 0.5) -> dict:
    """uav-1 hovers at 0.45 m and lands at once (touchdown at ~3.6 s); uav-2, 1.2 m
    aside at 1.6 m, asks to land at once too: its robot is within 2 m of uav-1's, so it
    must wait."""
    def timeline(land: dict) -> list[dict]:
        return [{"at_s": 0.0, "command": {"type": "set_mode", "mode": "autonomous"}},
                {"at_s": 0.1, "command": "land", **land}]
    return {"name": "near", "duration_s": 4.0, "goal": "none",
            "mission": {"marker_max_height_m": 8.0, "marker_min_height_m": 0.45,
                        "final_gate_height_m": 0.7},
            "fleet": [
                {"name": "uav-1", "pattern": "fleet-1.yaml", "robot": {"x_m": 0.0},
                 "vehicle": {"airborne": True, "height_m": 0.45},
                 "timeline": timeline({"retry_s": 0.2})},  # resent until it has a pose
                {"name": "uav-2", "pattern": "fleet-2.yaml", "robot": {"x_m": 1.2},
                 "vehicle": {"airborne": True, "height_m": 1.6},
                 "timeline": timeline({"retry_s": retry_s})}]}


def test_a_land_with_retry_s_zero_is_refused_for_a_uav_that_may_be_held():
    data = _near_pair(retry_s=0.0)
    with pytest.raises(ScenarioError, match=r"fleet\[1\] \(uav-2\): timeline\[1\]: a Land "
                                            r"with retry_s 0 is dropped"):
        fleet_from_dict(data, "near.yaml")
    data["fleet"][0]["timeline"][1]["retry_s"] = 0.0  # the highest priority is never held
    data["fleet"][1]["timeline"][1]["retry_s"] = 1.0
    fleet_from_dict(data, "near.yaml")


@pytest.mark.slow
def test_the_lower_priority_uav_holds_its_land_until_the_other_has_landed():
    result = run_fleet(fleet_from_dict(_near_pair(), "near.yaml"), 0)
    first, second = result.results["uav-1"], result.results["uav-2"]
    touchdown = result.touchdown_t_s["uav-1"]
    assert touchdown is not None and first.metrics.to_dict()["landed_on_platform"]
    texts = [(e.t_s, e.source, e.text) for e in second.events]
    held = [t for t, source, text in texts if source == "fleet" and text == (
        "holds its Land: uav-1 (to land): higher priority, landing point within 2 m "
        "(landing order)")]
    released = [t for t, source, text in texts
                if source == "fleet" and text == "Land released: uav-1 landed"]
    accepted = [t for t, source, text in texts
                if source == "controller" and text == "accepted Land"]
    assert held and held[0] < 0.2  # asked at 0.1 s, held at once
    assert released and accepted and released[0] == accepted[0]
    assert touchdown <= accepted[0] <= touchdown + 0.6  # resent every 0.5 s
    assert not any(source == "fleet" and "holds" in text
                   for _, source, text in ((e.t_s, e.source, e.text) for e in first.events))
