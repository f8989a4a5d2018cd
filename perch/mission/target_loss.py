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

How far the robot may be from its prediction grows with the time since it was
seen (:class:`~perch.mission.prediction.PredictionUncertainty`). The search climbs
only as far as the view needs to cover that (the camera's narrowest half-angle,
:func:`~perch.mission.prediction.view_half_angle_rad`, at most to
``search_height_m``), and gives up by one rule: once the view at ``search_height_m``
covers less than ``search_give_up_view_fraction`` of that uncertainty, or after
``search_s``, whichever comes first (docs/mission.md, "Target loss").
"""

from __future__ import annotations

import math

import numpy as np

from perch.messages import PoseEstimate, VelocitySetpoint
from perch.mission.config import MissionConfig
from perch.mission.guards import Facts, may_enter
from perch.mission.prediction import Prediction, PredictionUncertainty, norm_capped
from perch.mission.states import Decision, Fly, State

__all__ = ["TargetLossPolicy"]


class TargetLossPolicy:
    """Coast for ``coast_s``, search (climbing as the view needs) until the rule of the
    module docstring gives up, then ask for the failsafe.

    ``view_half_angle_rad``: the camera's narrowest half-angle of view (rad, in
    (0, pi/2)); the paper's 69 x 42 deg camera's (21 deg) by default.
    """

    def __init__(self, config: MissionConfig,
                 view_half_angle_rad: float = math.radians(21.0)) -> None:
        if not (isinstance(view_half_angle_rad, float | int)
                and 0.0 < view_half_angle_rad < math.pi / 2.0):
            raise ValueError(f"view_half_angle_rad must be in (0, pi/2), got "
                             f"{view_half_angle_rad!r}")
        self._cfg = config
        self._tan_view = math.tan(view_half_angle_rad)
        self.resume = State.GOTO  # the state left when the pattern was lost
        self._lost_t0 = 0.0
        self._search_t0 = 0.0
        self._seen_t_s = 0.0  # capture time of the estimate the prediction started from
        self._offset_m = 0.0  # the searched point's distance from the pattern's origin
        self._trend_m_s2 = 0.0  # the robot's acceleration when it was lost (m/s^2)
        self._prediction: Prediction | None = None
        self._uncertainty = self.known_uncertainty(0.0)

    def known_uncertainty(self, speed_m_s: float) -> PredictionUncertainty:
        """The uncertainty of a robot whose motion was known exactly (only its possible
        acceleration, ``search_robot_accel_m_s2``, makes it grow)."""
        cfg = self._cfg
        return PredictionUncertainty(0.0, 0.0, 0.0, speed_m_s, cfg.search_robot_accel_m_s2,
                                     cfg.search_robot_max_speed_m_s)

    def view_radius_m(self, height_m: float) -> float:
        """Radius (m) of the ground disc the camera sees at ``height_m`` above it."""
        return max(height_m, 0.0) * self._tan_view

    def uncertainty_m(self, t_s: float) -> float:
        """How far (m) the robot may be from its predicted position at ``t_s``."""
        return self._uncertainty.radius_m(t_s - self._seen_t_s) + self._offset_m

    def search_height_m(self, t_s: float) -> float:
        """The height (m above the pattern) whose view covers :meth:`uncertainty_m` at
        ``t_s``, capped at ``search_height_m``: the search climbs until there."""
        return min(self.uncertainty_m(t_s) / self._tan_view, self._cfg.search_height_m)

    def give_up_reason(self, t_s: float, lost_s: float) -> str | None:
        """Why the search gives up at ``t_s`` (lost for ``lost_s``), or None: the view at
        ``search_height_m`` covers less than ``search_give_up_view_fraction`` of how far
        the robot may be from its prediction, or ``search_s`` ran out."""
        cfg = self._cfg
        r, view = self.uncertainty_m(t_s), self.view_radius_m(cfg.search_height_m)
        if view < cfg.search_give_up_view_fraction * r:
            return (f"target lost for {lost_s:.1f} s: the robot may be {r:.2f} m from its "
                    f"predicted position; the {view:.2f} m the view covers at "
                    f"search_height_m {cfg.search_height_m} m is less than "
                    f"search_give_up_view_fraction {cfg.search_give_up_view_fraction} of "
                    f"that: search gave up")
        if t_s - self._search_t0 > cfg.search_s:
            return f"target lost for {lost_s:.1f} s: search gave up after search_s {cfg.search_s} s"
        return None

    def start(self, t_s: float, resume: State, estimate: PoseEstimate | None,
              robot_v_s: np.ndarray | None, u_s: np.ndarray, wz_rad_s: float,
              robot_wz_rad_s: float = 0.0,
              uncertainty: PredictionUncertainty | None = None,
              point_p: tuple[float, float] = (0.0, 0.0),
              robot_a_s: np.ndarray | None = None) -> Decision:
        """The pattern is lost at ``t_s`` in ``resume``: coast. The newest ``estimate``,
        moved on by its age with the robot's velocity ``robot_v_s`` ((x, y) m/s in
        ``s``) turning at its yaw rate ``robot_wz_rad_s`` (rad/s, CCW +: the
        generator's target filter; 0: straight on) and the UAV's ``u_s``,
        ``wz_rad_s``, predicts where the robot is: on its estimated track, not where
        it was last seen. ``uncertainty``: how the prediction's uncertainty grows from
        that estimate on (None: :meth:`known_uncertainty` at the predicted speed).
        ``point_p``: the point of the pattern (x, y m in ``p``) the search flies to: the
        resumed state's set-point (following: offset from the robot, as the generator
        would fly), with ``robot_v_s`` that point's velocity; the view must then cover
        the uncertainty plus that offset. ``robot_a_s``: the robot's acceleration
        ((x, y) m/s^2 in ``s``; None: none) when it was lost: the prediction goes on
        speeding up or slowing down, fading with ``search_robot_accel_tau_s``
        (:class:`~perch.mission.prediction.Prediction`)."""
        self.resume = resume
        self._lost_t0 = t_s
        self._prediction = None
        self._seen_t_s = t_s if estimate is None else estimate.t_s
        self._offset_m = math.hypot(point_p[0], point_p[1])
        self._trend_m_s2 = 0.0 if robot_a_s is None else float(np.hypot(*robot_a_s))
        speed = 0.0 if robot_v_s is None else float(np.hypot(robot_v_s[0], robot_v_s[1]))
        self._uncertainty = uncertainty if uncertainty is not None else \
            self.known_uncertainty(speed)
        if estimate is not None:
            assert robot_v_s is not None
            p = estimate.pattern_in_stabilized
            c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
            point_s = np.array([p.x_m + c * point_p[0] - s * point_p[1],
                                p.y_m + s * point_p[0] + c * point_p[1]])
            cfg = self._cfg
            self._prediction = Prediction(
                point_s, robot_v_s, estimate.uav_in_pattern.z_m, robot_wz_rad_s,
                None if robot_a_s is None else np.asarray(robot_a_s, dtype=float),
                cfg.search_robot_accel_tau_s, cfg.search_robot_max_speed_m_s)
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
            trend = "" if self._trend_m_s2 == 0.0 else \
                f"; seen speeding up or slowing down at {self._trend_m_s2:.1f} m/s^2"
            why = (f"searching towards the robot's predicted position (it may be "
                   f"{self.uncertainty_m(t_s):.2f} m from it{trend}), climbing as the view needs "
                   f"(at most to {cfg.search_height_m} m), for at most {cfg.search_s} s")
        give_up = None if enter is not None else self.give_up_reason(t_s, lost_s)
        if give_up is not None:
            self._prediction = None
            return Decision(Fly.FAILSAFE, why=give_up)
        return Decision(Fly.SETPOINT, self._search_setpoint(t_s), enter=enter, why=why,
                        lost_s=lost_s)

    def _search_setpoint(self, t_s: float) -> VelocitySetpoint:
        cfg = self._cfg
        pred = self._prediction
        if pred is None:  # pragma: no cover - only without any estimate ever
            return VelocitySetpoint(t_s, 0.0, 0.0, cfg.search_climb_m_s, 0.0)
        approach = norm_capped(cfg.search_gain_per_s * pred.r_s, cfg.search_speed_m_s)
        v = norm_capped(pred.v_s + approach, cfg.search_max_speed_m_s)
        vz = cfg.search_climb_m_s if pred.height_m < self.search_height_m(t_s) else 0.0
        return VelocitySetpoint(t_s, float(v[0]), float(v[1]), vz, 0.0)
