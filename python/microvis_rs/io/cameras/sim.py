"""``sim://N``: microscope N (1, 2 or 3) of the simulated rig, rendered by
``microvis_rs.simulation.cameras.SimCamera(scene, index, pose_source, ...)``.

Rendering a 2448 x 2048 frame costs real CPU, so this camera renders on demand: one frame per grab,
at the true pose of that moment (the three cameras of ``grab_all`` render in parallel, one grabber
thread each). Options: ``scene`` (default ``Scene()``, the paper's rig), ``pose_source`` (default: the
platform at rest, ``[0] * 6``; pass ``HexapodEmulator.true_pose`` to close the loop) and any other
``SimCamera`` option (``seed``, ``drop_rate``, ``delay_s``, ``vibration``, ``noise``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ...errors import CameraError, CameraNotFoundError
from ..camera import Camera
from ..frames import Frame


def _at_rest() -> Sequence[float]:
    return [0.0] * 6


class SimulatedCamera(Camera):
    on_demand = True

    def __init__(
        self,
        address: str,
        rest: str,
        *,
        scene: Any = None,
        pose_source: Callable[[], Sequence[float]] = _at_rest,
        **options: Any,
    ) -> None:
        super().__init__(address)
        if not rest.isdigit() or int(rest) not in (1, 2, 3):
            raise CameraNotFoundError(
                f"{address}: the simulated rig has microscopes sim://1, sim://2 and sim://3"
            )
        try:
            from ...simulation.cameras import SimCamera
        except ImportError as exc:
            raise CameraError(f"{address}: the simulated cameras are not available ({exc})") from exc
        if scene is None:
            from ...simulation.scene import Scene

            scene = Scene()
        self.index = int(rest)
        self._camera = SimCamera(scene, self.index, pose_source, **options)
        self._start_grabber()

    def _read(self, timeout_s: float) -> Frame | None:
        try:
            return self._camera.grab(timeout_s)
        except TimeoutError:
            return None  # a dropped frame (fault injection): the grabber asks again

    def _release(self) -> None:
        self._camera.close()
