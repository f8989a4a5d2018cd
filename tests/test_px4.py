"""perch against PX4's own SITL with its built-in simulator SIH, not perch's endpoint
playing PX4.

These tests start the user's PX4 SITL binary (``PERCH_PX4_BINARY``, PX4's
``build/px4_sitl_default/bin/px4``; its ``etc`` directory ``PERCH_PX4_ETC``, default the
binary's ``../etc``; the airframe ``PERCH_PX4_AIRFRAME``, default ``10040``, SIH
quadrotor X ``10040_sihsim_quadx``; SIH's ``PX4_SIM_SPEED_FACTOR`` from
``PERCH_PX4_SPEED_FACTOR``, default 1, below 1 to give a loaded machine time) once per
test, each on its own instance (``-i k``,
k >= 2: PX4 sends its offboard MAVLink to UDP 14540 + k and listens on 14580 + k; its
system id is k + 1) in its own temporary working directory (fresh parameters), and fly
shipped scenarios through ``perch sim --vehicle external``'s code path (the CLI, or
:func:`perch.sim.external.run_external`) on ``udpin:127.0.0.1:14540+k``. They assert
what the ArduPilot SITL tests assert (tests/test_sitl.py) and issue 17 asks: landed on
the platform, touchdown under 5 cm, follow RMS under 15 cm where the scenario follows;
land-static also with ``--guidance precland`` (PX4's AUTO.PRECLAND on perch's
LANDING_TARGETs). real-land flies without its breeze: SIH has no wind model. The camera
and the touchdown are SIH's ground truth (``HIL_STATE_QUATERNION``), the flight code flies
PX4's estimate; each fresh SIH gets :data:`SIH_PARAMS` (its sensors' real noise). Without
``PERCH_PX4_BINARY`` they are skipped, with one reason. Slow: SIH is ready to arm
after ~7 s, and the scenarios fly in real time.

perch never builds or ships PX4: the user points these tests at their own build
(docs/mavlink.md, "PX4").
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

from perch.cli import main as cli_main
from perch.sim.external import TRUTH_POSE_SOURCE, run_external
from perch.sim.outputs import write_outputs
from perch.sim.runner import SimResult
from perch.sim.scenario import load_scenario
from perch.sim.sitl import bound_udp_ports

BINARY_ENV = "PERCH_PX4_BINARY"
ETC_ENV = "PERCH_PX4_ETC"
AIRFRAME_ENV = "PERCH_PX4_AIRFRAME"
SPEED_ENV = "PERCH_PX4_SPEED_FACTOR"
SKIP_REASON = (f"PX4 tests skipped: set {BINARY_ENV}=/path/to/PX4-Autopilot/build/"
               f"px4_sitl_default/bin/px4 (docs/mavlink.md)")
#: Instances tried (UDP 14540 + k); 0 and 1 are left to a user's own PX4 and QGC habits.
INSTANCES = range(2, 40)

if not os.environ.get(BINARY_ENV):
    pytest.skip(SKIP_REASON, allow_module_level=True)  # one line in the summary

pytestmark = [pytest.mark.px4, pytest.mark.slow]


@dataclass(frozen=True)
class Px4:
    """One running PX4 SIH. url : perch's ``--connect``; workdir : its working directory."""

    url: str
    instance: int
    workdir: Path
    log: Path


_taken: set[int] = set()


def _free_instance() -> int:
    busy = bound_udp_ports()
    for k in INSTANCES:
        if k not in _taken and not {14540 + k, 14580 + k, 18570 + k} & busy:
            _taken.add(k)
            return k
    raise RuntimeError(f"no free PX4 instance in {INSTANCES} (UDP 14540 + k all in use)")


def _etc(binary: Path) -> Path:
    named = os.environ.get(ETC_ENV)
    path = Path(named) if named else binary.resolve().parents[1] / "etc"
    if not (path / "init.d-posix" / "rcS").is_file():
        pytest.fail(f"{ETC_ENV}: {str(path)!r} is not PX4's etc directory (no "
                    f"init.d-posix/rcS; set it to build/px4_sitl_default/etc)")
    return path


def _airframe(etc: Path) -> str:
    text = os.environ.get(AIRFRAME_ENV, "10040")
    found = list((etc / "init.d-posix" / "airframes").glob(f"{text}_*"))
    if not text.isdigit() or not found:
        pytest.fail(f"{AIRFRAME_ENV} must be the number of an airframe in "
                    f"{etc / 'init.d-posix' / 'airframes'} (10040: sihsim_quadx), got {text!r}")
    return text


def _speed_factor() -> str:
    text = os.environ.get(SPEED_ENV, "1")
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 10:
        pytest.fail(f"{SPEED_ENV} must be a number in (0, 10], got {text!r}")
    return f"{value:g}"


#: PX4 parameters set on each fresh SIH: simulator settings that tell PX4's EKF what SIH's
#: sensors really are (docs/mavlink.md, "PX4"), not vehicle tuning.
#: - EKF2_HGT_REF 0: SIH's simulated GPS altitude has 0.5 m of white noise per sample
#:   (``sensor_gps_sim``) and its barometer 1 Pa (~8 cm); with the default GPS height
#:   reference PX4's height wandered +-0.5 m from SIH's truth.
#: - EKF2_ACC_NOISE 1.0, EKF2_GYR_NOISE 0.1 (their maxima): SIH's IMU noise once armed is
#:   0.5/1.7/1.4 m/s^2 and 0.14/0.07/0.03 rad/s per 250 Hz sample (``sih.cpp``), 3-6x what
#:   EKF2's defaults (0.35, 0.015) assume over its 10 ms step, so it trusted its IMU over
#:   the GPS: its position strayed 0.13-0.15 m RMS from SIH's truth, its velocity 0.19-0.25
#:   m/s RMS; with these, 0.08 m and 0.15 m/s.
#: (SIH's GPS is not delayed: its airframe already sets EKF2_GPS_DELAY 0.)
SIH_PARAMS: tuple[tuple[str, str], ...] = (
    ("EKF2_HGT_REF", "0"), ("EKF2_ACC_NOISE", "1.0"), ("EKF2_GYR_NOISE", "0.1"))


def _sih_param_env() -> dict[str, str]:
    """:data:`SIH_PARAMS` as PX4's start-up reads them (``PX4_PARAM_<name>``, set by its
    ``rcS`` before any module starts), as on a configured vehicle: set with ``px4-param``
    once PX4 ran, EKF2 had already started on GPS height and switched in flight."""
    return {f"PX4_PARAM_{name}": value for name, value in SIH_PARAMS}


def _check_sih_params(binary: Path, instance: int, workdir: Path) -> None:
    """:data:`SIH_PARAMS` read back from instance ``instance`` (``px4-param show``)."""
    client = binary.parent / "px4-param"
    for name, value in SIH_PARAMS:
        done = subprocess.run([str(client), "--instance", str(instance), "show", name],
                              cwd=workdir, capture_output=True, text=True, timeout=30)
        shown = done.stdout + done.stderr
        numbers = [w for line in shown.splitlines() if name in line
                   for w in line.replace(":", " ").split()[1:]]
        if done.returncode != 0 or not any(_same_number(w, value) for w in numbers):
            pytest.fail(f"instance {instance}: {name} is not {value} after PX4's start "
                        f"(PX4_PARAM_{name}): {shown[-300:]!r}")


def _same_number(text: str, value: str) -> bool:
    try:
        return float(text) == float(value)
    except ValueError:
        return False


@pytest.fixture
def px4(tmp_path: Path) -> Iterator[Px4]:
    """A fresh PX4 SIH quadrotor on its own instance; always stopped."""
    binary = Path(os.environ[BINARY_ENV])
    if not os.access(binary, os.X_OK):
        pytest.fail(f"{BINARY_ENV}: {str(binary)!r} is not an executable file")
    etc = _etc(binary)
    airframe = _airframe(etc)
    instance = _free_instance()
    workdir = tmp_path / f"px4-{instance}"
    workdir.mkdir()
    log_path = workdir / "px4.log"
    env = dict(os.environ, PX4_SYS_AUTOSTART=airframe, PX4_SIMULATOR="sihsim",
               PX4_SIM_SPEED_FACTOR=_speed_factor(), **_sih_param_env())
    cmd = [str(binary), "-d", "-i", str(instance), "-w", str(workdir), str(etc)]
    with log_path.open("wb") as log:
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 30.0
        while 14580 + instance not in bound_udp_ports():
            if proc.poll() is not None:
                pytest.fail(f"PX4 exited ({proc.returncode}) before its MAVLink started: "
                            f"{log_path.read_text(errors='replace')[-500:]}")
            if time.monotonic() > deadline:
                pytest.fail(f"PX4 not listening on UDP {14580 + instance} within 30 s "
                            f"({log_path})")
            time.sleep(0.1)
        _check_sih_params(binary, instance, workdir)
        yield Px4(url=f"udpin:127.0.0.1:{14540 + instance}", instance=instance,
                  workdir=workdir, log=log_path)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        _taken.discard(instance)


def _keep(result: SimResult, px4: Px4) -> None:
    """The run's files (metrics.json, log.csv, frames.csv, events.jsonl) in ``px4``'s
    working directory, for the measurements table (docs/mavlink.md)."""
    out = px4.workdir / "run"
    write_outputs(result, out, figure=False)
    print(f"PX4 run: {out}")


def _landed_well(metrics: Mapping[str, object]) -> None:
    """``metrics``: metrics.json's dict, or a run's typed SimMetrics (read as a mapping)."""
    assert metrics["vehicle"] == "external"
    # scored against SIH's own state (HIL_STATE_QUATERNION), not PX4's estimate
    assert metrics["pose_source"] == TRUTH_POSE_SOURCE
    assert metrics["landed_on_platform"] is True
    touchdown = metrics["touchdown_error_m"]
    assert isinstance(touchdown, float) and touchdown < 0.05


def test_px4_land_static_through_the_cli(px4: Px4, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "land-static", "--vehicle", "external",
                     "--connect", px4.url, "--out", str(out), "--no-video",
                     "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "connected: px4" in err and "the vehicle is ready to arm" in err
    print(f"PX4 run: {out}")
    metrics = json.loads((out / "metrics.json").read_text())
    _landed_well(metrics)
    assert metrics["follow_rms_error_m"] is None  # the robot never moved


def test_px4_paper_scenario_follows_the_circle_and_lands(px4: Px4) -> None:
    result = run_external(load_scenario("paper"), px4.url)
    _keep(result, px4)
    _landed_well(result.metrics)
    rms = result.metrics["follow_rms_error_m"]
    assert isinstance(rms, float) and rms < 0.15


def test_px4_follow_circle_at_1_m_s(px4: Px4) -> None:
    result = run_external(load_scenario("follow-circle"), px4.url)
    _keep(result, px4)
    _landed_well(result.metrics)
    rms = result.metrics["follow_rms_error_m"]
    assert isinstance(rms, float) and rms < 0.15


def test_px4_real_land_from_an_airborne_start(px4: Px4) -> None:
    # SIH cannot start in the air: perch arms and takes off to 2 m first, off-centre. SIH
    # has no wind model (no SIM_WIND_*): the scenario's 2 m/s breeze is not flown
    # (wind=False, as --external-wind off; a windy scenario is refused otherwise).
    result = run_external(load_scenario("real-land"), px4.url, wind=False)
    _keep(result, px4)
    _landed_well(result.metrics)


def test_px4_precland_land_static_with_auto_precland(px4: Px4) -> None:
    # --guidance precland: perch sends LANDING_TARGET (MAV_FRAME_LOCAL_NED) from every
    # estimate and, at the Land, switches PX4 to AUTO.PRECLAND, which lands on them.
    result = run_external(load_scenario("land-static"), px4.url, guidance="precland")
    assert result.metrics["guidance"] == "precland"
    targets = result.metrics["landing_targets_sent"]
    assert isinstance(targets, int) and targets > 100
    _keep(result, px4)
    _landed_well(result.metrics)
