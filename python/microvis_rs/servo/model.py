"""What the servo schemes share beyond the vocabulary: DOF selection, stop conditions, errors.

Units: mm and degrees for poses and moves (GCS), pixels for image features (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..vocabulary import DOF_MASKS, POSE_KEYS, is_rotation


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
