"""What a simulation run produces: the labelled result and its tables.

:class:`SimResult` holds the time series (``log``, one row per control step, columns
:data:`LOG_COLUMNS`), the estimator's frames (``frames``, :data:`FRAME_COLUMNS`), the
events, the fired timeline entries and the typed :class:`~perch.sim.metrics.SimMetrics`;
:class:`FrameRecord` is one consumed frame as handed to a run's ``on_frame``. Every mode
(``perch sim``, live, MAVLink loopback, an external vehicle) returns these same types
(the columns are documented in ``docs/simulator.md``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.messages import Attitude, RelativePose
from perch.sim.metrics import SimMetrics
from perch.sim.scenario import Scenario
from perch.vision import FrameResult

__all__ = [
    "FRAME_COLUMNS",
    "LOG_COLUMNS",
    "FrameRecord",
    "Phase",
    "SimEvent",
    "SimResult",
    "Table",
]


class Table:
    """Named columns of equal length (NumPy arrays): ``table["t_s"]``, ``len(table)``.

    Numeric columns are float64 (NaN where a value does not exist), text
    columns are arrays of ``str`` objects. Column order is kept.
    """

    def __init__(self, columns: Mapping[str, NDArray[Any]]) -> None:
        lengths = {len(v) for v in columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns differ in length: {sorted(lengths)}")
        self.columns: dict[str, NDArray[Any]] = dict(columns)

    @classmethod
    def from_rows(cls, names: tuple[str, ...], rows: list[tuple[Any, ...]]) -> Table:
        columns: dict[str, NDArray[Any]] = {}
        for i, name in enumerate(names):
            values = [row[i] for row in rows]
            if values and all(isinstance(v, str) for v in values):
                columns[name] = np.array(values, dtype=object)
            else:
                columns[name] = np.array([np.nan if v is None else float(v) for v in values],
                                         dtype=np.float64)
        return cls(columns)

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.columns[name]

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def equals(self, other: Table) -> bool:
        """Same columns and values (NaN equal to NaN)."""
        if self.names != other.names:
            return False
        for name, a in self.columns.items():
            b = other.columns[name]
            if a.dtype == object or b.dtype == object:
                if a.shape != b.shape or not all(x == y for x, y in zip(a, b, strict=True)):
                    return False
            elif not np.array_equal(a, b, equal_nan=True):
                return False
        return True


@dataclass(frozen=True)
class SimEvent:
    """Something that happened: ``source`` is ``timeline``, ``controller``,
    ``autopilot`` or ``world``."""

    t_s: float
    source: str
    text: str


@dataclass(frozen=True)
class Phase:
    """A fired timeline entry: its time, label and description (figure marks)."""

    t_s: float
    label: str
    text: str


@dataclass(frozen=True)
class FrameRecord:
    """One frame the estimator consumed, as handed to ``on_frame``.

    image : the rendered gray image (H, W) uint8 (what the estimator saw).
    attitude : the attitude paired with it (None: missing, no estimate).
    t_capture_s, t_delivered_s : capture time and time the estimate reached the
        controller.
    truth : true ``T_p_s`` (UAV in the pattern frame) at the capture time.
    state : the controller's state when the frame was delivered.
    """

    t_capture_s: float
    t_delivered_s: float
    image: NDArray[np.uint8]
    result: FrameResult | None
    attitude: Attitude | None
    truth: RelativePose
    state: str
    camera: CameraModel


@dataclass(frozen=True)
class SimResult:
    """Everything a run produced (columns documented in ``docs/simulator.md``)."""

    scenario: Scenario
    seed: int
    log: Table
    frames: Table
    events: tuple[SimEvent, ...]
    phases: tuple[Phase, ...]
    metrics: SimMetrics
    wall_time_s: float
    sim_time_s: float
    landing_yaw_rad: float | None = None
    #: ``timing_s``: wall-clock seconds by part (setup, render, estimator, controller, other;
    #: with ``render_ahead`` the render's seconds ran beside the loop, so ``other`` is the
    #: wall time less the other parts only).
    extra: dict[str, Any] = field(default_factory=dict)


#: Columns of :attr:`SimResult.log` (one row per control step), in order.
LOG_COLUMNS: tuple[str, ...] = (
    "t_s", "phase", "mode", "state", "action", "flight_mode",
    "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_wz_rad_s",
    "cmd_x_m", "cmd_y_m", "cmd_z_m", "cmd_yaw_rad",
    "true_x_m", "true_y_m", "true_z_m", "true_yaw_rad",
    "est_t_s", "est_x_m", "est_y_m", "est_z_m", "est_yaw_rad", "est_age_s",
    "uav_x_w_m", "uav_y_w_m", "uav_z_w_m", "uav_yaw_w_rad",
    "uav_vx_w_m_s", "uav_vy_w_m_s", "uav_vz_w_m_s",
    "roll_rad", "pitch_rad", "altitude_m",
    "robot_x_w_m", "robot_y_w_m", "robot_heading_w_rad", "robot_speed_m_s",
    "robot_yaw_rate_rad_s",
    "wind_x_w_m_s", "wind_y_w_m_s", "wind_z_w_m_s",
    "following",
)

#: Columns of :attr:`SimResult.frames` (one row per consumed frame), in order.
FRAME_COLUMNS: tuple[str, ...] = (
    "t_capture_s", "t_delivered_s", "detected", "n_markers", "marker_ids",
    "est_x_m", "est_y_m", "est_z_m", "est_yaw_rad",
    "true_x_m", "true_y_m", "true_z_m", "true_yaw_rad",
    "reprojection_error_px", "blur_px", "attitude_missing", "in_window",
)
