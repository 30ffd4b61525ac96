"""Devices: the hexapod (through PI's pipython) and the microscope cameras.

Driver libraries (pipython, harvesters, PyGObject/Aravis, OpenCV) are imported only by the backend
that needs them, so ``import microvis_rs.io`` works without any of them.
"""

from .camera import Camera, FrameSet, grab_all, open_camera
from .frames import Frame
from .hexapod import Hexapod, open_hexapod
from .rig import CameraSpec, Rig, load_rig, parse_rig
from .safety import SafetyLimits, Watchdog

__all__ = [
    "Camera",
    "CameraSpec",
    "Frame",
    "FrameSet",
    "Hexapod",
    "Rig",
    "SafetyLimits",
    "Watchdog",
    "grab_all",
    "load_rig",
    "open_camera",
    "open_hexapod",
    "parse_rig",
]
