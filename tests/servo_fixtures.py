"""Shared set-ups of the servo and calibration tests (synthetic plants; no images)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from microvis_rs.calibration import SweepPlan, calibrate_from_points, calibrate_with_sphere
from microvis_rs.servo.plant import CylinderPlant

# Eq. 27 of the paper (5-DOF IBVC), rows in the order of eq. 11, columns tx ty tz rx rz.
EQ27 = np.array([
    [-25.89, -10.79, 4.316, 6.47, -12.94], [-226.9, -94.54, 37.82, 56.72, -113.45],
    [0.2200, -0.092, 0.0367, 0.055, -0.11], [-15.35, -6.399, 2.559, 3.84, -7.679],
    [-11.44, -4.768, 1.907, 2.86, -5.722], [-40.27, -16.78, 6.712, 10.06, -20.13],
    [-181.5, -75.63, 30.25, 45.37, -90.76], [3.68, 1.534, -0.614, -0.092, 1.84],
    [1.78, 0.744, -0.297, -0.044, 0.893], [-0.7192, -0.299, -0.119, -0.179, -0.359],
    [-123.44, -51.43, 20.57, 30.86, -61.72], [-0.4359, -0.181, 0.072, -0.108, -0.217],
    [-127.1, -52.96, 21.19, 31.78, -63.56], [-0.3180, -0.132, 0.053, 0.079, -0.159],
    [-73.99, -30.83, 12.33, 18.49, -36.99], [-132.37, -55.15, 22.06, 33.09, -66.18],
])  # fmt: skip
EQ25 = np.array([
    [-39.43, -12.48, 6.572], [-295.2, -93.49, 49.20], [-0.455, -0.144, -0.076], [-15.25, -4.832, 2.543],
    [-9.121, -2.888, 1.520], [-48.91, -15.49, 8.153], [-255.6, -80.95, 42.61], [3.110, -0.9849, -0.5183],
    [1.182, 0.374, -0.196], [1.122, 0.355, -0.187], [-175.9, -55.69, 29.31], [-0.211, -0.038, -0.020],
    [-179.4, -56.82, 9.151], [-0.0055, -0.0017, 0.0009], [-0.0055, -0.0017, 9.150], [-178.2, -56.44, 29.70],
])  # fmt: skip


def plant_jacobian(plant: CylinderPlant, pose=(0.0,) * 6, step: float = 1e-4) -> np.ndarray:
    """The plant's 16 x 6 Jacobian (per mm and deg) by central differences: the paper's
    sensitivities (eq. 26 homographies) on the paper's geometry."""
    pose = np.asarray(pose, float)
    columns = []
    for j in range(6):
        d = np.zeros(6)
        d[j] = step
        columns.append((plant.measure(pose + d).s - plant.measure(pose - d).s) / (2 * step))
    return np.array(columns).T


def plane_observations(plant: CylinderPlant, n: int = 12, seed: int = 0, noise_px: float = 0.0):
    """Sphere centres on each clear imaging plane and their pixels."""
    rng = np.random.default_rng(seed)
    observations = {}
    for name, cam in plant.microscopes.items():
        points = cam.origin + rng.uniform(-0.4, 0.4, (n, 2)) @ cam.axes
        pixels = np.array([cam.pixel(p) for p in points]) + rng.normal(0.0, noise_px, (n, 2))
        observations[name] = (points, pixels)
    return observations


class SphereOnScene:
    """The render scene's calibration sphere on the hexapod: an 'image' is the sphere's outline
    centre and a focus score falling with the scene's defocus blur (exact, no rendering)."""

    def __init__(self, scene):
        self.scene = scene
        self.pose = np.zeros(6)
        self.halts = 0

    def move_absolute(self, pose):
        for key, value in pose.items():
            self.pose[("tx", "ty", "tz").index(key)] = value

    def position(self):
        return dict(zip(("tx", "ty", "tz"), self.pose[:3], strict=True))

    def halt(self):
        self.halts += 1

    def grab(self, camera):
        index = int(camera[1])
        centre = self.scene.ground_truth(self.pose)["sphere_ellipses"][index][:2]
        return SimpleNamespace(focus=1.0 / self.scene.defocus_sigma(index, self.pose) ** 2, pixel=centre)


def scene_truth_calibration(sphere_scene):
    """The clear-plane calibration of the render scene's rig from its sphere's exact centres (ground
    truth: unit tests only, in tests whose name says so)."""
    home = {"tx": 0.0, "ty": 0.0, "tz": 0.0}
    return calibrate_with_sphere(
        SphereOnScene(sphere_scene),
        dict.fromkeys(("m1", "m2", "m3"), home),
        plan=SweepPlan(lateral_mm=0.4, lateral_n=3, depth_n=9),
        focus=lambda img: img.focus,
        locate=lambda img: img.pixel,
        rig_name="scene",
    )


def truth_calibration(plant: CylinderPlant, **kwargs):
    """A calibration from the synthetic plant's exact plane points (ground truth: unit tests only,
    in tests whose name says so)."""
    return calibrate_from_points(plane_observations(plant, **kwargs), rig="synthetic")
