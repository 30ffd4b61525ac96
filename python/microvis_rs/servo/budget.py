"""The precision budget of a run: how finely the rig sees (feature noise mapped to the pose) and how
finely it places (the hexapod's minimum increment), and the floor they set for the final error.

Per servoed axis ``i`` (mm or deg):

- ``sigma_i``, the pose noise of one frame: the per-feature std of the goal measurement
  (:attr:`Measurement.std`, the tracker's own estimate, per frame) mapped to the pose through
  ``G = L^+`` (IBVC: ``sqrt(diag(G S G^T))``, ``S = diag(std^2)``) or through the reconstruction
  and the calibration (PBVC: the same propagation with the finite-difference Jacobian of the
  reconstructed pose error with respect to the ellipse and end-edge centres);
- the estimated error after averaging ``N`` frames at standstill, against a goal taught from
  ``N_t`` frames, scatters by ``sigma_i sqrt(1/N + 1/N_t)`` (the goal's part is one fixed offset
  for the whole run);
- ``q_i``, the minimum increment: every target is rounded to it, a uniform error of sigma
  ``q_i / sqrt(12)``;
- the floor ``3 sqrt(sigma_i^2 (1/N + 1/N_t) + q_i^2 / 12)`` (3 sigma): what a perfect last move
  leaves. A stop tolerance equal to the floor keeps the true error within twice the floor.

The hexapod's figures come from the rig, never from the simulator's state: the emulator's
configuration (its specification) on ``sim://``, else :data:`ASSUMED_HEXAPOD` (a documented
assumption for a hexapod of the paper's class, not a measurement of this one).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import paper
from .ibvc import IBVC
from .model import POSE_KEYS, Measurement, StopCondition, is_rotation
from .pbvc import PBVC

# An M-810-class hexapod (the paper's): repeatability from the paper's table, minimum increment
# 0.1 um / 1e-4 deg (assumption; PI quotes 0.1-0.5 um for this class). Used when the rig does not
# say (hardware), and named as an assumption in every budget that uses it.
_URAD_TO_DEG = math.degrees(1e-6)
ASSUMED_HEXAPOD = {
    "min_increment": (1e-4,) * 6,
    "repeatability": (
        *(um * 1e-3 for um in paper.REPEATABILITY_UM),
        *(urad * _URAD_TO_DEG for urad in paper.REPEATABILITY_URAD),
    ),
}
# Frames averaged at most at one standstill (the budget's sample count is capped here).
MAX_SAMPLES = 32
_FD_STEP_PX = 1e-3  # finite-difference step of the PBVC propagation (the reconstruction is smooth)


@dataclass(frozen=True)
class HexapodResolution:
    """The hexapod's positioning figures, 6 values each ``[X Y Z U V W]`` (mm, deg), and their source."""

    min_increment: tuple[float, ...]
    repeatability: tuple[float, ...]
    source: str


def hexapod_resolution(rig: Any) -> HexapodResolution:
    """The emulator's configured increment and repeatability behind a ``sim://`` hexapod, else the
    documented assumption :data:`ASSUMED_HEXAPOD`."""
    emulator = getattr(getattr(rig, "hexapod", None), "emulator", None)
    if emulator is not None:
        config = emulator.config
        return HexapodResolution(
            tuple(config.min_increment), tuple(config.repeatability), "emulator configuration"
        )
    return HexapodResolution(
        ASSUMED_HEXAPOD["min_increment"],
        ASSUMED_HEXAPOD["repeatability"],
        "assumption: M-810 class (0.1 um, 1e-4 deg increments; the paper's repeatability)",
    )


def ibvc_pose_noise(scheme: IBVC, std: np.ndarray) -> np.ndarray:
    """Per-DOF pose noise of one frame with per-feature noise ``std``: ``sqrt(diag(G S G^T))``."""
    g = scheme.model.control_matrix
    return np.sqrt((g**2) @ (np.asarray(std, float) ** 2))


def pbvc_pose_noise(scheme: PBVC, at: Measurement, std: np.ndarray) -> np.ndarray:
    """Per-DOF pose noise of one frame at ``at``: the reconstruction's Jacobian with respect to the
    ellipse centres (noise of x1 y1, x2 y2) and the two end-edge centres (each sqrt(2) times the noise
    of their mean x0 y0), propagated as for IBVC."""
    std = np.asarray(std, float)
    sigma = np.array([std[0], std[1], std[5], std[6], *(np.array([std[14], std[15]] * 2) * math.sqrt(2.0))])
    index = [POSE_KEYS.index(d) for d in scheme.dofs]
    base = np.concatenate([at.ellipse_centres.ravel(), at.edge_centres.ravel()])

    def error(inputs: np.ndarray) -> np.ndarray:
        m = dataclasses.replace(
            at, ellipse_centres=inputs[:4].reshape(2, 2), edge_centres=inputs[4:].reshape(2, 2)
        )
        return scheme.pose_error(scheme.reconstruct(m))[index]

    columns = []
    for k in range(8):
        step = np.zeros(8)
        step[k] = _FD_STEP_PX
        columns.append((error(base + step) - error(base - step)) / (2 * _FD_STEP_PX))
    jacobian = np.array(columns).T
    return np.sqrt((jacobian**2) @ (sigma**2))


@dataclass(frozen=True)
class PrecisionBudget:
    """See the module docstring. Arrays follow ``dofs`` (mm or deg)."""

    dofs: tuple[str, ...]
    pose_noise: np.ndarray  # one frame
    min_increment: np.ndarray
    repeatability: np.ndarray
    teach_samples: int
    resolution_source: str

    def estimate_noise(self, samples: int) -> np.ndarray:
        """1 sigma of the estimated error after averaging ``samples`` frames (goal noise included)."""
        if samples < 1:
            raise ValueError(f"samples: expected >= 1, got {samples}")
        return self.pose_noise * math.sqrt(1.0 / samples + 1.0 / self.teach_samples)

    def floor(self, samples: int) -> np.ndarray:
        """The predicted floor of the final error (3 sigma of the estimate and the quantisation)."""
        return 3.0 * np.sqrt(self.estimate_noise(samples) ** 2 + self.min_increment**2 / 12.0)

    def samples_for(self, goal: StopCondition) -> int:
        """The fewest frames (up to :data:`MAX_SAMPLES`) that keep twice the floor within ``goal``
        on every axis; :data:`MAX_SAMPLES` when no count does (:meth:`reachable` says so)."""
        tolerance = goal.tolerances(self.dofs)
        for n in range(1, MAX_SAMPLES + 1):
            if np.all(2.0 * self.floor(n) <= tolerance):
                return n
        return MAX_SAMPLES

    def reachable(self, goal: StopCondition, samples: int) -> bool:
        return bool(np.all(2.0 * self.floor(samples) <= goal.tolerances(self.dofs)))

    def as_dict(self, samples: int, final_error: Sequence[float | None] | None = None) -> dict[str, Any]:
        """The budget for the report, per DOF: um for translations, deg for rotations."""

        def shown(values: Any) -> list[float | None]:
            return [
                None if v is None else round(float(v) if is_rotation(d) else float(v) * 1e3, 6)
                for d, v in zip(self.dofs, values, strict=True)
            ]

        out: dict[str, Any] = {
            "dofs": list(self.dofs),
            "units": ["deg" if is_rotation(d) else "um" for d in self.dofs],
            "pose_noise_per_frame": shown(self.pose_noise),
            "samples": samples,
            "teach_samples": self.teach_samples,
            "estimate_noise": shown(self.estimate_noise(samples)),
            "min_increment": shown(self.min_increment),
            "resolution_source": self.resolution_source,
            "predicted_floor": shown(self.floor(samples)),
        }
        if final_error is not None:
            out["final_true_error"] = shown(final_error)
        return out


def precision_budget(scheme: IBVC | PBVC, goal: Measurement, rig: Any, teach_samples: int) -> PrecisionBudget:
    """The budget of ``scheme`` at its taught ``goal`` (the mean of ``teach_samples`` frames, whose
    std is per-frame std / sqrt(teach_samples)) on ``rig``."""
    if teach_samples < 1:
        raise ValueError(f"teach_samples: expected >= 1, got {teach_samples}")
    std = goal.std * math.sqrt(teach_samples)
    if isinstance(scheme, IBVC):
        noise = ibvc_pose_noise(scheme, std)
    elif isinstance(scheme, PBVC):
        noise = pbvc_pose_noise(scheme, goal, std)
    else:
        raise TypeError(f"scheme: expected IBVC or PBVC, got {type(scheme).__name__}")
    resolution = hexapod_resolution(rig)
    index = [POSE_KEYS.index(d) for d in scheme.dofs]
    return PrecisionBudget(
        scheme.dofs,
        noise,
        np.asarray(resolution.min_increment, float)[index],
        np.asarray(resolution.repeatability, float)[index],
        teach_samples,
        resolution.source,
    )
