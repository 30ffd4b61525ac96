"""``file://FOLDER-OR-GLOB[?loop=1&fps=F]``: replay recorded 8/16-bit PNG/TIFF images in sorted order."""

from __future__ import annotations

import glob
import os
import time

import numpy as np

from ...errors import CameraNotFoundError
from ..camera import FILE_OPTIONS, Camera, EndOfSequence, parse_options, split_file_query

IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def list_images(spec: str, address: str) -> list[str]:
    """Images of a folder (by suffix) or of a glob, sorted by name."""
    if os.path.isdir(spec):
        paths = [os.path.join(spec, n) for n in os.listdir(spec) if n.lower().endswith(IMAGE_SUFFIXES)]
    else:
        paths = glob.glob(spec)
    if not paths:
        raise CameraNotFoundError(f"{address}: no PNG/TIFF images match {spec!r}")
    return sorted(paths)


class FileCamera(Camera):
    lossless = True

    def __init__(self, address: str, rest: str) -> None:
        super().__init__(address)
        spec, query = split_file_query(rest)
        options = parse_options(query, FILE_OPTIONS, address)
        self.paths = list_images(spec, address)
        self.loop = bool(options.get("loop", False))
        fps = options.get("fps", 0.0)
        self._period = 1.0 / fps if fps else 0.0
        self._next = 0
        self._due = time.monotonic()
        self._start_grabber()

    def _read(self, timeout_s: float) -> np.ndarray | None:
        import cv2

        if self._next == len(self.paths):
            if not self.loop:
                raise EndOfSequence
            self._next = 0
        if self._period:
            wait = self._due - time.monotonic()
            if wait > timeout_s:
                time.sleep(timeout_s)
                return None
            time.sleep(max(wait, 0.0))
            self._due = max(self._due + self._period, time.monotonic())  # never a burst
        path = self.paths[self._next]
        image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise OSError(f"cannot read image {path!r}")
        self._next += 1
        return image
