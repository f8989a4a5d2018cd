"""A multirotor whose inner loop behaves like ArduCopter in GUIDED mode.

The model is a point mass with attitude, stepped at a fixed physics rate. It
takes what perch's flight code sends an ArduPilot vehicle: velocity and yaw-rate
set-points in the stabilized frame ``s`` (FLU, level, UAV heading, the MAVLink
``BODY_NED`` frame but z up), a take-off to a height and LAND. Frames
(``docs/conventions.md``): world ``w`` is ENU (z up, simulator only), body ``b``
is FLU; roll and pitch are those of :class:`perch.messages.Attitude` (pitch
positive nose **down**), yaw is the heading of ``b`` in ``w``, counter-clockwise
from ``w`` +x.

One physics step (``dt_s = 1 / physics_rate_hz``) does what ArduPilot's
position controller (``AC_PosControl``) does in guided velocity control:

1. The set-point, rotated from ``s`` to ``w`` by the heading at the moment it
   arrives (as ArduCopter does for ``BODY_NED``), is held until the next one;
   after ``guided_timeout_s`` without one the target becomes zero (brake and
   hold, ``GUID_TIMEOUT``) and the yaw rate zero.
2. A shaped target follows it: acceleration ``(v_sp - v_t) / tau`` limited to
   ``accel_max`` (``WPNAV_ACCEL``), reached with a jerk limit (``PSC_JERK_XY``);
   the target velocity is integrated into a target position.
3. A cascade (``PSC_POSXY_P``, ``PSC_VELXY_P``, ``PSC_VELXY_I``) turns target and
   error into a commanded acceleration; the integral learns drag and steady
   wind, which the controller does not know, as on the real vehicle.
4. The commanded acceleration becomes a thrust direction, tilt-limited
   (``ANGLE_MAX``), i.e. ``a = g tan(tilt)``; roll and pitch follow it with a
   first-order lag (``ATC_INPUT_TC``); the thrust magnitude follows the vertical
   controller through a motor lag.
5. Thrust, gravity and drag against the air-relative velocity (wind) move the
   vehicle (semi-implicit Euler).
6. Touchdown: when the landing gear reaches the surface below (the ground or the
   robot's platform, asked of the :class:`Surface`) outside a take-off, the
   vehicle is landed and disarmed, and then moves with that surface.

The hot path uses plain floats (``math``), not small NumPy arrays: one step
costs a few microseconds. Parameters: :class:`MultirotorConfig`, defaults and
their sources in ``perch/data/multirotor_default.yaml`` and
``docs/simulator-models.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml
from numpy.typing import NDArray

from perch.checks import finite_number, whole_number
from perch.errors import ConfigError
from perch.geometry import (
    rotate_planar,
    rotate_planar_inverse,
    wrap_angle,
)
from perch.messages import Attitude, VelocitySetpoint

__all__ = [
    "FLAT_GROUND",
    "FlatGround",
    "FlightMode",
    "Multirotor",
    "MultirotorConfig",
    "MultirotorConfigError",
    "MultirotorState",
    "Surface",
    "SurfaceSample",
    "T_w_b_from_attitude",
    "Touchdown",
    "check_rate_divides",
    "load_multirotor_config",
]

_DEFAULT_FILE = "multirotor_default.yaml"

#: Fields that may be zero (a disabled effect); every other field must be > 0.
_NON_NEGATIVE = frozenset({
    "vel_xy_i_1_s2", "drag_linear_1_s", "drag_quadratic_1_m", "gear_height_m",
    "attitude_latency_s", "attitude_noise_std_deg", "attitude_bias_std_deg",
})


class MultirotorConfigError(ConfigError):
    """An unknown, missing or impossible multirotor parameter; names the field and value."""


def check_rate_divides(physics_rate_hz: int, rate_hz: float, name: str) -> int:
    """Physics steps per period of a loop running at ``rate_hz``.

    Raises :class:`ValueError` naming ``name`` unless ``physics_rate_hz`` is an
    integer multiple of ``rate_hz`` (lockstep needs whole steps per period).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"{name} must be a positive rate in Hz, got {rate_hz!r}")
    ratio = physics_rate_hz / rate_hz
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
        raise ValueError(f"{name} = {rate_hz!r} Hz does not divide the physics rate "
                         f"{physics_rate_hz} Hz ({ratio:.6g} steps per period)")
    return int(steps)


@dataclass(frozen=True)
class MultirotorConfig:
    """Every parameter of the multirotor model, SI units unless the name says.

    Each field is described, with its unit and the origin of its default, in
    ``perch/data/multirotor_default.yaml``; :meth:`default` loads that file.
    Every value must be finite and positive (the fields of ``_NON_NEGATIVE``
    may be zero); ``physics_rate_hz`` is an integer.
    """

    physics_rate_hz: int
    gravity_m_s2: float
    velocity_time_constant_s: float
    accel_max_xy_m_s2: float
    jerk_max_xy_m_s3: float
    speed_max_xy_m_s: float
    pos_xy_p_1_s: float
    vel_xy_p_1_s: float
    vel_xy_i_1_s2: float
    vel_xy_imax_m_s2: float
    pos_error_max_xy_m: float
    speed_up_m_s: float
    speed_down_m_s: float
    accel_max_z_m_s2: float
    jerk_max_z_m_s3: float
    vertical_time_constant_s: float
    pos_z_p_1_s: float
    vel_z_p_1_s: float
    pos_error_max_z_m: float
    angle_max_deg: float
    attitude_time_constant_s: float
    yaw_rate_max_deg_s: float
    yaw_accel_max_deg_s2: float
    yaw_time_constant_s: float
    thrust_time_constant_s: float
    thrust_to_weight: float
    drag_linear_1_s: float
    drag_quadratic_1_m: float
    guided_timeout_s: float
    takeoff_speed_m_s: float
    land_speed_m_s: float
    land_speed_high_m_s: float
    land_alt_low_m: float
    gear_height_m: float
    attitude_rate_hz: float
    attitude_latency_s: float
    attitude_noise_std_deg: float
    attitude_bias_std_deg: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "physics_rate_hz":
                whole_number("MultirotorConfig.physics_rate_hz", value, MultirotorConfigError,
                             minimum=1)
                continue
            finite_number(f"MultirotorConfig.{f.name}", value, MultirotorConfigError)
            if f.name in _NON_NEGATIVE:
                if value < 0:
                    raise MultirotorConfigError(
                        f"MultirotorConfig.{f.name} must be >= 0, got {value!r}")
            elif value <= 0:
                raise MultirotorConfigError(
                    f"MultirotorConfig.{f.name} must be > 0, got {value!r}")
        if self.angle_max_deg >= 80.0:
            raise MultirotorConfigError(
                f"MultirotorConfig.angle_max_deg must be < 80, got {self.angle_max_deg!r}")
        if self.thrust_to_weight <= 1.0:
            raise MultirotorConfigError(
                f"MultirotorConfig.thrust_to_weight must be > 1 (it must hover), "
                f"got {self.thrust_to_weight!r}")

    @property
    def dt_s(self) -> float:
        """The physics time step, s."""
        return 1.0 / self.physics_rate_hz

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: MultirotorConfig | None = None,
                  ) -> MultirotorConfig:
        """A config from ``{name: value}`` (or ``{name: {value: ..., ...}}`` as in the
        data file). Keys missing from ``data`` come from ``base`` (default: the
        packaged defaults); unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        values: dict[str, Any] = {}
        for key, entry in data.items():
            if key not in known:
                raise MultirotorConfigError(
                    f"unknown multirotor parameter {key!r}; known: {', '.join(sorted(known))}")
            if isinstance(entry, Mapping):
                if "value" not in entry:
                    raise MultirotorConfigError(f"multirotor parameter {key!r} has no 'value'")
                entry = entry["value"]
            values[key] = entry
        if base is None and len(values) == len(known):
            return cls(**values)
        return replace(base if base is not None else cls.default(), **values)

    @classmethod
    def default(cls) -> MultirotorConfig:
        """The packaged defaults (``perch/data/multirotor_default.yaml``)."""
        return _default_config()

    def replace(self, **changes: Any) -> MultirotorConfig:
        """A copy with some fields changed (validated); unknown names are refused."""
        return self.from_dict(changes, base=self)


def _read_yaml(text: str, source: str) -> Mapping[str, Any]:
    data = yaml.safe_load(text)
    if not isinstance(data, Mapping):
        raise MultirotorConfigError(f"{source}: expected a mapping of parameters")
    return data


_DEFAULT_CACHE: list[MultirotorConfig] = []


def _default_config() -> MultirotorConfig:
    if not _DEFAULT_CACHE:
        text = resources.files("perch").joinpath("data", _DEFAULT_FILE).read_text(encoding="utf-8")
        data = _read_yaml(text, _DEFAULT_FILE)
        missing = {f.name for f in fields(MultirotorConfig)} - set(data)
        if missing:
            raise MultirotorConfigError(f"{_DEFAULT_FILE} lacks {sorted(missing)}")
        _DEFAULT_CACHE.append(MultirotorConfig.from_dict(data, base=None))
    return _DEFAULT_CACHE[0]


def load_multirotor_config(path: str | Path | None = None) -> MultirotorConfig:
    """The packaged defaults, overridden by the parameters in the YAML file ``path``."""
    if path is None:
        return MultirotorConfig.default()
    p = Path(path)
    return MultirotorConfig.from_dict(_read_yaml(p.read_text(encoding="utf-8"), str(p)))


# --------------------------------------------------------------------------- world contact


@dataclass(frozen=True)
class SurfaceSample:
    """The surface under a horizontal point, as the world reports it.

    height_m : top of the surface, w z (m).
    vx_m_s, vy_m_s : velocity of the surface at that point, in w (m/s), including
        the rotation of a turning robot (``v + w x r``).
    wz_rad_s : yaw rate of the surface, counter-clockwise seen from above (rad/s).
    name : what it is (``"ground"``, ``"platform"``), kept in :class:`Touchdown`.
    """

    height_m: float
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    wz_rad_s: float = 0.0
    name: str = "ground"


class Surface(Protocol):
    """Anything that tells the surface under a point of the world (w, metres)."""

    def surface_at(self, x_m: float, y_m: float) -> SurfaceSample:
        ...


class FlatGround:
    """Still, flat ground at ``height_m`` (default z = 0)."""

    def __init__(self, height_m: float = 0.0) -> None:
        self._sample = SurfaceSample(height_m=height_m)

    def surface_at(self, x_m: float, y_m: float) -> SurfaceSample:
        return self._sample


FLAT_GROUND = FlatGround()


# --------------------------------------------------------------------------- state


def T_w_b_from_attitude(yaw_rad: float, pitch_rad: float, roll_rad: float,
                        position_w: tuple[float, float, float] | NDArray[np.float64]
                        ) -> NDArray[np.float64]:
    """Body pose in w, 4x4: ``Rz(yaw) Ry(pitch) Rx(roll)`` (intrinsic z-y'-x'', the
    :class:`~perch.messages.Attitude` convention; angles in rad), translation
    ``position_w`` (x, y, z; m). Written out with plain floats, since it is computed for
    every rendered frame; ``tests/test_sim.py`` checks it against SciPy."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, position_w[0]],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, position_w[1]],
        [-sp, cp * sr, cp * cr, position_w[2]],
        [0.0, 0.0, 0.0, 1.0]])


class FlightMode(Enum):
    """What the simulated autopilot is doing."""

    LANDED = "landed"    # disarmed on a surface, carried by it
    TAKEOFF = "takeoff"  # GUIDED take-off: climbing to the commanded height
    GUIDED = "guided"    # GUIDED velocity control (or braking/holding after the timeout)
    LAND = "land"        # ArduPilot LAND: hold horizontal position, descend


@dataclass(frozen=True)
class Touchdown:
    """Where and when the landing gear touched a surface.

    position_w : body origin at touchdown, w (m); yaw_rad its heading in w.
    surface : the :attr:`SurfaceSample.name` touched.
    vertical_speed_m_s : descent speed relative to the surface (m/s, >= 0 landing).
    horizontal_speed_m_s : horizontal speed relative to the surface (m/s).
    """

    t_s: float
    position_w: tuple[float, float, float]
    yaw_rad: float
    surface: str
    vertical_speed_m_s: float
    horizontal_speed_m_s: float


@dataclass(frozen=True)
class MultirotorState:
    """Ground truth at ``t_s``. Positions and velocities in w (ENU), m and m/s;
    yaw of b in w, wrapped to (-pi, pi]; roll and pitch as in
    :class:`perch.messages.Attitude` (FLU Euler, pitch positive nose down)."""

    t_s: float
    mode: FlightMode
    position_w: tuple[float, float, float]
    velocity_w: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float
    roll_rad: float
    pitch_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    guided_timed_out: bool
    touchdown: Touchdown | None

    @property
    def landed(self) -> bool:
        return self.mode is FlightMode.LANDED

    @property
    def armed(self) -> bool:
        return self.mode is not FlightMode.LANDED

    @property
    def velocity_s(self) -> tuple[float, float, float]:
        """Velocity in the stabilized frame s (FLU), m/s."""
        vx, vy, vz = self.velocity_w
        return (*rotate_planar_inverse(vx, vy, self.yaw_rad), vz)


class Multirotor:
    """The simulated vehicle and its autopilot; step it with :meth:`step`.

    config : the model parameters; ``config.dt_s`` is the fixed physics step.
    rng : the generator of the attitude report's bias and noise.
    surface : what is under the vehicle (default: flat ground at z = 0).
    position_w : initial body origin in w (m); on the surface unless ``airborne``,
        in which case z is kept and the vehicle hovers in GUIDED.
    yaw_rad : initial heading in w.
    t_s : initial time.
    """

    def __init__(self, config: MultirotorConfig, rng: np.random.Generator,
                 surface: Surface = FLAT_GROUND,
                 position_w: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, airborne: bool = False, t_s: float = 0.0) -> None:
        values = (*position_w, yaw_rad, t_s)
        if len(position_w) != 3 or not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"initial position_w {position_w!r}, yaw_rad {yaw_rad!r} and "
                             f"t_s {t_s!r} must be finite (position of 3 values)")
        self.config = config
        self.dt_s = config.dt_s
        self._surface = surface
        self._rng = rng
        c = config
        dt = self.dt_s
        # Precomputed constants of the hot path.
        self._g = c.gravity_m_s2
        self._kpa_xy = 1.0 / c.velocity_time_constant_s
        self._kpa_z = 1.0 / c.vertical_time_constant_s
        self._jerk_xy_dt = c.jerk_max_xy_m_s3 * dt
        self._jerk_z_dt = c.jerk_max_z_m_s3 * dt
        self._tan_max = math.tan(math.radians(c.angle_max_deg))
        self._a_tilt_max = c.gravity_m_s2 * self._tan_max
        self._k_att = 1.0 - math.exp(-dt / c.attitude_time_constant_s)
        self._k_yaw = 1.0 - math.exp(-dt / c.yaw_time_constant_s)
        self._k_thr = 1.0 - math.exp(-dt / c.thrust_time_constant_s)
        self._yaw_rate_max = math.radians(c.yaw_rate_max_deg_s)
        self._yaw_acc_dt = math.radians(c.yaw_accel_max_deg_s2) * dt
        self._thrust_max = c.thrust_to_weight * c.gravity_m_s2
        # Time: t = t0 + n dt, no accumulated rounding.
        self._t0 = float(t_s)
        self._n = 0
        self._t = self._t0
        x, y, z = (float(v) for v in position_w)
        self._x, self._y, self._z = x, y, z
        self._vx = self._vy = self._vz = 0.0
        self._yaw = float(yaw_rad)
        self._yaw_rate = 0.0
        self._roll = self._pitch = 0.0
        self._roll_rate = self._pitch_rate = 0.0
        self._thr_az = 0.0
        self._cmd_vx = self._cmd_vy = self._cmd_vz = self._cmd_wz = 0.0
        self._land_vx = self._land_vy = 0.0  # LAND's horizontal velocity (w, m/s)
        self._last_sp_t = -math.inf
        self._timed_out = False
        self._z_goal = z
        self._home_z = z
        self._touchdown: Touchdown | None = None
        # Shaped targets of the position controller and its integral, w.
        self._px_t: float = x
        self._py_t: float = y
        self._pz_t: float = z
        self._vx_t: float = 0.0
        self._vy_t: float = 0.0
        self._vz_t: float = 0.0
        self._ax_t: float = 0.0
        self._ay_t: float = 0.0
        self._az_t: float = 0.0
        self._ix: float = 0.0
        self._iy: float = 0.0
        if airborne:
            self._mode = FlightMode.GUIDED
            self._last_sp_t = self._t  # hovering, as right after a take-off
        else:
            self._mode = FlightMode.LANDED
            self._settle_on_surface()
        # Attitude reports: bias drawn once; a ring of true roll/pitch per step.
        bias_std = math.radians(c.attitude_bias_std_deg)
        self._bias_roll = float(rng.normal(0.0, bias_std)) if bias_std > 0 else 0.0
        self._bias_pitch = float(rng.normal(0.0, bias_std)) if bias_std > 0 else 0.0
        self._noise_std = math.radians(c.attitude_noise_std_deg)
        history_s = c.attitude_latency_s + 1.0 / c.attitude_rate_hz
        self._ring_n = math.ceil(history_s / dt) + 2
        self._ring_roll = [0.0] * self._ring_n
        self._ring_pitch = [0.0] * self._ring_n
        self._report_key = -1
        self._report: Attitude | None = None
        self._record_attitude()

    # ------------------------------------------------------------------ commands

    def command_velocity(self, setpoint: VelocitySetpoint) -> bool:
        """Receive a velocity + yaw-rate set-point in ``s`` (FLU), as
        ``SET_POSITION_TARGET_LOCAL_NED`` in ``BODY_NED`` with yaw rate.

        Honoured in GUIDED (and during a take-off, which it ends, as ArduCopter's
        ``set_velocity`` switches guided to velocity control); refused (returns
        False) in LAND or when landed. x and y are rotated to w by the heading
        now; the set-point then holds until the next or the guided timeout.
        ``setpoint.t_s`` is not used: the timeout runs on the vehicle's clock.
        """
        if self._mode in (FlightMode.LAND, FlightMode.LANDED):
            return False
        if self._mode is FlightMode.TAKEOFF:
            self._mode = FlightMode.GUIDED
        self._cmd_vx, self._cmd_vy = rotate_planar(setpoint.vx_m_s, setpoint.vy_m_s, self._yaw)
        self._cmd_vz = setpoint.vz_m_s
        self._cmd_wz = setpoint.wz_rad_s
        self._last_sp_t = self._t
        self._timed_out = False
        return True

    def takeoff(self, height_m: float) -> bool:
        """Arm and climb at ``takeoff_speed_m_s`` to ``height_m`` above the take-off
        point (ArduPilot: altitude above home, home = where it armed), then hold
        in GUIDED. Only from landed (returns False otherwise)."""
        if not (math.isfinite(height_m) and height_m > 0):
            raise ValueError(f"take-off height_m must be finite and > 0, got {height_m!r}")
        if self._mode is not FlightMode.LANDED:
            return False
        self._home_z = self._z
        self._z_goal = self._z + height_m
        self._mode = FlightMode.TAKEOFF
        self._touchdown = None
        self._reset_targets()
        self._cmd_vx = self._cmd_vy = self._cmd_vz = self._cmd_wz = 0.0
        return True

    def land(self) -> bool:
        """Switch to LAND (hold horizontal position, descend at ``land_speed_m_s``).
        Returns False if already landed."""
        if self._mode is FlightMode.LANDED:
            return False
        self._mode = FlightMode.LAND
        self._land_vx = self._land_vy = 0.0
        return True

    def steer_landing(self, vx_w_m_s: float, vy_w_m_s: float) -> bool:
        """In LAND, descend with this horizontal velocity (w, m/s) instead of holding
        position: a precision landing's correction toward its target (ArduPilot's
        ``AC_PrecLand`` in LAND). Zero (the default after :meth:`land`) holds position.
        Returns False (and does nothing) outside LAND; raises ``ValueError`` if not finite."""
        if not (math.isfinite(vx_w_m_s) and math.isfinite(vy_w_m_s)):
            raise ValueError(f"steer_landing needs finite speeds, got "
                             f"({vx_w_m_s!r}, {vy_w_m_s!r})")
        if self._mode is not FlightMode.LAND:
            return False
        self._land_vx, self._land_vy = float(vx_w_m_s), float(vy_w_m_s)
        return True

    # ------------------------------------------------------------------ stepping

    def step(self, wind_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Advance one physics step ``dt_s`` with the wind velocity ``wind_w`` (w, m/s)."""
        dt = self.dt_s
        self._n += 1
        self._t = self._t0 + self._n * dt
        mode = self._mode
        if mode is FlightMode.LANDED:
            self._ride_surface(dt)
            self._record_attitude()
            return
        g = self._g
        cfg = self.config
        yaw = self._yaw
        cy, sy = math.cos(yaw), math.sin(yaw)

        # 1. What is being asked for, by mode.
        if mode is FlightMode.GUIDED:
            if self._t - self._last_sp_t > cfg.guided_timeout_s:
                self._timed_out = True
                cvx = cvy = cvz = cwz = 0.0
            else:
                cvx, cvy, cvz, cwz = self._cmd_vx, self._cmd_vy, self._cmd_vz, self._cmd_wz
        elif mode is FlightMode.TAKEOFF:
            cvx = cvy = cvz = cwz = 0.0
        else:  # LAND (horizontally: zero, or a precision landing's steer_landing)
            cvx, cvy, cwz = self._land_vx, self._land_vy, 0.0
            height = self._z - cfg.gear_height_m - self._surface.surface_at(
                self._x, self._y).height_m
            speed = cfg.land_speed_m_s if height < cfg.land_alt_low_m else cfg.land_speed_high_m_s
            cvz = -speed

        # 2. Horizontal: shaped target (lag, accel and jerk limits), integrated.
        sp = math.hypot(cvx, cvy)
        if sp > cfg.speed_max_xy_m_s:
            cvx *= cfg.speed_max_xy_m_s / sp
            cvy *= cfg.speed_max_xy_m_s / sp
        adx = (cvx - self._vx_t) * self._kpa_xy
        ady = (cvy - self._vy_t) * self._kpa_xy
        n = math.hypot(adx, ady)
        if n > cfg.accel_max_xy_m_s2:
            adx *= cfg.accel_max_xy_m_s2 / n
            ady *= cfg.accel_max_xy_m_s2 / n
        dax, day = adx - self._ax_t, ady - self._ay_t
        n = math.hypot(dax, day)
        if n > self._jerk_xy_dt:
            dax *= self._jerk_xy_dt / n
            day *= self._jerk_xy_dt / n
        self._ax_t += dax
        self._ay_t += day
        self._vx_t += self._ax_t * dt
        self._vy_t += self._ay_t * dt
        self._px_t += self._vx_t * dt
        self._py_t += self._vy_t * dt
        ex, ey = self._px_t - self._x, self._py_t - self._y
        n = math.hypot(ex, ey)
        if n > cfg.pos_error_max_xy_m:
            ex *= cfg.pos_error_max_xy_m / n
            ey *= cfg.pos_error_max_xy_m / n
            self._px_t, self._py_t = self._x + ex, self._y + ey
        evx = self._vx_t + cfg.pos_xy_p_1_s * ex - self._vx
        evy = self._vy_t + cfg.pos_xy_p_1_s * ey - self._vy
        ax_c = self._ax_t + cfg.vel_xy_p_1_s * evx + self._ix
        ay_c = self._ay_t + cfg.vel_xy_p_1_s * evy + self._iy

        # 3. Vertical: shaped climb-rate target and the altitude target.
        if mode is FlightMode.TAKEOFF:
            self._takeoff_profile(dt)
        else:
            cvz = min(max(cvz, -cfg.speed_down_m_s), cfg.speed_up_m_s)
            adz = (cvz - self._vz_t) * self._kpa_z
            adz = min(max(adz, -cfg.accel_max_z_m_s2), cfg.accel_max_z_m_s2)
            daz = min(max(adz - self._az_t, -self._jerk_z_dt), self._jerk_z_dt)
            self._az_t += daz
            self._vz_t += self._az_t * dt
            self._pz_t += self._vz_t * dt
        ez = self._pz_t - self._z
        if abs(ez) > cfg.pos_error_max_z_m:
            ez = math.copysign(cfg.pos_error_max_z_m, ez)
            self._pz_t = self._z + ez
        az_c = self._az_t + cfg.vel_z_p_1_s * (self._vz_t + cfg.pos_z_p_1_s * ez - self._vz)

        # 4. Tilt from horizontal acceleration, limited; integrator frozen when limited.
        fz = max(g + az_c, 0.1 * g)
        a_lim = min(self._a_tilt_max, fz * self._tan_max)
        n = math.hypot(ax_c, ay_c)
        if n > a_lim:
            ax_c *= a_lim / n
            ay_c *= a_lim / n
        else:
            ki_dt = cfg.vel_xy_i_1_s2 * dt
            self._ix += ki_dt * evx
            self._iy += ki_dt * evy
            n = math.hypot(self._ix, self._iy)
            if n > cfg.vel_xy_imax_m_s2:
                self._ix *= cfg.vel_xy_imax_m_s2 / n
                self._iy *= cfg.vel_xy_imax_m_s2 / n
        fx_s = cy * ax_c + sy * ay_c
        fy_s = -sy * ax_c + cy * ay_c
        f_norm = math.sqrt(fx_s * fx_s + fy_s * fy_s + fz * fz)
        roll_des = math.asin(-fy_s / f_norm)
        pitch_des = math.atan2(fx_s, fz)
        d_roll = (roll_des - self._roll) * self._k_att
        d_pitch = (pitch_des - self._pitch) * self._k_att
        self._roll += d_roll
        self._pitch += d_pitch
        self._roll_rate = d_roll / dt
        self._pitch_rate = d_pitch / dt

        # 5. Yaw rate: clipped, lagged, acceleration-limited.
        cwz = min(max(cwz, -self._yaw_rate_max), self._yaw_rate_max)
        dw = (cwz - self._yaw_rate) * self._k_yaw
        dw = min(max(dw, -self._yaw_acc_dt), self._yaw_acc_dt)
        self._yaw_rate += dw
        self._yaw += self._yaw_rate * dt

        # 6. Forces: thrust along body z (angle-boosted), gravity, drag on air velocity.
        self._thr_az += (az_c - self._thr_az) * self._k_thr
        cr, sr = math.cos(self._roll), math.sin(self._roll)
        cp, sp_ = math.cos(self._pitch), math.sin(self._pitch)
        zbz = cp * cr
        thrust = (g + self._thr_az) / max(zbz, 0.5)
        thrust = min(max(thrust, 0.0), self._thrust_max)
        zbx_s, zby_s = sp_ * cr, -sr
        zbx = cy * zbx_s - sy * zby_s
        zby = sy * zbx_s + cy * zby_s
        vax, vay, vaz = self._vx - wind_w[0], self._vy - wind_w[1], self._vz - wind_w[2]
        k_drag = cfg.drag_linear_1_s + cfg.drag_quadratic_1_m * math.sqrt(
            vax * vax + vay * vay + vaz * vaz)
        self._vx += (thrust * zbx - k_drag * vax) * dt
        self._vy += (thrust * zby - k_drag * vay) * dt
        self._vz += (thrust * zbz - g - k_drag * vaz) * dt
        self._x += self._vx * dt
        self._y += self._vy * dt
        self._z += self._vz * dt

        # 7. Contact with the surface below.
        surf = self._surface.surface_at(self._x, self._y)
        if self._z - cfg.gear_height_m <= surf.height_m:
            if self._mode is FlightMode.TAKEOFF:
                self._hold_on_surface(surf)
            else:
                self._touch_down(surf)
        self._record_attitude()

    def advance(self, duration_s: float,
                wind_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Step for ``duration_s`` (a whole number of physics steps) in a constant wind."""
        steps = duration_s / self.dt_s
        n = round(steps)
        if n < 0 or abs(steps - n) > 1e-6:
            raise ValueError(f"duration_s = {duration_s!r} is not a whole number of "
                             f"physics steps of {self.dt_s!r} s")
        for _ in range(n):
            self.step(wind_w)

    def carry(self, position_w: tuple[float, float, float], yaw_rad: float,
              velocity_w: tuple[float, float, float], yaw_rate_rad_s: float) -> None:
        """Place the landed vehicle where the surface carrying it has moved it (the
        world calls this to keep it rigidly attached to a moving platform, exactly;
        the vehicle's own riding integrates the surface velocity). Only when landed."""
        if self._mode is not FlightMode.LANDED:
            raise RuntimeError(f"carry() is for a landed vehicle; mode is {self._mode.value}")
        self._x, self._y, self._z = position_w
        self._vx, self._vy, self._vz = velocity_w
        self._yaw = yaw_rad
        self._yaw_rate = yaw_rate_rad_s
        self._reset_targets()

    # ------------------------------------------------------------------ internals

    def _takeoff_profile(self, dt: float) -> None:
        """Move the altitude target to the take-off height on a trapezoid (climb at
        ``takeoff_speed_m_s``, accelerate and brake at ``accel_max_z_m_s2``); at
        the height, switch to GUIDED holding there (as a zero set-point would)."""
        cfg = self.config
        a = cfg.accel_max_z_m_s2
        remaining = self._z_goal - self._pz_t
        v = min(cfg.takeoff_speed_m_s, self._vz_t + a * dt,
                math.sqrt(2.0 * a * max(remaining, 0.0)))
        if v * dt >= remaining:
            self._pz_t = self._z_goal
            self._vz_t = self._az_t = 0.0
            self._mode = FlightMode.GUIDED
            self._last_sp_t = self._t
            self._cmd_vx = self._cmd_vy = self._cmd_vz = self._cmd_wz = 0.0
            return
        self._az_t = (v - self._vz_t) / dt
        self._vz_t = v
        self._pz_t += v * dt

    def _reset_targets(self) -> None:
        self._px_t, self._py_t, self._pz_t = self._x, self._y, self._z
        self._vx_t, self._vy_t, self._vz_t = self._vx, self._vy, self._vz
        self._ax_t = self._ay_t = self._az_t = 0.0
        self._ix = self._iy = 0.0

    def _settle_on_surface(self) -> None:
        surf = self._surface.surface_at(self._x, self._y)
        self._z = surf.height_m + self.config.gear_height_m
        self._vx, self._vy, self._vz = surf.vx_m_s, surf.vy_m_s, 0.0
        self._yaw_rate = surf.wz_rad_s
        self._roll = self._pitch = self._roll_rate = self._pitch_rate = 0.0
        self._thr_az = 0.0

    def _hold_on_surface(self, surf: SurfaceSample) -> None:
        """Still on the surface during a take-off: carried by it, targets follow."""
        self._z = surf.height_m + self.config.gear_height_m
        self._vx, self._vy = surf.vx_m_s, surf.vy_m_s
        self._vz = max(self._vz, 0.0)
        self._px_t, self._py_t = self._x, self._y
        self._vx_t, self._vy_t = self._vx, self._vy
        self._ax_t = self._ay_t = self._ix = self._iy = 0.0

    def _touch_down(self, surf: SurfaceSample) -> None:
        rel_vx, rel_vy = self._vx - surf.vx_m_s, self._vy - surf.vy_m_s
        self._touchdown = Touchdown(
            t_s=self._t,
            position_w=(self._x, self._y, surf.height_m + self.config.gear_height_m),
            yaw_rad=float(wrap_angle(self._yaw)),
            surface=surf.name,
            vertical_speed_m_s=-self._vz,
            horizontal_speed_m_s=math.hypot(rel_vx, rel_vy),
        )
        self._mode = FlightMode.LANDED
        self._timed_out = False
        self._settle_on_surface()
        self._reset_targets()

    def _ride_surface(self, dt: float) -> None:
        surf = self._surface.surface_at(self._x, self._y)
        self._x += surf.vx_m_s * dt
        self._y += surf.vy_m_s * dt
        self._yaw += surf.wz_rad_s * dt
        self._z = surf.height_m + self.config.gear_height_m
        self._vx, self._vy, self._vz = surf.vx_m_s, surf.vy_m_s, 0.0
        self._yaw_rate = surf.wz_rad_s

    def _record_attitude(self) -> None:
        i = self._n % self._ring_n
        self._ring_roll[i] = self._roll
        self._ring_pitch[i] = self._pitch

    # ------------------------------------------------------------------ outputs

    @property
    def t_s(self) -> float:
        return self._t

    @property
    def mode(self) -> FlightMode:
        return self._mode

    @property
    def landed(self) -> bool:
        return self._mode is FlightMode.LANDED

    @property
    def touchdown(self) -> Touchdown | None:
        """The last touchdown (cleared by a take-off), None while not landed since."""
        return self._touchdown

    @property
    def position_w(self) -> tuple[float, float, float]:
        return (self._x, self._y, self._z)

    @property
    def yaw_rad(self) -> float:
        return float(wrap_angle(self._yaw))

    @property
    def height_above_home_m(self) -> float:
        """Height of the body origin above the take-off point (the autopilot's altitude)."""
        return self._z - self._home_z

    @property
    def state(self) -> MultirotorState:
        """The ground-truth state now."""
        return MultirotorState(
            t_s=self._t, mode=self._mode,
            position_w=(self._x, self._y, self._z),
            velocity_w=(self._vx, self._vy, self._vz),
            yaw_rad=float(wrap_angle(self._yaw)), yaw_rate_rad_s=self._yaw_rate,
            roll_rad=self._roll, pitch_rad=self._pitch,
            roll_rate_rad_s=self._roll_rate, pitch_rate_rad_s=self._pitch_rate,
            guided_timed_out=self._timed_out, touchdown=self._touchdown,
        )

    def true_attitude(self) -> Attitude:
        """The true roll and pitch now (ground truth)."""
        return Attitude(t_s=self._t, roll_rad=self._roll, pitch_rad=self._pitch)

    def reported_attitude(self) -> Attitude:
        """The latest attitude the autopilot has delivered by now.

        Samples are taken at ``attitude_rate_hz`` (on the physics tick at or
        before each sample instant) and arrive ``attitude_latency_s`` later, with
        the vehicle's constant bias and white noise (seeded). ``t_s`` of the
        result is the sample's time, not its arrival: the estimator interpolates
        by it. Asking twice for the same sample returns the same value.
        """
        cfg = self.config
        k = math.floor((self._t - cfg.attitude_latency_s) * cfg.attitude_rate_hz + 1e-9)
        t_sample = k / cfg.attitude_rate_hz
        n_sample = math.floor((t_sample - self._t0) / self.dt_s + 1e-9)
        n_sample = min(max(n_sample, self._n - self._ring_n + 1, 0), self._n)
        if n_sample == self._report_key and self._report is not None:
            return self._report
        i = n_sample % self._ring_n
        roll, pitch = self._ring_roll[i], self._ring_pitch[i]
        if self._noise_std > 0:
            roll += float(self._rng.normal(0.0, self._noise_std))
            pitch += float(self._rng.normal(0.0, self._noise_std))
        self._report_key = n_sample
        self._report = Attitude(t_s=self._t0 + n_sample * self.dt_s,
                                roll_rad=roll + self._bias_roll,
                                pitch_rad=pitch + self._bias_pitch)
        return self._report

    @property
    def attitude_bias_rad(self) -> tuple[float, float]:
        """The constant (roll, pitch) bias of the reported attitude, rad."""
        return (self._bias_roll, self._bias_pitch)

    def T_w_b(self) -> NDArray[np.float64]:
        """The true pose of the body frame b (FLU) in w, 4x4: ``Rz(yaw) R_s_b``
        (:func:`T_w_b_from_attitude`)."""
        return T_w_b_from_attitude(self.yaw_rad, self._pitch, self._roll,
                                   (self._x, self._y, self._z))
