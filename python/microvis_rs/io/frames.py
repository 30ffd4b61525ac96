"""The one frame type every camera backend returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One grabbed image.

    ``image`` is a mono ``(height, width)`` uint8 or uint16 array owned by the frame (backends copy
    out of their driver buffers); ``timestamp`` is seconds on the rig clock (``time.monotonic()``
    for the wall clock), taken when the frame arrived; ``index`` counts frames per camera from 0;
    ``camera`` is its address. Where known, ``meta["exposure_start"]`` and ``meta["exposure_end"]``
    give the exposure on the same clock (simulated cameras always; GenICam and Aravis cameras
    that latch their timestamp counter).
    """

    image: np.ndarray
    timestamp: float
    index: int = 0
    camera: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
