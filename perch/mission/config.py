"""Every threshold of the high-level controller in one validated :class:`MissionConfig`.

The defaults suit the paper's system: a ~0.5 m platform (Table 1's pattern) on
a Jackal, a 69 x 42 deg camera, markers seen from ~0.23 m to ~4 m (section 5.2).
A file or mapping (YAML, TOML or JSON) may override any subset of the fields::

    land_xy_error_m: 0.05
    land_strictness: hover
    failsafe: teleoperated

Unknown keys, wrong types, NaN and impossible values (and inconsistent pairs,
e.g. a search height above the highest altitude markers are seen at) are
refused with a :class:`MissionConfigError` naming the field and the value.
``docs/mission.md`` maps the landing fields to ArduPilot's ``PLND_*``
parameters and to PX4's precision-land phases.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from perch.checks import finite_number, whole_number
from perch.configfile import load_config
from perch.errors import ConfigError
from perch.mission.takeoff import TAKEOFF_TOLERANCE_M

__all__ = [
    "Failsafe",
    "LandStrictness",
    "MissionConfig",
    "MissionConfigError",
    "load_mission_config",
]


class MissionConfigError(ConfigError):
    """An impossible or unknown mission parameter; the message names the field."""


class LandStrictness(enum.Enum):
    """What a failed landing attempt does (ArduPilot ``PLND_STRICT``).

    - ``RETRY`` (``PLND_STRICT = 1``, perch's default): climb back to
      ``abort_height_m`` above the robot and realign, up to ``land_retries``
      times; then hold above the robot.
    - ``LAND_ANYWAY`` (``PLND_STRICT = 0``): hand over to the autopilot's own
      landing, straight down where the UAV is (on a moving robot: likely beside it).
    - ``HOVER`` (``PLND_STRICT = 2``): stop and hold where the UAV is, no retry.
    """

    RETRY = "retry"
    LAND_ANYWAY = "land_anyway"
    HOVER = "hover"


class Failsafe(enum.Enum):
    """What the UAV does after the target-loss search gave up.

    - ``HOVER``: the autopilot holds position (autonomous mode, state ``failsafe``).
    - ``TELEOPERATED``: hand control back to the operator: teleoperated mode,
      zero speed until a Teleop set-point arrives.
    - ``LAND``: the autopilot's own landing where the UAV is (state
      ``autopilot_land``; ArduPilot's precision-landing failsafe "land vertically",
      PX4's ``Fallback``): beside the robot, not on it, but on the ground.
    """

    HOVER = "hover"
    TELEOPERATED = "teleoperated"
    LAND = "land"


@dataclass(frozen=True)
class MissionConfig:
    """Limits and thresholds of :class:`perch.mission.controller.HighLevelController`.

    Heights are above the pattern (the commanded view ``T_p_s``) unless said
    otherwise; times in s; speeds in m/s (rad/s for yaw).

    Command limits
    - ``min_height_m`` (0.3): lowest height of a GoTo set-point or a take-off;
      just above the ~0.23 m under which the paper's camera loses the markers.
    - ``max_height_m`` (30): highest take-off height (above the take-off point).
    - ``max_xy_m`` (10): largest |x| and |y| of a GoTo set-point; the pattern
      must stay in view, so a set-point far off the robot is a typing error.
    - ``teleop_max_xy_m_s`` (2.0), ``teleop_max_vz_m_s`` (1.0),
      ``teleop_max_wz_rad_s`` (1.0): teleoperation speeds are clipped to these
      (horizontal: the norm of (vx, vy)); 2 m/s covers a Jackal's top speed.
    - ``teleop_deadman_s`` (0.5): no Teleop set-point for longer than this means
      zero speed (the operator let go, or the link dropped).

    Take-off
    - ``takeoff_tolerance_m`` (0.15): the take-off is complete once the
      autopilot's altitude is within this of the commanded height.
    - ``takeoff_timeout_s`` (30): with no altitude reported, the take-off is
      taken as complete after this long in the air (and failed if still on the ground).

    Estimates
    - ``estimate_max_age_s`` (0.5): an estimate older than this (step time minus
      its image's capture time) never drives the vehicle; 0.5 s is ~7 frames of
      the 14 Hz detector, well above its 70-100 ms latency.
    - ``marker_min_height_m`` (0.35): lowest height at which the markers are
      reliably seen level and centred (paper: 0.23 m at best; with margin for the
      Table 1 pattern and camera): the lowest alignment height.
    - ``marker_max_height_m`` (4.0): highest height markers are seen at (section
      5.2); a GoTo above it is refused, and the search never climbs past it.

    Landing (section 5.4 (b); ArduPilot AC_PrecLand, PX4 precision land)
    - ``land_x_m``, ``land_y_m`` (0, 0): where on the pattern to land (the red
      cross, the platform's centre).
    - ``land_align_max_height_m`` (2.0): alignment happens at the current
      set-point's height, at least ``final_gate_height_m`` and capped at this (the
      paper aligned at 1.5 m); after the pattern was lost during the alignment and
      regained higher up (the search climbs as the view needs), at that height.
    - ``land_xy_error_m`` (0.08), ``land_yaw_error_deg`` (5), ``land_dwell_s``
      (1.5): descent starts after the dwell time in which the horizontal
      distance to the landing point has an RMS under ``land_xy_error_m`` (none
      past ``descent_xy_max_m``, the newest under ``land_xy_error_m``) and the
      yaw error stays under ``land_yaw_error_deg``.
    - ``descent_xy_max_m`` (0.15, like ``PLND_XY_DIST_MAX``): the descent pauses
      (height held) while the horizontal error exceeds this, and resumes once it
      is back under ``land_xy_error_m``; the final phase (from
      ``final_gate_height_m``) is entered only while the descent is not paused.
    - ``abort_xy_error_m`` (0.4): a horizontal error past this during the descent
      fails the attempt (the robot accelerated away, a gust).
    - ``descent_lost_s`` (0.5): the pattern unseen for longer than this during the
      centred descent fails the attempt (until then the UAV holds its height and
      steers to the predicted landing point, see ``blind_max_speed_m_s``).
    - ``final_descent_speed_m_s`` (0.5, ArduPilot's ``LAND_SPEED``): committed
      descent speed from ``final_gate_height_m``; ~0.7 s from 0.5 m to the
      touchdown, so a gust has little time to push the UAV off (0.3 m/s: more
      landings off-centre, ``docs/evaluation.md``).
    - ``final_xy_max_m`` (0.08), ``final_lookahead_s`` (0.5): in the final
      phase the descent speed is ``final_descent_speed_m_s`` while the
      horizontal error ``final_lookahead_s`` ahead (the offset to the landing
      point, estimated or predicted while unseen, moved on by the UAV's
      velocity relative to the robot) is under half of ``final_xy_max_m``; it
      falls linearly to zero (height held, still centring) at
      ``final_xy_max_m``: a gust at the last moment delays the touchdown
      instead of moving it off-centre.
    - ``final_commit_height_m`` (0.25, like PX4's ``PLD_FAPPR_ALT`` and ArduPilot's
      ``PLND_ALT_CUTOFF``): below this height of the camera above the pattern
      (estimated, or dead-reckoned from the last estimate while unseen) the final
      descent no longer waits for the horizontal error: the legs are about to
      touch (the default vehicle's camera is 0.15 m above its feet), the pattern
      is out of the camera's view, and holding there only lets the wind push the
      UAV further while it cannot see. It still steers while it descends.
    - ``final_gate_height_m`` (0.5), ``final_backups_max`` (3): the descent's goal
      is ``final_gate_height_m``, where the pattern stays in view with the UAV
      tilted into a strong wind and some centimetres off-centre (at 0.35 m a 9 deg
      tilt and 9 cm of offset put the Table 1 pattern out of the image). The final
      phase starts there once the horizontal error is under 0.75 of
      ``final_xy_max_m`` both now and ``final_lookahead_s`` ahead (centred and
      slow); then it descends without a pause. Below the gate and above
      ``final_commit_height_m``, an error ahead past ``final_xy_max_m`` backs the
      final descent up: the UAV climbs back to ``final_gate_height_m`` (2 1/s x the
      height below it, at most ``final_descent_speed_m_s``) and re-centres with the
      pattern in view, rather than holding where it cannot see; at the gate, and
      once ``final_backups_max`` back-ups of an attempt are used, the final phase
      holds while off-centre instead (until ``final_timeout_s``). A backed-up UAV
      starts the final phase again only from the gate (centred below it, it climbs on).
      ``final_backups_max`` 0: the final phase holds throughout (the behaviour
      before; with ``final_gate_height_m`` equal to ``marker_min_height_m`` it
      starts as before too).
    - ``blind_max_speed_m_s`` (0.5): while the pattern is unseen during the
      descent or the final phase, the UAV steers (at most this fast on top of the
      robot's velocity) towards where the landing point is predicted from the
      last estimate and its own measured motion.
    - ``land_gain_schedule`` (true), ``land_kp_xy_per_s`` (1.5),
      ``land_ki_xy_per_s2`` (0.8), ``land_kd_xy`` (0.3): while landing (``land_align``,
      ``land_descend``, ``land_final``, ``land_abort``, and a target loss during
      them) the generator's horizontal (x, y) PI gains are raised to at least
      these, with ``land_kd_xy`` (dimensionless, >= 0; 0: none) of damping on the
      UAV's measured velocity relative to the robot
      (:meth:`perch.control.generator.SetpointGenerator.set_gains`); Table 2's (kp
      0.4 /s, ki 0.14 /s^2, no damping) remain the gains of every other state.
      Table 2's loop is too slow to hold the UAV within a few centimetres in gusty
      wind, and the stiffer loop rings around the autopilot's velocity lag without
      the damping (``docs/mission.md``, "Landing in wind"; ``docs/control.md``,
      "Damping").
    - ``final_handoff_xy_m`` (0.0: off): in the final phase, once the horizontal
      error, now and ``final_lookahead_s`` ahead, is under this (centred and slow), or
      at ``final_timeout_s``, hand the rest of the
      landing to the autopilot's own (``autopilot_land``: PX4 AUTO.LAND, whose land
      detector then sees its own landing; perch's horizontal corrections on the
      ground kept PX4's thrust up, so it never reported landed).
    - ``final_commit_latch`` (false): once below ``final_commit_height_m`` the final
      phase stays committed (full descent speed) even if the height read later rises
      above it again (PX4's estimated height rose 0.13 m with the UAV standing on the
      platform, and the final phase held its height on the ground).
    - ``final_timeout_s`` (3.0): no touchdown within this of the final phase's
      start fails the attempt (ArduPilot's blind-descent ``PLND_TIMEOUT``); it counts
      again from when the UAV goes below ``final_commit_height_m``, so that a descent
      held off-centre is never aborted with the legs about to touch.
    - ``abort_height_m`` (1.5): safe height above the robot an aborted attempt
      climbs back to (the paper's approach set-point ``p_a``).
    - ``land_retries`` (2, like ``PLND_RET_MAX``): realignments after failed
      attempts before giving up (holding above the robot).
    - ``land_strictness`` (``retry``, like ``PLND_STRICT``): see :class:`LandStrictness`.

    Target loss (the paper's section 5.2 future work; PX4's search phase)
    - ``coast_s`` (0.7): after the estimate went stale, keep the last speed
      set-point (height held) for this long: a short occlusion or a missed
      detection costs nothing.
    - ``search_s`` (6.0): then search for at most this long: fly towards where
      the robot is predicted (last seen + its estimated velocity x time), climbing.
    - ``search_speed_m_s`` (1.0): approach speed on top of the robot's velocity.
    - ``search_gain_per_s`` (1.0): approach speed per metre of predicted offset,
      capped at ``search_speed_m_s``.
    - ``search_max_speed_m_s`` (3.0): cap of the total horizontal search speed.
    - ``search_climb_m_s`` (0.4), ``search_height_m`` (3.5): climb at this speed
      as far as the view needs to cover where the robot may be (below), at most
      to this height (the view widens with height; below ``marker_max_height_m``).
    - ``search_robot_accel_m_s2`` (0.1), ``search_robot_max_speed_m_s`` (2.5):
      the acceleration (any direction) the robot is assumed to keep up while it
      is not seen, and its top speed: how fast the uncertainty of its predicted
      position grows (:class:`perch.mission.prediction.PredictionUncertainty`).
    - ``search_robot_accel_tau_s`` (1.0): a robot lost while speeding up or
      slowing down (the target filter's constant-acceleration fit,
      :attr:`perch.control.target.TargetMotion.along_track_accel_m_s2`) is predicted
      from the fit's velocity (the filter's own lags 0.23 s times the acceleration)
      to go on doing so, its acceleration fading as ``exp(-t / tau)`` (a robot
      accelerating from rest to its cruise speed), up to ``search_robot_max_speed_m_s``;
      before, the prediction kept the lagging velocity of the moment it was lost, and
      the search fell behind a robot speeding away.
    - ``search_robot_accel_min_m_s2`` (0.5): an acceleration along the track under
      this is taken as none: the estimates' noise makes one of about 0.1 m/s^2
      (median; 0.4 at most) on a robot at a steady speed, straight or on a 6 m
      circle (2 cm estimates at 14 Hz, ``target.accel_window_s`` 1 s).
    - ``search_motion_memory_s`` (4.0: a blind final phase, 3 s, and an abort): a
      loss within this of the target filter's last ready estimate, after the filter
      restarted (a gap or outliers, e.g. low over the platform), searches with that
      estimate's motion (its velocity's
      1-sigma grown by ``search_robot_accel_m_s2`` over its age) instead of taking
      the robot as stopped with its whole speed uncertain.
    - ``search_give_up_view_fraction`` (0.5): the search gives up once the view at
      ``search_height_m`` covers less than this fraction of that uncertainty's
      radius (or after ``search_s``); docs/mission.md, "Target loss". At 0.5 the
      view still holds about 12 % of a 2-D Gaussian whose 1-sigma is the radius:
      hovering instead is certain loss of a moving robot. 1.0 gives up as soon as
      the view no longer covers the whole 1-sigma disc (39 %).
    - ``failsafe`` (``hover``): what the UAV does when the search gives up; see
      :class:`Failsafe`.
    """

    min_height_m: float = 0.3
    max_height_m: float = 30.0
    max_xy_m: float = 10.0
    teleop_max_xy_m_s: float = 2.0
    teleop_max_vz_m_s: float = 1.0
    teleop_max_wz_rad_s: float = 1.0
    teleop_deadman_s: float = 0.5
    takeoff_tolerance_m: float = TAKEOFF_TOLERANCE_M
    takeoff_timeout_s: float = 30.0
    estimate_max_age_s: float = 0.5
    marker_min_height_m: float = 0.35
    marker_max_height_m: float = 4.0
    land_x_m: float = 0.0
    land_y_m: float = 0.0
    land_align_max_height_m: float = 2.0
    land_xy_error_m: float = 0.08
    land_yaw_error_deg: float = 5.0
    land_dwell_s: float = 1.5
    descent_xy_max_m: float = 0.15
    abort_xy_error_m: float = 0.4
    descent_lost_s: float = 0.5
    final_descent_speed_m_s: float = 0.5
    final_xy_max_m: float = 0.08
    final_lookahead_s: float = 0.5
    final_commit_height_m: float = 0.25
    final_gate_height_m: float = 0.5
    final_backups_max: int = 3
    final_handoff_xy_m: float = 0.0
    final_commit_latch: bool = False
    blind_max_speed_m_s: float = 0.5
    land_gain_schedule: bool = True
    land_kp_xy_per_s: float = 1.5
    land_ki_xy_per_s2: float = 0.8
    land_kd_xy: float = 0.3
    final_timeout_s: float = 3.0
    abort_height_m: float = 1.5
    land_retries: int = 2
    land_strictness: LandStrictness = LandStrictness.RETRY
    coast_s: float = 0.7
    search_s: float = 6.0
    search_speed_m_s: float = 1.0
    search_gain_per_s: float = 1.0
    search_max_speed_m_s: float = 3.0
    search_climb_m_s: float = 0.4
    search_height_m: float = 3.5
    search_robot_accel_m_s2: float = 0.1
    search_robot_max_speed_m_s: float = 2.5
    search_give_up_view_fraction: float = 0.5
    search_robot_accel_tau_s: float = 1.0
    search_robot_accel_min_m_s2: float = 0.5
    search_motion_memory_s: float = 4.0
    failsafe: Failsafe = Failsafe.HOVER

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "land_strictness":
                _coerce_enum(self, f.name, LandStrictness, value)
            elif f.name == "failsafe":
                _coerce_enum(self, f.name, Failsafe, value)
            elif f.name in ("land_gain_schedule", "final_commit_latch"):
                if not isinstance(value, bool):
                    raise MissionConfigError(
                        f"{f.name} must be true or false, got {value!r}")
            elif f.name in ("land_retries", "final_backups_max"):
                whole_number(f.name, value, MissionConfigError, minimum=0)
            else:
                finite_number(f.name, value, MissionConfigError)
                if f.name in ("land_x_m", "land_y_m"):
                    continue
                if f.name in ("final_handoff_xy_m", "land_kd_xy") and value == 0.0:
                    continue  # off
                if value <= 0.0:
                    raise MissionConfigError(f"{f.name} must be > 0, got {value!r}")
        self._check_order()

    def _check_order(self) -> None:
        """Pairs that must be ordered; each error names both fields and values."""
        pairs = [
            ("min_height_m", "marker_max_height_m"),
            ("min_height_m", "max_height_m"),
            ("marker_min_height_m", "marker_max_height_m"),
            ("marker_min_height_m", "abort_height_m"),
            ("final_commit_height_m", "marker_min_height_m"),
            ("marker_min_height_m", "final_gate_height_m"),
            ("final_gate_height_m", "abort_height_m"),
            ("final_gate_height_m", "land_align_max_height_m"),
            ("abort_height_m", "marker_max_height_m"),
            ("marker_min_height_m", "land_align_max_height_m"),
            ("land_align_max_height_m", "marker_max_height_m"),
            ("search_height_m", "marker_max_height_m"),
            ("land_xy_error_m", "descent_xy_max_m"),
            ("descent_xy_max_m", "abort_xy_error_m"),
            ("search_speed_m_s", "search_max_speed_m_s"),
            ("final_handoff_xy_m", "final_xy_max_m"),
        ]
        for low, high in pairs:
            a, b = getattr(self, low), getattr(self, high)
            if a > b:
                raise MissionConfigError(f"{low} ({a!r}) must be <= {high} ({b!r})")
        for name in ("land_x_m", "land_y_m"):
            if abs(getattr(self, name)) > self.max_xy_m:
                raise MissionConfigError(f"|{name}| ({getattr(self, name)!r}) must be <= "
                                         f"max_xy_m ({self.max_xy_m!r})")

    @property
    def land_yaw_error_rad(self) -> float:
        """``land_yaw_error_deg`` in radians."""
        return math.radians(self.land_yaw_error_deg)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (enums as their string values), the layout :meth:`from_dict` reads."""
        out = asdict(self)
        out["land_strictness"] = self.land_strictness.value
        out["failsafe"] = self.failsafe.value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MissionConfig:
        """Defaults overridden by ``data``; unknown keys raise :class:`MissionConfigError`."""
        if not isinstance(data, Mapping):
            raise MissionConfigError(f"mission config must be a mapping, got {data!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MissionConfigError(
                f"unknown mission config key(s) {unknown}; known: {sorted(known)}")
        return cls(**dict(data))


def _coerce_enum(config: MissionConfig, name: str, kind: type[enum.Enum], value: Any) -> None:
    """Accept an enum member or its string value (from a file); refuse anything else."""
    if isinstance(value, kind):
        return
    try:
        member = kind(value)
    except ValueError:
        raise MissionConfigError(f"{name} must be one of {[m.value for m in kind]}, "
                                 f"got {value!r}") from None
    object.__setattr__(config, name, member)


def load_mission_config(path: str | Path) -> MissionConfig:
    """Read a :class:`MissionConfig` from a ``.yaml``/``.yml``, ``.toml`` or ``.json`` file.

    Raises :class:`MissionConfigError` (naming the file) on a parse error, an
    unknown extension or key, or an impossible value; ``OSError`` if unreadable.
    """
    return load_config(path, MissionConfig.from_dict, MissionConfigError)
