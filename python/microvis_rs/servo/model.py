"""Shared vocabulary of the servo schemes: DOF names and masks, measurements, stop conditions, errors.

Units: mm and degrees for poses and moves (GCS), pixels for image features (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

POSE_KEYS = ("tx", "ty", "tz", "rx", "ry", "rz")
GCS_AXES = ("X", "Y", "Z", "U", "V", "W")
DOF_MASKS: dict[str, tuple[str, ...]] = {
    "3dof": ("tx", "ty", "tz"),
    "5dof": ("tx", "ty", "tz", "rx", "rz"),
    "6dof": POSE_KEYS,
}
FEATURE_NAMES = (
    "x1",
    "y1",
    "a1",
    "b1",
    "theta1",
    "x2",
    "y2",
    "a2",
    "b2",
    "theta2",
    "rho1",
    "alpha1",
    "rho2",
    "alpha2",
    "x0",
    "y0",
)
# Features that are angles: their differences are wrapped into [-pi, pi] (paper eq. 7).
ANGLE_FEATURES = frozenset({"theta1", "theta2", "alpha1", "alpha2"})
_ANGLE_INDEX = np.array([i for i, name in enumerate(FEATURE_NAMES) if name in ANGLE_FEATURES])


class ServoError(RuntimeError):
    """A servo task could not start or had to stop; ``reason`` is a short machine-readable code."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class JacobianRejected(ServoError):
    """The estimated image Jacobian is singular or too ill-conditioned to servo with."""

    def __init__(self, message: str) -> None:
        super().__init__("ill-conditioned-jacobian", message)


class GoalOutsideWorkspace(ServoError):
    def __init__(self, message: str) -> None:
        super().__init__("goal-outside-workspace", message)


def resolve_dofs(dofs: str | Sequence[str]) -> tuple[str, ...]:
    """``"3dof"``/``"5dof"``/``"6dof"`` or a sequence of pose keys, returned in pose order."""
    if isinstance(dofs, str):
        if dofs not in DOF_MASKS:
            raise ValueError(
                f"dofs: expected one of {sorted(DOF_MASKS)} or a list of {POSE_KEYS}, got {dofs!r}"
            )
        return DOF_MASKS[dofs]
    names = list(dofs)
    unknown = [d for d in names if d not in POSE_KEYS]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(f"dofs: expected distinct names among {POSE_KEYS}, got {names!r}")
    return tuple(k for k in POSE_KEYS if k in names)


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


def is_rotation(dof: str) -> bool:
    return dof.startswith("r")


@dataclass(frozen=True)
class Measurement:
    """One measurement of the three microscopes.

    ``s``/``std``: the 16 features of eq. 11 (px and rad) and their standard deviations;
    ``ellipse_centres``: ``(2, 2)`` px, the end-face ellipse centres in microscopes 1 and 3;
    ``edge_centres``: ``(2, 2)`` px, the two end-edge centres in microscope 2 (for PBVC);
    ``truth``: the true pose ``[tx..rz]`` in simulation, else None.
    """

    s: np.ndarray
    std: np.ndarray
    ellipse_centres: np.ndarray
    edge_centres: np.ndarray
    truth: np.ndarray | None = None
    timestamp: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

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


def feature_difference(s: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``s - reference`` with the angle features wrapped into [-pi, pi] (eq. 7)."""
    d = np.asarray(s, dtype=float) - np.asarray(reference, dtype=float)
    d[_ANGLE_INDEX] = np.remainder(d[_ANGLE_INDEX] + math.pi, 2.0 * math.pi) - math.pi
    return d


@dataclass(frozen=True)
class StopCondition:
    """Stop when every translation error is below ``translation_um`` and every rotation error below
    ``rotation_deg`` (the paper's criterion, per experiment)."""

    translation_um: float = 10.0
    rotation_deg: float = 0.02

    def __post_init__(self) -> None:
        for name in ("translation_um", "rotation_deg"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"StopCondition.{name}: expected a positive number, got {value!r}")

    def tolerances(self, dofs: Sequence[str]) -> np.ndarray:
        """Per-DOF tolerance in mm or degrees."""
        return np.array([self.rotation_deg if is_rotation(d) else self.translation_um * 1e-3 for d in dofs])

    def met(self, error: np.ndarray, dofs: Sequence[str]) -> bool:
        return bool(np.all(np.abs(error) < self.tolerances(dofs)))
