"""The camera and the modelled companion computer: which frames are captured, rendered
and estimated, and when each estimate reaches the controller.

:class:`EstimatorPipeline` is the part of the simulation loop (:mod:`perch.sim.loop`)
between the vehicle and the controller:

- **Capture**: a frame every ``1 / camera.rate_hz``; only the frames the estimator
  consumes are rendered (:class:`~perch.sim.render.Renderer`, from the pose the vehicle
  part gives, with the motion blur of the exposure and :class:`NoiseBank` sensor noise).
- **Estimator timing**: busy ``1 / estimator.rate_hz`` per frame, it takes the newest
  frame once free (a frame is consumed when the estimator is free before the next frame
  arrives); each estimate reaches the controller ``estimator.delay_s`` after processing
  started and carries its image's capture time.
- **Estimator**: run through :meth:`perch.flight.loop.FlightLoop.process_frame` (the
  attitude at the capture time paired with the image, as on a real flight).
- **Rendering ahead** (``render_ahead``): a consumed frame's pixels are drawn on a
  thread of their own while the loop goes on (physics, control, the previous frame's
  estimator), since its estimate is due only ``estimator.delay_s`` later; everything the
  image depends on (the poses, the motion blur, the noise field's draw) is taken at the
  capture, on the loop's thread, so the image is the same bytes as drawn at once, and
  the run the same (OpenCV's warps release the GIL: on two cores the warps run beside
  the loop). The estimator waits for the image when it is not drawn yet.

Every consumed frame goes to the run's records (:class:`perch.sim.records.SimRecords`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.flight.loop import FrameEstimate
from perch.geometry import invert_transform
from perch.messages import PoseEstimate, RelativePose
from perch.pattern import Pattern
from perch.sim.ground import default_ground
from perch.sim.records import SimRecords
from perch.sim.render import Renderer
from perch.sim.robot import Robot
from perch.sim.scenario import Scenario
from perch.sim.world import World

if TYPE_CHECKING:
    from perch.sim.vehicle import SimVehicle

__all__ = ["EPS_S", "EstimatorPipeline", "NoiseBank", "image_motion_px"]

#: Tolerance of the loop's time comparisons (s).
EPS_S = 1e-9


def _project_w(camera: CameraModel, T_w_c: NDArray[np.float64],
               point_w: NDArray[np.float64]) -> NDArray[np.float64] | None:
    T_c_w = invert_transform(T_w_c)
    p_c = T_c_w[:3, :3] @ point_w + T_c_w[:3, 3]
    if p_c[2] <= 0.05:
        return None
    K = camera.camera_matrix
    return np.array([K[0, 0] * p_c[0] / p_c[2] + K[0, 2], K[1, 1] * p_c[1] / p_c[2] + K[1, 2]])


def _ground_under(T_w_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where the optical axis meets the ground (or a point 5 m along it)."""
    origin, axis = T_w_c[:3, 3], T_w_c[:3, 2]
    distance = origin[2] / -axis[2] if axis[2] < -0.1 else 5.0
    return np.asarray(origin + min(distance, 50.0) * axis)


def image_motion_px(camera: CameraModel, robot: Robot, T_w_b: NDArray[np.float64],
                    T_w_b_then: NDArray[np.float64], T_w_p: NDArray[np.float64],
                    exposure_s: float) -> tuple[float, float]:
    """Image motion (px) over an exposure, for the motion blur.

    The motion of the pattern centre (moving with the robot) between the body
    poses ``T_w_b_then`` (exposure start) and ``T_w_b`` (its end); of the ground
    under the camera when the pattern is out of view. (0, 0) if not projectable.
    """
    T_b_c = camera.T_b_c
    T_w_c, T_w_c_then = T_w_b @ T_b_c, T_w_b_then @ T_b_c
    point = T_w_p[:3, 3]
    now = _project_w(camera, T_w_c, point)
    if now is not None and 0 <= now[0] < camera.width_px and 0 <= now[1] < camera.height_px:
        vx, vy = robot.point_velocity_w(float(point[0]), float(point[1]))
        point_then = point - exposure_s * np.array([vx, vy, 0.0])
    else:
        point = _ground_under(T_w_c)
        now = _project_w(camera, T_w_c, point)
        point_then = point
    then = _project_w(camera, T_w_c_then, point_then)
    if now is None or then is None:
        return (0.0, 0.0)
    d = now - then
    return (float(d[0]), float(d[1]))


class NoiseBank:
    """Additive Gaussian sensor noise, fast: a few pre-drawn noise fields a little larger
    than the image, of which each frame takes one at a random shift (two saturating
    8-bit OpenCV operations per frame instead of drawing 400 000 normals). Fields and
    shifts come from ``rng``, so runs stay deterministic; frames are independent as far
    as a detector can tell.

    The noise is kept rounded to whole gray levels and split into its positive and
    negative parts (at most one of them is non-zero at a pixel), so that
    ``image + positive - negative`` with OpenCV's saturation is exactly the rounded,
    saturated ``image + noise``.

    sigma : standard deviation, gray levels; the result saturates at 0 and 255.
    """

    def __init__(self, sigma: float, height_px: int, width_px: int,
                 rng: np.random.Generator, fields: int = 4, margin_px: int = 64) -> None:
        self.shape = (height_px, width_px)
        self.margin = margin_px
        noise = np.rint(rng.standard_normal((fields, height_px + margin_px,
                                             width_px + margin_px)) * sigma)
        noise = np.clip(noise, -255, 255)
        self.positive = np.maximum(noise, 0).astype(np.uint8)
        self.negative = np.maximum(-noise, 0).astype(np.uint8)

    def add(self, image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """``image`` plus the noise of the next draw from ``rng`` (:meth:`draw`, :meth:`apply`)."""
        return self.apply(image, self.draw(rng))

    def draw(self, rng: np.random.Generator) -> tuple[int, int, int]:
        """The next frame's noise: (field, row shift, column shift), drawn from ``rng``."""
        k, dy, dx = (int(v) for v in rng.integers(0, (len(self.positive), self.margin,
                                                      self.margin)))
        return k, dy, dx

    def apply(self, image: NDArray[np.uint8], draw: tuple[int, int, int]) -> NDArray[np.uint8]:
        """``image`` plus the noise ``draw`` (from :meth:`draw`), saturated."""
        k, dy, dx = draw
        h, w = self.shape
        brighter = cv2.add(image, self.positive[k, dy:dy + h, dx:dx + w])
        return np.asarray(cv2.subtract(brighter, self.negative[k, dy:dy + h, dx:dx + w]),
                          dtype=np.uint8)


class EstimatorPipeline:
    """Capture, render and estimate at the scenario's camera and estimator rates.

    scenario : its ``camera`` (rate, noise, blur, exposure, ground) and ``estimator``
        (``rate_hz``, ``delay_s``).
    camera, pattern : the camera model and the pattern rendered on the platform.
    render : False renders black frames (no estimates): physics and control only.
    image_seed, ground_seed : the seeds of the image noise and the ground texture.
    world : its robot carries the pattern (read at every frame: the timeline may replace it).
    vehicle : where the camera is (:meth:`SimVehicle.camera_pose`, ``blur_px``).
    process : the estimator on one image at its capture time (``FlightLoop.process_frame``).
    records : where every consumed frame goes.
    timing : wall seconds spent, added to its ``"render"`` and ``"estimator"`` keys.
    render_ahead : draw each consumed frame's pixels on a thread of the pipeline's own
        while the loop goes on (module docstring; the same images): for a loop whose
        renderer reads nothing but the poses it is given (not a fleet's, which reads the
        other robots when it draws). :meth:`close` ends that thread.
    """

    def __init__(self, scenario: Scenario, camera: CameraModel, pattern: Pattern, render: bool,
                 image_seed: np.random.SeedSequence, ground_seed: np.random.SeedSequence,
                 world: World, vehicle: SimVehicle,
                 process: Callable[[NDArray[np.uint8], float], FrameEstimate],
                 records: SimRecords, timing: dict[str, float], *,
                 render_ahead: bool = False) -> None:
        sc = scenario
        self.scenario = scenario
        self.camera = camera
        self.world = world
        self.vehicle = vehicle
        self.process = process
        self.records = records
        self.timing = timing
        self.image_rng = np.random.default_rng(image_seed)
        self.noise = (NoiseBank(sc.camera.noise_sigma, camera.height_px, camera.width_px,
                                self.image_rng) if sc.camera.noise_sigma > 0 else None)
        texture_seed = (sc.camera.ground_seed if sc.camera.ground_seed is not None
                        else int(ground_seed.generate_state(1)[0] % (2**31)))
        self.renderer = Renderer(camera, pattern, default_ground(sc.camera.ground,
                                                                 texture_seed)) if render else None
        self.frame_period_s = 1.0 / sc.camera.rate_hz
        self.busy_s = 1.0 / sc.estimator.rate_hz
        self.delay_s = sc.estimator.delay_s
        #: When the modelled estimator is free again (s).
        self.est_free_t = -math.inf
        #: Frames being processed: (delivery time, capture time, image (or the image being
        #: drawn, with ``render_ahead``), truth, blur px).
        self.jobs: deque[tuple[float, float, NDArray[np.uint8] | Future[NDArray[np.uint8]],
                               RelativePose, float]] = deque()
        self.render_ahead = bool(render_ahead) and self.renderer is not None
        self._drawer: ThreadPoolExecutor | None = None
        #: The newest estimate not yet handed to the controller.
        self.mailbox: PoseEstimate | None = None
        #: The newest estimate delivered.
        self.newest: PoseEstimate | None = None

    def capture(self, t: float) -> None:
        """A camera frame at ``t``: consumed (and rendered) only if the estimator takes it."""
        if self.est_free_t >= t + self.frame_period_s - EPS_S:
            return  # still busy when the next frame arrives: this one is dropped
        start = max(t, self.est_free_t)
        self.est_free_t = start + self.busy_s
        deliver = start + self.delay_s
        T_w_b, truth = self.vehicle.camera_pose(t)
        if self.render_ahead:
            draw, blur = self._frame_inputs(t, T_w_b)
            if self._drawer is None:
                self._drawer = ThreadPoolExecutor(1, thread_name_prefix="perch-render")
            self.jobs.append((deliver, t, self._drawer.submit(self._timed_draw, draw), truth,
                              blur))
            return
        t0 = time.perf_counter()
        image, blur = self.render_frame(t, T_w_b)
        self.timing["render"] += time.perf_counter() - t0
        self.jobs.append((deliver, t, image, truth, blur))

    def render_frame(self, t: float,
                     T_w_b: NDArray[np.float64]) -> tuple[NDArray[np.uint8], float]:
        """The camera image from ``T_w_b`` at ``t`` (blurred, noisy as the scenario says)
        and its image motion (px); black without a renderer."""
        draw, blur = self._frame_inputs(t, T_w_b)
        return draw(), blur

    def _frame_inputs(self, t: float, T_w_b: NDArray[np.float64],
                      ) -> tuple[Callable[[], NDArray[np.uint8]], float]:
        """What the frame at ``t`` depends on, taken now (the robot's pose, the motion blur,
        the noise's draw from the image generator): a function that draws its image, and
        the blur's length (px)."""
        cam = self.scenario.camera
        renderer, noise = self.renderer, self.noise
        if renderer is None:
            shape = (self.camera.height_px, self.camera.width_px)
            return (lambda: np.zeros(shape, np.uint8)), 0.0
        T_w_p = self.world.robot.T_w_p()
        blur = (0.0, 0.0)
        if cam.motion_blur and cam.exposure_s > 0:
            blur = self.vehicle.blur_px(t, T_w_b, T_w_p, cam.exposure_s)
        noise_draw = None if noise is None else noise.draw(self.image_rng)
        # The simulator's poses are rigid by construction (T_w_b_from_attitude, the robot's
        # T_w_p); a non-finite one (an external vehicle's bad report) is checked, and named.
        finite = bool(np.isfinite(T_w_b).all() and np.isfinite(T_w_p).all())

        def draw() -> NDArray[np.uint8]:
            image = renderer.render_from_body(T_w_b, T_w_p, motion_blur_px=blur,
                                              exposure_gain=cam.exposure_gain,
                                              exposure_offset=cam.exposure_offset,
                                              poses_checked=finite)
            if noise is not None and noise_draw is not None:
                image = noise.apply(image, noise_draw)
            return image

        return draw, math.hypot(*blur)

    def _timed_draw(self, draw: Callable[[], NDArray[np.uint8]]) -> NDArray[np.uint8]:
        t0 = time.perf_counter()
        image = draw()
        self.timing["render"] += time.perf_counter() - t0  # this thread alone writes it then
        return image

    def close(self) -> None:
        """End the drawing thread (``render_ahead``; idempotent): frames still queued are
        drawn first."""
        if self._drawer is not None:
            self._drawer.shutdown(wait=True)
            self._drawer = None

    def due(self, t: float) -> bool:
        """An estimate is due by ``t``."""
        return bool(self.jobs) and self.jobs[0][0] <= t + EPS_S

    def deliver(self, t: float) -> None:
        """Run the estimator on every frame whose estimate is due by ``t``."""
        while self.jobs and self.jobs[0][0] <= t + EPS_S:
            deliver_t, t_capture, pending, truth, blur = self.jobs.popleft()
            image = pending.result() if isinstance(pending, Future) else pending
            t0 = time.perf_counter()
            frame = self.process(image, t_capture)
            self.timing["estimator"] += time.perf_counter() - t0
            est = frame.estimate
            if est is not None:
                self.mailbox = est
                self.newest = est
            self.records.frame(t_capture, deliver_t, image, frame, truth, blur)

    def take_estimate(self) -> PoseEstimate | None:
        """The newest estimate that arrived since the last call (None: none did)."""
        estimate, self.mailbox = self.mailbox, None
        return estimate
