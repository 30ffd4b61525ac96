"""``sim://N``: microscope N (1, 2 or 3) of the simulated rig, rendered by
``microvis_rs.simulation.cameras.SimCamera(scene, index, pose_source, ...)`` and paced at ``fps``.

Options are passed to ``SimCamera`` (``scene``, ``pose_source`` such as the hexapod emulator's
``true_pose``, ...), except ``fps`` (default 30), which paces the grabber thread like a real camera.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...errors import CameraError, CameraNotFoundError
from ..camera import Camera


class SimulatedCamera(Camera):
    def __init__(self, address: str, rest: str, *, fps: float = 30.0, **options: Any) -> None:
        super().__init__(address)
        if not rest.isdigit() or int(rest) not in (1, 2, 3):
            raise CameraNotFoundError(
                f"{address}: the simulated rig has microscopes sim://1, sim://2 and sim://3"
            )
        if not fps > 0:
            raise ValueError(f"fps: expected a positive number, got {fps!r}")
        try:
            from ...simulation.cameras import SimCamera
        except ImportError as exc:
            raise CameraError(f"{address}: the simulated cameras are not available ({exc})") from exc
        self.index = int(rest)
        self._camera = SimCamera(index=self.index, **options)
        self._period = 1.0 / fps
        self._due = time.monotonic()
        self._start_grabber()

    def _render(self) -> np.ndarray:
        camera = self._camera
        if hasattr(camera, "render"):
            return np.asarray(camera.render())
        return np.asarray(camera.grab().image)

    def _read(self, timeout_s: float) -> np.ndarray | None:
        wait = self._due - time.monotonic()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return None
        time.sleep(max(wait, 0.0))
        self._due = max(self._due + self._period, time.monotonic())  # never a burst
        return np.array(self._render(), copy=True)

    def _release(self) -> None:
        close = getattr(self._camera, "close", None)
        if close is not None:
            close()
