"""The high-level controller (the paper's figure 4): modes, commands, landing, target loss.

One :class:`HighLevelController` per vehicle. The runner (simulator or real
flight) calls :meth:`~HighLevelController.step` at the control rate with the
newest pose estimate and the vehicle status, and applies the output's action;
a ground station calls :meth:`~HighLevelController.command`. Times are seconds
on the clock of ``PoseEstimate.t_s`` and ``VehicleStatus.t_s``; the controller
never reads a clock. All set-points sent are :class:`~perch.messages.VelocitySetpoint`
in the stabilized frame ``s`` (FLU).

Modes: ``TELEOPERATED`` (the operator's Teleop speeds pass through, clipped, with a
dead-man rule) and ``AUTONOMOUS`` (speeds come from the set-point generator,
:class:`perch.control.SetpointGenerator`). Start: on the ground, teleoperated.

Commands (:meth:`command`) are validated at once; a refused one returns the
reason and changes nothing. An accepted one changes the state at once (so a
SetMode and a GoTo sent together both apply) and shows in the next step's
output. Every acceptance, refusal and transition is an event of the next
output (and a ``logging`` INFO record of ``perch.mission.controller``).

The controller keeps the modes, the commands and the limits; the landing (align,
descend, final, abort, retry) is :class:`perch.mission.landing.LandingSequence`, the
loss of the pattern (coast, search, failsafe) :class:`perch.mission.target_loss.TargetLossPolicy`.
Each returns a :class:`perch.mission.states.Decision` that the controller applies.
Every entry into a state is checked against :data:`perch.mission.guards.ENTRY_GUARDS`
(for each state: the states it is entered from and its condition), and the list below
is tested against that table (``tests/test_mission_transitions.py``).

States and transitions (``state`` values; each one is tested in ``tests/test_mission.py``)::

    on_ground    --TakeOff (either mode)-------------------------> taking_off
    on_ground    --vehicle reports in_air (taken off by a pilot)--> teleop | hold
    taking_off   --altitude within tolerance (or timeout in air)--> teleop | hold  (by mode)
    taking_off   --timeout, still on the ground-------------------> on_ground
    teleop       --SetMode(AUTONOMOUS)----------------------------> hold
    any airborne --SetMode(TELEOPERATED)--------------------------> teleop  (zero speed)
    hold/goto/failsafe/land_abort/lost_* --GoTo (pattern in view)--> goto
    land_align/land_descend       --GoTo (pattern in view)---------> goto   (landing cancelled)
    goto/failsafe/land_abort/lost_*/land_align/land_descend --Hold-> hold
    hold/goto/failsafe/land_abort/lost_* --Land (pattern in view)--> land_align
    land_align   --errors aligned for the dwell time (RMS)--------> land_descend
    land_descend --height <= final_gate_height_m + 0.05 m, centred
                   and slow------------------------------------> land_final
    land_descend --error > abort_xy_error_m, or pattern lost
                   > descent_lost_s-------------------------------> failed attempt
    land_final   --vehicle reports landed-------------------------> landed
    land_final   --no touchdown within final_timeout_s------------> failed attempt
    land_final   --error ahead > final_xy_max_m below the gate, above
                   final_commit_height_m, a back-up left (at most
                   final_backups_max an attempt)-----------------> land_descend
    failed attempt, strictness retry, attempts left---------------> land_abort (then retry)
    failed attempt, strictness retry, none left-------------------> land_abort (then hold above)
    failed attempt, strictness hover------------------------------> hold
    failed attempt, strictness land_anyway------------------------> autopilot_land
    land_align/land_descend/land_final --AbortLanding-------------> land_abort (then hold above)
    land_abort   --reached abort_height_m, retrying---------------> land_align
    land_abort   --reached abort_height_m, not retrying-----------> goto (abort set-point)
    goto/land_align/land_abort --pattern stale-------------------> lost_coast
    lost_coast   --coast_s elapsed--------------------------------> lost_search
    lost_coast/lost_search --pattern regained---------------------> the state it left
    lost_search  --search gave up, failsafe hover-----------------> failsafe
    lost_search  --search gave up, failsafe teleoperated----------> teleop (mode switched)
    lost_search  --search gave up, failsafe land------------------> autopilot_land
    hold/goto/land_*/lost_* --vehicle data missing > 2 s---------> failsafe | teleop |
                                                                     autopilot_land
    autopilot_land/any airborne --vehicle reports landed----------> landed
    landed       --TakeOff----------------------------------------> taking_off

What each state sends:

- ``on_ground``, ``landed``, ``taking_off``: nothing (``Action.NONE``), except the
  single ``Action.TAKEOFF`` at the first step of ``taking_off``.
- ``teleop``: the operator's last Teleop speeds, zero when none arrived for
  ``teleop_deadman_s``.
- ``hold``: holds the pose relative to the pattern it had when the hold began
  (through the generator) while the pattern is seen; ``Action.HOLD`` (the
  autopilot's own position hold) otherwise. Hold means stop: no search.
- ``goto``: the generator's speeds for the set-point (following a moving robot
  is the same command: the PI keeps the relative pose).
- ``land_align``: the generator's speeds to ``(land_x_m, land_y_m, h, yaw)``
  (h: the current set-point's height, capped); the dwell restarts whenever an
  error exceeds its threshold or the estimate goes stale.
- ``land_descend``: the generator's speeds down to ``marker_min_height_m`` over
  the landing point; the descent pauses (height held) while the horizontal
  error exceeds ``descent_xy_max_m``; with the pattern briefly lost the height
  is held and the UAV steers to the landing point predicted from the last
  estimate and its own measured motion.
- ``land_final``: committed: ``-final_descent_speed_m_s`` down until touchdown,
  slowed to a hold while the horizontal error ``final_lookahead_s`` ahead
  approaches ``final_xy_max_m``; horizontally the generator keeps centring
  (x, y, yaw) while the pattern is seen, then the prediction steers. perch
  descends itself rather than handing over to the autopilot's LAND, which
  would stop following the robot horizontally.
- Landing gain schedule (``land_gain_schedule``): in the landing states (and a
  loss during them) the generator's x, y PI gains are raised to
  ``land_kp_xy_per_s``, ``land_ki_xy_per_s2``, with ``land_kd_xy`` of damping on
  the measured velocity relative to the robot; every other state flies
  ``ControlConfig``'s (Table 2, no damping).
- ``land_abort``: the generator's speeds up to ``abort_height_m`` over the landing point.
- ``autopilot_land``: a single ``Action.LAND``, then nothing.
- ``lost_coast``: the last generator speeds, height held.
- ``lost_search``: towards the robot's predicted position (last seen, moved along
  its estimated track: the generator's target filter's velocity turning at its yaw
  rate, corrected for the UAV's own motion), at the robot's velocity plus up to
  ``search_speed_m_s``, climbing to ``search_height_m``, no yaw.
- ``failsafe``: ``Action.HOLD``; waits for a command.

The search gives up (``search gave up``) by one rule: the view at
``search_height_m`` covers less than ``search_give_up_view_fraction`` of the
predicted robot position's uncertainty, or ``search_s`` ran out
(:mod:`perch.mission.target_loss`, docs/mission.md).

Estimates: an estimate captured more than ``estimate_max_age_s`` before the
step, captured after it, older than the one kept, or arriving while the
autopilot reports no attitude (the estimator's gravity direction is then
unknown) is ignored (and said so, once per run of such estimates). Only
estimates that are fresh at a step drive the vehicle. GoTo and Land are
refused when no fresh estimate is kept ("pattern not in view"): a set-point
relative to a pattern that is not seen cannot be planned.

Vehicle data: once the autopilot has reported the vehicle's velocity and attitude,
a step whose status lacks either (None: the adapter reports a field older than its
staleness limit as missing, ``VehicleStatus.ages_s``) sends no set-point of its own
in the airborne autonomous states (hold, goto, landing, land_abort, lost_*):
``Action.HOLD`` instead (the autopilot's own position hold; the state machine goes
on, so a pattern lost meanwhile is handled as usual). Missing for more than
``VEHICLE_DATA_HOLD_S`` (2 s): the failsafe (``failsafe``: hover in ``failsafe``, or
teleoperated). Data back before that: it resumes, said by an event. A vehicle that
never reports velocity flies as before (the set-point sent stands in for it).

Integrators: the generator is reset on every mode change (its documented
policy) and kept across set-points within the autonomous mode.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from perch.camera import CameraModel
from perch.checks import is_finite_number
from perch.control import ControlConfig, GeneratorOutput, SetpointGenerator
from perch.control.target import TargetMotion
from perch.messages import PoseEstimate, RelativePose, VehicleStatus, VelocitySetpoint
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
    setpoint_limit_reason,
)
from perch.mission.config import Failsafe, MissionConfig
from perch.mission.guards import Facts, TransitionError, check_entry
from perch.mission.landing import LandingInput, LandingSequence, Phase
from perch.mission.prediction import (
    Prediction,
    PredictionUncertainty,
    norm_capped,
    view_half_angle_rad,
)
from perch.mission.states import (
    GROUNDED,
    LANDING,
    LOST,
    NEEDS_VEHICLE_DATA,
    Decision,
    Fly,
    State,
)
from perch.mission.takeoff import takeoff_reached
from perch.mission.target_loss import TargetLossPolicy
from perch.mission.types import Action, ControllerOutput

__all__ = ["VEHICLE_DATA_HOLD_S", "HighLevelController", "State"]

_log = logging.getLogger(__name__)

#: An estimate may carry a capture time this far (s) after the step (clock rounding).
_CLOCK_TOLERANCE_S = 1e-3
#: Vehicle data reported once and then missing (None: never sent again, or older than
#: the adapter's staleness limit): perch holds this long (s), then the failsafe.
VEHICLE_DATA_HOLD_S = 2.0
#: States of a landing in progress (a loss during one keeps it: the landing resumes).
_IN_LANDING = LANDING | LOST | {State.LAND_ABORT}

_Out = tuple[Action, VelocitySetpoint | None]


class HighLevelController:
    """The state machine of this module's docstring.

    ``config``: thresholds and limits (:class:`MissionConfig`, defaults if None);
    ``control``: the set-point generator's parameters (``ControlConfig``, paper
    Table 2 if None); ``camera``: the downward camera (its field of view sets the
    target-loss search's height and give-up; the paper's 69 x 42 deg if None).
    Not thread-safe: call :meth:`command` and :meth:`step` from one thread (or
    under one lock).

    It keeps the modes, the commands and the limits, and delegates the landing to
    :class:`~perch.mission.landing.LandingSequence` and the loss of the pattern to
    :class:`~perch.mission.target_loss.TargetLossPolicy`, applying what they decide
    (:class:`~perch.mission.states.Decision`); every entry is checked against
    :data:`~perch.mission.guards.ENTRY_GUARDS`.
    """

    def __init__(self, config: MissionConfig | None = None,
                 control: ControlConfig | None = None, *,
                 strict_transitions: bool = True, camera: CameraModel | None = None) -> None:
        # strict: a transition ENTRY_GUARDS refuses raises TransitionError (tests, the
        # simulator); not strict (a real flight): it is said as a defect and taken, as the
        # controller did before the table existed, so a defect never ends a flight.
        self._strict_transitions = strict_transitions
        self._cfg = config if config is not None else MissionConfig()
        self._ccfg = control if control is not None else ControlConfig()
        self._gen = SetpointGenerator(self._ccfg)
        self._landing = LandingSequence(self._cfg)
        # the camera's view decides how high a search climbs and when it gives up
        cam = camera if camera is not None else CameraModel.paper_default()
        self._loss = TargetLossPolicy(self._cfg, view_half_angle_rad(cam))
        self._landing_gains = False  # the generator flies the landing's gain schedule
        self._mode = Mode.TELEOPERATED
        self._state = State.ON_GROUND
        self._events: list[str] = []
        self._last_t: float | None = None
        # estimates and the UAV's own motion
        self._est: PoseEstimate | None = None
        self._u_s = np.zeros(3)
        self._wz = 0.0
        # (t_s, T_p_s) of the generator's last set-point: where the robot's motion is read
        self._last_gen_pose: tuple[float, RelativePose] | None = None
        self._last_report_t: float | None = None
        self._last_sent: VelocitySetpoint | None = None
        self._last_gen_sp: VelocitySetpoint | None = None
        self._warned: set[str] = set()
        self._guided: bool | None = None
        self._vehicle_data_seen = False  # velocity and attitude were reported once
        self._vehicle_data_lost_t: float | None = None  # since when they are missing
        # commands
        self._target: RelativePose | None = None  # what the generator is commanded to
        self._takeoff_height: float | None = None
        self._takeoff_sent = False
        self._takeoff_t0 = 0.0
        self._teleop: Teleop | None = None
        self._teleop_t = -math.inf
        self._deadman_tripped = True
        self._hold_relative = False
        self._hold_lost_said = False
        self._autopilot_land_sent = False

    # -- properties ---------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        """The operating mode."""
        return self._mode

    @property
    def state(self) -> str:
        """The state's name (a :class:`State` value)."""
        return self._state.value

    @property
    def config(self) -> MissionConfig:
        return self._cfg

    @property
    def gains(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The generator's PI gains as of the last step, ``(kp_per_s, ki_per_s2)`` per
        axis (x, y, z, yaw): ``ControlConfig``'s, or the landing's gain schedule."""
        kp, ki = self._gen.gains
        return tuple(float(v) for v in kp), tuple(float(v) for v in ki)

    @property
    def damping(self) -> tuple[float, ...]:
        """The generator's damping gains as of the last step, per axis (x, y, z, yaw):
        none (Table 2), or the landing's ``land_kd_xy`` on x and y."""
        return tuple(float(v) for v in self._gen.damping)

    @property
    def landing_phase(self) -> Phase | None:
        """The landing sequence's data for its state (``Aligning``, ``Descending``,
        ``Final``, ``Aborting`` of :mod:`perch.mission.landing`; kept while the pattern
        is lost during a landing), None when no landing is in progress."""
        return self._landing.phase

    @property
    def target_loss_prediction(self) -> Prediction | None:
        """Where the robot is predicted while the pattern is lost (``lost_coast``,
        ``lost_search``; :class:`~perch.mission.prediction.Prediction`, now, in ``s``),
        None otherwise. Read-only use."""
        return self._loss.prediction

    @property
    def landing_attempt(self) -> int:
        """Failed landing attempts since the last Land command (0 on the first try)."""
        return self._landing.attempt

    # -- events and transitions -----------------------------------------------------
    def _event(self, message: str) -> None:
        self._events.append(message)
        _log.info("%s", message)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._event(message)

    def _enter(self, state: State, why: str, facts: Facts | None = None) -> None:
        """Enter ``state`` (said with ``why``) if :data:`ENTRY_GUARDS` allows it for
        ``facts`` (the mode is filled in here)."""
        facts = Facts(self._cfg) if facts is None else facts
        try:
            check_entry(self._state, state, replace(facts, mode=self._mode))
        except TransitionError as exc:
            if self._strict_transitions:
                raise
            self._event(f"perch defect (please report): {exc}; taken anyway")
        if state is not self._state:
            self._event(f"{self._state.value} -> {state.value}: {why}")
        self._state = state
        if state not in _IN_LANDING:
            self._landing.end()

    def _command_generator(self, target: RelativePose) -> None:
        self._target = target
        self._gen.command(target)

    def _reset_generator(self) -> None:
        self._gen.reset()
        self._landing_gains = False  # reset() restored the config's gains
        self._target = None
        self._last_gen_sp = None
        self._last_gen_pose = None
        self._last_report_t = None

    def _landing_gains_wanted(self) -> bool:
        """Whether this state flies the landing's horizontal gains (``land_gain_schedule``)."""
        if not self._cfg.land_gain_schedule:
            return False
        state = self._loss.resume if self._state in LOST else self._state
        return state in LANDING or state is State.LAND_ABORT

    def _schedule_gains(self) -> None:
        """The generator's PI gains for the state: Table 2's (the config's) except while
        landing, where x and y are raised to ``land_kp_xy_per_s``/``land_ki_xy_per_s2``
        and damped by ``land_kd_xy``."""
        wanted = self._landing_gains_wanted()
        if wanted == self._landing_gains:
            return
        self._landing_gains = wanted
        if not wanted:
            self._gen.set_gains()
            return
        cfg, ccfg = self._cfg, self._ccfg
        kp = ccfg.axis_array("kp_per_s")
        ki = ccfg.axis_array("ki_per_s2")
        kp[:2] = np.maximum(kp[:2], cfg.land_kp_xy_per_s)
        ki[:2] = np.maximum(ki[:2], cfg.land_ki_xy_per_s2)
        kd = np.array([cfg.land_kd_xy, cfg.land_kd_xy, 0.0, 0.0])
        self._gen.set_gains(kp, ki, kd)

    def _fresh(self, t_s: float) -> bool:
        return self._est is not None and t_s - self._est.t_s <= self._cfg.estimate_max_age_s

    def _enter_hold(self, t_s: float, why: str) -> None:
        """Autonomous hold: relative to the pattern if it is in view, else the autopilot's."""
        self._hold_relative = self._fresh(t_s)
        self._hold_lost_said = False
        if self._hold_relative:
            assert self._est is not None
            self._command_generator(self._est.uav_in_pattern)
        self._enter(State.HOLD, why + (" (holding the pose relative to the pattern)"
                                       if self._hold_relative else " (autopilot position hold)"))

    def _enter_teleop(self, why: str) -> None:
        self._teleop = None
        self._deadman_tripped = True
        self._enter(State.TELEOP, why + " (zero speed until a Teleop set-point arrives)")

    def _enter_mode_hold(self, t_s: float, why: str) -> None:
        if self._mode is Mode.TELEOPERATED:
            self._enter_teleop(why)
        else:
            self._enter_hold(t_s, why)

    def _set_mode(self, mode: Mode, t_s: float, why: str) -> None:
        old = self._mode
        self._mode = mode
        self._reset_generator()
        self._event(f"mode {old.value} -> {mode.value}: {why}")
        if self._state not in GROUNDED:
            self._enter_mode_hold(t_s, f"entered {mode.value} mode")

    def _failsafe(self, t_s: float, why: str) -> _Out:
        """The configured failsafe (``failsafe``): hover in ``failsafe``, or teleoperated."""
        self._loss.forget()
        if self._cfg.failsafe is Failsafe.TELEOPERATED:
            self._event(f"{why}; failsafe: control handed back to the operator")
            self._set_mode(Mode.TELEOPERATED, t_s, "failsafe")
            return self._step_teleop(t_s)
        self._reset_generator()
        if self._cfg.failsafe is Failsafe.LAND:
            self._enter(State.AUTOPILOT_LAND, f"{why}; failsafe: the autopilot lands where "
                                              f"the UAV is")
            self._autopilot_land_sent = True
            return Action.LAND, None
        self._enter(State.FAILSAFE, f"{why}; failsafe: hovering (autopilot position hold)")
        return Action.HOLD, None

    def _apply(self, t_s: float, g: GeneratorOutput, d: Decision) -> _Out:
        """Do what a unit decided (:class:`~perch.mission.states.Decision`, in its order)."""
        if d.reset_generator:
            self._reset_generator()
        if d.replan and self._target is not None:
            if d.enter is State.LAND_ALIGN and g.estimated is not None:
                # the alignment resumes where the pattern was regained, if higher
                lt = self._landing.land_target
                self._target = self._landing.realign_at(g.estimated.z_m)
                if self._target.z_m > lt.z_m:
                    self._event(f"realigning at {self._target.z_m:.2f} m, where the pattern "
                                f"was regained (was {lt.z_m:.2f} m)")
            self._gen.command(self._target)  # replan from where the UAV now is
        if d.generator_target is not None:
            self._command_generator(d.generator_target)
        for message in d.events:
            self._event(message)
        if d.enter is State.HOLD:
            self._enter_hold(t_s, d.why)
        elif d.enter is not None:
            if d.replan:
                self._landing.resume(d.enter)
            self._enter(d.enter, d.why, Facts(
                self._cfg, pattern_in_view=d.pattern_in_view, height_m=d.height_m,
                aligned_s=d.aligned_s, lost_s=d.lost_s, backed_up=d.backed_up))
        match d.fly:
            case Fly.GENERATOR:
                return self._send(g)
            case Fly.COAST:
                return Action.SEND_VELOCITY, self._coast_setpoint(t_s)
            case Fly.SETPOINT:
                return Action.SEND_VELOCITY, d.setpoint
            case Fly.HOLD:
                return Action.HOLD, None
            case Fly.LAND:
                self._autopilot_land_sent = True
                return Action.LAND, None
            case Fly.LOSE:
                return self._start_loss(t_s, g)
            case Fly.FAILSAFE:
                return self._failsafe(t_s, d.why)
        raise AssertionError(f"unhandled {d.fly}")  # pragma: no cover

    def _start_loss(self, t_s: float, g: GeneratorOutput) -> _Out:
        """The pattern is lost: the search predicts the robot from the generator's estimate
        of its motion (velocity of the pattern's origin and yaw rate; zero if unknown)."""
        robot_v, robot_wz, unc, point = None, 0.0, None, (0.0, 0.0)
        robot_a: np.ndarray | None = None
        if self._est is not None:  # the motion as of the estimate the prediction starts from
            est = self._est
            # the search flies to the resumed set-point's point of the robot (following:
            # its offset, which the view was set up to see), as the generator would
            tgt = self._target
            if tgt is not None:
                point = (tgt.x_m, tgt.y_m)
            m = self._gen.robot_motion(est.t_s)
            remembered = None if m is not None else self._remembered_motion(est.t_s)
            m = m if remembered is None else remembered
            along = 0.0 if m is None else m.along_track_accel_m_s2
            if m is not None and abs(along) >= self._cfg.search_robot_accel_min_m_s2:
                # speeding up or slowing down: the constant-acceleration fit's velocity
                # (the filter's lags) and its acceleration along the track, in s
                speed = math.hypot(m.fit_vx_m_s, m.fit_vy_m_s)
                m = replace(m, vx_m_s=m.fit_vx_m_s, vy_m_s=m.fit_vy_m_s)
                yaw = est.pattern_in_stabilized.yaw_rad
                c, s = math.cos(yaw), math.sin(yaw)
                ax, ay = along * m.fit_vx_m_s / speed, along * m.fit_vy_m_s / speed
                robot_a = np.array([c * ax - s * ay, s * ax + c * ay])
            robot_v = self._gen.robot_velocity_s(
                est.t_s, RelativePose(point[0], point[1], 0.0, est.uav_in_pattern.yaw_rad), m)
            robot_wz = 0.0 if m is None else m.wz_rad_s
            unc = self._prediction_uncertainty(est.t_s, float(np.hypot(*robot_v)), remembered)
        return self._apply(t_s, g, self._loss.start(t_s, self._state, self._est, robot_v,
                                                    self._u_s, self._wz, robot_wz, unc,
                                                    point, robot_a))

    def _remembered_motion(self, t_s: float) -> TargetMotion | None:
        """The robot's motion from before the target filter restarted (its newest ready
        estimate), if no older than ``search_motion_memory_s`` at ``t_s``: a loss soon
        after a restart (low over the platform, in an abort's climb) then still knows
        how the robot drives, instead of taking it as stopped."""
        m = self._gen.last_ready_motion
        if m is None or not 0.0 <= t_s - m.t_s <= self._cfg.search_motion_memory_s:
            return None
        return m

    def _prediction_uncertainty(self, t_s: float, speed_m_s: float,
                                remembered: TargetMotion | None = None) -> PredictionUncertainty:
        """The target filter's 1-sigma at ``t_s`` for the search's prediction. Not ready
        (its velocity is then not used: taken as 0), its whole estimated motion is
        uncertain too; no estimate within ``target.max_gap_s``: the robot's velocity is
        unknown up to its top speed. ``remembered``: the motion used instead
        (:meth:`_remembered_motion`), its velocity's 1-sigma grown by
        ``search_robot_accel_m_s2`` over its age."""
        cfg = self._cfg
        accel, vmax = cfg.search_robot_accel_m_s2, cfg.search_robot_max_speed_m_s
        if remembered is not None:
            age = max(t_s - remembered.t_s, 0.0)
            return PredictionUncertainty(
                remembered.position_std_m, math.hypot(remembered.speed_std_m_s, accel * age),
                remembered.yaw_rate_std_rad_s, speed_m_s, accel, vmax)
        m = self._gen.target_motion
        if m is None or t_s - m.t_s > self._ccfg.target.max_gap_s:
            return PredictionUncertainty(0.0, vmax, 0.0, 0.0, accel, vmax)
        if m.ready:
            return PredictionUncertainty(m.position_std_m, m.speed_std_m_s,
                                         m.yaw_rate_std_rad_s, speed_m_s, accel, vmax)
        return PredictionUncertainty(m.position_std_m,
                                     math.hypot(m.speed_std_m_s, m.vx_m_s, m.vy_m_s),
                                     0.0, 0.0, accel, vmax)

    # -- commands -----------------------------------------------------------------------
    def command(self, cmd: Command, t_s: float) -> CommandResult:
        """Validate ``cmd`` sent at ``t_s`` (s); apply it or refuse it with the reason.

        A refused command changes nothing: the UAV keeps doing what it did.
        """
        name = type(cmd).__name__
        if not is_finite_number(t_s):
            return self._refuse(name, f"command time must be finite, got {t_s!r}")
        t = float(t_s)
        match cmd:
            case SetMode():
                result = self._cmd_set_mode(cmd, t)
            case TakeOff():
                result = self._cmd_takeoff(cmd, t)
            case GoTo():
                result = self._cmd_goto(cmd, t)
            case Land():
                result = self._cmd_land(t)
            case Hold():
                result = self._cmd_hold(t)
            case AbortLanding():
                result = self._cmd_abort()
            case Teleop():
                result = self._cmd_teleop(cmd, t)
            case _:
                return self._refuse(name, f"unknown command {cmd!r}")
        if not result.accepted:
            return self._refuse(name, result.reason)
        if not isinstance(cmd, Teleop):  # teleop streams at the gamepad's rate: no log spam
            self._event(f"accepted {name}" + (f": {result.reason}" if result.reason else ""))
        return result

    def _refuse(self, name: str, reason: str) -> CommandResult:
        self._event(f"refused {name}: {reason}")
        return CommandResult(False, reason)

    def _require_autonomous_airborne(self) -> str | None:
        if self._mode is not Mode.AUTONOMOUS:
            return "only in autonomous mode (send SetMode(AUTONOMOUS) first)"
        if self._state in (State.ON_GROUND, State.LANDED):
            return "on the ground: take off first"
        if self._state is State.TAKING_OFF:
            return "taking off: wait until the take-off completes"
        return None

    def _pattern_reason(self, t_s: float) -> str | None:
        if self._est is None:
            return "pattern not in view (no estimate yet)"
        age = t_s - self._est.t_s
        if age > self._cfg.estimate_max_age_s:
            return (f"pattern not in view (newest estimate {age:.2f} s old > "
                    f"estimate_max_age_s {self._cfg.estimate_max_age_s} s)")
        return None

    def _cmd_set_mode(self, cmd: SetMode, t_s: float) -> CommandResult:
        if not isinstance(cmd.mode, Mode):
            return CommandResult(False, f"mode must be a Mode, got {cmd.mode!r}")
        if cmd.mode is self._mode:
            return CommandResult(True, f"already {cmd.mode.value}")
        self._set_mode(cmd.mode, t_s, "commanded")
        return CommandResult(True)

    def _cmd_takeoff(self, cmd: TakeOff, t_s: float) -> CommandResult:
        h = cmd.height_m
        cfg = self._cfg
        if not is_finite_number(h):
            return CommandResult(False, f"height_m must be a finite number, got {h!r}")
        if not cfg.min_height_m <= h <= cfg.max_height_m:
            return CommandResult(False, f"height_m {h!r} outside [{cfg.min_height_m}, "
                                        f"{cfg.max_height_m}] m (min_height_m, max_height_m)")
        if self._state is State.TAKING_OFF:
            return CommandResult(False, "already taking off")
        if self._state not in (State.ON_GROUND, State.LANDED):
            return CommandResult(False, f"already flying (state {self._state.value})")
        self._takeoff_height = float(h)
        self._takeoff_sent = False
        self._takeoff_t0 = t_s
        self._enter(State.TAKING_OFF, f"take off to {h:g} m")
        return CommandResult(True, f"taking off to {h:g} m")

    def _check_setpoint(self, sp: object) -> str | None:
        cfg = self._cfg
        if not isinstance(sp, RelativePose):
            return f"setpoint must be a RelativePose, got {sp!r}"
        return setpoint_limit_reason(sp, cfg)

    def _cmd_goto(self, cmd: GoTo, t_s: float) -> CommandResult:
        reason = self._check_setpoint(cmd.setpoint) or self._require_autonomous_airborne()
        if reason is None and self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND):
            reason = f"landing is committed (state {self._state.value}); send AbortLanding"
        reason = reason or self._pattern_reason(t_s)
        if reason is not None:
            return CommandResult(False, reason)
        sp = cmd.setpoint
        if self._state in LANDING:
            self._event("landing cancelled by GoTo")
        self._command_generator(RelativePose(float(sp.x_m), float(sp.y_m), float(sp.z_m),
                                             float(sp.yaw_rad)))
        self._enter(State.GOTO, f"GoTo {sp.as_dict()}",
                    Facts(self._cfg, pattern_in_view=self._fresh(t_s)))
        return CommandResult(True)

    def _cmd_land(self, t_s: float) -> CommandResult:
        reason = self._require_autonomous_airborne()
        if reason is None and self._state in LANDING | {State.AUTOPILOT_LAND}:
            reason = f"already landing (state {self._state.value})"
        reason = reason or self._pattern_reason(t_s)
        if reason is not None:
            return CommandResult(False, reason)
        assert self._est is not None
        cfg = self._cfg
        ref = self._target if self._target is not None else self._est.uav_in_pattern
        h = min(max(ref.z_m, cfg.final_gate_height_m), cfg.land_align_max_height_m)
        decision = self._landing.begin(
            RelativePose(cfg.land_x_m, cfg.land_y_m, h, ref.yaw_rad),
            f"Land: aligning over ({cfg.land_x_m}, {cfg.land_y_m}) at {h:.2f} m",
            self._fresh(t_s))
        if decision.generator_target is not None:
            self._command_generator(decision.generator_target)
        assert decision.enter is not None
        self._enter(decision.enter, decision.why,
                    Facts(self._cfg, pattern_in_view=decision.pattern_in_view))
        return CommandResult(True)

    def _cmd_hold(self, t_s: float) -> CommandResult:
        reason = self._require_autonomous_airborne()
        if reason is None and self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND):
            reason = f"landing is committed (state {self._state.value}); send AbortLanding"
        if reason is not None:
            return CommandResult(False, reason)
        self._enter_hold(t_s, "Hold")
        return CommandResult(True)

    def _cmd_abort(self) -> CommandResult:
        if self._mode is not Mode.AUTONOMOUS:
            return CommandResult(False, "only in autonomous mode")
        if self._state is State.AUTOPILOT_LAND:
            return CommandResult(False, "the autopilot's own landing is running: take over "
                                        "with SetMode(TELEOPERATED) or the pilot's radio")
        lost_landing = self._state in LOST and self._loss.resume in LANDING | {State.LAND_ABORT}
        if self._state not in LANDING and not lost_landing \
                and not (self._state is State.LAND_ABORT and self._landing.retrying):
            return CommandResult(False, f"no landing in progress (state {self._state.value})")
        self._command_generator(self._landing.abort())
        if lost_landing:
            self._loss.resume = State.LAND_ABORT
            return CommandResult(True, "pattern not in view: will climb to the abort height "
                                       "once regained")
        self._enter(State.LAND_ABORT, f"AbortLanding: climbing to {self._cfg.abort_height_m} m "
                                      f"above the robot")
        return CommandResult(True)

    def _cmd_teleop(self, cmd: Teleop, t_s: float) -> CommandResult:
        cfg = self._cfg
        values = {"vx_m_s": cmd.vx_m_s, "vy_m_s": cmd.vy_m_s, "vz_m_s": cmd.vz_m_s,
                  "wz_rad_s": cmd.wz_rad_s}
        for key, value in values.items():
            if not is_finite_number(value):
                return CommandResult(False, f"{key} must be a finite number, got {value!r}")
        if self._mode is not Mode.TELEOPERATED:
            return CommandResult(False, "only in teleoperated mode (send "
                                        "SetMode(TELEOPERATED) first)")
        if self._state is not State.TELEOP:
            return CommandResult(False, f"not flying under teleoperation (state "
                                        f"{self._state.value}): take off first")
        xy = norm_capped(np.array([cmd.vx_m_s, cmd.vy_m_s], dtype=float), cfg.teleop_max_xy_m_s)
        vz = min(max(cmd.vz_m_s, -cfg.teleop_max_vz_m_s), cfg.teleop_max_vz_m_s)
        wz = min(max(cmd.wz_rad_s, -cfg.teleop_max_wz_rad_s), cfg.teleop_max_wz_rad_s)
        limited = Teleop(float(xy[0]), float(xy[1]), float(vz), float(wz))
        self._teleop = limited
        self._teleop_t = t_s
        self._deadman_tripped = False
        if limited != Teleop(*(float(v) for v in values.values())):
            return CommandResult(True, f"limited to ({limited.vx_m_s:.2f}, {limited.vy_m_s:.2f}, "
                                       f"{limited.vz_m_s:.2f}, {limited.wz_rad_s:.2f})")
        return CommandResult(True)

    # -- the step ---------------------------------------------------------------------------
    def step(self, t_s: float, estimate: PoseEstimate | None,
             vehicle: VehicleStatus) -> ControllerOutput:
        """Advance to ``t_s`` (s, strictly increasing) and decide what the vehicle does.

        ``estimate``: the newest estimate that arrived since the previous step, or
        None (its ``t_s`` is the image's capture time). ``vehicle``: the latest
        status. Raises ``ValueError`` if ``t_s`` is not finite or does not increase.
        """
        if not is_finite_number(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self._last_t is not None and t_s <= self._last_t:
            raise ValueError(f"step times must increase: t_s={t_s!r} after {self._last_t!r}")
        dt = self._ccfg.dt_s if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        self._observe_vehicle(t_s, vehicle)
        self._accept(t_s, estimate, vehicle)
        fresh = self._fresh(t_s)
        self._schedule_gains()
        g = self._gen.update(t_s, self._est if fresh else None)
        seen = fresh and g.setpoint is not None
        if g.setpoint is not None:
            self._last_gen_sp = g.setpoint
            assert g.estimated is not None
            self._last_gen_pose = (t_s, g.estimated)
        if self._state in LOST:
            self._loss.advance(dt, self._u_s, self._wz)
        self._landing.observe(t_s, dt, g, seen,
                              self._state in (State.LAND_DESCEND, State.LAND_FINAL),
                              self._u_s, self._wz)

        if vehicle.landed and self._state not in GROUNDED:
            why = ("touchdown" if self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND)
                   else "the vehicle reports it landed")
            self._reset_generator()
            self._enter(State.LANDED, why, Facts(self._cfg, landed=vehicle.landed))

        action, setpoint = self._dispatch(t_s, g, seen, vehicle)
        action, setpoint = self._guard_vehicle_data(t_s, vehicle, action, setpoint)
        if action is Action.SEND_VELOCITY:
            assert setpoint is not None
            self._last_sent = setpoint
        takeoff_h = self._takeoff_height if action is Action.TAKEOFF else None
        events, self._events = tuple(self._events), []
        return ControllerOutput(t_s=t_s, action=action, setpoint=setpoint, mode=self._mode,
                                state=self._state.value, takeoff_height_m=takeoff_h,
                                events=events)

    def _guard_vehicle_data(self, t_s: float, vehicle: VehicleStatus, action: Action,
                            setpoint: VelocitySetpoint | None) -> _Out:
        """Hold, then the failsafe, while the vehicle's velocity or attitude is missing
        after it was reported (module docstring, Vehicle data)."""
        missing = [name for name in ("velocity_s", "attitude")
                   if getattr(vehicle, name) is None]
        if not missing:
            self._vehicle_data_seen = True
            if self._vehicle_data_lost_t is not None:
                self._vehicle_data_lost_t = None
                self._event("vehicle data back: resuming")
            return action, setpoint
        if not self._vehicle_data_seen or self._state not in NEEDS_VEHICLE_DATA:
            self._vehicle_data_lost_t = None
            return action, setpoint
        if self._vehicle_data_lost_t is None:
            self._vehicle_data_lost_t = t_s
            self._event(f"vehicle data missing or stale ({', '.join(missing)}): holding")
        missing_s = t_s - self._vehicle_data_lost_t
        if missing_s > VEHICLE_DATA_HOLD_S:
            self._vehicle_data_lost_t = None
            return self._failsafe(t_s, f"vehicle data ({', '.join(missing)}) missing for "
                                       f"{missing_s:.1f} s")
        if action is Action.SEND_VELOCITY:
            return Action.HOLD, None
        return action, setpoint

    def _observe_vehicle(self, t_s: float, vehicle: VehicleStatus) -> None:
        """The UAV's own velocity (measured if reported, else what was last sent)."""
        if vehicle.velocity_s is not None and all(math.isfinite(v) for v in vehicle.velocity_s):
            self._u_s = np.array(vehicle.velocity_s, dtype=float)
            wz = vehicle.yaw_rate_rad_s
            self._wz = float(wz) if wz is not None and math.isfinite(wz) else (
                self._last_sent.wz_rad_s if self._last_sent is not None else 0.0)
            t_rep = min(vehicle.t_s, t_s)
            if self._last_report_t is None or t_rep > self._last_report_t:
                u = self._u_s
                self._gen.report_velocity(VelocitySetpoint(t_rep, float(u[0]), float(u[1]),
                                                           float(u[2]), self._wz))
                self._last_report_t = t_rep
        elif self._last_sent is not None:
            s = self._last_sent
            self._u_s = np.array([s.vx_m_s, s.vy_m_s, s.vz_m_s])
            self._wz = s.wz_rad_s
        if self._guided is not None and vehicle.guided != self._guided \
                and self._state not in GROUNDED:
            self._event("the autopilot left the guided mode: it ignores perch's set-points"
                        if not vehicle.guided else "the autopilot is back in the guided mode")
        self._guided = vehicle.guided

    def _accept(self, t_s: float, estimate: PoseEstimate | None, vehicle: VehicleStatus) -> None:
        """Keep ``estimate`` if it may drive the vehicle (module docstring, Estimates)."""
        if estimate is None:
            return
        if vehicle.attitude is None:
            self._warn_once("attitude", "estimate ignored: the autopilot reports no attitude")
            return
        if estimate.t_s > t_s + _CLOCK_TOLERANCE_S:
            self._warn_once("future", f"estimate ignored: captured at {estimate.t_s:.3f} s, "
                                      f"after the step time {t_s:.3f} s (clocks disagree)")
            return
        if self._est is not None and estimate.t_s <= self._est.t_s:
            return
        age = t_s - estimate.t_s
        if age > self._cfg.estimate_max_age_s:
            self._warn_once("stale", f"estimate ignored: {age:.2f} s old > estimate_max_age_s "
                                     f"{self._cfg.estimate_max_age_s} s")
            return
        self._warned.clear()
        self._est = estimate

    def _landing_input(self, t_s: float, g: GeneratorOutput, seen: bool) -> LandingInput:
        # the robot's motion under the UAV (the generator's one estimate) as of the last
        # step the generator flew (held while unseen): the feed-forward without its lead
        # (on a turn the lead is sideways, ~lead_s w v, not the robot's)
        last = self._last_gen_pose
        robot_v = np.zeros(2) if last is None else self._gen.robot_velocity_s(*last)
        return LandingInput(t_s, g, seen, self._u_s, self._wz, robot_v,
                            float(self._gen.gains[0][0]))

    def _dispatch(self, t_s: float, g: GeneratorOutput, seen: bool,
                  vehicle: VehicleStatus) -> _Out:
        state = self._state
        if state is State.ON_GROUND:
            if vehicle.in_air and not vehicle.landed:
                self._enter_mode_hold(t_s, "the vehicle is in the air (taken off outside perch)")
                return self._holding_output(t_s)
            return Action.NONE, None
        if state is State.LANDED:
            return Action.NONE, None
        if state is State.TAKING_OFF:
            return self._step_takeoff(t_s, vehicle)
        if state is State.TELEOP:
            return self._step_teleop(t_s)
        if state is State.HOLD:
            return self._step_hold(g, seen)
        if state is State.GOTO:
            if not seen:
                return self._start_loss(t_s, g)
            return self._send(g)
        if state is State.LAND_ALIGN:
            return self._apply(t_s, g, self._landing.step_align(self._landing_input(t_s, g, seen)))
        if state is State.LAND_DESCEND:
            return self._apply(t_s, g, self._landing.step_descend(
                self._landing_input(t_s, g, seen)))
        if state is State.LAND_FINAL:
            return self._apply(t_s, g, self._landing.step_final(self._landing_input(t_s, g, seen)))
        if state is State.LAND_ABORT:
            return self._apply(t_s, g, self._landing.step_abort(self._landing_input(t_s, g, seen)))
        if state is State.AUTOPILOT_LAND:
            if not self._autopilot_land_sent:
                self._autopilot_land_sent = True
                return Action.LAND, None
            return Action.NONE, None
        if state in LOST:
            return self._apply(t_s, g, self._loss.step(t_s, state, seen))
        if state is State.FAILSAFE:
            return Action.HOLD, None
        raise AssertionError(f"unhandled state {state}")  # pragma: no cover

    def _holding_output(self, t_s: float) -> _Out:
        """This step's output right after entering a mode's hold state (the
        generator's new set-point takes effect at the next step)."""
        if self._state is State.TELEOP:
            return self._step_teleop(t_s)
        return Action.HOLD, None

    @staticmethod
    def _send(g: GeneratorOutput) -> _Out:
        assert g.setpoint is not None
        return Action.SEND_VELOCITY, g.setpoint

    def _coast_setpoint(self, t_s: float) -> VelocitySetpoint:
        """The last generator speeds, height held (vz = 0)."""
        s = self._last_gen_sp
        if s is None:
            return VelocitySetpoint.zero(t_s)
        return VelocitySetpoint(t_s, s.vx_m_s, s.vy_m_s, 0.0, s.wz_rad_s)

    # -- per-state steps of the modes ---------------------------------------------------------
    def _step_takeoff(self, t_s: float, vehicle: VehicleStatus) -> _Out:
        assert self._takeoff_height is not None
        if not self._takeoff_sent:
            self._takeoff_sent = True
            return Action.TAKEOFF, None
        cfg = self._cfg
        reached = takeoff_reached(vehicle, self._takeoff_height, cfg.takeoff_tolerance_m)
        takeoff_s = t_s - self._takeoff_t0
        timed_out = takeoff_s > cfg.takeoff_timeout_s
        if reached or (timed_out and vehicle.in_air):
            self._enter_mode_hold(t_s, "take-off complete" if reached else
                                  f"take-off assumed complete after {cfg.takeoff_timeout_s} s "
                                  f"in the air (no altitude reported)")
            return self._holding_output(t_s)
        if timed_out:
            self._enter(State.ON_GROUND, f"take-off failed: still on the ground after "
                                         f"{cfg.takeoff_timeout_s} s",
                        Facts(cfg, in_air=vehicle.in_air, takeoff_s=takeoff_s))
        return Action.NONE, None

    def _step_teleop(self, t_s: float) -> _Out:
        tp = self._teleop
        if tp is None or t_s - self._teleop_t > self._cfg.teleop_deadman_s:
            if tp is not None and not self._deadman_tripped:
                self._deadman_tripped = True
                self._event(f"dead-man: no Teleop set-point for more than "
                            f"{self._cfg.teleop_deadman_s} s: zero speed")
            return Action.SEND_VELOCITY, VelocitySetpoint.zero(t_s)
        return Action.SEND_VELOCITY, VelocitySetpoint(t_s, tp.vx_m_s, tp.vy_m_s, tp.vz_m_s,
                                                      tp.wz_rad_s)

    def _step_hold(self, g: GeneratorOutput, seen: bool) -> _Out:
        if self._hold_relative and seen:
            self._hold_lost_said = False
            return self._send(g)
        if self._hold_relative and not self._hold_lost_said:
            self._hold_lost_said = True
            self._event("hold: pattern not in view: autopilot position hold")
        return Action.HOLD, None
