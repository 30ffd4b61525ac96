"""Acquisition of the clear imaging planes with the calibration sphere (paper III.A).

For each microscope the hexapod carries the sphere over a grid of positions across the field of
view; at each it sweeps the sphere along the microscope's viewing axis through the depth of field,
scores each image with a focus measure and takes the best-focus offset from a parabola through the
sharpest sample and its neighbours. The sphere centre imaged there, with the hexapod's position,
is one point of the clear imaging plane. The points feed :func:`~.planes.calibrate_from_points`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .. import _native
from ..vocabulary import DOF_MASKS
from .planes import Calibration, CalibrationError, calibrate_camera, provenance

# Viewing axis and the two lateral axes of each microscope, as hexapod pose keys.
SWEEP_AXES = {"m1": ("ty", ("tz", "tx")), "m2": ("tz", ("ty", "tx")), "m3": ("ty", ("tz", "tx"))}
_KEYS = DOF_MASKS["3dof"]


class SphereRig(Protocol):
    def grab(self, camera: str) -> Any:
        """An image (numpy array) of microscope ``camera`` ("m1", "m2" or "m3")."""
        ...

    def move_absolute(self, pose: Mapping[str, float]) -> None: ...

    def position(self) -> dict[str, float]: ...

    def halt(self) -> None: ...


@dataclass(frozen=True)
class SweepPlan:
    """Per microscope: lateral grid half-width and count, depth sweep span and count (mm)."""

    lateral_mm: float = 0.3
    lateral_n: int = 3
    depth_span_mm: Mapping[str, float] | None = None  # default: the paper's depths of field
    depth_n: int = 11

    def __post_init__(self) -> None:
        if self.lateral_n < 3:  # 2 x 2 = 4 points would determine the homography exactly
            raise ValueError(
                f"lateral_n: expected at least 3 (a {self.lateral_n} x {self.lateral_n} grid is too few "
                f"points to over-determine the 8-parameter homography), got {self.lateral_n}"
            )
        if self.depth_n < 3:
            raise ValueError(f"depth_n: expected at least 3 (the focus parabola), got {self.depth_n}")

    def span(self, camera: str) -> float:
        spans = self.depth_span_mm or {"m1": 0.43, "m2": 1.73, "m3": 0.43}
        return float(spans[camera])


def best_focus(offsets: np.ndarray, scores: np.ndarray) -> float:
    """Offset of the focus peak: the vertex of the parabola through the best sample and its two
    neighbours. Raises :class:`CalibrationError` when the peak is at the end of the sweep."""
    offsets, scores = np.asarray(offsets, float), np.asarray(scores, float)
    i = int(np.argmax(scores))
    if i == 0 or i == len(scores) - 1:
        raise CalibrationError(
            f"the focus peak is at the end of the sweep ({offsets[i]:+.3f} mm): "
            "the clear imaging plane is outside it"
        )
    x, y = offsets[i - 1 : i + 2], scores[i - 1 : i + 2]
    a, b, _ = np.polyfit(x, y, 2)
    return float(-b / (2 * a)) if a < 0 else float(x[1])


def acquire_plane(
    rig: SphereRig,
    camera: str,
    centre: Mapping[str, float],
    plan: SweepPlan,
    focus: Callable[[Any], float],
    locate: Callable[[Any], Sequence[float]],
) -> tuple[np.ndarray, np.ndarray]:
    """Best-focus sphere positions (n x 3, mm, hexapod frame) and their image centres (n x 2, px)."""
    depth_key, (lat_a, lat_b) = SWEEP_AXES[camera]
    grid = np.linspace(-plan.lateral_mm, plan.lateral_mm, plan.lateral_n)
    depths = np.linspace(-plan.span(camera) / 2, plan.span(camera) / 2, plan.depth_n)
    points, pixels = [], []
    for a in grid:
        for b in grid:
            pose = {**centre, lat_a: centre[lat_a] + a, lat_b: centre[lat_b] + b}
            scores = []
            for d in depths:
                rig.move_absolute({**pose, depth_key: centre[depth_key] + d})
                scores.append(focus(rig.grab(camera)))
            pose[depth_key] = centre[depth_key] + best_focus(depths, np.array(scores))
            rig.move_absolute(pose)
            pixels.append([float(v) for v in locate(rig.grab(camera))[:2]])
            points.append([pose[k] for k in _KEYS])
    return np.array(points), np.array(pixels)


def _default_locate(image: Any) -> Sequence[float]:
    sphere = _native.fit_sphere(image)
    return (sphere.xc, sphere.yc)


def calibrate_with_sphere(
    rig: SphereRig,
    centres: Mapping[str, Mapping[str, float]],
    *,
    plan: SweepPlan = SweepPlan(),
    focus: Callable[[Any], float] | None = None,
    locate: Callable[[Any], Sequence[float]] | None = None,
    rig_name: str = "unknown",
    max_rms_px: float = 1.0,
    max_plane_mm: float = 0.02,
) -> Calibration:
    """Calibrate the three microscopes; ``centres[camera]`` is the hexapod pose (tx, ty, tz) that puts
    the sphere near the middle of that microscope's view. Any failure halts the hexapod and raises
    (a fit that does not fit raises :class:`CalibrationError`)."""
    focus = focus or _native.focus_measure
    locate = locate or _default_locate
    cameras = {}
    try:
        for camera in ("m1", "m2", "m3"):
            points, pixels = acquire_plane(rig, camera, dict(centres[camera]), plan, focus, locate)
            cameras[camera] = calibrate_camera(
                camera, points, pixels, max_rms_px=max_rms_px, max_plane_mm=max_plane_mm
            )
    except BaseException:
        rig.halt()
        raise
    return Calibration(cameras, provenance(rig_name, cameras, plan=vars(plan)))
