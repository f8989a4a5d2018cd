"""``perch profile``: show what a set-point will do before flying it.

Plans the synchronized trapezoidal trajectory from one pose to another (the
UAV's stabilized frame in the pattern frame: x, y, height z in m, yaw in rad)
and plots position and speed against time per axis (like figure 8b of the
paper), or prints the profile sampled at the control rate as JSON.

Limits (each refused with exit status 2 and the reason): every position
coordinate within :data:`MAX_POSITION_M` and the yaw within :data:`MAX_YAW_RAD`
(far beyond any set-point the high-level controller accepts: 10 m off the
robot, 30 m high), a profile no longer than :data:`MAX_DURATION_S`, and at
most :data:`MAX_SAMPLES` samples at the control rate (a config with a tiny
``dt_s``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from perch.control import AXES, ControlConfig, ControlConfigError, Trajectory, load_control_config
from perch.control.trajectory import plan
from perch.geometry import wrap_angle
from perch.messages import RelativePose

__all__ = ["MAX_DURATION_S", "MAX_POSITION_M", "MAX_SAMPLES", "MAX_YAW_RAD", "parse_pose",
           "profile_json", "register", "run"]

#: Largest |x|, |y|, |z| (m) of a pose ``perch profile`` plans between.
MAX_POSITION_M = 1000.0
#: Largest |yaw| (rad) of a pose (yaw moves are wrapped to the short way anyway).
MAX_YAW_RAD = 1000.0
#: Longest profile (s) ``perch profile`` computes: an hour of flight.
MAX_DURATION_S = 3600.0
#: Most samples at the control rate (``duration / dt_s``) it writes.
MAX_SAMPLES = 200_000


def parse_pose(text: str) -> RelativePose:
    """``"X,Y,Z,YAW"`` (m, m, m, rad; pattern frame) -> RelativePose; ValueError if not."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise ValueError(f"expected X,Y,Z,YAW (4 numbers), got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"expected X,Y,Z,YAW as numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"pose values must be finite, got {text!r}")
    for name, v in zip(("x", "y", "z"), values, strict=False):
        if abs(v) > MAX_POSITION_M:
            raise ValueError(f"{name} = {v:g} m is beyond the {MAX_POSITION_M:g} m limit, "
                             f"got {text!r}")
    if abs(values[3]) > MAX_YAW_RAD:
        raise ValueError(f"yaw = {values[3]:g} rad is beyond the {MAX_YAW_RAD:g} rad limit, "
                         f"got {text!r}")
    return RelativePose(*values)


def profile_json(trajectory: Trajectory, dt_s: float) -> dict[str, object]:
    """``{"duration": s, "samples": [{"t","x","y","z","yaw","vx","vy","vz","wz"}, ...]}``.

    Pattern frame; ``t`` from 0; yaw wrapped to (-pi, pi]; sampled every ``dt_s``
    and at the end.
    """
    times = trajectory.sample_times(dt_s)
    arrays = trajectory.evaluate(times)  # one vectorized evaluation, not one per sample
    pos, vel = arrays.position, arrays.velocity
    samples = [{"t": float(t - trajectory.t0_s), "x": float(p[0]), "y": float(p[1]),
                "z": float(p[2]), "yaw": float(wrap_angle(float(p[3]))), "vx": float(v[0]),
                "vy": float(v[1]), "vz": float(v[2]), "wz": float(v[3])}
               for t, p, v in zip(times, pos, vel, strict=True)]
    return {"duration": trajectory.duration_s, "samples": samples}


def plot_profile(trajectory: Trajectory, dt_s: float, out: Path, title: str) -> None:
    """Write a PNG: one row per axis, position (left) and speed (right) against time."""
    from matplotlib.figure import Figure

    t = trajectory.sample_times(min(dt_s, max(trajectory.duration_s, 1e-3) / 400))
    arrays = trajectory.evaluate(t)
    fig = Figure(figsize=(10, 9), layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    units = {"x": ("m", "m/s"), "y": ("m", "m/s"), "z": ("m", "m/s"), "yaw": ("rad", "rad/s")}
    for i, name in enumerate(AXES):
        pos_unit, vel_unit = units[name]
        axes[i, 0].plot(t - trajectory.t0_s, arrays.position[:, i], color=f"C{i}")
        axes[i, 0].set_ylabel(f"{name} ({pos_unit})")
        axes[i, 1].plot(t - trajectory.t0_s, arrays.velocity[:, i], color=f"C{i}")
        axes[i, 1].set_ylabel(f"v_{name} ({vel_unit})")
        for ax in axes[i]:
            ax.grid(True, alpha=0.3)
    axes[3, 0].set_xlabel("time (s)")
    axes[3, 1].set_xlabel("time (s)")
    axes[0, 0].set_title("position in the pattern frame")
    axes[0, 1].set_title("speed in the pattern frame")
    fig.suptitle(title)
    fig.savefig(out, dpi=100)


def run(args: argparse.Namespace) -> int:
    """The subcommand; returns the exit status (0 ok, 2 bad input, 1 cannot write)."""
    try:
        start, goal = parse_pose(args.from_pose), parse_pose(args.to_pose)
    except ValueError as exc:
        print(f"perch profile: error: {exc}", file=sys.stderr)
        return 2
    try:
        config = load_control_config(args.config) if args.config else ControlConfig()
    except (ControlConfigError, OSError) as exc:
        print(f"perch profile: error: config: {exc}", file=sys.stderr)
        return 2
    if args.out is None and not args.json:
        print("perch profile: error: give --out FILE.png, --json, or both", file=sys.stderr)
        return 2
    try:
        with np.errstate(all="ignore"):  # extreme limits: the ValueError says it, once
            trajectory = plan(start, goal, config.max_speed, config.max_accel)
    except ValueError as exc:
        print(f"perch profile: error: cannot plan this move: {exc}", file=sys.stderr)
        return 2
    if trajectory.duration_s > MAX_DURATION_S:
        print(f"perch profile: error: the profile lasts {trajectory.duration_s:.4g} s, more than "
              f"the {MAX_DURATION_S:g} s limit (a shorter move or higher speed limits)",
              file=sys.stderr)
        return 2
    if trajectory.duration_s / config.dt_s > MAX_SAMPLES:
        print(f"perch profile: error: {trajectory.duration_s:.4g} s at dt_s {config.dt_s:g} s is "
              f"more than {MAX_SAMPLES} samples (a larger dt_s in the config)", file=sys.stderr)
        return 2
    if args.out is not None:
        out = Path(args.out)
        if out.suffix.lower() != ".png":
            print(f"perch profile: error: --out must be a .png file, got {out}", file=sys.stderr)
            return 2
        title = (f"{tuple(round(v, 3) for v in start.as_dict().values())} -> "
                 f"{tuple(round(v, 3) for v in goal.as_dict().values())}: "
                 f"{trajectory.duration_s:.2f} s")
        try:
            plot_profile(trajectory, config.dt_s, out, title)
        except OSError as exc:
            print(f"perch profile: error: cannot write {out}: {exc}", file=sys.stderr)
            return 1
    if args.json:
        json.dump(profile_json(trajectory, config.dt_s), sys.stdout)
        sys.stdout.write("\n")
    else:
        peak = np.max(np.abs(trajectory.evaluate(trajectory.sample_times(config.dt_s)).velocity),
                      axis=0)
        print(f"duration {trajectory.duration_s:.3f} s; peak speeds "
              + ", ".join(f"{a} {v:.3f}" for a, v in zip(AXES, peak, strict=True))
              + f"; plot written to {args.out}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``perch profile`` to the CLI."""
    parser = subparsers.add_parser(
        "profile", help="plot or print the trajectory a set-point will produce",
        description="Plan the synchronized trapezoidal trajectory between two poses of the "
                    "UAV in the pattern frame (x, y, height z in metres, yaw in radians) and "
                    "plot position and speed per axis, or print it as JSON. Negative first "
                    "values need '=': --from=-1,0,2,0.",
    )
    parser.add_argument("--from", dest="from_pose", required=True, metavar="X,Y,Z,YAW",
                        help="start pose T_p_s (m, m, m, rad)")
    parser.add_argument("--to", dest="to_pose", required=True, metavar="X,Y,Z,YAW",
                        help="set-point T_p_s (m, m, m, rad), e.g. 0,0.5,3,1.5708")
    parser.add_argument("--out", metavar="FILE.png", help="write the plot here")
    parser.add_argument("--config", metavar="FILE",
                        help="control config (.yaml, .toml, .json); default: paper Table 2")
    parser.add_argument("--json", action="store_true",
                        help="print the profile sampled at the control rate as JSON")
    parser.set_defaults(func=run)
