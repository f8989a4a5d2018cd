"""A Jackal-like differential-drive ground robot carrying the landing platform.

Frames (``docs/conventions.md``): world ``w`` is ENU (z up, simulator only).
The robot's ``heading_rad`` is its forward direction in w, counter-clockwise
from w +x. The pattern frame ``p`` sits on top of the platform, at the platform
centre (plus an optional offset), z up, **+y = robot forward**, so p's yaw in w
is ``heading_rad - pi/2`` and p's +x points to the robot's right.

Motion is scripted as a list of segments (:class:`Stop`, :class:`Straight`,
:class:`Arc`, :class:`Circle`, :class:`Waypoints`, :class:`Teleop`), run one
after the other; when the script ends the robot stops. Each segment asks for a
speed and either a path curvature (the path's shape is then kept while the
speed ramps) or a yaw rate; the robot reaches them within its acceleration,
yaw-rate and wheel-speed limits, so transitions are smooth. Segments bounded
by a distance or an angle brake in time to end at the next segment's speed.
The pose is integrated exactly along arcs (unicycle model).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.checks import finite_number, is_finite_number
from perch.errors import ConfigError
from perch.geometry import pattern_yaw_from_robot_heading, wrap_angle

__all__ = [
    "Arc",
    "Circle",
    "Robot",
    "RobotConfig",
    "RobotConfigError",
    "RobotState",
    "Segment",
    "SegmentError",
    "Stop",
    "Straight",
    "Teleop",
    "Waypoints",
    "segments_from_dicts",
]


class RobotConfigError(ConfigError):
    """An unknown or impossible robot parameter; names the field and value."""


class SegmentError(ConfigError):
    """An invalid motion segment; names the segment and the field."""


_ROBOT_NON_NEGATIVE = frozenset({"pattern_offset_x_m", "pattern_offset_y_m"})


@dataclass(frozen=True)
class RobotConfig:
    """Parameters of the ground robot (SI units); defaults from a Clearpath Jackal.

    top_speed_m_s : fastest wheel speed (Jackal: 2.0 m/s); also caps |v| + |w| b/2.
    accel_max_m_s2 : linear acceleration and braking limit (chosen for smooth,
        teleop-like transitions; Jackal's controller allows more).
    yaw_rate_max_rad_s : yaw-rate limit.
    yaw_accel_max_rad_s2 : yaw angular-acceleration limit.
    track_width_m : wheel separation b (Jackal: 0.37 m).
    platform_height_m : height of the platform top (the pattern) above the ground
        (Jackal body about 0.25 m plus the landing platform's frame: 0.40 m).
    platform_width_m, platform_length_m : platform size across (pattern x) and
        along (pattern y) the robot (the paper: 0.50 x 0.56 m).
    pattern_offset_x_m, pattern_offset_y_m : pattern origin from the platform
        centre, in the pattern's x (right) and y (forward) axes (may be negative).
    waypoint_tolerance_m : a waypoint is reached within this distance.
    heading_gain_1_s : yaw rate per radian of heading error when steering to waypoints.
    """

    top_speed_m_s: float = 2.0
    accel_max_m_s2: float = 1.0
    yaw_rate_max_rad_s: float = 1.5
    yaw_accel_max_rad_s2: float = 3.0
    track_width_m: float = 0.37
    platform_height_m: float = 0.40
    platform_width_m: float = 0.50
    platform_length_m: float = 0.56
    pattern_offset_x_m: float = 0.0
    pattern_offset_y_m: float = 0.0
    waypoint_tolerance_m: float = 0.15
    heading_gain_1_s: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            finite_number(f"RobotConfig.{f.name}", value, RobotConfigError)
            if f.name not in _ROBOT_NON_NEGATIVE and value <= 0:
                raise RobotConfigError(f"RobotConfig.{f.name} must be > 0, got {value!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobotConfig:
        """Defaults overridden by ``data``; unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise RobotConfigError(
                    f"unknown robot parameter {key!r}; known: {', '.join(sorted(known))}")
        return replace(cls(), **dict(data))


# --------------------------------------------------------------------------- segments


def _check(owner: str, name: str, value: float | None, *, positive: bool = True,
           optional: bool = False) -> None:
    if value is None:
        if not optional:
            raise SegmentError(f"{owner}.{name} is required")
        return
    finite_number(f"{owner}.{name}", value, SegmentError)
    if positive and value <= 0:
        raise SegmentError(f"{owner}.{name} must be > 0, got {value!r}")


def _one_of(owner: str, **bounds: float | None) -> None:
    given = [k for k, v in bounds.items() if v is not None]
    if len(given) != 1:
        raise SegmentError(f"{owner} needs exactly one of {', '.join(bounds)}; got "
                           f"{', '.join(given) if given else 'none'}")


@dataclass(frozen=True)
class Stop:
    """Brake to a standstill and wait ``duration_s``."""

    duration_s: float

    def __post_init__(self) -> None:
        _check("Stop", "duration_s", self.duration_s)


@dataclass(frozen=True)
class Straight:
    """Drive straight at ``speed_m_s`` (negative = reverse) for a duration or a distance."""

    speed_m_s: float
    duration_s: float | None = None
    distance_m: float | None = None

    def __post_init__(self) -> None:
        _check("Straight", "speed_m_s", self.speed_m_s, positive=False)
        if self.speed_m_s == 0:
            raise SegmentError("Straight.speed_m_s must not be 0 (use Stop)")
        _check("Straight", "duration_s", self.duration_s, optional=True)
        _check("Straight", "distance_m", self.distance_m, optional=True)
        _one_of("Straight", duration_s=self.duration_s, distance_m=self.distance_m)


@dataclass(frozen=True)
class Arc:
    """Drive along an arc of ``radius_m`` (positive turns left, counter-clockwise
    seen from above; negative turns right) at ``speed_m_s`` > 0, for a duration or
    a turned angle ``angle_rad`` > 0."""

    speed_m_s: float
    radius_m: float
    angle_rad: float | None = None
    duration_s: float | None = None

    def __post_init__(self) -> None:
        _check(type(self).__name__, "speed_m_s", self.speed_m_s)
        _check(type(self).__name__, "radius_m", self.radius_m, positive=False)
        if self.radius_m == 0:
            raise SegmentError(f"{type(self).__name__}.radius_m must not be 0")
        _check(type(self).__name__, "angle_rad", self.angle_rad, optional=True)
        _check(type(self).__name__, "duration_s", self.duration_s, optional=True)
        _one_of(type(self).__name__, angle_rad=self.angle_rad, duration_s=self.duration_s)


@dataclass(frozen=True)
class Circle:
    """Drive ``laps`` full circles of ``radius_m`` (sign as :class:`Arc`) at
    ``speed_m_s`` > 0, or for ``duration_s``."""

    speed_m_s: float
    radius_m: float
    laps: float | None = None
    duration_s: float | None = None

    def __post_init__(self) -> None:
        _check("Circle", "speed_m_s", self.speed_m_s)
        _check("Circle", "radius_m", self.radius_m, positive=False)
        if self.radius_m == 0:
            raise SegmentError("Circle.radius_m must not be 0")
        _check("Circle", "laps", self.laps, optional=True)
        _check("Circle", "duration_s", self.duration_s, optional=True)
        _one_of("Circle", laps=self.laps, duration_s=self.duration_s)

    def as_arc(self) -> Arc:
        angle = None if self.laps is None else 2.0 * math.pi * self.laps
        return Arc(self.speed_m_s, self.radius_m, angle_rad=angle, duration_s=self.duration_s)


@dataclass(frozen=True)
class Waypoints:
    """Drive through the points ``(x_m, y_m)`` in w at up to ``speed_m_s`` > 0,
    turning towards each (in place if it lies behind), stopping at the last."""

    points: tuple[tuple[float, float], ...]
    speed_m_s: float

    def __post_init__(self) -> None:
        _check("Waypoints", "speed_m_s", self.speed_m_s)
        if len(self.points) == 0:
            raise SegmentError("Waypoints.points must hold at least one (x_m, y_m)")
        for i, point in enumerate(self.points):
            if len(point) != 2 or not all(is_finite_number(v) for v in point):
                raise SegmentError(f"Waypoints.points[{i}] must be two finite numbers "
                                   f"(x_m, y_m), got {point!r}")


@dataclass(frozen=True)
class Teleop:
    """Drive at the speeds last given to :meth:`Robot.set_teleop`, for ``duration_s``
    (None: until the end of the simulation)."""

    duration_s: float | None = None

    def __post_init__(self) -> None:
        _check("Teleop", "duration_s", self.duration_s, optional=True)


Segment = Stop | Straight | Arc | Circle | Waypoints | Teleop

_SEGMENT_TYPES: dict[str, type] = {
    "stop": Stop, "straight": Straight, "arc": Arc, "circle": Circle,
    "waypoints": Waypoints, "teleop": Teleop,
}


def segments_from_dicts(entries: Sequence[Mapping[str, Any]]) -> tuple[Segment, ...]:
    """Segments from plain data, e.g. ``[{"type": "circle", "speed_m_s": 0.5,
    "radius_m": 4.0, "laps": 1}, {"type": "stop", "duration_s": 5}]``.

    Raises :class:`SegmentError` naming the entry index and the bad field.
    """
    out: list[Segment] = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, Mapping) or "type" not in entry:
            raise SegmentError(f"robot segment {i}: expected a mapping with a 'type' "
                               f"({', '.join(_SEGMENT_TYPES)}), got {entry!r}")
        kind = entry["type"]
        cls = _SEGMENT_TYPES.get(kind) if isinstance(kind, str) else None
        if cls is None:
            raise SegmentError(f"robot segment {i}: unknown type {kind!r}; "
                               f"known: {', '.join(_SEGMENT_TYPES)}")
        args = {k: v for k, v in entry.items() if k != "type"}
        allowed = {f.name for f in fields(cls)}
        unknown = set(args) - allowed
        if unknown:
            raise SegmentError(f"robot segment {i} ({kind}): unknown field(s) "
                               f"{sorted(unknown)}; allowed: {sorted(allowed)}")
        if cls is Waypoints and "points" in args:
            try:
                args["points"] = tuple(tuple(p) for p in args["points"])
            except TypeError as exc:
                raise SegmentError(f"robot segment {i} (waypoints): points must be a list "
                                   f"of [x_m, y_m], got {args['points']!r}") from exc
        try:
            out.append(cls(**args))
        except SegmentError as exc:
            raise SegmentError(f"robot segment {i} ({kind}): {exc}") from exc
        except TypeError as exc:
            raise SegmentError(f"robot segment {i} ({kind}): {exc}") from exc
    return tuple(out)


def _entry_velocity(segment: Segment | None) -> float:
    """The forward speed a segment wants at its start, signed (negative = reverse;
    0 for stop, waypoints, teleop or the end of the script)."""
    if isinstance(segment, Straight):
        return segment.speed_m_s
    if isinstance(segment, Arc | Circle):
        return segment.speed_m_s
    return 0.0


# --------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class RobotState:
    """Ground truth at ``t_s``: centre position in w (m, z = 0 on the ground),
    heading (forward, CCW from w +x, (-pi, pi]), forward speed (m/s), yaw rate
    (rad/s, CCW +), the active segment index (None when the script is over)."""

    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    speed_m_s: float
    yaw_rate_rad_s: float
    segment_index: int | None

    @property
    def velocity_w(self) -> tuple[float, float]:
        return (self.speed_m_s * math.cos(self.heading_rad),
                self.speed_m_s * math.sin(self.heading_rad))


class Robot:
    """The ground robot, stepped every ``dt_s`` through its script of segments.

    x_m, y_m, heading_rad : initial centre in w and heading (forward, CCW from +x).
    """

    def __init__(self, config: RobotConfig, dt_s: float, segments: Sequence[Segment] = (),
                 x_m: float = 0.0, y_m: float = 0.0, heading_rad: float = 0.0,
                 t_s: float = 0.0) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"Robot dt_s must be finite and > 0, got {dt_s!r}")
        for name, value in (("x_m", x_m), ("y_m", y_m), ("heading_rad", heading_rad),
                            ("t_s", t_s)):
            if not math.isfinite(value):
                raise ValueError(f"Robot initial {name} must be finite, got {value!r}")
        self.config = config
        self.dt_s = dt_s
        self.segments: tuple[Segment, ...] = tuple(
            s.as_arc() if isinstance(s, Circle) else s for s in segments)
        self._t0 = t_s
        self._n = 0
        self._t = t_s
        self._x, self._y, self._heading = float(x_m), float(y_m), float(heading_rad)
        self._v = 0.0
        self._w = 0.0
        self._index = 0
        self._seg_t = 0.0
        self._seg_dist = 0.0
        self._seg_angle = 0.0
        self._wp = 0
        self._teleop_v = 0.0
        self._teleop_w = 0.0

    # ------------------------------------------------------------------ inputs

    def set_teleop(self, linear_m_s: float, angular_rad_s: float) -> None:
        """Speeds a :class:`Teleop` segment drives at (forward m/s, yaw rate rad/s CCW +),
        still subject to the robot's limits."""
        if not (math.isfinite(linear_m_s) and math.isfinite(angular_rad_s)):
            raise ValueError(f"teleop speeds must be finite, got {linear_m_s!r}, "
                             f"{angular_rad_s!r}")
        self._teleop_v, self._teleop_w = float(linear_m_s), float(angular_rad_s)

    # ------------------------------------------------------------------ stepping

    def _command(self) -> tuple[float, float | None, float]:
        """(speed, curvature or None, yaw rate) the active segment asks for now;
        moves on to the next segment when it is done."""
        while self._index < len(self.segments):
            seg = self.segments[self._index]
            nxt = self.segments[self._index + 1] if self._index + 1 < len(self.segments) else None
            cmd = self._segment_command(seg, _entry_velocity(nxt))
            if cmd is not None:
                return cmd
            self._index += 1
            self._seg_t = self._seg_dist = self._seg_angle = 0.0
            self._wp = 0
        return (0.0, None, 0.0)

    def _brake_speed(self, speed: float, remaining_m: float, next_velocity: float,
                     reverse: bool = False) -> float:
        """Speed (magnitude) that still ends a bounded segment at the next segment's
        speed (a braking ramp); 0 at the end if the next one drives the other way."""
        same_way = (next_velocity < 0) == reverse and next_velocity != 0
        v_end = min(speed, abs(next_velocity)) if same_way else 0.0
        return min(speed, math.sqrt(v_end * v_end
                                    + 2.0 * self.config.accel_max_m_s2 * max(remaining_m, 0.0)))

    def _segment_command(self, seg: Segment, next_velocity: float,
                         ) -> tuple[float, float | None, float] | None:
        eps = 1e-4
        if isinstance(seg, Stop):
            return None if self._seg_t >= seg.duration_s - 1e-9 else (0.0, None, 0.0)
        if isinstance(seg, Teleop):
            if seg.duration_s is not None and self._seg_t >= seg.duration_s - 1e-9:
                return None
            return (self._teleop_v, None, self._teleop_w)
        if isinstance(seg, Straight):
            speed = abs(seg.speed_m_s)
            if seg.duration_s is not None:
                if self._seg_t >= seg.duration_s - 1e-9:
                    return None
            else:
                assert seg.distance_m is not None
                # Progress along the segment's own direction (braking the wrong way first
                # does not count).
                travelled = self._seg_dist if seg.speed_m_s > 0 else -self._seg_dist
                remaining = seg.distance_m - travelled
                if remaining <= eps:
                    return None
                speed = self._brake_speed(speed, remaining, next_velocity,
                                          reverse=seg.speed_m_s < 0)
            return (math.copysign(speed, seg.speed_m_s), 0.0, 0.0)
        if isinstance(seg, Arc):
            curvature = 1.0 / seg.radius_m
            speed = seg.speed_m_s
            if seg.duration_s is not None:
                if self._seg_t >= seg.duration_s - 1e-9:
                    return None
            else:
                assert seg.angle_rad is not None
                turned = self._seg_angle if seg.radius_m > 0 else -self._seg_angle
                remaining = (seg.angle_rad - turned) * abs(seg.radius_m)
                if remaining <= eps:
                    return None
                speed = self._brake_speed(speed, remaining, next_velocity)
            return (speed, curvature, 0.0)
        if isinstance(seg, Waypoints):
            tolerance = self.config.waypoint_tolerance_m
            while self._wp < len(seg.points):
                px, py = seg.points[self._wp]
                dist = math.hypot(px - self._x, py - self._y)
                if dist > tolerance:
                    break
                self._wp += 1
            if self._wp >= len(seg.points):
                return None
            error = float(wrap_angle(math.atan2(py - self._y, px - self._x) - self._heading))
            speed = seg.speed_m_s * max(0.0, math.cos(error))
            if self._wp == len(seg.points) - 1:
                speed = self._brake_speed(speed, dist - 0.5 * tolerance, next_velocity)
            return (speed, None, self.config.heading_gain_1_s * error)
        raise TypeError(f"unknown segment {seg!r}")

    def step(self) -> None:
        """Advance one time step ``dt_s``."""
        cfg = self.config
        dt = self.dt_s
        v_cmd, curvature, w_cmd = self._command()
        # Forward speed: acceleration-limited towards the command.
        v_cmd = min(max(v_cmd, -cfg.top_speed_m_s), cfg.top_speed_m_s)
        dv = cfg.accel_max_m_s2 * dt
        v = self._v + min(max(v_cmd - self._v, -dv), dv)
        # Yaw rate: from the path curvature at the new speed, or asked directly.
        w_target = curvature * v if curvature is not None else w_cmd
        w_target = min(max(w_target, -cfg.yaw_rate_max_rad_s), cfg.yaw_rate_max_rad_s)
        dw = cfg.yaw_accel_max_rad_s2 * dt
        w = self._w + min(max(w_target - self._w, -dw), dw)
        # Wheel speeds |v| + |w| b/2 within the top speed (scaling keeps the curvature).
        wheel = abs(v) + abs(w) * 0.5 * cfg.track_width_m
        if wheel > cfg.top_speed_m_s:
            v *= cfg.top_speed_m_s / wheel
            w *= cfg.top_speed_m_s / wheel
        # Exact unicycle integration over the step (arc of constant v and w).
        h0 = self._heading
        if abs(w) > 1e-9:
            h1 = h0 + w * dt
            self._x += v / w * (math.sin(h1) - math.sin(h0))
            self._y -= v / w * (math.cos(h1) - math.cos(h0))
        else:
            h1 = h0
            self._x += v * dt * math.cos(h0)
            self._y += v * dt * math.sin(h0)
        self._heading = h1
        self._v, self._w = v, w
        self._n += 1
        self._t = self._t0 + self._n * dt
        self._seg_t += dt
        self._seg_dist += v * dt  # signed: forward +
        self._seg_angle += w * dt  # signed: counter-clockwise +

    # ------------------------------------------------------------------ outputs

    @property
    def t_s(self) -> float:
        return self._t

    @property
    def done(self) -> bool:
        """True once every segment has finished (the robot then stops)."""
        return self._index >= len(self.segments)

    @property
    def segment_index(self) -> int | None:
        return None if self.done else self._index

    @property
    def heading_rad(self) -> float:
        return float(wrap_angle(self._heading))

    @property
    def speed_m_s(self) -> float:
        return self._v

    @property
    def yaw_rate_rad_s(self) -> float:
        return self._w

    @property
    def state(self) -> RobotState:
        return RobotState(t_s=self._t, x_m=self._x, y_m=self._y,
                          heading_rad=float(wrap_angle(self._heading)), speed_m_s=self._v,
                          yaw_rate_rad_s=self._w, segment_index=self.segment_index)

    def pattern_origin_w(self) -> tuple[float, float, float]:
        """Position of the pattern frame's origin in w (m), on the platform top."""
        c, s = math.cos(self._heading), math.sin(self._heading)
        ox, oy = self.config.pattern_offset_x_m, self.config.pattern_offset_y_m
        # pattern x = robot right = (s, -c); pattern y = robot forward = (c, s)
        return (self._x + ox * s + oy * c, self._y - ox * c + oy * s,
                self.config.platform_height_m)

    def T_w_p(self) -> NDArray[np.float64]:
        """Pose of the pattern frame p in w, 4x4: p +y along the robot's heading, z up
        (a rotation about z by :func:`~perch.geometry.pattern_yaw_from_robot_heading`,
        plain floats: it is computed for every rendered frame)."""
        yaw = pattern_yaw_from_robot_heading(self._heading)
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, z = self.pattern_origin_w()
        return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z],
                         [0.0, 0.0, 0.0, 1.0]])

    def platform_contains(self, x_m: float, y_m: float) -> bool:
        """Whether the point (x, y) of w lies over the platform's rectangle."""
        c, s = math.cos(self._heading), math.sin(self._heading)
        dx, dy = x_m - self._x, y_m - self._y
        forward = c * dx + s * dy
        right = s * dx - c * dy
        return (abs(right) <= 0.5 * self.config.platform_width_m
                and abs(forward) <= 0.5 * self.config.platform_length_m)

    def point_velocity_w(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Velocity in w (m/s) of the robot-fixed point now at (x, y): ``v + w x r``."""
        c, s = math.cos(self._heading), math.sin(self._heading)
        rx, ry = x_m - self._x, y_m - self._y
        return (self._v * c - self._w * ry, self._v * s + self._w * rx)
