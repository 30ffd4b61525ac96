"""``aravis://DEVICE-ID``: GigE Vision / USB3 Vision cameras through Aravis's GObject binding.

Frame times: where the camera latches its timestamp counter (``TIMESTAMP_LATCHES``) and stamps its
buffers, each frame's ``meta`` has ``exposure_start``/``exposure_end`` on the rig (wall) clock (see
:class:`~microvis_rs.io.camera.DeviceClock`); otherwise frames carry only their arrival time.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...errors import CameraError, CameraNotFoundError
from ..camera import TIMESTAMP_LATCHES, Camera, DeviceClock
from ..frames import Frame

N_BUFFERS = 4


def _aravis() -> Any:
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ImportError, ValueError) as exc:
        raise CameraError(
            f"aravis:// needs PyGObject and the Aravis 0.8 typelib (Debian: gir1.2-aravis-0.8): {exc}"
        ) from exc
    return Aravis


class AravisCamera(Camera):
    def __init__(self, address: str, device_id: str) -> None:
        super().__init__(address)
        aravis = self._aravis = _aravis()
        from gi.repository import GLib

        if not device_id:
            raise ValueError(f"camera address {address!r}: expected aravis://DEVICE-ID")
        aravis.update_device_list()
        try:
            self._camera = aravis.Camera.new(device_id)
        except GLib.Error as exc:
            known = [aravis.get_device_id(i) for i in range(aravis.get_n_devices())]
            raise CameraNotFoundError(f"{address}: {exc.message}; Aravis sees {known}") from exc
        self._stream: Any = None
        self._start_acquisition()
        self._start_grabber()

    def _start_acquisition(self) -> None:
        self._device_clock = self._make_device_clock()  # at every start: the camera's clock drifts
        self._stream = self._camera.create_stream(None, None)
        payload = self._camera.get_payload()
        for _ in range(N_BUFFERS):
            self._stream.push_buffer(self._aravis.Buffer.new_allocate(payload))
        self._camera.start_acquisition()

    def _stop_acquisition(self) -> None:
        if self._stream is not None:
            self._camera.stop_acquisition()
            self._stream = None

    def _read(self, timeout_s: float) -> np.ndarray | Frame | None:
        buffer = self._stream.timeout_pop_buffer(int(timeout_s * 1e6))
        if buffer is None:
            return None
        try:
            if buffer.get_status() != self._aravis.BufferStatus.SUCCESS:
                return None  # incomplete frame (lost packets): skip it
            # GenICam PFNC pixel formats carry the bits per pixel in bits 16..23 (Mono8 = 0x01080001).
            bits = (buffer.get_image_pixel_format() >> 16) & 0xFF
            dtype = np.uint8 if bits <= 8 else np.uint16
            height, width = buffer.get_image_height(), buffer.get_image_width()
            data = np.frombuffer(buffer.get_data(), dtype=dtype, count=height * width)
            image = data.reshape(height, width).copy()
            ticks = buffer.get_timestamp()  # ns on the camera's clock (0: none)
            if self._device_clock is None or not ticks:
                return image
            exposure = self._device_clock.exposure(ticks, 1e9, self._camera.get_exposure_time())
            return Frame(image, time.monotonic(), meta=exposure)
        finally:
            self._stream.push_buffer(buffer)

    def _make_device_clock(self) -> DeviceClock | None:
        device = self._camera.get_device()
        for latch, value in TIMESTAMP_LATCHES:
            if device.is_feature_available(latch) and device.is_feature_available(value):

                def read(latch: str = latch, value: str = value) -> int:
                    device.execute_command(latch)
                    return int(device.get_integer_feature_value(value))

                rate = "GevTimestampTickFrequency"  # latched ticks; buffer timestamps are in ns
                ticks_per_s = (
                    device.get_integer_feature_value(rate) if device.is_feature_available(rate) else 1e9
                )
                return DeviceClock(read, float(ticks_per_s))
        return None

    def _get_exposure_us(self) -> float:
        return float(self._camera.get_exposure_time())

    def _set_exposure_us(self, value: float) -> None:
        self._camera.set_exposure_time(value)

    def _get_gain_db(self) -> float:
        return float(self._camera.get_gain())

    def _set_gain_db(self, value: float) -> None:
        self._camera.set_gain(value)

    def _get_roi(self) -> tuple[int, int, int, int]:
        x, y, width, height = self._camera.get_region()
        return int(x), int(y), int(width), int(height)

    def _set_roi(self, x: int, y: int, width: int, height: int) -> None:
        self._camera.set_region(x, y, width, height)

    def _release(self) -> None:
        self._camera = None
