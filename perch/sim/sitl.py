"""Start and stop the user's own ArduCopter SITL binary (``arducopter``) for one run.

perch never builds or ships ArduPilot: the user names their binary (``--sitl-binary``,
``PERCH_SITL_BINARY``) and its defaults file (ArduPilot's
``Tools/autotest/default_params/copter.parm``, found beside the binary's tree when not
given). :class:`SitlProcess` runs it as ``sim_vehicle.py`` would for a bare copter::

    arducopter --model + --speedup S --defaults copter.parm[,perch.parm] -I k --home H

in its own working directory (a fresh ``eeprom.bin``: no parameter of an earlier run
survives), MAVLink on TCP ``5760 + 10 k``, and always stops it. ``params`` go into a
second defaults file (``perch.parm``), so they hold from boot: what ``PLND_ENABLED`` and
``PLND_TYPE`` need (ArduPilot reads them once, at boot).
"""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

from perch.errors import PerchError

__all__ = ["DEFAULT_HOME", "SitlError", "SitlProcess", "bound_udp_ports",
           "default_defaults_file", "listening_tcp_ports", "sitl_port"]

#: ArduPilot's usual SITL home (CMAC, Canberra): lat, lon, altitude (m), heading (deg).
DEFAULT_HOME = "-35.363261,149.165230,584,0"


class SitlError(PerchError, RuntimeError):
    """SITL cannot be started (no binary, no defaults file, an instance in use, it exited)."""


def sitl_port(instance: int) -> int:
    """SITL's first MAVLink TCP port for instance ``-I k``: 5760 + 10 k."""
    return 5760 + 10 * instance


def _proc_net_ports(names: tuple[str, ...], listening_only: bool) -> set[int]:
    """Local ports in Linux's ``/proc/net`` tables ``names`` (empty elsewhere); only
    those in LISTEN state (``0A``) when ``listening_only``."""
    ports: set[int] = set()
    for name in names:
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and (not listening_only or fields[3] == "0A"):
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def listening_tcp_ports() -> set[int]:
    """Local TCP ports in LISTEN state (Linux ``/proc/net/tcp{,6}``; empty elsewhere)."""
    return _proc_net_ports(("/proc/net/tcp", "/proc/net/tcp6"), listening_only=True)


def bound_udp_ports() -> set[int]:
    """Local UDP ports bound by anyone (Linux ``/proc/net/udp{,6}``; empty elsewhere):
    PX4 SIH instance i listens on UDP 14580 + i."""
    return _proc_net_ports(("/proc/net/udp", "/proc/net/udp6"), listening_only=False)


def default_defaults_file(binary: Path) -> Path:
    """``copter.parm`` in the binary's own tree (``ardupilot/build/sitl/bin/arducopter``)."""
    parents = binary.resolve().parents
    root = parents[3] if len(parents) > 3 else parents[-1]
    return root / "Tools/autotest/default_params/copter.parm"


class SitlProcess:
    """One running ArduCopter SITL (a context manager).

    binary : the ``arducopter`` executable.
    workdir : its working directory (created; eeprom.bin, logs, ``arducopter.log``).
    instance : ``-I k`` (MAVLink on TCP 5760 + 10 k); refused if that port is in use.
    defaults : ArduPilot's copter.parm (None: :func:`default_defaults_file`).
    speedup : SITL's ``--speedup`` (> 0; 1 = real time, the reliable choice on a
        loaded machine: ``GUID_TIMEOUT`` is in vehicle time).
    params : parameter values from boot (a second defaults file).
    listen_timeout_s : wall seconds to wait for its TCP port.
    """

    def __init__(self, binary: str | Path, workdir: str | Path, instance: int, *,
                 defaults: str | Path | None = None, speedup: float = 1.0,
                 params: Mapping[str, float] | None = None, home: str = DEFAULT_HOME,
                 listen_timeout_s: float = 30.0) -> None:
        self.binary = Path(binary)
        if not (self.binary.is_file() and self.binary.stat().st_mode & 0o111):
            raise SitlError(f"SITL binary {str(self.binary)!r} is not an executable file")
        self.defaults = (Path(defaults) if defaults is not None
                         else default_defaults_file(self.binary))
        if not self.defaults.is_file():
            raise SitlError(f"SITL defaults file {str(self.defaults)!r} not found (ArduPilot's "
                            f"Tools/autotest/default_params/copter.parm)")
        if not (isinstance(instance, int) and 0 <= instance <= 99):
            raise SitlError(f"SITL instance must be 0 to 99, got {instance!r}")
        if not (math.isfinite(speedup) and speedup > 0):
            raise SitlError(f"SITL speedup must be > 0, got {speedup!r}")
        self.workdir = Path(workdir)
        self.instance = instance
        self.speedup = float(speedup)
        self.params = dict(params or {})
        for name, value in self.params.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise SitlError(f"SITL parameter {name} must be a finite number, got {value!r}")
        self.home = home
        self.listen_timeout_s = listen_timeout_s
        self.port = sitl_port(instance)
        self.url = f"tcp:127.0.0.1:{self.port}"
        self.log_path = self.workdir / "arducopter.log"
        self._proc: subprocess.Popen[bytes] | None = None

    def command(self) -> list[str]:
        """The command line it runs."""
        defaults = str(self.defaults)
        if self.params:
            defaults += f",{self.workdir / 'perch.parm'}"
        return [str(self.binary), "--model", "+", "--speedup", f"{self.speedup:g}",
                "--defaults", defaults, "-I", str(self.instance), "--home", self.home]

    def start(self) -> None:
        """Start it and wait for its MAVLink port; :class:`SitlError` if it cannot."""
        if self.port in listening_tcp_ports():
            raise SitlError(f"TCP {self.port} (SITL instance {self.instance}) is already in "
                            f"use: another SITL runs there")
        self.workdir.mkdir(parents=True, exist_ok=True)
        if self.params:
            (self.workdir / "perch.parm").write_text(
                "".join(f"{k} {v:g}\n" for k, v in self.params.items()))
        with self.log_path.open("wb") as log:
            self._proc = subprocess.Popen(self.command(), cwd=self.workdir, stdout=log,
                                          stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True)
        deadline = time.monotonic() + self.listen_timeout_s
        while self.port not in listening_tcp_ports():
            if self._proc.poll() is not None:
                tail = self.log_path.read_text(errors="replace")[-300:]
                self.stop()
                raise SitlError(f"SITL exited ({self._returncode}) before listening on TCP "
                                f"{self.port}: {tail}")
            if time.monotonic() > deadline:
                self.stop()
                raise SitlError(f"SITL not listening on TCP {self.port} within "
                                f"{self.listen_timeout_s:g} s ({self.log_path})")
            time.sleep(0.1)

    _returncode: int | None = None

    def stop(self) -> None:
        """Terminate it (then kill after 10 s). Idempotent."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self._returncode = proc.returncode

    def __enter__(self) -> SitlProcess:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
