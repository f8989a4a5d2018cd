"""perch.fleet: assignment of UAVs to robots, altitude layers, landing order, separation
(issue 16, part 4)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perch.fleet import (
    AltitudeLayers,
    SeparationMonitor,
    assign_robots,
    distance_costs,
    landing_order,
)


def test_the_assignment_is_the_least_total_distance():
    uavs = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)]
    robots = [(0.5, 10.0), (0.2, 0.3), (9.0, 1.0)]
    result = assign_robots(distance_costs(uavs, robots))
    assert result.robot_of == (1, 2, 0)
    assert result.cost == pytest.approx(math.hypot(0.2, 0.3) + math.hypot(1, 1) + 0.5)


@settings(derandomize=True, deadline=None, max_examples=40)
@given(n=st.integers(1, 4), extra=st.integers(0, 2), seed=st.integers(0, 10_000))
def test_no_other_assignment_costs_less(n, extra, seed):
    rng = np.random.default_rng(seed)
    costs = rng.uniform(0, 20, size=(n, n + extra))
    result = assign_robots(costs)
    assert len(set(result.robot_of)) == n  # no robot twice
    best = min(sum(costs[i, c] for i, c in enumerate(cols))
               for cols in itertools.permutations(range(n + extra), n))
    assert result.cost == pytest.approx(best)


def test_a_forbidden_pair_is_avoided_and_an_impossible_one_refused():
    inf = math.inf
    assert assign_robots([[inf, 5.0], [1.0, 2.0]]).robot_of == (1, 0)
    with pytest.raises(ValueError, match="no assignment avoids"):
        assign_robots([[inf, inf], [1.0, 2.0]])


@pytest.mark.parametrize("costs, said", [
    ([[1.0], [2.0]], "2 UAVs and 1 robots"),
    ([[math.nan, 1.0]], "costs must be >= 0"),
    ([[-1.0, 1.0]], "costs must be >= 0"),
    ([1.0, 2.0], "must be a \\(UAVs, robots\\) matrix"),
])
def test_bad_costs_are_named(costs, said):
    with pytest.raises(ValueError, match=said):
        assign_robots(costs)


def test_bad_positions_are_named():
    with pytest.raises(ValueError, match="uavs_xy_m must be finite"):
        distance_costs([(0.0, math.nan)], [(1.0, 1.0)])


def test_layers_keep_the_minimum_separation_and_the_markers_range():
    layers = AltitudeLayers()
    assert layers.heights_m(3) == (2.5, 4.5, 6.5)
    assert all(b - a >= layers.min_separation_m for a, b in itertools.pairwise(
        layers.heights_m(3)))
    with pytest.raises(ValueError, match="above the 8 m"):
        layers.height_m(3)
    with pytest.raises(ValueError, match="under the 2 m minimum separation"):
        AltitudeLayers(spacing_m=1.5)
    with pytest.raises(ValueError, match="priority must be a whole number"):
        layers.height_m(-1)


def test_the_landing_order_makes_a_nearby_lower_priority_wait():
    # uav-2 lands 1 m from uav-0's robot: it waits for uav-0; uav-1 is far from both.
    waits = landing_order([(0.0, 0.0), (10.0, 0.0), (1.0, 0.0)], conflict_radius_m=2.0)
    assert waits == ((), (), (0,))
    with pytest.raises(ValueError, match="landing_xy_m must be finite"):
        landing_order([(0.0, math.inf)])


def test_the_separation_monitor_records_the_closest_approach_and_each_violation():
    monitor = SeparationMonitor(min_separation_m=2.0)
    track = [(0.0, [(0, 0, 2.5), (5, 0, 4.5)]), (1.0, [(0, 0, 2.5), (1, 0, 4.0)]),
             (2.0, [(0, 0, 2.5), (0.5, 0, 3.9)]), (3.0, [(0, 0, 2.5), (3, 0, 4.5)])]
    for t, positions in track:
        monitor.update(t, positions)
    assert monitor.closest_m == pytest.approx(math.hypot(0.5, 1.4))
    assert monitor.closest_t_s == 2.0
    (span,) = monitor.all_violations()
    assert (span.a, span.b, span.t_start_s, span.t_end_s) == (0, 1, 1.0, 3.0)
    assert span.min_m == pytest.approx(math.hypot(0.5, 1.4))
    assert SeparationMonitor().update(0.0, [(0, 0, 0)]) == math.inf
