"""PX4 SIH's ground truth over MAVLink, for ``perch sim --vehicle external``'s camera and
touchdown: ``HIL_STATE_QUATERNION`` (message 115).

PX4 streams it (``src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp``) from its
ground-truth topics, which only a simulator publishes (SIH: ``vehicle_attitude_groundtruth``,
``vehicle_global_position_groundtruth``, ``vehicle_local_position_groundtruth``,
``vehicle_angular_velocity_groundtruth``), on any link that asks for it with
``MAV_CMD_SET_MESSAGE_INTERVAL`` (``MavlinkReceiver::set_message_interval``: every stream
PX4 knows). What PX4 puts in it:

- ``attitude_quaternion`` (w, x, y, z): body FRD to NED, float;
- ``lat``, ``lon`` (degE7, int: 1.1 cm steps), ``alt`` (mm above mean sea level), from the
  global position truth; ``vx``, ``vy``, ``vz`` (cm/s, NED) from the local one;
- ``rollspeed``, ``pitchspeed``, ``yawspeed`` (rad/s, body FRD);
- ``time_usec`` **0** (PX4 leaves it unset): a sample is stamped with the vehicle's time
  when it arrives (``clock="vehicle"``: the newest ``time_boot_ms`` of ``ATTITUDE`` and
  ``LOCAL_POSITION_NED``, sent in the same pass of PX4's MAVLink loop).

This is the simulator's truth, never the vehicle's: the flight code (estimator,
controller) keeps reading only ``ATTITUDE`` and ``LOCAL_POSITION_NED``; only the simulated
camera and the scoring read :class:`GroundTruth`. A real PX4 vehicle publishes no
ground-truth topics and so sends nothing (:meth:`GroundTruth.wait` then returns False).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from perch.autopilot.frames import (
    attitude_from_mavlink,
    enu_from_ned,
    yaw_enu_from_ned,
    yaw_rate_flu_from_ned,
)
from perch.autopilot.mavlink import LocalPose, MavlinkAutopilot, mavlink
from perch.geometry import AttitudeHistory
from perch.messages import Attitude

__all__ = ["EARTH_RADIUS_M", "GroundTruth", "euler_from_quaternion_ned"]

#: PX4's ``CONSTANTS_RADIUS_OF_EARTH`` (m), for the local projection of lat/lon.
EARTH_RADIUS_M = 6371000.0
#: HIL_STATE_QUATERNION's message id.
MSG_ID = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_NAME = "HIL_STATE_QUATERNION"


def euler_from_quaternion_ned(w: float, x: float, y: float, z: float
                              ) -> tuple[float, float, float]:
    """Aerospace Z-Y-X Euler angles ``(roll, pitch, yaw)`` (rad; MAVLink's: roll + right
    side down, pitch + nose up, yaw clockwise from north) of a body FRD -> NED unit
    quaternion (w, x, y, z; normalised here). Raises ValueError for a zero or non-finite
    quaternion, quoting it."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 1e-6):
        raise ValueError(f"quaternion (w, x, y, z) = {(w, x, y, z)!r} is not a rotation")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class GroundTruth:
    """The simulator's truth from ``HIL_STATE_QUATERNION``, as the vehicle's pose source
    of :class:`perch.sim.external.ExternalVehicle` (the same three methods as the adapter:
    :meth:`local_pose`, :meth:`attitude_at`, :meth:`latest_attitude`).

    Positions are ENU from the first sample's lat/lon/alt (an equirectangular projection
    about it: under 1 mm off within 100 m), stamped on the adapter's clock on arrival.
    A sample with a non-finite or impossible field, or a zero quaternion, is dropped and
    counted (:attr:`dropped`).

    ap : the adapter; :meth:`start` asks it for the stream and hands its messages here.
    history_s : attitude history kept (s).
    """

    def __init__(self, ap: MavlinkAutopilot, history_s: float = 5.0) -> None:
        self.ap = ap
        self._lock = threading.Lock()
        self._ref: tuple[float, float, float] | None = None  # lat, lon (rad), alt (m)
        self._latest: LocalPose | None = None
        self._attitudes = AttitudeHistory(history_s)
        self.received = 0
        self.dropped = 0

    def start(self, rate_hz: float) -> None:
        """Hand the adapter's ``HIL_STATE_QUATERNION`` here and ask for it at ``rate_hz``;
        :class:`~perch.autopilot.mavlink.CommandRefused` if the autopilot cannot stream it."""
        self.ap.subscribe(_NAME, self.on_message)
        self.ap.set_message_interval(MSG_ID, rate_hz)

    def wait(self, timeout_s: float) -> bool:
        """True once a sample arrived (within ``timeout_s`` wall seconds), else False."""
        deadline = time.monotonic() + timeout_s
        while self.local_pose() is None:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def on_message(self, msg: Any) -> None:
        """One ``HIL_STATE_QUATERNION`` (from the adapter's receive thread)."""
        est = self.ap.local_pose()
        t_s = max(self.ap.time_s(), est.t_s if est is not None else -math.inf)
        try:
            q = [float(c) for c in msg.attitude_quaternion]
            roll, pitch, yaw_ned = euler_from_quaternion_ned(*q)
            lat = math.radians(int(msg.lat) * 1e-7)
            lon = math.radians(int(msg.lon) * 1e-7)
            alt = int(msg.alt) * 1e-3
            vn, ve, vd = (int(msg.vx) * 1e-2, int(msg.vy) * 1e-2, int(msg.vz) * 1e-2)
            yawspeed = float(msg.yawspeed)
            if not (abs(lat) <= 0.5 * math.pi and abs(lon) <= math.pi
                    and math.isfinite(yawspeed)):
                raise ValueError(f"lat {msg.lat}, lon {msg.lon}, yawspeed {msg.yawspeed}")
        except (TypeError, ValueError):
            with self._lock:
                self.dropped += 1
            return
        with self._lock:
            if self._ref is None:
                self._ref = (lat, lon, alt)
            lat0, lon0, alt0 = self._ref
            north = (lat - lat0) * EARTH_RADIUS_M
            east = (lon - lon0) * math.cos(lat0) * EARTH_RADIUS_M
            x, y, z = enu_from_ned(north, east, alt0 - alt)
            vx, vy, vz = enu_from_ned(vn, ve, vd)
            if self._latest is not None and t_s <= self._latest.t_s:
                t_s = self._latest.t_s + 1e-6  # two in one ATTITUDE period: keep order
            self._latest = LocalPose(t_s=t_s, x_e_m=x, y_n_m=y, z_u_m=z, vx_e_m_s=vx,
                                     vy_n_m_s=vy, vz_u_m_s=vz,
                                     yaw_enu_rad=yaw_enu_from_ned(yaw_ned),
                                     yaw_rate_rad_s=yaw_rate_flu_from_ned(yawspeed))
            self._attitudes.append(attitude_from_mavlink(t_s, roll, pitch))
            self.received += 1

    def local_pose(self) -> LocalPose | None:
        """The newest true pose (ENU from the first sample, adapter clock), or None."""
        with self._lock:
            return self._latest

    def attitude_at(self, t_s: float) -> Attitude | None:
        """True roll and pitch (FLU) at ``t_s``, linear between samples; None outside."""
        with self._lock:
            return self._attitudes.at(t_s)

    def latest_attitude(self) -> Attitude | None:
        """The newest true roll and pitch, or None."""
        with self._lock:
            return self._attitudes.latest
