"""``sim://N``: microscope N (1, 2 or 3) of the simulated rig, rendered by
``microvis_rs.simulation.cameras.SimCamera(scene, index, pose_source, ...)``.

Rendering a 2448 x 2048 frame costs real CPU, so this camera renders on demand: one frame per grab,
at the true pose of that moment (the three cameras of ``grab_all`` render in parallel, one grabber
thread each).

Where the pose comes from:

* ``sim://N`` in the emulator's process: options ``scene`` (default ``Scene()``, the paper's rig) and
  ``pose_source`` (default: the platform at rest, ``[0] * 6``; pass ``HexapodEmulator.true_pose`` or
  ``HexapodEmulator.pose_sample`` to close the loop);
* ``sim://N?pose=tcp://HOST:PORT`` in another process: the emulator's true-pose channel
  (``microvis hexapod-sim --pose-port PORT``, see ``microvis_rs.simulation.pose_channel``), asked at
  every grab; the scene (target, lighting, noise, seed) is the emulator's ``[scene]``, fetched once
  when the camera opens, so both processes agree. ``timeout_ms`` (default 1000) bounds each request.
  Nothing listening: :class:`CameraNotFoundError`; no reply in time or a lost connection during a
  run: the grab raises :class:`CameraError` naming the address (and the frame watchdog halts).

Address options (``&``-separated) also set ``seed``, ``noise``, ``drop_rate``, ``delay_s``, ``fps``,
``exposure_us`` and ``trigger`` (``free`` or ``software``); keyword options (any ``SimCamera`` option,
e.g. ``clock``) override them. Timing (see ``SimCamera``): a grab returns the next frame exposed after
it, read out one frame period after its exposure, with ``exposure_start``/``exposure_end`` in its
``meta``; ``fps`` and ``exposure_us`` are also settable properties (the rig file's keys).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ...errors import CameraError, CameraNotFoundError
from ..camera import SIM_OPTIONS, Camera, parse_options, sim_number
from ..frames import Frame


def _at_rest() -> Sequence[float]:
    return [0.0] * 6


class SimulatedCamera(Camera):
    on_demand = True

    def __init__(self, address: str, rest: str, **options: Any) -> None:
        super().__init__(address)
        self.index = sim_number(address, rest)
        query = rest.partition("?")[2]
        try:
            from ...simulation import pose_channel
            from ...simulation.cameras import SimCamera
            from ...simulation.scene import Scene, parse_scene_table
        except ImportError as exc:
            raise CameraError(f"{address}: the simulated cameras are not available ({exc})") from exc
        self._channel_errors: tuple[type[Exception], ...] = (pose_channel.PoseChannelError,)
        settings = {**parse_options(query, SIM_OPTIONS, address), **options}
        remote, timeout_ms = settings.pop("pose", None), settings.pop("timeout_ms", None)
        self._client: Any = None
        if remote is None:
            scene = settings.pop("scene", None) or Scene()
            pose_source = settings.pop("pose_source", _at_rest)
            self._camera = SimCamera(scene, self.index, pose_source, **settings)
        else:
            for clash in ("scene", "pose_source"):
                if clash in settings:
                    raise ValueError(
                        f"camera address {address!r}: {clash} comes from the emulator's pose channel; "
                        f"do not pass {clash}="
                    )
            self._client = self._connect(pose_channel, remote, (timeout_ms or 1000) / 1000)
            try:
                try:
                    scene, camera_options = parse_scene_table(self._client.scene_table())
                except pose_channel.PoseChannelError as exc:
                    raise CameraError(f"{address}: {exc}") from exc
                except (TypeError, ValueError) as exc:
                    raise CameraError(f"{address}: the emulator's scene is not usable: {exc}") from exc
                settings = {**camera_options, **settings}
                self._camera = SimCamera(scene, self.index, self._client.sample, **settings)
            except BaseException:
                self._client.close()
                raise
        self._start_grabber()

    def _connect(self, pose_channel: Any, remote: str, timeout_s: float) -> Any:
        try:
            return pose_channel.PoseClient(remote, timeout_s)
        except pose_channel.PoseServerUnreachable as exc:
            raise CameraNotFoundError(f"{self.address}: {exc}") from exc

    def _read(self, timeout_s: float) -> Frame | None:
        try:
            return self._camera.grab(timeout_s)
        except TimeoutError:
            return None  # a dropped frame (fault injection): the grabber asks again
        except self._channel_errors as exc:
            raise CameraError(f"{self.address}: {exc}") from exc

    def _get_exposure_us(self) -> float:
        return float(self._camera.exposure_us)

    def _set_exposure_us(self, value: float) -> None:
        self._camera.exposure_us = value

    def _get_fps(self) -> float:
        return float(self._camera.fps)

    def _set_fps(self, value: float) -> None:
        self._camera.fps = value

    def _release(self) -> None:
        self._camera.close()
        if self._client is not None:
            self._client.close()
