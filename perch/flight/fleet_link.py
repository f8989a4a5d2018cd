"""One MAVLink link carrying several vehicles, told apart by their system id.

A telemetry radio mesh, a ``mavlink-router`` or several SITL instances behind one UDP
port put the messages of several autopilots on one link. pymavlink gives one
connection per link, and :class:`~perch.autopilot.mavlink.MavlinkAutopilot` locks onto
the first autopilot HEARTBEAT it hears: two adapters on one link would both fly the
same vehicle. :class:`SharedLink` owns the link's one pymavlink connection and a
receive thread that hands every message to the :class:`SystemLink` of its source
system id (:meth:`SharedLink.system`); each adapter is opened on its own
``SystemLink`` (``MavlinkAutopilot(url, config, link=shared.system(2))``), so it only
ever hears its own vehicle, and everything it sends goes out on the one connection
(one sequence, under one lock). Messages of a system nobody asked for are counted
(:attr:`SharedLink.heard`: system id -> messages), which names the systems present
when an expected one is silent.

A link lost (TCP closed by the peer, a receive error) is reported to every system's
``handle_eof`` (the adapter's "link lost" then follows); the others' links are not
touched. The connection closes when the last system is closed.
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from typing import Any

from perch.autopilot.link import open_link, parse_connection

__all__ = ["SharedLink", "SystemLink"]

_log = logging.getLogger(__name__)

#: Messages kept per system while its adapter is not reading (the oldest are dropped).
_QUEUE_MAX = 5000


class _LockedMav:
    """The connection's ``mav`` (pymavlink ``MAVLink``) for one system: encoding as is,
    every ``send`` / ``*_send`` under the link's send lock (one sequence, no interleaving)."""

    def __init__(self, mav: Any, lock: threading.Lock) -> None:
        self._mav = mav
        self._lock = lock

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._mav, name)
        if callable(attr) and (name == "send" or name.endswith("_send")):
            def locked(*args: Any, **kwargs: Any) -> Any:
                with self._lock:
                    return attr(*args, **kwargs)
            return locked
        return attr


class SystemLink:
    """One system's share of a :class:`SharedLink`: what an adapter needs of a pymavlink
    connection (``select``, ``recv_msg``, ``mav``, ``close``, ``handle_eof``)."""

    def __init__(self, shared: SharedLink, system_id: int) -> None:
        self.shared = shared
        self.system_id = system_id
        self.mav = _LockedMav(shared.conn.mav, shared.send_lock)
        #: Called when the link is lost (the adapter sets it, as on a TCP connection).
        self.handle_eof: Callable[[], None] | None = None
        self.handle_disconnect: Callable[[], None] | None = None
        self._queue: collections.deque[Any] = collections.deque(maxlen=_QUEUE_MAX)
        self._ready = threading.Condition()
        self.closed = False

    def put(self, msg: Any) -> None:
        with self._ready:
            self._queue.append(msg)
            self._ready.notify_all()

    def select(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a message; True if one is waiting."""
        with self._ready:
            if not self._queue and not self.closed:
                self._ready.wait(timeout)
            return bool(self._queue)

    def recv_msg(self) -> Any:
        """The next message of this system, or None."""
        with self._ready:
            return self._queue.popleft() if self._queue else None

    def lost(self) -> None:
        for callback in (self.handle_eof, self.handle_disconnect):
            if callback is not None:
                try:
                    callback()
                except Exception:  # an adapter's callback must not stop the others'
                    _log.exception("system %d: link-lost callback failed", self.system_id)
                return

    def close(self) -> None:
        """Detach from the link (it closes once every system is closed). Idempotent."""
        with self._ready:
            if self.closed:
                return
            self.closed = True
            self._ready.notify_all()
        self.shared.release(self)


class SharedLink:
    """A link opened once (``url``, as ``perch fly --connect``) for several systems.

    source_system, source_component : perch's own MAVLink ids on the link.
    connect_timeout_s : TCP: how long to keep trying to connect.

    Raises what :func:`~perch.autopilot.link.open_link` raises (an
    :class:`~perch.autopilot.base.AutopilotError` naming ``url``).
    """

    def __init__(self, url: str, source_system: int = 255, source_component: int = 191,
                 connect_timeout_s: float = 10.0) -> None:
        self.url = url
        self.conn: Any = open_link(url, parse_connection(url), source_system,
                                   source_component, connect_timeout_s)
        self.send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._systems: dict[int, SystemLink] = {}
        #: Messages received from systems no :class:`SystemLink` was asked for (id -> n).
        self.heard: collections.Counter[int] = collections.Counter()
        #: Messages received per system id (every system, asked for or not).
        self.received: collections.Counter[int] = collections.Counter()
        self._stop = threading.Event()
        self._eof = False
        #: Why the link was lost ("" while it is up).
        self.lost_because = ""
        if hasattr(self.conn, "handle_eof"):
            self.conn.handle_eof = self._on_eof
            self.conn.handle_disconnect = self._on_eof
        self._thread = threading.Thread(target=self._run, name="perch-mavlink-shared-rx",
                                        daemon=True)
        self._thread.start()

    def system(self, system_id: int) -> SystemLink:
        """The share of system ``system_id`` (1..255), once per system."""
        if isinstance(system_id, bool) or not isinstance(system_id, int) \
                or not 1 <= system_id <= 255:
            raise ValueError(f"{self.url}: a MAVLink system id is a whole number 1..255, "
                             f"got {system_id!r}")
        with self._lock:
            if system_id in self._systems:
                raise ValueError(f"{self.url}: system {system_id} is already taken on this "
                                 f"link")
            link = SystemLink(self, system_id)
            self._systems[system_id] = link
            return link

    def others_heard(self, system_id: int) -> list[int]:
        """The systems heard on the link other than ``system_id`` (sorted)."""
        with self._lock:
            return sorted(s for s in self.received if s != system_id)

    def release(self, link: SystemLink) -> None:
        with self._lock:
            self._systems.pop(link.system_id, None)
            last = not self._systems
        if last:
            self.close()

    def close(self) -> None:
        """Stop receiving and close the connection. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
        with self.send_lock:
            try:
                self.conn.close()
            except OSError:
                pass

    def _on_eof(self) -> None:
        self._eof = True

    def _lost(self, why: str) -> None:
        if self.lost_because:
            return
        self.lost_because = why
        _log.warning("%s: %s", self.url, why)
        with self._lock:
            systems = list(self._systems.values())
        for link in systems:
            link.lost()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._eof:
                self._lost("the peer closed the link")
                self._stop.wait(0.05)
                continue
            try:
                self.conn.select(0.02)
                for _ in range(500):
                    msg = self.conn.recv_msg()
                    if msg is None:
                        break
                    self._route(msg)
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                _log.debug("%s: receive failed: %s", self.url, exc)
                self._stop.wait(0.02)

    def _route(self, msg: Any) -> None:
        try:
            system_id = int(msg.get_srcSystem())
        except Exception:  # BAD_DATA and the like carry no usable header
            return
        with self._lock:
            self.received[system_id] += 1
            link = self._systems.get(system_id)
            if link is None:
                self.heard[system_id] += 1
                return
        link.put(msg)
