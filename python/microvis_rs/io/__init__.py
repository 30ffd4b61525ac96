"""Devices: the hexapod (through PI's pipython) and the microscope cameras."""

from .frames import Frame

__all__ = ["Frame"]
