"""Opening a MAVLink link: connection strings, and every way opening one can fail.

:func:`parse_connection` turns the strings users know (``/dev/ttyACM0:921600``,
``udp:0.0.0.0:14550``, ``tcp:127.0.0.1:5760``, ...) into pymavlink's device and baud;
:func:`open_link` opens it through pymavlink and turns every failure into an
:class:`~perch.autopilot.base.AutopilotError` that names the string and says why:
a serial port that does not exist or is not a serial port, a Windows ``COMn`` name
on another system, a TCP peer that refuses, an address that cannot be bound, and a
UDP port another program already listens on (:class:`PortInUse`).

Why the port check: pymavlink binds ``udpin:`` with ``SO_REUSEADDR``, so a second
program listening on the same port succeeds and silently takes (part of) the
vehicle's datagrams. :func:`check_udp_port_free` binds the port once *without*
``SO_REUSEADDR`` first (Linux refuses that bind with ``EADDRINUSE`` while any
other socket holds the port) and, best effort, names the process holding it (from
``/proc/net/udp``'s socket inode and ``/proc/<pid>/fd``).
"""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from perch.autopilot.base import AutopilotError

__all__ = [
    "BadConnectionString",
    "ConnectionFailed",
    "ConnectionSpec",
    "PortInUse",
    "check_udp_port_free",
    "open_link",
    "parse_connection",
    "udp_port_owner",
]

_LISTEN_PREFIXES = ("udp:", "udpin:")
_PREFIXES = ("udp:", "udpin:", "udpout:", "tcp:", "tcpin:")


class BadConnectionString(AutopilotError, ValueError):
    """A connection string perch cannot understand (also a ``ValueError``)."""


class ConnectionFailed(AutopilotError):
    """The link named by a valid connection string could not be opened."""


class PortInUse(ConnectionFailed):
    """Another socket (another perch, a ground station) already listens on the UDP port.

    port : the UDP port. owner : the process holding it, as far as it can be told, or "".
    """

    def __init__(self, message: str, port: int, owner: str = "") -> None:
        super().__init__(message)
        self.port = port
        self.owner = owner


@dataclass(frozen=True)
class ConnectionSpec:
    """A pymavlink device string and, for serial ports, the baud rate."""

    device: str
    baud: int | None = None


def _check_host(url: str, host: str) -> None:
    """A dotted-number host must be a valid IPv4 address (``256.1.1.1`` is not)."""
    parts = host.split(".")
    if len(parts) == 4 and all(p.isdigit() for p in parts):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise BadConnectionString(f"connection string {url!r}: {host!r} is not a valid "
                                      f"IPv4 address (each number 0..255)") from None


def parse_connection(url: str) -> ConnectionSpec:
    """Split a user's connection string into pymavlink's device and baud.

    ``/dev/ttyACM0:921600`` or ``COM3:57600`` -> serial at that baud (pymavlink alone
    would take ``host:port`` for UDP); ``/dev/ttyUSB0`` -> serial at 115200; ``udp:``,
    ``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:`` strings pass through (``udp:`` listens,
    as ``udpin:``). Raises :class:`BadConnectionString` (a ``ValueError``) naming the
    string otherwise, and for a dotted host that is not an IPv4 address.
    """
    if not isinstance(url, str) or not url.strip():
        raise BadConnectionString(f"connection string must be non-empty, got {url!r}")
    url = url.strip()
    for prefix in _PREFIXES:
        if url.startswith(prefix):
            host, sep, port = url[len(prefix):].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
                raise BadConnectionString(f"connection string {url!r}: expected "
                                          f"{prefix}HOST:PORT")
            _check_host(url, host)
            return ConnectionSpec(device=url)
    serial_like = url.startswith("/dev/") or url.upper().startswith("COM")
    if serial_like:
        device, sep, baud = url.rpartition(":")
        if sep and device:
            if not baud.isdigit() or int(baud) <= 0:
                raise BadConnectionString(f"connection string {url!r}: baud {baud!r} is not "
                                          f"a number")
            return ConnectionSpec(device=device, baud=int(baud))
        return ConnectionSpec(device=url, baud=115200)
    raise BadConnectionString(f"connection string {url!r} not understood; use "
                              f"/dev/ttyACM0:921600, udp:0.0.0.0:14550, udpout:HOST:PORT or "
                              f"tcp:127.0.0.1:5760")


def udp_port_owner(port: int, proc: Path = Path("/proc")) -> str:
    """Best effort: ``"pid 1234 (perch fly ...)"`` for the process holding UDP ``port``
    (IPv4 or IPv6), from ``/proc/net/udp*`` and ``/proc/<pid>/fd``; "" when it cannot be
    told (not Linux, another user's process, gone meanwhile)."""
    inodes: set[str] = set()
    for table in ("udp", "udp6"):
        try:
            lines = (proc / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and int(fields[1].rpartition(":")[2], 16) == port:
                inodes.add(fields[9])
    inodes.discard("0")
    if not inodes:
        return ""
    wanted = {f"socket:[{inode}]" for inode in inodes}
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit():
            continue
        try:
            fds = list((pid_dir / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target in wanted:
                try:
                    cmd = (pid_dir / "cmdline").read_bytes().replace(b"\0", b" ").decode(
                        errors="replace").strip()
                except OSError:
                    cmd = ""
                return f"pid {pid_dir.name}" + (f" ({cmd[:120]})" if cmd else "")
    return ""


def check_udp_port_free(url: str, host: str, port: int) -> None:
    """Raise :class:`PortInUse` if another socket holds UDP ``host:port`` (port 0: a
    free port is chosen, nothing to check). Binds once without ``SO_REUSEADDR``."""
    if port == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, port))
    except OSError as exc:
        if exc.errno != errno.EADDRINUSE:
            raise ConnectionFailed(f"{url}: cannot listen on {host}:{port}: "
                                   f"{exc.strerror or exc}") from None
        owner = udp_port_owner(port)
        who = f" by {owner}" if owner else " by another program"
        raise PortInUse(f"{url}: UDP port {port} is already in use{who}: a second listener "
                        f"would silently take the vehicle's messages (stop the other "
                        f"program, or use another port)", port, owner) from None
    finally:
        probe.close()


def _check_serial(url: str, device: str) -> None:
    if device.upper().startswith("COM") and os.name != "nt":
        raise ConnectionFailed(f"{url}: {device} is a Windows serial port name; on this "
                               f"system serial ports are /dev/ttyACM0, /dev/ttyUSB0, ...")
    if os.name != "nt" and not os.path.exists(device):
        raise ConnectionFailed(f"{url}: serial port {device} does not exist (is the "
                               f"autopilot plugged in? ls /dev/ttyACM* /dev/ttyUSB*)")


def open_link(url: str, spec: ConnectionSpec, source_system: int, source_component: int,
              connect_timeout_s: float) -> Any:
    """Open the pymavlink connection for ``spec`` (from :func:`parse_connection` of
    ``url``); every failure is a :class:`ConnectionFailed` naming ``url`` and why.

    TCP: pymavlink tries once a second; it is given about ``connect_timeout_s`` of tries.
    """
    from pymavlink import mavutil

    device = spec.device
    kwargs: dict[str, Any] = {}
    if device.startswith(_LISTEN_PREFIXES):
        host, _, port = device.partition(":")[2].rpartition(":")
        check_udp_port_free(url, host, int(port))
    elif device.startswith("tcp:"):
        kwargs["retries"] = max(1, min(30, round(connect_timeout_s)))
    elif spec.baud is not None:
        _check_serial(url, device)
    try:
        return mavutil.mavlink_connection(
            device, baud=spec.baud if spec.baud is not None else 115200,
            source_system=source_system, source_component=source_component,
            autoreconnect=False, **kwargs)
    except ConnectionRefusedError:
        raise ConnectionFailed(f"{url}: connection refused (nothing listens there: is the "
                               f"autopilot or SITL running?)") from None
    except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
        what = "serial port" if spec.baud is not None else "link"
        raise ConnectionFailed(f"{url}: cannot open the {what}: {exc}") from None
