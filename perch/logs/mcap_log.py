"""Flight logs: every run recorded as one MCAP file that Foxglove opens.

Channels (topic, encoding, schema):

- ``/camera/image``: ``foxglove.CompressedImage`` (protobuf), the camera frames,
  JPEG (or PNG), frame ``camera``;
- ``/camera/calibration``: ``foxglove.CameraCalibration`` (protobuf), the
  intrinsics, once, with the first frame;
- ``/perch/estimate``: ``foxglove.PoseInFrame`` (protobuf), the pattern's pose
  ``T_s_p`` (level, from the 4-DOF view) in frame ``s``;
- ``/perch/estimate/detail``: ``perch.PoseEstimate`` (JSON), the whole estimate
  (both views, markers, per-marker poses);
- ``/perch/attitude``: ``perch.Attitude`` (JSON), FLU roll and pitch
  (``docs/conventions.md``: pitch positive nose down);
- ``/perch/setpoint``: ``perch.VelocitySetpoint`` (JSON), ``vx, vy, vz, wz`` in
  ``s`` (FLU) as sent to the autopilot;
- ``/perch/mode``: ``perch.ControllerOutput`` (JSON), mode, state, action,
  set-point and events of each control step;
- ``/perch/events``: ``foxglove.Log`` (protobuf), free-text events (Foxglove's
  Log panel);
- ``/sim/truth``: ``perch.Truth`` (JSON), simulator only, whatever truth the
  runner records.

Why this mix: the image and pose channels use Foxglove's own protobuf
schemas (``foxglove-schemas-protobuf``, registered with
``mcap-protobuf-support``), so Foxglove's Image and 3D panels show them and
the JPEG bytes are stored as they are (JSON would have to base64 them).
perch's own messages are JSON with a JSON Schema, which Foxglove's Plot and
Raw Message panels read field by field (``/perch/attitude.roll_rad``), and
which stays readable without perch. All three packages are pure-Python
wheels on PyPI.

Times: every message's log and publish time is its ``t_s`` in integer
nanoseconds (``round(t_s * 1e9)``, so ``t_s >= 0``) on the run's clock
(stated in the ``perch`` metadata record: ``"sim"`` or ``"monotonic"``). JSON
messages also carry ``t_s`` itself, exactly. Messages are stored in the
order they were written.

The metadata record ``perch`` holds the perch version, the clock, and (when
given) the camera model (``CameraModel.to_dict``) and the pattern
(``Pattern.to_dict``), so that a log can be replayed without its calibration
file.
"""

from __future__ import annotations

import json
import math
import struct
import sys
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.message import DecodeError
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from numpy.typing import NDArray

from perch import __version__
from perch.camera import CameraError, CameraModel
from perch.checks import is_finite_number
from perch.errors import PerchError
from perch.messages import Attitude, MarkerPose, PoseEstimate, RelativePose, VelocitySetpoint
from perch.mission.commands import Mode
from perch.mission.types import Action, ControllerOutput
from perch.pattern import Marker, Pattern, PatternError
from perch.sources.base import Frame, check_image

__all__ = [
    "COMPRESSION",
    "IMAGE_FORMATS",
    "JPEG_QUALITY_DEFAULT",
    "MCAP_MAGIC",
    "SCHEMAS",
    "TOPICS",
    "FlightLogError",
    "FlightLogReader",
    "FlightLogWriter",
    "FrameGate",
    "LogEvent",
    "LogMessage",
    "TruncatedLogError",
    "Truth",
    "check_writer_options",
    "ns_from_s",
    "open_log_file",
]

#: The topics perch writes, by what they carry.
TOPICS = {
    "image": "/camera/image",
    "calibration": "/camera/calibration",
    "estimate": "/perch/estimate",
    "estimate_detail": "/perch/estimate/detail",
    "attitude": "/perch/attitude",
    "setpoint": "/perch/setpoint",
    "mode": "/perch/mode",
    "events": "/perch/events",
    "truth": "/sim/truth",
}

#: Schema name of each topic (what the MCAP summary lists).
SCHEMAS = {
    TOPICS["image"]: "foxglove.CompressedImage",
    TOPICS["calibration"]: "foxglove.CameraCalibration",
    TOPICS["estimate"]: "foxglove.PoseInFrame",
    TOPICS["estimate_detail"]: "perch.PoseEstimate",
    TOPICS["attitude"]: "perch.Attitude",
    TOPICS["setpoint"]: "perch.VelocitySetpoint",
    TOPICS["mode"]: "perch.ControllerOutput",
    TOPICS["events"]: "foxglove.Log",
    TOPICS["truth"]: "perch.Truth",
}

IMAGE_FORMATS = ("jpeg", "png")
#: JPEG quality of the camera images unless told otherwise (1..100).
JPEG_QUALITY_DEFAULT = 90
#: How the MCAP chunks are compressed (zstd: the ``zstandard`` package, declared).
COMPRESSION = CompressionType.ZSTD

_FRAME_S = "s"
_FRAME_CAMERA = "camera"
_METADATA = "perch"


#: What the mcap library raises on bytes that are not (or no longer) MCAP; its
#: record parser lets struct.error through on a record cut short.
_READ_ERRORS = (McapError, EOFError, ValueError, OSError, struct.error)
#: The 8 bytes every MCAP file starts (and ends) with.
MCAP_MAGIC = b"\x89MCAP0\r\n"


class FlightLogError(PerchError, ValueError):
    """A flight log cannot be written or read; the message names the file."""


class TruncatedLogError(FlightLogError):
    """A log without a valid summary at its end (a recording that did not finish):
    ``FlightLogReader(path, recover=True)`` reads what was written.

    path : the file. detail : what the MCAP reader said.
    """

    def __init__(self, path: Path, detail: str) -> None:
        self.path = path
        self.detail = detail
        super().__init__(f"{path}: truncated or corrupt MCAP: no valid summary at its end "
                         f"({detail}); the recording did not finish (a crash?): "
                         f"FlightLogReader(path, recover=True) reads what was written")


@dataclass(frozen=True)
class Truth:
    """Simulator truth at ``t_s``: a JSON-serializable mapping (the runner chooses the keys)."""

    t_s: float
    values: Mapping[str, Any]


@dataclass(frozen=True)
class LogEvent:
    """A free-text event at ``t_s`` (``/perch/events``)."""

    t_s: float
    text: str


@dataclass(frozen=True)
class LogMessage:
    """One message read back: its topic, log time (ns) and perch object.

    value : :class:`~perch.sources.base.Frame` (``/camera/image``; ``source`` is
        ``"log"``, ``index`` the frame's number in the log), :class:`Attitude`,
        :class:`PoseEstimate`, :class:`VelocitySetpoint`, :class:`ControllerOutput`,
        :class:`LogEvent`, :class:`Truth` or :class:`CameraModel` (calibration).
    """

    topic: str
    log_time_ns: int
    value: Any


def ns_from_s(t_s: float) -> int:
    """Log time (integer ns) of a time in seconds; raises ValueError if negative or not finite."""
    if not (is_finite_number(t_s) and t_s >= 0):
        raise ValueError(f"log times must be finite seconds >= 0, got {t_s!r}")
    return round(t_s * 1e9)


def check_writer_options(path: Path, *, image_format: str, jpeg_quality: int,
                         image_rate_hz: float | None, chunk_size_bytes: int) -> None:
    """Raise :class:`FlightLogError` naming ``path`` and the value if one of
    :class:`FlightLogWriter`'s options is wrong (its docstring says what each is)."""
    if image_format not in IMAGE_FORMATS:
        raise FlightLogError(f"{path}: image_format must be one of {IMAGE_FORMATS}, "
                             f"got {image_format!r}")
    if isinstance(jpeg_quality, bool) or not (isinstance(jpeg_quality, int)
                                              and 1 <= jpeg_quality <= 100):
        raise FlightLogError(f"{path}: jpeg_quality must be an integer 1..100, "
                             f"got {jpeg_quality!r}")
    if image_rate_hz is not None and (
            isinstance(image_rate_hz, bool) or not isinstance(image_rate_hz, int | float)
            or not (math.isfinite(image_rate_hz) and image_rate_hz > 0)):
        raise FlightLogError(f"{path}: image_rate_hz must be a finite number > 0 "
                             f"(or None: every frame), got {image_rate_hz!r}")
    if isinstance(chunk_size_bytes, bool) or not (isinstance(chunk_size_bytes, int)
                                                  and chunk_size_bytes > 0):
        raise FlightLogError(f"{path}: chunk_size_bytes must be a positive integer, "
                             f"got {chunk_size_bytes!r}")


def open_log_file(path: Path) -> IO[bytes]:
    """``path`` opened for writing (created or emptied); raises :class:`FlightLogError`
    naming it if it cannot be."""
    try:
        return open(path, "wb")
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot create the log: {exc.strerror}") from None


class FrameGate:
    """Which camera frames a log keeps: at most ``image_rate_hz`` a second (None: every
    one). A frame is kept when at least ``1 / image_rate_hz`` s (less 1 ms, for clock
    jitter) have passed since the last kept one; the others are counted in
    :attr:`frames_left_out`. Given only the frames it kept, a second gate keeps them
    all (so a writer in another process, :mod:`perch.sim.output_worker`, can be sent
    only those)."""

    def __init__(self, path: Path, image_rate_hz: float | None) -> None:
        self.path = path
        self.image_rate_hz = None if image_rate_hz is None else float(image_rate_hz)
        #: Frames :meth:`admit` left out.
        self.frames_left_out = 0
        self._next_ns: int | None = None

    def admit(self, t_s: float, image: NDArray[np.uint8]) -> int | None:
        """The log time (ns) of the frame at ``t_s`` if it is kept, None if it is left out.
        Raises :class:`FlightLogError` naming the file for a bad time or image."""
        try:
            ns = ns_from_s(t_s)
        except ValueError as exc:
            raise FlightLogError(f"{self.path}: {TOPICS['image']}: {exc}") from None
        reason = check_image(image, None)
        if reason is not None:
            raise FlightLogError(f"{self.path}: frame at {t_s!r} s: {reason}")
        if self.image_rate_hz is not None:
            if self._next_ns is not None and ns < self._next_ns:
                self.frames_left_out += 1
                return None
            self._next_ns = ns + round(1e9 / self.image_rate_hz) - 1_000_000
        return ns


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _seconds(stamp: Timestamp) -> float:
    return (stamp.seconds * 1_000_000_000 + stamp.nanos) / 1e9


def _number(description: str) -> dict[str, str]:
    return {"type": "number", "description": description}


_T_S = _number("time, s, on the run's clock (the perch metadata's 'clock')")
_POSE_SCHEMA = {
    "type": "object",
    "properties": {"x": _number("m"), "y": _number("m"), "z": _number("m"),
                   "yaw": _number("rad, (-pi, pi]")},
}
_SETPOINT_SCHEMA = {
    "type": "object",
    "description": "speed set-point in the stabilized frame s (FLU): forward, left, up, "
                   "counter-clockwise",
    "properties": {"t_s": _T_S, "vx_m_s": _number("forward, m/s"),
                   "vy_m_s": _number("left, m/s"), "vz_m_s": _number("up, m/s"),
                   "wz_rad_s": _number("yaw rate, rad/s, counter-clockwise seen from above")},
}
_JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "perch.Attitude": {
        "type": "object",
        "description": "FLU roll and pitch of the body relative to level (docs/conventions.md)",
        "properties": {"t_s": _T_S,
                       "roll_rad": _number("about body x (forward), positive right side down"),
                       "pitch_rad": _number("about body y (left), positive nose DOWN")},
    },
    "perch.VelocitySetpoint": _SETPOINT_SCHEMA,
    "perch.PoseEstimate": {
        "type": "object",
        "description": "fused relative pose of one frame (perch.messages.PoseEstimate)",
        "properties": {
            "t_s": _T_S,
            "pattern_in_stabilized": {**_POSE_SCHEMA, "description": "T_s_p: z < 0 above it"},
            "uav_in_pattern": {**_POSE_SCHEMA, "description": "T_p_s: z = height"},
            "method": {"type": "string"},
            "marker_ids": {"type": "array", "items": {"type": "integer"}},
            "marker_areas_px": {"type": "array", "items": {"type": "number"}},
            "reprojection_error_px": _number("RMS corner reprojection error, px"),
            "rejected_ids": {"type": "array", "items": {"type": "integer"}},
            "per_marker": {"type": "array", "items": {"type": "object"}},
        },
    },
    "perch.ControllerOutput": {
        "type": "object",
        "description": "the high-level controller's decision of one step",
        "properties": {
            "t_s": _T_S,
            "action": {"type": "string", "enum": [a.value for a in Action]},
            "mode": {"type": "string", "enum": [m.value for m in Mode]},
            "state": {"type": "string"},
            "setpoint": {"oneOf": [_SETPOINT_SCHEMA, {"type": "null"}]},
            "takeoff_height_m": {"oneOf": [_number("m"), {"type": "null"}]},
            "events": {"type": "array", "items": {"type": "string"}},
        },
    },
    "perch.Truth": {
        "type": "object",
        "description": "simulator truth; keys chosen by the runner",
        "properties": {"t_s": _T_S, "values": {"type": "object"}},
    },
}


# -- perch objects <-> JSON ------------------------------------------------------------------


def _setpoint_dict(sp: VelocitySetpoint) -> dict[str, float]:
    return {"t_s": sp.t_s, "vx_m_s": sp.vx_m_s, "vy_m_s": sp.vy_m_s, "vz_m_s": sp.vz_m_s,
            "wz_rad_s": sp.wz_rad_s}


def _setpoint_from(d: Mapping[str, Any]) -> VelocitySetpoint:
    return VelocitySetpoint(t_s=d["t_s"], vx_m_s=d["vx_m_s"], vy_m_s=d["vy_m_s"],
                            vz_m_s=d["vz_m_s"], wz_rad_s=d["wz_rad_s"])


def _pose_from(d: Mapping[str, Any]) -> RelativePose:
    return RelativePose(x_m=d["x"], y_m=d["y"], z_m=d["z"], yaw_rad=d["yaw"])


def _estimate_dict(est: PoseEstimate) -> dict[str, Any]:
    return {
        "t_s": est.t_s,
        "pattern_in_stabilized": est.pattern_in_stabilized.as_dict(),
        "uav_in_pattern": est.uav_in_pattern.as_dict(),
        "method": est.method,
        "marker_ids": list(est.marker_ids),
        "marker_areas_px": list(est.marker_areas_px),
        "reprojection_error_px": est.reprojection_error_px,
        "rejected_ids": list(est.rejected_ids),
        "per_marker": [{
            "marker_id": m.marker_id, "position_s_m": list(m.position_s_m),
            "quaternion_xyzw": list(m.quaternion_xyzw), "yaw_rad": m.yaw_rad,
            "area_px": m.area_px, "reprojection_error_px": m.reprojection_error_px,
            "rejected": m.rejected} for m in est.per_marker],
    }


def _estimate_from(d: Mapping[str, Any]) -> PoseEstimate:
    return PoseEstimate(
        t_s=d["t_s"],
        pattern_in_stabilized=_pose_from(d["pattern_in_stabilized"]),
        uav_in_pattern=_pose_from(d["uav_in_pattern"]),
        method=d["method"],
        marker_ids=tuple(d["marker_ids"]),
        marker_areas_px=tuple(d["marker_areas_px"]),
        reprojection_error_px=d["reprojection_error_px"],
        rejected_ids=tuple(d["rejected_ids"]),
        per_marker=tuple(MarkerPose(
            marker_id=m["marker_id"], position_s_m=tuple(m["position_s_m"]),
            quaternion_xyzw=tuple(m["quaternion_xyzw"]), yaw_rad=m["yaw_rad"],
            area_px=m["area_px"], reprojection_error_px=m["reprojection_error_px"],
            rejected=m["rejected"]) for m in d["per_marker"]),
    )


def _controller_dict(out: ControllerOutput) -> dict[str, Any]:
    return {"t_s": out.t_s, "action": out.action.value, "mode": out.mode.value,
            "state": out.state,
            "setpoint": None if out.setpoint is None else _setpoint_dict(out.setpoint),
            "takeoff_height_m": out.takeoff_height_m, "events": list(out.events)}


def _controller_from(d: Mapping[str, Any]) -> ControllerOutput:
    return ControllerOutput(
        t_s=d["t_s"], action=Action(d["action"]), mode=Mode(d["mode"]), state=d["state"],
        setpoint=None if d["setpoint"] is None else _setpoint_from(d["setpoint"]),
        takeoff_height_m=d["takeoff_height_m"], events=tuple(d["events"]))


def _camera_calibration(camera: CameraModel, ns: int) -> CameraCalibration:
    d = [float(v) for v in camera.distortion]
    model = "rational_polynomial" if len(d) > 5 else "plumb_bob"
    d = (d + [0.0] * 8)[:8] if model == "rational_polynomial" else (d + [0.0] * 5)[:5]
    K = camera.camera_matrix
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(timestamp=_timestamp(ns), frame_id=_FRAME_CAMERA,
                             width=camera.width_px, height=camera.height_px,
                             distortion_model=model, D=d, K=K.ravel().tolist(),
                             R=np.eye(3).ravel().tolist(), P=P.ravel().tolist())


# -- writer ----------------------------------------------------------------------------------


class FlightLogWriter:
    """Records one run to an MCAP file (see the module docstring for the channels).

    path : the ``.mcap`` file to create (its folder must exist; an existing
        file is replaced).
    camera, pattern : recorded in the metadata (for replay) when given.
    clock : which clock the times are on (``"sim"``, ``"monotonic"``, ...).
    image_format : ``"jpeg"`` (default, small, lossy) or ``"png"`` (lossless).
    jpeg_quality : 1..100 (default 90; :data:`JPEG_QUALITY_DEFAULT`).
    image_rate_hz : at most this many camera images a second go into the log
        (None, the default: every frame given to :meth:`write_frame`). A frame is
        kept when at least ``1 / image_rate_hz`` s (less 1 ms, for clock jitter)
        have passed since the last kept one; the others are counted in
        :attr:`frames_left_out`, and the rate is in the ``perch`` metadata
        (``image_rate_hz``, ``"all"`` when every frame is kept). Every other
        channel (the estimate of each frame above all) is kept whole.
    chunk_size_bytes : messages are compressed (zstd, :data:`COMPRESSION`) and
        written in chunks of about this size; a crash loses the chunk being filled.

    Use as a context manager; :meth:`close` writes the index and summary. A
    run that dies before closing leaves a file without them, which
    :class:`FlightLogReader` reads with ``recover=True``.
    """

    def __init__(self, path: str | Path, *, camera: CameraModel | None = None,
                 pattern: Pattern | None = None, clock: str = "monotonic",
                 image_format: str = "jpeg", jpeg_quality: int = JPEG_QUALITY_DEFAULT,
                 image_rate_hz: float | None = None, chunk_size_bytes: int = 1 << 20,
                 metadata: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        check_writer_options(self.path, image_format=image_format, jpeg_quality=jpeg_quality,
                             image_rate_hz=image_rate_hz, chunk_size_bytes=chunk_size_bytes)
        self.image_format = image_format
        self.camera = camera
        self.image_rate_hz = None if image_rate_hz is None else float(image_rate_hz)
        self._frames = FrameGate(self.path, image_rate_hz)
        self._encode_params = ([cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
                               if image_format == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3])
        self._stream: IO[bytes] = open_log_file(self.path)  # closed in close()
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes,
                              compression=COMPRESSION)
        self._writer.start(profile="", library=f"perch {__version__}")
        info = {"perch_version": __version__, "clock": clock,
                "python": sys.version.split()[0],
                "image_rate_hz": "all" if image_rate_hz is None else repr(self.image_rate_hz),
                "image_format": image_format}
        if image_format == "jpeg":
            info["jpeg_quality"] = str(jpeg_quality)
        if camera is not None:
            info["camera"] = json.dumps(camera.to_dict())
        if pattern is not None:
            info["pattern"] = json.dumps(pattern.to_dict())
        info.update(dict(metadata or {}))
        self._writer.add_metadata(_METADATA, info)
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._wrote_calibration = False
        self._closed = False

    @property
    def frames_left_out(self) -> int:
        """Frames given to :meth:`write_frame` that ``image_rate_hz`` left out."""
        return self._frames.frames_left_out

    # -- life cycle ----------------------------------------------------------------------------

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    # -- channels ------------------------------------------------------------------------------

    def _channel(self, topic: str, proto_class: Any = None) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        schema_name = SCHEMAS[topic]
        if proto_class is not None:
            schema_id = register_schema(self._writer, proto_class)
            encoding = "protobuf"
        else:
            schema = {"title": schema_name, **_JSON_SCHEMAS[schema_name]}
            schema_id = self._writer.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
            encoding = "json"
        channel_id = self._writer.register_channel(topic=topic, message_encoding=encoding,
                                                   schema_id=schema_id)
        self._channels[topic] = channel_id
        self._sequence[topic] = 0
        return channel_id

    def _ns(self, topic: str, t_s: float) -> int:
        if self._closed:
            raise FlightLogError(f"{self.path}: the log is closed")
        try:
            return ns_from_s(t_s)
        except ValueError as exc:
            raise FlightLogError(f"{self.path}: {topic}: {exc}") from None

    def _write(self, topic: str, ns: int, data: bytes, proto_class: Any = None) -> None:
        channel_id = self._channel(topic, proto_class)
        self._writer.add_message(channel_id=channel_id, log_time=ns, publish_time=ns, data=data,
                                 sequence=self._sequence[topic])
        self._sequence[topic] += 1

    def _write_json(self, topic: str, t_s: float, payload: Mapping[str, Any]) -> None:
        ns = self._ns(topic, t_s)
        try:
            data = json.dumps(payload, allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise FlightLogError(f"{self.path}: {topic}: not JSON-serializable finite "
                                 f"values: {exc}") from None
        self._write(topic, ns, data)

    # -- the channels' writers -----------------------------------------------------------------

    def write_frame(self, t_s: float, image: NDArray[np.uint8]) -> None:
        """A camera image (H, W) gray or (H, W, 3) BGR uint8 captured at ``t_s``
        (left out, and counted, when ``image_rate_hz`` says it comes too soon)."""
        if self._closed:
            raise FlightLogError(f"{self.path}: the log is closed")
        kept = self._frames.admit(t_s, image)
        if kept is None:
            return
        ns = kept
        if not self._wrote_calibration and self.camera is not None:
            self._wrote_calibration = True
            cal = _camera_calibration(self.camera, ns)
            self._write(TOPICS["calibration"], ns, cal.SerializeToString(), CameraCalibration)
        ok, buf = cv2.imencode(".jpg" if self.image_format == "jpeg" else ".png", image,
                               self._encode_params)
        if not ok:
            raise FlightLogError(f"{self.path}: frame at {t_s!r} s: cannot encode")
        msg = CompressedImage(timestamp=_timestamp(ns), frame_id=_FRAME_CAMERA,
                              data=buf.tobytes(), format=self.image_format)
        self._write(TOPICS["image"], ns, msg.SerializeToString(), CompressedImage)

    def write_attitude(self, att: Attitude) -> None:
        self._write_json(TOPICS["attitude"], att.t_s, {"t_s": att.t_s, "roll_rad": att.roll_rad,
                                                       "pitch_rad": att.pitch_rad})

    def write_estimate(self, est: PoseEstimate) -> None:
        """The fused estimate: a ``foxglove.PoseInFrame`` of ``T_s_p`` (level, from the
        4-DOF view) for the 3D panel, and the whole estimate as JSON."""
        ns = self._ns(TOPICS["estimate"], est.t_s)
        p = est.pattern_in_stabilized
        half = p.yaw_rad / 2.0
        msg = PoseInFrame(timestamp=_timestamp(ns), frame_id=_FRAME_S)
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p.x_m, p.y_m, p.z_m
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(half), math.cos(half)
        self._write(TOPICS["estimate"], ns, msg.SerializeToString(), PoseInFrame)
        self._write_json(TOPICS["estimate_detail"], est.t_s, _estimate_dict(est))

    def write_setpoint(self, sp: VelocitySetpoint) -> None:
        """The speed set-point sent to the autopilot (stabilized frame, FLU)."""
        self._write_json(TOPICS["setpoint"], sp.t_s, _setpoint_dict(sp))

    def write_controller(self, output: ControllerOutput) -> None:
        """The high-level controller's decision: mode, state, action, set-point, events."""
        self._write_json(TOPICS["mode"], output.t_s, _controller_dict(output))

    def write_truth(self, t_s: float, values: Mapping[str, Any]) -> None:
        """Simulator truth (JSON-serializable, finite numbers) at ``t_s``.

        ``perch replay`` compares with ``values["uav_in_pattern"]`` (or
        ``values["pattern_in_stabilized"]``) as ``{x, y, z, yaw}``
        (``RelativePose.as_dict``) from the record whose ``t_s`` is a frame's
        capture time.
        """
        self._write_json(TOPICS["truth"], t_s, {"t_s": t_s, "values": dict(values)})

    def write_event(self, t_s: float, text: str) -> None:
        """A free-text event (shown in Foxglove's Log panel)."""
        ns = self._ns(TOPICS["events"], t_s)
        msg = Log(timestamp=_timestamp(ns), level=Log.Level.INFO, message=str(text),
                  name="perch")
        self._write(TOPICS["events"], ns, msg.SerializeToString(), Log)


# -- reader ----------------------------------------------------------------------------------


def _camera_from_dict(d: Mapping[str, Any]) -> CameraModel:
    return CameraModel(camera_matrix=np.array(d["camera_matrix"], dtype=float),
                       distortion=np.array(d["distortion_coefficients"], dtype=float),
                       width_px=int(d["image_width"]), height_px=int(d["image_height"]),
                       T_b_c=np.array(d["T_b_c"], dtype=float))


def _pattern_from_dict(d: Mapping[str, Any]) -> Pattern:
    return Pattern(markers=tuple(Marker(m["id"], m["side_m"], m["x_m"], m["y_m"])
                                 for m in d["markers"]), dictionary=d["dictionary"])


class FlightLogReader:
    """Reads a log written by :class:`FlightLogWriter` back as perch objects.

    path : the ``.mcap`` file.
    recover : read a log that was not closed (a crash) from its start up to
        where it stops, instead of raising; messages after the last complete
        record are lost.

    Raises :class:`FlightLogError` naming the file when it is missing, not an
    MCAP, truncated (without ``recover``) or holds a message perch cannot
    decode. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | Path, *, recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        if not self.path.is_file():
            raise FlightLogError(f"{self.path}: no such log file")
        try:
            self._stream: IO[bytes] = open(self.path, "rb")  # closed in close()
        except OSError as exc:
            raise FlightLogError(f"{self.path}: cannot open the log: {exc.strerror}") from None
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: dict[str, str] = {}  # topic -> schema name
        self.message_counts: dict[str, int] = {}
        try:
            self._read_summary()
        except BaseException:
            self._stream.close()
            raise

    def _fail(self, what: str) -> FlightLogError:
        return FlightLogError(f"{self.path}: {what}")

    def _read_summary(self) -> None:
        try:
            start = self._stream.read(len(MCAP_MAGIC))
            self._stream.seek(0)
        except OSError as exc:
            raise self._fail(f"cannot read the log: {exc.strerror}") from None
        if not start:
            raise self._fail("not an MCAP file (the file is empty)")
        if start != MCAP_MAGIC:
            raise self._fail(f"not an MCAP file (it starts with {start!r}, an MCAP file "
                             f"with {MCAP_MAGIC!r})")
        try:
            reader = SeekingReader(self._stream)
            reader.get_header()
        except _READ_ERRORS as exc:
            if not self.recover:
                raise TruncatedLogError(self.path, f"no valid header: {exc or 'cut short'}"
                                        ) from None
            self._scan_stream()
            return
        try:
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary section")
            self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (*_READ_ERRORS, StopIteration) as exc:
            if not self.recover:
                raise TruncatedLogError(self.path, str(exc) or type(exc).__name__) from None
            self._scan_stream()
            return
        schemas = summary.schemas
        self.channels = {c.topic: schemas[c.schema_id].name if c.schema_id in schemas else ""
                         for c in summary.channels.values()}
        if summary.statistics is not None:
            by_id = summary.statistics.channel_message_counts
            self.message_counts = {c.topic: by_id.get(c.id, 0)
                                   for c in summary.channels.values()}

    def _scan_stream(self) -> None:
        """Fill metadata, channels and counts from a linear read (a log without summary)."""
        self.metadata, self.channels, self.message_counts = {}, {}, {}
        self._stream.seek(0)
        try:
            for m in NonSeekingReader(self._stream).iter_metadata():
                self.metadata[m.name] = dict(m.metadata)
        except _READ_ERRORS:
            pass  # the end of what was written
        for topic, schema_name, _, _ in self._iter_raw(None, order_by_time=False):
            self.channels.setdefault(topic, schema_name)
            self.message_counts[topic] = self.message_counts.get(topic, 0) + 1

    # -- life cycle ----------------------------------------------------------------------------

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> FlightLogReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- what the log holds --------------------------------------------------------------------

    @property
    def info(self) -> dict[str, str]:
        """The ``perch`` metadata record (version, clock, camera, pattern)."""
        return self.metadata.get(_METADATA, {})

    @property
    def clock(self) -> str | None:
        return self.info.get("clock")

    @property
    def camera(self) -> CameraModel | None:
        """The camera model recorded with the log, or None."""
        text = self.info.get("camera")
        if text is None:
            return None
        try:
            return _camera_from_dict(json.loads(text))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, CameraError) as exc:
            raise self._fail(f"the recorded camera model is invalid: {exc}") from None

    @property
    def pattern(self) -> Pattern | None:
        """The pattern recorded with the log, or None."""
        text = self.info.get("pattern")
        if text is None:
            return None
        try:
            return _pattern_from_dict(json.loads(text))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, PatternError) as exc:
            raise self._fail(f"the recorded pattern is invalid: {exc}") from None

    # -- messages ------------------------------------------------------------------------------

    def _iter_raw(self, topics: Iterable[str] | None, order_by_time: bool
                  ) -> Iterator[tuple[str, str, int, bytes]]:
        wanted = None if topics is None else list(topics)
        self._stream.seek(0)
        try:
            if self.recover:
                records = NonSeekingReader(self._stream).iter_messages(
                    wanted, log_time_order=order_by_time)
            else:
                records = SeekingReader(self._stream).iter_messages(
                    wanted, log_time_order=order_by_time)
            for schema, channel, message in records:
                yield (channel.topic, "" if schema is None else schema.name, message.log_time,
                       message.data)
        except _READ_ERRORS as exc:
            if self.recover:
                return  # the end of what was written
            raise self._fail(f"corrupt MCAP data: {exc or type(exc).__name__}") from None

    def messages(self, topics: Iterable[str] | None = None, *,
                 order_by_time: bool = False) -> Iterator[LogMessage]:
        """The messages of perch's topics as perch objects, in the order they were
        written (``order_by_time``: by log time, ties in written order).

        topics : the topics to read; default: all that perch knows except the two
            that repeat others for Foxglove's sake (``/perch/estimate``, a
            :class:`RelativePose` of the detail's ``pattern_in_stabilized``, and
            ``/camera/calibration``, a :class:`CameraModel` without the mounting
            that :attr:`camera` holds whole).
        """
        skip = {TOPICS["estimate"], TOPICS["calibration"]} if topics is None else set()
        index = 0
        for topic, schema_name, log_time_ns, data in self._iter_raw(topics, order_by_time):
            if topic not in SCHEMAS or topic in skip:
                continue
            if schema_name != SCHEMAS[topic]:
                raise self._fail(f"{topic} has schema {schema_name!r}, expected "
                                 f"{SCHEMAS[topic]!r}")
            try:
                value = self._decode(topic, data, log_time_ns, index)
            except (DecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise self._fail(f"{topic} message at {log_time_ns} ns cannot be decoded: "
                                 f"{exc}") from None
            if topic == TOPICS["image"]:
                index += 1
            yield LogMessage(topic, log_time_ns, value)

    def __iter__(self) -> Iterator[LogMessage]:
        return self.messages()

    def values(self, topic: str) -> Iterator[Any]:
        """The perch objects of one topic, in written order."""
        for message in self.messages([topic]):
            yield message.value

    def _decode(self, topic: str, data: bytes, log_time_ns: int, index: int) -> Any:
        if topic == TOPICS["image"]:
            msg = CompressedImage.FromString(data)
            if not msg.data:
                raise ValueError(f"the {msg.format!r} image has no data (0 bytes)")
            try:
                decoded = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
            except cv2.error:
                decoded = None
            image: NDArray[np.uint8] | None = (
                None if decoded is None else np.asarray(decoded, dtype=np.uint8))
            if image is None:
                raise ValueError(f"the {msg.format!r} image data does not decode")
            return Frame(image=image, t_s=_seconds(msg.timestamp), index=index, source="log")
        if topic == TOPICS["calibration"]:
            cal = CameraCalibration.FromString(data)
            return CameraModel(np.array(cal.K, dtype=float).reshape(3, 3),
                               np.array(cal.D, dtype=float), cal.width, cal.height)
        if topic == TOPICS["estimate"]:
            pose = PoseInFrame.FromString(data).pose
            q = pose.orientation
            return RelativePose(x_m=pose.position.x, y_m=pose.position.y, z_m=pose.position.z,
                                yaw_rad=2.0 * math.atan2(q.z, q.w) if q.w >= 0
                                else 2.0 * math.atan2(-q.z, -q.w))
        if topic == TOPICS["events"]:
            log = Log.FromString(data)
            return LogEvent(_seconds(log.timestamp), log.message)
        d = json.loads(data)
        if topic == TOPICS["estimate_detail"]:
            return _estimate_from(d)
        if topic == TOPICS["attitude"]:
            return Attitude(t_s=d["t_s"], roll_rad=d["roll_rad"], pitch_rad=d["pitch_rad"])
        if topic == TOPICS["setpoint"]:
            return _setpoint_from(d)
        if topic == TOPICS["mode"]:
            return _controller_from(d)
        if topic == TOPICS["truth"]:
            return Truth(t_s=d["t_s"], values=d["values"])
        raise KeyError(topic)
