"""Fleet scenarios: several UAVs and robots in one world (issue 16), validated as scenarios.

A fleet scenario is a scenario file (:mod:`perch.sim.scenario`) with a ``fleet`` list
instead of one vehicle: each entry is one UAV and its robot, with the robot's own
pattern::

    name: fleet-follow
    description: text
    seed: 0
    duration_s: 60
    camera: {...}   estimator: {...}   wind: {...}     # shared: one world, one camera type
    mission: {...}  control: {...}  reach: {...}       # defaults for every UAV
    robot: {config: {...}}   vehicle: {config: {...}}  # defaults, merged under each entry's
    timeline: [...]   end: {...}   goal: ...           # defaults, replaced by an entry's
    fleet:
      - name: uav-1
        pattern: fleet-1.yaml      # beside the scenario file, else perch/data/patterns/
        robot: {x_m: -12, y_m: 0, heading_rad: 0, segments: [...]}
        vehicle: {...}
        timeline: [...]
      - ...

Each entry with the shared keys under it is one ordinary scenario (every check of
:func:`perch.sim.scenario.scenario_from_dict` applies, messages prefixed with
``fleet[k] (name)``): an entry may set ``robot``, ``vehicle``, ``timeline``, ``end``,
``goal``, ``mission``, ``control``, ``reach`` and its own camera's sensor and exposure,
``camera: {noise_sigma, exposure_gain, exposure_offset}`` (``robot``, ``vehicle``,
``mission``, ``control`` and ``camera`` are merged one level over the shared ones; the
others replace them); the world's keys (``seed``, ``duration_s``, ``wind``,
``estimator``, and the camera's rate, exposure time, blur and ground) are the fleet's
only: one schedule, one ground. The patterns must be of one dictionary with disjoint
ids (``perch pattern --design``): each UAV's estimator reports the others' markers as
foreign.

**Robots chosen at the start** (:func:`resolve_robots`): instead of one robot per entry,
a ``robots`` list names the robots, and each UAV names its robot or leaves the choice to
the fleet (``robot: auto``) with the point it hovers over at the start::

    robots:
      - {name: robot-a, pattern: fleet-1.yaml, robot: {x_m: 0, y_m: 0, segments: [...]}}
      - {name: robot-b, pattern: fleet-2.yaml, robot: {x_m: 6, y_m: 0}}
    fleet:
      - name: uav-1
        robot: auto              # or a robot's name
        start: {x_m: 5, y_m: 1}  # w, m: where it hovers at the start (vehicle.height_m up)
        vehicle: {airborne: true, height_m: 3}
        timeline: [...]

The UAVs with ``robot: auto`` get the robots no UAV names, by the least total distance
from their starts to the robots' (:func:`perch.fleet.assign_robots` on
:func:`perch.fleet.distance_costs`); there is one robot per UAV. ``start`` (allowed for a
named robot too) needs an airborne start and becomes the vehicle's offset from its
robot's pattern. Each member says how it got its robot (:attr:`FleetMember.assignment`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from perch.checks import is_finite_number
from perch.fleet import assign_robots, distance_costs
from perch.geometry import invert_transform
from perch.mission.commands import Land
from perch.pattern import Pattern, PatternError, load_pattern
from perch.sim.robot import Robot
from perch.sim.scenario import (
    Scenario,
    ScenarioError,
    load_scenario_text_data,
    scenario_from_dict,
)

__all__ = [
    "CAMERA_PER_UAV",
    "PATTERNS_DIR",
    "FleetMember",
    "FleetScenario",
    "fleet_from_dict",
    "fleet_member_data",
    "is_fleet_scenario",
    "load_fleet_scenario",
    "resolve_robots",
]

#: Package folder of the shipped patterns (inside ``perch``).
PATTERNS_DIR = ("data", "patterns")

_ENTRY = ("name", "pattern", "robot", "vehicle", "timeline", "end", "goal", "mission",
          "control", "reach", "camera", "start")
_ROBOT_ENTRY = ("name", "pattern", "robot")
_MERGED = ("robot", "vehicle", "mission", "control", "camera")
_FLEET_ONLY = ("seed", "duration_s", "wind", "estimator", "robots")
#: The camera keys a UAV may set for itself (its sensor and exposure); the others (rate,
#: exposure time, blur, ground) are the world's.
CAMERA_PER_UAV = ("noise_sigma", "exposure_gain", "exposure_offset")


@dataclass(frozen=True)
class FleetMember:
    """One UAV of a fleet, its robot and the robot's pattern.

    name : the UAV's name (unique in the fleet).
    pattern : the pattern on its robot; ``pattern_source`` the file it came from.
    scenario : the UAV's own scenario (robot, vehicle start, timeline, ...).
    robot_name, assignment : with a ``robots`` list, its robot's name and how it was
        chosen (module docstring).
    """

    name: str
    pattern: Pattern
    pattern_source: str
    scenario: Scenario
    #: The name of its robot in the scenario's ``robots`` list ("" without one), and how
    #: it got it ("" without one; ``auto: ...`` with the distance, or ``named``).
    robot_name: str = ""
    assignment: str = ""


@dataclass(frozen=True)
class FleetScenario:
    """A validated fleet scenario: shared world settings and one member per UAV."""

    name: str
    description: str
    seed: int
    duration_s: float
    members: tuple[FleetMember, ...]
    source: str


def is_fleet_scenario(name_or_path: str | Path) -> bool:
    """True when the scenario ``name_or_path`` (found as
    :func:`perch.sim.scenario.read_scenario_text` finds it) has a ``fleet`` list; False
    for a single-UAV one and for one that cannot be read (its loader then says why)."""
    try:
        data, _ = load_scenario_text_data(name_or_path)
    except ScenarioError:
        return False
    return isinstance(data, dict) and "fleet" in data


def _pattern_path(value: Any, where: str, folder: Path | None) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(f"{where}.pattern: expected a pattern file name, got {value!r}")
    candidates = [] if folder is None else [folder / value]
    shipped = resources.files("perch").joinpath(*PATTERNS_DIR, value)
    candidates.append(Path(str(shipped)))
    for path in candidates:
        if path.is_file():
            return path
    raise ScenarioError(f"{where}.pattern: no pattern file {value!r} "
                        f"({' nor '.join(str(p) for p in candidates)})")


def _start_xy(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, Mapping) or set(value) != {"x_m", "y_m"} or not all(
            is_finite_number(value[k]) for k in ("x_m", "y_m")):
        raise ScenarioError(f"{where}.start: expected {{x_m, y_m}} (finite, m, w), "
                            f"got {value!r}")
    return float(value["x_m"]), float(value["y_m"])


def resolve_robots(data: Mapping[str, Any], source: str = "<dict>") -> dict[str, Any]:
    """Fleet scenario data with a ``robots`` list in the one-robot-per-entry form: each
    entry gets its robot's ``pattern`` and ``robot``, the named ones as named and the
    ``robot: auto`` ones by the least total distance from their ``start`` to the robots'
    start positions (module docstring). Data without ``robots`` is returned as it is.
    Raises :class:`ScenarioError` naming the entry."""
    return _resolve(data, source)[0]


def _resolve(data: Mapping[str, Any], source: str
             ) -> tuple[dict[str, Any], list[tuple[str, str]]]:
    """:func:`resolve_robots`, and for each entry its robot's name and how it was chosen
    (empty without a ``robots`` list)."""
    if "robots" not in data:
        return dict(data), []
    robots, fleet = data["robots"], data.get("fleet")
    if not isinstance(robots, list) or not robots:
        raise ScenarioError(f"{source}: robots: expected a non-empty list of robots, "
                            f"got {robots!r}")
    if not isinstance(fleet, list) or not fleet:
        raise ScenarioError(f"{source}: fleet: expected a non-empty list of UAVs, got {fleet!r}")
    index: dict[str, int] = {}
    for i, robot in enumerate(robots):
        where = f"{source}: robots[{i}]"
        if not isinstance(robot, Mapping):
            raise ScenarioError(f"{where}: expected a mapping, got {robot!r}")
        unknown = sorted(set(robot) - set(_ROBOT_ENTRY))
        if unknown:
            raise ScenarioError(f"{where}: unknown key(s) {unknown}; a robot has "
                                f"{', '.join(_ROBOT_ENTRY)}")
        rname = robot.get("name")
        if not isinstance(rname, str) or not rname.strip() or rname == "auto":
            raise ScenarioError(f"{where}.name: a non-empty text other than 'auto', "
                                f"got {rname!r}")
        if rname in index:
            raise ScenarioError(f"{where}: name {rname!r} used by robots[{index[rname]}] too")
        if "pattern" not in robot:
            raise ScenarioError(f"{where} ({rname}): missing key 'pattern'")
        if not isinstance(robot.get("robot", {}), Mapping):
            raise ScenarioError(f"{where} ({rname}).robot: expected a mapping, "
                                f"got {robot['robot']!r}")
        index[rname] = i
    if len(robots) != len(fleet):
        raise ScenarioError(f"{source}: robots: {len(robots)} robots for {len(fleet)} UAVs: "
                            f"a fleet simulates one robot per UAV")
    taken: dict[str, int] = {}
    auto: list[int] = []
    starts: dict[int, tuple[float, float]] = {}
    for k, entry in enumerate(fleet):
        where = f"{source}: fleet[{k}]" + (f" ({entry.get('name')})"
                                           if isinstance(entry, Mapping) else "")
        if not isinstance(entry, Mapping):
            raise ScenarioError(f"{where}: expected a mapping, got {entry!r}")
        if "pattern" in entry:
            raise ScenarioError(f"{where}.pattern: with a robots list, a UAV names its robot "
                                f"(robot: NAME or auto); the pattern is the robot's")
        choice = entry.get("robot")
        if choice == "auto":
            auto.append(k)
            if "start" not in entry:
                raise ScenarioError(f"{where}: robot auto needs start: {{x_m, y_m}} (where it "
                                    f"hovers at the start, w, m): the fleet assigns by "
                                    f"distance from there")
        elif isinstance(choice, str) and choice in index:
            if choice in taken:
                raise ScenarioError(f"{where}.robot: {choice} is followed by "
                                    f"fleet[{taken[choice]}] too")
            taken[choice] = k
        else:
            raise ScenarioError(f"{where}.robot: expected a robot's name "
                                f"({', '.join(index)}) or auto, got {choice!r}")
        if "start" in entry:
            starts[k] = _start_xy(entry["start"], where)
    free = [i for i, r in enumerate(robots) if r["name"] not in taken]
    chosen: dict[int, tuple[int, str]] = {k: (index[fleet[k]["robot"]], "named")
                                          for k in range(len(fleet)) if k not in auto}
    if auto:
        shared_robot = data.get("robot", {}) or {}
        robot_xy = []
        for i in free:
            spec = {**shared_robot, **(robots[i].get("robot", {}) or {})}
            x, y = spec.get("x_m", 0.0), spec.get("y_m", 0.0)
            if not (is_finite_number(x) and is_finite_number(y)):
                raise ScenarioError(f"{source}: robots[{i}] ({robots[i]['name']}).robot: x_m "
                                    f"and y_m must be finite numbers, got {x!r}, {y!r}")
            robot_xy.append((float(x), float(y)))
        costs = distance_costs([starts[k] for k in auto], robot_xy)
        result = assign_robots(costs)
        for row, k in enumerate(auto):
            col = result.robot_of[row]
            chosen[k] = (free[col], f"auto: {costs[row, col]:.2f} m from its start "
                                    f"(least total distance {result.cost:.2f} m)")
    out = {key: value for key, value in data.items() if key != "robots"}
    out["fleet"] = []
    notes = []
    for k, entry in enumerate(fleet):
        i, how = chosen[k]
        converted = {key: value for key, value in entry.items() if key != "robot"}
        converted["pattern"] = robots[i]["pattern"]
        converted["robot"] = dict(robots[i].get("robot", {}) or {})
        out["fleet"].append(converted)
        notes.append((str(robots[i]["name"]), how))
    return out, notes


def _start_offset(scenario: Scenario, start: tuple[float, float], where: str
                  ) -> dict[str, float]:
    """The airborne start over ``start`` (w, m) as the vehicle's offset in its robot's
    pattern frame at time 0."""
    if not scenario.vehicle.airborne:
        raise ScenarioError(f"{where}.start: needs an airborne start (vehicle: {{airborne: "
                            f"true, height_m: ...}}): on the ground a UAV stands on its robot")
    rs = scenario.robot
    T_w_p = Robot(rs.config, scenario.vehicle.config.dt_s, (), rs.x_m, rs.y_m,
                  rs.heading_rad).T_w_p()
    p = invert_transform(T_w_p) @ np.array([start[0], start[1], T_w_p[2, 3], 1.0])
    return {"offset_x_m": round(float(p[0]), 6), "offset_y_m": round(float(p[1]), 6)}


def fleet_from_dict(data: Any, source: str = "<dict>", folder: Path | None = None
                    ) -> FleetScenario:
    """Validate plain data into a :class:`FleetScenario`; pattern files are looked for in
    ``folder`` (the scenario file's), then in ``perch/data/patterns/``. Raises
    :class:`ScenarioError` naming ``source`` and the entry."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping, got {type(data).__name__}")
    data, notes = _resolve(data, source)
    fleet = data.get("fleet")
    if not isinstance(fleet, list) or not fleet:
        raise ScenarioError(f"{source}: fleet: expected a non-empty list of UAVs, got {fleet!r}")
    shared = {k: v for k, v in data.items() if k != "fleet"}
    name = shared.get("name")
    members: list[FleetMember] = []
    seen: dict[str, int] = {}
    for k, entry in enumerate(fleet):
        where = f"fleet[{k}]"
        if not isinstance(entry, Mapping):
            raise ScenarioError(f"{source}: {where}: expected a mapping, got {entry!r}")
        member = entry.get("name")
        if not isinstance(member, str) or not member.strip() or "/" in member:
            raise ScenarioError(f"{source}: {where}.name: a non-empty text without '/', "
                                f"got {member!r}")
        where = f"fleet[{k}] ({member})"
        if member in seen:
            raise ScenarioError(f"{source}: {where}: name used by fleet[{seen[member]}] too")
        seen[member] = k
        robot_name, assignment = notes[k] if notes else ("", "")
        unknown = sorted(set(entry) - set(_ENTRY))
        if unknown:
            fleet_only = [u for u in unknown if u in _FLEET_ONLY]
            why = (f" ({', '.join(fleet_only)}: the fleet's, shared by all UAVs)"
                   if fleet_only else f"; an entry has {', '.join(_ENTRY)}")
            raise ScenarioError(f"{source}: {where}: unknown key(s) {unknown}{why}")
        if "pattern" not in entry:
            raise ScenarioError(f"{source}: {where}: missing key 'pattern' (its robot's "
                                f"pattern file, e.g. from perch pattern --design)")
        camera = entry.get("camera")
        if camera is not None:
            if not isinstance(camera, Mapping):
                raise ScenarioError(f"{source}: {where}.camera: expected a mapping of "
                                    f"{', '.join(CAMERA_PER_UAV)}, got {camera!r}")
            world_keys = sorted(set(camera) - set(CAMERA_PER_UAV))
            if world_keys:
                raise ScenarioError(f"{source}: {where}.camera: {world_keys} are the "
                                    f"fleet's (one schedule, one ground); a UAV sets only "
                                    f"{', '.join(CAMERA_PER_UAV)}")
        merged = _merged(shared, entry)
        merged.pop("start", None)
        try:
            scenario = scenario_from_dict(merged, f"{source}: {where}")
            if "start" in entry:
                start = _start_xy(entry["start"], f"{source}: {where}")
                vehicle = dict(merged.get("vehicle", {}) or {})
                both = sorted({"offset_x_m", "offset_y_m"} & set(vehicle))
                if both:
                    raise ScenarioError(f"{source}: {where}: start and vehicle.{both[0]}: "
                                        f"give one of them")
                vehicle.update(_start_offset(scenario, start, f"{source}: {where}"))
                merged["vehicle"] = vehicle
                scenario = scenario_from_dict(merged, f"{source}: {where}")
        except ScenarioError as exc:
            raise ScenarioError(str(exc)) from None
        for entry_t in scenario.timeline if k else ():
            if isinstance(entry_t.command, Land) and entry_t.retry_s <= 0:
                raise ScenarioError(
                    f"{source}: {where}: timeline[{entry_t.index}]: a Land with retry_s 0 "
                    f"is dropped when the landing order holds it (a UAV of higher priority "
                    f"lands near it); give it retry_s > 0 (default 1 s)")
        path = _pattern_path(entry["pattern"], f"{source}: {where}", folder)
        try:
            pattern = load_pattern(path)
        except PatternError as exc:
            raise ScenarioError(f"{source}: {where}.pattern: {exc}") from None
        for other in members:
            if other.pattern.dictionary != pattern.dictionary:
                raise ScenarioError(f"{source}: {where}.pattern: {pattern.dictionary}, "
                                    f"{other.name}'s is {other.pattern.dictionary}: a fleet's "
                                    f"patterns share one dictionary")
            shared_ids = sorted(set(other.pattern.ids) & set(pattern.ids))
            if shared_ids:
                raise ScenarioError(f"{source}: {where}.pattern: marker ids {shared_ids} are "
                                    f"also on {other.name}'s robot: a fleet's patterns need "
                                    f"disjoint ids (perch pattern --design)")
        members.append(FleetMember(member, pattern, str(path), scenario,
                                   robot_name=str(robot_name), assignment=str(assignment)))
    first = members[0].scenario
    return FleetScenario(name=str(name), description=first.description, seed=first.seed,
                         duration_s=first.duration_s, members=tuple(members), source=source)


def _merged(shared: Mapping[str, Any], entry: Mapping[str, Any]) -> dict[str, Any]:
    """The scenario data of one entry: the shared keys with the entry's over them (the
    ``_MERGED`` ones one level deep), named ``<fleet name>-<entry name>``."""
    merged: dict[str, Any] = {k: v for k, v in shared.items() if k != "fleet"}
    for key, value in entry.items():
        if key in ("name", "pattern"):
            continue
        if key in _MERGED and isinstance(value, Mapping) and isinstance(
                shared.get(key), Mapping):
            merged[key] = {**shared[key], **value}
        else:
            merged[key] = value
    name = shared.get("name")
    merged["name"] = f"{name}-{entry.get('name')}" if isinstance(name, str) else name
    return merged


def fleet_member_data(data: Mapping[str, Any], k: int) -> dict[str, Any]:
    """The plain scenario data UAV ``k`` of the fleet scenario data ``data`` flies: the
    shared keys with its entry's merged over them, as :func:`fleet_from_dict` validates
    it (not validated here)."""
    return _merged(data, data["fleet"][k])


def load_fleet_scenario(name_or_path: str | Path) -> FleetScenario:
    """A shipped fleet scenario by name (``fleet-land``) or a fleet scenario file."""
    data, source = load_scenario_text_data(name_or_path)
    path = Path(name_or_path)
    folder = path.parent if source == str(path) else None
    return fleet_from_dict(data, source, folder)
