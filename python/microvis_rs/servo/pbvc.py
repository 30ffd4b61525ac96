"""Position-based visual control (paper III): pose from the calibrated clear imaging planes.

The error is the reconstructed goal pose minus the reconstructed current pose: position (eq. 16) in
the robot frame, and the rotation vector taking the current cylinder axis onto the goal axis
(eqs. 22-24). Rotation about the cylinder's own axis (about Y) is unobservable, so ``ry`` cannot
be controlled; the hexapod rotates about its pivot, so a rotation also moves the target, which the
translation loop then corrects (the paper's connecting rod).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..calibration.planes import Calibration, TargetPose, rotation_error_deg
from ..vocabulary import POSE_KEYS, Measurement
from .loop import Scheme
from .model import resolve_dofs


class PBVC(Scheme):
    def __init__(self, calibration: Calibration, goal: Measurement, dofs: Sequence[str] | str) -> None:
        self.dofs = resolve_dofs(dofs)
        if "ry" in self.dofs:
            raise ValueError("dofs: ry (rotation about the cylinder's own axis) is unobservable for PBVC")
        self.calibration = calibration
        # The views' weights are fixed at the goal's noise: with weights that follow each frame's
        # noise estimate, the reconstruction would be a different function of the features at
        # every step, and any disagreement between the views' calibrations (about 1 um on the
        # rendered rig) would show as a pose change (seen: 0.005 deg about Z at the goal).
        std = goal.std
        self._weights = {
            "ellipse_std_px": float(max(std[0], std[1], std[5], std[6])),
            "edge_std_px": float(std[14] * np.sqrt(2.0)),  # x0 is the mean of the two edges
        }
        self.goal = self.reconstruct(goal)
        self._index = [POSE_KEYS.index(d) for d in self.dofs]

    def reconstruct(self, measurement: Measurement) -> TargetPose:
        return self.calibration.reconstruct(
            measurement.ellipse_centres, measurement.edge_centres, **self._weights
        )

    def pose_error(self, current: TargetPose) -> np.ndarray:
        """Goal minus current: ``[dtx, dty, dtz, drx, dry, drz]`` (mm, deg)."""
        return np.concatenate(
            [self.goal.position - current.position, rotation_error_deg(current.axis, self.goal.axis)]
        )

    def error(self, measurement: Measurement) -> tuple[np.ndarray, dict[str, Any]]:
        current = self.reconstruct(measurement)
        e = self.pose_error(current)[self._index]
        return e, {"feature_error": [], "cond": None, "position": current.position.tolist()}

    def update(self, before: Measurement, after: Measurement, du: np.ndarray) -> str | None:
        return None

    def log_header(self) -> dict[str, Any]:
        return {
            "scheme": "pbvc",
            "goal_position_mm": self.goal.position,
            "goal_axis": self.goal.axis,
            "calibration": self.calibration.provenance,
        }
