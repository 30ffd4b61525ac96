"""Devices: the hexapod (through PI's pipython) and the microscope cameras.

Driver libraries (pipython, harvesters, PyGObject/Aravis, OpenCV) are imported only by the backend
that needs them, so ``import microvis_rs.io`` works without any of them. Backends defined elsewhere
(the simulated rig's ``sim://``) register themselves with :func:`register_camera_backend` and
:func:`register_hexapod_backend`; this package imports nothing above it.
"""

from .camera import Camera, CameraBackend, FrameSet, grab_all, open_camera, register_camera_backend
from .frames import Frame
from .hexapod import Hexapod, HexapodBackend, open_hexapod, register_hexapod_backend
from .rig import CameraSpec, RigSpec, load_rig, parse_rig
from .safety import SafetyLimits, Watchdog

__all__ = [
    "Camera",
    "CameraBackend",
    "CameraSpec",
    "Frame",
    "FrameSet",
    "Hexapod",
    "HexapodBackend",
    "RigSpec",
    "SafetyLimits",
    "Watchdog",
    "grab_all",
    "load_rig",
    "open_camera",
    "open_hexapod",
    "parse_rig",
    "register_camera_backend",
    "register_hexapod_backend",
]
