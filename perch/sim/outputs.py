"""The output folder of a simulated run (``docs/simulator.md`` documents every file).

- ``metrics.json``: :attr:`SimResult.metrics` (SI units, ``null`` where a metric
  does not apply).
- ``log.csv``: one row per control step, the columns of
  :data:`perch.sim.runner.LOG_COLUMNS` (truth, estimates, set-points, modes).
- ``frames.csv``: one row per frame the estimator consumed
  (:data:`perch.sim.runner.FRAME_COLUMNS`).
- ``events.jsonl``: one JSON object per event (``t_s``, ``source``, ``text``).
- ``figure.png``: like the paper's figure 12: speed set-points above; estimated
  (dots, drawn over the truth) and true (lines) relative pose ``T_p_s`` below; phases,
  landing aborts and retries marked; and a top view of the UAV's and the robot's
  ground tracks (figures 12, 15 and 17).
- ``log.mcap``: the flight log (:mod:`perch.logs`, written while the run goes by
  :func:`open_flight_log`): the frames the estimator consumed with their attitude,
  estimates and ``/sim/truth``, controller outputs, set-points and events; open it in
  Foxglove, rerun the estimator on it with ``perch replay``.
- ``camera.mp4``: H.264 (browsers play it), the onboard camera view with the
  detected markers and the pattern axes drawn (like figure 13), every 2nd
  frame, half size, in real time, written while the run goes
  (:class:`CameraVideo`, :mod:`perch.sim.video`).
- ``interrupted.json``: only when the run was stopped (Ctrl-C, SIGTERM) before it
  ended (:func:`write_interrupted`); then ``log.mcap`` and the video hold the run up
  to there and the other files are not written.

:data:`OUTPUT_NAMES` lists every file a run may write (the overwrite rule,
:mod:`perch.commands.outputs`, removes exactly these; ``camera.gif`` is an
earlier perch's fallback, still removed).
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.checks import is_number
from perch.flight.record import FlightRecorder
from perch.geometry import (
    invert_transform,
    rotation_s_b,
    transform_from,
    transform_from_relative_pose,
)
from perch.logs import FlightLogWriter
from perch.pattern import Pattern
from perch.sim.results import FrameRecord, SimEvent, SimResult, Table
from perch.sim.video import VideoWriter
from perch.vision.draw import draw_markers

if TYPE_CHECKING:
    from perch.sim.output_worker import OutputWorker

__all__ = ["OUTPUT_NAMES", "CameraVideo", "annotate_frame", "notable_events", "open_flight_log",
           "outcome_text", "plot_figure", "run_summary", "video_end_s", "write_interrupted",
           "write_outputs", "write_table"]

#: Every file a simulated run may write in its folder (whatever its options).
OUTPUT_NAMES = ("metrics.json", "log.csv", "frames.csv", "events.jsonl", "figure.png",
                "log.mcap", "camera.mp4", "camera.gif", "interrupted.json")


# --------------------------------------------------------------------------- tables


def _format(value: Any) -> str:
    if isinstance(value, str):
        return value
    v = float(value)
    if math.isnan(v):
        return ""
    return repr(round(v, 9)) if v != int(v) or abs(v) > 1e15 else str(int(v))


def write_table(table: Table, path: Path) -> None:
    """Write ``table`` as CSV with a header row; NaN (no value) is an empty cell."""
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(table.names)
        columns = [table[name] for name in table.names]
        for i in range(len(table)):
            writer.writerow([_format(c[i]) for c in columns])


# --------------------------------------------------------------------------- video


def annotate_frame(record: FrameRecord, scale: float = 0.5) -> NDArray[np.uint8]:
    """The camera image in colour with the detected markers (green outlines and ids)
    and the estimated pattern axes (x red, y green, z blue; 0.15 m) drawn, and a
    caption (time, controller state, true height); resized by ``scale``."""
    image = cv2.cvtColor(record.image, cv2.COLOR_GRAY2BGR)
    result = record.result
    if result is not None:
        draw_markers(image, result.detections, id_scale=None if scale >= 1.0 else 0.5 / scale)
    if result is not None and result.estimate is not None and record.attitude is not None:
        cam = record.camera
        T_s_c = transform_from(rotation_s_b(record.attitude), [0.0, 0.0, 0.0]) @ cam.T_b_c
        T_c_p = invert_transform(T_s_c) @ transform_from_relative_pose(
            result.estimate.pattern_in_stabilized)
        axes_p = np.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0], [0.0, 0.15, 0.0], [0.0, 0.0, 0.15]])
        axes_c = axes_p @ T_c_p[:3, :3].T + T_c_p[:3, 3]
        if np.all(axes_c[:, 2] > 0.05):
            px = cam.project(axes_c)
            origin = (round(px[0, 0]), round(px[0, 1]))
            for k, color in ((1, (0, 0, 255)), (2, (0, 255, 0)), (3, (255, 0, 0))):
                cv2.line(image, origin, (round(px[k, 0]), round(px[k, 1])), color, 2,
                         cv2.LINE_AA)
    if scale != 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    seen = "pattern" if result is not None and result.estimate is not None else "no pattern"
    caption = f"t {record.t_capture_s:6.2f} s  {record.state}  h {record.truth.z_m:4.2f} m  {seen}"
    cv2.putText(image, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3,
                cv2.LINE_AA)
    cv2.putText(image, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1,
                cv2.LINE_AA)
    return np.asarray(image, dtype=np.uint8)


class CameraVideo:
    """Writes every ``every``-th consumed frame, annotated (:func:`annotate_frame`), to the
    H.264 MP4 ``path`` while the run goes (:class:`perch.sim.video.VideoWriter`).

    Use as the runner's ``on_frame`` callback and :meth:`close` it at the end. Each
    frame is time-stamped at its capture time, so the video plays in real time (its
    clock is the simulator's) whatever ``every`` is. The defaults (every 2nd frame
    of the 14 Hz estimator, half size, crf 23) keep the 95 s paper run near 3.9 MB.
    ``preset`` is x264's: ``veryfast`` takes about a third of the CPU time of x264's
    default ``medium`` for a file about 8 % larger (docs/simulator.md, "Where the time
    goes").
    """

    def __init__(self, path: Path, every: int = 2, scale: float = 0.5, crf: int = 23,
                 preset: str = "veryfast") -> None:
        if isinstance(every, bool) or not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        if not (is_number(scale) and 0 < scale <= 4):
            raise ValueError(f"scale must be within (0, 4], got {scale!r}")
        self.every = every
        self.scale = scale
        self._video = VideoWriter(path, crf=crf, preset=preset)
        self.path = self._video.path
        self._n = 0

    @property
    def frames_written(self) -> int:
        return self._video.frames_written

    def __call__(self, record: FrameRecord) -> None:
        self._n += 1
        if (self._n - 1) % self.every:
            return
        self._video.write(annotate_frame(record, self.scale), record.t_capture_s)

    def close(self, end_s: float | None = None) -> Path | None:
        """Finish the file (the last frame lasts until ``end_s``, s, if given); returns its
        path (None if no frame was written)."""
        return self._video.close(end_s)


# --------------------------------------------------------------------------- summary

#: What makes an event worth the summary, first match wins: (kind, pattern on its text).
_NOTABLE: tuple[tuple[str, re.Pattern[str]], ...] = tuple(
    (kind, re.compile(pattern, re.IGNORECASE)) for kind, pattern in (
        ("failsafe", r"failsafe|missing or stale|left the guided mode|link .* lost"),
        ("refusal", r"\brefused\b|not sent"),
        ("retry", r"realigning|resent"),
        ("abort", r"attempt \d+ failed|abortlanding|landing cancelled"),
        ("timeout", r"timeout|timed out|did not hold|dead-man|stood still|behind the "
                    r"vehicle's clock|interrupted"),
    ))


def notable_events(events: Iterable[SimEvent]) -> list[tuple[str, SimEvent]]:
    """The events a person must see after a run, with their kind (``failsafe``,
    ``refusal``, ``abort``, ``retry``, ``timeout``): every one of those the controller,
    the autopilot, the camera and the world reported (the timeline's own lines are
    listed apart: its refusals are the controller's too)."""
    out = []
    for event in events:
        if event.source == "timeline":
            continue
        for kind, pattern in _NOTABLE:
            if pattern.search(event.text):
                out.append((kind, event))
                break
    return out


def _distance(m: float) -> str:
    return f"{100 * m:.1f} cm" if m < 0.1 else f"{m:.2f} m"


def outcome_text(metrics: Any) -> str:
    """``landed on the platform (0.8 cm from the centre)``, ``landed off the platform
    (0.31 m from the centre)`` or ``did not land`` (``metrics``: a run's metrics)."""
    if not metrics.get("landed"):
        return "did not land"
    error = metrics.get("touchdown_error_m")
    where = "" if error is None else f" ({_distance(error)} from the centre)"
    side = "on" if metrics.get("landed_on_platform") else "off"
    return f"landed {side} the platform{where}"


def run_summary(result: SimResult) -> str:
    """What ``perch sim`` prints after a run: the timeline's events, the outcome, the
    goal's verdict, every abort, retry, timeout, failsafe and refusal with its reason,
    then the metrics."""
    metrics = result.metrics

    def fmt(key: str, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
        value = metrics.get(key)
        if value is None:
            return "n/a"
        return f"{value * scale:.{digits}f}{unit}"

    lines = [f"  {e.t_s:7.2f} s  {e.text}" for e in result.events if e.source == "timeline"]
    met, reason = metrics.goal_met, metrics.goal_reason
    lines += [
        f"scenario {metrics['scenario']} (seed {metrics['seed']})",
        f"  outcome            : {outcome_text(metrics)}",
        f"  goal               : {metrics.goal}: {'met' if met else 'NOT MET'} ({reason})",
    ]
    notable = notable_events(result.events)
    if notable:
        lines.append(f"  went wrong         : {len(notable)} event(s)")
        lines += [f"    {e.t_s:7.2f} s  {kind:8s} {e.source}: {e.text}" for kind, e in notable]
    else:
        lines.append("  went wrong         : nothing (no abort, retry, timeout, failsafe or "
                     "refusal)")
    attempts = metrics.get("landing_attempts")
    lines += [
        f"  touchdown error    : {fmt('touchdown_error_m', ' m')}   "
        f"yaw error {fmt('touchdown_yaw_error_rad', ' deg', 57.29577951308232, 2)}   "
        f"robot speed {fmt('robot_speed_at_touchdown_m_s', ' m/s', 1.0, 2)}",
        f"  follow error       : RMS {fmt('follow_rms_error_m', ' m')}   "
        f"max {fmt('follow_max_error_m', ' m')}",
        f"  detection          : {fmt('detection_fraction', ' %', 100.0, 1)} of frames   "
        f"longest loss {fmt('longest_loss_s', ' s', 1.0, 2)}   (up to the Land command)",
        f"  landing            : {attempts} attempt(s)   detection "
        f"{fmt('landing_detection_fraction', ' %', 100.0, 1)}   longest loss "
        f"{fmt('landing_longest_loss_s', ' s', 1.0, 2)}",
        f"  time to land       : {fmt('time_to_land_s', ' s', 1.0, 1)}",
        f"  simulated          : {fmt('sim_time_s', ' s', 1.0, 1)} in "
        f"{fmt('wall_time_s', ' s', 1.0, 1)} ({fmt('realtime_factor', 'x real time', 1.0, 1)})",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- figure


def plot_figure(result: SimResult, path: Path) -> None:
    """The paper's figure 12 for this run: speed set-points (top left) and the estimated
    (dots, drawn over the truth) and true (lines) relative pose ``T_p_s`` with the
    set-point (dashed, bottom left), the timeline's phases marked by dotted vertical
    lines and their labels, every landing abort and retry by a red dashed one
    (:func:`notable_events`); on the right the top view of the UAV's and the robot's
    ground tracks in ``w`` (figures 12, 15 and 17), start and touchdown marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, frames = result.log, result.frames
    t = log["t_s"]
    fig = plt.figure(figsize=(16.0, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=(2.6, 1.0))
    top = fig.add_subplot(grid[0, 0])
    bottom = fig.add_subplot(grid[1, 0], sharex=top)
    plan = fig.add_subplot(grid[:, 1])
    names = (("sp_vx_m_s", "$v_x$ (m/s)"), ("sp_vy_m_s", "$v_y$ (m/s)"),
             ("sp_vz_m_s", "$v_z$ (m/s)"), ("sp_wz_rad_s", r"$\omega_z$ (rad/s)"))
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for (name, label), color in zip(names, colors, strict=True):
        top.plot(t, log[name], color=color, lw=1.2, label=label)
    top.set_ylabel("speed set-point (s frame)")
    top.legend(loc="lower left", fontsize=7, ncol=4)
    top.grid(alpha=0.3)
    top.tick_params(labelbottom=False)
    axes = (("x", "x (m)"), ("y", "y (m)"), ("z", "z (m)"), ("yaw", "yaw (rad)"))
    detected = frames["detected"] > 0.5 if len(frames) else np.zeros(0, bool)
    for (axis, label), color in zip(axes, colors, strict=True):
        suffix = "rad" if axis == "yaw" else "m"
        bottom.plot(t, log[f"true_{axis}_{suffix}"], color=color, lw=1.0, alpha=0.8,
                    zorder=1, label=f"{label} true")
        bottom.plot(t, log[f"cmd_{axis}_{suffix}"], color=color, lw=0.8, ls="--", alpha=0.7,
                    zorder=1, label=f"{label} set-point")
        if np.any(detected):
            bottom.plot(frames["t_capture_s"][detected], frames[f"est_{axis}_{suffix}"][detected],
                        "o", color=color, ms=2.2, mec="black", mew=0.2, alpha=0.9, zorder=3,
                        label=f"{label} estimated")
    bottom.set_ylabel("UAV in the pattern frame $^p p_s$")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper left", fontsize=7, ncol=4)
    bottom.grid(alpha=0.3)
    for phase in result.phases:
        if not phase.label:
            continue
        for ax in (top, bottom):
            ax.axvline(phase.t_s, color="0.4", lw=0.8, ls=":")
        top.annotate(f"({phase.label})", (phase.t_s, 1.0), xycoords=("data", "axes fraction"),
                     xytext=(2, -12), textcoords="offset points", fontsize=9)
    for kind, event in notable_events(result.events):
        if kind not in ("abort", "retry"):
            continue
        for ax in (top, bottom):
            ax.axvline(event.t_s, color="tab:red", lw=1.0, ls="--", alpha=0.8)
        bottom.annotate(kind, (event.t_s, 0.0), xycoords=("data", "axes fraction"),
                        xytext=(2, 4), textcoords="offset points", fontsize=8,
                        color="tab:red", rotation=90)
    _plot_ground_tracks(plan, result)
    m = result.metrics
    top.set_title(f"perch sim: {result.scenario.name}, seed {result.seed}: "
                  f"{outcome_text(m)} (touchdown error {_fmt(m.get('touchdown_error_m'), 'm')}, "
                  f"follow RMS {_fmt(m.get('follow_rms_error_m'), 'm')})", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_ground_tracks(ax: Any, result: SimResult) -> None:
    """Top view in ``w`` (ENU, m): the UAV's and the robot's tracks, their starts
    (circles) and the UAV's touchdown (a cross), equal axes."""
    log = result.log
    ax.plot(log["robot_x_w_m"], log["robot_y_w_m"], color="0.35", lw=2.0, label="robot")
    ax.plot(log["uav_x_w_m"], log["uav_y_w_m"], color="tab:purple", lw=1.0, label="UAV")
    if len(log):
        ax.plot(log["robot_x_w_m"][0], log["robot_y_w_m"][0], "o", color="0.35", ms=6,
                label="robot start")
        ax.plot(log["uav_x_w_m"][0], log["uav_y_w_m"][0], "o", color="tab:purple", ms=4,
                mfc="none", label="UAV start")
        landed = np.array([mode == "landed" for mode in log["flight_mode"]], dtype=bool)
        starts = np.flatnonzero(landed & ~np.concatenate([[True], landed[:-1]]))
        if result.metrics.get("landed") and len(starts):  # the row of the last touchdown
            i = int(starts[-1])
            ax.plot(log["uav_x_w_m"][i], log["uav_y_w_m"][i], "x", color="black", ms=8,
                    mew=1.5, label="touchdown")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east, x (m, world)")
    ax.set_ylabel("north, y (m, world)")
    ax.set_title("ground tracks (top view)", fontsize=10)
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)


def _fmt(value: Any, unit: str) -> str:
    return "n/a" if value is None else f"{value:.3f} {unit}"


# --------------------------------------------------------------------------- folder


def open_flight_log(path: Path, camera: CameraModel, pattern: Pattern,
                    metadata: dict[str, str] | None = None,
                    jpeg_quality: int = 60, image_rate_hz: float | None = 3.5,
                    worker: OutputWorker | None = None,
                    key: str | None = None) -> FlightRecorder:
    """A recorder for the runner's ``recorder``, writing the MCAP flight log ``path``
    (simulator clock; camera and pattern in its metadata, for ``perch replay``).
    Every estimate, attitude and truth record is kept; camera images at most
    ``image_rate_hz`` a second (None: all 14 a second) at ``jpeg_quality``. The
    defaults keep the sensor-noisy paper run near 13 MB (all frames at quality 80:
    81 MB) and replayed estimates within 2 mm RMS of the recorded ones.
    ``worker``: the log is written by this :class:`~perch.sim.output_worker.OutputWorker`
    process (the same file), not by a thread of this one; ``key`` names the vehicle when
    that worker writes several vehicles' logs (a fleet: its UAV's name).
    Raises :class:`perch.logs.FlightLogError` if the file cannot be created."""
    options: dict[str, Any] = {"camera": camera, "pattern": pattern, "clock": "sim",
                               "jpeg_quality": jpeg_quality, "image_rate_hz": image_rate_hz,
                               "metadata": metadata}
    if worker is not None:
        # Duck-typed: the writer's interface, its calls made in the worker (in order).
        remote = cast(FlightLogWriter, worker.flight_log_writer(path, key=key, **options))
        return FlightRecorder(remote, background=False)
    return FlightRecorder(FlightLogWriter(path, **options))


def video_end_s(log: Table, last_frame_t_s: float | None) -> float | None:
    """When a run's camera video ends (s, the run's clock): its last control step's time
    (``log``'s last ``t_s``); None when that is not after the last frame's capture time
    ``last_frame_t_s`` (then the video ends one frame interval after its last frame)."""
    if not len(log):
        return None
    end = float(log["t_s"][-1])
    return end if last_frame_t_s is None or end > last_frame_t_s + 1e-3 else None


def write_outputs(result: SimResult, out_dir: Path, video: Path | None = None,
                  flight_log: Path | None = None, *, figure: bool = True) -> dict[str, Path]:
    """Write ``metrics.json``, ``log.csv``, ``frames.csv``, ``events.jsonl`` and
    ``figure.png`` into ``out_dir`` (created); ``video`` is the camera video already
    written by :class:`CameraVideo` and ``flight_log`` the MCAP log written during the
    run (:func:`open_flight_log`), listed if given. ``figure=False``: no ``figure.png``
    (another process draws it: :class:`perch.sim.output_worker.RemoteFigure`). Returns
    the files by name."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    files["metrics"] = out_dir / "metrics.json"
    files["metrics"].write_text(json.dumps(result.metrics.to_dict(), indent=2) + "\n",
                                encoding="utf-8")
    files["log"] = out_dir / "log.csv"
    write_table(result.log, files["log"])
    files["frames"] = out_dir / "frames.csv"
    write_table(result.frames, files["frames"])
    files["events"] = out_dir / "events.jsonl"
    with files["events"].open("w", encoding="utf-8") as f:
        for e in result.events:
            f.write(json.dumps({"t_s": round(e.t_s, 6), "source": e.source, "text": e.text})
                    + "\n")
    if figure:
        files["figure"] = out_dir / "figure.png"
        plot_figure(result, files["figure"])
    if video is not None:
        files["video"] = video
    if flight_log is not None:
        files["flight_log"] = flight_log
    return files


def write_interrupted(out_dir: Path, signal_name: str, sim_time_s: float | None,
                      files: dict[str, Path]) -> Path:
    """Write ``interrupted.json``: the run was stopped by ``signal_name`` at about
    ``sim_time_s`` (the last camera frame's capture time; None: before the first),
    ``files`` (by name) hold it up to there, and no metrics were computed."""
    path = out_dir / "interrupted.json"
    path.write_text(json.dumps({
        "interrupted_by": signal_name,
        "sim_time_s": None if sim_time_s is None else round(sim_time_s, 6),
        "complete": False,
        "files": sorted(p.name for p in files.values()),
        "note": "the run did not end: no metrics.json, log.csv, frames.csv, events.jsonl "
                "or figure.png",
    }, indent=2) + "\n", encoding="utf-8")
    return path
