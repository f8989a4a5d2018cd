"""``perch fly --fleet FILE`` against perch's ArduCopter-like endpoint: two vehicles told
apart by their system id on two ports and on one link, a vehicle that does not answer, a
vehicle whose link drops while the other flies on, and the fleet file's refusals."""

from __future__ import annotations

import json
import re
import socket
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.flight.fleet_file import FleetFileError, load_fleet_file
from perch.pattern import Pattern, load_pattern
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import MultirotorConfig, T_w_b_from_attitude
from perch.sim.render import Renderer
from perch.sim.robot import Robot, RobotConfig
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World

PATTERNS = Path(__file__).resolve().parents[1] / "perch" / "data" / "patterns"
TAKEOFF = "- {at_s: 0.2, command: {type: takeoff, height_m: 1.0}}\n"


def _world(seed: int = 0) -> World:
    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s)
    return World(cfg, robot, Wind(WindConfig(), cfg.dt_s, np.random.default_rng(seed)),
                 np.random.default_rng(seed + 1))


def _pattern(k: int) -> Pattern:
    return load_pattern(PATTERNS / f"fleet-{k}.yaml")


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """For robots 1 and 2: 25 rendered images of its designed pattern from 2.5 m."""
    out = {}
    world = _world()
    T_w_p = world.robot.T_w_p()
    for k in (1, 2):
        folder = tmp_path_factory.mktemp(f"frames{k}")
        renderer = Renderer(CameraModel.paper_default(), _pattern(k))
        for i in range(25):
            T_w_b = T_w_b_from_attitude(0.3, 0.0, 0.0, (T_w_p[0, 3] + 0.002 * i, T_w_p[1, 3],
                                                        T_w_p[2, 3] + 2.5))
            cv2.imwrite(str(folder / f"frame_{i:03d}.png"), renderer.render_from_body(T_w_b,
                                                                                      T_w_p))
        out[k] = folder
    return out


@pytest.fixture()
def endpoints() -> Iterator[list[MavlinkSimEndpoint]]:
    """Two simulated ArduCopters, system ids 1 and 2, each on its own UDP port."""
    eps = [MavlinkSimEndpoint(_world(k), config=EndpointConfig(system_id=k)) for k in (1, 2)]
    try:
        for ep in eps:
            ep.start(1.0)
        yield eps
    finally:
        for ep in eps:
            ep.close()


class _Relay:
    """One UDP link for several vehicles (as mavlink-router or a radio mesh): what perch
    sends goes to every endpoint, what any endpoint sends goes to perch."""

    def __init__(self, ports: list[int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = int(self.sock.getsockname()[1])
        self.vehicles = [("127.0.0.1", p) for p in ports]
        self.perch: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            if addr in self.vehicles:
                if self.perch is not None:
                    self.sock.sendto(data, self.perch)
            else:
                self.perch = addr
                for vehicle in self.vehicles:
                    self.sock.sendto(data, vehicle)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port(ep: MavlinkSimEndpoint) -> int:
    return int(ep.connect_url.rpartition(":")[2])


def _fleet_file(tmp_path: Path, frames: dict[int, Path], connects: list[str],
                system_ids: list[int | None], extra: str = "") -> Path:
    (tmp_path / "takeoff.yaml").write_text(TAKEOFF)
    # the designed patterns' mission heights (docs/fleet.md): no warning before the flight
    (tmp_path / "mission.yaml").write_text("marker_min_height_m: 0.45\n"
                                           "final_gate_height_m: 0.7\n")
    lines = ["separation_m: 2.0", "vehicles:"]
    for k, (connect, sysid) in enumerate(zip(connects, system_ids, strict=True), start=1):
        lines += [f"  - id: uav-{k}", f"    connect: {connect}",
                  f"    camera: {frames[k]}", "    camera_rate_hz: 10",
                  f"    pattern: fleet-{k}.yaml", f"    robot: robot-{k}",
                  f"    origin_m: [{3.0 * (k - 1)}, 0]", "    mission: mission.yaml",
                  "    commands: takeoff.yaml"]
        if sysid is not None:
            lines.append(f"    system_id: {sysid}")
    path = tmp_path / "fleet.yaml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def _took_off(ep: MavlinkSimEndpoint, home_z: float) -> bool:
    return ep.armed and ep.state().position_w[2] > home_z + 0.3


def test_fleet_flies_two_vehicles_on_two_ports_by_system_id(
        tmp_path: Path, frames: dict[int, Path], endpoints: list[MavlinkSimEndpoint],
        capsys: pytest.CaptureFixture[str]) -> None:
    homes = [ep.state().position_w[2] for ep in endpoints]
    fleet = _fleet_file(tmp_path, frames, [ep.connect_url for ep in endpoints], [1, 2])
    port = _free_port()
    seen: dict[str, Any] = {}

    def ground_station() -> None:  # what the fleet page sees while the fleet flies
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/fleet",
                                            timeout=1.0) as r:
                    data = json.loads(r.read())
                rows = data["plan"].get("vehicles", [])
                robots = data["plan"].get("robots", [])
                if len(rows) == 2 and all("x_m" in row for row in rows) and len(robots) == 2:
                    seen.update(data)
                    return
            except OSError:
                pass
            time.sleep(0.1)

    watcher = threading.Thread(target=ground_station, daemon=True)
    watcher.start()
    rc = cli_main(["fly", "--fleet", str(fleet), "--log", "x.mcap"])
    assert rc == 2 and "--log belong(s) in the fleet file" in capsys.readouterr().err
    rc = cli_main(["fly", "--fleet", str(fleet), "--max-time", "3.5", "--gs-port", str(port),
                   "--overwrite", "--no-log"])
    watcher.join(1.0)
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert re.search(r"fleet ground station: http://127\.0\.0\.1:\d+/#token=\S+", out.out)
    assert out.out.count("command token (printed once)") == 1
    assert [v["id"] for v in seen["vehicles"]] == ["uav-1", "uav-2"]
    plan = {row["id"]: row for row in seen["plan"]["vehicles"]}
    assert plan["uav-2"]["x_m"] == pytest.approx(3.0, abs=0.5)  # its origin_m, 3 m east
    assert plan["uav-1"]["robot"] == "robot-1" and plan["uav-2"]["link_ok"] is True
    # each robot where its UAV's camera sees it: under it (the frames are from 2.5 m above)
    robots = {r["of"]: r for r in seen["plan"]["robots"]}
    for vid in ("uav-1", "uav-2"):
        assert robots[vid]["x_m"] == pytest.approx(plan[vid]["x_m"], abs=0.3)
        assert robots[vid]["y_m"] == pytest.approx(plan[vid]["y_m"], abs=0.3)
    for k, ep in enumerate(endpoints, start=1):
        assert f"perch fly: uav-{k}: camera" in out.out and f"system {k} on" in out.out
        assert _took_off(ep, homes[k - 1]), f"uav-{k} did not take off"
        assert ep.mode == "GUIDED"
    assert "[uav-1]" in out.out and "[uav-2]" in out.out
    assert "fleet: closest approach of two UAVs" in out.out


def test_fleet_flies_two_vehicles_on_one_link_each_its_own(
        tmp_path: Path, frames: dict[int, Path], endpoints: list[MavlinkSimEndpoint],
        capsys: pytest.CaptureFixture[str]) -> None:
    """Both autopilots on one UDP link: each adapter hears and commands only its system."""
    relay = _Relay([_port(ep) for ep in endpoints])
    try:
        homes = [ep.state().position_w[2] for ep in endpoints]
        link = f"udpout:127.0.0.1:{relay.port}"
        # uav-1 is system 2 and uav-2 system 1: the order of the file is not the link's
        fleet = _fleet_file(tmp_path, frames, [link, link], [2, 1])
        (tmp_path / "takeoff.yaml").write_text(TAKEOFF)
        (tmp_path / "stay.yaml").write_text("- {at_s: 30, command: {type: hold}}\n")
        fleet.write_text(fleet.read_text().replace("commands: takeoff.yaml\n    system_id: 1",
                                                   "commands: stay.yaml\n    system_id: 1"))
        rc = cli_main(["fly", "--fleet", str(fleet), "--no-log", "--no-ground-station",
                       "--max-time", "3.5"])
    finally:
        relay.close()
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "system 2 on udpout" in out.out and "system 1 on udpout" in out.out
    # Only system 2 was told to take off: system 1 was never armed nor commanded.
    assert _took_off(endpoints[1], homes[1])
    assert not endpoints[0].armed and endpoints[0].accepted_targets == []


def test_fleet_refuses_a_system_that_does_not_answer_naming_those_heard(
        tmp_path: Path, frames: dict[int, Path], endpoints: list[MavlinkSimEndpoint],
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    fleet = _fleet_file(tmp_path, frames, [endpoints[0].connect_url, endpoints[1].connect_url],
                        [1, 7])
    monkeypatch.chdir(tmp_path)  # the default logs go to flights/ here
    rc = cli_main(["fly", "--fleet", str(fleet), "--no-ground-station",
                   "--connect-timeout", "1"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "vehicles[1] (uav-2)" in err and "no HEARTBEAT" in err
    assert "heard there: system(s) 2" in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.glob("flights/*.mcap")) == []  # uav-1's log, opened, is removed
    assert not endpoints[0].armed


def test_fleet_refuses_per_vehicle_options_and_bad_numbers(
        tmp_path: Path, frames: dict[int, Path], capsys: pytest.CaptureFixture[str]) -> None:
    fleet = _fleet_file(tmp_path, frames, ["udpout:127.0.0.1:9"] * 2, [1, 2])
    assert cli_main(["fly", "--fleet", str(fleet), "--connect", "udpout:127.0.0.1:9"]) == 2
    assert "--connect belong(s) in the fleet file" in capsys.readouterr().err
    assert cli_main(["fly", "--fleet", str(fleet), "--max-time", "-1"]) == 2
    assert "--max-time must be a number > 0" in capsys.readouterr().err
    assert cli_main(["fly", "--camera", "0"]) == 2
    assert "--connect URL and --camera SOURCE are required" in capsys.readouterr().err
    assert cli_main(["fly", "--fleet", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml: cannot read" in capsys.readouterr().err
    bad = _fleet_file(tmp_path, frames, ["bluetooth:x", "udpout:127.0.0.1:9"], [1, 2])
    assert cli_main(["fly", "--fleet", str(bad), "--no-log", "--no-ground-station"]) == 2
    err = capsys.readouterr().err
    assert "vehicles[0] (uav-1).connect 'bluetooth:x': " in err and "not understood" in err


# --------------------------------------------------------------------------- the fleet file


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "fleet.yaml"
    path.write_text(text)
    return path


BASE = """vehicles:
  - {id: uav-1, connect: "udp:0.0.0.0:14550", system_id: 1, camera: "0", pattern: fleet-1.yaml}
  - {id: uav-2, connect: "udp:0.0.0.0:14550", system_id: 2, camera: "1", pattern: fleet-2.yaml}
"""


def test_fleet_file_reads_a_good_one(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text(TAKEOFF)
    fleet = load_fleet_file(_write(tmp_path, BASE.replace(
        'pattern: fleet-2.yaml}', 'pattern: fleet-2.yaml, origin_m: [4, -1.5], '
        'commands: c.yaml, robot: jackal-2}') + "separation_m: 3\n"))
    a, b = fleet.vehicles
    assert (a.id, a.system_id, a.robot, a.origin_xy_m) == ("uav-1", 1, "fleet-1", (0.0, 0.0))
    assert (b.robot, b.origin_xy_m, b.commands) == ("jackal-2", (4.0, -1.5), tmp_path / "c.yaml")
    assert b.pattern.name == "fleet-2.yaml" and b.pattern.is_file()  # perch's shipped one
    assert fleet.separation_m == 3.0 and fleet.landing_radius_m == 3.0


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.replace("system_id: 2, ", ""),
     r"vehicles\[1\] \(uav-2\)\.system_id: missing: 2 vehicles share 'udp:0.0.0.0:14550'"),
    (lambda t: t.replace("system_id: 2", "system_id: 1"),
     r"vehicles\[1\] \(uav-2\)\.system_id: system_id 1 on 'udp:0.0.0.0:14550', as "),
    (lambda t: t.replace("system_id: 2", "system_id: 300"),
     r"vehicles\[1\] \(uav-2\)\.system_id must be an integer 1\.\.255, got 300"),
    (lambda t: t.replace("id: uav-2", "id: uav-1"), r"vehicles\[1\] \(uav-1\)\.id: 'uav-1' is"),
    (lambda t: t.replace("id: uav-2", "id: 'uav 2'"), r"vehicles\[1\]\.id: expected 1-32"),
    (lambda t: t.replace("camera: \"1\", ", ""), r"vehicles\[1\] \(uav-2\): missing \['camera'\]"),
    (lambda t: t.replace("system_id: 2,", "system_id: 2, sysid: 2,"),
     r"vehicles\[1\] \(uav-2\): unknown key\(s\) \['sysid'\]"),
    (lambda t: t.replace("fleet-2.yaml", "nowhere.yaml"),
     r"vehicles\[1\] \(uav-2\)\.pattern: no pattern file 'nowhere.yaml'"),
    (lambda t: t.replace("fleet-2.yaml}", "fleet-2.yaml, origin_m: [1, .nan]}"),
     r"vehicles\[1\] \(uav-2\)\.origin_m\[1\] must be a finite number"),
    (lambda t: t.replace("fleet-2.yaml}", "fleet-2.yaml, robot: fleet-1}"),
     r"vehicles\[1\] \(uav-2\)\.robot: 'fleet-1' is also"),
    (lambda t: t + "spacing: 2\n", r"fleet.yaml: unknown key\(s\) \['spacing'\]"),
    (lambda t: "vehicles: []\n", r"fleet.yaml: vehicles: expected a list of one or more"),
    (lambda t: t + "separation_m: 0\n", r"fleet.yaml: separation_m must be > 0"),
])
def test_fleet_file_errors_name_the_file_and_the_field(tmp_path: Path, edit: object,
                                                       message: str) -> None:
    path = _write(tmp_path, edit(BASE))  # type: ignore[operator]
    with pytest.raises(FleetFileError, match=message) as info:
        load_fleet_file(path)
    assert str(path) in str(info.value)


def test_fleet_refuses_patterns_that_share_ids(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, BASE.replace("fleet-2.yaml", "fleet-1.yaml").replace(
        "pattern: fleet-1.yaml}\n  - {id: uav-2", "pattern: fleet-1.yaml, robot: r1}\n"
        "  - {id: uav-2"))
    assert cli_main(["fly", "--fleet", str(path), "--no-log"]) == 2
    err = capsys.readouterr().err
    assert "vehicles[1] (uav-2).pattern: marker ids [0, 1, 2, 3] are also on uav-1's robot" in err




def test_fleet_holds_a_land_for_the_lower_layer_and_flies_on_when_a_link_drops(
        tmp_path: Path, frames: dict[int, Path], endpoints: list[MavlinkSimEndpoint],
        capsys: pytest.CaptureFixture[str]) -> None:
    """uav-2 lands 0.5 m from uav-1, which is in the air: its Land is held (the lower layer
    lands first). Then uav-1's autopilot goes away: said once, the held Land is given (the
    order no longer waits for a failed UAV), uav-2 flies on; exit status 1."""
    fleet = _fleet_file(tmp_path, frames, [ep.connect_url for ep in endpoints], [1, 2])
    (tmp_path / "land.yaml").write_text(
        TAKEOFF + "- {at_s: 2.8, command: {type: set_mode, mode: autonomous}}\n"
                  "- {at_s: 3.0, command: land}\n")
    fleet.write_text(fleet.read_text().replace("origin_m: [3.0, 0]", "origin_m: [0.5, 0]")
                     .replace("commands: takeoff.yaml\n    system_id: 2",
                              "commands: land.yaml\n    system_id: 2")
                     .replace("camera_rate_hz: 10", "camera_rate_hz: 2.5"))  # 25 frames: 10 s
    home = endpoints[0].state().position_w[2]
    stop = threading.Event()

    def cut_uav_1() -> None:  # once uav-1 is up and uav-2's Land is held: uav-1 is gone
        while not stop.wait(0.05):
            if endpoints[0].state().position_w[2] > home + 0.5:
                if not stop.wait(2.5):
                    endpoints[0].close()
                return

    cutter = threading.Thread(target=cut_uav_1, daemon=True)
    cutter.start()
    try:
        rc = cli_main(["fly", "--fleet", str(fleet), "--no-log", "--no-ground-station",
                       "--max-time", "9"])
    finally:
        stop.set()
        cutter.join(3.0)
    out = capsys.readouterr()
    assert "[uav-2]" in out.out and "Land: accepted (held: lands after uav-1" in out.out, out.out
    assert out.out.count("fleet: uav-1: link lost (no HEARTBEAT from its autopilot)") == 1
    assert "landing order: uav-1 landed or failed: the held Land is given: accepted" in out.out
    assert endpoints[1].armed and endpoints[1].accepted_targets  # uav-2 flew on
    assert rc == 1
    assert "perch fly: uav-1: failed: its link was lost (no HEARTBEAT)" in out.err
