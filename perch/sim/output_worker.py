"""The run's camera video and flight log, written by a worker process beside the run.

Annotating and encoding the camera video (x264) and writing the flight log (JPEG,
JSON, zstd) cost the paper run about 8 CPU s; done in the simulation's process they
lengthen it by about that (``docs/simulator.md``, "Where the time goes").
:class:`OutputWorker` starts one process (a new Python running :func:`serve_main`, so
that no script of the caller's is imported again) that owns
the real :class:`~perch.sim.outputs.CameraVideo` and
:class:`~perch.logs.FlightLogWriter`; the run talks to it through two stand-ins with
their interfaces, :class:`RemoteCameraVideo` (the runner's ``on_frame``) and
:class:`RemoteFlightLogWriter` (the writer of a
:class:`~perch.flight.record.FlightRecorder`), which send every call, in order, through
a pipe. The worker makes the same calls in the same order, so the files are those the
run would write itself (byte for byte: ``tests/test_output_worker.py``).

- **Only what is kept crosses**: the video's every ``every``-th frame and the log's
  images that its rate keeps (:class:`perch.logs.mcap_log.FrameGate`, decided here).
- **Order and back-pressure**: calls are gathered in batches (sent at every image and
  every :data:`BATCH_CALLS` calls) that a sender thread pickles into the pipe, so that
  the run does not wait for the worker; at most :data:`MAX_BATCHES` batches wait (then
  the run waits: nothing is dropped).
- **Errors**: a write that fails in the worker (a full disk, an encoder error, the
  worker killed) comes back as the error the object itself would raise
  (:class:`~perch.sim.video.VideoError`, :class:`~perch.logs.FlightLogError`, naming
  the file and the reason), at the stand-in's next call or at its close; nothing more
  is written to that file, and ``perch sim`` says so and exits with 2.
- **Several runs' files**: one worker writes the files of several vehicles (a fleet),
  each opened with its ``key`` (:meth:`OutputWorker.camera_video` ``key="uav-1"``...);
  the stand-ins may be called from several threads (one vehicle's calls from one thread
  at a time: each file's calls stay in order).
- **Ctrl-C and SIGTERM**: the worker ignores SIGINT and SIGTERM (a Ctrl-C, or a
  SIGTERM to the process group, reaches it too): the run decides, finishes both files
  as before (its last event, the video's end) and the worker writes everything it was
  sent. If the run's process dies without
  closing, the worker sees the pipe's end and finishes both files.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import replace
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from perch.camera import CameraModel
from perch.errors import PerchError
from perch.logs.mcap_log import (
    JPEG_QUALITY_DEFAULT,
    FlightLogError,
    FrameGate,
    check_writer_options,
    open_log_file,
)
from perch.pattern import Pattern

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from perch.sim.results import FrameRecord

__all__ = ["BATCH_CALLS", "MAX_BATCHES", "OutputWorker", "OutputWorkerError",
           "RemoteCameraVideo", "RemoteFigure", "RemoteFlightLogWriter", "serve_main"]

#: Calls gathered before a batch is sent (a batch with an image is sent at once).
BATCH_CALLS = 256
#: Batches that may wait for the worker before the run waits for it.
MAX_BATCHES = 64
#: The pipe's buffer (bytes; Linux lets an unprivileged process ask up to 1 MiB).
PIPE_BYTES = 1 << 20
#: How often a wait for the worker checks that it still runs (s).
POLL_S = 0.2

_LOG, _VIDEO, _FIGURE = "log", "video", "figure"


class OutputWorkerError(PerchError, RuntimeError):
    """The output worker cannot be started or stopped."""


# ------------------------------------------------------------------------ the worker side


def serve_main(inbox_fd: int, outbox_fd: int) -> None:
    """The worker process's entry point: serve the calls read from the pipe ``inbox_fd``,
    report on ``outbox_fd`` (:class:`OutputWorker` starts it)."""
    # the run decides (module docstring): a Ctrl-C, or a SIGTERM sent to the whole process
    # group (GNU timeout, systemd's stop), reaches the worker too
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _serve(Connection(inbox_fd, writable=False), Connection(outbox_fd, readable=False))


def _serve(inbox: Connection, outbox: Connection) -> None:
    """The worker process: make the calls of each batch in order; report every error and
    every close's result on ``outbox``; at the end of ``inbox`` (or a ``stop``) finish
    whatever is still open."""
    from perch.logs import FlightLogWriter
    from perch.sim.outputs import CameraVideo

    makers: dict[str, Callable[..., Any]] = {_LOG: FlightLogWriter, _VIDEO: CameraVideo,
                                             _FIGURE: _FigureFile}  # by kind (_kind)
    objects: dict[str, Any] = {}
    failed: set[str] = set()

    def report(kind: str, name: str, value: Any) -> None:
        try:
            outbox.send((kind, name, value))
        except OSError:  # the run's process is gone: the files are still finished
            pass

    def close(name: str, args: tuple[Any, ...]) -> None:
        obj = objects.pop(name, None)
        if obj is None:
            if name not in failed:
                report("closed", name, None)
            return
        try:
            value = obj.close(*args)
        except Exception as exc:  # reported to the run, whatever it is
            report("error", name, _reason(exc))
            return
        report("closed", name, None if name in failed else value)

    while True:
        try:
            batch = inbox.recv()
        except (EOFError, OSError):  # the run's process is gone: finish the files
            batch = [(name, "close", ()) for name in list(objects)]
            batch.append(("", "stop", ()))
        for name, method, args in batch:
            if method == "stop":
                for left in list(objects):
                    close(left, ())
                report("stopped", "", None)
                return
            if method == "close":
                close(name, args)
                continue
            if name in failed:
                continue
            try:
                if method == "open":
                    objects[name] = makers[_kind(name)](*args[0], **args[1])
                else:
                    getattr(objects[name], method)(*args)
            except Exception as exc:  # reported to the run, whatever it is
                failed.add(name)
                report("error", name, _reason(exc))
                if _kind(name) == _VIDEO:  # a video that failed is not finished (as in process:
                    objects.pop(name, None)  # VideoWriter closed it when it failed)


class _FigureFile:
    """The worker's side of :class:`RemoteFigure`: matplotlib imported at once (while the
    run goes), the figure drawn at :meth:`close`."""

    def __init__(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # imported now (while the run goes), used by plot_figure

        self.path = path

    def close(self, result: Any = None) -> Path | None:
        if result is None:  # the run ended without a result (interrupted, failed)
            return None
        from perch.sim.outputs import plot_figure

        plot_figure(result, self.path)
        return self.path


def _file_name(kind: str, key: str | None) -> str:
    """The name of a file in the worker's protocol: its kind, and its vehicle's key."""
    if key is None:
        return kind
    if not isinstance(key, str) or not key or ":" in key:
        raise ValueError(f"an output key must be a non-empty name without ':', got {key!r}")
    return f"{kind}:{key}"


def _kind(name: str) -> str:
    return name.split(":", 1)[0]


def _reason(exc: BaseException) -> str:
    """The message of a perch error (it names the file), else the exception's type too."""
    text = str(exc)
    return text if isinstance(exc, PerchError) and text else f"{type(exc).__name__}: {text}"


# ------------------------------------------------------------------------ the run's side


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread (a Ctrl-C in between waits, it is not lost): a
    process started meanwhile inherits the block."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class OutputWorker:
    """The worker process and its pipe (see the module docstring). Use as a context
    manager (or call :meth:`stop`); open its files with :meth:`camera_video` and
    :meth:`flight_log_writer`.

    Raises :class:`OutputWorkerError` if the process cannot be started.
    """

    def __init__(self) -> None:
        inbox_r, inbox_w = os.pipe()
        replies_r, replies_w = os.pipe()
        here = str(Path(__file__).resolve().parents[2])  # this perch, whatever sys.path says
        code = (f"import sys; sys.path.insert(0, {here!r}); "
                f"from perch.sim.output_worker import serve_main; "
                f"serve_main({inbox_r}, {replies_w})")
        try:
            with _sigint_blocked():
                self._process = subprocess.Popen([sys.executable, "-c", code],
                                                 pass_fds=(inbox_r, replies_w),
                                                 stdin=subprocess.DEVNULL)
        except OSError as exc:
            for fd in (inbox_w, replies_r):
                os.close(fd)
            raise OutputWorkerError(f"cannot start the output worker: {exc}") from None
        finally:
            os.close(inbox_r)
            os.close(replies_w)
        self._inbox = Connection(inbox_w, readable=False)
        self._replies = Connection(replies_r, writable=False)
        _widen_pipe(self._inbox)
        self._batch: list[tuple[str, str, tuple[Any, ...]]] = []
        #: The run's threads share the batch and the reports (a fleet's cameras).
        self._lock = threading.RLock()
        self._queue: queue.Queue[list[tuple[str, str, tuple[Any, ...]]] | None] = \
            queue.Queue(maxsize=MAX_BATCHES)
        self._send_error: str | None = None
        self._sender = threading.Thread(target=self._send_loop, name="perch-outputs-send",
                                        daemon=True)
        self._sender.start()
        self.errors: dict[str, str] = {}  # file -> the first error the worker reported
        self._closed: dict[str, Any] = {}  # file -> what its close returned
        self._closing: set[str] = set()
        self._stopped = False

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def __enter__(self) -> OutputWorker:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # -- files ---------------------------------------------------------------------------------

    def camera_video(self, path: Path, *, key: str | None = None,
                     **options: Any) -> RemoteCameraVideo:
        """A :class:`~perch.sim.outputs.CameraVideo` of ``path`` written by the worker;
        ``key`` names the vehicle when the worker writes several (one video per key)."""
        return RemoteCameraVideo(self, path, name=_file_name(_VIDEO, key), **options)

    def figure(self, path: Path, *, key: str | None = None) -> RemoteFigure:
        """The run's figure (:func:`~perch.sim.outputs.plot_figure`) drawn by the worker
        (``key``: as :meth:`camera_video`'s)."""
        return RemoteFigure(self, path, name=_file_name(_FIGURE, key))

    def flight_log_writer(self, path: Path, *, key: str | None = None,
                          **options: Any) -> RemoteFlightLogWriter:
        """A :class:`~perch.logs.FlightLogWriter` of ``path`` written by the worker
        (``key``: as :meth:`camera_video`'s)."""
        return RemoteFlightLogWriter(self, path, name=_file_name(_LOG, key), **options)

    # -- calls ---------------------------------------------------------------------------------

    def call(self, name: str, method: str, *args: Any, now: bool = False) -> bool:
        """Queue ``method(*args)`` of the file ``name`` (sent with the batch, or at once
        with ``now``); True if the batch was sent (then :meth:`error` is worth asking)."""
        with self._lock:
            self._batch.append((name, method, args))
            if now or len(self._batch) >= BATCH_CALLS:
                self.flush()
                return True
            return False

    def flush(self) -> None:
        """Hand the gathered calls to the sender thread; take in the worker's reports."""
        with self._lock:
            if self._batch:
                batch, self._batch = self._batch, []
                self._queue.put(batch)
            self._take_reports()

    def error(self, name: str) -> str | None:
        """The first error of the file ``name`` (the worker's words, naming the file), or
        None; a worker that died or a pipe that broke is an error of every file."""
        with self._lock:
            self._take_reports()
            if name not in self.errors and name not in self._closed:
                lost = self._lost()
                if lost is not None:
                    self.errors[name] = lost
            return self.errors.get(name)

    def close(self, name: str, *args: Any) -> Any:
        """Close the file ``name`` in the worker (after every call sent before) and wait:
        what its ``close`` returned. Raises RuntimeError with the reason if it failed."""
        self.begin_close(name, *args)
        while name not in self._closed:
            reason = self.error(name)
            if reason is not None:
                raise RuntimeError(reason)
            self._replies.poll(POLL_S)
        if name in self.errors:
            raise RuntimeError(self.errors[name])
        return self._closed[name]

    def begin_close(self, name: str, *args: Any) -> None:
        """Ask the worker to close the file ``name`` without waiting (:meth:`close` then
        waits); asking twice asks once."""
        if name not in self._closing:
            self._closing.add(name)
            self.call(name, "close", *args, now=True)

    def stop(self, timeout_s: float = 60.0) -> None:
        """Finish every file still open and end the worker (idempotent). Raises
        :class:`OutputWorkerError` if it does not end within ``timeout_s``."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            self._batch.append(("", "stop", ()))
            self._queue.put(self._batch)
            self._batch = []
            self._queue.put(None)
        self._sender.join(timeout_s)
        try:
            self._process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
            raise OutputWorkerError(f"the output worker (pid {self._process.pid}) did not "
                                    f"end within {timeout_s:g} s; stopped it") from None
        finally:
            self._take_reports()
        self._inbox.close()
        self._replies.close()

    # -- internals -----------------------------------------------------------------------------

    def _send_loop(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            if self._send_error is not None:
                continue  # the pipe is broken: drop, so that the run never waits on it
            try:
                self._inbox.send(batch)
            except Exception as exc:  # a broken pipe, an unpicklable value
                self._send_error = f"{type(exc).__name__}: {exc}"

    def _take_reports(self) -> None:
        with self._lock:
            try:
                while self._replies.poll():
                    kind, name, value = self._replies.recv()
                    if kind == "error":
                        self.errors.setdefault(name, value)
                    elif kind == "closed":
                        self._closed[name] = value
            except (EOFError, OSError):
                pass  # the worker is gone: _lost() says why

    def _lost(self) -> str | None:
        if self._send_error is not None:
            return f"the output worker cannot be sent to ({self._send_error})"
        code = self._process.poll()
        if code is not None and not self._stopped:
            self._take_reports()
            return f"the output worker (pid {self._process.pid}) stopped (exit code {code})"
        return None


def _naming(path: Path, reason: str) -> str:
    """``reason`` starting with the file's name (the worker's own errors already do)."""
    return reason if reason.startswith(str(path)) else f"{path}: {reason}"


def _widen_pipe(conn: Connection) -> None:
    """Ask for a 1 MiB pipe buffer (Linux; elsewhere, or refused: the default)."""
    try:
        import fcntl

        fcntl.fcntl(conn.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
    except (ImportError, AttributeError, OSError):
        pass


class RemoteCameraVideo:
    """:class:`~perch.sim.outputs.CameraVideo`'s interface, the video written by an
    :class:`OutputWorker`: the same options (checked here, at once), the same file.
    :meth:`__call__` raises :class:`~perch.sim.video.VideoError` once the worker failed to
    write the video; :meth:`close` too."""

    def __init__(self, worker: OutputWorker, path: Path, every: int = 2, scale: float = 0.5,
                 crf: int = 23, preset: str = "veryfast", *, name: str = _VIDEO) -> None:
        from perch.sim.outputs import CameraVideo

        CameraVideo(path, every=every, scale=scale, crf=crf, preset=preset)  # its checks only:
        # it opens nothing before its first frame
        self.every = every
        self.path = Path(path)
        self.frames_written = 0
        self._worker = worker
        self._name = name
        self._n = 0
        worker.call(name, "open", (self.path,), {"every": 1, "scale": scale, "crf": crf,
                                                 "preset": preset})

    def _check(self) -> None:
        reason = self._worker.error(self._name)
        if reason is not None:
            from perch.sim.video import VideoError

            raise VideoError(_naming(self.path, reason))

    def __call__(self, record: FrameRecord) -> None:
        self._n += 1
        if (self._n - 1) % self.every:
            return
        self._check()
        # A copy of the image: the sender thread pickles it later, the caller may reuse it.
        self._worker.call(self._name, "__call__", replace(record, image=record.image.copy()),
                          now=True)
        self.frames_written += 1

    def begin_close(self, end_s: float | None = None) -> None:
        """Ask the worker to finish the file (:meth:`close` waits for it)."""
        self._worker.begin_close(self._name, end_s)

    def close(self, end_s: float | None = None) -> Path | None:
        """Finish the file (the last frame lasts until ``end_s``, s, if given; the one given
        to an earlier :meth:`begin_close` counts) and wait; its path (None if no frame was
        written)."""
        self.begin_close(end_s)
        try:
            path = self._worker.close(self._name)
        except RuntimeError as exc:
            from perch.sim.video import VideoError

            raise VideoError(_naming(self.path, str(exc))) from None
        return None if path is None else Path(path)


class RemoteFlightLogWriter:
    """:class:`~perch.logs.FlightLogWriter`'s writing interface, the log written by an
    :class:`OutputWorker`: the same options (checked here, and the file created, at once:
    :class:`~perch.logs.FlightLogError` names it), the same file. A write the worker
    failed raises :class:`~perch.logs.FlightLogError` at the next call (a
    :class:`~perch.flight.record.FlightRecorder` then stops writing, as with a full disk),
    :meth:`close` too."""

    def __init__(self, worker: OutputWorker, path: Path, *, camera: CameraModel | None = None,
                 pattern: Pattern | None = None, clock: str = "monotonic",
                 image_format: str = "jpeg", jpeg_quality: int = JPEG_QUALITY_DEFAULT,
                 image_rate_hz: float | None = None, chunk_size_bytes: int = 1 << 20,
                 metadata: Mapping[str, str] | None = None, name: str = _LOG) -> None:
        self.path = Path(path)
        check_writer_options(self.path, image_format=image_format, jpeg_quality=jpeg_quality,
                             image_rate_hz=image_rate_hz, chunk_size_bytes=chunk_size_bytes)
        open_log_file(self.path).close()  # created (or refused) now, as in process
        self.image_rate_hz = None if image_rate_hz is None else float(image_rate_hz)
        self._frames = FrameGate(self.path, image_rate_hz)
        self._worker = worker
        self._name = name
        worker.call(name, "open", (self.path,), {
            "camera": camera, "pattern": pattern, "clock": clock, "image_format": image_format,
            "jpeg_quality": jpeg_quality, "image_rate_hz": image_rate_hz,
            "chunk_size_bytes": chunk_size_bytes, "metadata": dict(metadata or {})})

    @property
    def frames_left_out(self) -> int:
        """Frames given to :meth:`write_frame` that ``image_rate_hz`` left out."""
        return self._frames.frames_left_out

    def _send(self, method: str, *args: Any, now: bool = False) -> None:
        if self._worker.call(self._name, method, *args, now=now):
            reason = self._worker.error(self._name)
            if reason is not None:
                raise FlightLogError(_naming(self.path, reason))

    def write_frame(self, t_s: float, image: NDArray[np.uint8]) -> None:
        if self._frames.admit(t_s, image) is not None:
            # A copy: the sender thread pickles it later, the caller may reuse its buffer.
            self._send("write_frame", t_s, image.copy(), now=True)

    def write_attitude(self, att: Any) -> None:
        self._send("write_attitude", att)

    def write_estimate(self, est: Any) -> None:
        self._send("write_estimate", est)

    def write_setpoint(self, sp: Any) -> None:
        self._send("write_setpoint", sp)

    def write_controller(self, output: Any) -> None:
        self._send("write_controller", output)

    def write_truth(self, t_s: float, values: Mapping[str, Any]) -> None:
        self._send("write_truth", t_s, dict(values))

    def write_event(self, t_s: float, text: str) -> None:
        self._send("write_event", t_s, text)

    def begin_close(self) -> None:
        """Ask the worker to finish the file (:meth:`close` waits for it)."""
        self._worker.begin_close(self._name)

    def close(self) -> None:
        """Write the summary and close the file in the worker, and wait (idempotent)."""
        self.begin_close()
        try:
            self._worker.close(self._name)
        except RuntimeError as exc:
            raise FlightLogError(_naming(self.path, str(exc))) from None


class RemoteFigure:
    """:func:`~perch.sim.outputs.plot_figure` of a run, drawn by an :class:`OutputWorker`
    (which imports matplotlib while the run goes) while this process writes the tables."""

    def __init__(self, worker: OutputWorker, path: Path, *, name: str = _FIGURE) -> None:
        self.path = Path(path)
        self._worker = worker
        self._name = name
        worker.call(name, "open", (self.path,), {})

    def begin_draw(self, result: Any) -> None:
        """Send the run's :class:`~perch.sim.results.SimResult` to be drawn."""
        self._worker.begin_close(self._name, result)

    def wait(self) -> Path:
        """Wait for the figure; its path. Raises RuntimeError naming the file if it failed."""
        try:
            path = self._worker.close(self._name)
        except RuntimeError as exc:
            raise RuntimeError(_naming(self.path, str(exc))) from None
        if path is None:
            raise RuntimeError(f"{self.path}: no figure was drawn")
        return Path(path)
