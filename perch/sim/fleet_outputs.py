"""A fleet run's camera videos, MCAP flight logs and figures, one set per UAV, written by
an output worker process beside the run (:mod:`perch.sim.output_worker`).

Each UAV's files go to its own folder of the run directory, named as a single run's
(``uav-1/camera.mp4``, ``uav-1/log.mcap``, ``uav-1/figure.png``, the tables beside them):
the same writers, the same options (``perch sim --no-video``, ``--no-log``,
``--log-image-rate``, ``--log-jpeg-quality``), each log with its UAV's own pattern and
name in its metadata (``perch replay uav-1/log.mcap`` reruns that UAV's estimator). One
worker writes every UAV's files (each under its UAV's name: ``OutputWorker`` keys);
``workers`` > 1 spreads the UAVs over that many (``docs/fleet.md`` measures both).

A file that cannot be written whole (a full disk, an encoder error, the worker killed)
is a failure that names the file (:meth:`FleetOutputs.finish`); the run goes on, the
other files are written. The UAVs' cameras call :meth:`FleetOutputs.on_frame` from their
threads: a UAV's calls come from one thread at a time, so each file's stay in order.
"""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from perch.camera import CameraModel
from perch.errors import PerchError
from perch.logs import FlightLogError
from perch.sim.output_worker import (
    OutputWorker,
    OutputWorkerError,
    RemoteCameraVideo,
    RemoteFigure,
)
from perch.sim.outputs import open_flight_log, video_end_s, write_interrupted, write_outputs
from perch.sim.video import VideoError

if TYPE_CHECKING:
    from perch.flight.record import FlightRecorder
    from perch.sim.fleet import FleetResult
    from perch.sim.fleet_scenario import FleetScenario
    from perch.sim.results import FrameRecord, SimResult

__all__ = ["FLEET_OUTPUT_WORKERS", "FleetOutputs", "OutputSetupError"]

#: Output worker processes for a fleet's files (docs/fleet.md: one keeps up with three
#: UAVs and costs one process start, not three).
FLEET_OUTPUT_WORKERS = 1


class OutputSetupError(PerchError, RuntimeError):
    """The fleet's outputs cannot be set up (the worker does not start, a log file cannot
    be created); the message names the file or the reason."""


@dataclass
class _UavFiles:
    """One UAV's folder and its files written by a worker (None: not written)."""

    name: str
    folder: Path
    video: RemoteCameraVideo | None
    recorder: FlightRecorder | None
    figure: RemoteFigure | None
    last_frame_t_s: float | None = None
    end_s: float | None = None
    failures: list[str] = field(default_factory=list)
    video_path: Path | None = None


class FleetOutputs:
    """Every UAV's video, flight log and figure (module docstring); make it with
    :meth:`open`. Use: :meth:`on_frame` and :attr:`recorders` for
    :func:`perch.sim.fleet.run_fleet`, then :meth:`begin_close`, :meth:`write_tables` for
    each UAV, and :meth:`finish`."""

    def __init__(self, uavs: list[_UavFiles]) -> None:
        self._uavs = {u.name: u for u in uavs}

    @classmethod
    def open(cls, stack: ExitStack, fleet: FleetScenario, seed: int, out_dir: Path, *,
             video: bool = True, log: bool = True, log_image_rate_hz: float | None = 3.5,
             log_jpeg_quality: int = 60, camera: CameraModel | None = None,
             workers: int | None = None) -> FleetOutputs:
        """Start the worker(s) (stopped by ``stack``: every file still open is finished)
        and open each UAV's files in ``out_dir/<uav>/``. Without a video and a log, no
        worker: the figures are drawn in this process (:meth:`write_tables`). Raises
        :class:`OutputSetupError`."""
        camera = camera if camera is not None else CameraModel.paper_default()
        n_workers = FLEET_OUTPUT_WORKERS if workers is None else int(workers)
        if n_workers < 1:
            raise OutputSetupError(f"workers must be >= 1, got {workers!r}")
        pool: list[OutputWorker] = []
        if video or log:
            for _ in range(min(n_workers, len(fleet.members))):
                try:
                    pool.append(stack.enter_context(OutputWorker()))
                except OutputWorkerError as exc:
                    raise OutputSetupError(str(exc)) from None
        uavs = []
        for k, member in enumerate(fleet.members):
            folder = out_dir / member.name
            folder.mkdir(parents=True, exist_ok=True)
            worker = pool[k % len(pool)] if pool else None
            recorder = None
            if log and worker is not None:
                try:
                    recorder = open_flight_log(
                        folder / "log.mcap", camera, member.pattern,
                        {"scenario": fleet.name, "seed": str(seed), "uav": member.name},
                        jpeg_quality=log_jpeg_quality, image_rate_hz=log_image_rate_hz,
                        worker=worker, key=member.name)
                except FlightLogError as exc:
                    raise OutputSetupError(str(exc)) from None
            uavs.append(_UavFiles(
                member.name, folder,
                video=(worker.camera_video(folder / "camera.mp4", key=member.name)
                       if video and worker is not None else None),
                recorder=recorder,
                figure=None if worker is None else worker.figure(folder / "figure.png",
                                                                 key=member.name)))
        return cls(uavs)

    @property
    def recorders(self) -> dict[str, FlightRecorder]:
        """Each UAV's flight log recorder by its name (UAVs with a log)."""
        return {u.name: u.recorder for u in self._uavs.values() if u.recorder is not None}

    def on_frame(self, name: str, record: FrameRecord) -> None:
        """A frame UAV ``name``'s estimator consumed (from its camera's thread): to its
        video. A video that failed gets no more frames; its failure is reported by
        :meth:`finish`, and the run goes on."""
        uav = self._uavs[name]
        uav.last_frame_t_s = record.t_capture_s
        if uav.video is None:
            return
        try:
            uav.video(record)
        except VideoError as exc:
            uav.failures.append(f"the camera video is incomplete: {exc}")
            uav.video = None

    def interrupted(self, signal_name: str) -> None:
        """The run was stopped (Ctrl-C, SIGTERM): each log's last event says so."""
        for uav in self._uavs.values():
            if uav.recorder is not None:
                uav.recorder.event(uav.last_frame_t_s or 0.0, "perch",
                                   f"interrupted by {signal_name}: the run did not end")
        self._signal = signal_name

    def begin_close(self, result: FleetResult | None) -> None:
        """Ask the worker to finish every video and log (each video lasting until its
        UAV's last control step) and, with the ``result`` (None: interrupted), to draw the
        figures, while this process writes the tables."""
        for uav in self._uavs.values():
            res = None if result is None else result.results.get(uav.name)
            if res is not None:
                uav.end_s = video_end_s(res.log, uav.last_frame_t_s)
            if uav.video is not None:
                uav.video.begin_close(uav.end_s)
            if uav.recorder is not None:
                uav.recorder.writer.begin_close()  # type: ignore[attr-defined]
            if res is not None and uav.figure is not None:
                uav.figure.begin_draw(res)

    def write_tables(self, name: str, result: SimResult) -> dict[str, Path]:
        """UAV ``name``'s metrics, tables and events (and its figure, without a worker)."""
        uav = self._uavs[name]
        return write_outputs(result, uav.folder, figure=uav.figure is None)

    def finish(self) -> list[str]:
        """Wait for every figure, video and log; the failures, one line each naming the
        file. After an interruption, writes each UAV's ``interrupted.json``."""
        failures: list[str] = []
        interrupted = getattr(self, "_signal", None)
        for uav in self._uavs.values():
            if uav.figure is not None and interrupted is None:
                try:
                    uav.figure.wait()
                except RuntimeError as exc:
                    uav.failures.append(f"the figure was not drawn: {exc}")
            if uav.video is not None:
                try:
                    uav.video_path = uav.video.close(uav.end_s)
                except VideoError as exc:
                    uav.failures.append(f"the camera video is incomplete: {exc}")
            if uav.recorder is not None:
                uav.recorder.close()
                if uav.recorder.failed:
                    uav.failures.append(f"the flight log is incomplete: {uav.recorder.failed}")
            if interrupted is not None:
                write_interrupted(uav.folder, interrupted, uav.last_frame_t_s,
                                  self._kept(uav))
            failures.extend(uav.failures)
        return failures

    def _kept(self, uav: _UavFiles) -> dict[str, Path]:
        """The UAV's video and log that were finished whole."""
        files = {"video": uav.video_path,
                 "flight_log": None if uav.recorder is None else uav.folder / "log.mcap"}
        return {name: path for name, path in files.items()
                if path is not None and not any(path.name in f for f in uav.failures)}

    def kept_text(self) -> str:
        """The files every UAV kept after an interruption, in words (e.g. ``camera.mp4,
        log.mcap``), from the first UAV's."""
        first = next(iter(self._uavs.values()))
        return ", ".join(sorted(p.name for p in self._kept(first).values()))

    def files_of(self, name: str) -> list[str]:
        """The file names written for UAV ``name`` (after :meth:`finish`)."""
        uav = self._uavs[name]
        names = ["metrics.json", "log.csv", "frames.csv", "events.jsonl", "figure.png"]
        names += [p.name for p in self._kept(uav).values()]
        return sorted(names)
