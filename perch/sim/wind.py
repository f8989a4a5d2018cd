"""Wind in the world frame w (ENU, z up): a mean wind, turbulence and discrete gusts.

- Mean wind: ``speed_m_s`` blowing **toward** ``direction_deg`` (degrees
  counter-clockwise from w +x; 90 = toward +y). Meteorologists name the
  opposite direction (where it comes from).
- Turbulence: three independent Ornstein-Uhlenbeck (first-order Gauss-Markov)
  processes along the mean wind (longitudinal), across it (lateral) and
  vertically, each with correlation time ``turbulence_time_s``; this is the
  first-order form of the Dryden model (Dryden's longitudinal spectrum is
  exactly first order, with ``T = L_u / V``). Standard deviations:
  ``turbulence_std_m_s`` horizontally, ``vertical_std_ratio`` times that
  vertically (MIL-F-8785C at low altitude: sigma_w / sigma_u about 0.5). The
  update is the exact discretisation, so the statistics do not depend on
  ``dt_s``.
- Gusts: optional discrete ``1 - cos`` gusts (MIL-F-8785C discrete gust shape).

Everything random takes one ``numpy.random.Generator``: the same seed gives the
same series. Normals are drawn in blocks, so one step costs about a microsecond.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from perch.checks import finite_number
from perch.errors import ConfigError

__all__ = ["Gust", "Wind", "WindConfig", "WindConfigError"]

_BLOCK = 4096


class WindConfigError(ConfigError):
    """An unknown or impossible wind parameter; names the field and value."""


def _number(owner: str, name: str, value: Any, *, minimum: float = 0.0,
            strict: bool = False) -> float:
    return finite_number(f"{owner}.{name}", value, WindConfigError, minimum=minimum,
                         strict=strict)


@dataclass(frozen=True)
class Gust:
    """A discrete ``1 - cos`` gust: from ``start_s`` it rises to ``peak_m_s`` and
    falls back over ``duration_s``, horizontally toward ``direction_deg`` (CCW from
    w +x), plus ``vertical_peak_m_s`` along w +z."""

    start_s: float
    duration_s: float
    peak_m_s: float
    direction_deg: float = 0.0
    vertical_peak_m_s: float = 0.0

    def __post_init__(self) -> None:
        _number("Gust", "start_s", self.start_s, minimum=-math.inf)
        _number("Gust", "duration_s", self.duration_s, strict=True)
        _number("Gust", "peak_m_s", self.peak_m_s)
        _number("Gust", "direction_deg", self.direction_deg, minimum=-math.inf)
        _number("Gust", "vertical_peak_m_s", self.vertical_peak_m_s, minimum=-math.inf)

    def velocity_w(self, t_s: float) -> tuple[float, float, float]:
        """The gust's wind velocity in w at time ``t_s`` (zero outside it), m/s."""
        phase = (t_s - self.start_s) / self.duration_s
        if phase <= 0.0 or phase >= 1.0:
            return (0.0, 0.0, 0.0)
        shape = 0.5 * (1.0 - math.cos(2.0 * math.pi * phase))
        d = math.radians(self.direction_deg)
        h = self.peak_m_s * shape
        return (h * math.cos(d), h * math.sin(d), self.vertical_peak_m_s * shape)


@dataclass(frozen=True)
class WindConfig:
    """Wind parameters (defaults: calm).

    speed_m_s : mean horizontal wind speed, >= 0.
    direction_deg : direction the mean wind blows toward, CCW from w +x.
    turbulence_std_m_s : standard deviation of the horizontal turbulence, >= 0.
    turbulence_time_s : correlation time of the turbulence, > 0.
    vertical_std_ratio : vertical over horizontal turbulence std, >= 0.
    gusts : discrete gusts added on top.
    """

    speed_m_s: float = 0.0
    direction_deg: float = 0.0
    turbulence_std_m_s: float = 0.0
    turbulence_time_s: float = 2.0
    vertical_std_ratio: float = 0.5
    gusts: tuple[Gust, ...] = ()

    def __post_init__(self) -> None:
        _number("WindConfig", "speed_m_s", self.speed_m_s)
        _number("WindConfig", "direction_deg", self.direction_deg, minimum=-math.inf)
        _number("WindConfig", "turbulence_std_m_s", self.turbulence_std_m_s)
        _number("WindConfig", "turbulence_time_s", self.turbulence_time_s, strict=True)
        _number("WindConfig", "vertical_std_ratio", self.vertical_std_ratio)
        for i, gust in enumerate(self.gusts):
            if not isinstance(gust, Gust):
                raise WindConfigError(f"WindConfig.gusts[{i}] must be a Gust, got {gust!r}")

    @property
    def mean_w(self) -> tuple[float, float, float]:
        """The mean wind velocity in w, m/s."""
        d = math.radians(self.direction_deg)
        return (self.speed_m_s * math.cos(d), self.speed_m_s * math.sin(d), 0.0)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> WindConfig:
        """From plain data (``gusts`` as a list of mappings); unknown keys are refused."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise WindConfigError(f"unknown wind parameter(s) {sorted(unknown)}; "
                                  f"known: {sorted(known)}")
        args = dict(data)
        gusts: Sequence[Any] = args.pop("gusts", ())
        gust_fields = {f.name for f in fields(Gust)}
        parsed: list[Gust] = []
        for i, g in enumerate(gusts):
            if not isinstance(g, Mapping) or set(g) - gust_fields:
                raise WindConfigError(f"wind gust {i}: expected a mapping with fields "
                                      f"{sorted(gust_fields)}, got {g!r}")
            try:
                parsed.append(Gust(**g))
            except TypeError as exc:
                raise WindConfigError(f"wind gust {i}: {exc}") from exc
        return cls(**args, gusts=tuple(parsed))


class Wind:
    """The wind velocity in w, stepped every ``dt_s`` from ``t_s``.

    rng : generator of the turbulence (the only random input).
    """

    def __init__(self, config: WindConfig, dt_s: float, rng: np.random.Generator,
                 t_s: float = 0.0) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"Wind dt_s must be finite and > 0, got {dt_s!r}")
        self.config = config
        self.dt_s = dt_s
        self._rng = rng
        self._t0 = t_s
        self._n = 0
        self._t = t_s
        d = math.radians(config.direction_deg)
        self._cd, self._sd = math.cos(d), math.sin(d)
        self._mean = config.mean_w
        sigma_h = config.turbulence_std_m_s
        self._sigma = (sigma_h, sigma_h, sigma_h * config.vertical_std_ratio)
        self._turbulent = sigma_h > 0
        self._phi = math.exp(-dt_s / config.turbulence_time_s)
        self._kick = math.sqrt(1.0 - self._phi * self._phi)
        # Start in the stationary distribution, so statistics hold from t = 0.
        if self._turbulent:
            u0 = rng.standard_normal(3)
            self._u, self._v, self._w = (float(u0[i]) * self._sigma[i] for i in range(3))
        else:
            self._u = self._v = self._w = 0.0
        self._block: list[list[float]] = []
        self._k = 0
        self._velocity = self._compose()

    def _compose(self) -> tuple[float, float, float]:
        u, v = self._u, self._v
        x = self._mean[0] + self._cd * u - self._sd * v
        y = self._mean[1] + self._sd * u + self._cd * v
        z = self._w
        for gust in self.config.gusts:
            gx, gy, gz = gust.velocity_w(self._t)
            x, y, z = x + gx, y + gy, z + gz
        return (x, y, z)

    def step(self) -> tuple[float, float, float]:
        """Advance one ``dt_s`` and return the wind velocity in w then, m/s."""
        if self._turbulent:
            if self._k >= len(self._block):
                self._block = self._rng.standard_normal((_BLOCK, 3)).tolist()
                self._k = 0
            n0, n1, n2 = self._block[self._k]
            self._k += 1
            phi, kick, s = self._phi, self._kick, self._sigma
            self._u = phi * self._u + kick * s[0] * n0
            self._v = phi * self._v + kick * s[1] * n1
            self._w = phi * self._w + kick * s[2] * n2
        self._n += 1
        self._t = self._t0 + self._n * self.dt_s
        self._velocity = self._compose()
        return self._velocity

    @property
    def t_s(self) -> float:
        return self._t

    @property
    def velocity_w(self) -> tuple[float, float, float]:
        """The wind velocity in w now, m/s."""
        return self._velocity
