"""Simulated microscopes: render what microscope 1, 2 or 3 sees at the platform's true pose."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..io.frames import Frame
from .pose_channel import PoseSample
from .scene import Scene


class SimCamera:
    """A camera of the simulated rig.

    ``pose_source()`` returns the platform's true pose ``[tx, ty, tz, rx, ry, rz]`` (mm, deg),
    e.g. ``HexapodEmulator.true_pose``, or a :class:`~.pose_channel.PoseSample` (e.g.
    ``HexapodEmulator.pose_sample`` or ``PoseClient.sample`` for an emulator in another process),
    whose pivot then replaces the scene's and whose time goes to ``meta["pose_time"]``; the camera
    knows nothing else about the hexapod.

    Fault injection: each grab is dropped with probability ``drop_rate`` (the grab then waits
    ``timeout_s`` and raises ``TimeoutError``, like a real camera whose frame never arrives);
    ``delay_s`` is added before every frame. ``vibration`` = (translation sigma mm, rotation
    sigma deg) adds a random pose jitter per frame. Frames get consecutive indices from 0 and
    a ``time.monotonic()`` timestamp taken when the image is ready; ``meta`` holds the rendered
    pose and the render time.
    """

    def __init__(
        self,
        scene: Scene,
        index: int,
        pose_source: Callable[[], Sequence[float] | PoseSample],
        *,
        seed: int = 0,
        drop_rate: float = 0.0,
        delay_s: float = 0.0,
        vibration: tuple[float, float] = (0.0, 0.0),
        noise: bool = True,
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
        self.scene = scene
        self.index = index
        self.address = f"sim://{index}"
        self._pose_source = pose_source
        self._seed = seed
        self.drop_rate = drop_rate
        self.delay_s = delay_s
        self.vibration = (float(vib[0]), float(vib[1]))
        self.noise = noise
        self._rng = np.random.default_rng([seed, index])
        self._next_index = 0
        self._lock = threading.Lock()
        self._closed = False

    def grab(self, timeout_s: float = 1.0) -> Frame:
        """Render one frame at the current true pose."""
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
        if dropped:
            time.sleep(timeout_s)
            raise TimeoutError(f"{self.address}: no frame within {timeout_s} s (dropped frame {frame_index})")
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        sample = self._pose_source()
        scene, meta = self.scene, {}
        if isinstance(sample, PoseSample):
            if sample.pivot != scene.pivot:
                scene = replace(scene, pivot=sample.pivot)
            meta["pose_time"] = sample.time
            sample = sample.pose
        pose = np.asarray(sample, dtype=float).reshape(6) + jitter
        t0 = time.perf_counter()
        image = scene.render(self.index, pose, seed=self._seed * 1_000_003 + frame_index, noise=self.noise)
        render_s = time.perf_counter() - t0
        return Frame(
            image=image,
            timestamp=time.monotonic(),
            index=frame_index,
            camera=self.address,
            meta={"pose": pose, "render_s": render_s, **meta},
        )

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> SimCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
