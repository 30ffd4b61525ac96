"""The words every layer shares, defined once: pose keys, GCS axes, DOF subsets, feature names, and
the measurement the three microscopes give (docs/conventions.md).

Units: mm and degrees for poses and moves (GCS), pixels and radians for image features. This module
is at the bottom of the layers: it imports nothing of the package but the native core.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _native

#: Pose vector order ``[tx, ty, tz, rx, ry, rz]`` ...
POSE_KEYS = ("tx", "ty", "tz", "rx", "ry", "rz")
#: ... which is the GCS axes ``X Y Z U V W`` in that order.
GCS_AXES = ("X", "Y", "Z", "U", "V", "W")
#: The named subsets of degrees of freedom, in pose order.
DOF_MASKS: dict[str, tuple[str, ...]] = {
    "3dof": ("tx", "ty", "tz"),
    "5dof": ("tx", "ty", "tz", "rx", "rz"),
    "6dof": POSE_KEYS,
}
#: The 16 features of paper eq. 11, in the native core's order (its ``FEATURE_NAMES``).
FEATURE_NAMES: tuple[str, ...] = tuple(_native.FEATURE_NAMES)
# Features that are angles: their differences are wrapped into [-pi, pi] (paper eq. 7).
ANGLE_FEATURES = frozenset({"theta1", "theta2", "alpha1", "alpha2"})
_ANGLE_INDEX = np.array([i for i, name in enumerate(FEATURE_NAMES) if name in ANGLE_FEATURES])


def is_rotation(dof: str) -> bool:
    return dof.startswith("r")


def pose_vector(pose: Mapping[str, float] | Sequence[float] | np.ndarray, what: str = "pose") -> np.ndarray:
    """A full 6-vector ``[tx, ty, tz, rx, ry, rz]`` from a 6-sequence or a mapping (pose keys or GCS
    axes; missing keys are 0)."""
    if isinstance(pose, Mapping):
        out = np.zeros(6)
        for key, value in pose.items():
            if key in POSE_KEYS:
                out[POSE_KEYS.index(key)] = float(value)
            elif key in GCS_AXES:
                out[GCS_AXES.index(key)] = float(value)
            else:
                raise ValueError(f"{what}: unknown key {key!r}; expected {POSE_KEYS} or {GCS_AXES}")
    else:
        out = np.asarray(pose, dtype=float)
        if out.shape != (6,):
            raise ValueError(f"{what}: expected 6 values [tx, ty, tz, rx, ry, rz], got shape {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what}: expected finite values, got {out.tolist()}")
    return out


def pose_dict(pose: Sequence[float] | np.ndarray) -> dict[str, float]:
    """``{tx: .., .., rz: ..}`` from a 6-vector in pose order."""
    return {k: float(v) for k, v in zip(POSE_KEYS, pose, strict=True)}


def workspace_violation(workspace: Mapping[str, tuple[float, float]] | None, pose: np.ndarray) -> str | None:
    """A message naming the first axis of ``pose`` outside ``workspace`` (pose keys -> (lo, hi))."""
    if not workspace:
        return None
    for key, (lo, hi) in workspace.items():
        value = pose[POSE_KEYS.index(key)]
        if not lo <= value <= hi:
            return f"{key} = {value:.6g} is outside [{lo:.6g}, {hi:.6g}]"
    return None


@dataclass(frozen=True)
class Measurement:
    """One measurement of the three microscopes.

    ``s``/``std``: the 16 features of eq. 11 (px and rad) and their standard deviations;
    ``ellipse_centres``: ``(2, 2)`` px, the end-face ellipse centres in microscopes 1 and 3;
    ``edge_centres``: ``(2, 2)`` px, the two end-edge centres in microscope 2 (for PBVC);
    ``truth``: the true pose ``[tx..rz]`` in simulation, else None; ``bias_bound`` (16, or None
    when the tracker gives none): the bounds on the features' systematic error (a gap in an end-face
    rim, uneven face reflectance), apart from their noise ``std``.
    """

    s: np.ndarray
    std: np.ndarray
    ellipse_centres: np.ndarray
    edge_centres: np.ndarray
    truth: np.ndarray | None = None
    timestamp: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)
    bias_bound: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name, shape in (
            ("s", (16,)),
            ("std", (16,)),
            ("ellipse_centres", (2, 2)),
            ("edge_centres", (2, 2)),
        ):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"Measurement.{name}: expected shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)
        if self.bias_bound is not None:
            bound = np.asarray(self.bias_bound, dtype=float)
            if bound.shape != (16,):
                raise ValueError(f"Measurement.bias_bound: expected shape (16,), got {bound.shape}")
            object.__setattr__(self, "bias_bound", bound)


def feature_difference(s: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``s - reference`` with the angle features wrapped into [-pi, pi] (eq. 7)."""
    d = np.asarray(s, dtype=float) - np.asarray(reference, dtype=float)
    d[_ANGLE_INDEX] = np.remainder(d[_ANGLE_INDEX] + math.pi, 2.0 * math.pi) - math.pi
    return d
