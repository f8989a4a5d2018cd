"""One estimate of the robot's motion (issue 11 step 3): the generator's target filter.

The feed-forward, the landing's look-ahead and blind prediction and the target-loss
search all read :meth:`perch.control.SetpointGenerator.robot_motion`; before, the
search fitted a line to the recent estimates and the landing low-passed the
feed-forward, so the three disagreed.
"""

from __future__ import annotations

import numpy as np
from test_mission import P_A, airborne, fly

from perch.control import ControlConfig, SetpointGenerator
from perch.messages import RelativePose
from perch.mission import Land


def test_search_prediction_starts_from_the_generators_estimate() -> None:
    """The pattern is lost behind a robot driving at 0.6 m/s: the search predicts it
    with exactly the velocity and yaw rate of the generator's filter at the last
    estimate (the old line fit differed by its own noise)."""
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.6, 0.0, 0.0))
    fly(ctrl, plant, 8.0)
    plant.occluded = True
    seen = None
    for _ in range(40):
        if ctrl.state == "lost_coast":
            break
        seen = ctrl._gen.robot_motion(plant.t_s)  # the generator's filter
        fly(ctrl, plant, 0.05)
    assert ctrl.state == "lost_coast" and seen is not None and seen.ready
    pred = ctrl.target_loss_prediction
    assert pred is not None
    # P_A: the UAV's axes are the pattern's, so the robot's velocity in s is (vx, vy)
    assert np.allclose(pred.v_s, [seen.vx_m_s, seen.vy_m_s], atol=1e-9)
    assert pred.w_rad_s == seen.wz_rad_s
    assert abs(pred.v_s[0] - 0.6) < 0.1


def test_robot_motion_is_none_when_stale_or_not_ready() -> None:
    gen = SetpointGenerator(ControlConfig())
    assert gen.robot_motion(0.0) is None
    assert np.array_equal(gen.robot_velocity_s(0.0, RelativePose(0.0, 0.0, 1.5, 0.0)),
                          np.zeros(2))


def test_landing_look_ahead_takes_the_generators_estimate_unfiltered() -> None:
    """Every landing step reads the robot's motion under the UAV that the generator feeds
    forward (``GeneratorOutput.carried_s``); before, a separate low-pass of it, which
    lagged a robot that changed speed by its time constant."""
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.0, 0.3, 0.0))
    fly(ctrl, plant, 10.0)
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    landing = ctrl._landing  # spy on what the controller hands the landing
    for name in ("step_align", "step_descend", "step_final"):
        original = getattr(landing, name)

        def spy(inp, original=original):  # type: ignore[no-untyped-def]
            c = inp.g.carried_s
            if inp.seen and c is not None:
                seen.append((inp.robot_v_s.copy(), np.array([c.vx_m_s, c.vy_m_s])))
            return original(inp)
        setattr(landing, name, spy)
    plant.robot_v_p = np.array([0.0, 0.6, 0.0])  # the robot speeds up as the landing begins
    fly(ctrl, plant, 40.0, {0.0: Land()}, until="landed")
    assert ctrl.state == "landed" and len(seen) > 100
    for robot_v, carried in seen:
        assert np.allclose(robot_v, carried, atol=1e-12)
    assert max(abs(c[1]) for _, c in seen) > 0.5
