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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from perch.mission.commands import Land
from perch.pattern import Pattern, PatternError, load_pattern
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
]

#: Package folder of the shipped patterns (inside ``perch``).
PATTERNS_DIR = ("data", "patterns")

_ENTRY = ("name", "pattern", "robot", "vehicle", "timeline", "end", "goal", "mission",
          "control", "reach", "camera")
_MERGED = ("robot", "vehicle", "mission", "control", "camera")
_FLEET_ONLY = ("seed", "duration_s", "wind", "estimator")
#: The camera keys a UAV may set for itself (its sensor and exposure); the others (rate,
#: exposure time, blur, ground) are the world's.
CAMERA_PER_UAV = ("noise_sigma", "exposure_gain", "exposure_offset")


@dataclass(frozen=True)
class FleetMember:
    """One UAV of a fleet, its robot and the robot's pattern.

    name : the UAV's name (unique in the fleet).
    pattern : the pattern on its robot; ``pattern_source`` the file it came from.
    scenario : the UAV's own scenario (robot, vehicle start, timeline, ...).
    """

    name: str
    pattern: Pattern
    pattern_source: str
    scenario: Scenario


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


def fleet_from_dict(data: Any, source: str = "<dict>", folder: Path | None = None
                    ) -> FleetScenario:
    """Validate plain data into a :class:`FleetScenario`; pattern files are looked for in
    ``folder`` (the scenario file's), then in ``perch/data/patterns/``. Raises
    :class:`ScenarioError` naming ``source`` and the entry."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping, got {type(data).__name__}")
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
        try:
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
        members.append(FleetMember(member, pattern, str(path), scenario))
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
