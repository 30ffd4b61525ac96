"""Simulated microscopes: render what microscope 1, 2 or 3 sees at the platform's true pose.

Timing (on the rig clock, see :mod:`microvis_rs.clock`): each camera exposes frames at ``fps``
for ``exposure_us``, free-running on a fixed grid from the moment it opens, or software-triggered
(an exposure starts at the request, at most ``fps`` times a second). A grab returns the next frame
whose exposure starts at or after the request, once it is read out: ``exposure_end + 1/fps``, so it
waits up to one frame period, the exposure and the readout. The image integrates the true pose
over the exposure: the pose is sampled :data:`EXPOSURE_SAMPLES` times during it and, when the part
moves by more than :data:`BLUR_STEP_PX` in the image, sub-frames at interpolated poses are averaged
(motion blur); at rest one frame is rendered, at the cost of a frame without timing.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

from ..clock import WALL_CLOCK, RigClock
from ..io.frames import Frame
from .pose_channel import PoseSample
from .scene import Scene

#: The paper's cameras, Point Grey Grasshopper GRAS-50S5M-C (Sony ICX625 CCD, 2448 x 2048,
#: IEEE 1394b): 15 fps at full resolution, the rate Point Grey lists for the model (taken from the
#: product listing as commonly quoted, not checked against a datasheet here: an assumption).
GRAS_50S5M_FPS = 15.0
#: Assumption: a 10 ms exposure (the example of rigs/sim.toml; the paper gives none).
DEFAULT_EXPOSURE_US = 10_000.0
#: Poses sampled over each exposure (evenly, first and last at its start and end).
EXPOSURE_SAMPLES = 9
#: Sub-frames of a moving exposure are spaced by at most this image motion...
BLUR_STEP_PX = 0.25
#: ...and at most this many (an odd number: the middle one carries the frame's noise).
MAX_SUBFRAMES = 41
TRIGGERS = ("free", "software")


def _shape_points(shape: Any) -> np.ndarray:
    """Points that follow a shape: a polygon's vertices, an ellipse's centre and axis ends."""
    arr = np.asarray(shape, dtype=float)
    if arr.ndim == 2:
        return arr
    xc, yc, a, b, theta = arr
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[xc, yc], [xc + a * c, yc + a * s], [xc - b * s, yc + b * c]])


def _motion_bound_px(scene: Scene, index: int, poses: np.ndarray) -> float:
    """An upper bound of the image motion between the first and any later pose: twice the
    microscope's largest pixel scale (margin for the homography's perspective row) times the
    largest displacement of a point of the part (translation plus rotation times a lever arm that
    reaches every point of it from the pivot)."""
    spread = poses - poses[0]
    scale = 2.0 * float(np.linalg.norm(scene.microscopes[index - 1].homography[:2, :2], 2))
    lever = float(
        np.linalg.norm(scene.target_centre)
        + np.linalg.norm(scene.pivot)
        + scene.cylinder_length_mm
        + scene.cylinder_diameter_mm
    )
    reach = np.linalg.norm(spread[:, :3], axis=1) + lever * np.radians(np.linalg.norm(spread[:, 3:], axis=1))
    return scale * float(np.max(reach))


def image_motion_px(scene: Scene, index: int, poses: np.ndarray) -> float:
    """How far (px) any shape point of view ``index`` moves between the first and any later pose;
    below :data:`BLUR_STEP_PX`, a cheap upper bound of it (e.g. the servo's settling tail)."""
    bound = _motion_bound_px(scene, index, poses)
    if bound < BLUR_STEP_PX:
        return bound
    first = [_shape_points(s) for _, s in scene.shapes(index, poses[0])[1]]
    motion = 0.0
    for pose in poses[1:]:
        for p0, (_, shape) in zip(first, scene.shapes(index, pose)[1], strict=True):
            motion = max(motion, float(np.max(np.hypot(*(_shape_points(shape) - p0).T))))
    return motion


def _quantise(values: np.ndarray, bits: int) -> np.ndarray:
    """As the renderer does: clamp to ``0..2^bits-1`` and round half up."""
    top = float(2**bits - 1)
    return np.floor(np.clip(values, 0.0, top) + 0.5).astype(np.uint8 if bits == 8 else np.uint16)


class SimCamera:
    """A camera of the simulated rig.

    ``pose_source()`` returns the platform's true pose ``[tx, ty, tz, rx, ry, rz]`` (mm, deg),
    e.g. ``HexapodEmulator.true_pose``, or a :class:`~.pose_channel.PoseSample` (e.g.
    ``HexapodEmulator.pose_sample`` or ``PoseClient.sample`` for an emulator in another process),
    whose pivot then replaces the scene's; the camera knows nothing else about the hexapod.
    ``clock`` is the rig's clock (the pose source's time must be on it); ``fps``, ``exposure_us``
    and ``trigger`` (``"free"`` or ``"software"``) set the timing of the module doc.
    ``exact_instants``: ``pose_source(t)`` takes the rig-clock instant to sample (e.g.
    ``HexapodEmulator.true_pose``, which keeps its recent past), so each exposure's poses are
    sampled at their instants however late the camera's thread runs (on the wall clock, a busy
    process wakes it late, and cameras grabbed on separate threads would see a moving part at
    different poses); otherwise ``pose_source()`` is sampled when the thread runs.

    Fault injection: each grab is dropped with probability ``drop_rate`` (the grab then waits
    ``timeout_s`` and raises ``TimeoutError``, like a real camera whose frame never arrives);
    ``delay_s`` is added to every frame's delivery. ``vibration`` = (translation sigma mm, rotation
    sigma deg) adds a random pose jitter per frame. Frames get consecutive indices from 0 and the
    rig-clock time of their delivery as ``timestamp``; ``meta`` holds ``exposure_start`` and
    ``exposure_end`` (rig clock), the mean rendered ``pose``, ``motion_px`` (image motion during
    the exposure), ``subframes`` and ``render_s``.
    """

    def __init__(
        self,
        scene: Scene,
        index: int,
        pose_source: Callable[..., Sequence[float] | PoseSample],
        *,
        seed: int = 0,
        drop_rate: float = 0.0,
        delay_s: float = 0.0,
        vibration: tuple[float, float] = (0.0, 0.0),
        noise: bool = True,
        clock: RigClock = WALL_CLOCK,
        fps: float = GRAS_50S5M_FPS,
        exposure_us: float = DEFAULT_EXPOSURE_US,
        trigger: str = "free",
        exact_instants: bool = False,
    ) -> None:
        if index not in (1, 2, 3):
            raise ValueError(f"index: expected a microscope number 1, 2 or 3, got {index!r}")
        if not callable(pose_source):
            raise TypeError("pose_source: expected a callable returning a pose")
        if not 0.0 <= drop_rate <= 1.0:
            raise ValueError(f"drop_rate: expected a probability in [0, 1], got {drop_rate!r}")
        if not (delay_s >= 0.0 and np.isfinite(delay_s)):
            raise ValueError(f"delay_s: expected a finite delay >= 0, got {delay_s!r}")
        vib = np.asarray(vibration, dtype=float)
        if vib.shape != (2,) or not np.all(np.isfinite(vib)) or np.any(vib < 0):
            raise ValueError(f"vibration: expected (translation_mm, rotation_deg) >= 0, got {vibration!r}")
        if trigger not in TRIGGERS:
            raise ValueError(f"trigger: expected one of {TRIGGERS}, got {trigger!r}")
        if not isinstance(clock, RigClock):
            raise TypeError("clock: expected a RigClock (microvis_rs.clock)")
        self.scene = scene
        self.index = index
        self.address = f"sim://{index}"
        self._pose_source = pose_source
        self.exact_instants = bool(exact_instants)
        self._seed = seed
        self.drop_rate = drop_rate
        self.delay_s = delay_s
        self.vibration = (float(vib[0]), float(vib[1]))
        self.noise = noise
        self.clock = clock
        self.trigger = trigger
        self._fps = self._exposure_s = 0.0
        self.fps = fps
        self.exposure_us = exposure_us
        self._rng = np.random.default_rng([seed, index])
        self._next_index = 0
        self._last_start = -math.inf
        self._lock = threading.Lock()
        self._closed = False

    # -- timing -----------------------------------------------------------------------------
    @property
    def fps(self) -> float:
        return self._fps

    @fps.setter
    def fps(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{self.address}: fps: expected a positive frame rate, got {value!r}")
        if self._exposure_s * value > 1.0:
            raise ValueError(
                f"{self.address}: fps {value} leaves no room for the {self.exposure_us} us exposure"
            )
        self._fps = value

    @property
    def exposure_us(self) -> float:
        return self._exposure_s * 1e6

    @exposure_us.setter
    def exposure_us(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{self.address}: exposure_us: expected a positive exposure, got {value!r}")
        if value * 1e-6 * self._fps > 1.0:
            raise ValueError(
                f"{self.address}: exposure_us {value} is longer than the frame period at {self._fps} fps"
            )
        self._exposure_s = value * 1e-6

    @property
    def readout_s(self) -> float:
        """Assumption: the CCD's readout is what limits its full-resolution rate, so a frame is read
        out one frame period after its exposure ends (the 1394b transfer overlaps it)."""
        return 1.0 / self._fps

    def _exposure_start(self, requested: float) -> float:
        """The start of the next exposure at or after ``requested`` (never one already used)."""
        period = 1.0 / self._fps
        if self.trigger == "software":
            start = max(requested, self._last_start + period)
        else:
            # on the grid k / fps of the rig clock, shared by the cameras of a rig (Grasshoppers on
            # one 1394b bus synchronise automatically)
            start = math.ceil(requested * self._fps - 1e-9) * period
            if start <= self._last_start:
                start = self._last_start + period
        self._last_start = start
        return start

    def _sample(self, instant: float) -> tuple[float, np.ndarray, PoseSample | None]:
        sample = self._pose_source(instant) if self.exact_instants else self._pose_source()
        if isinstance(sample, PoseSample):
            return sample.time, np.asarray(sample.pose, dtype=float).reshape(6), sample
        return (
            (instant if self.exact_instants else self.clock.now()),
            np.asarray(sample, dtype=float).reshape(6),
            None,
        )

    def _render(self, scene: Scene, times: np.ndarray, poses: np.ndarray, seed: int) -> tuple[Any, dict]:
        span = float(times[-1] - times[0])
        if span > self._exposure_s > 0.0:
            # The samples came late (a busy process on the wall clock): keep their mean pose but
            # scale their spread to the exposure, so the blur is velocity x exposure, not x delay.
            mid = poses.mean(axis=0)
            poses = mid + (poses - mid) * (self._exposure_s / span)
            times = times[0] + (times - times[0]) * (self._exposure_s / span)
        motion = image_motion_px(scene, self.index, poses)
        if motion < BLUR_STEP_PX:
            pose = poses.mean(axis=0)
            image = scene.render(self.index, pose, seed=seed, noise=self.noise)
            return image, {"pose": pose, "motion_px": motion, "subframes": 1}
        count = min(MAX_SUBFRAMES, 2 * math.ceil(motion / (2 * BLUR_STEP_PX)) + 1)
        # sub-frames at the centres of equal slices of the exposure, poses interpolated in time
        at = times[0] + (np.arange(count) + 0.5) / count * (times[-1] - times[0])
        sub = np.stack([np.interp(at, times, poses[:, j]) for j in range(6)], axis=1)
        total = np.zeros((scene.height, scene.width))
        middle = None
        for i, pose in enumerate(sub):
            clean = scene.render(self.index, pose, noise=False, float_output=True)
            total += clean
            if i == count // 2:
                middle = clean
        total /= count
        if self.noise:  # the noise of one frame (at the mid-exposure pose) on the integrated image
            total += scene.render(self.index, sub[count // 2], seed=seed, float_output=True) - middle
        return _quantise(total, scene.bits), {
            "pose": sub.mean(axis=0),
            "motion_px": motion,
            "subframes": count,
        }

    def _request(self, requested: float, timeout_s: float) -> _Exposure:
        if self._closed:
            raise RuntimeError(f"{self.address}: camera is closed")
        if not (timeout_s >= 0.0 and np.isfinite(timeout_s)):
            raise ValueError(f"timeout_s: expected a finite timeout >= 0, got {timeout_s!r}")
        with self._lock:
            frame_index = self._next_index
            self._next_index += 1
            dropped = self._rng.random() < self.drop_rate
            jitter = np.concatenate(
                [self._rng.normal(0, self.vibration[0], 3), self._rng.normal(0, self.vibration[1], 3)]
            )
            start = self._exposure_start(requested)
        return _Exposure(self, frame_index, dropped, jitter, requested, start, start + self._exposure_s)

    #: The continuous servo's feeder asks for this many frames ahead (servo/continuous.py): a grab
    #: exposes the next frame after the request, so one asked for only once the last is read out
    #: would skip a frame of the grid.
    grabs_in_flight = 2

    def grab(self, timeout_s: float = 1.0) -> Frame:
        """The next frame exposed after this call (see the module doc), at its delivery time."""
        return grab_together([self], timeout_s)[0]

    #: How :class:`~microvis_rs.servo.HexapodRig` grabs its three cameras in one go.
    @staticmethod
    def group_grab(cameras: Sequence[SimCamera], timeout_s: float = 1.0) -> list[Frame]:
        return grab_together(cameras, timeout_s)

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> SimCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Exposure:
    """One requested frame of one camera: its exposure window and the poses sampled in it."""

    def __init__(
        self,
        camera: SimCamera,
        index: int,
        dropped: bool,
        jitter: np.ndarray,
        requested: float,
        start: float,
        end: float,
    ) -> None:
        self.camera, self.index, self.dropped, self.jitter = camera, index, dropped, jitter
        self.requested, self.start, self.end = requested, start, end
        self.instants = np.linspace(start, end, EXPOSURE_SAMPLES)
        self.times: list[float] = []
        self.poses: list[np.ndarray] = []
        self.scene = camera.scene
        self.meta: dict[str, Any] = {}

    def sample(self, instant: float) -> None:
        t, pose, sample = self.camera._sample(instant)
        if sample is not None and not self.poses:
            if sample.pivot != self.scene.pivot:
                self.scene = replace(self.scene, pivot=sample.pivot)
            self.meta["pose_time"] = sample.time
        self.times.append(t)
        self.poses.append(pose)

    def develop(self) -> tuple[Any, dict[str, Any]]:
        camera = self.camera
        t0 = time.perf_counter()
        seed = camera._seed * 1_000_003 + self.index
        image, rendered = camera._render(
            self.scene, np.array(self.times), np.array(self.poses) + self.jitter, seed
        )
        rendered["render_s"] = time.perf_counter() - t0
        return image, rendered

    @property
    def delivery(self) -> float:
        return self.end + self.camera.readout_s + self.camera.delay_s


_RENDERERS: list[ThreadPoolExecutor] = []
_RENDERERS_LOCK = threading.Lock()


def _renderers() -> ThreadPoolExecutor:
    """The render threads, shared by every grab (starting threads per grab costs ms under load)."""
    with _RENDERERS_LOCK:
        if not _RENDERERS:
            _RENDERERS.append(ThreadPoolExecutor(3, thread_name_prefix="sim-render"))
        return _RENDERERS[0]


def grab_together(cameras: Sequence[SimCamera], timeout_s: float = 1.0) -> list[Frame]:
    """One frame from each camera, all requested now (a camera may appear more than once: its next
    frames). Poses are sampled and frames delivered in one time order, so that on a virtual clock no
    camera runs ahead of another's exposure; the images render in parallel. One shared clock."""
    if not cameras:
        raise ValueError("cameras: expected at least one camera")
    clock = cameras[0].clock
    if any(c.clock is not clock for c in cameras):
        raise ValueError("cameras: grabbed together, they must share one rig clock")
    requested = clock.now()
    exposures = [camera._request(requested, timeout_s) for camera in cameras]
    dropped = [x for x in exposures if x.dropped]
    if dropped:
        clock.sleep(timeout_s)
        raise TimeoutError(
            f"{dropped[0].camera.address}: no frame within {timeout_s} s (dropped frame {dropped[0].index})"
        )
    # Events in time order: the pose samples of every exposure, then each frame's delivery (its
    # image rendered in the background once its exposure is complete; the renderer releases the GIL).
    events = sorted(
        [(float(t), 0, i) for i, x in enumerate(exposures) for t in x.instants]
        + [(x.delivery, 1, i) for i, x in enumerate(exposures)]
    )
    frames: list[Frame | None] = [None] * len(exposures)
    pool = _renderers()
    developing: dict[int, Future[tuple[Any, dict[str, Any]]]] = {}
    for t, delivery, i in events:
        x = exposures[i]
        if not delivery:
            clock.sleep_until(t)
            x.sample(t)
            if len(x.poses) == len(x.instants):
                developing[i] = pool.submit(x.develop)
            continue
        # the render first, then the rest of the readout: on either clock the render is hidden
        # in the readout unless it takes longer
        image, rendered = developing[i].result()
        clock.sleep_until(t)
        frames[i] = Frame(
            image=image,
            timestamp=clock.now(),
            index=x.index,
            camera=x.camera.address,
            meta={
                **rendered,
                "exposure_start": x.start,
                "exposure_end": x.end,
                "requested": x.requested,
                **x.meta,
            },
        )
    return [f for f in frames if f is not None]
