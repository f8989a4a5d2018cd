"""``perch fly --fleet`` against two ArduPilot ArduCopter SITL instances, not perch's
endpoint: each on its own instance (``-I k``, MAVLink on TCP 5760 + 10 k) with its own
system id (``MAV_SYSID``, before ArduPilot 4.7 ``SYSID_THISMAV``, = k + 1, from boot),
both taking off from one fleet file and holding, seen on the fleet ground station's
snapshot (``/api/fleet``).

Skipped (one reason) without ``PERCH_SITL_BINARY`` (as ``tests/test_sitl.py``:
``PERCH_SITL_DEFAULTS`` for the defaults file). Slow: SITL needs about 42 s of vehicle
time before it arms in GUIDED.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import pytest

from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.pattern import load_pattern
from perch.sim.multirotor import T_w_b_from_attitude
from perch.sim.render import Renderer
from perch.sim.sitl import (
    SitlError,
    SitlProcess,
    default_defaults_file,
    listening_tcp_ports,
    sitl_port,
)

BINARY_ENV = "PERCH_SITL_BINARY"
DEFAULTS_ENV = "PERCH_SITL_DEFAULTS"
SKIP_REASON = f"fleet SITL test skipped: set {BINARY_ENV}=/path/to/arducopter (docs/mavlink.md)"
PATTERNS = Path(__file__).resolve().parents[1] / "perch" / "data" / "patterns"
#: Instances asked for (-I 1 and -I 2, system ids 2 and 3); busy ones are replaced by free
#: ones from FALLBACK (test_sitl.py uses 5-9).
WANTED = (1, 2)
FALLBACK = range(11, 30)

if not os.environ.get(BINARY_ENV):
    pytest.skip(SKIP_REASON, allow_module_level=True)

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


def _instances() -> list[int]:
    busy = listening_tcp_ports()

    def free(k: int) -> bool:
        return not any(sitl_port(k) + i in busy for i in range(4))

    chosen = [k for k in WANTED if free(k)]
    chosen += [k for k in FALLBACK if free(k) and k not in chosen][:2 - len(chosen)]
    if len(chosen) < 2:
        pytest.fail(f"no two free SITL instances among {WANTED} and {FALLBACK}")
    return chosen


@pytest.fixture
def sitls(tmp_path: Path) -> Iterator[list[SitlProcess]]:
    binary = Path(os.environ[BINARY_ENV])
    named = os.environ.get(DEFAULTS_ENV)
    defaults = Path(named) if named else default_defaults_file(binary)
    # The system id from boot: MAV_SYSID (ArduPilot 4.7 on) or SYSID_THISMAV (before);
    # a defaults file's unknown name is ignored.
    procs = [SitlProcess(binary, tmp_path / f"sitl-{k}", k, defaults=defaults,
                         params={"MAV_SYSID": float(k + 1), "SYSID_THISMAV": float(k + 1)})
             for k in _instances()]
    try:
        for proc in procs:
            try:
                proc.start()
            except SitlError as exc:
                pytest.fail(str(exc))
        yield procs
    finally:
        for proc in procs:
            proc.stop()


def _frames(folder: Path, pattern_file: str, n: int) -> Path:
    folder.mkdir()
    renderer = Renderer(CameraModel.paper_default(), load_pattern(PATTERNS / pattern_file))
    T_w_p = T_w_b_from_attitude(0.0, 0.0, 0.0, (0.0, 0.0, 0.3))
    for i in range(n):
        T_w_b = T_w_b_from_attitude(0.3, 0.0, 0.0, (0.001 * i, 0.0, 2.3))
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), renderer.render_from_body(T_w_b, T_w_p))
    return folder


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_sitl_instances_take_off_and_hold_from_one_fleet_file(
        tmp_path: Path, sitls: list[SitlProcess], capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "takeoff.yaml").write_text(
        "- {at_s: 1, command: {type: takeoff, height_m: 2.0}}\n")
    lines = ["vehicles:"]
    for k, proc in enumerate(sitls, start=1):
        frames = _frames(tmp_path / f"frames{k}", f"fleet-{k}.yaml", 45)
        lines += [f"  - id: uav-{k}", f"    connect: {proc.url}",
                  f"    system_id: {proc.instance + 1}", f"    camera: {frames}",
                  "    camera_rate_hz: 0.5", f"    pattern: fleet-{k}.yaml",
                  f"    origin_m: [{10.0 * (k - 1)}, 0]", "    commands: takeoff.yaml"]
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("\n".join(lines) + "\n")
    port = _free_port()
    samples: list[dict[str, Any]] = []
    done = threading.Event()

    def watch() -> None:
        while not done.wait(0.5):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/fleet",
                                            timeout=1.0) as r:
                    samples.append(json.loads(r.read())["plan"])
            except OSError:
                pass

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        rc = cli_main(["fly", "--fleet", str(fleet), "--no-log", "--gs-port", str(port),
                       "--max-time", "85", "--connect-timeout", "30"])
    finally:
        done.set()
        watcher.join(2.0)
    out = capsys.readouterr()
    assert rc == 0, out.err
    for k, proc in enumerate(sitls, start=1):
        assert f"uav-{k}: camera" in out.out
        assert f"ardupilot system {proc.instance + 1} on {proc.url}" in out.out
    # Both climbed to 2 m and held there for the last 10 s of the flight.
    late = [s for s in samples if s.get("vehicles")][-20:]
    assert len(late) >= 10, samples[-3:]
    for k in (0, 1):
        heights = [s["vehicles"][k].get("z_m") for s in late]
        assert all(h is not None and 1.7 < h < 2.4 for h in heights), (k, heights)
        assert all(s["vehicles"][k]["in_air"] for s in late)
    assert all(s["separation"]["close_now"] == [] for s in late)
