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

States and transitions (``state`` values; each one is tested in ``tests/test_mission.py``)::

    on_ground    --TakeOff (either mode)-------------------------> taking_off
    on_ground    --vehicle reports in_air (taken off by a pilot)--> teleop | hold
    taking_off   --altitude within tolerance (or timeout in air)--> teleop | hold  (by mode)
    taking_off   --timeout, still on the ground-------------------> on_ground
    teleop       --SetMode(AUTONOMOUS)----------------------------> hold
    any airborne --SetMode(TELEOPERATED)--------------------------> teleop  (zero speed)
    hold/goto/failsafe/land_abort --GoTo (pattern in view)---------> goto
    land_align/land_descend       --GoTo (pattern in view)---------> goto   (landing cancelled)
    goto/failsafe/land_abort/lost_*/land_align/land_descend --Hold-> hold
    hold/goto/failsafe/land_abort --Land (pattern in view)---------> land_align
    land_align   --errors < thresholds for the dwell time---------> land_descend
    land_descend --height <= marker_min_height_m + 0.05 m---------> land_final
    land_descend --error > abort_xy_error_m, or pattern lost
                   > descent_lost_s-------------------------------> failed attempt
    land_final   --vehicle reports landed-------------------------> landed
    land_final   --no touchdown within final_timeout_s------------> failed attempt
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
    lost_search  --search_s elapsed, failsafe hover---------------> failsafe
    lost_search  --search_s elapsed, failsafe teleoperated--------> teleop (mode switched)
    hold/goto/land_*/lost_* --vehicle data missing > 2 s---------> failsafe | teleop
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
  ``land_kp_xy_per_s``, ``land_ki_xy_per_s2``; every other state flies
  ``ControlConfig``'s (Table 2).
- ``land_abort``: the generator's speeds up to ``abort_height_m`` over the landing point.
- ``autopilot_land``: a single ``Action.LAND``, then nothing.
- ``lost_coast``: the last generator speeds, height held.
- ``lost_search``: towards the robot's predicted position (last seen, moved by
  its estimated velocity, corrected for the UAV's own motion), at the robot's
  velocity plus up to ``search_speed_m_s``, climbing to ``search_height_m``, no yaw.
- ``failsafe``: ``Action.HOLD``; waits for a command.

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

import enum
import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from perch.checks import is_finite_number
from perch.control import ControlConfig, GeneratorOutput, GeneratorStatus, SetpointGenerator
from perch.geometry import wrap_angle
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
)
from perch.mission.config import Failsafe, LandStrictness, MissionConfig
from perch.mission.types import Action, ControllerOutput

__all__ = ["HighLevelController", "State"]

_log = logging.getLogger(__name__)

#: An estimate may carry a capture time this far (s) after the step (clock rounding).
_CLOCK_TOLERANCE_S = 1e-3
#: The final phase starts once the estimated height is within this (m) of
#: ``marker_min_height_m`` (the generator's PI approaches its goal asymptotically).
_FINAL_ENTRY_TOLERANCE_M = 0.05
#: The abort climb is done once the estimated height is within this (m) of its goal.
_ABORT_REACHED_TOLERANCE_M = 0.1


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


_GROUNDED = frozenset({State.ON_GROUND, State.LANDED, State.TAKING_OFF})
_LANDING = frozenset({State.LAND_ALIGN, State.LAND_DESCEND, State.LAND_FINAL})
_LOST = frozenset({State.LOST_COAST, State.LOST_SEARCH})
#: Airborne states whose set-points rely on the vehicle's own data (velocity, attitude).
_NEEDS_VEHICLE_DATA = frozenset({State.HOLD, State.GOTO, State.LAND_ABORT, *_LANDING, *_LOST})
#: Vehicle data reported once and then missing (None: never sent again, or older than
#: the adapter's staleness limit): perch holds this long (s), then the failsafe.
VEHICLE_DATA_HOLD_S = 2.0


@dataclass
class _Prediction:
    """Where the robot is believed to be while it is not seen (stabilized frame, now).

    ``r_s``: a point of the pattern (its origin while searching, the landing point
    while descending blind) relative to the UAV, (x, y) m. ``v_s``: the robot's
    velocity over ground, (x, y) m/s, in the current ``s`` axes. ``height_m``:
    the UAV's height above the pattern.
    """

    r_s: np.ndarray
    v_s: np.ndarray
    height_m: float

    def advance(self, dt_s: float, u_s: np.ndarray, wz_rad_s: float) -> None:
        """Move on by ``dt_s`` with the UAV's own velocity ``u_s`` (x, y, z) and yaw rate."""
        self.r_s = self.r_s + (self.v_s - u_s[:2]) * dt_s
        self.height_m += float(u_s[2]) * dt_s
        c, s = math.cos(-wz_rad_s * dt_s), math.sin(-wz_rad_s * dt_s)
        rot = np.array([[c, -s], [s, c]])
        self.r_s = rot @ self.r_s
        self.v_s = rot @ self.v_s


def _final_speed_fraction(xy_error_m: float, xy_max_m: float) -> float:
    """Share of the final descent speed flown at a horizontal error: all of it up to
    half of ``xy_max_m``, falling linearly to none (height held) at ``xy_max_m``."""
    return min(max(2.0 - 2.0 * xy_error_m / xy_max_m, 0.0), 1.0)


def _norm_capped(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v if n <= limit else v * (limit / n)


class HighLevelController:
    """The state machine of this module's docstring.

    ``config``: thresholds and limits (:class:`MissionConfig`, defaults if None);
    ``control``: the set-point generator's parameters (``ControlConfig``, paper
    Table 2 if None). Not thread-safe: call :meth:`command` and :meth:`step`
    from one thread (or under one lock).
    """

    def __init__(self, config: MissionConfig | None = None,
                 control: ControlConfig | None = None) -> None:
        self._cfg = config if config is not None else MissionConfig()
        self._ccfg = control if control is not None else ControlConfig()
        self._gen = SetpointGenerator(self._ccfg)
        self._landing_gains = False  # the generator flies the landing's gain schedule
        self._mode = Mode.TELEOPERATED
        self._state = State.ON_GROUND
        self._events: list[str] = []
        self._last_t: float | None = None
        # estimates and motion
        self._est: PoseEstimate | None = None
        self._recent: deque[tuple[float, float, float, float, float]] = deque()
        self._u_s = np.zeros(3)
        self._wz = 0.0
        self._last_report_t: float | None = None
        self._last_sent: VelocitySetpoint | None = None
        self._last_gen_sp: VelocitySetpoint | None = None
        self._warned: set[str] = set()
        self._guided: bool | None = None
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
        # landing
        self._land_target = RelativePose(0.0, 0.0, 1.5, 0.0)
        self._attempt = 0
        self._retry_after_abort = False
        self._aligned_since: float | None = None
        self._paused = False
        self._descent_lost_since: float | None = None
        self._final_t0 = 0.0
        self._blind: _Prediction | None = None  # the landing point while unseen, descending
        self._last_seen: tuple[float, RelativePose] | None = None  # (t_s, generator's T_p_s)
        self._carried_s = np.zeros(2)  # the robot's motion the generator feeds forward, low-passed
        self._autopilot_land_sent = False
        # target loss
        self._resume = State.GOTO
        self._lost_t0 = 0.0
        self._vehicle_data_seen = False  # velocity and attitude were reported once
        self._vehicle_data_lost_t: float | None = None  # since when they are missing
        self._search_t0 = 0.0
        self._prediction: _Prediction | None = None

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
    def landing_attempt(self) -> int:
        """Failed landing attempts since the last Land command (0 on the first try)."""
        return self._attempt

    # -- events and transitions -----------------------------------------------------
    def _event(self, message: str) -> None:
        self._events.append(message)
        _log.info("%s", message)

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._event(message)

    def _enter(self, state: State, why: str) -> None:
        if state is not self._state:
            self._event(f"{self._state.value} -> {state.value}: {why}")
        self._state = state

    def _command_generator(self, target: RelativePose) -> None:
        self._target = target
        self._gen.command(target)

    def _reset_generator(self) -> None:
        self._gen.reset()
        self._landing_gains = False  # reset() restored the config's gains
        self._target = None
        self._last_gen_sp = None
        self._last_report_t = None

    def _landing_gains_wanted(self) -> bool:
        """Whether this state flies the landing's horizontal gains (``land_gain_schedule``)."""
        if not self._cfg.land_gain_schedule:
            return False
        state = self._resume if self._state in _LOST else self._state
        return state in _LANDING or state is State.LAND_ABORT

    def _schedule_gains(self) -> None:
        """The generator's PI gains for the state: Table 2's (the config's) except while
        landing, where x and y are raised to ``land_kp_xy_per_s``/``land_ki_xy_per_s2``."""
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
        self._gen.set_gains(kp, ki)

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
        if self._state not in _GROUNDED:
            self._enter_mode_hold(t_s, f"entered {mode.value} mode")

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
        values = {"x_m": sp.x_m, "y_m": sp.y_m, "z_m": sp.z_m, "yaw_rad": sp.yaw_rad}
        for key, value in values.items():
            if not is_finite_number(value):
                return f"setpoint.{key} must be a finite number, got {value!r}"
        for key in ("x_m", "y_m"):
            if abs(values[key]) > cfg.max_xy_m:
                return f"|setpoint.{key}| {values[key]!r} > max_xy_m {cfg.max_xy_m} m"
        if not cfg.min_height_m <= sp.z_m <= cfg.marker_max_height_m:
            return (f"setpoint.z_m {sp.z_m!r} outside [{cfg.min_height_m}, "
                    f"{cfg.marker_max_height_m}] m (min_height_m, marker_max_height_m: "
                    f"the markers are not seen higher)")
        return None

    def _cmd_goto(self, cmd: GoTo, t_s: float) -> CommandResult:
        reason = self._check_setpoint(cmd.setpoint) or self._require_autonomous_airborne()
        if reason is None and self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND):
            reason = f"landing is committed (state {self._state.value}); send AbortLanding"
        reason = reason or self._pattern_reason(t_s)
        if reason is not None:
            return CommandResult(False, reason)
        sp = cmd.setpoint
        if self._state in _LANDING:
            self._event("landing cancelled by GoTo")
        self._command_generator(RelativePose(float(sp.x_m), float(sp.y_m), float(sp.z_m),
                                             float(sp.yaw_rad)))
        self._enter(State.GOTO, f"GoTo {sp.as_dict()}")
        return CommandResult(True)

    def _cmd_land(self, t_s: float) -> CommandResult:
        reason = self._require_autonomous_airborne()
        if reason is None and self._state in _LANDING | {State.AUTOPILOT_LAND}:
            reason = f"already landing (state {self._state.value})"
        reason = reason or self._pattern_reason(t_s)
        if reason is not None:
            return CommandResult(False, reason)
        assert self._est is not None
        cfg = self._cfg
        ref = self._target if self._target is not None else self._est.uav_in_pattern
        h = min(max(ref.z_m, cfg.marker_min_height_m), cfg.land_align_max_height_m)
        self._land_target = RelativePose(cfg.land_x_m, cfg.land_y_m, h, ref.yaw_rad)
        self._attempt = 0
        self._enter_align(f"Land: aligning over ({cfg.land_x_m}, {cfg.land_y_m}) at {h:.2f} m")
        return CommandResult(True)

    def _enter_align(self, why: str) -> None:
        self._aligned_since = None
        self._command_generator(self._land_target)
        self._enter(State.LAND_ALIGN, why)

    def _cmd_hold(self, t_s: float) -> CommandResult:
        reason = self._require_autonomous_airborne()
        if reason is None and self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND):
            reason = f"landing is committed (state {self._state.value}); send AbortLanding"
        if reason is not None:
            return CommandResult(False, reason)
        self._enter_hold(t_s, "Hold")
        return CommandResult(True)

    def _abort_setpoint(self) -> RelativePose:
        lt = self._land_target
        return RelativePose(lt.x_m, lt.y_m, self._cfg.abort_height_m, lt.yaw_rad)

    def _cmd_abort(self) -> CommandResult:
        if self._mode is not Mode.AUTONOMOUS:
            return CommandResult(False, "only in autonomous mode")
        if self._state is State.AUTOPILOT_LAND:
            return CommandResult(False, "the autopilot's own landing is running: take over "
                                        "with SetMode(TELEOPERATED) or the pilot's radio")
        lost_landing = self._state in _LOST and self._resume in _LANDING | {State.LAND_ABORT}
        if self._state not in _LANDING and not lost_landing \
                and not (self._state is State.LAND_ABORT and self._retry_after_abort):
            return CommandResult(False, f"no landing in progress (state {self._state.value})")
        self._retry_after_abort = False
        self._command_generator(self._abort_setpoint())
        if lost_landing:
            self._resume = State.LAND_ABORT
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
        xy = _norm_capped(np.array([cmd.vx_m_s, cmd.vy_m_s], dtype=float), cfg.teleop_max_xy_m_s)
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
            ff = g.feedforward_s
            carried = np.zeros(2) if ff is None else np.array([ff.vx_m_s, ff.vy_m_s])
            a = dt / (self._cfg.robot_velocity_window_s + dt)  # low-pass: the filter's
            self._carried_s += a * (carried - self._carried_s)  # per-sample noise is ~0.1 m/s
        if self._prediction is not None and self._state in _LOST:
            self._prediction.advance(dt, self._u_s, self._wz)
        if seen and g.estimated is not None:
            self._blind = None
            self._last_seen = (t_s, g.estimated)
        elif self._blind is not None:
            if self._state in (State.LAND_DESCEND, State.LAND_FINAL):
                self._blind.advance(dt, self._u_s, self._wz)
            else:
                self._blind = None

        if vehicle.landed and self._state not in _GROUNDED:
            why = ("touchdown" if self._state in (State.LAND_FINAL, State.AUTOPILOT_LAND)
                   else "the vehicle reports it landed")
            self._reset_generator()
            self._enter(State.LANDED, why)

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
                            setpoint: VelocitySetpoint | None,
                            ) -> tuple[Action, VelocitySetpoint | None]:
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
        if not self._vehicle_data_seen or self._state not in _NEEDS_VEHICLE_DATA:
            self._vehicle_data_lost_t = None
            return action, setpoint
        if self._vehicle_data_lost_t is None:
            self._vehicle_data_lost_t = t_s
            self._event(f"vehicle data missing or stale ({', '.join(missing)}): holding")
        missing_s = t_s - self._vehicle_data_lost_t
        if missing_s > VEHICLE_DATA_HOLD_S:
            self._vehicle_data_lost_t = None
            why = f"vehicle data ({', '.join(missing)}) missing for {missing_s:.1f} s"
            self._prediction = None
            if self._cfg.failsafe is Failsafe.TELEOPERATED:
                self._event(f"{why}; failsafe: control handed back to the operator")
                self._set_mode(Mode.TELEOPERATED, t_s, "failsafe")
                return self._step_teleop(t_s)
            self._reset_generator()
            self._enter(State.FAILSAFE, f"{why}; failsafe: hovering (autopilot position hold)")
            return Action.HOLD, None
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
                and self._state not in _GROUNDED:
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
        p = estimate.pattern_in_stabilized
        self._recent.append((estimate.t_s, p.x_m, p.y_m, float(self._u_s[0]),
                             float(self._u_s[1])))
        while self._recent and self._recent[0][0] < estimate.t_s - \
                self._cfg.robot_velocity_window_s:
            self._recent.popleft()

    def _robot_velocity_s(self) -> np.ndarray:
        """The robot's velocity over ground in ``s`` (x, y m/s) from the recent estimates.

        d(p_s_p)/dt = v_robot - v_uav (the frame's rotation neglected over the
        window), so v_robot = the fitted slope of the pattern's position in ``s``
        plus the UAV's mean velocity. With fewer than 3 estimates: the UAV's
        mean velocity (following: the UAV moves with the robot).
        """
        if not self._recent:
            return self._u_s[:2].copy()
        arr = np.array(self._recent)
        u = arr[:, 3:5].mean(axis=0)
        if len(arr) < 3 or arr[-1, 0] - arr[0, 0] < 0.2:
            return np.asarray(u, dtype=float)
        t = arr[:, 0] - arr[-1, 0]
        slope_x = np.polyfit(t, arr[:, 1], 1)[0]
        slope_y = np.polyfit(t, arr[:, 2], 1)[0]
        return np.array([slope_x, slope_y]) + u

    def _dispatch(self, t_s: float, g: GeneratorOutput, seen: bool,
                  vehicle: VehicleStatus) -> tuple[Action, VelocitySetpoint | None]:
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
                return self._start_loss(t_s, State.GOTO)
            return self._send(g)
        if state is State.LAND_ALIGN:
            return self._step_align(t_s, g, seen)
        if state is State.LAND_DESCEND:
            return self._step_descend(t_s, g, seen)
        if state is State.LAND_FINAL:
            return self._step_final(t_s, g, seen)
        if state is State.LAND_ABORT:
            return self._step_abort(t_s, g, seen)
        if state is State.AUTOPILOT_LAND:
            if not self._autopilot_land_sent:
                self._autopilot_land_sent = True
                return Action.LAND, None
            return Action.NONE, None
        if state in _LOST:
            return self._step_lost(t_s, g, seen)
        if state is State.FAILSAFE:
            return Action.HOLD, None
        raise AssertionError(f"unhandled state {state}")  # pragma: no cover

    def _holding_output(self, t_s: float) -> tuple[Action, VelocitySetpoint | None]:
        """This step's output right after entering a mode's hold state (the
        generator's new set-point takes effect at the next step)."""
        if self._state is State.TELEOP:
            return self._step_teleop(t_s)
        return Action.HOLD, None

    @staticmethod
    def _send(g: GeneratorOutput) -> tuple[Action, VelocitySetpoint | None]:
        assert g.setpoint is not None
        return Action.SEND_VELOCITY, g.setpoint

    def _coast_setpoint(self, t_s: float) -> VelocitySetpoint:
        """The last generator speeds, height held (vz = 0)."""
        s = self._last_gen_sp
        if s is None:
            return VelocitySetpoint.zero(t_s)
        return VelocitySetpoint(t_s, s.vx_m_s, s.vy_m_s, 0.0, s.wz_rad_s)

    # -- per-state steps ----------------------------------------------------------------------
    def _step_takeoff(self, t_s: float,
                      vehicle: VehicleStatus) -> tuple[Action, VelocitySetpoint | None]:
        assert self._takeoff_height is not None
        if not self._takeoff_sent:
            self._takeoff_sent = True
            return Action.TAKEOFF, None
        cfg = self._cfg
        alt = vehicle.altitude_m
        reached = alt is not None and vehicle.in_air and \
            alt >= self._takeoff_height - cfg.takeoff_tolerance_m
        timed_out = t_s - self._takeoff_t0 > cfg.takeoff_timeout_s
        if reached or (timed_out and vehicle.in_air):
            self._enter_mode_hold(t_s, "take-off complete" if reached else
                                  f"take-off assumed complete after {cfg.takeoff_timeout_s} s "
                                  f"in the air (no altitude reported)")
            return self._holding_output(t_s)
        if timed_out:
            self._enter(State.ON_GROUND, f"take-off failed: still on the ground after "
                                         f"{cfg.takeoff_timeout_s} s")
        return Action.NONE, None

    def _step_teleop(self, t_s: float) -> tuple[Action, VelocitySetpoint | None]:
        tp = self._teleop
        if tp is None or t_s - self._teleop_t > self._cfg.teleop_deadman_s:
            if tp is not None and not self._deadman_tripped:
                self._deadman_tripped = True
                self._event(f"dead-man: no Teleop set-point for more than "
                            f"{self._cfg.teleop_deadman_s} s: zero speed")
            return Action.SEND_VELOCITY, VelocitySetpoint.zero(t_s)
        return Action.SEND_VELOCITY, VelocitySetpoint(t_s, tp.vx_m_s, tp.vy_m_s, tp.vz_m_s,
                                                      tp.wz_rad_s)

    def _step_hold(self, g: GeneratorOutput, seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        if self._hold_relative and seen:
            self._hold_lost_said = False
            return self._send(g)
        if self._hold_relative and not self._hold_lost_said:
            self._hold_lost_said = True
            self._event("hold: pattern not in view: autopilot position hold")
        return Action.HOLD, None

    def _landing_errors(self, g: GeneratorOutput) -> tuple[float, float, float]:
        """(horizontal distance to the landing point m, |yaw error| rad, height m)."""
        assert g.estimated is not None
        e, lt = g.estimated, self._land_target
        return (math.hypot(e.x_m - lt.x_m, e.y_m - lt.y_m),
                abs(float(wrap_angle(e.yaw_rad - lt.yaw_rad))), e.z_m)

    def _step_align(self, t_s: float, g: GeneratorOutput,
                    seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        if not seen:
            self._aligned_since = None
            return self._start_loss(t_s, State.LAND_ALIGN)
        cfg = self._cfg
        xy, yaw, _ = self._landing_errors(g)
        if xy < cfg.land_xy_error_m and yaw < cfg.land_yaw_error_rad:
            if self._aligned_since is None:
                self._aligned_since = t_s
            elif t_s - self._aligned_since >= cfg.land_dwell_s:
                lt = self._land_target
                self._paused = False
                self._descent_lost_since = None
                self._command_generator(RelativePose(lt.x_m, lt.y_m, cfg.marker_min_height_m,
                                                     lt.yaw_rad))
                self._enter(State.LAND_DESCEND,
                            f"landing accepted: aligned within {cfg.land_xy_error_m} m and "
                            f"{cfg.land_yaw_error_deg} deg for {cfg.land_dwell_s} s "
                            f"(now {xy:.3f} m, {math.degrees(yaw):.1f} deg); descending")
        else:
            self._aligned_since = None
        return self._send(g)

    def _step_descend(self, t_s: float, g: GeneratorOutput,
                      seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        cfg = self._cfg
        if not seen:
            if self._descent_lost_since is None:
                self._descent_lost_since = t_s
            if t_s - self._descent_lost_since > cfg.descent_lost_s:
                return self._fail_attempt(t_s, f"pattern lost for more than "
                                               f"{cfg.descent_lost_s} s during the descent")
            return Action.SEND_VELOCITY, self._blind_setpoint(t_s, 0.0)
        self._descent_lost_since = None
        xy, _, h = self._landing_errors(g)
        lt = self._land_target
        if xy > cfg.abort_xy_error_m:
            return self._fail_attempt(t_s, f"horizontal error {xy:.3f} m > abort_xy_error_m "
                                           f"{cfg.abort_xy_error_m} m during the descent")
        if h <= cfg.marker_min_height_m + _FINAL_ENTRY_TOLERANCE_M:
            self._final_t0 = t_s
            self._enter(State.LAND_FINAL, f"height {h:.2f} m: committed final descent at "
                                          f"{cfg.final_descent_speed_m_s} m/s")
            return self._step_final(t_s, g, seen)
        if self._paused and xy < cfg.land_xy_error_m:
            self._paused = False
            self._command_generator(RelativePose(lt.x_m, lt.y_m, cfg.marker_min_height_m,
                                                 lt.yaw_rad))
            self._event(f"descent resumed: horizontal error {xy:.3f} m")
        elif not self._paused and xy > cfg.descent_xy_max_m:
            self._paused = True
            self._command_generator(RelativePose(lt.x_m, lt.y_m, h, lt.yaw_rad))
            self._event(f"descent paused: horizontal error {xy:.3f} m > descent_xy_max_m "
                        f"{cfg.descent_xy_max_m} m")
        return self._send(g)

    def _step_final(self, t_s: float, g: GeneratorOutput,
                    seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        cfg = self._cfg
        if t_s - self._final_t0 > cfg.final_timeout_s:
            return self._fail_attempt(t_s, f"no touchdown within final_timeout_s "
                                           f"{cfg.final_timeout_s} s")
        if not seen:  # steer to the predicted landing point
            sp = self._blind_setpoint(t_s, 0.0)
            r_s = self._blind.r_s if self._blind is not None else np.zeros(2)
        else:  # keep centring on the pose
            assert g.setpoint is not None and g.estimated is not None
            sp = g.setpoint
            r_s = self._landing_offset_s(g.estimated)
        # the error ahead: the offset moved by the UAV's velocity relative to the robot
        ahead = r_s - (self._u_s[:2] - self._carried_s) * cfg.final_lookahead_s
        xy = float(math.hypot(ahead[0], ahead[1]))
        vz = -cfg.final_descent_speed_m_s * _final_speed_fraction(xy, cfg.final_xy_max_m)
        return Action.SEND_VELOCITY, VelocitySetpoint(t_s, sp.vx_m_s, sp.vy_m_s, vz,
                                                      sp.wz_rad_s)

    def _landing_offset_s(self, uav_in_pattern: RelativePose) -> np.ndarray:
        """The landing point relative to the UAV at ``uav_in_pattern`` (``T_p_s``), in
        ``s`` axes: (x, y) m."""
        lt, e = self._land_target, uav_in_pattern
        c, s = math.cos(-e.yaw_rad), math.sin(-e.yaw_rad)
        dx, dy = lt.x_m - e.x_m, lt.y_m - e.y_m
        return np.array([c * dx - s * dy, s * dx + c * dy])

    def _blind_setpoint(self, t_s: float, vz_m_s: float) -> VelocitySetpoint:
        """Centring on the landing point while the pattern is unseen during a descent.

        The landing point's offset is predicted from the generator's
        latency-compensated pose at the last step the pattern was seen, then
        moved every step by the UAV's own measured velocity against the robot's
        motion the generator feeds forward (its Kalman filter's estimate,
        low-passed over ``robot_velocity_window_s``; ~0 for a stopped robot).
        The horizontal speed is that robot motion
        plus the landing's proportional gain times the predicted offset, capped
        at ``blind_max_speed_m_s`` on top of it; no yaw.
        """
        if self._blind is None and self._last_seen is not None:
            t_seen, pose = self._last_seen
            self._blind = _Prediction(self._landing_offset_s(pose), self._carried_s.copy(),
                                      pose.z_m)
            self._blind.advance(max(t_s - t_seen, 0.0), self._u_s, self._wz)
        pred = self._blind
        if pred is None:  # pragma: no cover - a landing starts with an estimate
            return VelocitySetpoint(t_s, 0.0, 0.0, vz_m_s, 0.0)
        kp = float(self._gen.gains[0][0])
        v = pred.v_s + _norm_capped(kp * pred.r_s, self._cfg.blind_max_speed_m_s)
        return VelocitySetpoint(t_s, float(v[0]), float(v[1]), vz_m_s, 0.0)

    def _fail_attempt(self, t_s: float, reason: str) -> tuple[Action, VelocitySetpoint | None]:
        """A landing attempt failed: act as ``land_strictness`` says, then step that state."""
        cfg = self._cfg
        n = self._attempt + 1
        if cfg.land_strictness is LandStrictness.LAND_ANYWAY:
            self._reset_generator()
            self._enter(State.AUTOPILOT_LAND, f"landing attempt {n} failed ({reason}); "
                                              f"land_anyway: the autopilot lands where it is")
            self._autopilot_land_sent = True
            return Action.LAND, None
        if cfg.land_strictness is LandStrictness.HOVER:
            self._enter_hold(t_s, f"landing attempt {n} failed ({reason}); hover")
            return Action.HOLD, None
        self._attempt = n
        self._retry_after_abort = n <= cfg.land_retries
        then = (f"retry {n} of {cfg.land_retries}" if self._retry_after_abort else
                f"no retries left (land_retries {cfg.land_retries}): will hold above the robot")
        self._command_generator(self._abort_setpoint())
        self._enter(State.LAND_ABORT, f"landing attempt {n} failed ({reason}); climbing to "
                                      f"{cfg.abort_height_m} m, {then}")
        return Action.SEND_VELOCITY, self._coast_setpoint(t_s)

    def _step_abort(self, t_s: float, g: GeneratorOutput,
                    seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        if not seen:
            return self._start_loss(t_s, State.LAND_ABORT)
        assert g.estimated is not None
        reached = abs(g.estimated.z_m - self._cfg.abort_height_m) < _ABORT_REACHED_TOLERANCE_M \
            and g.status is GeneratorStatus.HOLDING
        if reached:
            if self._retry_after_abort:
                self._retry_after_abort = False
                self._enter_align(f"at the abort height: realigning (retry {self._attempt} of "
                                  f"{self._cfg.land_retries})")
            else:
                self._enter(State.GOTO, f"at the abort height: holding "
                                        f"{self._abort_setpoint().as_dict()} above the robot")
        return self._send(g)

    # -- target loss --------------------------------------------------------------------------
    def _predict_from_estimate(self, t_s: float) -> _Prediction | None:
        """Where the pattern is now, from the newest estimate moved on by its age."""
        est = self._est
        if est is None:
            return None
        p = est.pattern_in_stabilized
        pred = _Prediction(np.array([p.x_m, p.y_m]), self._robot_velocity_s(),
                           est.uav_in_pattern.z_m)
        pred.advance(max(t_s - est.t_s, 0.0), self._u_s, self._wz)
        return pred

    def _start_loss(self, t_s: float, resume: State) -> tuple[Action, VelocitySetpoint | None]:
        self._resume = resume
        self._lost_t0 = t_s
        self._prediction = self._predict_from_estimate(t_s)
        if self._est is not None:
            seen_ago = f"last seen {max(t_s - self._est.t_s, 0.0):.2f} s ago"
        else:  # pragma: no cover - GoTo/Land need an estimate
            seen_ago = "never seen"
        self._enter(State.LOST_COAST, f"pattern lost ({seen_ago}) in {resume.value}: coasting "
                                      f"for {self._cfg.coast_s} s")
        return Action.SEND_VELOCITY, self._coast_setpoint(t_s)

    def _step_lost(self, t_s: float, g: GeneratorOutput,
                   seen: bool) -> tuple[Action, VelocitySetpoint | None]:
        cfg = self._cfg
        if seen:
            resume = self._resume
            lost_s = t_s - self._lost_t0
            self._prediction = None
            if self._target is not None:
                self._gen.command(self._target)  # replan from where the UAV now is
            if resume is State.LAND_ALIGN:
                self._aligned_since = None
            self._enter(resume, f"pattern regained after {lost_s:.2f} s: resuming")
            return self._send(g)
        if self._state is State.LOST_COAST:
            if t_s - self._lost_t0 <= cfg.coast_s:
                return Action.SEND_VELOCITY, self._coast_setpoint(t_s)
            self._search_t0 = t_s
            self._enter(State.LOST_SEARCH, f"searching for at most {cfg.search_s} s towards the "
                                           f"robot's predicted position, climbing to "
                                           f"{cfg.search_height_m} m")
        if t_s - self._search_t0 > cfg.search_s:
            return self._give_up(t_s)
        return Action.SEND_VELOCITY, self._search_setpoint(t_s)

    def _search_setpoint(self, t_s: float) -> VelocitySetpoint:
        cfg = self._cfg
        pred = self._prediction
        if pred is None:  # pragma: no cover - only without any estimate ever
            return VelocitySetpoint(t_s, 0.0, 0.0, cfg.search_climb_m_s, 0.0)
        approach = _norm_capped(cfg.search_gain_per_s * pred.r_s, cfg.search_speed_m_s)
        v = _norm_capped(pred.v_s + approach, cfg.search_max_speed_m_s)
        vz = cfg.search_climb_m_s if pred.height_m < cfg.search_height_m else 0.0
        return VelocitySetpoint(t_s, float(v[0]), float(v[1]), vz, 0.0)

    def _give_up(self, t_s: float) -> tuple[Action, VelocitySetpoint | None]:
        cfg = self._cfg
        lost_s = t_s - self._lost_t0
        why = f"target lost for {lost_s:.1f} s: search gave up"
        self._prediction = None
        if cfg.failsafe is Failsafe.TELEOPERATED:
            self._event(f"{why}; failsafe: control handed back to the operator")
            self._set_mode(Mode.TELEOPERATED, t_s, "failsafe")
            return self._step_teleop(t_s)
        self._reset_generator()
        self._enter(State.FAILSAFE, f"{why}; failsafe: hovering (autopilot position hold)")
        return Action.HOLD, None
