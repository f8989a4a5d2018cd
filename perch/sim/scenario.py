"""Scenario files: what the simulator flies, validated with errors naming the bad entry.

A scenario is a YAML (``.yaml``/``.yml``) or TOML (``.toml``) file; the
shipped ones live in ``perch/data/scenarios/`` (:func:`list_scenarios`,
:func:`load_scenario`). Every key is optional except ``name`` and
``timeline``; unknown keys are errors. Units are SI; frames: the world ``w``
is ENU (simulator only), set-points are ``T_p_s`` as a user types them
(the UAV in the pattern frame: x, y, height z, yaw). Layout (``docs/simulator.md``
documents every field)::

    name: paper
    description: text
    seed: 0                  # default seed (``perch sim --seed`` overrides)
    duration_s: 240          # the run stops here at the latest
    robot:
      config: {...}          # perch.sim.robot.RobotConfig fields
      x_m: 0, y_m: 0, heading_rad: 0
      segments: [{type: circle, speed_m_s: 0.5, radius_m: 4, laps: 1}, ...]
    vehicle:
      config: {...}          # perch.sim.multirotor.MultirotorConfig fields (attitude noise too)
      airborne: false        # start hovering at ``height_m`` above the pattern instead
      height_m: 2.0, offset_x_m: 0, offset_y_m: 0, yaw_rad: 0   # airborne start, in p
    wind: {...}              # perch.sim.wind.WindConfig fields (gusts as a list)
    camera: {rate_hz: 30, exposure_s: 0.008, noise_sigma: 2.0, motion_blur: true,
             ground: solar_farm, ground_seed: null}
    estimator: {rate_hz: 14, delay_s: 0.07, method: board}
    control: {...}           # perch.control.ControlConfig fields
    mission: {...}           # perch.mission.config.MissionConfig fields (landing, loss)
    reach: {xy_m: 0.1, z_m: 0.1, yaw_deg: 5, dwell_s: 1.0}
    timeline:
      - {label: a, at_s: 1.0, command: {type: takeoff, height_m: 3.5}}
      - {label: b, when: reached, delay_s: 1, command: {type: set_mode, mode: autonomous}}
      - {command: {type: goto, x_m: 0, y_m: 0, z_m: 1.5, yaw_deg: 0}}
      - {label: d, when: reached, action: start_robot}
      - {label: g, when: reached, command: land}
    end: {when: landed, delay_s: 1}
    goal: land               # land | follow | none, or {type: follow, max_error_m: 0.5}

Timeline entries fire one after the other, each once the previous one has fired
and its own trigger holds (at most
:data:`~perch.mission.commands.MAX_SCHEDULED_COMMANDS` entries; each command is
checked at load against the scenario's ``mission`` limits): ``at_s``
(simulation time), or ``when`` one of :class:`Condition`, then ``delay_s``
more; with neither, right after the previous entry (plus ``delay_s``). A
command the controller refuses is sent again every ``retry_s`` (default 1 s; 0:
never) until accepted. An entry sends a ``command`` to the high-level
controller (as a ground station would), does an ``action`` on the world
(``start_robot``: the robot begins its segments; without such an entry it
starts at t = 0), or only marks a phase (its ``label`` is drawn on the figure).

The ``goal`` says what a successful run is (``perch sim`` exits 3 when it is not
met; :class:`Goal`): ``land``, landed on the platform (the default when the
timeline has a Land command); ``follow``, no landing expected, the follow error
stays within ``max_error_m`` (default 0.5 m); ``none``, nothing but the end
condition (the default without a Land). With any goal, an ``end`` condition that
does not hold by ``duration_s`` is a goal not met.
"""

from __future__ import annotations

import enum
import math
import shutil
import textwrap
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from perch.checks import angle_rad, finite_number, keys, whole_number
from perch.configfile import load_yaml, read_text
from perch.control.config import ControlConfig, ControlConfigError
from perch.errors import ConfigError
from perch.mission.commands import (
    MAX_SCHEDULED_COMMANDS,
    Command,
    Land,
)
from perch.mission.config import MissionConfig, MissionConfigError
from perch.mission.parse import CommandFormError, describe_command, parse_command
from perch.sim.multirotor import MultirotorConfig, MultirotorConfigError
from perch.sim.robot import (
    RobotConfig,
    RobotConfigError,
    Segment,
    SegmentError,
    segments_from_dicts,
)
from perch.sim.wind import WindConfig, WindConfigError

__all__ = [
    "SHIPPED_DIR",
    "Action",
    "CameraSettings",
    "Condition",
    "EstimatorSettings",
    "Goal",
    "GoalKind",
    "ReachSettings",
    "RobotSettings",
    "Scenario",
    "ScenarioError",
    "ScenarioText",
    "ScenarioWarning",
    "TimelineEntry",
    "Trigger",
    "VehicleSettings",
    "describe_command",
    "format_scenario_list",
    "list_scenarios",
    "load_scenario",
    "load_scenario_text_data",
    "parse_command",
    "read_scenario_text",
    "scenario_from_dict",
]

#: Package folder of the shipped scenarios (inside ``perch``).
SHIPPED_DIR = ("data", "scenarios")
_SUFFIXES = (".yaml", ".yml", ".toml")


class ScenarioError(ConfigError):
    """A scenario file or entry is invalid; the message names the file and the entry."""


class ScenarioWarning(UserWarning):
    """A scenario name could also mean a file; the message says which one was taken."""


class Condition(enum.Enum):
    """What a timeline entry can wait for.

    REACHED : the last TakeOff's height (the autopilot's altitude within
        ``reach.z_m``) or the last GoTo's pose (the *estimated* pose within the
        ``reach`` tolerances, as a ground station operator would judge it) held
        for ``reach.dwell_s``.
    LANDED : the vehicle reports it is landed (after having flown).
    ROBOT_DONE : the robot has finished its segments and stands still.
    """

    REACHED = "reached"
    LANDED = "landed"
    ROBOT_DONE = "robot_done"


class Action(enum.Enum):
    """What a timeline entry can do to the world (not a flight command)."""

    START_ROBOT = "start_robot"


#: How a timeline entry that only marks a phase reads in the events and on the figure,
#: by what it waited for (``e: robot stopped`` rather than ``e: mark``).
_MARK_WORDS = {Condition.REACHED: "reached", Condition.LANDED: "landed",
               Condition.ROBOT_DONE: "robot stopped"}
#: How an action reads in the events.
_ACTION_WORDS = {Action.START_ROBOT: "robot starts"}


class GoalKind(enum.Enum):
    """What a scenario's run must achieve (``goal:``; ``docs/simulator.md``).

    LAND : landed on the platform (within its tolerance: the touchdown point on the
        platform's surface).
    FOLLOW : no landing expected; the follow error (horizontal, while following the
        moving robot) stays within :attr:`Goal.follow_max_error_m`.
    NONE : nothing but the end condition.
    """

    LAND = "land"
    FOLLOW = "follow"
    NONE = "none"


#: The follow error bound of ``goal: follow`` unless the scenario gives one (m).
DEFAULT_FOLLOW_MAX_ERROR_M = 0.5


@dataclass(frozen=True)
class Goal:
    """A scenario's goal: its kind and, for FOLLOW, the follow error bound (m)."""

    kind: GoalKind
    follow_max_error_m: float = DEFAULT_FOLLOW_MAX_ERROR_M


@dataclass(frozen=True)
class Trigger:
    """When an entry fires: at ``at_s``, or once ``when`` holds, or right after the
    previous entry; then ``delay_s`` later (s, >= 0)."""

    at_s: float | None = None
    when: Condition | None = None
    delay_s: float = 0.0


@dataclass(frozen=True)
class TimelineEntry:
    """One step of the timeline; ``index`` is its position in the file.

    retry_s : a refused command is sent again every ``retry_s`` seconds until it is
        accepted (the timeline waits), as an operator would; 0: never (the
        timeline moves on).
    """

    index: int
    trigger: Trigger
    command: Command | None = None
    action: Action | None = None
    label: str = ""
    retry_s: float = 1.0

    def describe(self) -> str:
        """Short text for logs and figures."""
        if self.command is not None:
            what = describe_command(self.command)
        elif self.action is not None:
            what = _ACTION_WORDS[self.action]
        elif self.trigger.when is not None:
            what = _MARK_WORDS[self.trigger.when]
        elif self.trigger.at_s is not None:
            what = f"at {self.trigger.at_s:g} s"
        else:
            what = "mark"
        return f"{self.label}: {what}" if self.label else what


@dataclass(frozen=True)
class RobotSettings:
    """The ground robot: parameters, initial pose in w and its scripted motion."""

    config: RobotConfig = field(default_factory=RobotConfig)
    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0
    segments: tuple[Segment, ...] = ()


@dataclass(frozen=True)
class VehicleSettings:
    """The multirotor: parameters and its start (landed on the platform by default;
    ``airborne``: hovering at ``height_m`` above the pattern, offset in p, yaw in p)."""

    config: MultirotorConfig = field(default_factory=MultirotorConfig.default)
    airborne: bool = False
    height_m: float = 2.0
    offset_x_m: float = 0.0
    offset_y_m: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class CameraSettings:
    """The onboard camera as the simulator renders it (the paper's model otherwise).

    rate_hz : frame rate (it must divide the physics rate).
    exposure_s : exposure time, >= 0 and shorter than one frame period
        ``1 / rate_hz``; the image moves during it (motion blur).
    noise_sigma : additive Gaussian sensor noise, gray levels.
    motion_blur : blur consumed frames by the vehicle's motion over the exposure.
    ground : ground texture kind (``solar_farm`` or ``grass``).
    ground_seed : the texture's seed (None: derived from the run's seed).
    exposure_gain, exposure_offset : lighting: each gray level ``g`` becomes
        ``g * gain + offset`` (saturating), before the sensor noise.
    """

    rate_hz: float = 30.0
    exposure_s: float = 0.008
    noise_sigma: float = 2.0
    motion_blur: bool = True
    ground: str = "solar_farm"
    ground_seed: int | None = None
    exposure_gain: float = 1.0
    exposure_offset: float = 0.0


@dataclass(frozen=True)
class EstimatorSettings:
    """The companion computer's estimator, modelled.

    rate_hz : the most frames it can process per second (the paper: 14 Hz on a
        Jetson Xavier NX); it is busy ``1 / rate_hz`` per frame and then takes
        the newest camera frame.
    delay_s : from the start of processing a frame to its estimate reaching the
        controller (~70 ms at 14 Hz).
    method : fusion method of :class:`perch.vision.EstimatorConfig`.
    """

    rate_hz: float = 14.0
    delay_s: float = 0.07
    method: str = "board"


@dataclass(frozen=True)
class ReachSettings:
    """Tolerances of :attr:`Condition.REACHED` (estimated pose vs set-point)."""

    xy_m: float = 0.1
    z_m: float = 0.1
    yaw_rad: float = math.radians(5.0)
    dwell_s: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file layout)."""

    name: str
    timeline: tuple[TimelineEntry, ...]
    description: str = ""
    seed: int = 0
    duration_s: float = 300.0
    robot: RobotSettings = field(default_factory=RobotSettings)
    vehicle: VehicleSettings = field(default_factory=VehicleSettings)
    wind: WindConfig = field(default_factory=WindConfig)
    camera: CameraSettings = field(default_factory=CameraSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    control: ControlConfig = field(default_factory=ControlConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    reach: ReachSettings = field(default_factory=ReachSettings)
    end: Trigger | None = None
    #: What a successful run is (None: from the timeline, :attr:`expected_goal`).
    goal: Goal | None = None
    source: str = "<dict>"

    @property
    def starts_robot_on_timeline(self) -> bool:
        return any(e.action is Action.START_ROBOT for e in self.timeline)

    @property
    def expected_goal(self) -> Goal:
        """The goal the run is judged by: :attr:`goal` if the scenario gives one, else
        LAND when the timeline sends a Land command and NONE otherwise."""
        if self.goal is not None:
            return self.goal
        lands = any(isinstance(e.command, Land) for e in self.timeline)
        return Goal(GoalKind.LAND if lands else GoalKind.NONE)


# --------------------------------------------------------------------------- helpers


def _keys(where: str, data: Any, allowed: Sequence[str], required: Sequence[str] = ()
          ) -> Mapping[str, Any]:
    return keys(where, data, allowed, required, ScenarioError)


def _number(where: str, value: Any, *, minimum: float | None = None, strict: bool = False
            ) -> float:
    return finite_number(where, value, ScenarioError, minimum=minimum, strict=strict)


def _bool(where: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{where} must be true or false, got {value!r}")
    return value


def _angle(where: str, data: Mapping[str, Any], base: str, default: float | None = 0.0
           ) -> float:
    """``<base>_rad`` or ``<base>_deg`` (not both) as radians."""
    return angle_rad(where, data, base, ScenarioError, default)


# --------------------------------------------------------------------------- sections


def _trigger(where: str, data: Mapping[str, Any]) -> Trigger:
    at_s = data.get("at_s")
    when = data.get("when")
    if at_s is not None and when is not None:
        raise ScenarioError(f"{where}: give at_s or when, not both")
    condition = None
    if when is not None:
        try:
            condition = Condition(when)
        except ValueError:
            raise ScenarioError(f"{where}.when: unknown condition {when!r}; known: "
                                f"{', '.join(c.value for c in Condition)}") from None
    return Trigger(
        at_s=None if at_s is None else _number(f"{where}.at_s", at_s, minimum=0.0),
        when=condition,
        delay_s=_number(f"{where}.delay_s", data.get("delay_s", 0.0), minimum=0.0),
    )


def _timeline(data: Any, mission: MissionConfig) -> tuple[TimelineEntry, ...]:
    if not isinstance(data, list) or not data:
        raise ScenarioError(f"timeline: expected a non-empty list of entries, got {data!r}")
    if len(data) > MAX_SCHEDULED_COMMANDS:
        raise ScenarioError(f"timeline: {len(data)} entries, more than the "
                            f"{MAX_SCHEDULED_COMMANDS} a scenario may have")
    entries: list[TimelineEntry] = []
    for i, item in enumerate(data):
        where = f"timeline[{i}]"
        _keys(where, item, ("label", "at_s", "when", "delay_s", "command", "action", "retry_s"))
        if "command" in item and "action" in item:
            raise ScenarioError(f"{where}: give a command or an action, not both")
        try:
            command = parse_command(f"{where}.command", item["command"], mission) \
                if "command" in item else None
        except CommandFormError as exc:
            raise ScenarioError(str(exc)) from None
        action = None
        if "action" in item:
            try:
                action = Action(item["action"])
            except ValueError:
                raise ScenarioError(f"{where}.action: unknown action {item['action']!r}; "
                                    f"known: {', '.join(a.value for a in Action)}") from None
        label = item.get("label", "")
        if not isinstance(label, str | int):
            raise ScenarioError(f"{where}.label must be text, got {label!r}")
        entries.append(TimelineEntry(
            index=i, trigger=_trigger(where, item), command=command, action=action,
            label=str(label),
            retry_s=_number(f"{where}.retry_s", item.get("retry_s", 1.0), minimum=0.0)))
    return tuple(entries)


def _robot(data: Any) -> RobotSettings:
    d = _keys("robot", data, ("config", "x_m", "y_m", "heading_rad", "heading_deg", "segments"))
    try:
        config = RobotConfig.from_dict(_keys("robot.config", d.get("config", {}),
                                             [f for f in RobotConfig.__dataclass_fields__]))
    except (RobotConfigError, TypeError) as exc:
        raise ScenarioError(f"robot.config: {exc}") from None
    segments_data = d.get("segments", [])
    if not isinstance(segments_data, list):
        raise ScenarioError(f"robot.segments: expected a list, got {segments_data!r}")
    try:
        segments = segments_from_dicts(segments_data)
    except SegmentError as exc:
        raise ScenarioError(f"robot.segments: {exc}") from None
    return RobotSettings(config=config, x_m=_number("robot.x_m", d.get("x_m", 0.0)),
                         y_m=_number("robot.y_m", d.get("y_m", 0.0)),
                         heading_rad=_angle("robot", d, "heading"), segments=segments)


def _vehicle(data: Any) -> VehicleSettings:
    d = _keys("vehicle", data, ("config", "airborne", "height_m", "offset_x_m", "offset_y_m",
                                "yaw_rad", "yaw_deg"))
    overrides = d.get("config", {}) or {}
    if not isinstance(overrides, Mapping):
        raise ScenarioError(f"vehicle.config: expected a mapping, got {overrides!r}")
    try:
        config = MultirotorConfig.default().replace(**dict(overrides))
    except (MultirotorConfigError, TypeError) as exc:
        raise ScenarioError(f"vehicle.config: {exc}") from None
    return VehicleSettings(
        config=config, airborne=_bool("vehicle.airborne", d.get("airborne", False)),
        height_m=_number("vehicle.height_m", d.get("height_m", 2.0), minimum=0.3),
        offset_x_m=_number("vehicle.offset_x_m", d.get("offset_x_m", 0.0)),
        offset_y_m=_number("vehicle.offset_y_m", d.get("offset_y_m", 0.0)),
        yaw_rad=_angle("vehicle", d, "yaw"))


def _camera(data: Any) -> CameraSettings:
    d = _keys("camera", data, ("rate_hz", "exposure_s", "noise_sigma", "motion_blur", "ground",
                               "ground_seed", "exposure_gain", "exposure_offset"))
    ground = d.get("ground", "solar_farm")
    if ground not in ("solar_farm", "grass"):
        raise ScenarioError(f"camera.ground: unknown ground {ground!r}; known: solar_farm, grass")
    seed = d.get("ground_seed")
    if seed is not None:
        whole_number("camera.ground_seed", seed, ScenarioError, minimum=0)
    rate_hz = _number("camera.rate_hz", d.get("rate_hz", 30.0), minimum=0.0, strict=True)
    exposure_s = _number("camera.exposure_s", d.get("exposure_s", 0.008), minimum=0.0)
    if exposure_s >= 1.0 / rate_hz:  # the renderer blurs over it: seconds of it cost minutes
        raise ScenarioError(f"camera.exposure_s ({exposure_s!r} s) must be shorter than one "
                            f"frame period (1 / rate_hz = {1.0 / rate_hz:.4g} s): a camera "
                            f"exposes each frame within its period")
    return CameraSettings(
        rate_hz=rate_hz,
        exposure_s=exposure_s,
        noise_sigma=_number("camera.noise_sigma", d.get("noise_sigma", 2.0), minimum=0.0),
        motion_blur=_bool("camera.motion_blur", d.get("motion_blur", True)),
        ground=ground, ground_seed=seed,
        exposure_gain=_number("camera.exposure_gain", d.get("exposure_gain", 1.0), minimum=0.0,
                              strict=True),
        exposure_offset=_number("camera.exposure_offset", d.get("exposure_offset", 0.0)))


def _estimator(data: Any) -> EstimatorSettings:
    d = _keys("estimator", data, ("rate_hz", "delay_s", "method"))
    method = d.get("method", "board")
    if method not in ("board", "paper"):
        raise ScenarioError(f"estimator.method: unknown method {method!r}; known: board, paper")
    return EstimatorSettings(
        rate_hz=_number("estimator.rate_hz", d.get("rate_hz", 14.0), minimum=0.0, strict=True),
        delay_s=_number("estimator.delay_s", d.get("delay_s", 0.07), minimum=0.0),
        method=method)


def _reach(data: Any) -> ReachSettings:
    d = _keys("reach", data, ("xy_m", "z_m", "yaw_rad", "yaw_deg", "dwell_s"))
    return ReachSettings(
        xy_m=_number("reach.xy_m", d.get("xy_m", 0.1), minimum=0.0, strict=True),
        z_m=_number("reach.z_m", d.get("z_m", 0.1), minimum=0.0, strict=True),
        yaw_rad=_angle("reach", d, "yaw", math.radians(5.0)),
        dwell_s=_number("reach.dwell_s", d.get("dwell_s", 1.0), minimum=0.0))


def _goal(data: Any) -> Goal:
    """``land`` | ``follow`` | ``none``, or ``{type: follow, max_error_m: 0.5}``."""
    known = ", ".join(k.value for k in GoalKind)
    if isinstance(data, str):
        data = {"type": data}
    if not isinstance(data, Mapping) or "type" not in data:
        raise ScenarioError(f"goal: expected one of {known}, or a mapping with 'type', "
                            f"got {data!r}")
    try:
        kind = GoalKind(data["type"])
    except ValueError:
        raise ScenarioError(f"goal: unknown goal {data['type']!r}; known: {known}") from None
    if kind is not GoalKind.FOLLOW:
        _keys(f"goal ({kind.value})", data, ("type",))
        return Goal(kind)
    _keys("goal (follow)", data, ("type", "max_error_m"))
    return Goal(kind, _number("goal.max_error_m",
                              data.get("max_error_m", DEFAULT_FOLLOW_MAX_ERROR_M),
                              minimum=0.0, strict=True))


_TOP = ("name", "description", "seed", "duration_s", "robot", "vehicle", "wind", "camera",
        "estimator", "control", "mission", "reach", "timeline", "end", "goal")


def scenario_from_dict(data: Any, source: str = "<dict>") -> Scenario:
    """Validate plain data (as read from a file) into a :class:`Scenario`.

    Raises :class:`ScenarioError` naming ``source`` and the bad entry.
    """
    if isinstance(data, dict) and "fleet" in data:
        raise ScenarioError(f"{source}: a fleet scenario (several UAVs and robots, "
                            f"perch.sim.fleet_scenario): perch sim flies it; this flies one UAV")
    try:
        return _scenario(data, source)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _scenario(data: Any, source: str) -> Scenario:
    d = _keys("scenario", data, _TOP, ("name", "timeline"))
    name = d["name"]
    if not isinstance(name, str) or not name.strip() or "/" in name:
        raise ScenarioError(f"name must be a non-empty text without '/', got {name!r}")
    seed = d.get("seed", 0)
    whole_number("seed", seed, ScenarioError, minimum=0)
    try:
        wind = WindConfig.from_dict(_keys("wind", d.get("wind", {}),
                                          [*WindConfig.__dataclass_fields__]))
    except (WindConfigError, TypeError) as exc:
        raise ScenarioError(f"wind: {exc}") from None
    try:
        control = ControlConfig.from_dict(d.get("control", {}) or {})
    except (ControlConfigError, TypeError) as exc:
        raise ScenarioError(f"control: {exc}") from None
    try:
        mission = MissionConfig.from_dict(d.get("mission", {}) or {})
    except (MissionConfigError, TypeError) as exc:
        raise ScenarioError(f"mission: {exc}") from None
    end = None
    if d.get("end") is not None:
        end_d = _keys("end", d["end"], ("at_s", "when", "delay_s"))
        end = _trigger("end", end_d)
    description = d.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"description must be text, got {description!r}")
    return Scenario(
        name=name, description=description.strip(), seed=seed,
        duration_s=_number("duration_s", d.get("duration_s", 300.0), minimum=0.0, strict=True),
        robot=_robot(d.get("robot", {}) or {}),
        vehicle=_vehicle(d.get("vehicle", {}) or {}),
        wind=wind,
        camera=_camera(d.get("camera", {}) or {}),
        estimator=_estimator(d.get("estimator", {}) or {}),
        control=control,
        mission=mission,
        reach=_reach(d.get("reach", {}) or {}),
        timeline=_timeline(d["timeline"], mission),
        end=end,
        goal=None if d.get("goal") is None else _goal(d["goal"]),
        source=source,
    )


# --------------------------------------------------------------------------- files


def _parse_text(text: str, suffix: str, source: str) -> Any:
    try:
        if suffix == ".toml":
            return tomllib.loads(text)
        return load_yaml(text)  # YAML 1.2 floats (1e9), duplicate keys refused
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot parse: {exc}") from None


def _shipped() -> dict[str, Any]:
    folder = resources.files("perch").joinpath(*SHIPPED_DIR)
    out: dict[str, Any] = {}
    for item in folder.iterdir():
        suffix = Path(item.name).suffix
        if suffix in _SUFFIXES:
            out[Path(item.name).stem] = item
    return out


def list_scenarios() -> list[tuple[str, str]]:
    """The shipped scenarios: ``(name, description)``, sorted by name; the description
    whole, its lines joined into one paragraph."""
    out = []
    for name, item in sorted(_shipped().items()):
        data = _parse_text(item.read_text(encoding="utf-8"), Path(item.name).suffix, item.name)
        if isinstance(data, dict) and "fleet" in data:  # perch.sim.fleet_scenario validates it
            description = str(data.get("description", ""))
        else:
            description = scenario_from_dict(data, item.name).description
        out.append((name, " ".join(description.split())))
    return out


def format_scenario_list(width: int | None = None) -> str:
    """``perch sim --list``: each shipped scenario's name and its whole description,
    wrapped to ``width`` columns (default: the terminal's) and indented under the
    description's first column; one scenario per paragraph."""
    if width is None:
        width = shutil.get_terminal_size().columns
    scenarios = list_scenarios()
    indent = max(len(name) for name, _ in scenarios) + 2
    width = max(int(width), indent + 30)  # a very narrow terminal still gets readable lines
    return "\n".join(
        textwrap.fill(description or "(no description)", width=width,
                      initial_indent=f"{name:<{indent}}", subsequent_indent=" " * indent,
                      break_on_hyphens=False)
        for name, description in scenarios)


@dataclass(frozen=True)
class ScenarioText:
    """A scenario's text before parsing (:func:`read_scenario_text`).

    text : the file's content.
    suffix : its format, ``.yaml``, ``.yml`` or ``.toml``.
    source : where it came from, for messages: the file's path, or ``scenario 'paper'``.
    """

    text: str
    suffix: str
    source: str


def read_scenario_text(name_or_path: str | Path) -> ScenarioText:
    """The text of a shipped scenario by name (``paper``) or of a scenario file.

    A scenario file is an existing *file* named ``.yaml``, ``.yml`` or ``.toml``; a
    folder never is one, so a name that is a shipped scenario and not an existing file
    is the shipped one (a ``paper/`` run folder does not hide ``paper``). When a file
    could also be meant (``paper.yaml`` here while ``paper`` is asked for, or a file
    named ``paper`` without a scenario suffix), the shipped scenario is taken and a
    :class:`ScenarioWarning` names the file that was not. Raises
    :class:`ScenarioError` for an unknown name, a missing or unreadable file, a folder
    or an unknown format."""
    text_name = str(name_or_path)
    path = Path(name_or_path)
    shipped = _shipped()
    if path.is_file() and path.suffix in _SUFFIXES:
        try:
            text = read_text(path, ScenarioError)
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read: {exc}") from None
        return ScenarioText(text, path.suffix, str(path))
    if text_name in shipped:
        shadows = [candidate for candidate in
                   (path, *(Path(text_name + suffix) for suffix in _SUFFIXES))
                   if candidate.is_file()]
        if shadows:
            warnings.warn(ScenarioWarning(
                f"took the shipped scenario {text_name!r}, not the file {shadows[0]} "
                f"(a scenario file is named with its suffix: {_file_hint(shadows[0])})"),
                stacklevel=3)
        item = shipped[text_name]
        return ScenarioText(item.read_text(encoding="utf-8"), Path(item.name).suffix,
                            f"scenario {text_name!r}")
    if path.is_dir():
        raise ScenarioError(f"{path}: is a folder, not a scenario file (nor one of the "
                            f"shipped scenarios: {', '.join(sorted(shipped))})")
    if path.exists() and not path.is_file():
        raise ScenarioError(f"{path}: not a regular file")
    if path.is_file():
        raise ScenarioError(f"{path}: unknown scenario format {path.suffix!r}; use "
                            f"{', '.join(_SUFFIXES)}")
    if path.suffix in _SUFFIXES:
        raise ScenarioError(f"{path}: no such scenario file")
    raise ScenarioError(f"unknown scenario {text_name!r}: not a file, and not one of the "
                        f"shipped scenarios ({', '.join(sorted(shipped))})")


def _file_hint(path: Path) -> str:
    """How to ask for the file ``path`` (relative to the working folder) instead."""
    if path.suffix in _SUFFIXES:
        return f"give ./{path} to load it"
    return f"rename it {path.name}.yaml and give ./{path}.yaml to load it"


def load_scenario_text_data(name_or_path: str | Path) -> tuple[Any, str]:
    """The parsed plain data of a scenario (found as :func:`read_scenario_text` says,
    parsed as every perch config file: YAML 1.2 numbers, no duplicate keys) and where it
    came from; not yet validated. Raises :class:`ScenarioError`."""
    found = read_scenario_text(name_or_path)
    return _parse_text(found.text, found.suffix, found.source), found.source


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``paper``), or a scenario file (``.yaml``, ``.yml``,
    ``.toml``), found as :func:`read_scenario_text` says. Raises :class:`ScenarioError`
    for an unknown name, an unreadable or unparsable file, or an invalid entry."""
    data, source = load_scenario_text_data(name_or_path)
    return scenario_from_dict(data, source)
