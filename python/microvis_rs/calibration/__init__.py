"""Calibration of the clear imaging planes and homographies (PBVC, paper III.A-B)."""

from .planes import (
    Calibration,
    CalibrationError,
    CalibrationFileError,
    CameraCalibration,
    TargetPose,
    calibrate_camera,
    calibrate_from_points,
    closest_point,
    fit_plane,
    plane_angle_deg,
    rotation_error_deg,
)
from .sphere import SweepPlan, best_focus, calibrate_with_sphere

__all__ = [
    "Calibration",
    "CalibrationError",
    "CalibrationFileError",
    "CameraCalibration",
    "SweepPlan",
    "TargetPose",
    "best_focus",
    "calibrate_camera",
    "calibrate_from_points",
    "calibrate_with_sphere",
    "closest_point",
    "fit_plane",
    "plane_angle_deg",
    "rotation_error_deg",
]
