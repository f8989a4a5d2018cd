"""The paper's experiments (sections 5.2 to 5.4), regenerated with ground truth.

Each experiment is a function ``(out_dir, quick) -> summary`` that writes its
figures and tables into ``out_dir`` and returns the numbers (also written as
``summary.json``); :data:`EXPERIMENTS` names them for ``perch experiment``.

- ``pose`` (section 5.2, figures 10 and 11): rendered frames of two hand-held
  motions with exact ground truth: (fig10) x and y moved at about 1.5 m
  without tilting, then a full turn about z; (fig11) a circle at about 2 m
  around the pattern with heavy tilting and a change of heading. Each frame
  goes through both estimator methods; besides perch's own per-marker
  estimates (gravity-checked IPPE, ``MarkerPose``), each marker is also
  solved as the paper's stack did (the best IPPE solution by reprojection
  error, no gravity check) and those are fused by eq. 2-4 without outlier
  rejection: that reproduces the small markers' roll/pitch outliers the paper
  reports, and shows what perch removes.
- ``range`` (section 5.2): lowest and highest altitude with a pose.
- ``flights`` (sections 5.3 and 5.4, figures 12, 15 and 17): the ``paper``,
  ``real-follow`` and ``real-land`` scenarios in the closed-loop simulator.

``quick`` runs a shortened form of each (CI); its numbers are not the
experiment's.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from perch.geometry import rotation_s_b, transform_from
from perch.vision import EstimatorConfig, PoseEstimator
from perch.vision.detect import MarkerDetection
from perch.vision.fusion import fuse_paper

from .bench import detection_limits, measure_detection_range
from .views import ViewRenderer

__all__ = [
    "EXPERIMENTS",
    "OUTLIER_TILT_DEG",
    "Motion",
    "detection_range",
    "flights",
    "motion_fig10",
    "motion_fig11",
    "pose_reliability",
    "run_experiment",
]

#: A marker estimate whose plane is tilted more than this from level (the platform
#: is level, so its true tilt in s is 0) counts as a roll/pitch outlier, degrees.
OUTLIER_TILT_DEG = 10.0

_PATTERN_IDS = (55, 168, 227, 946)


# --------------------------------------------------------------------------- motions


@dataclass(frozen=True)
class Motion:
    """A hand-held motion sampled at ``t_s``: the UAV in ``p`` (x, y, height, yaw; m,
    rad) with body roll and pitch (FLU, rad); arrays of equal length."""

    name: str
    t_s: NDArray[np.float64]
    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    height_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    roll_rad: NDArray[np.float64]
    pitch_rad: NDArray[np.float64]


def motion_fig10(rate_hz: float = 5.0, duration_s: float = 240.0) -> Motion:
    """Figure 10: at about 1.5 m, x and y moved by hand without tilting (a couple of
    degrees of hand jitter); from 3/4 of the duration a full turn about z."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    turn_start = 0.75 * duration_s
    fade = np.clip((turn_start - t) / (0.05 * duration_s), 0.0, 1.0)  # centre before turning
    x = 0.22 * np.sin(2 * np.pi * t / (duration_s / 4)) * fade
    y = 0.18 * np.sin(2 * np.pi * t / (duration_s / 5.3) + 1.0) * fade
    h = 1.5 + 0.04 * np.sin(2 * np.pi * t / 23.0)
    yaw = np.where(t < turn_start, 0.08 * np.sin(2 * np.pi * t / 31.0),
                   2 * np.pi * np.clip((t - turn_start) / (0.2 * duration_s), 0.0, 1.0))
    roll = np.radians(1.5) * np.sin(2 * np.pi * t / 3.7)
    pitch = np.radians(1.5) * np.sin(2 * np.pi * t / 4.3 + 0.5)
    return Motion("fig10", t, x, y, h, np.asarray(yaw), roll, pitch)


def motion_fig11(rate_hz: float = 5.0, duration_s: float = 160.0) -> Motion:
    """Figure 11: a circle of 0.45 m radius at about 2 m around the pattern origin,
    heavily tilted (roll and pitch up to about 20 deg), heading changed by 90 deg
    at 110/160 of the duration while tilted."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    phase = 2 * np.pi * t / (duration_s / 3)
    x, y = 0.45 * np.cos(phase), 0.45 * np.sin(phase)
    h = 2.0 + 0.1 * np.sin(2 * np.pi * t / 17.0)
    t_turn = 110.0 / 160.0 * duration_s
    yaw = 0.5 * np.pi * np.clip((t - t_turn) / (0.06 * duration_s), 0.0, 1.0)
    roll = np.radians(18.0) * np.sin(2 * np.pi * t / 6.1)
    pitch = np.radians(14.0) * np.sin(2 * np.pi * t / 7.9 + 1.3)
    return Motion("fig11", t, x, y, h, yaw, roll, pitch)


# --------------------------------------------------------------------------- pose reliability


def _ippe_best(det: MarkerDetection, views: ViewRenderer, T_s_c: NDArray[np.float64]
               ) -> NDArray[np.float64] | None:
    """``T_s_p`` from one marker as the paper's stack solved it: the IPPE solution with
    the lower reprojection error, no gravity check."""
    marker = views.pattern.by_id[det.marker_id]
    ok, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        marker.corners_i(), det.corners_px.reshape(4, 1, 2), views.camera.camera_matrix,
        views.camera.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok or len(rvecs) == 0:
        return None
    k = int(np.argmin(np.asarray(errors).ravel()))
    T_c_i = transform_from(cv2.Rodrigues(rvecs[k])[0], np.asarray(tvecs[k]).ravel())
    T_i_p = transform_from(np.eye(3), [-marker.x_m, -marker.y_m, 0.0])
    return np.asarray(T_s_c @ T_c_i @ T_i_p)


def _row(t: float, source: str, R_s_p: NDArray[np.float64],
         p_s_p: Sequence[float] | NDArray[np.float64],
         R_s_b: NDArray[np.float64], rejected: bool = False) -> dict[str, Any]:
    """One estimate of ``T_s_p`` as a record: the pattern's position and yaw in s, the
    UAV's roll and pitch relative to the pattern it implies (what the paper plots),
    and the tilt of the pattern plane in s (its error: the platform is level)."""
    R_p_b = R_s_p.T @ R_s_b
    _, pitch, roll = Rotation.from_matrix(R_p_b).as_euler("ZYX")
    tilt = math.degrees(math.acos(float(np.clip(R_s_p[2, 2], -1.0, 1.0))))
    return {"t_s": t, "source": source, "x_m": float(p_s_p[0]), "y_m": float(p_s_p[1]),
            "z_m": float(p_s_p[2]), "yaw_rad": float(math.atan2(R_s_p[1, 0], R_s_p[0, 0])),
            "roll_rad": float(roll), "pitch_rad": float(pitch), "tilt_deg": tilt,
            "rejected": int(rejected)}


def _run_motion(motion: Motion, views: ViewRenderer, noise_sigma: float = 2.0
                ) -> list[dict[str, Any]]:
    """Render every sample of ``motion`` and record truth and every estimate."""
    estimators = {m: PoseEstimator(views.camera, views.pattern, EstimatorConfig(method=m))
                  for m in ("paper", "board")}
    rows: list[dict[str, Any]] = []
    for k, t in enumerate(motion.t_s):
        view = views.render(float(motion.height_m[k]), x_m=float(motion.x_m[k]),
                            y_m=float(motion.y_m[k]), yaw_rad=float(motion.yaw_rad[k]),
                            roll_rad=float(motion.roll_rad[k]),
                            pitch_rad=float(motion.pitch_rad[k]), noise_sigma=noise_sigma,
                            seed=k, t_s=float(t))
        R_s_b = rotation_s_b(view.attitude)
        T_s_c = transform_from(R_s_b, [0.0, 0.0, 0.0]) @ views.camera.T_b_c
        in_view = views.pattern_in_view(float(motion.height_m[k]), float(motion.x_m[k]),
                                        float(motion.y_m[k]), float(motion.yaw_rad[k]),
                                        float(motion.roll_rad[k]), float(motion.pitch_rad[k]),
                                        margin_px=0.0)
        truth = _row(float(t), "truth", view.T_s_p[:3, :3], view.T_s_p[:3, 3], R_s_b)
        truth["in_view"] = int(in_view)
        rows.append(truth)
        for method, estimator in estimators.items():
            result = estimator.process(view.image, view.attitude)
            est = result.estimate
            if est is not None:
                e = est.pattern_in_stabilized
                R = Rotation.from_euler("z", e.yaw_rad).as_matrix()
                rows.append(_row(float(t), f"fused {method}", R, (e.x_m, e.y_m, e.z_m), R_s_b))
                if method == "paper":
                    for mp in est.per_marker:
                        Rm = Rotation.from_quat(mp.quaternion_xyzw).as_matrix()
                        rows.append(_row(float(t), f"marker {mp.marker_id}", Rm,
                                         mp.position_s_m, R_s_b, mp.rejected))
            if method == "paper":
                # The paper's stack on the same detections: best IPPE, eq. 2-4, no checks.
                raw, areas = [], []
                for det in result.detections.markers:
                    T = _ippe_best(det, views, T_s_c)
                    if T is None:
                        continue
                    rows.append(_row(float(t), f"ippe {det.marker_id}", T[:3, :3], T[:3, 3],
                                     R_s_b))
                    raw.append(T)
                    areas.append(det.area_px)
                if raw:
                    T = fuse_paper(raw, areas)
                    rows.append(_row(float(t), "fused paper stack", T[:3, :3], T[:3, 3], R_s_b))
    return rows


def _sources() -> list[tuple[str, str]]:
    out = [(f"ippe {i}", f"marker {i}: best IPPE (paper's stack)") for i in _PATTERN_IDS]
    out += [(f"marker {i}", f"marker {i}: perch, gravity-checked IPPE") for i in _PATTERN_IDS]
    out += [("fused paper stack", "fused: eq. 2-4 of the best IPPE, no checks (paper)"),
            ("fused paper", "fused: perch method=paper"),
            ("fused board", "fused: perch method=board (default)")]
    return out


def _rms_table(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    truth = {r["t_s"]: r for r in rows if r["source"] == "truth"}
    frames = len(truth)
    table = []
    for source, label in _sources():
        mine = [r for r in rows if r["source"] == source]
        if not mine:
            table.append({"source": source, "label": label, "frames": 0})
            continue
        d = np.array([[r["x_m"] - truth[r["t_s"]]["x_m"], r["y_m"] - truth[r["t_s"]]["y_m"],
                       r["z_m"] - truth[r["t_s"]]["z_m"],
                       math.remainder(r["yaw_rad"] - truth[r["t_s"]]["yaw_rad"], 2 * math.pi),
                       r["roll_rad"] - truth[r["t_s"]]["roll_rad"],
                       r["pitch_rad"] - truth[r["t_s"]]["pitch_rad"]] for r in mine])
        rms = np.sqrt(np.mean(d ** 2, axis=0))
        tilt = np.array([r["tilt_deg"] for r in mine])
        outliers = tilt > OUTLIER_TILT_DEG
        through = sum(bool(o) and not r["rejected"] for o, r in zip(outliers, mine, strict=True))
        table.append({
            "source": source, "label": label, "frames": frames, "estimates": len(mine),
            "rms_x_cm": 100 * float(rms[0]), "rms_y_cm": 100 * float(rms[1]),
            "rms_z_cm": 100 * float(rms[2]), "rms_yaw_deg": math.degrees(float(rms[3])),
            "rms_roll_deg": math.degrees(float(rms[4])),
            "rms_pitch_deg": math.degrees(float(rms[5])),
            "tilt_outliers": int(outliers.sum()),
            "outliers_fused": int(through) if source.startswith("marker") else None,
            "rejected": int(sum(r["rejected"] for r in mine)),
        })
    return table


def _format_rms(name: str, table: Sequence[Mapping[str, Any]]) -> str:
    lines = [f"### {name}: RMS errors against the truth (position of the pattern in s, "
             f"cm; yaw, UAV roll and pitch relative to the pattern, deg)", "",
             f"| estimate | estimates / frames | x | y | z | yaw | roll | pitch | "
             f"tilt > {OUTLIER_TILT_DEG:g} deg | of which fused |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        if not r["frames"] or not r.get("estimates"):
            lines.append(f"| {r['label']} | 0 | | | | | | | | |")
            continue
        fused = "" if r["outliers_fused"] is None else str(r["outliers_fused"])
        lines.append(
            f"| {r['label']} | {r['estimates']} / {r['frames']} | {r['rms_x_cm']:.2f} | "
            f"{r['rms_y_cm']:.2f} | {r['rms_z_cm']:.2f} | {r['rms_yaw_deg']:.2f} | "
            f"{r['rms_roll_deg']:.2f} | {r['rms_pitch_deg']:.2f} | {r['tilt_outliers']} | "
            f"{fused} |")
    return "\n".join(lines)


_COLORS = {55: "tab:orange", 168: "tab:green", 227: "tab:purple", 946: "tab:brown"}


def _plot_motion(rows: Sequence[Mapping[str, Any]], name: str, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def series(source: str, key: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        sel = [r for r in rows if r["source"] == source]
        return (np.array([r["t_s"] for r in sel]), np.array([r[key] for r in sel]))

    paths = []
    for part, keys, scale, unit in (
            ("position", ("x_m", "y_m", "z_m"), 1.0, "m"),
            ("euler", ("roll_rad", "pitch_rad", "yaw_rad"), 180 / math.pi, "deg")):
        fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, layout="constrained")
        for ax, key in zip(axes, keys, strict=True):
            for i in _PATTERN_IDS:
                t, v = series(f"ippe {i}", key)
                ax.plot(t, v * scale, ".", ms=2.5, color=_COLORS[i], alpha=0.6,
                        label=f"marker {i} (best IPPE)")
            t, v = series("fused paper stack", key)
            ax.plot(t, v * scale, "x", ms=3, color="tab:red", label="fused, paper's stack")
            t, v = series("fused board", key)
            ax.plot(t, v * scale, "-", lw=1.0, color="tab:blue", label="fused, perch board")
            t, v = series("truth", key)
            ax.plot(t, v * scale, "-", lw=1.2, color="black", label="truth")
            label = key.rsplit("_", 1)[0]
            ax.set_ylabel(f"{label} ({unit})")
            if part == "euler" and key != "yaw_rad":
                ax.set_ylim(-45, 45)
        axes[-1].set_xlabel("t (s)")
        axes[0].legend(fontsize=7, ncol=4, loc="upper right")
        what = ("pattern position in s" if part == "position"
                else "UAV roll, pitch relative to the pattern; pattern yaw in s")
        fig.suptitle(f"{name}: {what}")
        path = out_dir / f"{name}_{part}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    keys = ["t_s", "source", "x_m", "y_m", "z_m", "yaw_rad", "roll_rad", "pitch_rad",
            "tilt_deg", "rejected", "in_view"]
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in keys})


def pose_reliability(out_dir: Path, quick: bool = False) -> dict[str, Any]:
    """Section 5.2, figures 10 and 11: ``fig10_position.png``, ``fig10_euler.png``,
    the same for fig11, ``frames_<fig>.csv`` (one row per estimate), ``rms.md`` and
    ``summary.json`` (the RMS tables, per motion)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    views = ViewRenderer()
    motions = ([motion_fig10(2.0, 20.0), motion_fig11(2.0, 20.0)] if quick
               else [motion_fig10(), motion_fig11()])
    summary: dict[str, Any] = {"outlier_tilt_deg": OUTLIER_TILT_DEG, "motions": {}}
    text = ["# Pose estimation reliability (section 5.2, figures 10 and 11)", ""]
    for motion in motions:
        rows = _run_motion(motion, views)
        _write_csv(rows, out_dir / f"frames_{motion.name}.csv")
        _plot_motion(rows, motion.name, out_dir)
        table = _rms_table(rows)
        in_view = sum(r.get("in_view", 0) for r in rows if r["source"] == "truth")
        summary["motions"][motion.name] = {"frames": len(motion.t_s), "in_view": in_view,
                                           "rms": table}
        text += [_format_rms(f"{motion.name} ({len(motion.t_s)} frames, pattern fully in "
                             f"view in {in_view})", table), ""]
    (out_dir / "rms.md").write_text("\n".join(text), encoding="utf-8")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                          encoding="utf-8")
    return summary


# --------------------------------------------------------------------------- detection range


def detection_range(out_dir: Path, quick: bool = False) -> dict[str, Any]:
    """Section 5.2's range: ``range.md``, ``range.png`` (fraction of frames with a pose
    against the height) and ``summary.json`` (``lowest_m``, ``highest_m``: the range
    with a pose in at least 90 % of frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .bench import RANGE_HEIGHTS_M, format_range

    out_dir.mkdir(parents=True, exist_ok=True)
    views = ViewRenderer()
    heights = (0.2, 0.25, 1.0, 4.0, 12.0) if quick else RANGE_HEIGHTS_M
    rows = measure_detection_range(views, 3 if quick else 20, heights)
    low, high = detection_limits(rows)
    (out_dir / "range.md").write_text(format_range(rows) + "\n", encoding="utf-8")
    fig, ax = plt.subplots(figsize=(6.4, 3.4), layout="constrained")
    ax.plot([r.height_m for r in rows], [100 * r.fraction for r in rows], "o-",
            label="perch: frames with a pose")
    ax.plot([r.height_m for r in rows], [100 * r.baseline_with_marker / r.frames for r in rows],
            "s--", label="plain OpenCV: frames with a marker")
    ax.axhline(90, color="gray", ls=":")
    ax.axvspan(0.23, 4.0, color="tab:green", alpha=0.1, label="paper: 0.23 to 4 m")
    ax.set_xscale("log")
    ax.set_xlabel("height above the pattern (m)")
    ax.set_ylabel("% of frames")
    ax.legend(fontsize=8)
    fig.savefig(out_dir / "range.png", dpi=110)
    plt.close(fig)
    summary = {"lowest_m": low, "highest_m": high, "paper_lowest_m": 0.23,
               "paper_highest_m": 4.0,
               "rows": [dataclasses.asdict(r) | {"fraction": r.fraction} for r in rows]}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                          encoding="utf-8")
    return summary


# --------------------------------------------------------------------------- flights

#: (scenario, what it reproduces); quick runs cut all but real-land to this many sim seconds.
FLIGHTS = (("paper", "section 5.3, figure 12: simulated following and landing"),
           ("real-follow", "section 5.4, figure 15: follow from 3.5 m down to 2 m, with wind"),
           ("real-land", "section 5.4, figure 17: land from 2 m off-centre, with wind"))
_QUICK_CUT_S = 6.0


def flights(out_dir: Path, quick: bool = False) -> dict[str, Any]:
    """Sections 5.3 and 5.4 in the simulator: one folder per scenario with the
    simulator's outputs (``figure.png`` like figures 12, 15 and 17, logs,
    ``metrics.json``), ``flights.md`` and ``summary.json`` (the metrics)."""
    from perch.sim.outputs import write_outputs
    from perch.sim.runner import run_scenario
    from perch.sim.scenario import load_scenario

    out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {}
    lines = ["# Following and landing in the simulator (sections 5.3, 5.4)", "",
             "| scenario | reproduces | landed on platform | touchdown error (cm) | "
             "yaw error (deg) | follow RMS / max (m) | longest loss (s) | sim time (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, what in FLIGHTS:
        scenario = load_scenario(name)
        if quick and name != "real-land":
            scenario = dataclasses.replace(scenario, duration_s=_QUICK_CUT_S)
        result = run_scenario(scenario)
        write_outputs(result, out_dir / name)
        m = result.metrics.to_dict()
        summary[name] = m

        def f(key: str, scale: float = 1.0, digits: int = 2, m: dict[str, Any] = m) -> str:
            v = m.get(key)
            return "n/a" if v is None else f"{v * scale:.{digits}f}"

        lines.append(f"| {name} | {what} | {'yes' if m['landed_on_platform'] else 'no'} | "
                     f"{f('touchdown_error_m', 100, 1)} | "
                     f"{f('touchdown_yaw_error_rad', 180 / math.pi)} | "
                     f"{f('follow_rms_error_m', 1, 3)} / {f('follow_max_error_m', 1, 3)} | "
                     f"{f('longest_loss_s')} | {f('sim_time_s', 1, 1)} |")
    (out_dir / "flights.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                          encoding="utf-8")
    return summary


# --------------------------------------------------------------------------- registry

#: Experiment name -> (function, one-line description).
EXPERIMENTS: dict[str, tuple[Callable[[Path, bool], dict[str, Any]], str]] = {
    "pose": (pose_reliability, "pose estimation reliability (section 5.2, figures 10, 11)"),
    "range": (detection_range, "detection range (section 5.2)"),
    "flights": (flights, "following and landing in the simulator (figures 12, 15, 17)"),
}


def _flight_output_names() -> tuple[str, ...]:
    from perch.sim.outputs import OUTPUT_NAMES as SIM_OUTPUT_NAMES

    return ("flights.md", "summary.json",
            *(f"{scenario}/{file}" for scenario, _ in FLIGHTS for file in SIM_OUTPUT_NAMES))


def output_names(name: str) -> tuple[str, ...]:
    """Every file experiment ``name`` writes in its folder (the overwrite rule,
    :mod:`perch.commands.outputs`, removes exactly these)."""
    if name == "pose":
        return (*(f"{motion}_{part}.png" for motion in ("fig10", "fig11")
                  for part in ("position", "euler")),
                "frames_fig10.csv", "frames_fig11.csv", "rms.md", "summary.json")
    if name == "range":
        return ("range.md", "range.png", "summary.json")
    if name == "flights":
        return _flight_output_names()
    raise ValueError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}")


def run_experiment(name: str, out_dir: Path, quick: bool = False) -> dict[str, Any]:
    """Run one experiment of :data:`EXPERIMENTS` into ``out_dir / name``."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}")
    cv2.setNumThreads(1)
    return EXPERIMENTS[name][0](out_dir / name, quick)
