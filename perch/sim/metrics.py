"""The metrics of a simulated run, typed (``metrics.json``; ``docs/simulator.md``).

:class:`SimMetrics` is what :func:`perch.sim.runner.run_scenario` returns in
``SimResult.metrics``: a frozen dataclass, read like the plain mapping it used to be
(``m["touchdown_error_m"]``, ``m.get(...)``, ``dict(m)``), written to JSON by
:meth:`SimMetrics.to_dict`. Its goal verdict (:attr:`SimMetrics.goal_met`,
:attr:`SimMetrics.goal_reason`) is derived from its own fields by
:func:`evaluate_goal`, so a copy with other touchdown values
(:meth:`SimMetrics.replace`, as the external-vehicle mode makes) is judged by them.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.sim.scenario import Goal, GoalKind

__all__ = ["SimMetrics", "evaluate_goal", "landing_attempts", "longest_gap_s"]

#: A controller event that starts a landing attempt: entering ``land_align`` from any
#: state but a target-loss one (from those, the pattern was regained in the same attempt).
_ATTEMPT_START = re.compile(r"^(\w+) -> land_align\b")
_LOSS_STATES = frozenset({"lost_coast", "lost_search"})


def longest_gap_s(times_s: NDArray[np.float64], start_s: float, end_s: float) -> float:
    """The longest interval (s) within ``[start_s, end_s]`` holding none of ``times_s``
    (the window's ends count as bounds: no time at all gives ``end_s - start_s``)."""
    inside = np.sort(times_s[(times_s >= start_s) & (times_s <= end_s)])
    points = np.concatenate([[start_s], inside, [end_s]])
    return float(np.max(np.diff(points)))


def landing_attempts(events: Iterable[tuple[str, str]]) -> int:
    """Landing attempts started, from the controller's events ``(source, text)``: each
    Land command and each retry enters ``land_align`` (a return to it after a target
    loss does not count)."""
    n = 0
    for source, text in events:
        found = _ATTEMPT_START.match(text) if source == "controller" else None
        if found is not None and found.group(1) not in _LOSS_STATES:
            n += 1
    return n


def evaluate_goal(goal: Goal, *, landed: bool, landed_on_platform: bool,
                  touchdown_error_m: float | None, follow_max_error_m: float | None,
                  end_condition_held: bool | None, duration_s: float) -> tuple[bool, str]:
    """(met, reason): whether a run with these outcomes met ``goal``, in words.

    LAND: landed on the platform; FOLLOW: followed, the follow error within the goal's
    bound; NONE: nothing more. With every goal, an end condition that did not hold by
    ``duration_s`` (``end_condition_held`` False; None: the scenario has none) fails it.
    """
    end_missed = end_condition_held is False
    end_text = f"the scenario's end condition did not hold by duration_s = {duration_s:g} s"
    if goal.kind is GoalKind.LAND:
        if not landed:
            return False, "did not land" + (f" ({end_text})" if end_missed else "")
        where = "" if touchdown_error_m is None else f" ({_distance(touchdown_error_m)} " \
                                                      f"from the centre)"
        if not landed_on_platform:
            return False, f"landed off the platform{where}"
        if end_missed:
            return False, f"landed on the platform{where}, but {end_text}"
        return True, f"landed on the platform{where}"
    if goal.kind is GoalKind.FOLLOW:
        bound = goal.follow_max_error_m
        if follow_max_error_m is None:
            return False, "never followed the moving robot (no follow error to judge)"
        if follow_max_error_m > bound:
            return False, (f"follow error reached {follow_max_error_m:.3f} m, over the "
                           f"goal's {bound:g} m")
        if end_missed:
            return False, f"followed within {bound:g} m, but {end_text}"
        return True, f"followed the robot within {bound:g} m (max {follow_max_error_m:.3f} m)"
    if end_missed:
        return False, end_text
    return True, "the run ended as the scenario says" if end_condition_held \
        else "the run completed (the scenario sets no goal)"


def _distance(m: float) -> str:
    return f"{100 * m:.1f} cm" if m < 0.1 else f"{m:.2f} m"


@dataclass(frozen=True)
class SimMetrics(Mapping[str, Any]):
    """The metrics of one run (SI units; None where a metric does not apply).

    Keys and meanings: ``docs/simulator.md``. The detection metrics come in two
    windows: ``detection_fraction``/``longest_loss_s`` from reaching 1 m above the
    pattern up to the Land command, ``landing_detection_fraction``/
    ``landing_longest_loss_s`` from the Land command to touchdown (or the end of the
    run), the last blind moments before touchdown included. ``extra`` holds keys of a
    particular mode (the external vehicle's), written after the others.
    """

    scenario: str
    seed: int
    landed: bool
    landed_on_platform: bool
    touchdown_error_m: float | None
    touchdown_yaw_error_rad: float | None
    touchdown_vertical_speed_m_s: float | None
    follow_rms_error_m: float | None
    follow_max_error_m: float | None
    detection_fraction: float | None
    longest_loss_s: float | None
    time_to_land_s: float | None
    estimate_rms_error_m: float | None
    estimator_frames: int
    estimator_rate_hz: float | None
    estimate_latency_mean_s: float | None
    sim_time_s: float
    wall_time_s: float
    setup_time_s: float
    realtime_factor: float | None
    landing_detection_fraction: float | None
    landing_longest_loss_s: float | None
    robot_speed_at_touchdown_m_s: float | None
    landing_attempts: int
    #: None: the scenario has no end condition.
    end_condition_held: bool | None
    #: The goal judged (written as ``goal``, its kind) and the scenario's duration_s.
    goal_spec: Goal = field(metadata={"json": False})
    duration_s: float = field(metadata={"json": False})
    extra: Mapping[str, Any] = field(default_factory=dict, metadata={"json": False})

    @property
    def goal(self) -> str:
        """The goal's kind (``land``, ``follow``, ``none``)."""
        return self.goal_spec.kind.value

    @property
    def verdict(self) -> tuple[bool, str]:
        """(goal met, why) (:func:`evaluate_goal` on these metrics)."""
        return evaluate_goal(self.goal_spec, landed=self.landed,
                             landed_on_platform=self.landed_on_platform,
                             touchdown_error_m=self.touchdown_error_m,
                             follow_max_error_m=self.follow_max_error_m,
                             end_condition_held=self.end_condition_held,
                             duration_s=self.duration_s)

    @property
    def goal_met(self) -> bool:
        return self.verdict[0]

    @property
    def goal_reason(self) -> str:
        return self.verdict[1]

    def replace(self, **changes: Any) -> SimMetrics:
        """A copy with ``changes`` (field names; ``extra`` replaces the extra keys)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of ``metrics.json`` (plain values, in a fixed order)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.metadata.get("json", True)}
        met, reason = self.verdict
        out.update(goal=self.goal, goal_met=met, goal_reason=reason)
        out.update(self.extra)
        return out

    # Mapping: read as the dict the metrics used to be.
    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())
