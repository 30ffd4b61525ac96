"""``genicam://PATH.cti?serial=S``: a GenTL producer through harvesters.

Following harvesters' known issues: acquirers are created once per camera and kept, every fetch has a
timeout, buffers are copied before they are re-queued, ``Harvester.update()`` is never called while
an acquirer of the same producer is alive (one shared Harvester per producer file), and the SIGINT
handler that ``create()`` installs is undone (Ctrl-C must stay a KeyboardInterrupt).

Frame times: where the camera latches its timestamp counter (``TIMESTAMP_LATCHES``) and its
buffers carry a timestamp, each frame's ``meta`` has ``exposure_start``/``exposure_end`` on the rig
(wall) clock (see :class:`~microvis_rs.io.camera.DeviceClock`); otherwise (e.g. the viky simulator)
frames carry only their arrival time.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from typing import Any

import numpy as np

from ...errors import CameraNotFoundError
from ..camera import GENICAM_OPTIONS, TIMESTAMP_LATCHES, Camera, DeviceClock, parse_options
from ..frames import Frame

_harvesters: dict[str, tuple[Any, int]] = {}  # cti path -> (Harvester, acquirers alive)
_harvesters_lock = threading.Lock()


def _acquire_harvester(cti: str) -> Any:
    from harvesters.core import Harvester

    with _harvesters_lock:
        harvester, users = _harvesters.get(cti, (None, 0))
        if harvester is None:
            harvester = Harvester()
            harvester.add_file(cti, check_existence=True, check_validity=True)
            harvester.update()
        _harvesters[cti] = (harvester, users + 1)
        return harvester


def _release_harvester(cti: str) -> None:
    with _harvesters_lock:
        harvester, users = _harvesters[cti]
        if users > 1:
            _harvesters[cti] = (harvester, users - 1)
        else:
            del _harvesters[cti]
            harvester.reset()


def _create_keeping_sigint(harvester: Any, serial: str) -> Any:
    """harvesters' ``create()`` on the main thread replaces the SIGINT handler with one that silently
    destroys the acquirer and never gives it back: Ctrl-C would then no longer raise KeyboardInterrupt,
    which is what halts the hexapod. Put the previous handler back."""
    previous = signal.getsignal(signal.SIGINT)
    try:
        return harvester.create({"serial_number": serial})
    finally:
        if threading.current_thread() is threading.main_thread() and previous is not None:
            signal.signal(signal.SIGINT, previous)


class GenICamCamera(Camera):
    def __init__(self, address: str, rest: str) -> None:
        super().__init__(address)
        cti, _, query = rest.partition("?")
        options = parse_options(query, GENICAM_OPTIONS, address)
        if not cti.endswith(".cti"):
            raise ValueError(f"camera address {address!r}: expected genicam://PATH.cti?serial=S")
        if not os.path.isfile(cti):
            raise CameraNotFoundError(f"{address}: GenTL producer {cti!r} does not exist")
        self._cti = cti
        harvester = _acquire_harvester(cti)
        try:
            serials = [info.serial_number for info in harvester.device_info_list]
            serial = options.get("serial", serials[0] if serials else "")
            if serial not in serials:
                raise CameraNotFoundError(
                    f"{address}: no camera with serial {serial!r}; producer lists {serials}"
                )
            self._acquirer = _create_keeping_sigint(harvester, serial)
        except BaseException:
            _release_harvester(cti)
            raise
        self._nodes = self._acquirer.remote_device.node_map
        pixel_format = options.get("pixel_format")
        formats = self._nodes.PixelFormat.symbolics if hasattr(self._nodes, "PixelFormat") else ()
        if pixel_format is None:
            pixel_format = next((f for f in ("Mono16", "Mono8") if f in formats), None)
        if pixel_format is not None:
            self._nodes.PixelFormat.value = pixel_format
        self._device_clock: DeviceClock | None = None
        self._start_acquisition()
        self._start_grabber()

    def _timestamp_latch(self) -> Any:
        for latch, value in TIMESTAMP_LATCHES:
            if hasattr(self._nodes, latch) and hasattr(self._nodes, value):

                def read(latch: str = latch, value: str = value) -> int:
                    getattr(self._nodes, latch).execute()
                    return int(getattr(self._nodes, value).value)

                return read
        return None

    def _read(self, timeout_s: float) -> np.ndarray | Frame | None:
        buffer = self._acquirer.try_fetch(timeout=timeout_s)
        if buffer is None:
            return None
        with buffer:  # re-queued on exit: copy the data first
            component = buffer.payload.components[0]
            channels = int(component.num_components_per_pixel) or 1
            shape = (component.height, component.width) + ((channels,) if channels > 1 else ())
            image = np.array(component.data.reshape(shape), copy=True)
            meta = self._exposure_meta(buffer)
        return image if meta is None else Frame(image, time.monotonic(), meta=meta)

    def _exposure_meta(self, buffer: Any) -> dict[str, float] | None:
        if self._device_clock is None:
            return None
        try:
            ticks, rate = int(buffer.timestamp), float(buffer.timestamp_frequency)
        except Exception:  # the producer has no buffer timestamps (GenTL errors, AttributeError)
            self._device_clock = None
            return None
        exposure = float(self._nodes.ExposureTime.value) if hasattr(self._nodes, "ExposureTime") else 0.0
        return self._device_clock.exposure(ticks, rate, exposure)

    def _node(self, name: str) -> Any:
        if not hasattr(self._nodes, name):
            raise self._unsupported(name)
        return getattr(self._nodes, name)

    def _get_exposure_us(self) -> float:
        return float(self._node("ExposureTime").value)

    def _set_exposure_us(self, value: float) -> None:
        self._node("ExposureTime").value = value

    def _get_gain_db(self) -> float:
        return float(self._node("Gain").value)

    def _set_gain_db(self, value: float) -> None:
        self._node("Gain").value = value

    def _get_roi(self) -> tuple[int, int, int, int]:
        x = int(self._nodes.OffsetX.value) if hasattr(self._nodes, "OffsetX") else 0
        y = int(self._nodes.OffsetY.value) if hasattr(self._nodes, "OffsetY") else 0
        return x, y, int(self._node("Width").value), int(self._node("Height").value)

    def _set_roi(self, x: int, y: int, width: int, height: int) -> None:
        if (x or y) and not (hasattr(self._nodes, "OffsetX") and hasattr(self._nodes, "OffsetY")):
            raise self._unsupported("an ROI offset")
        self._node("Width").value = width
        self._node("Height").value = height
        if hasattr(self._nodes, "OffsetX"):
            self._nodes.OffsetX.value = x
            self._nodes.OffsetY.value = y

    def _start_acquisition(self) -> None:
        latch = self._timestamp_latch()
        if latch is not None:  # synchronised at every start: the camera's clock drifts
            rate = (
                self._nodes.GevTimestampTickFrequency.value
                if hasattr(self._nodes, "GevTimestampTickFrequency")
                else 1e9
            )
            self._device_clock = DeviceClock(latch, float(rate))
        self._acquirer.start()

    def _stop_acquisition(self) -> None:
        self._acquirer.stop()

    def _release(self) -> None:
        try:
            self._acquirer.destroy()
        finally:
            _release_harvester(self._cti)
