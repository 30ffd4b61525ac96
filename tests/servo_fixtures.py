"""Shared set-ups of the servo and calibration tests (synthetic plants; no images)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from microvis_rs import paper
from microvis_rs.calibration import SweepPlan, calibrate_from_points, calibrate_with_sphere
from microvis_rs.simulation.plants import CylinderPlant

# Eqs. 27 (5-DOF IBVC) and 25 (3-DOF) of the paper: rows in the order of eq. 11, columns the DOFs.
EQ27 = paper.JACOBIANS["eq27_5dof"]
EQ25 = paper.JACOBIANS["eq25_3dof"]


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


def assert_halted_by_the_watchdog(result, settings, periods: int) -> None:
    """A continuous run halted by its frame watchdog after ``periods`` ticks without a frame:
    after the last command only empty ticks, fewer than the watchdog's periods, none sent stale."""
    assert (result.status, result.reason) == ("halted", "watchdog"), result.message
    assert f"no new frame for {periods} periods" in result.message
    ticks = [r.extra["tick"] for r in result.history if "tick" in r.extra]
    last_command = max(i for i, t in enumerate(ticks) if t["status"] == "command")
    assert all(t["status"] == "no-frame" for t in ticks[last_command + 1 :])
    assert len(ticks) - 1 - last_command < settings.watchdog_periods
