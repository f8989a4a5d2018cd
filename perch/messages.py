"""Plain data passed between the boxes of the pipeline.

camera frame + attitude -> estimator -> :class:`PoseEstimate` -> high-level
controller -> set-point generator -> :class:`VelocitySetpoint` -> autopilot.

Every message is a frozen dataclass carrying the time it describes, in
seconds on the clock of the process that made it. Frames and signs are those
of ``docs/conventions.md``: ``s`` is the stabilized frame (FLU, level, UAV
heading), ``p`` the pattern frame (z up out of the platform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "STATUS_FIELDS",
    "Attitude",
    "MarkerPose",
    "PoseEstimate",
    "RelativePose",
    "VehicleStatus",
    "VelocitySetpoint",
]


def _check_finite(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class Attitude:
    """Roll and pitch of the body frame ``b`` (FLU) relative to level.

    Angles are the FLU Euler angles of ``R_s_b = Rz(0) Ry(pitch_rad) Rx(roll_rad)``:

    - ``roll_rad``: rotation about body x (forward); positive = right side down
      (the same sign as the autopilot's roll).
    - ``pitch_rad``: rotation about body y (left); positive = nose **down**
      (the opposite sign of the autopilot's pitch, which is positive nose up).

    Use :meth:`from_autopilot` to build one from what an autopilot reports
    (MAVLink ``ATTITUDE``: roll positive right side down, pitch positive nose up).
    """

    t_s: float
    roll_rad: float
    pitch_rad: float

    def __post_init__(self) -> None:
        _check_finite("Attitude", t_s=self.t_s, roll_rad=self.roll_rad, pitch_rad=self.pitch_rad)

    @classmethod
    def from_autopilot(cls, t_s: float, roll_rad: float, pitch_rad: float) -> Attitude:
        """From aerospace roll (right side down +) and pitch (nose up +), radians."""
        return cls(t_s=t_s, roll_rad=roll_rad, pitch_rad=-pitch_rad)

    @classmethod
    def level(cls, t_s: float = 0.0) -> Attitude:
        return cls(t_s=t_s, roll_rad=0.0, pitch_rad=0.0)


@dataclass(frozen=True)
class RelativePose:
    """A 4-DOF relative pose: position (m) and yaw (rad, wrapped to (-pi, pi]).

    Which frame in which is said by the field holding it (``pattern_in_stabilized``
    is ``T_s_p``: the pattern origin in ``s``, z < 0 when flying above it;
    ``uav_in_pattern`` is ``T_p_s``: z = height above the pattern).
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float

    def __post_init__(self) -> None:
        _check_finite("RelativePose", x_m=self.x_m, y_m=self.y_m, z_m=self.z_m,
                      yaw_rad=self.yaw_rad)

    def as_dict(self) -> dict[str, float]:
        return {"x": self.x_m, "y": self.y_m, "z": self.z_m, "yaw": self.yaw_rad}


@dataclass(frozen=True)
class MarkerPose:
    """One marker's own estimate of the pattern pose ``T_s_p`` (before fusion).

    ``quaternion_xyzw`` is the full orientation of ``p`` in ``s`` (scalar last,
    SciPy order), kept so that per-marker roll/pitch can be inspected (figures
    10 and 11 of the paper). ``area_px`` is the marker's area in the image.
    """

    marker_id: int
    position_s_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    yaw_rad: float
    area_px: float
    reprojection_error_px: float
    rejected: bool = False


@dataclass(frozen=True)
class PoseEstimate:
    """The fused relative pose for one camera frame.

    ``t_s`` is the capture time of the image (not the time the estimate was
    computed); ``pattern_in_stabilized`` and ``uav_in_pattern`` are inverses of
    each other. ``reprojection_error_px`` is the RMS reprojection error of the
    used markers' corners under the fused pose, the quality figure.
    """

    t_s: float
    pattern_in_stabilized: RelativePose
    uav_in_pattern: RelativePose
    method: str
    marker_ids: tuple[int, ...]
    marker_areas_px: tuple[float, ...]
    reprojection_error_px: float
    rejected_ids: tuple[int, ...] = ()
    per_marker: tuple[MarkerPose, ...] = field(default=(), repr=False)


@dataclass(frozen=True)
class VelocitySetpoint:
    """Speed set-point in the stabilized frame ``s`` (FLU).

    ``vx_m_s`` forward, ``vy_m_s`` left, ``vz_m_s`` up, ``wz_rad_s`` yaw rate,
    positive counter-clockwise seen from above. The autopilot adapter alone
    converts this to the autopilot's frame.
    """

    t_s: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    wz_rad_s: float

    def __post_init__(self) -> None:
        _check_finite("VelocitySetpoint", t_s=self.t_s, vx_m_s=self.vx_m_s, vy_m_s=self.vy_m_s,
                      vz_m_s=self.vz_m_s, wz_rad_s=self.wz_rad_s)

    @classmethod
    def zero(cls, t_s: float) -> VelocitySetpoint:
        return cls(t_s=t_s, vx_m_s=0.0, vy_m_s=0.0, vz_m_s=0.0, wz_rad_s=0.0)


@dataclass(frozen=True)
class VehicleStatus:
    """What the autopilot reports about the vehicle, at time ``t_s``.

    armed, in_air, landed : flight state (landed = on a surface, motors idle or off).
    guided : the autopilot is in the mode that accepts perch's set-points
        (ArduPilot GUIDED, PX4 OFFBOARD); False when a pilot took over.
    velocity_s : (vx_m_s, vy_m_s, vz_m_s) velocity in the stabilized frame (FLU),
        as the autopilot estimates it; None if unknown.
    yaw_rate_rad_s : yaw rate, positive counter-clockwise seen from above.
    altitude_m : height above the take-off point (the autopilot's own estimate,
        not the height above the robot), None if unknown.
    attitude : the latest roll/pitch (FLU, see :class:`perch.messages.Attitude`).
    ages_s : how old each field's data is, by field name (``"armed"``, ``"in_air"``,
        ``"landed"``, ``"guided"``, ``"velocity_s"``, ``"yaw_rate_rad_s"``,
        ``"altitude_m"``, ``"attitude"``): seconds since the message it comes from
        arrived (``math.inf`` for a field never received). A field older than the
        adapter's limit is reported as missing (None) and its age kept here, so
        "missing" and "stale" can be told apart (``docs/mavlink.md``, Freshness).
        Empty (the default) when the source does not say: then every field is as
        current as ``t_s``. Read it with :meth:`age_s`.
    """

    t_s: float
    armed: bool
    in_air: bool
    landed: bool
    guided: bool
    velocity_s: tuple[float, float, float] | None
    yaw_rate_rad_s: float | None
    altitude_m: float | None
    attitude: Attitude | None
    ages_s: dict[str, float] = field(default_factory=dict, hash=False)

    def age_s(self, name: str) -> float:
        """The age (s) of field ``name``'s data; 0.0 when the source gave no ages."""
        if name not in STATUS_FIELDS:
            raise ValueError(f"VehicleStatus has no field {name!r}; fields with an age: "
                             f"{', '.join(STATUS_FIELDS)}")
        return self.ages_s.get(name, 0.0)


#: The :class:`VehicleStatus` fields that carry an age in ``VehicleStatus.ages_s``.
STATUS_FIELDS: tuple[str, ...] = ("armed", "in_air", "landed", "guided", "velocity_s",
                                  "yaw_rate_rad_s", "altitude_m", "attitude")
