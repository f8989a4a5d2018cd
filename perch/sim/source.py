"""The simulator's camera as a source: frames rendered from a pose callback.

Frame ``k`` is taken at ``t_s = start_s + k / rate_hz`` on the simulator's
clock (``clock == "sim"``); ``pose_at(t_s)`` returns the UAV body pose
``T_w_b`` (FLU, 4x4, world ENU) and the pattern pose ``T_w_p`` (or None for
no platform in view) at that time, and the frame is
:meth:`perch.sim.render.Renderer.render_from_body` of them. Reads return at
once (simulated time is not paced by the wall clock); ``n_frames`` ends the
stream.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from perch.sim.render import Renderer
from perch.sources.base import CorruptFrameError, RawFrame, SourceBase

__all__ = ["PoseCallback", "SimulatedSource"]

#: ``pose_at(t_s) -> (T_w_b, T_w_p or None)``, world ENU, body FLU, metres.
PoseCallback = Callable[[float], tuple[ArrayLike, ArrayLike | None]]


class SimulatedSource(SourceBase):
    """Rendered camera frames (see the module docstring).

    renderer : the camera renderer (its camera model gives the size).
    pose_at : the poses at a time.
    rate_hz : camera frame rate.
    start_s : time of frame 0.
    n_frames : frames before the end of the stream (None: endless).
    noise_sigma : sensor noise, gray levels; drawn from ``rng`` (required when > 0).
    """

    def __init__(self, renderer: Renderer, pose_at: PoseCallback, rate_hz: float, *,
                 start_s: float = 0.0, n_frames: int | None = None, noise_sigma: float = 0.0,
                 rng: np.random.Generator | None = None, name: str = "simulated camera") -> None:
        super().__init__(name, size=(renderer.camera.width_px, renderer.camera.height_px),
                         rate_hz=rate_hz, clock="sim")
        if n_frames is not None and n_frames < 0:
            raise ValueError(f"{name}: n_frames must be >= 0, got {n_frames!r}")
        if noise_sigma > 0 and rng is None:
            raise ValueError(f"{name}: noise_sigma > 0 needs an rng (np.random.default_rng)")
        self.renderer = renderer
        self.pose_at = pose_at
        self.start_s = float(start_s)
        self.n_frames = n_frames
        self.noise_sigma = float(noise_sigma)
        self.rng = rng
        self._k = 0

    def _next(self, timeout_s: float) -> RawFrame | None:
        if self.n_frames is not None and self._k >= self.n_frames:
            return None
        k = self._k
        self._k += 1
        assert self._rate_hz is not None
        t_s = self.start_s + k / self._rate_hz
        T_w_b, T_w_p = self.pose_at(t_s)
        try:
            image = self.renderer.render_from_body(T_w_b, T_w_p, rng=self.rng,
                                                   noise_sigma=self.noise_sigma)
        except ValueError as exc:  # a bad pose from the callback
            raise CorruptFrameError(f"{self.name} (frame {k}, t {t_s:.3f} s): "
                                    f"cannot render: {exc}") from None
        return RawFrame(image, t_s, k)
