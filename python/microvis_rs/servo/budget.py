"""The precision budget of a run: how finely the rig sees (feature noise mapped to the pose) and how
finely it places (the hexapod's minimum increment), and the floor they set for the final error.

Per servoed axis ``i`` (mm or deg):

- ``sigma_i``, the pose noise of one frame: the features' scatter over frames at standstill mapped
  to the pose by the scheme itself, i.e. the std of its error estimate over those frames (through
  ``L^+`` for IBVC, through the reconstruction and the calibration for PBVC);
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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import paper
from ..vocabulary import FEATURE_NAMES, POSE_KEYS, Measurement, feature_difference, is_rotation
from .loop import ErrorSource
from .model import StopCondition
from .rig import ServoRig, measure_settled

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
# Frames whose scatter gives the noise (std to ~20 %). The tracker's own per-feature std is no
# measure of it: on the rendered rig it is ~15 times the frame-to-frame scatter of the ellipse
# centres (it includes the rim's fixed irregularity), so the budget measures the scatter.
SCATTER_FRAMES = 12
# The tracker's reported std is calibrated to the frame-to-frame scatter for the rim fits (within
# 1.1-1.8x on the rendered rig), not for the side view's end edges: their line fits count the edges'
# irregularity as noise (x0's reported std is ~15x its scatter at standstill).
SIDE_VIEW_EDGE = FEATURE_NAMES.index("x0")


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


def standstill_frames(rig: ServoRig, frames: int = SCATTER_FRAMES) -> list[Measurement]:
    """``frames`` single measurements at standstill (of a settled tracker), for
    :func:`measured_pose_noise`."""
    if frames < 2:
        raise ValueError(f"frames: expected >= 2 to measure a scatter, got {frames}")
    return [measure_settled(rig) for _ in range(frames)]


def measured_pose_noise(scheme: ErrorSource, frames: Sequence[Measurement]) -> np.ndarray:
    """Per-DOF pose noise of one frame: the scatter (std) of the scheme's error estimate over
    ``frames`` taken at standstill, i.e. the features' scatter mapped through ``L^+`` (IBVC) or the
    reconstruction and the calibration (PBVC)."""
    if len(frames) < 2:
        raise ValueError(f"frames: expected >= 2 to measure a scatter, got {len(frames)}")
    return np.std([scheme.error(f)[0] for f in frames], axis=0, ddof=1)


def feature_scatter(frames: Sequence[Measurement]) -> np.ndarray:
    """Per-feature std over ``frames`` (angle features as wrapped differences from the first)."""
    return np.std([feature_difference(f.s, frames[0].s) for f in frames], axis=0, ddof=1)


def feature_bias_bound(frames: Sequence[Measurement]) -> np.ndarray | None:
    """Per feature, the largest bias bound over ``frames`` (None if a frame has none)."""
    bounds = [f.bias_bound for f in frames if f.bias_bound is not None]
    return np.max(bounds, axis=0) if len(bounds) == len(frames) else None


@dataclass(frozen=True)
class CalibratedStd:
    """The features' noise for the weights: ``features`` (16, px and rad) is the tracker's reported
    std (median over the frames) with the side view's x0 replaced by its scatter; ``edge_centre_px``
    is one end-edge centre's scatter (rms over both edges and both coordinates), what PBVC weights
    the side view by."""

    features: np.ndarray
    edge_centre_px: float


def calibrated_std(frames: Sequence[Measurement]) -> CalibratedStd:
    """The side view's noise measured as its scatter over ``frames`` at standstill (see
    :data:`SIDE_VIEW_EDGE`), the other features' as the tracker reports it."""
    if len(frames) < 2:
        raise ValueError(f"frames: expected >= 2 to measure a scatter, got {len(frames)}")
    std = np.median([f.std for f in frames], axis=0)
    std[SIDE_VIEW_EDGE] = feature_scatter(frames)[SIDE_VIEW_EDGE]
    edges = np.std([f.edge_centres.ravel() for f in frames], axis=0, ddof=1)
    return CalibratedStd(std, float(np.sqrt(np.mean(edges**2))))


@dataclass(frozen=True)
class PrecisionBudget:
    """See the module docstring. Arrays follow ``dofs`` (mm or deg)."""

    dofs: tuple[str, ...]
    pose_noise: np.ndarray  # one frame
    min_increment: np.ndarray
    repeatability: np.ndarray
    teach_samples: int
    resolution_source: str
    scatter_frames: int
    feature_scatter: np.ndarray  # 16, px and rad
    # 16, px and rad: the largest bound over the frames on the features' bias (a partly hidden rim,
    # uneven face reflectance; None without one). Teaching by showing cancels a bias the fit
    # reproduces; it is no noise, so not in the floor, but a biased feature is only as repeatable
    # as its fit (on the realistic preset, microscope 3's is not: see tests/test_servo_realistic.py).
    feature_bias_bound: np.ndarray | None = None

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
            "feature_scatter": [round(float(v), 7) for v in self.feature_scatter],
            "feature_bias_bound": None
            if self.feature_bias_bound is None
            else [round(float(v), 7) for v in self.feature_bias_bound],
            "scatter_frames": self.scatter_frames,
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


def precision_budget(
    scheme: ErrorSource, frames: Sequence[Measurement], rig: Any, teach_samples: int
) -> PrecisionBudget:
    """The budget of ``scheme`` on ``rig`` from ``frames`` taken at standstill (near the goal) and a
    goal taught from ``teach_samples`` frames."""
    if teach_samples < 1:
        raise ValueError(f"teach_samples: expected >= 1, got {teach_samples}")
    noise = measured_pose_noise(scheme, frames)
    resolution = hexapod_resolution(rig)
    index = [POSE_KEYS.index(d) for d in scheme.dofs]
    return PrecisionBudget(
        scheme.dofs,
        noise,
        np.asarray(resolution.min_increment, float)[index],
        np.asarray(resolution.repeatability, float)[index],
        teach_samples,
        resolution.source,
        len(frames),
        feature_scatter(frames),
        feature_bias_bound(frames),
    )
