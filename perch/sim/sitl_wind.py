"""The scenario's wind as ArduPilot SITL's ``SIM_WIND_*`` parameters.

``perch sim --vehicle external`` on an ArduCopter SITL sets these by ``PARAM_SET``
before take-off (:func:`perch.sim.external.run_external`), so a windy scenario means the
same wind in both vehicles as far as SITL can model it. Meanings and units are SITL's
(``libraries/SITL/SITL.cpp``, ``libraries/AP_HAL_SITL/SITL_State.cpp``,
``libraries/SITL/SIM_Aircraft.cpp::update_wind``):

=================  ==========================================  ==============================
parameter          SITL                                        from the scenario's ``wind``
=================  ==========================================  ==============================
``SIM_WIND_SPD``   mean speed, m/s                             ``speed_m_s`` (+ a gust's, live)
``SIM_WIND_DIR``   where it comes **from**, deg clockwise      ``direction_deg`` (toward, CCW
                   from true north (the air moves toward        from w +x) turned into the
                   ``-(cos d, sin d)`` in NED)                  vehicle's north by the anchor
``SIM_WIND_TURB``  turbulence std, m/s (each step a random      ``turbulence_std_m_s``
                   azimuth, first-order IIR 0.98 per step)
``SIM_WIND_TC``    time constant of SITL's slew to a new mean   0.2 s with gusts (follows the
                   (s, default 5)                               gust), else 5 (SITL's default)
``SIM_WIND_T``     profile: 0 square law up to                 1 (none): perch's wind is the
                   ``SIM_WIND_T_ALT`` (60 m), 1 none             same at every height
``SIM_WIND_DIR_Z`` vertical angle, deg                          0
=================  ==========================================  ==============================

What SITL cannot model is said, never dropped silently (:func:`sitl_wind_limits`): its
turbulence has no correlation time of its own (SITL's filter runs at its physics rate:
tens of ms, not ``turbulence_time_s``) and the same std vertically (not
``vertical_std_ratio``); discrete gusts have no SITL parameter, so
:class:`GustSchedule` changes ``SIM_WIND_SPD`` and ``SIM_WIND_DIR`` during each gust
(the mean plus the gust's ``1 - cos`` velocity, every ``update_s``); a gust's vertical
part is not sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from perch.sim.wind import WindConfig

__all__ = ["GustSchedule", "sitl_wind_dir_deg", "sitl_wind_limits", "sitl_wind_params"]

#: SIM_WIND_TC while gusts are played (s): short enough to follow a 3 s gust.
GUST_TC_S = 0.2
#: SITL's default SIM_WIND_TC (s).
DEFAULT_TC_S = 5.0


def sitl_wind_dir_deg(vx_w_m_s: float, vy_w_m_s: float, rotation_rad: float) -> float:
    """``SIM_WIND_DIR`` (deg, where the wind comes from, clockwise from north, [0, 360))
    for the air velocity ``(vx, vy)`` in w; the vehicle's local ENU is turned by
    ``rotation_rad`` (+ CCW) into w (:class:`perch.sim.external.Anchor`)."""
    toward_local_rad = math.atan2(vy_w_m_s, vx_w_m_s) - rotation_rad  # CCW from east
    bearing_toward_deg = 90.0 - math.degrees(toward_local_rad)
    return (bearing_toward_deg + 180.0) % 360.0


def sitl_wind_params(wind: WindConfig, rotation_rad: float) -> dict[str, float]:
    """The ``SIM_WIND_*`` values for ``wind`` at its mean (no gust), the vehicle's local
    frame turned by ``rotation_rad`` into w (module docstring)."""
    vx, vy, _ = wind.mean_w
    direction = (sitl_wind_dir_deg(vx, vy, rotation_rad) if wind.speed_m_s > 0 else
                 sitl_wind_dir_deg(math.cos(math.radians(wind.direction_deg)),
                                   math.sin(math.radians(wind.direction_deg)), rotation_rad))
    return {"SIM_WIND_SPD": float(wind.speed_m_s), "SIM_WIND_DIR": round(direction, 3),
            "SIM_WIND_TURB": float(wind.turbulence_std_m_s),
            "SIM_WIND_TC": GUST_TC_S if wind.gusts else DEFAULT_TC_S,
            "SIM_WIND_T": 1.0, "SIM_WIND_DIR_Z": 0.0}


def sitl_wind_limits(wind: WindConfig) -> list[str]:
    """What of ``wind`` SITL flies differently, one sentence each (empty when nothing)."""
    out: list[str] = []
    if wind.turbulence_std_m_s > 0:
        out.append(f"SITL's turbulence (SIM_WIND_TURB {wind.turbulence_std_m_s:g} m/s) has "
                   f"its own short correlation and the same std vertically, not "
                   f"turbulence_time_s {wind.turbulence_time_s:g} s and vertical_std_ratio "
                   f"{wind.vertical_std_ratio:g}")
    if any(g.vertical_peak_m_s != 0 for g in wind.gusts):
        out.append("the gusts' vertical_peak_m_s is not sent to SITL (horizontal only)")
    if wind.gusts:
        out.append(f"{len(wind.gusts)} gust(s) played by changing SIM_WIND_SPD and "
                   f"SIM_WIND_DIR during each (SIM_WIND_TC {GUST_TC_S:g} s)")
    return out


@dataclass
class GustSchedule:
    """The ``SIM_WIND_SPD`` / ``SIM_WIND_DIR`` to send during the scenario's gusts.

    wind : the scenario's wind; rotation_rad : the anchor's (see :func:`sitl_wind_dir_deg`).
    update_s : scenario seconds between updates while a gust blows.

    :meth:`due` is called with the scenario time (s since its start) as often as
    wanted; it returns the values to send now, or None. After each gust the mean is
    sent once more.
    """

    wind: WindConfig
    rotation_rad: float
    update_s: float = 0.2
    _next_s: float = -math.inf
    _gusting: bool = False

    def due(self, t_s: float) -> dict[str, float] | None:
        if not self.wind.gusts or t_s < self._next_s:
            return None
        gx = gy = 0.0
        active = False
        for g in self.wind.gusts:
            if g.start_s < t_s < g.start_s + g.duration_s:
                active = True
                x, y, _ = g.velocity_w(t_s)
                gx, gy = gx + x, gy + y
        if not active and not self._gusting:
            return None
        self._gusting = active
        self._next_s = t_s + self.update_s
        mx, my, _ = self.wind.mean_w
        vx, vy = mx + gx, my + gy
        speed = math.hypot(vx, vy)
        if speed == 0:
            return {"SIM_WIND_SPD": 0.0}
        return {"SIM_WIND_SPD": round(speed, 3),
                "SIM_WIND_DIR": round(sitl_wind_dir_deg(vx, vy, self.rotation_rad), 3)}
