"""The landing sequence: align, descend, final, abort, retry (``land_*`` states).

As ArduPilot's precision landing splits it, this unit decides and the controller
acts: every call returns a :class:`~perch.mission.states.Decision` (what to send,
the generator's new set-point, the state entered and why). Its input each step is
a :class:`LandingInput` (the time, the generator's output, whether the pattern was
seen, the UAV's own motion); its state is :attr:`LandingSequence.phase`, one small
frozen dataclass per landing state holding only what that state needs, replaced
on every entry (so nothing of a previous phase leaks into the next):

- :class:`Aligning` (``land_align``): since when the errors are under their thresholds;
- :class:`Descending` (``land_descend``): paused or not, since when the pattern is unseen;
- :class:`Final` (``land_final``): when the committed final phase began;
- :class:`Aborting` (``land_abort``): whether a retry follows the climb.

Across the phases: the landing point (``land_target``), the failed attempts
since the Land command, and the prediction of the landing point while the pattern
is unseen during the descent (from the last pose seen, :meth:`observe`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from perch.control import GeneratorOutput, GeneratorStatus
from perch.geometry import wrap_angle
from perch.messages import RelativePose, VelocitySetpoint
from perch.mission.config import LandStrictness, MissionConfig
from perch.mission.guards import Facts, may_enter
from perch.mission.prediction import Prediction, norm_capped
from perch.mission.states import Decision, Fly, State

__all__ = ["Aborting", "Aligning", "Descending", "Final", "LandingInput", "LandingSequence",
           "Phase"]

#: The final phase starts centred and slow: the error now and ``final_lookahead_s`` ahead
#: under this share of ``final_xy_max_m`` (a back-up needs the error ahead past all of it).
_FINAL_ENTRY_XY_SHARE = 0.75
#: A back-up's climb is at the final gate once within this (m) of its height.
_GATE_REACHED_TOLERANCE_M = 0.05
#: A back-up's climb speed per m below the final gate (1/s; at most final_descent_speed_m_s).
_BACKUP_CLIMB_GAIN_PER_S = 2.0
#: The abort climb is done once the estimated height is within this (m) of its goal.
_ABORT_REACHED_TOLERANCE_M = 0.1


@dataclass(frozen=True)
class Aligning:
    """``land_align``: the samples (t s, horizontal error m) since the last one past
    ``descent_xy_max_m`` or ``land_yaw_error_deg`` (or the pattern's loss), the oldest
    at most ``land_dwell_s`` before the newest but one."""

    samples: deque[tuple[float, float]] = field(default_factory=deque)


@dataclass(frozen=True)
class Descending:
    """``land_descend``: the descent paused (height held); since when the pattern is
    unseen; ``backed_up``: entered from the final phase, climbing back to
    ``final_gate_height_m`` (blind: at ``final_descent_speed_m_s``)."""

    paused: bool = False
    lost_since_s: float | None = None
    backed_up: bool = False


@dataclass(frozen=True)
class Final:
    """``land_final``: when (s) the final descent began, and when it went below
    ``final_commit_height_m`` (None: not yet); ``final_timeout_s`` counts from the
    later of the two."""

    t0_s: float
    committed_t_s: float | None = None


@dataclass(frozen=True)
class Aborting:
    """``land_abort``: whether the landing is retried once at the abort height."""

    retry: bool


Phase = Aligning | Descending | Final | Aborting


@dataclass(frozen=True)
class LandingInput:
    """One step's input: ``t_s`` (s); the generator's output ``g`` (its
    ``estimated`` pose is ``T_p_s``, latency-compensated); ``seen``: a fresh estimate
    drove the generator; ``u_s``: the UAV's velocity (x, y, z) m/s in ``s``;
    ``wz_rad_s``: its yaw rate; ``robot_v_s``: the robot's velocity (x, y) m/s in
    ``s`` (of its point under the UAV: the generator's estimate,
    :meth:`perch.control.SetpointGenerator.robot_velocity_s`); ``kp_xy_per_s``: the
    generator's horizontal proportional gain now."""

    t_s: float
    g: GeneratorOutput
    seen: bool
    u_s: np.ndarray
    wz_rad_s: float
    robot_v_s: np.ndarray
    kp_xy_per_s: float


def _final_speed_fraction(xy_error_m: float, xy_max_m: float) -> float:
    """Share of the final descent speed flown at a horizontal error: all of it up to
    half of ``xy_max_m``, falling linearly to none (height held) at ``xy_max_m``."""
    return min(max(2.0 - 2.0 * xy_error_m / xy_max_m, 0.0), 1.0)


class LandingSequence:
    """Align, descend, final, abort and retry for one Land command at a time."""

    def __init__(self, config: MissionConfig) -> None:
        self._cfg = config
        self.land_target = RelativePose(0.0, 0.0, 1.5, 0.0)
        self.attempt = 0  # failed attempts since the last Land command
        self.backups = 0  # final descents backed up in this attempt
        self._backups_spent = False  # said that they are used up (this attempt)
        self.phase: Phase | None = None  # None: no landing in progress
        self._blind: Prediction | None = None  # the landing point while unseen, descending
        self._last_seen: tuple[float, RelativePose] | None = None  # (t_s, generator's T_p_s)

    # -- what the controller starts, ends and observes --------------------------------
    def begin(self, land_target: RelativePose, why: str, in_view: bool) -> Decision:
        """A Land command (``in_view``: a fresh estimate is kept): align over
        ``land_target`` (attempt 0)."""
        self.land_target = land_target
        self.attempt = 0
        return self._align(why, in_view)

    def abort(self) -> RelativePose:
        """AbortLanding: climb to the abort height, no retry; the generator's set-point."""
        self.phase = Aborting(retry=False)
        return self.abort_setpoint()

    def resume(self, state: State) -> None:
        """The pattern is regained and ``state`` resumes (the alignment's dwell restarts)."""
        if state is State.LAND_ALIGN:
            self.phase = Aligning()

    def realign_at(self, height_m: float) -> RelativePose:
        """The pattern was regained at ``height_m`` during the alignment (the search
        climbed as the view needed): align there from now on if it is higher, up to
        ``land_align_max_height_m``, rather than go back down to where the pattern was
        lost. The landing point, raised or not."""
        lt = self.land_target
        h = min(max(lt.z_m, height_m), max(lt.z_m, self._cfg.land_align_max_height_m))
        self.land_target = replace(lt, z_m=h)
        return self.land_target

    def lose(self) -> Decision:
        """The pattern is lost in ``land_align`` or ``land_abort``: the dwell restarts."""
        if isinstance(self.phase, Aligning):
            self.phase = Aligning()
        return Decision(Fly.LOSE)

    def end(self) -> None:
        """The landing is over (another state than a landing or a loss during one)."""
        self.phase = None

    @property
    def retrying(self) -> bool:
        """In ``land_abort`` with a retry to follow."""
        return isinstance(self.phase, Aborting) and self.phase.retry

    def abort_setpoint(self) -> RelativePose:
        lt = self.land_target
        return RelativePose(lt.x_m, lt.y_m, self._cfg.abort_height_m, lt.yaw_rad)

    def observe(self, t_s: float, dt_s: float, g: GeneratorOutput, seen: bool,
                descending: bool, u_s: np.ndarray, wz_rad_s: float) -> None:
        """Every step: keep the last pose seen, move the blind prediction on while
        ``descending`` (``land_descend``, ``land_final``), drop it otherwise."""
        if seen and g.estimated is not None:
            self._blind = None
            self._last_seen = (t_s, g.estimated)
        elif self._blind is not None:
            if descending:
                self._blind.advance(dt_s, u_s, wz_rad_s)
            else:
                self._blind = None

    # -- the steps ----------------------------------------------------------------------
    def _align(self, why: str, in_view: bool) -> Decision:
        self.phase = Aligning()
        self.backups = 0
        self._backups_spent = False
        return Decision(Fly.GENERATOR, generator_target=self.land_target, enter=State.LAND_ALIGN,
                        why=why, pattern_in_view=in_view)

    def _errors(self, g: GeneratorOutput) -> tuple[float, float, float]:
        """(horizontal distance to the landing point m, |yaw error| rad, height m)."""
        assert g.estimated is not None
        e, lt = g.estimated, self.land_target
        return (math.hypot(e.x_m - lt.x_m, e.y_m - lt.y_m),
                abs(float(wrap_angle(e.yaw_rad - lt.yaw_rad))), e.z_m)

    def step_align(self, inp: LandingInput) -> Decision:
        phase = self.phase
        assert isinstance(phase, Aligning)
        if not inp.seen:
            return self.lose()
        cfg, t_s = self._cfg, inp.t_s
        xy, yaw, _ = self._errors(inp.g)
        if not (xy <= cfg.descent_xy_max_m and yaw < cfg.land_yaw_error_rad):
            self.phase = Aligning()  # the dwell starts again
            return Decision(Fly.GENERATOR)
        samples = phase.samples
        samples.append((t_s, xy))
        while len(samples) > 2 and t_s - samples[1][0] >= cfg.land_dwell_s:
            samples.popleft()  # the window: the newest land_dwell_s (and one before)
        aligned_s = t_s - samples[0][0]
        rms_m = math.sqrt(sum(e * e for _, e in samples) / len(samples))
        if rms_m >= cfg.land_xy_error_m or xy >= cfg.land_xy_error_m \
                or not may_enter(State.LAND_DESCEND, Facts(cfg, aligned_s=aligned_s)):
            return Decision(Fly.GENERATOR)
        lt = self.land_target
        self.phase = Descending()
        return Decision(Fly.GENERATOR, enter=State.LAND_DESCEND, aligned_s=aligned_s,
                        generator_target=RelativePose(lt.x_m, lt.y_m, cfg.final_gate_height_m,
                                                      lt.yaw_rad),
                        why=f"landing accepted: aligned for {cfg.land_dwell_s} s (horizontal "
                            f"error RMS {rms_m:.3f} m < land_xy_error_m "
                            f"{cfg.land_xy_error_m} m, none past descent_xy_max_m "
                            f"{cfg.descent_xy_max_m} m; yaw within {cfg.land_yaw_error_deg} "
                            f"deg; now {xy:.3f} m, {math.degrees(yaw):.1f} deg); descending")

    def step_descend(self, inp: LandingInput) -> Decision:
        phase = self.phase
        assert isinstance(phase, Descending)
        cfg, t_s = self._cfg, inp.t_s
        if not inp.seen:
            if phase.lost_since_s is None:
                phase = self.phase = replace(phase, lost_since_s=t_s)
            assert phase.lost_since_s is not None
            if t_s - phase.lost_since_s > cfg.descent_lost_s:
                return self._fail(f"pattern lost for more than {cfg.descent_lost_s} s during "
                                  f"the descent")
            sp = self._blind_setpoint(inp, 0.0)
            if phase.backed_up and self._blind is not None \
                    and self._blind.height_m < cfg.final_gate_height_m:
                sp = replace(sp, vz_m_s=cfg.final_descent_speed_m_s)  # back to the view
            return Decision(Fly.SETPOINT, sp)
        phase = self.phase = replace(phase, lost_since_s=None)
        xy, _, h = self._errors(inp.g)
        lt = self.land_target
        if xy > cfg.abort_xy_error_m:
            return self._fail(f"horizontal error {xy:.3f} m > abort_xy_error_m "
                              f"{cfg.abort_xy_error_m} m during the descent")
        if phase.backed_up and h < cfg.final_gate_height_m - _GATE_REACHED_TOLERANCE_M:
            # backed up below the gate: climb back to it briskly (the generator's
            # height loop is slow, and the view shrinks the lower it is), centring
            # as the generator says; the final phase starts again from the gate only
            assert inp.g.setpoint is not None
            vz = min(cfg.final_descent_speed_m_s,
                     _BACKUP_CLIMB_GAIN_PER_S * (cfg.final_gate_height_m - h))
            return Decision(Fly.SETPOINT, replace(inp.g.setpoint, vz_m_s=vz))
        # The committed final phase only starts centred: off-centre (past
        # descent_xy_max_m, or paused and not yet back under land_xy_error_m) the
        # height is held and the UAV re-centres while it still sees the pattern.
        centred = xy < cfg.land_xy_error_m if phase.paused else xy <= cfg.descent_xy_max_m
        if cfg.final_backups_max > 0:  # and centred and slow, as the final phase needs
            assert inp.g.estimated is not None
            r_s = self._offset_s(inp.g.estimated)
            ahead = float(np.hypot(*self._ahead_s(inp, r_s)))
            centred = centred and max(ahead, float(np.hypot(*r_s))) \
                < _FINAL_ENTRY_XY_SHARE * cfg.final_xy_max_m
        if centred and may_enter(State.LAND_FINAL, Facts(cfg, height_m=h)):
            self.phase = Final(t_s)
            final = self.step_final(inp)
            if final.enter is State.AUTOPILOT_LAND:  # centred already: handed off at once
                return final
            return replace(final, enter=State.LAND_FINAL, height_m=h,
                           why=f"height {h:.2f} m, centred: final descent at "
                               f"{cfg.final_descent_speed_m_s} m/s")
        if phase.backed_up:
            phase = self.phase = replace(phase, backed_up=False)  # at the gate
        if phase.paused and xy < cfg.land_xy_error_m:
            self.phase = Descending(paused=False)
            return Decision(Fly.GENERATOR, events=(f"descent resumed: horizontal error "
                                                   f"{xy:.3f} m",),
                            generator_target=RelativePose(lt.x_m, lt.y_m,
                                                          cfg.final_gate_height_m, lt.yaw_rad))
        if not phase.paused and xy > cfg.descent_xy_max_m:
            self.phase = Descending(paused=True)
            return Decision(Fly.GENERATOR, events=(f"descent paused: horizontal error {xy:.3f} "
                                                   f"m > descent_xy_max_m "
                                                   f"{cfg.descent_xy_max_m} m",),
                            generator_target=RelativePose(lt.x_m, lt.y_m, h, lt.yaw_rad))
        return Decision(Fly.GENERATOR)

    def step_final(self, inp: LandingInput) -> Decision:
        phase = self.phase
        assert isinstance(phase, Final)
        cfg, t_s = self._cfg, inp.t_s
        height_m: float | None
        if not inp.seen:  # steer to the predicted landing point
            sp = self._blind_setpoint(inp, 0.0)
            r_s = self._blind.r_s if self._blind is not None else np.zeros(2)
            height_m = self._blind.height_m if self._blind is not None else None
        else:  # keep centring on the pose
            g = inp.g
            assert g.setpoint is not None and g.estimated is not None
            sp = g.setpoint
            r_s = self._offset_s(g.estimated)
            height_m = g.estimated.z_m
        committed = height_m is not None and height_m < cfg.final_commit_height_m
        if cfg.final_commit_latch and phase.committed_t_s is not None:
            committed = True  # once below the commit height, a height read higher later
            # (PX4's estimate rising with the UAV on the platform) does not hold it again
        if committed and phase.committed_t_s is None:
            # the legs are about to touch: the timeout starts again, so that a descent
            # that held off-centre for most of it is not aborted 0.2 m above the platform
            phase = self.phase = replace(phase, committed_t_s=t_s)
        since_s = phase.t0_s if phase.committed_t_s is None else phase.committed_t_s
        timed_out = t_s - since_s > cfg.final_timeout_s
        if timed_out and cfg.final_handoff_xy_m == 0.0:
            return self._fail(f"no touchdown within final_timeout_s {cfg.final_timeout_s} s")
        ahead = self._ahead_s(inp, r_s)
        xy = float(math.hypot(ahead[0], ahead[1]))
        events: tuple[str, ...] = ()
        below_gate = height_m is not None \
            and height_m < cfg.final_gate_height_m - _GATE_REACHED_TOLERANCE_M
        if not committed and cfg.final_backups_max > 0 and xy > cfg.final_xy_max_m \
                and below_gate:  # at the gate the hold below keeps the pattern in view
            if self.backups < cfg.final_backups_max:
                return self._back_up(inp, xy, height_m)
            if not self._backups_spent:  # then the hold below, until final_timeout_s
                self._backups_spent = True
                events = (f"final descent: final_backups_max {cfg.final_backups_max} "
                          f"back-ups used; holding while off-centre ({xy:.3f} m ahead)",)
        # hand-off: centred now and final_lookahead_s ahead (so slow: the autopilot lands
        # where it is when it takes over)
        off = max(xy, float(math.hypot(r_s[0], r_s[1])))
        if cfg.final_handoff_xy_m > 0.0 and (timed_out or off < cfg.final_handoff_xy_m):
            self.phase = None
            why = (f"no touchdown reported within final_timeout_s {cfg.final_timeout_s} s"
                   if timed_out else f"centred ({off:.3f} m now and "
                                     f"{cfg.final_lookahead_s} s ahead < final_handoff_xy_m "
                                     f"{cfg.final_handoff_xy_m} m)")
            return Decision(Fly.LAND, reset_generator=True, enter=State.AUTOPILOT_LAND,
                            why=f"{why}: the autopilot lands the rest")
        fraction = _final_speed_fraction(xy, cfg.final_xy_max_m)
        if committed:
            fraction = 1.0  # the legs are about to touch: no holding blind above them
        vz = -cfg.final_descent_speed_m_s * fraction
        return Decision(Fly.SETPOINT, VelocitySetpoint(t_s, sp.vx_m_s, sp.vy_m_s, vz,
                                                       sp.wz_rad_s), events=events)

    def _ahead_s(self, inp: LandingInput, r_s: np.ndarray) -> np.ndarray:
        """The offset to the landing point ``final_lookahead_s`` ahead: ``r_s`` moved by
        the UAV's velocity relative to the robot, (x, y) m in ``s``."""
        return r_s - (inp.u_s[:2] - inp.robot_v_s) * self._cfg.final_lookahead_s

    def _back_up(self, inp: LandingInput, ahead_m: float, height_m: float | None) -> Decision:
        """The final descent, not yet committed, would land off-centre: climb back to
        ``final_gate_height_m`` and re-centre there with the pattern in view (the
        generator; blind, the prediction steers and the UAV climbs); at most
        ``final_backups_max`` times an attempt (then the final phase holds while
        off-centre, :meth:`step_final`)."""
        cfg = self._cfg
        self.backups += 1
        at = "" if height_m is None else f" at {height_m:.2f} m"
        lt = self.land_target
        self.phase = Descending(paused=True, backed_up=True)
        why = (f"final descent backed up ({self.backups} of {cfg.final_backups_max}): "
               f"horizontal error {ahead_m:.3f} m {cfg.final_lookahead_s} s ahead > "
               f"final_xy_max_m {cfg.final_xy_max_m} m{at}; climbing to "
               f"final_gate_height_m {cfg.final_gate_height_m} m to re-centre in view")
        target = RelativePose(lt.x_m, lt.y_m, cfg.final_gate_height_m, lt.yaw_rad)
        if inp.seen:
            return Decision(Fly.GENERATOR, enter=State.LAND_DESCEND, why=why,
                            generator_target=target, backed_up=True)
        return Decision(Fly.SETPOINT, self._blind_setpoint(inp, cfg.final_descent_speed_m_s),
                        enter=State.LAND_DESCEND, why=why, generator_target=target,
                        backed_up=True)

    def step_abort(self, inp: LandingInput) -> Decision:
        phase = self.phase
        assert isinstance(phase, Aborting)
        if not inp.seen:
            return self.lose()
        g = inp.g
        assert g.estimated is not None
        reached = abs(g.estimated.z_m - self._cfg.abort_height_m) < _ABORT_REACHED_TOLERANCE_M \
            and g.status is GeneratorStatus.HOLDING
        if not reached:
            return Decision(Fly.GENERATOR)
        if phase.retry:
            return self._align(f"at the abort height: realigning (retry {self.attempt} of "
                               f"{self._cfg.land_retries})", inp.seen)
        self.phase = None
        return Decision(Fly.GENERATOR, enter=State.GOTO, pattern_in_view=inp.seen,
                        why=f"at the abort height: holding {self.abort_setpoint().as_dict()} "
                            f"above the robot")

    def _fail(self, reason: str) -> Decision:
        """A landing attempt failed: what ``land_strictness`` says."""
        cfg = self._cfg
        n = self.attempt + 1
        if cfg.land_strictness is LandStrictness.LAND_ANYWAY:
            self.phase = None
            return Decision(Fly.LAND, reset_generator=True, enter=State.AUTOPILOT_LAND,
                            why=f"landing attempt {n} failed ({reason}); land_anyway: the "
                                f"autopilot lands where it is")
        if cfg.land_strictness is LandStrictness.HOVER:
            self.phase = None
            return Decision(Fly.HOLD, enter=State.HOLD,
                            why=f"landing attempt {n} failed ({reason}); hover")
        self.attempt = n
        retry = n <= cfg.land_retries
        self.phase = Aborting(retry)
        then = (f"retry {n} of {cfg.land_retries}" if retry else
                f"no retries left (land_retries {cfg.land_retries}): will hold above the robot")
        return Decision(Fly.COAST, generator_target=self.abort_setpoint(), enter=State.LAND_ABORT,
                        why=f"landing attempt {n} failed ({reason}); climbing to "
                            f"{cfg.abort_height_m} m, {then}")

    def _offset_s(self, uav_in_pattern: RelativePose) -> np.ndarray:
        """The landing point relative to the UAV at ``uav_in_pattern`` (``T_p_s``), in
        ``s`` axes: (x, y) m."""
        lt, e = self.land_target, uav_in_pattern
        c, s = math.cos(-e.yaw_rad), math.sin(-e.yaw_rad)
        dx, dy = lt.x_m - e.x_m, lt.y_m - e.y_m
        return np.array([c * dx - s * dy, s * dx + c * dy])

    def _blind_setpoint(self, inp: LandingInput, vz_m_s: float) -> VelocitySetpoint:
        """Centring on the landing point while the pattern is unseen during a descent.

        The landing point's offset is predicted from the generator's
        latency-compensated pose at the last step the pattern was seen, then
        moved every step by the UAV's own measured velocity against the robot's
        motion the generator feeds forward (its Kalman filter's estimate; ~0 for a
        stopped robot).
        The horizontal speed is that robot motion
        plus the landing's proportional gain times the predicted offset, capped
        at ``blind_max_speed_m_s`` on top of it; no yaw.
        """
        t_s = inp.t_s
        if self._blind is None and self._last_seen is not None:
            t_seen, pose = self._last_seen
            self._blind = Prediction(self._offset_s(pose), inp.robot_v_s.copy(), pose.z_m)
            self._blind.advance(max(t_s - t_seen, 0.0), inp.u_s, inp.wz_rad_s)
        pred = self._blind
        if pred is None:  # pragma: no cover - a landing starts with an estimate
            return VelocitySetpoint(t_s, 0.0, 0.0, vz_m_s, 0.0)
        v = pred.v_s + norm_capped(inp.kp_xy_per_s * pred.r_s, self._cfg.blind_max_speed_m_s)
        return VelocitySetpoint(t_s, float(v[0]), float(v[1]), vz_m_s, 0.0)
