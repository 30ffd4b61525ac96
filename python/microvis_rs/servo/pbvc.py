"""Position-based visual control (paper III): pose from the calibrated clear imaging planes.

The error is the reconstructed goal pose minus the reconstructed current pose: position (eq. 16) in
the robot frame, and the rotation vector taking the current cylinder axis onto the goal axis
(eqs. 22-24). Rotation about the cylinder's own axis (about Y) is unobservable, so ``ry`` cannot
be controlled; the hexapod rotates about its pivot, so a rotation also moves the target, which the
translation loop then corrects (the paper's connecting rod).

With a measured ``lever`` (the part's centre from the pivot, :func:`measure_lever`), the error is
instead the platform move that makes that pose change (:func:`platform_move`), in the hexapod's
pose frame like IBVC's: what the true pose error, the tuned runs' stop, the precision approach's
one-step corrections and its budget are expressed in. Without it, a rotation error ``dr`` left at
the stop is a platform translation error ``dr x lever`` that the part's pose does not show (on the
rendered rig, 0.3 mdeg about X through the 30 mm rod is 0.16 um in Y; the tuned stop's 0.004 deg,
2.1 um).

A loop that computes its error from the features alone (the continuous engine's ``e = G (s* - s)``)
takes :meth:`PBVC.control_matrix_at`: the reconstruction linearised at the current features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..calibration.planes import Calibration, TargetPose, rotation_error_deg
from ..vocabulary import POSE_KEYS, Measurement, feature_difference
from .loop import Scheme, measure_mean
from .model import resolve_dofs
from .rig import ServoRig

# The lever's rotation: +-0.05 deg moves a part 30 mm from the pivot by +-26 um (within the depths of
# field), so that the hexapod's arrival error (~1 um) costs the lever ~2 %.
LEVER_STEP_DEG = 0.05
LEVER_SAMPLES = 4


def platform_move(pose_error: np.ndarray, lever: np.ndarray) -> np.ndarray:
    """The platform move ``[dtx, dty, dtz, drx, dry, drz]`` (mm, deg) that changes the part's pose by
    ``pose_error`` (its centre's displacement and rotation vector, robot frame): the rotation about
    the pivot also moves the centre by ``dr x lever``, which the translation takes back."""
    pose_error = np.asarray(pose_error, float)
    dr = np.radians(pose_error[3:])
    return np.concatenate([pose_error[:3] - np.cross(dr, np.asarray(lever, float)), pose_error[3:]])


#: The features the reconstruction reads: the end-face ellipse centres (x1 y1, x2 y2) and the end
#: edges' midpoint (x0 y0), all in px.
RECONSTRUCTED_FEATURES = (0, 1, 5, 6, 14, 15)


class PBVC(Scheme):
    def __init__(
        self,
        calibration: Calibration,
        goal: Measurement,
        dofs: Sequence[str] | str,
        lever: Sequence[float] | np.ndarray | None = None,
        edge_std_px: float | None = None,
    ) -> None:
        self.dofs = resolve_dofs(dofs)
        if "ry" in self.dofs:
            raise ValueError("dofs: ry (rotation about the cylinder's own axis) is unobservable for PBVC")
        self.calibration = calibration
        # The views' weights are fixed at the goal's noise: with weights that follow each frame's
        # noise estimate, the reconstruction would be a different function of the features at
        # every step, and any disagreement between the views' calibrations (about 1 um on the
        # rendered rig) would show as a pose change (seen: 0.005 deg about Z at the goal).
        # ``edge_std_px``: one end-edge centre's noise measured at standstill (budget.calibrated_std);
        # by default the goal's reported one, conservative (it counts the edges' irregularity).
        std = goal.std
        if edge_std_px is not None and not edge_std_px > 0:
            raise ValueError(f"edge_std_px: expected > 0, got {edge_std_px!r}")
        self._weights = {
            "ellipse_std_px": float(max(std[0], std[1], std[5], std[6])),
            # x0 is the mean of the two edges
            "edge_std_px": float(std[14] * np.sqrt(2.0)) if edge_std_px is None else float(edge_std_px),
        }
        self.goal_measurement = goal
        self.goal = self.reconstruct(goal)
        self.goal_features = np.asarray(goal.s, float)
        self.goal_edge_centres = np.asarray(goal.edge_centres, float)
        self._index = [POSE_KEYS.index(d) for d in self.dofs]
        self.lever = None if lever is None else np.asarray(lever, float)
        if self.lever is not None and (self.lever.shape != (3,) or not np.all(np.isfinite(self.lever))):
            raise ValueError(f"lever: expected 3 finite numbers (mm), got {lever!r}")

    def refined(self, lever: Sequence[float] | np.ndarray, edge_std_px: float | None = None) -> PBVC:
        """The same scheme (calibration, goal, DOFs) with its error in the platform's frame and, if
        given, the side view weighted by its measured noise."""
        return PBVC(self.calibration, self.goal_measurement, self.dofs, lever, edge_std_px)

    def reconstruct(self, measurement: Measurement) -> TargetPose:
        return self.calibration.reconstruct(
            measurement.ellipse_centres, measurement.edge_centres, **self._weights
        )

    def pose_error(self, current: TargetPose) -> np.ndarray:
        """Goal minus current: ``[dtx, dty, dtz, drx, dry, drz]`` (mm, deg)."""
        return np.concatenate(
            [self.goal.position - current.position, rotation_error_deg(current.axis, self.goal.axis)]
        )

    def servoed_error(self, current: TargetPose) -> np.ndarray:
        """The error in the servoed DOFs: the part's pose error, or with a ``lever`` the platform
        move that makes it."""
        pose_error = self.pose_error(current)
        if self.lever is not None:
            pose_error = platform_move(pose_error, self.lever)
        return pose_error[self._index]

    def error(self, measurement: Measurement) -> tuple[np.ndarray, dict[str, Any]]:
        current = self.reconstruct(measurement)
        e = self.servoed_error(current)
        return e, {"feature_error": [], "cond": None, "position": current.position.tolist()}

    def update(self, before: Measurement, after: Measurement, du: np.ndarray) -> str | None:
        return None

    def control_matrix_at(self, s: np.ndarray, edge_centres: np.ndarray, step_px: float = 1e-3) -> np.ndarray:
        """``G`` (DOFs x 16) with ``G (s* - s)`` this scheme's error at the features ``s`` (and the
        end edges ``edge_centres``, 2 x 2 px), ``s*`` the goal's: the reconstruction's Jacobian
        ``d pose / d s`` there, in the platform's frame with a ``lever`` (central differences of
        ``step_px``; the two edges move with their midpoint x0 y0, their offset held), plus the
        rank-one secant term along ``s* - s`` that makes ``G (s* - s)`` the error exactly at ``s``.
        It is zero at the goal and the PBVC error to first order near ``s``."""
        s = np.asarray(s, float)
        edges = np.asarray(edge_centres, float).reshape(2, 2)
        offset = edges - edges.mean(axis=0)

        def error_at(x: np.ndarray) -> np.ndarray:
            current = self.calibration.reconstruct(
                x[[0, 1, 5, 6]].reshape(2, 2), x[14:16] + offset, **self._weights
            )
            return self.servoed_error(current)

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
            "lever_mm": self.lever,
        }


def measure_lever(
    rig: ServoRig, scheme: PBVC, step_deg: float = LEVER_STEP_DEG, samples: int = LEVER_SAMPLES
) -> np.ndarray:
    """The part's centre from the hexapod's pivot (mm, robot frame), seen by the reconstruction: each
    servoed rotation ``k`` (rx, rz) by ``+-step_deg`` about the pivot moves the reconstructed centre
    by ``+-step e_k x lever``; the least-squares lever of those central differences (components no
    servoed rotation sees are 0: they move nothing). Leaves the rig where it was (up to the moves'
    arrival errors); ``samples`` frames averaged per standstill."""
    if not step_deg > 0:
        raise ValueError(f"step_deg: expected > 0, got {step_deg}")
    rotations = [d for d in ("rx", "rz") if d in scheme.dofs]
    if not rotations:
        return np.zeros(3)
    rows, displacements = [], []
    for dof in rotations:
        axis = np.eye(3)[POSE_KEYS.index(dof) - 3]
        seen = []
        for move in (step_deg, -2.0 * step_deg):
            rig.move_relative({dof: move})
            seen.append(scheme.reconstruct(measure_mean(rig, samples)).position)
        rig.move_relative({dof: step_deg})
        # e_k x lever = K lever with K the cross-product matrix of e_k.
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rows.append(2.0 * np.radians(step_deg) * k)
        displacements.append(seen[0] - seen[1])
    lever, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(displacements), rcond=None)
    return np.asarray(lever, float)
