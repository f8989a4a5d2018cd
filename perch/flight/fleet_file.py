"""The fleet file of ``perch fly --fleet FILE``: which vehicles, on which links, over which
robots (``docs/fleet.md``, "Fleet over MAVLink").

::

    separation_m: 2.0          # the minimum distance kept between two UAVs (m; default 2)
    landing_radius_m: 2.0      # landings closer wait for each other (default: separation_m)
    vehicles:
      - id: uav-1              # letters, digits, - and _ (shown on the page, in messages)
        connect: udp:0.0.0.0:14550
        system_id: 1           # MAVLink system id; required when vehicles share a connect
        camera: /dev/video0    # as perch fly --camera
        pattern: fleet-1.yaml  # its robot's pattern (beside this file, else perch's shipped ones)
        robot: robot-1         # its robot's name (default: the pattern file's stem)
        origin_m: [0, 0]       # its EKF origin (home) in the fleet's plan frame, east and north (m)
        calibration: cam1.yaml # optional, as perch fly --calibration (and mission, control,
        commands: uav-1.yaml   # commands, camera_rate_hz, log: as the perch fly options)
      - id: uav-2
        connect: udp:0.0.0.0:14550
        system_id: 2
        ...

Relative file names (calibration, pattern, mission, control, commands, log, and a camera
that is a path) are taken from the fleet file's folder. Every key is checked
(:func:`load_fleet_file`); an unknown key, a missing one, a duplicate id, robot or
(connect, system_id), and vehicles sharing a connect without a system id each are
refused with :class:`FleetFileError` naming the file and the field
(``fleet.yaml: vehicles[1] (uav-2).system_id: ...``). The referenced files are read by
``perch fly --fleet``, as ``perch fly`` reads them, with messages naming the field.

The plan frame: level, x east and y north of a point the user chooses (metres); a
vehicle's position in it is its ``origin_m`` plus its autopilot's local position
(``LOCAL_POSITION_NED``, east and north of its EKF origin). Vehicles whose EKF origins
are one point (one home) all have ``origin_m: [0, 0]``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from perch.checks import finite_number, keys, whole_number
from perch.errors import ConfigError

__all__ = [
    "FleetFile",
    "FleetFileError",
    "FleetVehicleSpec",
    "fleet_from_dict",
    "load_fleet_file",
]

#: What a vehicle's id may be: it names the vehicle in the page's URLs and in messages.
ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,31}")
#: The folder of perch's shipped patterns (inside the ``perch`` package).
_PATTERNS_DIR = ("data", "patterns")
_TOP = ("vehicles", "separation_m", "landing_radius_m")
_VEHICLE = ("id", "connect", "system_id", "camera", "pattern", "robot", "origin_m",
            "calibration", "mission", "control", "commands", "camera_rate_hz", "log")
_REQUIRED = ("id", "connect", "camera", "pattern")
_FILES = ("calibration", "mission", "control", "commands", "log")
#: At most this many vehicles in one fleet file (one process flies them all).
MAX_VEHICLES = 16


class FleetFileError(ConfigError):
    """A fleet file cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class FleetVehicleSpec:
    """One vehicle of a fleet file, checked, file names resolved (not yet read).

    id : its name. connect : its link (as ``perch fly --connect``). system_id : its
    MAVLink system id (None: the first autopilot heard on its link). camera : as
    ``--camera`` (a path resolved from the fleet file's folder). pattern : its robot's
    pattern file. robot : its robot's name. origin_xy_m : its EKF origin in the plan
    frame (east, north; m). calibration, mission, control, commands, log : files or None.
    camera_rate_hz : as ``--camera-rate`` or None. where : ``FILE: vehicles[k] (id)``,
    how messages name it.
    """

    id: str
    connect: str
    system_id: int | None
    camera: str
    pattern: Path
    robot: str
    origin_xy_m: tuple[float, float]
    calibration: Path | None
    mission: Path | None
    control: Path | None
    commands: Path | None
    log: Path | None
    camera_rate_hz: float | None
    where: str


@dataclass(frozen=True)
class FleetFile:
    """A checked fleet file: its vehicles (priority order: the first is priority 0, the
    lowest altitude layer, and lands first), the minimum separation between two UAVs (m)
    and the radius within which two landings wait for each other (m)."""

    path: Path
    vehicles: tuple[FleetVehicleSpec, ...]
    separation_m: float = 2.0
    landing_radius_m: float = 2.0


def _find_pattern(value: Any, where: str, folder: Path) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise FleetFileError(f"{where}.pattern: expected a pattern file name, got {value!r}")
    candidates = [folder / value]
    if not Path(value).is_absolute():
        candidates.append(Path(str(resources.files("perch").joinpath(*_PATTERNS_DIR, value))))
    for path in candidates:
        if path.is_file():
            return path
    raise FleetFileError(f"{where}.pattern: no pattern file {value!r} "
                         f"({' nor '.join(str(p) for p in candidates)})")


def _text(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise FleetFileError(f"{where}: expected a non-empty text, got {value!r}")
    return value.strip()


def _vehicle(entry: Any, k: int, source: str, folder: Path) -> FleetVehicleSpec:
    where = f"{source}: vehicles[{k}]"
    if not isinstance(entry, dict):
        raise FleetFileError(f"{where}: expected a mapping (id, connect, camera, pattern, "
                             f"...), got {entry!r}")
    name = entry.get("id")
    if isinstance(name, str) and ID_PATTERN.fullmatch(name):
        where = f"{where} ({name})"
    keys(where, entry, tuple(_VEHICLE), tuple(_REQUIRED), FleetFileError)
    if not (isinstance(name, str) and ID_PATTERN.fullmatch(name)):
        raise FleetFileError(f"{where}.id: expected 1-32 letters, digits, '-' or '_' "
                             f"(starting with a letter or digit), got {name!r}")
    connect = _text(f"{where}.connect", entry["connect"])
    system_id = None
    if entry.get("system_id") is not None:
        system_id = whole_number(f"{where}.system_id", entry["system_id"], FleetFileError,
                                 minimum=1, maximum=255)
    camera_value = entry["camera"]
    if isinstance(camera_value, int) and not isinstance(camera_value, bool):
        camera_value = str(camera_value)  # a device index, as --camera 0
    camera = _text(f"{where}.camera", camera_value)
    if not camera.isdigit() and "://" not in camera and (folder / camera).exists():
        camera = str(folder / camera)
    pattern = _find_pattern(entry["pattern"], where, folder)
    robot = _text(f"{where}.robot", entry["robot"]) if "robot" in entry else pattern.stem
    origin = entry.get("origin_m", [0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) == 2):
        raise FleetFileError(f"{where}.origin_m: expected [east_m, north_m], got {origin!r}")
    origin_xy = (finite_number(f"{where}.origin_m[0]", origin[0], FleetFileError),
                 finite_number(f"{where}.origin_m[1]", origin[1], FleetFileError))
    files: dict[str, Path | None] = {}
    for key in _FILES:
        value = entry.get(key)
        files[key] = None if value is None else folder / _text(f"{where}.{key}", value)
    rate = entry.get("camera_rate_hz")
    if rate is not None:
        rate = finite_number(f"{where}.camera_rate_hz", rate, FleetFileError, minimum=0.0,
                             strict=True)
    return FleetVehicleSpec(id=name, connect=connect, system_id=system_id, camera=camera,
                            pattern=pattern, robot=robot, origin_xy_m=origin_xy,
                            calibration=files["calibration"], mission=files["mission"],
                            control=files["control"], commands=files["commands"],
                            log=files["log"], camera_rate_hz=rate, where=where)


def fleet_from_dict(data: Any, source: str = "<fleet>", folder: Path = Path(".")
                    ) -> FleetFile:
    """Check plain data (a fleet file's top level) into a :class:`FleetFile`; file names
    are taken from ``folder``. :class:`FleetFileError` names ``source`` and the field."""
    if not isinstance(data, dict):
        raise FleetFileError(f"{source}: expected a mapping with 'vehicles', got "
                             f"{type(data).__name__}")
    keys(source, data, tuple(_TOP), (), FleetFileError)
    entries = data.get("vehicles")
    if not isinstance(entries, list) or not entries:
        raise FleetFileError(f"{source}: vehicles: expected a list of one or more vehicles, "
                             f"got {entries!r}")
    if len(entries) > MAX_VEHICLES:
        raise FleetFileError(f"{source}: vehicles: {len(entries)} vehicles, more than the "
                             f"{MAX_VEHICLES} one perch flies")
    separation = finite_number(f"{source}: separation_m", data.get("separation_m", 2.0),
                               FleetFileError, minimum=0.0, strict=True)
    radius = finite_number(f"{source}: landing_radius_m",
                           data.get("landing_radius_m", separation), FleetFileError,
                           minimum=0.0)
    vehicles: list[FleetVehicleSpec] = []
    for k, entry in enumerate(entries):
        v = _vehicle(entry, k, source, folder)
        for other in vehicles:
            if other.id == v.id:
                raise FleetFileError(f"{v.where}.id: {v.id!r} is also {other.where}'s")
            if other.robot == v.robot:
                raise FleetFileError(f"{v.where}.robot: {v.robot!r} is also {other.where}'s "
                                     f"robot: each vehicle follows its own robot")
            if other.connect == v.connect and other.system_id == v.system_id:
                what = (f"system_id {v.system_id}" if v.system_id is not None
                        else "no system_id")
                raise FleetFileError(
                    f"{v.where}.system_id: {what} on {v.connect!r}, as {other.where}: "
                    f"vehicles on one link are told apart by their system_id (1..255, "
                    f"each its own)")
            if v.log is not None and other.log == v.log:
                raise FleetFileError(f"{v.where}.log: {v.log} is also {other.where}'s log")
        vehicles.append(v)
    for v in vehicles:
        shared = [o for o in vehicles if o.connect == v.connect]
        if len(shared) > 1 and v.system_id is None:
            raise FleetFileError(f"{v.where}.system_id: missing: {len(shared)} vehicles share "
                                 f"{v.connect!r}, each needs its system_id")
    return FleetFile(path=Path(source), vehicles=tuple(vehicles), separation_m=separation,
                     landing_radius_m=radius)


def load_fleet_file(path: str | Path) -> FleetFile:
    """Read and check a fleet file (``.yaml``/``.yml``, ``.toml`` or ``.json``, read as every
    perch config file is: :func:`perch.configfile.read_config_mapping`)."""
    from perch.configfile import read_config_mapping

    p = Path(path)
    try:
        data = read_config_mapping(p, FleetFileError)
    except OSError as exc:
        raise FleetFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    return fleet_from_dict(data, str(p), p.parent)
