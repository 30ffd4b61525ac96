"""Position-based visual control (paper III): pose from the calibrated clear imaging planes.

The error is the reconstructed goal pose minus the reconstructed current pose: position (eq. 16) in
the robot frame, and the rotation vector taking the current cylinder axis onto the goal axis
(eqs. 22-24). Rotation about the cylinder's own axis (about Y) is unobservable, so ``ry`` cannot
be controlled; the hexapod rotates about its pivot, so a rotation also moves the target, which the
translation loop then corrects (the paper's connecting rod).

A loop that computes its error from the features alone (the continuous engine's ``e = G (s* - s)``)
takes :meth:`PBVC.control_matrix_at`: the reconstruction linearised at the current features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..calibration.planes import Calibration, TargetPose, rotation_error_deg
from .loop import Scheme
from .model import POSE_KEYS, Measurement, feature_difference, resolve_dofs

#: The features the reconstruction reads: the end-face ellipse centres (x1 y1, x2 y2) and the end
#: edges' midpoint (x0 y0), all in px.
RECONSTRUCTED_FEATURES = (0, 1, 5, 6, 14, 15)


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
        self.goal_features = np.asarray(goal.s, float)
        self.goal_edge_centres = np.asarray(goal.edge_centres, float)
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

    def control_matrix_at(self, s: np.ndarray, edge_centres: np.ndarray, step_px: float = 1e-3) -> np.ndarray:
        """``G`` (DOFs x 16) with ``G (s* - s)`` this scheme's error at the features ``s`` (and the
        end edges ``edge_centres``, 2 x 2 px), ``s*`` the goal's: the reconstruction's Jacobian
        ``d pose / d s`` there (central differences of ``step_px``; the two edges move with their
        midpoint x0 y0, their offset held), plus the rank-one secant term along ``s* - s`` that
        makes ``G (s* - s)`` the error exactly at ``s``. It is zero at the goal and the PBVC error
        to first order near ``s``."""
        s = np.asarray(s, float)
        edges = np.asarray(edge_centres, float).reshape(2, 2)
        offset = edges - edges.mean(axis=0)

        def error_at(x: np.ndarray) -> np.ndarray:
            current = self.calibration.reconstruct(
                x[[0, 1, 5, 6]].reshape(2, 2), x[14:16] + offset, **self._weights
            )
            return self.pose_error(current)[self._index]

        g = np.zeros((len(self.dofs), 16))
        for j in RECONSTRUCTED_FEATURES:
            h = np.zeros(16)
            h[j] = step_px
            # e = goal - pose(s), so G = d pose / d s = -d e / d s
            g[:, j] = -(error_at(s + h) - error_at(s - h)) / (2 * step_px)
        ds = np.zeros(16)
        used = list(RECONSTRUCTED_FEATURES)
        ds[used] = feature_difference(self.goal_features, s)[used]
        norm = float(ds @ ds)
        if norm > 0:
            g += np.outer(error_at(s) - g @ ds, ds) / norm
        return g

    def log_header(self) -> dict[str, Any]:
        return {
            "scheme": "pbvc",
            "goal_position_mm": self.goal.position,
            "goal_axis": self.goal.axis,
            "calibration": self.calibration.provenance,
        }
