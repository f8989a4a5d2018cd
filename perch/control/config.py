"""Configuration of the set-point generator: limits, gains, loop rate, switches.

One frozen, validated :class:`ControlConfig` holds every parameter of
section 4.2 of the paper; Table 2 is the default. A file (YAML, TOML or JSON)
may override any subset of it::

    dt_s: 0.05
    latency_compensation: true
    target_feedforward: true
    x: {max_speed: 1.0, kp_per_s: 0.5}
    yaw: {max_accel: 0.3}
    target: {accel_noise_m_s2: 0.3, max_speed_m_s: 1.5}

Unknown keys, NaN, non-positive limits and negative gains are refused with a
:class:`ControlConfigError` naming the field and the value.

Gains (erratum on eq. 6, see ``docs/control.md``): the paper accumulates
``c(k) = c(k-1) + e(k)`` without a time step, so its ``k_i`` is per sample of a
loop rate it does not state. perch integrates ``c(k) = c(k-1) + e(k) dt_s`` and
holds ``ki_per_s2`` in continuous units; the defaults are Table 2's ``k_i``
times :data:`PAPER_LOOP_RATE_HZ` (the detector's 14 Hz: the paper computes one
set-point per pose estimate), so they behave the same at any ``dt_s``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.checks import finite_number, positive
from perch.configfile import load_config
from perch.errors import ConfigError

__all__ = [
    "AXES",
    "PAPER_LOOP_RATE_HZ",
    "AxisConfig",
    "ControlConfig",
    "ControlConfigError",
    "TargetConfig",
    "ki_per_s2_from_per_sample",
    "load_control_config",
]

#: Order of the four controlled axes in every (4,) array of :mod:`perch.control`:
#: x, y, z in metres (or m/s), yaw in radians (or rad/s).
AXES: tuple[str, str, str, str] = ("x", "y", "z", "yaw")

#: Loop rate (Hz) the paper's per-sample ``k_i`` (Table 2) is taken to assume: one
#: set-point per pose estimate, at the detector's maximum 14 Hz (section 5.1).
PAPER_LOOP_RATE_HZ: float = 14.0


class ControlConfigError(ConfigError):
    """An impossible or unknown control parameter; the message names the field."""


def ki_per_s2_from_per_sample(ki_per_sample: float, rate_hz: float) -> float:
    """Continuous integral gain (1/s^2) from a per-sample one (the paper's ``k_i``).

    ``c(k) = c(k-1) + e(k)`` at ``rate_hz`` equals ``rate_hz * sum(e dt)``, so the
    equivalent gain on the time integral of the error is ``ki_per_sample * rate_hz``.
    """
    return ki_per_sample * rate_hz


@dataclass(frozen=True)
class AxisConfig:
    """Limits and PI gains of one axis (x, y, z: metres; yaw: radians).

    - ``max_speed``: cruise speed of the trapezoidal profile, m/s (rad/s for yaw), > 0.
    - ``max_accel``: acceleration of the profile, m/s^2 (rad/s^2), > 0.
    - ``kp_per_s``: proportional gain, speed per unit of error, 1/s, >= 0.
    - ``ki_per_s2``: integral gain on the time integral of the error, 1/s^2, >= 0.
    - ``max_setpoint``: saturation of the correction the axis adds on top of the
      target-motion feed-forward (trajectory speed + PI), ``|v - v_t| <=``, > 0
      (without a feed-forward: of the speed set-point itself); at least
      ``max_speed`` so that the planned profile itself is never clipped. The
      set-point can so exceed the robot's speed by up to this, within
      :attr:`ControlConfig.max_speed_xy_m_s`.
    - ``max_integral``: anti-windup clamp on the integral term ``|ki * c|``, same
      unit as the speed, >= 0.
    """

    max_speed: float
    max_accel: float
    kp_per_s: float
    ki_per_s2: float
    max_setpoint: float
    max_integral: float

    def check(self, axis: str) -> None:
        """Raise :class:`ControlConfigError` naming ``<axis>.<field>`` if impossible."""
        for f in fields(self):
            value = getattr(self, f.name)
            finite_number(f"{axis}.{f.name}", value, ControlConfigError)
        for name in ("max_speed", "max_accel", "max_setpoint"):
            if getattr(self, name) <= 0.0:
                raise ControlConfigError(
                    f"{axis}.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("kp_per_s", "ki_per_s2", "max_integral"):
            if getattr(self, name) < 0.0:
                raise ControlConfigError(
                    f"{axis}.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.max_setpoint < self.max_speed:
            raise ControlConfigError(
                f"{axis}.max_setpoint ({self.max_setpoint!r}) must be >= {axis}.max_speed "
                f"({self.max_speed!r}), or the planned profile itself would be clipped")


def _check_numbers(owner: str, obj: object) -> None:
    """Every field of the dataclass ``obj`` is a finite number (not a bool)."""
    for f in fields(obj):  # type: ignore[arg-type]
        finite_number(f"{owner}.{f.name}", getattr(obj, f.name), ControlConfigError)


@dataclass(frozen=True)
class TargetConfig:
    """The target-motion estimator (:mod:`perch.control.target`) and its feed-forward limits.

    The estimator is a Kalman filter on the pattern's pose in the UAV's odometry
    frame with a constant body velocity and yaw rate model
    (``docs/control.md``, "Target-motion feed-forward").

    - ``position_noise_m``: 1-sigma noise of one estimate's horizontal position
      (pattern in ``s``, plus the odometry error over one interval), m, > 0.
    - ``yaw_noise_rad``: 1-sigma noise of one estimate's yaw, rad, > 0.
    - ``accel_noise_m_s2``: the robot's acceleration, white noise of spectral
      density ``accel_noise_m_s2**2`` (m^2/s^3; its velocity random-walks by this
      many m/s per square-root second), > 0. Larger: faster, noisier velocity.
    - ``yaw_accel_noise_rad_s2``: the same for the yaw rate, rad/s^2 per sqrt(Hz), > 0.
    - ``initial_speed_std_m_s``, ``initial_yaw_rate_std_rad_s``: 1-sigma of the
      velocity (rest) and yaw rate (none) the filter starts from, > 0.
    - ``gate_chi2``: an estimate whose squared Mahalanobis distance to the
      prediction (3 degrees of freedom: x, y, yaw) exceeds this is an outlier and
      is not used, > 0 (16.27: a 0.1 % false-rejection rate).
    - ``max_rejections``: after this many consecutive outliers the filter
      restarts from the newest estimate (the target did what the model cannot), >= 1.
    - ``max_gap_s``: estimates further apart than this (capture times, s) are a
      loss: the filter restarts from the newer one, > 0.
    - ``ready_speed_std_m_s``, ``ready_yaw_rate_std_rad_s``: feed-forward is
      applied only once the velocity's and yaw rate's 1-sigma are below these, > 0.
    - ``max_speed_m_s``: the horizontal feed-forward (m/s, norm) is clipped to this, > 0;
      default 2.5 m/s: a Jackal's 2 m/s top speed plus the estimate's noise.
    - ``max_yaw_rate_rad_s``: the yaw-rate feed-forward (rad/s) is clipped to this, > 0.
    - ``lead_s``: time constant (s, >= 0) of the vehicle's velocity response to
      a set-point; the feed-forward leads the turning velocity by it so the
      vehicle does not fall to the inside of the robot's turn (0: no lead).
      Default 0.5 s: ArduPilot's guided velocity shaping (``PSC_JERK_XY`` /
      ``WPNAV_ACCEL`` defaults, as perch's simulated multirotor).
    - ``integral_band_m``, ``integral_band_rad``: while the feed-forward is
      applied, the integrators of x, y (m) and yaw (rad) accumulate the error
      clipped to +-this, > 0: the feed-forward carries the robot's motion, the
      integral only small biases, and a catch-up transient (the robot starting
      off) cannot wind it up into an overshoot.
    - ``accel_window_s``: the velocity's trend (:attr:`TargetMotion.ax_m_s2`) is the
      slope fitted to the filter's velocities of this last stretch (s), > 0.
    """

    position_noise_m: float = 0.03
    yaw_noise_rad: float = 0.03
    accel_noise_m_s2: float = 0.3
    yaw_accel_noise_rad_s2: float = 0.05
    initial_speed_std_m_s: float = 1.0
    initial_yaw_rate_std_rad_s: float = 0.5
    gate_chi2: float = 16.27
    max_rejections: int = 5
    max_gap_s: float = 0.5
    ready_speed_std_m_s: float = 0.4
    ready_yaw_rate_std_rad_s: float = 0.2
    max_speed_m_s: float = 2.5
    max_yaw_rate_rad_s: float = 1.0
    lead_s: float = 0.5
    integral_band_m: float = 0.1
    integral_band_rad: float = 0.05
    accel_window_s: float = 1.0

    def __post_init__(self) -> None:
        _check_numbers("target", self)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "max_rejections":
                if not isinstance(value, int) or value < 1:
                    raise ControlConfigError(
                        f"target.max_rejections must be an integer >= 1, got {value!r}")
            elif f.name == "lead_s":
                if value < 0.0:
                    raise ControlConfigError(f"target.lead_s must be >= 0, got {value!r}")
            elif value <= 0.0:
                raise ControlConfigError(f"target.{f.name} must be > 0, got {value!r}")


def _table2(v: float, a: float, kp: float, ki_per_sample: float, sat: float) -> AxisConfig:
    return AxisConfig(max_speed=v, max_accel=a, kp_per_s=kp,
                      ki_per_s2=ki_per_s2_from_per_sample(ki_per_sample, PAPER_LOOP_RATE_HZ),
                      max_setpoint=sat, max_integral=sat)


def _default_xy() -> AxisConfig:
    return _table2(0.8, 0.4, 0.4, 0.01, 2.0)


def _default_z() -> AxisConfig:
    return _table2(0.35, 0.17, 0.4, 0.01, 1.0)


def _default_yaw() -> AxisConfig:
    return _table2(0.5, 0.25, 0.5, 0.02, 1.0)


@dataclass(frozen=True)
class ControlConfig:
    """Every parameter of the set-point generator (defaults: paper Table 2).

    - ``x``, ``y``, ``z``, ``yaw``: per-axis limits and gains (:class:`AxisConfig`).
      x, y, z are the axes of the stabilized frame ``s`` for the PI controllers and
      of the pattern frame ``p`` for the trajectory (both level, z up).
    - ``dt_s``: control period, s (> 0); call :meth:`SetpointGenerator.update` at
      this rate. Default 0.05 s (20 Hz), faster than the 14 Hz detector.
    - ``latency_compensation``: bring each estimate from its capture time up to
      the update time with the vehicle's velocity history (``docs/control.md``).
    - ``estimate_timeout_s``: an estimate older than this (update time minus
      capture time) counts as lost; no set-point is produced (> 0).
    - ``target_feedforward``: add the pattern's own estimated motion (velocity of
      the point of ``p`` under the UAV, yaw rate) to the speed set-point, so the
      integral need not learn it (``docs/control.md``).
    - ``target``: the target-motion estimator and the feed-forward's limits
      (:class:`TargetConfig`).
    - ``max_speed_xy_m_s``: the vehicle's horizontal speed limit, m/s, > 0: the
      norm of every set-point's (vx, vy) is capped to it (direction kept). The
      set-point is the robot's velocity (feed-forward, up to
      ``target.max_speed_m_s``) plus a correction bounded per axis by
      ``max_setpoint``, so it can exceed the robot's speed to catch up with it.
      Default 5 m/s: twice a Jackal's 2 m/s top speed plus a full correction;
      a real airframe may be slower (ArduCopter's guided ``WPNAV_SPEED`` default
      10 m/s, PX4's ``MPC_XY_VEL_MAX`` 12 m/s). Must be >= ``target.max_speed_m_s``.
      Acceleration is the autopilot's (``WPNAV_ACCEL`` 2.5 m/s^2, PX4
      ``MPC_ACC_HOR`` 3 m/s^2): it must exceed the robot's (a Jackal: 1 m/s^2)
      for the UAV to keep up; perch's own profiles accelerate at ``max_accel``.
    """

    x: AxisConfig = field(default_factory=_default_xy)
    y: AxisConfig = field(default_factory=_default_xy)
    z: AxisConfig = field(default_factory=_default_z)
    yaw: AxisConfig = field(default_factory=_default_yaw)
    dt_s: float = 0.05
    latency_compensation: bool = True
    estimate_timeout_s: float = 0.5
    target_feedforward: bool = True
    target: TargetConfig = field(default_factory=TargetConfig)
    max_speed_xy_m_s: float = 5.0

    def __post_init__(self) -> None:
        for axis in AXES:
            cfg = getattr(self, axis)
            if not isinstance(cfg, AxisConfig):
                raise ControlConfigError(f"{axis} must be an AxisConfig, got {cfg!r}")
            cfg.check(axis)
        for name in ("dt_s", "estimate_timeout_s", "max_speed_xy_m_s"):
            positive(name, getattr(self, name), ControlConfigError)
        for name in ("latency_compensation", "target_feedforward"):
            if not isinstance(getattr(self, name), bool):
                raise ControlConfigError(
                    f"{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.target, TargetConfig):
            raise ControlConfigError(f"target must be a TargetConfig, got {self.target!r}")
        if self.max_speed_xy_m_s < self.target.max_speed_m_s:
            raise ControlConfigError(
                f"max_speed_xy_m_s ({self.max_speed_xy_m_s!r}) must be >= "
                f"target.max_speed_m_s ({self.target.max_speed_m_s!r}), or the robot's own "
                f"motion could not be followed")
        if self.estimate_timeout_s < self.dt_s:
            raise ControlConfigError(
                f"estimate_timeout_s ({self.estimate_timeout_s!r}) must be >= dt_s "
                f"({self.dt_s!r})")

    @property
    def rate_hz(self) -> float:
        """Control rate, 1 / ``dt_s``."""
        return 1.0 / self.dt_s

    def axis_array(self, name: str) -> NDArray[np.float64]:
        """One :class:`AxisConfig` field of all axes, shape (4,), order :data:`AXES`."""
        return np.array([getattr(getattr(self, axis), name) for axis in AXES], dtype=float)

    @property
    def max_speed(self) -> NDArray[np.float64]:
        """Profile speed limits, shape (4,): m/s for x, y, z; rad/s for yaw."""
        return self.axis_array("max_speed")

    @property
    def max_accel(self) -> NDArray[np.float64]:
        """Profile acceleration limits, shape (4,): m/s^2 for x, y, z; rad/s^2 for yaw."""
        return self.axis_array("max_accel")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict, the layout :meth:`from_dict` and the config files use."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ControlConfig:
        """Defaults overridden by ``data``; unknown keys raise :class:`ControlConfigError`."""
        if not isinstance(data, Mapping):
            raise ControlConfigError(f"control config must be a mapping, got {data!r}")
        default = cls()
        top = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - top)
        if unknown:
            raise ControlConfigError(
                f"unknown control config key(s) {unknown}; known: {sorted(top)}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in AXES or key == "target":
                kind = AxisConfig if key in AXES else TargetConfig
                if not isinstance(value, Mapping):
                    raise ControlConfigError(f"{key} must be a mapping of "
                                             f"{'axis' if key in AXES else 'target'} fields, "
                                             f"got {value!r}")
                known = {f.name for f in fields(kind)}
                bad = sorted(set(value) - known)
                if bad:
                    raise ControlConfigError(
                        f"unknown key(s) {[f'{key}.{b}' for b in bad]}; "
                        f"known: {sorted(known)}")
                merged = {**asdict(getattr(default, key)), **value}
                kwargs[key] = kind(**merged)
            else:
                kwargs[key] = value
        return cls(**kwargs)


def load_control_config(path: str | Path) -> ControlConfig:
    """Read a :class:`ControlConfig` from a ``.yaml``/``.yml``, ``.toml`` or ``.json`` file.

    Raises :class:`ControlConfigError` (naming the file) on a parse error, an
    unknown extension or key, or an impossible value; ``OSError`` if unreadable.
    """
    return load_config(path, ControlConfig.from_dict, ControlConfigError)
