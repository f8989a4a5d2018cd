"""Monte Carlo campaigns: many randomized runs of one scenario, in parallel, with a report.

A campaign takes a base scenario (shipped name or file), draws ``trials``
randomized variants of it (:func:`randomize_scenario`: wind and gusts, sensor
noise, estimator rate and delay, start offset, robot speed and path, ground
texture), flies each in the closed-loop simulator
(:func:`perch.sim.runner.run_scenario`) on a pool of worker processes and
aggregates the metrics (:func:`aggregate`) into a report folder
(:func:`write_report`): ``report.json``, ``trials.csv``, ``touchdown_error.png``,
``summary.md`` and one scenario file per trial under ``scenarios/``
(:data:`REPORT_NAMES`). While it runs, each trial's outcome is appended to
``trials.jsonl`` as it finishes (:class:`TrialLog`), and a campaign stopped early
still gets its report, of the finished trials, marked ``"partial": true``.

Every trial has its own seed, derived from the campaign seed and the trial's
index (:func:`trial_seed`). The seed draws the trial's randomization *and*
seeds the run, and the randomized scenario is written to
``scenarios/seed-<seed>.yaml`` with that seed as its default, so a trial is
replayed with ``perch sim --scenario DIR/scenarios/seed-<seed>.yaml --seed <seed>``.

Randomization works on the scenario's plain data (the dict a scenario file
holds), validated by :func:`perch.sim.scenario.scenario_from_dict`; the
simulator itself is not touched. Lighting (exposure gain and offset) is not a
scenario field of the simulator's camera, so it is not randomized; the ground
texture (solar farm or grass) is.

A fleet scenario (``fleet-land``: several UAVs and robots, :mod:`perch.sim.fleet`) makes
a fleet campaign: each trial is one fleet run (:func:`perch.sim.fleet.run_fleet`),
randomized by :func:`randomize_fleet_scenario` (the world's wind, estimator and ground
once; each UAV's camera noise, lighting, attitude noise, start offset and robot speed
its own), judged by :func:`fleet_failure_reason` (every UAV meets the single-vehicle
rule and the fleet kept its minimum separation) and reported by the same files with the
fleet's columns (:func:`aggregate_fleet`).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import signal
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from perch.checks import is_finite_number, whole_number
from perch.errors import ConfigError
from perch.sim.fleet_scenario import (
    CAMERA_PER_UAV,
    PATTERNS_DIR,
    fleet_from_dict,
    fleet_member_data,
    resolve_robots,
)
from perch.sim.scenario import (
    Scenario,
    load_scenario_text_data,
    scenario_from_dict,
)

__all__ = [
    "REPORT_NAMES",
    "CampaignConfig",
    "CampaignError",
    "Randomization",
    "SitlVehicle",
    "TrialLog",
    "TrialOutcome",
    "TrialSpec",
    "aggregate",
    "aggregate_fleet",
    "check_backend",
    "fleet_failure_reason",
    "is_fleet_data",
    "load_scenario_data",
    "make_trials",
    "randomize_fleet_scenario",
    "randomize_scenario",
    "run_campaign",
    "run_sitl_trial",
    "run_trial",
    "run_trials",
    "trial_seed",
    "wilson_interval",
    "write_report",
    "write_trial_scenarios",
]

#: Every file a campaign writes in its report folder (glob patterns allowed).
REPORT_NAMES = ("report.json", "summary.md", "trials.csv", "trials.jsonl", "touchdown_error.png",
                "scenarios/seed-*.yaml")

_SUFFIXES = (".yaml", ".yml", ".toml")


class CampaignError(ConfigError):
    """An invalid campaign setting; the message names the field and the value."""


# --------------------------------------------------------------------------- settings


def _check_range(name: str, value: tuple[float, float], minimum: float = 0.0) -> None:
    if (len(value) != 2 or not all(is_finite_number(v) for v in value)
            or value[0] > value[1] or value[0] < minimum):
        raise CampaignError(f"Randomization.{name} must be (low, high) with {minimum} <= low "
                            f"<= high, got {value!r}")


@dataclass(frozen=True)
class Randomization:
    """What each trial draws, uniformly within each ``(low, high)`` range.

    wind_speed_m_s : mean wind speed (m/s), direction uniform over 360 deg.
    turbulence_fraction : turbulence standard deviation as a fraction of the
        mean wind speed (turbulence intensity).
    gusts : number of discrete ``1 - cos`` gusts (inclusive integer range).
    gust_peak_m_s, gust_duration_s : each gust's peak (m/s) and length (s);
        its direction is uniform and its start uniform in ``(1, gust_window_s)``.
    gust_window_s : gusts start within this many seconds of the trial's start
        (clipped to the scenario's ``duration_s``).
    camera_noise_sigma : image sensor noise, gray levels.
    exposure_gain, exposure_offset : lighting: gray ``g`` becomes ``g * gain + offset``
        (gray levels), e.g. a dull or a bright day.
    attitude_noise_std_deg : white noise on the reported roll and pitch, deg.
    estimator_rate_hz, estimator_delay_s : the modelled companion computer.
    start_offset_m : horizontal start offset from the pattern origin (m), in a
        uniform direction; only for scenarios that start airborne.
    start_yaw_deg : start yaw in the pattern frame, +- this many degrees
        around the scenario's; airborne starts only.
    robot_path : what a scenario whose robot moves drives. ``"scenario"``
        (default): its own segments (path, distances, laps, durations and the
        robot's ``config``), every segment's speed times one factor drawn from
        ``robot_speed_scale`` (the robot's ``top_speed_m_s``, 2 m/s for a
        Jackal, still caps it). ``"random"``: one random segment instead of its
        own, from the ``robot_speed_m_s``, ``robot_duration_s`` and
        ``robot_radius_m`` ranges below. A stopped robot stays stopped either way.
    robot_speed_scale : the factor on every segment's speed (``robot_path``
        ``"scenario"``): speed jitter around the scenario's own.
    robot_speed_m_s, robot_duration_s, robot_radius_m : ``robot_path``
        ``"random"``: a straight line, an arc or a circle (radius in this range,
        either direction) at a speed in this range for this long.
    grounds : ground textures to pick from.
    method : estimator fusion method for every trial (None: the scenario's).
    """

    wind_speed_m_s: tuple[float, float] = (0.0, 5.0)
    turbulence_fraction: tuple[float, float] = (0.05, 0.2)
    gusts: tuple[int, int] = (1, 3)
    gust_peak_m_s: tuple[float, float] = (1.0, 3.0)
    gust_duration_s: tuple[float, float] = (2.0, 4.0)
    gust_window_s: float = 25.0
    camera_noise_sigma: tuple[float, float] = (1.0, 4.0)
    exposure_gain: tuple[float, float] = (0.7, 1.2)
    exposure_offset: tuple[float, float] = (-15.0, 15.0)
    attitude_noise_std_deg: tuple[float, float] = (0.05, 0.3)
    estimator_rate_hz: tuple[float, float] = (10.0, 20.0)
    estimator_delay_s: tuple[float, float] = (0.04, 0.12)
    start_offset_m: tuple[float, float] = (0.0, 0.6)
    start_yaw_deg: float = 45.0
    robot_speed_m_s: tuple[float, float] = (0.3, 1.0)
    robot_duration_s: tuple[float, float] = (20.0, 40.0)
    robot_radius_m: tuple[float, float] = (3.0, 8.0)
    robot_path: str = "scenario"
    robot_speed_scale: tuple[float, float] = (0.9, 1.1)
    grounds: tuple[str, ...] = ("solar_farm", "grass")
    method: str | None = None

    def __post_init__(self) -> None:
        for name in ("wind_speed_m_s", "turbulence_fraction", "gust_peak_m_s",
                     "camera_noise_sigma", "attitude_noise_std_deg", "estimator_delay_s",
                     "start_offset_m"):
            _check_range(name, getattr(self, name))
        lo_hi = self.exposure_offset
        if not (len(lo_hi) == 2 and lo_hi[0] <= lo_hi[1] and all(math.isfinite(v) for v in lo_hi)):
            raise CampaignError(f"Randomization.exposure_offset must be (low, high) finite "
                                f"numbers, got {self.exposure_offset!r}")
        for name in ("gust_duration_s", "estimator_rate_hz", "robot_speed_m_s", "exposure_gain",
                     "robot_duration_s", "robot_radius_m", "robot_speed_scale"):
            _check_range(name, getattr(self, name), minimum=1e-6)
        if (len(self.gusts) != 2 or not all(isinstance(v, int) for v in self.gusts)
                or not 0 <= self.gusts[0] <= self.gusts[1]):
            raise CampaignError(f"Randomization.gusts must be (low, high) integers with "
                                f"0 <= low <= high, got {self.gusts!r}")
        if not (math.isfinite(self.gust_window_s) and self.gust_window_s > 1.0):
            raise CampaignError(f"Randomization.gust_window_s must be > 1 s, "
                                f"got {self.gust_window_s!r}")
        if not (math.isfinite(self.start_yaw_deg) and self.start_yaw_deg >= 0):
            raise CampaignError(f"Randomization.start_yaw_deg must be >= 0, "
                                f"got {self.start_yaw_deg!r}")
        if not self.grounds or any(g not in ("solar_farm", "grass") for g in self.grounds):
            raise CampaignError(f"Randomization.grounds must be a non-empty subset of "
                                f"('solar_farm', 'grass'), got {self.grounds!r}")
        if self.robot_path not in ("scenario", "random"):
            raise CampaignError(f"Randomization.robot_path must be 'scenario' or 'random', "
                                f"got {self.robot_path!r}")
        if self.method not in (None, "board", "paper"):
            raise CampaignError(f"Randomization.method must be None, 'board' or 'paper', "
                                f"got {self.method!r}")


@dataclass(frozen=True)
class SitlVehicle:
    """Trials flown by the user's ArduCopter SITL instead of perch's simulated vehicle
    (``perch campaign --vehicle external --sitl-binary PATH``, ``docs/evaluation.md``).

    Each trial starts its own SITL (:class:`perch.sim.sitl.SitlProcess`: a fresh working
    directory and eeprom, instance ``first_instance + worker``, so the workers never share
    a port) and flies through :func:`perch.sim.external.run_external`, the scenario's wind
    as ``SIM_WIND_*``.

    binary : the ``arducopter`` executable; defaults : its copter.parm (None: found
        beside the binary's tree); speedup : SITL's ``--speedup`` (1: real time, the
        reliable choice); first_instance : worker 0's ``-I``; guidance : ``perch`` or
        ``precland`` (then SITL boots with ``PLND_ENABLED = PLND_TYPE = 1``).
    """

    binary: str
    defaults: str | None = None
    speedup: float = 1.0
    first_instance: int = 1
    guidance: str = "perch"

    def __post_init__(self) -> None:
        path = Path(self.binary)
        if not (path.is_file() and os.access(path, os.X_OK)):
            raise CampaignError(f"--sitl-binary {self.binary!r} is not an executable file")
        if self.defaults is not None and not Path(self.defaults).is_file():
            raise CampaignError(f"--sitl-defaults {self.defaults!r}: no such file")
        if not (isinstance(self.speedup, (int, float)) and math.isfinite(self.speedup)
                and 0 < self.speedup <= 10):
            raise CampaignError(f"--speedup must be in (0, 10], got {self.speedup!r}")
        whole_number("SitlVehicle.first_instance", self.first_instance, CampaignError,
                     minimum=0)
        if self.guidance not in ("perch", "precland"):
            raise CampaignError(f"guidance must be 'perch' or 'precland', "
                                f"got {self.guidance!r}")


@dataclass(frozen=True)
class CampaignConfig:
    """A campaign: ``trials`` randomized runs of ``scenario`` (name or file).

    seed : campaign seed; trial ``i`` runs with :func:`trial_seed` ``(seed, i)``.
    max_error_m : a trial succeeds when it lands on the platform with a
        horizontal touchdown error below this (m).
    workers : worker processes (default: all cores; with ``sitl``, 1).
    worst : how many of the worst trials the report lists.
    sitl : fly the trials on ArduCopter SITL (:class:`SitlVehicle`); None: perch's vehicle.
    """

    scenario: str = "real-land"
    trials: int = 200
    seed: int = 0
    max_error_m: float = 0.10
    workers: int | None = None
    worst: int = 10
    randomization: Randomization = field(default_factory=Randomization)
    sitl: SitlVehicle | None = None

    def __post_init__(self) -> None:
        if self.sitl is not None and self.workers is not None and \
                self.workers > 100 - self.sitl.first_instance:
            raise CampaignError(f"{self.workers} SITL workers from instance "
                                f"{self.sitl.first_instance} pass SITL's last instance, 99")
        whole_number("CampaignConfig.trials", self.trials, CampaignError, minimum=1)
        whole_number("CampaignConfig.seed", self.seed, CampaignError, minimum=0)
        if not (math.isfinite(self.max_error_m) and self.max_error_m > 0):
            raise CampaignError(f"CampaignConfig.max_error_m must be > 0, "
                                f"got {self.max_error_m!r}")
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise CampaignError(f"CampaignConfig.workers must be an integer >= 1, "
                                f"got {self.workers!r}")
        if not isinstance(self.worst, int) or self.worst < 0:
            raise CampaignError(f"CampaignConfig.worst must be an integer >= 0, "
                                f"got {self.worst!r}")


# --------------------------------------------------------------------------- randomization


def trial_seed(campaign_seed: int, index: int) -> int:
    """The seed of trial ``index`` (0-based) of a campaign: distinct, reproducible,
    in ``[0, 2**31)`` (from ``numpy.random.SeedSequence([campaign_seed, index])``)."""
    state = np.random.SeedSequence([int(campaign_seed), int(index)]).generate_state(1)
    return int(state[0] % (2**31))


def load_scenario_data(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    """The plain data of a scenario (shipped name or file, found as ``perch sim`` finds
    it: :func:`perch.sim.scenario.read_scenario_text`, so a run folder named like a
    shipped scenario does not hide it) and where it came from.

    Raises :class:`perch.sim.scenario.ScenarioError` for an unknown name, an
    unreadable file or an invalid scenario (validated once here).
    """
    data, source = load_scenario_text_data(name_or_path)
    if is_fleet_data(data):
        path = Path(name_or_path)
        return _fleet_base(data, source, path.parent if source == str(path) else None), source
    scenario_from_dict(data, source)  # validate the base before randomizing it
    return dict(data), source


def is_fleet_data(data: Any) -> bool:
    """True for the plain data of a fleet scenario (a ``fleet`` list of UAVs)."""
    return isinstance(data, Mapping) and "fleet" in data


def _fleet_base(data: Mapping[str, Any], source: str, folder: Path | None
                ) -> dict[str, Any]:
    """A fleet scenario's data, validated, in the one-robot-per-entry form (a ``robots``
    list resolved: :func:`perch.sim.fleet_scenario.resolve_robots`, so every trial flies
    the assignment made here, and each ``start`` made the vehicle's offsets), with every
    pattern file that is not a shipped one (``perch/data/patterns/``) made an absolute
    path: the trials' scenario files are written to the report folder, away from the
    patterns beside the base file (``folder``: the base file's). Data already in that
    form comes back the same."""
    from importlib import resources

    fleet = fleet_from_dict(data, source, folder)
    shipped = Path(str(resources.files("perch").joinpath(*PATTERNS_DIR))).resolve()
    out = copy.deepcopy(resolve_robots(data))
    for entry, member in zip(out["fleet"], fleet.members, strict=True):
        path = Path(member.pattern_source).resolve()
        if path.parent != shipped:
            entry["pattern"] = str(path)
        if "start" in entry:
            vehicle = member.scenario.vehicle
            entry["vehicle"] = {**(entry.get("vehicle") or {}),
                                "offset_x_m": vehicle.offset_x_m,
                                "offset_y_m": vehicle.offset_y_m}
            del entry["start"]
    return out


def _u(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1])) if bounds[1] > bounds[0] else float(bounds[0])


def _robot_moves(robot: Mapping[str, Any]) -> bool:
    return any(s.get("type") not in ("stop",) for s in robot.get("segments", []) or [])


def randomize_scenario(base: Mapping[str, Any], seed: int, r: Randomization
                       ) -> dict[str, Any]:
    """A randomized copy of the scenario data ``base`` for the trial of ``seed``.

    Pure: the same base, seed and ranges give the same data. The result's
    ``name`` is ``<base name>-<seed>`` and its ``seed`` is ``seed``. Draw order
    is fixed (wind, gusts, sensors, estimator, start, random robot path, ground,
    robot speed scale) so that changing one range does not reshuffle the others'
    draws more than needed; the random path's draws are made whichever
    ``robot_path`` is chosen and the speed scale is drawn last, so a stopped
    robot's trial is the same data as before ``robot_path`` existed.
    """
    rng = np.random.default_rng(seed)
    d: dict[str, Any] = copy.deepcopy(dict(base))
    d["name"] = f"{base['name']}-{seed}"
    d["seed"] = int(seed)
    duration_s = float(d.get("duration_s", 300.0))
    # Wind and gusts.
    speed = _u(rng, r.wind_speed_m_s)
    wind: dict[str, Any] = {
        "speed_m_s": round(speed, 4),
        "direction_deg": round(float(rng.uniform(0.0, 360.0)), 2),
        "turbulence_std_m_s": round(speed * _u(rng, r.turbulence_fraction), 4),
        "turbulence_time_s": 2.0,
    }
    n_gusts = int(rng.integers(r.gusts[0], r.gusts[1] + 1))
    window = max(min(r.gust_window_s, duration_s), 1.0 + 1e-3)
    wind["gusts"] = [{
        "start_s": round(float(rng.uniform(1.0, window)), 3),
        "duration_s": round(_u(rng, r.gust_duration_s), 3),
        "peak_m_s": round(_u(rng, r.gust_peak_m_s), 3),
        "direction_deg": round(float(rng.uniform(0.0, 360.0)), 2),
    } for _ in range(n_gusts)]
    d["wind"] = wind
    # Sensors.
    camera = dict(d.get("camera", {}) or {})
    camera["noise_sigma"] = round(_u(rng, r.camera_noise_sigma), 3)
    camera["exposure_gain"] = round(_u(rng, r.exposure_gain), 3)
    camera["exposure_offset"] = round(_u(rng, r.exposure_offset), 2)
    vehicle = copy.deepcopy(dict(d.get("vehicle", {}) or {}))
    vconfig = dict(vehicle.get("config", {}) or {})
    vconfig["attitude_noise_std_deg"] = round(_u(rng, r.attitude_noise_std_deg), 4)
    vehicle["config"] = vconfig
    # Estimator.
    estimator = dict(d.get("estimator", {}) or {})
    estimator["rate_hz"] = round(_u(rng, r.estimator_rate_hz), 3)
    estimator["delay_s"] = round(_u(rng, r.estimator_delay_s), 4)
    if r.method is not None:
        estimator["method"] = r.method
    d["estimator"] = estimator
    # Start offset (airborne starts only; a take-off starts on the platform).
    offset = _u(rng, r.start_offset_m)
    bearing = float(rng.uniform(-math.pi, math.pi))
    yaw_jitter = float(rng.uniform(-r.start_yaw_deg, r.start_yaw_deg))
    if vehicle.get("airborne", False):
        vehicle["offset_x_m"] = round(offset * math.cos(bearing), 4)
        vehicle["offset_y_m"] = round(offset * math.sin(bearing), 4)
        base_yaw = (math.degrees(float(vehicle.pop("yaw_rad"))) if "yaw_rad" in vehicle
                    else float(vehicle.pop("yaw_deg", 0.0)))
        vehicle["yaw_deg"] = round(base_yaw + yaw_jitter, 3)
    d["vehicle"] = vehicle
    # Robot motion, random path (drawn always; used for robot_path "random").
    kind = str(rng.choice(["straight", "arc", "circle"]))
    robot_speed = _u(rng, r.robot_speed_m_s)
    robot_time = _u(rng, r.robot_duration_s)
    radius = _u(rng, r.robot_radius_m) * (1.0 if rng.random() < 0.5 else -1.0)
    robot = copy.deepcopy(dict(d.get("robot", {}) or {}))
    if _robot_moves(robot) and r.robot_path == "random":
        segment: dict[str, Any] = {"type": kind, "speed_m_s": round(robot_speed, 4),
                                   "duration_s": round(robot_time, 3)}
        if kind != "straight":
            segment["radius_m"] = round(radius, 4)
        robot["segments"] = [segment]
        d["robot"] = robot
    # Ground texture (the lighting proxy the scenario supports).
    camera["ground"] = str(rng.choice(list(r.grounds)))
    d["camera"] = camera
    # Robot motion, the scenario's own path with its speed jittered (drawn last).
    scale = _u(rng, r.robot_speed_scale)
    if _robot_moves(robot) and r.robot_path == "scenario":
        robot["segments"] = _scaled_segments(robot["segments"], scale)
        d["robot"] = robot
    return d


def _scaled_segments(segments: Sequence[Mapping[str, Any]], scale: float
                     ) -> list[dict[str, Any]]:
    """The robot's segments with every ``speed_m_s`` times ``scale`` (sign kept,
    rounded to 0.1 mm/s); everything else (distances, laps, durations) as it was."""
    out = []
    for seg in segments:
        seg = dict(seg)
        if "speed_m_s" in seg:
            seg["speed_m_s"] = round(float(seg["speed_m_s"]) * scale, 4)
        out.append(seg)
    return out


def _member_seed(seed: int, k: int) -> int:
    """The seed of UAV ``k``'s own draws in the fleet trial of ``seed``."""
    state = np.random.SeedSequence([int(seed), int(k), 1]).generate_state(1)
    return int(state[0] % (2**31))


def randomize_fleet_scenario(base: Mapping[str, Any], seed: int, r: Randomization
                             ) -> dict[str, Any]:
    """A randomized copy of the fleet scenario data ``base`` for the trial of ``seed``.

    The world's draws are a single trial's (:func:`randomize_scenario` of the shared keys
    with ``seed``): one wind and its gusts for every UAV, the estimator's rate and delay
    (one schedule) and the ground. Each UAV ``k`` draws its own as a single trial does,
    from its merged scenario (:func:`perch.sim.fleet_scenario.fleet_member_data`) and a
    seed of its own (``SeedSequence([seed, k, 1])``): its camera's noise and lighting
    (written in its entry's ``camera``), its attitude noise and start offset (its
    ``vehicle``; added to the entry's own offset, so a UAV that starts away from its
    robot stays there, jittered), and its robot's speed jitter or random path (its
    ``robot``). ``base`` is in the one-robot-per-entry form (a ``robots`` list resolved,
    as :func:`load_scenario_data` gives it). Pure, as
    :func:`randomize_scenario` is; the result's ``name`` is ``<base name>-<seed>``, its
    ``seed`` is ``seed``.
    """
    shared = {k: v for k, v in base.items() if k != "fleet"}
    world = randomize_scenario(shared, seed, r)
    d: dict[str, Any] = copy.deepcopy(dict(base))
    d["name"], d["seed"] = world["name"], world["seed"]
    d["wind"], d["estimator"] = world["wind"], world["estimator"]
    camera = dict(base.get("camera", {}) or {})
    camera["ground"] = world["camera"]["ground"]
    d["camera"] = camera
    for k, entry in enumerate(d["fleet"]):
        member = fleet_member_data(base, k)
        own = randomize_scenario(member, _member_seed(seed, k), r)
        entry["camera"] = {**(entry.get("camera") or {}),
                           **{key: own["camera"][key] for key in CAMERA_PER_UAV}}
        vehicle = own["vehicle"]
        start = member.get("vehicle", {}) or {}
        for key in ("offset_x_m", "offset_y_m"):  # a UAV that starts away from its robot
            if key in vehicle and start.get(key):  # stays there, jittered
                vehicle[key] = round(vehicle[key] + float(start[key]), 4)
        entry["vehicle"] = vehicle
        if _robot_moves(own.get("robot", {}) or {}):
            entry["robot"] = own["robot"]
    return d


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its index, seed and randomized scenario data (picklable)."""

    index: int
    seed: int
    data: dict[str, Any]


def make_trials(base: Mapping[str, Any], config: CampaignConfig) -> list[TrialSpec]:
    """The campaign's trials, each validated (raises ScenarioError naming the trial)."""
    fleet = is_fleet_data(base)
    if fleet and config.sitl is not None:
        raise CampaignError(f"{base.get('name')}: a fleet scenario flies perch's own "
                            f"simulated vehicles; --vehicle external flies one SITL")
    if fleet:  # a robots list resolved, starts made offsets (as load_scenario_data does)
        base = _fleet_base(base, f"{base.get('name')}", None)
    specs = []
    for i in range(config.trials):
        seed = trial_seed(config.seed, i)
        where = f"trial {i} (seed {seed})"
        if fleet:
            data = randomize_fleet_scenario(base, seed, config.randomization)
            fleet_from_dict(data, where)
        else:
            data = randomize_scenario(base, seed, config.randomization)
            scenario_from_dict(data, where)
        specs.append(TrialSpec(i, seed, data))
    return specs


# --------------------------------------------------------------------------- running


@dataclass(frozen=True)
class TrialOutcome:
    """What one trial gave: its metrics (``docs/simulator.md``; None: did not apply)
    and, if the run raised, the error text (then ``metrics`` is empty)."""

    index: int
    seed: int
    metrics: dict[str, Any]
    error: str | None = None
    parameters: dict[str, Any] = field(default_factory=dict)


def _parameters(data: Mapping[str, Any]) -> dict[str, Any]:
    """The drawn values of a trial, flat, for ``trials.csv``."""
    wind = data.get("wind", {}) or {}
    vehicle = data.get("vehicle", {}) or {}
    est = data.get("estimator", {}) or {}
    cam = data.get("camera", {}) or {}
    segments = (data.get("robot", {}) or {}).get("segments", []) or []
    gusts = wind.get("gusts", []) or []
    return {
        "wind_speed_m_s": wind.get("speed_m_s"),
        "wind_direction_deg": wind.get("direction_deg"),
        "turbulence_std_m_s": wind.get("turbulence_std_m_s"),
        "gusts": len(gusts),
        "gust_peak_max_m_s": max((g["peak_m_s"] for g in gusts), default=0.0),
        "camera_noise_sigma": cam.get("noise_sigma"),
        "exposure_gain": cam.get("exposure_gain"),
        "exposure_offset": cam.get("exposure_offset"),
        "ground": cam.get("ground"),
        "attitude_noise_std_deg": (vehicle.get("config", {}) or {}).get("attitude_noise_std_deg"),
        "estimator_rate_hz": est.get("rate_hz"),
        "estimator_delay_s": est.get("delay_s"),
        "method": est.get("method", "board"),
        "start_offset_x_m": vehicle.get("offset_x_m"),
        "start_offset_y_m": vehicle.get("offset_y_m"),
        "robot_path": " ".join(str(s.get("type")) for s in segments) or "stopped",
        "robot_speed_m_s": max((abs(float(s.get("speed_m_s", 0.0))) for s in segments),
                               default=0.0),
    }


#: A fleet trial's drawn values per UAV (``trials.csv`` columns ``<uav>.<key>``).
_PER_UAV_PARAMETERS = ("camera_noise_sigma", "exposure_gain", "exposure_offset",
                       "attitude_noise_std_deg", "start_offset_x_m", "start_offset_y_m",
                       "robot_speed_m_s")


def _fleet_parameters(data: Mapping[str, Any]) -> dict[str, Any]:
    """The drawn values of a fleet trial, flat: the world's, then each UAV's."""
    shared = {k: v for k, v in data.items() if k != "fleet"}
    out = {k: v for k, v in _parameters(shared).items()
           if k not in _PER_UAV_PARAMETERS and k not in ("robot_path",)}
    for k, entry in enumerate(data["fleet"]):
        own = _parameters(fleet_member_data(data, k))
        out.update({f"{entry['name']}.{key}": own[key] for key in _PER_UAV_PARAMETERS})
    return out


def _pool_context() -> Any:
    """The start method of the pool's workers: ``forkserver`` where there is one (Linux,
    macOS), else ``spawn``; never a plain ``fork``. A process forked from a parent whose
    OpenCV thread pool has run (an estimator in the same process, e.g. ``perch campaign``
    called from Python after other work) can deadlock in its first OpenCV call: the pool's
    lock was held by a thread that the child does not have."""
    import multiprocessing

    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _init_worker() -> None:
    """Worker start: one OpenCV thread per process (the pool is the parallelism)."""
    import cv2

    cv2.setNumThreads(1)


def run_trial(spec: TrialSpec) -> TrialOutcome:
    """Fly one trial (no rendering of outputs); never raises for a failed run."""
    from perch.sim.runner import run_scenario

    if is_fleet_data(spec.data):
        return _run_fleet_trial(spec)
    params = _parameters(spec.data)
    try:
        scenario: Scenario = scenario_from_dict(spec.data, f"trial {spec.index}")
        result = run_scenario(scenario, spec.seed)
    except Exception as exc:  # a crash is a failed trial, reported with its seed
        return TrialOutcome(spec.index, spec.seed, {}, _error_text(exc), params)
    return TrialOutcome(spec.index, spec.seed, result.metrics.to_dict(), None, params)


def _run_fleet_trial(spec: TrialSpec) -> TrialOutcome:
    """Fly one fleet trial (:func:`perch.sim.fleet.run_fleet`, no outputs written); its
    metrics are the fleet run's ``metrics.json``. Never raises for a failed run."""
    from perch.sim.fleet import run_fleet

    params = _fleet_parameters(spec.data)
    try:
        fleet = fleet_from_dict(spec.data, f"trial {spec.index}")
        result = run_fleet(fleet, spec.seed)
    except Exception as exc:  # a crash is a failed trial, reported with its seed
        return TrialOutcome(spec.index, spec.seed, {}, _error_text(exc), params)
    return TrialOutcome(spec.index, spec.seed, dict(result.metrics), None, params)


#: This worker process's SITL instance (set by :func:`_init_sitl_worker`).
_SITL_INSTANCE: int | None = None


def _init_sitl_worker(instances: Any) -> None:
    """A SITL pool worker takes its own instance number from ``instances`` (a queue)."""
    global _SITL_INSTANCE
    _init_pool_worker()
    # Terminated mid-trial (the campaign stopped): stop the trial's SITL (it runs in its
    # own session and would outlive the worker), then exit at once. Not SystemExit: the
    # pool's worker loop catches BaseException and would go on to the next trial.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    _SITL_INSTANCE = int(instances.get())


#: The SITL of the trial this worker runs now (stopped on SIGTERM).
_RUNNING_SITL: Any = None


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    sitl = _RUNNING_SITL
    if sitl is not None:
        sitl.stop()
    os._exit(128 + signum)


def run_sitl_trial(spec: TrialSpec, sitl: SitlVehicle) -> TrialOutcome:
    """Fly one trial on a fresh ArduCopter SITL (:class:`SitlVehicle`); never raises for a
    failed run (a SITL that does not start is the trial's error)."""
    import tempfile

    from perch.flight.precland import PRECLAND_PARAMS
    from perch.sim.external import run_external
    from perch.sim.sitl import SitlProcess

    global _RUNNING_SITL
    params = _parameters(spec.data)
    instance = _SITL_INSTANCE if _SITL_INSTANCE is not None else sitl.first_instance
    try:
        scenario: Scenario = scenario_from_dict(spec.data, f"trial {spec.index}")
        with tempfile.TemporaryDirectory(prefix=f"perch-sitl-{instance}-") as workdir:
            proc = SitlProcess(sitl.binary, workdir, instance, defaults=sitl.defaults,
                               speedup=sitl.speedup,
                               params=PRECLAND_PARAMS if sitl.guidance == "precland" else None)
            _RUNNING_SITL = proc
            try:
                proc.start()
                result = run_external(scenario, proc.url, spec.seed, guidance=sitl.guidance)
            finally:
                proc.stop()
                _RUNNING_SITL = None
    except Exception as exc:  # a crash is a failed trial, reported with its seed
        return TrialOutcome(spec.index, spec.seed, {}, _error_text(exc), params)
    metrics = result.metrics.to_dict()
    metrics["sitl_instance"] = instance
    return TrialOutcome(spec.index, spec.seed, metrics, None, params)


def _error_text(exc: BaseException) -> str:
    """One line: the exception's type (module-qualified unless builtin: OpenCV's is
    ``cv2.error``, not a bare ``error``) and its message, whitespace runs collapsed."""
    kind = type(exc)
    name = kind.__qualname__ if kind.__module__ == "builtins" else \
        f"{kind.__module__}.{kind.__qualname__}"
    return " ".join(f"{name}: {exc}".split())


class TrialLog:
    """Appends each finished trial to ``path`` (``trials.jsonl``), one JSON object a line
    (``index``, ``seed``, ``metrics``, ``error``, ``parameters``), flushed at once, so
    that what finished survives whatever stops the campaign. A context manager."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file: IO[str] = self.path.open("a", encoding="utf-8")  # closed in close()

    def append(self, outcome: TrialOutcome) -> None:
        self._file.write(json.dumps(asdict(outcome)) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TrialLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _init_pool_worker() -> None:
    """A pool worker leaves Ctrl-C to the campaign (which then stops it) and dies on
    SIGTERM (not the handler it may have inherited from the campaign's process)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _init_worker()


def _terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Stop the pool's workers now, in the middle of their trials."""
    # < 3.14: no public way; taken before shutdown(), which sets _processes to None
    processes = dict(getattr(pool, "_processes", None) or {})
    pool.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for process in processes.values():
        if process.is_alive():
            process.terminate()
    for process in processes.values():
        process.join(timeout=5.0)


OnOutcome = Callable[["TrialOutcome"], None]


def _run_pool(specs: Sequence[TrialSpec], workers: int, progress: bool,
              runner: Callable[[TrialSpec], TrialOutcome],
              on_outcome: OnOutcome | None = None,
              first_sitl_instance: int | None = None) -> list[TrialOutcome]:
    """Run the trials; ``on_outcome`` gets each as it finishes. Interrupted (Ctrl-C,
    :class:`perch.commands.interrupt.Terminated`), the workers are terminated and the
    interruption raised on."""
    from tqdm import tqdm

    outcomes: list[TrialOutcome] = []

    def done(outcome: TrialOutcome) -> None:
        outcomes.append(outcome)
        if on_outcome is not None:
            on_outcome(outcome)

    with tqdm(total=len(specs), unit="trial", disable=not progress, dynamic_ncols=True,
              desc="campaign") as bar:
        if workers == 1:
            _init_worker()
            for spec in specs:
                done(runner(spec))
                bar.update(1)
        else:
            context = _pool_context()
            initializer: Callable[..., None] = _init_pool_worker
            initargs: tuple[Any, ...] = ()
            if first_sitl_instance is not None:  # one SITL instance per worker process
                instances: Any = context.Queue()
                for k in range(workers):
                    instances.put(first_sitl_instance + k)
                initializer, initargs = _init_sitl_worker, (instances,)
            with ProcessPoolExecutor(max_workers=workers, initializer=initializer,
                                     initargs=initargs, mp_context=context) as pool:
                try:
                    futures = [pool.submit(runner, spec) for spec in specs]
                    for future in as_completed(futures):
                        done(future.result())
                        bar.update(1)
                except BaseException:
                    _terminate_workers(pool)
                    raise
    return sorted(outcomes, key=lambda o: o.index)


def check_backend(backend: str) -> None:
    """Raise :class:`CampaignError` unless ``backend`` is ``process``, or ``ray`` with
    Ray installed (checked before a campaign starts)."""
    if backend not in ("process", "ray"):
        raise CampaignError(f"backend must be 'process' or 'ray', got {backend!r}")
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise CampaignError("backend 'ray' needs Ray: pip install 'perch[ray]'")


def _ray_trial(spec: TrialSpec) -> TrialOutcome:
    """:func:`run_trial` in a Ray worker, set up as a pool worker is (one OpenCV thread)."""
    _init_worker()
    return run_trial(spec)


def _run_ray(specs: Sequence[TrialSpec], progress: bool,
             on_outcome: OnOutcome | None = None) -> list[TrialOutcome]:
    """The same trials on a Ray cluster (``pip install perch[ray]``), one task of one CPU
    each: the cluster ``RAY_ADDRESS`` names (``ray start --head`` prints it), else the
    newest one ``ray start`` started on this machine, else a local one Ray starts for this
    campaign. Every node needs perch (the same version) importable. Interrupted (Ctrl-C,
    SIGTERM made a ``KeyboardInterrupt``), the pending tasks are cancelled and the
    interruption raised on. The outcomes are the process backend's: each trial is seeded
    by its spec alone."""
    check_backend("ray")
    import ray
    from tqdm import tqdm

    # ray.init replaces the driver's SIGTERM handler: keep the campaign's (which writes
    # the partial report).
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        ray.init(address=os.environ.get("RAY_ADDRESS") or None, ignore_reinit_error=True,
                 log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise CampaignError(f"backend 'ray': cannot connect to the Ray cluster "
                            f"(RAY_ADDRESS={os.environ.get('RAY_ADDRESS', '')!r}): "
                            f"{exc}") from None
    finally:
        signal.signal(signal.SIGTERM, sigterm)
    remote = ray.remote(num_cpus=1)(_ray_trial)
    pending = [remote.remote(spec) for spec in specs]
    outcomes: list[TrialOutcome] = []
    try:
        with tqdm(total=len(specs), unit="trial", disable=not progress, desc="campaign",
                  dynamic_ncols=True) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for outcome in ray.get(done):
                    outcomes.append(outcome)
                    if on_outcome is not None:
                        on_outcome(outcome)
                bar.update(len(done))
    except ray.exceptions.RayError as exc:  # a worker that cannot import perch, a lost node
        for ref in pending:
            ray.cancel(ref, force=True)
        first = str(exc).strip().splitlines()
        raise CampaignError(f"backend 'ray': a trial failed on the cluster "
                            f"({type(exc).__name__}): {first[-1] if first else exc}"
                            ) from None
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.shutdown()
    return sorted(outcomes, key=lambda o: o.index)


def run_campaign(config: CampaignConfig, *, progress: bool = False, backend: str = "process",
                 base: Mapping[str, Any] | None = None) -> tuple[list[TrialSpec],
                                                                 list[TrialOutcome]]:
    """Draw and fly the campaign's trials; returns (specs, outcomes) in trial order.

    backend : ``process`` (a ``ProcessPoolExecutor`` of ``config.workers``
        processes, all cores by default) or ``ray``.
    base : the scenario data (default: loaded from ``config.scenario``).
    """
    data = dict(base) if base is not None else load_scenario_data(config.scenario)[0]
    specs = make_trials(data, config)
    return specs, run_trials(specs, config, progress=progress, backend=backend)


def run_trials(specs: Sequence[TrialSpec], config: CampaignConfig, *, progress: bool = False,
               backend: str = "process", on_outcome: OnOutcome | None = None
               ) -> list[TrialOutcome]:
    """Fly ``specs`` (from :func:`make_trials`); returns the outcomes in trial order.

    on_outcome : called in this process with each outcome as its trial finishes (in
        finishing order), e.g. :meth:`TrialLog.append`.
    A Ctrl-C (or SIGTERM made a ``KeyboardInterrupt``) stops the workers and is raised
    on; what finished has been handed to ``on_outcome``.
    """
    check_backend(backend)
    if config.sitl is not None:
        if backend != "process":
            raise CampaignError("SITL trials run on this machine's process pool "
                                "(--backend process)")
        import functools

        workers = max(1, min(config.workers or 1, len(specs)))
        return _run_pool(specs, workers, progress,
                         functools.partial(run_sitl_trial, sitl=config.sitl), on_outcome,
                         first_sitl_instance=config.sitl.first_instance)
    if backend == "ray":
        return _run_ray(specs, progress, on_outcome)
    workers = config.workers or os.cpu_count() or 1
    return _run_pool(specs, max(1, min(workers, len(specs))), progress, run_trial, on_outcome)


# --------------------------------------------------------------------------- aggregation


def wilson_interval(successes: int, trials: int, confidence: float = 0.95
                    ) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (SciPy's ``binomtest``)."""
    from scipy.stats import binomtest

    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, "
                         f"got {successes} of {trials}")
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence,
                                                    method="wilson")
    return (float(ci.low), float(ci.high))


def _stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"p50": None, "p95": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "n": len(v)}


def failure_reason(outcome: TrialOutcome, max_error_m: float) -> str | None:
    """Why a trial failed (None: it succeeded)."""
    if outcome.error is not None:
        return f"error: {outcome.error}"
    if "vehicles" in outcome.metrics:
        return fleet_failure_reason(outcome, max_error_m)
    return _vehicle_failure(outcome.metrics, max_error_m)


def _vehicle_failure(m: Mapping[str, Any], max_error_m: float) -> str | None:
    """Why one vehicle's metrics ``m`` fail the single-vehicle rule (None: they pass)."""
    if m.get("goal", "land") != "land":  # a scenario that expects no landing: its own goal
        return None if m.get("goal_met") else f"goal {m['goal']} not met: " \
            f"{m.get('goal_reason')}"
    if not m.get("landed"):
        return "did not land within the scenario's duration"
    if not m.get("landed_on_platform"):
        return f"landed off the platform ({m.get('touchdown_error_m', float('nan')):.3f} m)"
    error = m.get("touchdown_error_m")
    if error is None or error >= max_error_m:
        return f"touchdown error {error:.3f} m >= {max_error_m:g} m"
    return None


def fleet_failure_reason(outcome: TrialOutcome, max_error_m: float) -> str | None:
    """Why a fleet trial failed (None: it succeeded). The rule: every UAV meets the
    single-vehicle rule (one that is to land touched down on its own robot's platform,
    touchdown error < ``max_error_m``; any other meets its own goal), no UAV touched down
    anywhere but on its own robot (``all_landed_on_own_robot`` not false), and no two
    UAVs came closer than the fleet's minimum separation
    (:data:`perch.sim.fleet.MIN_SEPARATION_M`, 2 m) at any time."""
    from perch.sim.fleet import MIN_SEPARATION_M

    if outcome.error is not None:
        return f"error: {outcome.error}"
    m = outcome.metrics
    reasons = []
    for v in m["vehicles"]:
        why = _vehicle_failure(v, max_error_m)
        if why is not None:
            reasons.append(f"{v['id']}: {why}")
    if not reasons and m.get("all_landed_on_own_robot") is False:
        off = [v["id"] for v in m["vehicles"] if v.get("landed")
               and not v.get("landed_on_platform")]
        reasons.append(f"{', '.join(off) or 'a UAV'} touched down off its own robot")
    sep = m.get("min_separation_m")
    if sep is not None and sep < MIN_SEPARATION_M:
        reasons.append(f"min separation {sep:.2f} m < {MIN_SEPARATION_M:g} m "
                       f"(at {m.get('min_separation_t_s')} s)")
    return "; ".join(reasons) or None


def _touchdown_errors(metrics: Mapping[str, Any]) -> list[float]:
    """A fleet trial's touchdown errors (m), one per UAV that touched down."""
    return [float(v["touchdown_error_m"]) for v in metrics.get("vehicles", [])
            if v.get("touchdown_error_m") is not None]


def _low_stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """Percentiles of a figure whose small values are the bad ones (a separation)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"min": None, "p5": None, "p50": None, "n": 0}
    return {"min": float(v.min()), "p5": float(np.percentile(v, 5)),
            "p50": float(np.percentile(v, 50)), "n": len(v)}


def aggregate_fleet(outcomes: Sequence[TrialOutcome], max_error_m: float = 0.10,
                    worst: int = 10) -> dict[str, Any]:
    """A fleet campaign's statistics (``report.json``): success by
    :func:`fleet_failure_reason`; touchdown error percentiles over every UAV's touchdown
    of every trial (``touchdown_error_m``; ``max_touchdown_error_m``: of each trial's
    worst UAV); the per-trial minimum separation (``min_separation_m``: min, p5, p50);
    time to land all; follow and detection over every UAV; ``worst``: the failures
    first, then the successes closest to failing (largest worst-UAV touchdown error),
    each with its seed, reason, worst touchdown error and minimum separation."""
    from perch.sim.fleet import MIN_SEPARATION_M

    if not outcomes:
        raise ValueError("no trials to aggregate")
    reasons = [failure_reason(o, max_error_m) for o in outcomes]
    successes = sum(r is None for r in reasons)
    n = len(outcomes)
    vehicles = [v for o in outcomes for v in o.metrics.get("vehicles", [])]
    worst_td = [max(_touchdown_errors(o.metrics), default=None) for o in outcomes]
    separations = [o.metrics.get("min_separation_m") for o in outcomes]

    def key(i: int) -> tuple[int, float]:
        e = worst_td[i]
        return (0 if reasons[i] is not None else 1, -(e if e is not None else math.inf))

    worst_list = []
    for i in sorted(range(n), key=key)[:worst]:
        o, e = outcomes[i], worst_td[i]
        worst_list.append({
            "seed": o.seed, "index": o.index,
            "reason": reasons[i] if reasons[i] is not None
            else f"success, worst touchdown error {e:.3f} m" if e is not None
            else "success",
            "touchdown_error_m": e, "min_separation_m": separations[i],
        })
    low, high = wilson_interval(successes, n)
    return {
        "fleet": True,
        "trials": n,
        "successes": successes,
        "success_rate": successes / n,
        "success_rate_ci95": [low, high],
        "success_criterion": (
            f"every UAV landed on its own robot with touchdown error < {max_error_m:g} m "
            f"(a UAV not to land: its own goal met), none touched down elsewhere, and no "
            f"two UAVs closer than {MIN_SEPARATION_M:g} m at any time"),
        "uavs": max(len(o.metrics.get("vehicles", [])) for o in outcomes),
        "all_landed_on_own_robot": sum(o.metrics.get("all_landed_on_own_robot") is True
                                       for o in outcomes),
        "landed_on_platform": sum(bool(v.get("landed_on_platform")) for v in vehicles),
        "separation_kept": sum(s is not None and s >= MIN_SEPARATION_M for s in separations),
        "errors": sum(o.error is not None for o in outcomes),
        "touchdown_error_m": _stats(e for o in outcomes for e in _touchdown_errors(o.metrics)),
        "max_touchdown_error_m": _stats(worst_td),
        "min_separation_m": _low_stats(separations),
        "time_to_land_all_s": _stats(o.metrics.get("time_to_land_all_s") for o in outcomes),
        "time_to_land_s": _stats(v.get("time_to_land_s") for v in vehicles),
        "follow_rms_error_m": _stats(v.get("follow_rms_error_m") for v in vehicles),
        "follow_max_error_m": _stats(v.get("follow_max_error_m") for v in vehicles),
        "detection_fraction": _stats(v.get("detection_fraction") for v in vehicles),
        "realtime_factor": _stats(o.metrics.get("realtime_factor") for o in outcomes),
        "worst": worst_list,
    }


def aggregate(outcomes: Sequence[TrialOutcome], max_error_m: float = 0.10, worst: int = 10,
              fleet: bool | None = None) -> dict[str, Any]:
    """The campaign's statistics from its trials (the keys of ``report.json``).

    Success: landed on the platform with touchdown error < ``max_error_m``.
    Percentiles are over the trials where the metric exists (``n``). ``worst``
    lists the failures first (those that did not land, then by touchdown error,
    largest first), then the successes with the largest touchdown errors, at
    most ``worst`` entries, each ``{"seed", "index", "reason", "touchdown_error_m"}``.
    A fleet campaign's (``fleet``; None: any trial's metrics have ``vehicles``) are
    :func:`aggregate_fleet`'s.
    """
    if not outcomes:
        raise ValueError("no trials to aggregate")
    if fleet is None:
        fleet = any("vehicles" in o.metrics for o in outcomes)
    if fleet:
        return aggregate_fleet(outcomes, max_error_m, worst)
    reasons = [failure_reason(o, max_error_m) for o in outcomes]
    successes = sum(r is None for r in reasons)
    n = len(outcomes)
    td = [o.metrics.get("touchdown_error_m") for o in outcomes]

    def key(i: int) -> tuple[int, float]:
        e = td[i]
        return (0 if reasons[i] is not None else 1, -(e if e is not None else math.inf))

    order = sorted(range(n), key=key)[:worst]
    worst_list = []
    for i in order:
        o = outcomes[i]
        e = td[i]
        worst_list.append({
            "seed": o.seed, "index": o.index,
            "reason": reasons[i] if reasons[i] is not None
            else f"success, touchdown error {e:.3f} m" if e is not None
            else f"success: {o.metrics.get('goal_reason')}",
            "touchdown_error_m": e,
        })
    low, high = wilson_interval(successes, n)
    return {
        "trials": n,
        "successes": successes,
        "success_rate": successes / n,
        "success_rate_ci95": [low, high],
        "success_criterion": f"landed on the platform, touchdown error < {max_error_m:g} m",
        "landed_on_platform": sum(bool(o.metrics.get("landed_on_platform")) for o in outcomes),
        "errors": sum(o.error is not None for o in outcomes),
        "touchdown_error_m": _stats(td),
        "touchdown_yaw_error_rad": _stats(o.metrics.get("touchdown_yaw_error_rad")
                                          for o in outcomes),
        "follow_rms_error_m": _stats(o.metrics.get("follow_rms_error_m") for o in outcomes),
        "follow_max_error_m": _stats(o.metrics.get("follow_max_error_m") for o in outcomes),
        "time_to_land_s": _stats(o.metrics.get("time_to_land_s") for o in outcomes),
        "longest_loss_s": _stats(o.metrics.get("longest_loss_s") for o in outcomes),
        "detection_fraction": _stats(o.metrics.get("detection_fraction") for o in outcomes),
        "realtime_factor": _stats(o.metrics.get("realtime_factor") for o in outcomes),
        "worst": worst_list,
    }


# --------------------------------------------------------------------------- report


def _histogram(outcomes: Sequence[TrialOutcome], max_error_m: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = np.array([e for o in outcomes for e in (
        _touchdown_errors(o.metrics) if "vehicles" in o.metrics
        else [o.metrics.get("touchdown_error_m")]) if e is not None], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    if len(values):
        top = max(float(values.max()), max_error_m) * 1.05
        edges_cm = [float(b) for b in np.linspace(0.0, top * 100, 41)]
        ax.hist(values * 100, bins=edges_cm, color="tab:blue")
    ax.axvline(max_error_m * 100, color="tab:red", ls="--",
               label=f"success limit {max_error_m * 100:g} cm")
    ax.set_xlabel("touchdown error (cm, horizontal, from the pattern centre)")
    ax.set_ylabel("trials")
    ax.set_title(f"{len(values)} landings of {len(outcomes)} trials"
                 + (" (every UAV's)" if any("vehicles" in o.metrics for o in outcomes)
                    else ""))
    ax.legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fmt(value: Any, scale: float = 1.0, unit: str = "", digits: int = 3) -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"


def _md_cell(text: Any) -> str:
    """``text`` as one markdown table cell: one line, ``|`` and ``\\`` escaped."""
    one_line = " ".join(str(text).split())
    return one_line.replace("\\", "\\\\").replace("|", "\\|")


def _partial_line(report: Mapping[str, Any]) -> str:
    return (f"**Partial: interrupted by {report['interrupted_by']} after "
            f"{report['trials']} of {report['trials_planned']} trials; the figures below are "
            f"of the finished trials only.**")


def _summary_md(report: Mapping[str, Any], outdir: Path) -> str:
    title = (f"# Campaign: {report['scenario']}, {report['trials']} trials "
             f"(seed {report['seed']})")
    if report["trials"] == 0:
        return "\n".join([title, "", _partial_line(report), "", "No trial finished.", ""])
    if report.get("fleet"):
        return _fleet_summary_md(report, outdir, title)
    td, tl = report["touchdown_error_m"], report["time_to_land_s"]
    fr, fm = report["follow_rms_error_m"], report["follow_max_error_m"]
    low, high = report["success_rate_ci95"]
    lines = [
        title,
        "",
        *([_partial_line(report), ""] if report.get("partial") else []),
        f"Success ({report['success_criterion']}): **{report['successes']} / "
        f"{report['trials']} = {100 * report['success_rate']:.1f} %** "
        f"(95 % Wilson interval {100 * low:.1f} to {100 * high:.1f} %); "
        f"{report['landed_on_platform']} landed on the platform.",
        "",
        "| metric | p50 | p95 | max | trials |",
        "|---|---|---|---|---|",
        f"| touchdown error (cm) | {_fmt(td['p50'], 100, '', 1)} | {_fmt(td['p95'], 100, '', 1)} "
        f"| {_fmt(td['max'], 100, '', 1)} | {td['n']} |",
        f"| time to land (s) | {_fmt(tl['p50'], 1, '', 1)} | {_fmt(tl['p95'], 1, '', 1)} "
        f"| {_fmt(tl['max'], 1, '', 1)} | {tl['n']} |",
        f"| follow RMS error (m) | {_fmt(fr['p50'])} | {_fmt(fr['p95'])} | {_fmt(fr['max'])} "
        f"| {fr['n']} |",
        f"| follow max error (m) | {_fmt(fm['p50'])} | {_fmt(fm['p95'])} | {_fmt(fm['max'])} "
        f"| {fm['n']} |",
        "",
        "Worst trials (replay: `perch sim --scenario "
        f"{outdir}/scenarios/seed-SEED.yaml --seed SEED`):",
        "",
        "| seed | trial | outcome |",
        "|---|---|---|",
    ]
    lines += [f"| {w['seed']} | {w['index']} | {_md_cell(w['reason'])} |"
              for w in report["worst"]]
    lines += ["", "![touchdown error](touchdown_error.png)", ""]
    return "\n".join(lines)


def _fleet_summary_md(report: Mapping[str, Any], outdir: Path, title: str) -> str:
    low, high = report["success_rate_ci95"]
    sep = report["min_separation_m"]

    def row(label: str, stats: Mapping[str, Any], scale: float = 1.0, digits: int = 3) -> str:
        return (f"| {label} | {_fmt(stats['p50'], scale, '', digits)} | "
                f"{_fmt(stats['p95'], scale, '', digits)} | "
                f"{_fmt(stats['max'], scale, '', digits)} | {stats['n']} |")

    lines = [
        title,
        "",
        *([_partial_line(report), ""] if report.get("partial") else []),
        f"Success ({report['success_criterion']}): **{report['successes']} / "
        f"{report['trials']} = {100 * report['success_rate']:.1f} %** "
        f"(95 % Wilson interval {100 * low:.1f} to {100 * high:.1f} %); all "
        f"{report['uavs']} UAVs on their own robot in {report['all_landed_on_own_robot']} "
        f"trials; separation kept in {report['separation_kept']}.",
        "",
        f"Minimum separation per trial (m): min {_fmt(sep['min'], 1, '', 2)}, "
        f"p5 {_fmt(sep['p5'], 1, '', 2)}, p50 {_fmt(sep['p50'], 1, '', 2)} "
        f"({sep['n']} trials).",
        "",
        "| metric | p50 | p95 | max | n |",
        "|---|---|---|---|---|",
        row("touchdown error, every UAV (cm)", report["touchdown_error_m"], 100, 1),
        row("worst UAV's touchdown error per trial (cm)", report["max_touchdown_error_m"],
            100, 1),
        row("time to land all (s)", report["time_to_land_all_s"], 1, 1),
        row("follow RMS error, every UAV (m)", report["follow_rms_error_m"]),
        row("detection fraction, every UAV", report["detection_fraction"]),
        row("real-time factor per trial", report["realtime_factor"], 1, 2),
        "",
        "Worst trials (replay: `perch sim --scenario "
        f"{outdir}/scenarios/seed-SEED.yaml --seed SEED`):",
        "",
        "| seed | trial | min separation (m) | outcome |",
        "|---|---|---|---|",
    ]
    lines += [f"| {w['seed']} | {w['index']} | {_fmt(w['min_separation_m'], 1, '', 2)} | "
              f"{_md_cell(w['reason'])} |" for w in report["worst"]]
    lines += ["", "![touchdown error](touchdown_error.png)", ""]
    return "\n".join(lines)


def write_trial_scenarios(outdir: Path, specs: Sequence[TrialSpec]) -> None:
    """Write ``scenarios/seed-<seed>.yaml`` for every trial (each replayable with
    ``perch sim --scenario FILE --seed SEED``)."""
    scen_dir = outdir / "scenarios"
    scen_dir.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        (scen_dir / f"seed-{spec.seed}.yaml").write_text(
            yaml.safe_dump(spec.data, sort_keys=False), encoding="utf-8")


#: A fleet trial's columns in ``trials.csv``, then ``<uav>.<key>`` for each UAV.
_FLEET_CSV = ("all_landed_on_own_robot", "min_separation_m", "min_separation_t_s",
              "separation_violations", "max_touchdown_error_m", "time_to_land_all_s",
              "goal_met", "realtime_factor", "sim_time_s", "wall_time_s")
_FLEET_CSV_PER_UAV = ("landed", "landed_on_platform", "touchdown_error_m",
                      "follow_rms_error_m", "detection_fraction", "time_to_land_s")


def _fleet_csv_row(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A fleet trial's ``trials.csv`` values (``_FLEET_CSV`` and per UAV); empty for a
    trial that raised."""
    if "vehicles" not in metrics:
        return {}
    row = {k: metrics.get(k) for k in _FLEET_CSV}
    row["separation_violations"] = len(metrics.get("separation_violations") or [])
    row["max_touchdown_error_m"] = max(_touchdown_errors(metrics), default=None)
    for v in metrics["vehicles"]:
        row.update({f"{v['id']}.{k}": v.get(k) for k in _FLEET_CSV_PER_UAV})
    return row


def write_report(outdir: Path, config: CampaignConfig, specs: Sequence[TrialSpec],
                 outcomes: Sequence[TrialOutcome], *, wall_time_s: float | None = None,
                 workers: int | None = None, interrupted_by: str | None = None
                 ) -> dict[str, Any]:
    """Write the report folder and return ``report.json``'s content.

    Files: ``report.json`` (:func:`aggregate` plus the settings), ``trials.csv``
    (one row per trial: seed, drawn parameters, metrics), ``touchdown_error.png``,
    ``summary.md`` and ``scenarios/seed-<seed>.yaml`` for every trial of ``specs``.
    A fleet campaign's (``specs`` of a fleet scenario): :func:`aggregate_fleet`'s report,
    ``trials.csv`` with the world's and each UAV's drawn values and the fleet's columns
    (``all_landed_on_own_robot``, ``min_separation_m``, ..., then ``<uav>.landed``,
    ``<uav>.touchdown_error_m``, ...), the histogram of every UAV's touchdown.
    interrupted_by : the campaign was stopped (``"SIGINT"``, ``"SIGTERM"``) and
        ``outcomes`` are the trials that finished (possibly none): the report says
        ``"partial": true`` with ``trials_planned`` and ``interrupted_by``, and so does
        the first line of ``summary.md``.
    """
    outdir.mkdir(parents=True, exist_ok=True)
    partial = interrupted_by is not None
    if not outcomes and not partial:
        raise ValueError("no trials to report")
    fleet = bool(specs) and is_fleet_data(specs[0].data)
    stats: dict[str, Any] = (aggregate(outcomes, config.max_error_m, config.worst, fleet)
                             if outcomes else {"trials": 0, "successes": 0, "fleet": fleet})
    report = {
        "scenario": config.scenario,
        "seed": config.seed,
        "partial": partial,
        "trials_planned": len(specs),
        "interrupted_by": interrupted_by,
        **stats,
        "workers": workers,
        "wall_time_s": wall_time_s,
        "randomization": asdict(config.randomization),
        "vehicle": "sim" if config.sitl is None else "external (ArduCopter SITL)",
        "sitl": None if config.sitl is None else asdict(config.sitl),
        "replay": f"perch sim --scenario {outdir}/scenarios/seed-SEED.yaml --seed SEED",
    }
    (outdir / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    write_trial_scenarios(outdir, specs)
    metric_keys: tuple[str, ...] = (
        "landed", "landed_on_platform", "touchdown_error_m", "touchdown_yaw_error_rad",
        "follow_rms_error_m", "follow_max_error_m", "detection_fraction", "longest_loss_s",
        "time_to_land_s", "sim_time_s", "wall_time_s")
    rows: list[dict[str, Any]] = [o.metrics for o in outcomes]
    if fleet:
        names = [str(e["name"]) for e in specs[0].data["fleet"]]
        metric_keys = (*_FLEET_CSV, *(f"{n}.{k}" for n in names for k in _FLEET_CSV_PER_UAV))
        rows = [_fleet_csv_row(o.metrics) for o in outcomes]
    param_keys = list(outcomes[0].parameters) if outcomes else []
    with (outdir / "trials.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["index", "seed", "success", *param_keys, *metric_keys, "error"])
        for o, row in zip(outcomes, rows, strict=True):
            ok = failure_reason(o, config.max_error_m) is None
            writer.writerow([o.index, o.seed, int(ok),
                             *("" if o.parameters.get(k) is None else o.parameters[k]
                               for k in param_keys),
                             *("" if row.get(k) is None else row[k] for k in metric_keys),
                             o.error or ""])
    if outcomes:
        _histogram(outcomes, config.max_error_m, outdir / "touchdown_error.png")
    (outdir / "summary.md").write_text(_summary_md(report, outdir), encoding="utf-8")
    return report
