"""``perch campaign --vehicle external --sitl-binary PATH``: each trial on its own SITL
instance (instance = first + worker), a fresh working directory, the same report.

ArduPilot is not needed here: the "binary" is a stand-in script that takes SITL's
command line (``-I k``, ``--speedup``, ``--defaults a.parm,b.parm``) and serves perch's
ArduCopter-like endpoint on TCP 5760 + 10 k until terminated, writing what it was given
to its working directory. The same path on the real arducopter is measured in
docs/evaluation.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

from perch.cli import main as cli_main
from perch.sim.sitl import SitlError, SitlProcess, sitl_port

FAKE_SITL = '''#!{python}
import json, signal, sys, time
from pathlib import Path
import numpy as np
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import Multirotor, MultirotorConfig
args = sys.argv[1:]
k = int(args[args.index("-I") + 1])
speedup = float(args[args.index("--speedup") + 1])
files = args[args.index("--defaults") + 1].split(",")
params = {{}}
for f in files[1:]:
    for line in Path(f).read_text().splitlines():
        name, value = line.split()
        params[name] = float(value)
Path("given.json").write_text(json.dumps({{"instance": k, "defaults": files, "params": params}}))
vehicle = Multirotor(MultirotorConfig.default(), np.random.default_rng(k), yaw_rad=0.3)
ep = MavlinkSimEndpoint(vehicle, f"tcpin:127.0.0.1:{{5760 + 10 * k}}",
                        EndpointConfig(prearm_ready_after_s=1.0, params=params))
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
ep.start(speedup=speedup)
try:
    while True:
        time.sleep(0.2)
finally:
    ep.close()
'''

HOP = {
    "name": "hop", "duration_s": 30,
    "reach": {"xy_m": 0.1, "z_m": 0.1, "yaw_deg": 5, "dwell_s": 0.3},
    "timeline": [
        {"at_s": 0.5, "command": {"type": "takeoff", "height_m": 1.5}},
        {"when": "reached", "command": {"type": "set_mode", "mode": "autonomous"}},
        {"delay_s": 0.3, "command": {"type": "goto", "x_m": 0, "y_m": 0, "z_m": 1.2}},
        {"when": "reached", "command": "land"},
        {"when": "landed"}],
    "end": {"when": "landed", "delay_s": 0.3}}

#: Instances well above the ones people use (0) and the SITL tests' (5-9).
FIRST = 71


@pytest.fixture
def fake_sitl(tmp_path: Path) -> Path:
    binary = tmp_path / "arducopter"
    binary.write_text(FAKE_SITL.format(python=sys.executable))
    binary.chmod(0o755)
    (tmp_path / "copter.parm").write_text("# stand-in\n")
    return binary


def test_campaign_on_sitl_runs_each_trial_on_its_workers_instance(
        fake_sitl: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "hop.yaml"
    scenario.write_text(yaml.safe_dump(HOP))
    out = tmp_path / "camp"
    rc = cli_main(["campaign", "--scenario", str(scenario), "--trials", "2", "--workers",
                   "2", "--vehicle", "external", "--sitl-binary", str(fake_sitl),
                   "--sitl-defaults", str(tmp_path / "copter.parm"), "--speedup", "1.5",
                   "--sitl-instance", str(FIRST), "--guidance", "precland", "--max-wind",
                   "0", "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    report = json.loads((out / "report.json").read_text())
    assert report["trials"] == 2 and report["vehicle"] == "external (ArduCopter SITL)"
    assert report["sitl"]["guidance"] == "precland" and report["sitl"]["speedup"] == 1.5
    trials = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    # No error: among others, the precland check passed, so PLND_* reached it at boot.
    assert all(t["error"] is None for t in trials), trials
    # One instance per worker: two trials, two instances, never shared.
    assert sorted(t["metrics"]["sitl_instance"] for t in trials) == [FIRST, FIRST + 1]
    assert all(t["metrics"]["vehicle"] == "external" for t in trials)
    # (How well they flew is not the point here: on a loaded machine two perch workers
    # fall behind even a stand-in; docs/evaluation.md has the real SITL's figures.)
    assert all(t["metrics"]["guidance"] == "precland" for t in trials)
    assert "trials succeeded" in captured.out


def test_sitl_process_boots_with_params_and_refuses_a_busy_instance(
        fake_sitl: Path, tmp_path: Path) -> None:
    with SitlProcess(fake_sitl, tmp_path / "w1", FIRST + 2,
                     defaults=tmp_path / "copter.parm",
                     params={"PLND_ENABLED": 1, "PLND_TYPE": 1}) as proc:
        assert proc.url == f"tcp:127.0.0.1:{sitl_port(FIRST + 2)}"
        given = json.loads((tmp_path / "w1" / "given.json").read_text())
        assert given["params"] == {"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0}
        assert given["defaults"][1].endswith("perch.parm")
        with pytest.raises(SitlError, match="already in use"):
            SitlProcess(fake_sitl, tmp_path / "w2", FIRST + 2,
                        defaults=tmp_path / "copter.parm").start()
    with pytest.raises(SitlError, match="not an executable file"):
        SitlProcess(tmp_path / "copter.parm", tmp_path / "w3", 1)


@pytest.mark.parametrize(("argv", "message"), [
    (["--vehicle", "external"], "--vehicle external needs --sitl-binary PATH"),
    (["--sitl-binary", "/bin/true"], "--sitl-binary: for --vehicle external"),
    (["--guidance", "precland"], "--guidance: for --vehicle external"),
    (["--vehicle", "external", "--sitl-binary", "/no/such/arducopter"],
     "'/no/such/arducopter' is not an executable file"),
    (["--vehicle", "external", "--sitl-binary", "/bin/true", "--speedup", "0"],
     "--speedup must be in (0, 10]"),
])
def test_campaign_sitl_options_refused_with_one_line(
        argv: list[str], message: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["campaign", "--trials", "1", "--out", str(tmp_path / "c"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_sitl_campaigns_workers_and_their_sitls(
        fake_sitl: Path, tmp_path: Path) -> None:
    # The pool's worker loop catches BaseException: a worker that only raised SystemExit
    # on SIGTERM went on to the next trial (and its SITL with it), and the campaign hung.
    import signal
    import subprocess
    import time

    from perch.sim.sitl import listening_tcp_ports

    scenario = tmp_path / "hop.yaml"
    scenario.write_text(yaml.safe_dump({**HOP, "duration_s": 600}))
    first = FIRST + 4
    ports = {sitl_port(first), sitl_port(first + 1)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "perch", "campaign", "--scenario", str(scenario), "--trials",
         "6", "--workers", "2", "--vehicle", "external", "--sitl-binary", str(fake_sitl),
         "--sitl-defaults", str(tmp_path / "copter.parm"), "--sitl-instance", str(first),
         "--max-wind", "0", "--out", str(tmp_path / "camp"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90.0
        while not ports <= listening_tcp_ports():  # both workers' SITLs are up
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=40.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM" in err
    time.sleep(0.5)
    assert not ports & listening_tcp_ports()  # no SITL left behind
