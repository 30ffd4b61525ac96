"""``opencv://INDEX-OR-PATH``: a V4L2 device by index (live) or a video/image-sequence file (recorded)."""

from __future__ import annotations

import time

import numpy as np

from ...errors import CameraNotFoundError
from ..camera import Camera, EndOfSequence


class OpenCVCamera(Camera):
    def __init__(self, address: str, rest: str) -> None:
        import cv2

        super().__init__(address)
        source: int | str = int(rest) if rest.isdigit() else rest
        self.lossless = isinstance(source, str)  # a file replays every frame in order
        if not rest:
            raise ValueError(f"camera address {address!r}: expected opencv://INDEX or opencv://PATH")
        if isinstance(source, str) and "%" in source:
            # An image sequence (img_%03d.png): CAP_IMAGES keeps 16-bit data, FFMPEG would make 8-bit BGR.
            self._capture = cv2.VideoCapture(source, cv2.CAP_IMAGES)
        else:
            self._capture = cv2.VideoCapture(source)
        if not self._capture.isOpened():
            self._capture.release()
            raise CameraNotFoundError(f"{address}: OpenCV cannot open {source!r}")
        self._failures = 0
        self._start_grabber()

    def _read(self, timeout_s: float) -> np.ndarray | None:
        ok, image = self._capture.read()
        if ok:
            self._failures = 0
            return image
        if self.lossless:
            raise EndOfSequence
        self._failures += 1  # a live device may skip a frame; give up after a while
        if self._failures * 0.01 > 5.0:
            raise OSError("the device delivered no frame for 5 s")
        time.sleep(0.01)
        return None

    def _release(self) -> None:
        self._capture.release()
