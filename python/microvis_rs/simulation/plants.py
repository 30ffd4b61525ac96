"""Synthetic plants for tests and quick studies: features = f(pose) with a known smooth f.

- :class:`CylinderPlant`: the paper's geometry without images. A cylinder (axis +Y) on a rod off
  the hexapod's pivot, three orthographic microscopes whose clear imaging planes are tilted slightly
  from the robot axes and map to pixels through the paper's homographies (eq. 26). It yields the 16
  features of eq. 11, the ellipse and end-edge centres PBVC needs, and their standard deviations.
- :class:`ScenePlant`: the renderer's scene geometry (ground-truth features, no images).
- :class:`LinearPlant`: ``s = s0 + L pose``, exact for step-count tests.
- :class:`SyntheticRig`: a rig the servo drives (:class:`~microvis_rs.servo.rig.ServoRig`) around
  either plant, with feature noise, a measurement delay, an actuator deadband and scale error,
  feature loss and a workspace.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import paper
from .._native import FeatureNotFound
from ..clock import WALL_CLOCK, RigClock
from ..errors import SafetyError
from ..vocabulary import POSE_KEYS, Measurement, pose_dict, pose_vector, workspace_violation
from .scene import rotation_matrix

# The paper's normalised homographies (eq. 26): clear imaging plane (mm) -> image (px). Read-only,
# shared by every plant: each plant works on its own copy.
PAPER_HOMOGRAPHIES = paper.HOMOGRAPHIES
_X, _Y, _Z = np.eye(3)


def map_homography(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """One point through a 3 x 3 homography (the plant's own projection, not a fitted model)."""
    w = h[2, 0] * xy[0] + h[2, 1] * xy[1] + h[2, 2]
    return (h[:2, :2] @ xy + h[:2, 2]) / w


def _homography_jacobian(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    w = h[2, 0] * xy[0] + h[2, 1] * xy[1] + h[2, 2]
    image = (h[:2, :2] @ xy + h[:2, 2]) / w
    return (h[:2, :2] - np.outer(image, h[2, :2])) / w


def feature_std(s: np.ndarray, edges: np.ndarray, centre_std_px: float, edge_std_px: float) -> np.ndarray:
    """A noise model of the 16 features: ellipse centres and axes and line offsets to
    ``centre_std_px``; an ellipse orientation to ``2 c / (a - b)`` (undefined for a circle); a line
    angle to ``c sqrt(12) / length`` (a line fit over the silhouette's length); ``x0, y0`` to
    ``edge_std_px / sqrt(2)`` (the mean of two irregular end edges)."""
    c = centre_std_px
    theta = [min(math.pi, 2.0 * c / max(s[i + 2] - s[i + 3], 1e-9)) for i in (0, 5)]
    alpha = c * math.sqrt(12.0) / max(float(np.linalg.norm(edges[1] - edges[0])), 1e-9)
    x0 = edge_std_px / math.sqrt(2.0)
    return np.array([c, c, c, c, theta[0], c, c, c, c, theta[1], c, alpha, c, alpha, x0, x0])


def measurement_from_features(
    s: np.ndarray, edges: np.ndarray, truth: np.ndarray, centre_std_px: float, edge_std_px: float
) -> Measurement:
    return Measurement(
        s=s,
        std=feature_std(s, edges, centre_std_px, edge_std_px),
        ellipse_centres=s[[0, 1, 5, 6]].reshape(2, 2),
        edge_centres=edges,
        truth=truth,
    )


@dataclass(frozen=True)
class Microscope:
    """An orthographic microscope: it projects along ``view`` (the normal of its clear imaging
    plane through ``origin``) and maps plane coordinates along ``axes`` (2 x 3) to pixels by ``h``."""

    view: np.ndarray
    axes: np.ndarray
    origin: np.ndarray
    h: np.ndarray

    def chart(self, p: np.ndarray) -> np.ndarray:
        """Plane coordinates (mm) of the projection of robot point ``p``."""
        return self.axes @ (p - self.origin)

    def pixel(self, p: np.ndarray) -> np.ndarray:
        return map_homography(self.h, self.chart(p))

    def pixel_jacobian(self, p: np.ndarray) -> np.ndarray:
        """d pixel / d p (2 x 3) at ``p``."""
        return _homography_jacobian(self.h, self.chart(p)) @ self.axes


def tilted_microscope(
    nominal_view: np.ndarray,
    nominal_axes: np.ndarray,
    tilt_deg: Sequence[float],
    origin: np.ndarray,
    h: np.ndarray,
) -> Microscope:
    """Axes and view of a microscope whose frame is rotated by small angles ``tilt_deg`` (about X,
    Y, Z) from the nominal robot-aligned one."""
    r = rotation_matrix(*tilt_deg)
    return Microscope(view=r @ nominal_view, axes=nominal_axes @ r.T, origin=np.asarray(origin, float), h=h)


@dataclass
class CylinderPlant:
    """The target and the three microscopes; ``measure(pose)`` gives noise-free features and stds.

    Defaults follow the paper's rig: homographies of eq. 26, target 1 mm x 3 mm, 15 mm rod between
    the pivot and the target, planes tilted by about a degree. ``centre_std_px`` is the 1-sigma
    noise of an ellipse centre or axis; lines and end edges scale from it (``edge_std_px``).
    """

    length_mm: float = 3.0
    radius_mm: float = 0.5
    pivot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rod_mm: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 15.0]))
    tilts_deg: Mapping[str, Sequence[float]] = field(
        default_factory=lambda: {"m1": (0.0, 0.0, 1.2), "m2": (0.8, -0.6, 0.0), "m3": (0.0, 0.5, -0.9)}
    )
    homographies: Mapping[str, np.ndarray] = field(default_factory=lambda: dict(PAPER_HOMOGRAPHIES))
    centre_std_px: float = 0.05
    edge_std_px: float = 0.3
    microscopes: dict[str, Microscope] = field(init=False)

    def __post_init__(self) -> None:
        centre = self.pivot + self.rod_mm
        half = 0.5 * self.length_mm * _Y
        # Nominal frames (paper III.A): X_ei along robot Z, Y_ei along robot X; m1/m3 look along Y
        # from either end, m2 along Z at the side (its plane coordinates along Y and X).
        nominal = {
            "m1": (_Y, np.array([_Z, _X]), centre - half),
            "m3": (-_Y, np.array([_Z, _X]), centre + half),
            "m2": (_Z, np.array([_Y, _X]), centre),
        }
        self.microscopes = {
            name: tilted_microscope(
                view, axes, self.tilts_deg[name], origin, np.array(self.homographies[name], float)
            )
            for name, (view, axes, origin) in nominal.items()
        }

    def end_centres(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """End-face centres P1 (towards m1), P2 (towards m3) and the unit axis, robot frame (mm)."""
        r = rotation_matrix(*pose[3:])
        centre = self.pivot + r @ self.rod_mm + pose[:3]
        axis = r @ _Y
        half = 0.5 * self.length_mm * axis
        return centre - half, centre + half, axis

    def _ellipse(self, cam: Microscope, p: np.ndarray, axis: np.ndarray) -> np.ndarray:
        u1 = np.cross(axis, _X)
        u1 /= np.linalg.norm(u1)
        u2 = np.cross(axis, u1)
        image = cam.pixel_jacobian(p) @ np.column_stack([u1, u2]) * self.radius_mm
        left, sv, _ = np.linalg.svd(image)
        theta = math.atan2(left[1, 0], left[0, 0])
        theta = (
            theta - math.pi if theta > math.pi / 2 else theta + math.pi if theta <= -math.pi / 2 else theta
        )
        centre = cam.pixel(p)
        return np.array([centre[0], centre[1], sv[0], sv[1], theta])

    def _silhouettes(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        cam = self.microscopes["m2"]
        q1, q2 = cam.chart(p1), cam.chart(p2)
        direction = (q2 - q1) / np.linalg.norm(q2 - q1)
        normal = np.array([-direction[1], direction[0]])
        lines = []
        for side in (-1.0, 1.0):
            a = map_homography(cam.h, q1 + side * self.radius_mm * normal)
            b = map_homography(cam.h, q2 + side * self.radius_mm * normal)
            d = (b - a) / np.linalg.norm(b - a)
            n = np.array([-d[1], d[0]])
            rho = float(n @ a)
            if rho < 0:
                rho, n = -rho, -n
            lines.append((rho, math.atan2(n[1], n[0])))
        lines.sort()
        return np.array([lines[0][0], lines[0][1], lines[1][0], lines[1][1]])

    def measure(self, pose: Sequence[float] | np.ndarray) -> Measurement:
        pose = pose_vector(pose)
        p1, p2, axis = self.end_centres(pose)
        e1 = self._ellipse(self.microscopes["m1"], p1, axis)
        e2 = self._ellipse(self.microscopes["m3"], p2, axis)
        m2 = self.microscopes["m2"]
        edges = np.array([m2.pixel(p1), m2.pixel(p2)])
        s = np.concatenate([e1, e2, self._silhouettes(p1, p2), edges.mean(axis=0)])
        return measurement_from_features(s, edges, pose, self.centre_std_px, self.edge_std_px)


@dataclass
class ScenePlant:
    """The render branch's scene (``microvis_rs.simulation.scene.Scene``) as a plant: its exact
    ground-truth features, without rendering or feature extraction (noise is added by the rig)."""

    scene: Any
    centre_std_px: float = 0.05
    edge_std_px: float = 0.3

    def measure(self, pose: Sequence[float] | np.ndarray) -> Measurement:
        pose = pose_vector(pose)
        truth = self.scene.ground_truth(pose)
        edges = np.asarray(truth["edge_centres"], float)
        return measurement_from_features(
            np.asarray(truth["features"], float), edges, pose, self.centre_std_px, self.edge_std_px
        )


@dataclass
class LinearPlant:
    """``s = s0 + L pose`` (L: 16 x 6 per mm and degree), features ``std`` everywhere."""

    jacobian: np.ndarray
    s0: np.ndarray = field(default_factory=lambda: np.full(16, 1000.0))
    std: float | np.ndarray = 0.05

    def measure(self, pose: Sequence[float] | np.ndarray) -> Measurement:
        pose = pose_vector(pose)
        s = np.asarray(self.s0, float) + np.asarray(self.jacobian, float) @ pose
        return Measurement(
            s=s,
            std=np.broadcast_to(np.asarray(self.std, float), (16,)).copy(),
            ellipse_centres=s[[0, 1, 5, 6]].reshape(2, 2),
            edge_centres=np.array([s[14:16] - 1.0, s[14:16] + 1.0]),
            truth=pose,
        )


class SyntheticRig:
    """A servo rig (:class:`~microvis_rs.servo.rig.ServoRig`) around a plant's
    ``measure(pose) -> Measurement``.

    ``noise`` scales Gaussian noise of each feature's std (0: noise-free); ``delay`` measures the
    pose of ``delay`` moves ago; ``deadband`` (per pose key) ignores smaller moves on that axis (a
    minimum increment); ``actuator_scale`` multiplies every move (a model error); ``lose_feature_after``
    raises ``FeatureNotFound`` from that many measurements on; ``workspace`` refuses moves outside it
    (like the hexapod's soft limits, with ``SafetyError``); ``max_step`` (pose keys -> mm or degrees)
    is the per-move limit it reports to the servo, which clamps its moves to it. ``clock``: the rig
    clock (no time model: moves and measurements take only the time computing them takes).
    """

    def __init__(
        self,
        plant: CylinderPlant | ScenePlant | LinearPlant | Callable[[np.ndarray], Measurement],
        pose: Sequence[float] = (0.0,) * 6,
        *,
        noise: float = 1.0,
        seed: int = 0,
        delay: int = 0,
        deadband: Mapping[str, float] | None = None,
        actuator_scale: float | Sequence[float] = 1.0,
        lose_feature_after: int | None = None,
        workspace: Mapping[str, tuple[float, float]] | None = None,
        max_step: Mapping[str, float] | None = None,
        clock: RigClock = WALL_CLOCK,
    ) -> None:
        self.clock = clock
        self.max_step = dict(max_step) if max_step else None
        self._measure = plant.measure if hasattr(plant, "measure") else plant
        self.pose = pose_vector(pose)
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.delay = delay
        self.deadband = np.array([(deadband or {}).get(k, 0.0) for k in POSE_KEYS])
        self.actuator_scale = np.broadcast_to(np.asarray(actuator_scale, float), (6,)).copy()
        self.lose_feature_after = lose_feature_after
        self.workspace = dict(workspace) if workspace else None
        self.history: list[np.ndarray] = [self.pose.copy()]
        self.moves: list[dict[str, float]] = []
        self.measurements = 0
        self.halts = 0

    def measure(self) -> Measurement:
        self.measurements += 1
        if self.lose_feature_after is not None and self.measurements > self.lose_feature_after:
            raise FeatureNotFound("end face 2: no ellipse edge points in microscope 3")
        seen = self.history[max(0, len(self.history) - 1 - self.delay)]
        clean = self._measure(seen)
        if self.noise == 0:
            return clean
        s_noise = self.rng.normal(0.0, 1.0, 16) * clean.std * self.noise
        edge_noise = self.rng.normal(0.0, 1.0, (2, 2)) * clean.std[14] * math.sqrt(2.0) * self.noise
        s = clean.s + s_noise
        edges = clean.edge_centres + edge_noise
        s[14:16] = edges.mean(axis=0)
        return Measurement(
            s=s,
            std=clean.std,
            ellipse_centres=s[[0, 1, 5, 6]].reshape(2, 2),
            edge_centres=edges,
            truth=self.pose.copy(),
        )

    def move_relative(self, du: Mapping[str, float]) -> None:
        step = pose_vector(du, "du")
        self._go(self.pose + np.where(np.abs(step) < self.deadband, 0.0, step * self.actuator_scale))
        self.moves.append(dict(du))

    def move_absolute(self, pose: Mapping[str, float] | Sequence[float]) -> None:
        target = self.pose.copy()
        if isinstance(pose, Mapping):
            for key, value in pose.items():
                target[POSE_KEYS.index(key)] = float(value)
        else:
            target = pose_vector(pose)
        self._go(target)

    def _go(self, target: np.ndarray) -> None:
        problem = workspace_violation(self.workspace, target)
        if problem is not None:
            raise SafetyError(f"move refused: {problem}")
        self.pose = target
        self.history.append(target.copy())

    def disturb(self, pose: Sequence[float]) -> None:
        """Push the target to ``pose`` (a hand disturbance, not a commanded move)."""
        self.pose = pose_vector(pose)
        self.history.append(self.pose.copy())

    def position(self) -> dict[str, float]:
        return pose_dict(self.pose)

    def halt(self) -> None:
        self.halts += 1
