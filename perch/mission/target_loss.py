"""The target-loss policy: coast, search, then the failsafe (``lost_coast``, ``lost_search``).

As ArduPilot's ``AC_PrecLand_StateMachine`` (target recently lost: go where it was
predicted; no clue: failsafe), the policy decides and the controller acts: each
call returns a :class:`~perch.mission.states.Decision`. Its fields are valid from
:meth:`TargetLossPolicy.start` (state ``lost_coast``) until the pattern is regained
or the policy gives up: ``resume`` (the state to go back to), ``lost_t0`` (when it
was lost), ``search_t0`` (when the search began, ``lost_search`` only) and the
prediction of where the robot is.

The robot's velocity and yaw rate for the search come from the set-point
generator's target filter (:meth:`perch.control.SetpointGenerator.robot_motion`),
the one estimate of the robot's motion that the feed-forward and the landing use
too (docs/mission.md, "The robot's motion").
"""

from __future__ import annotations

import numpy as np

from perch.messages import PoseEstimate, VelocitySetpoint
from perch.mission.config import MissionConfig
from perch.mission.guards import Facts, may_enter
from perch.mission.prediction import Prediction, norm_capped
from perch.mission.states import Decision, Fly, State

__all__ = ["TargetLossPolicy"]


class TargetLossPolicy:
    """Coast for ``coast_s``, search for ``search_s``, then ask for the failsafe."""

    def __init__(self, config: MissionConfig) -> None:
        self._cfg = config
        self.resume = State.GOTO  # the state left when the pattern was lost
        self._lost_t0 = 0.0
        self._search_t0 = 0.0
        self._prediction: Prediction | None = None

    def start(self, t_s: float, resume: State, estimate: PoseEstimate | None,
              robot_v_s: np.ndarray | None, u_s: np.ndarray, wz_rad_s: float,
              robot_wz_rad_s: float = 0.0) -> Decision:
        """The pattern is lost at ``t_s`` in ``resume``: coast. The newest ``estimate``,
        moved on by its age with the robot's velocity ``robot_v_s`` ((x, y) m/s in
        ``s``) turning at its yaw rate ``robot_wz_rad_s`` (rad/s, CCW +: the
        generator's target filter; 0: straight on) and the UAV's ``u_s``,
        ``wz_rad_s``, predicts where the robot is: on its estimated track, not where
        it was last seen."""
        self.resume = resume
        self._lost_t0 = t_s
        self._prediction = None
        if estimate is not None:
            assert robot_v_s is not None
            p = estimate.pattern_in_stabilized
            self._prediction = Prediction(np.array([p.x_m, p.y_m]), robot_v_s,
                                          estimate.uav_in_pattern.z_m, robot_wz_rad_s)
            self._prediction.advance(max(t_s - estimate.t_s, 0.0), u_s, wz_rad_s)
            seen_ago = f"last seen {max(t_s - estimate.t_s, 0.0):.2f} s ago"
        else:  # pragma: no cover - GoTo/Land need an estimate
            seen_ago = "never seen"
        return Decision(Fly.COAST, enter=State.LOST_COAST, pattern_in_view=False,
                        why=f"pattern lost ({seen_ago}) in {resume.value}: coasting for "
                            f"{self._cfg.coast_s} s")

    def advance(self, dt_s: float, u_s: np.ndarray, wz_rad_s: float) -> None:
        """Move the prediction on by one step (called in the lost states only)."""
        if self._prediction is not None:
            self._prediction.advance(dt_s, u_s, wz_rad_s)

    @property
    def prediction(self) -> Prediction | None:
        """Where the robot is predicted now (None outside a loss); read-only use."""
        return self._prediction

    def forget(self) -> None:
        """Drop the prediction (the failsafe took over)."""
        self._prediction = None

    def step(self, t_s: float, state: State, seen: bool) -> Decision:
        """One step in ``state`` (``lost_coast`` or ``lost_search``)."""
        cfg = self._cfg
        lost_s = t_s - self._lost_t0
        if seen:
            self._prediction = None
            return Decision(Fly.GENERATOR, enter=self.resume, replan=True, pattern_in_view=seen,
                            why=f"pattern regained after {lost_s:.2f} s: resuming")
        enter: State | None = None
        why = ""
        if state is State.LOST_COAST:
            if not may_enter(State.LOST_SEARCH, Facts(cfg, lost_s=lost_s)):
                return Decision(Fly.COAST)
            self._search_t0 = t_s
            enter = State.LOST_SEARCH
            why = (f"searching for at most {cfg.search_s} s towards the robot's predicted "
                   f"position, climbing to {cfg.search_height_m} m")
        if t_s - self._search_t0 > cfg.search_s:
            self._prediction = None
            return Decision(Fly.FAILSAFE, why=f"target lost for {lost_s:.1f} s: search gave up")
        return Decision(Fly.SETPOINT, self._search_setpoint(t_s), enter=enter, why=why,
                        lost_s=lost_s)

    def _search_setpoint(self, t_s: float) -> VelocitySetpoint:
        cfg = self._cfg
        pred = self._prediction
        if pred is None:  # pragma: no cover - only without any estimate ever
            return VelocitySetpoint(t_s, 0.0, 0.0, cfg.search_climb_m_s, 0.0)
        approach = norm_capped(cfg.search_gain_per_s * pred.r_s, cfg.search_speed_m_s)
        v = norm_capped(pred.v_s + approach, cfg.search_max_speed_m_s)
        vz = cfg.search_climb_m_s if pred.height_m < cfg.search_height_m else 0.0
        return VelocitySetpoint(t_s, float(v[0]), float(v[1]), vz, 0.0)
