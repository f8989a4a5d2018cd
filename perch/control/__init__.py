"""Speed set-point generation (paper section 4.2): trajectories, PI control, the generator.

- :mod:`perch.control.config`: :class:`ControlConfig`, every parameter, validated, from a file.
- :mod:`perch.control.trajectory`: synchronized symmetric trapezoids in the pattern frame.
- :mod:`perch.control.pi`: :class:`DiscretePI`, explicit ``dt_s``, anti-windup, saturation.
- :mod:`perch.control.latency`: bring an estimate from its capture time up to now.
- :mod:`perch.control.target`: the pattern's own motion, estimated; the feed-forward it gives.
- :mod:`perch.control.generator`: :class:`SetpointGenerator`, the object a mission uses.

Frames, signs, errata and policies: ``docs/control.md``.
"""

from perch.control.config import (
    AXES,
    PAPER_LOOP_RATE_HZ,
    AxisConfig,
    ControlConfig,
    ControlConfigError,
    TargetConfig,
    ki_per_s2_from_per_sample,
    load_control_config,
)
from perch.control.generator import GeneratorOutput, GeneratorStatus, SetpointGenerator
from perch.control.latency import VelocityHistory, propagate
from perch.control.pi import DiscretePI, PIStep
from perch.control.target import TargetEstimator, TargetMotion, TargetUpdate, carried_velocity_s
from perch.control.trajectory import (
    Trajectory,
    TrajectoryArrays,
    TrajectorySample,
    plan,
    synchronize,
    trapezoid_times,
)

__all__ = [
    "AXES",
    "PAPER_LOOP_RATE_HZ",
    "AxisConfig",
    "ControlConfig",
    "ControlConfigError",
    "DiscretePI",
    "GeneratorOutput",
    "GeneratorStatus",
    "PIStep",
    "SetpointGenerator",
    "TargetConfig",
    "TargetEstimator",
    "TargetMotion",
    "TargetUpdate",
    "Trajectory",
    "TrajectoryArrays",
    "TrajectorySample",
    "VelocityHistory",
    "carried_velocity_s",
    "ki_per_s2_from_per_sample",
    "load_control_config",
    "plan",
    "propagate",
    "synchronize",
    "trapezoid_times",
]
