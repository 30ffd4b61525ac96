"""The simulated rig's ``sim://`` devices, registered into :mod:`microvis_rs.io` when this package
is imported: ``open_hexapod("sim://")`` and ``open_camera("sim://N")`` then open them like any other.

``sim://`` (hexapod): a :class:`~microvis_rs.simulation.hexapod_emulator.HexapodEmulator` in this
process on loopback, driven through PI's GCS like a real controller (``sim://?seed=N``; the
``emulator_config`` option is its configuration).

``sim://N``: microscope N (1, 2 or 3) of the simulated rig, rendered by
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
  every grab for the pose at each of the exposure's instants (``POSE? t``: the two processes share
  the machine's monotonic clock), so a late camera thread still renders what the exposure saw. The
  scene (target, lighting, noise, seed) is the emulator's ``[scene]``, fetched once when the camera
  opens, so both processes agree. ``timeout_ms`` (default 1000) bounds each request.
  Nothing listening: :class:`CameraNotFoundError`; no reply in time or a lost connection during a
  run: the grab raises :class:`CameraError` naming the address (and the frame watchdog halts).

Address options (``&``-separated) also set ``seed``, ``noise``, ``drop_rate``, ``delay_s``, ``fps``,
``exposure_us`` and ``trigger`` (``free`` or ``software``); keyword options (any ``SimCamera`` option,
e.g. ``clock``) override them. Timing (see ``SimCamera``): a grab returns the next frame exposed after
it, read out one frame period after its exposure, with ``exposure_start``/``exposure_end`` in its
``meta``; ``fps`` and ``exposure_us`` are also settable properties (the rig file's keys).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any
from urllib.parse import SplitResult

from ..clock import WALL_CLOCK
from ..errors import CameraError, CameraNotFoundError
from ..io.camera import (
    Camera,
    CameraBackend,
    bounded,
    parse_bool,
    parse_options,
    register_camera_backend,
)
from ..io.frames import Frame
from ..io.hexapod import (
    Hexapod,
    HexapodAddress,
    HexapodBackend,
    int_option,
    register_hexapod_backend,
    tcp_connector,
)
from ..io.safety import SafetyLimits
from .scene import parse_scene_table

SIM_OPTIONS: dict[str, Callable[[str], Any]] = {
    "pose": str,
    "timeout_ms": bounded(1, 60_000, int),
    "seed": bounded(0, 2**32 - 1, int),
    "noise": parse_bool,
    "drop_rate": bounded(0.0, 1.0),
    "delay_s": bounded(0.0, 10.0),
    "fps": bounded(0.1, 1000.0),
    "exposure_us": bounded(1.0, 1e7),
    "trigger": str,  # "free" or "software", checked by the simulated camera
}


def sim_number(address: str, rest: str) -> int:
    """The microscope number N of ``sim://N[?...]`` (1, 2 or 3)."""
    number = rest.partition("?")[0]
    if not number.isdigit() or int(number) not in (1, 2, 3):
        raise CameraNotFoundError(
            f"{address}: the simulated rig has microscopes sim://1, sim://2 and sim://3"
        )
    return int(number)


def check_camera_address(address: str, rest: str) -> None:
    """``sim://N[?options]``: the microscope number, the options and the pose channel's address."""
    from .pose_channel import parse_pose_address

    sim_number(address, rest)
    options = parse_options(rest.partition("?")[2], SIM_OPTIONS, address)
    if "pose" in options:
        try:
            parse_pose_address(options["pose"])
        except ValueError as exc:
            pose = options["pose"]
            raise ValueError(f"camera address {address!r}: option pose={pose!r}: {exc}") from None
    elif "timeout_ms" in options:
        raise ValueError(f"camera address {address!r}: timeout_ms needs a pose=tcp://... channel")


def _at_rest() -> Sequence[float]:
    return [0.0] * 6


class SimulatedCamera(Camera):
    on_demand = True

    def __init__(self, address: str, rest: str, **options: Any) -> None:
        super().__init__(address)
        self.index = sim_number(address, rest)
        query = rest.partition("?")[2]
        # The renderer loads when a camera opens, not when the package registers its backends.
        from . import pose_channel
        from .cameras import SimCamera
        from .scene import Scene, parse_scene_table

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
                # the channel samples past instants: each exposure's poses at their instants
                settings = {"exact_instants": True, **camera_options, **settings}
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


def parse_hexapod_address(address: str, parts: SplitResult, query: dict[str, str]) -> Mapping[str, Any]:
    """``sim://`` or ``sim://?seed=N``."""
    if parts.netloc or parts.path not in ("", "/"):
        raise ValueError(f"address {address!r}: expected sim:// or sim://?seed=N")
    return {"seed": int_option(address, query, "seed", 0, 2**32 - 1, None)}


def open_hexapod(
    spec: HexapodAddress, *, limits: SafetyLimits | None = None, emulator_config: Any = None, **options: Any
) -> Hexapod:
    """A :class:`Hexapod` on a fresh in-process emulator (``emulator_config``: its configuration;
    ``options['clock']`` also drives its motion), which stops when the hexapod is closed."""
    from .hexapod_emulator import HexapodEmulator

    emulator = HexapodEmulator(emulator_config, seed=spec.seed, clock=options.get("clock", WALL_CLOCK))
    host, port = emulator.start(host="127.0.0.1", port=0)
    try:
        hexapod = Hexapod(
            tcp_connector(host, port, spec.timeout_ms),
            address=spec.text,
            limits=limits,
            on_close=emulator.stop,
            **options,
        )
    except BaseException:
        emulator.stop()
        raise
    hexapod.emulator = emulator
    return hexapod


register_hexapod_backend(
    "sim", HexapodBackend("sim://", parse_hexapod_address, open_hexapod, scene=parse_scene_table)
)
register_camera_backend("sim", CameraBackend(check_camera_address, SimulatedCamera, ("exposure_us", "fps")))
