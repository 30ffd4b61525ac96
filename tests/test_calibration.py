"""Clear-imaging-plane calibration: plane fit and eq. 20, homographies, the transform chain, PBVC
geometry, the sphere sweep, and calibration files."""

import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from microvis_rs.calibration import (
    Calibration,
    CalibrationError,
    CalibrationFileError,
    SweepPlan,
    best_focus,
    calibrate_camera,
    calibrate_with_sphere,
    fit_plane,
    plane_angle_deg,
    rotation_error_deg,
)
from microvis_rs.calibration.planes import NOMINAL_FRAMES
from microvis_rs.experiments.runner import sweep_plan
from microvis_rs.simulation.plants import CylinderPlant
from microvis_rs.simulation.scene import rotation_matrix
from servo_fixtures import plane_observations, truth_calibration


def test_plane_fit_and_angle_of_eq_20():
    rng = np.random.default_rng(0)
    normal = rotation_matrix(0.0, 0.0, 1.5) @ np.array([0.0, 1.0, 0.0])  # tilted 1.5 deg about Z
    axes = np.linalg.svd(normal[None, :])[2][1:]
    points = np.array([0.2, 5.0, -0.1]) + rng.uniform(-0.5, 0.5, (20, 2)) @ axes
    abc, rms = fit_plane(points)
    assert rms < 1e-12
    np.testing.assert_allclose(points @ abc, 1.0, atol=1e-12)
    # The e1 frame's z is the robot Y (viewing axis of microscope 1): theta = arccos(C / |abc|).
    assert plane_angle_deg(abc, np.array([0.0, 1.0, 0.0])) == pytest.approx(1.5, abs=1e-9)
    with pytest.raises(CalibrationError, match="collinear"):
        fit_plane(np.outer(np.arange(5.0), [1.0, 1.0, 1.0]))


def test_pbvc_geometry_reconstructs_a_known_pose_truth_calibration():
    """Known homographies and planes (the plant's), calibrated from exact observations: the end-face
    centres, position (eq. 16) and axis rotation (eqs. 22-24) come back exactly."""
    plant = CylinderPlant()
    calibration = truth_calibration(plant)
    for name, cam in calibration.cameras.items():
        assert cam.rms_px < 1e-6 and cam.plane_rms_mm < 1e-9
        np.testing.assert_allclose(cam.view, plant.microscopes[name].view, atol=1e-9)
        tilt = math.degrees(math.acos(abs(plant.microscopes[name].view @ NOMINAL_FRAMES[name][0])))
        assert cam.theta_deg == pytest.approx(tilt, abs=1e-6)
    assert calibration.cameras["m1"].theta_deg == pytest.approx(1.2, abs=1e-6)  # the plant's tilt about Z
    pose = np.array([0.31, -0.12, 0.22, 0.25, 0.0, -0.4])
    m = plant.measure(pose)
    p1, p2, axis = plant.end_centres(pose)
    target = calibration.reconstruct(m.ellipse_centres, m.edge_centres[::-1])  # edge order does not matter
    np.testing.assert_allclose(target.p1, p1, atol=1e-9)
    np.testing.assert_allclose(target.p2, p2, atol=1e-9)
    np.testing.assert_allclose(target.position, (p1 + p2) / 2, atol=1e-9)
    assert target.gap_mm < 1e-9
    rest = plant.end_centres(np.zeros(6))[2]
    # Small rotations: the rotation vector from the rest axis is the commanded (rx, ., rz).
    np.testing.assert_allclose(rotation_error_deg(rest, axis)[[0, 2]], [0.25, -0.4], rtol=2e-3)
    np.testing.assert_allclose(rotation_error_deg(axis, axis), 0.0, atol=1e-12)


def test_pbvc_pairs_end_edges_with_end_faces_when_the_axis_is_along_y_truth_calibration():
    """Regression: with the axis along Y every end-face viewing line meets both end-edge lines, so
    the smallest gap cannot tell the edges apart; with 0.2 px of edge noise it paired them wrongly
    (axis flipped by 180 deg, ~0.25 mm error along Y on the rendered plant). Each end face must take
    the edge nearest its own microscope."""
    # Tilts as small as the rendered rig's (a 1 deg tilt would separate the pairings by itself).
    plant = CylinderPlant(tilts_deg={"m1": (0.0, 0.0, 0.02), "m2": (0.0, 0.0, 0.0), "m3": (0.0, 0.01, 0.0)})
    calibration = truth_calibration(plant)
    rng = np.random.default_rng(3)
    pose = np.array([0.1, -0.2, 0.05, 0.0, 0.0, 0.0])
    m = plant.measure(pose)
    p1, p2, axis = plant.end_centres(pose)
    for _ in range(10):
        edges = m.edge_centres + rng.normal(0.0, 0.2, (2, 2))
        for order in (slice(None), slice(None, None, -1)):
            target = calibration.reconstruct(m.ellipse_centres, edges[order])
            np.testing.assert_allclose(target.p1, p1, atol=3e-3)
            np.testing.assert_allclose(target.p2, p2, atol=3e-3)
            assert np.linalg.norm(rotation_error_deg(target.axis, axis)) < 0.1


def test_a_calibration_that_does_not_fit_is_refused():
    plant = CylinderPlant()
    points, pixels = plane_observations(plant, noise_px=3.0)["m1"]
    with pytest.raises(CalibrationError, match="m1: homography residual"):
        calibrate_camera("m1", points, pixels)
    bent = points + np.outer(np.linspace(-0.05, 0.05, len(points)) ** 2 * 40, plant.microscopes["m1"].view)
    with pytest.raises(CalibrationError, match="off their plane"):
        calibrate_camera("m1", bent, pixels)
    with pytest.raises(CalibrationError, match="at least 6 to be over-determined"):
        calibrate_camera("m1", points[:3], pixels[:3])


def test_every_homography_fit_is_over_determined():
    """4 points fit the 8-parameter homography exactly (a 'residual' of 1e-13 px says nothing): a
    fit needs 6, and every sweep plan, the quick one too, gives a 3 x 3 grid."""
    points, pixels = plane_observations(CylinderPlant(), noise_px=0.1)["m1"]
    for n in (4, 5):
        with pytest.raises(CalibrationError, match=f"m1: {n} points; .* at least 6 to be over-determined"):
            calibrate_camera("m1", points[:n], pixels[:n])
    six = calibrate_camera("m1", points[:6], pixels[:6])
    assert six.points == 6 and 1e-3 < six.rms_px < 0.3  # the noise shows: a residual, not rounding
    with pytest.raises(ValueError, match="lateral_n: expected at least 3"):
        SweepPlan(lateral_n=2)
    for quick in (True, False):
        assert sweep_plan(quick).lateral_n ** 2 >= 6


def test_save_and_load_round_trip_with_provenance_truth_calibration(tmp_path):
    calibration = truth_calibration(CylinderPlant())
    path = tmp_path / "calibration.json"
    calibration.save(path)
    loaded = Calibration.load(path)
    assert loaded.provenance["rig"] == "synthetic" and loaded.provenance["software_version"]
    assert set(loaded.provenance["residuals"]) == {"m1", "m2", "m3"} and loaded.provenance["date"]
    for name, cam in calibration.cameras.items():
        other = loaded.cameras[name]
        np.testing.assert_array_equal(other.homography, cam.homography)
        np.testing.assert_array_equal(other.axes, cam.axes)
        assert other.theta_deg == cam.theta_deg and other.points == cam.points


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda d: d["cameras"]["m2"].pop("homography"), "cameras.m2.homography"),
        (lambda d: d["cameras"]["m1"].update(axes=[[1, 0, 0]]), "cameras.m1.axes"),
        (lambda d: d["cameras"]["m3"].update(theta_deg=7.0), "cameras.m3.theta_deg"),
        (
            lambda d: d["cameras"]["m1"].update(homography=[[1, 2, 3], [2, 4, 6], [0, 0, 1]]),
            "cameras.m1.homography",
        ),
        (lambda d: d["cameras"]["m1"].update(colour="red"), "cameras.m1.colour"),
        (lambda d: d["cameras"].pop("m3"), "cameras"),
        (lambda d: d.update(version=99), "format"),
        (lambda d: d["cameras"]["m1"].update(rms_px=float("nan")), "cameras.m1.rms_px"),
    ],
)
def test_invalid_files_are_refused_naming_the_key_truth_calibration(tmp_path, edit, key):
    path = tmp_path / "calibration.json"
    truth_calibration(CylinderPlant()).save(path)
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match=f"^{re.escape(key)}:"):
        Calibration.load(path)


def test_best_focus_finds_the_peak_between_samples():
    offsets = np.linspace(-0.2, 0.2, 11)
    assert best_focus(offsets, -((offsets - 0.013) ** 2)) == pytest.approx(0.013, abs=1e-12)
    with pytest.raises(CalibrationError, match="end of the sweep"):
        best_focus(offsets, offsets)


class SphereOnHexapod:
    """The calibration sphere carried by the hexapod, seen by the plant's microscopes: an 'image'
    is its pixel centre and a focus score that peaks on the clear imaging plane."""

    def __init__(self, plant):
        self.plant = plant
        self.focus_width_mm = {"m1": 0.2, "m2": 0.8, "m3": 0.2}  # about half of each depth of field
        self.pose = {"tx": 0.0, "ty": 0.0, "tz": 0.0}
        self.halts = 0

    def centre(self):
        return np.array([self.pose["tx"], self.pose["ty"], self.pose["tz"]])

    def move_absolute(self, pose):
        self.pose.update(pose)

    def position(self):
        return dict(self.pose)

    def halt(self):
        self.halts += 1

    def grab(self, camera):
        cam = self.plant.microscopes[camera]
        depth = float(cam.view @ (self.centre() - cam.origin))
        return SimpleNamespace(
            focus=math.exp(-((depth / self.focus_width_mm[camera]) ** 2)), pixel=cam.pixel(self.centre())
        )


def test_the_sphere_sweep_recovers_planes_and_angles():
    plant = CylinderPlant()
    rig = SphereOnHexapod(plant)
    centres = {
        n: dict(zip(("tx", "ty", "tz"), cam.origin, strict=True)) for n, cam in plant.microscopes.items()
    }
    calibration = calibrate_with_sphere(
        rig, centres, plan=SweepPlan(depth_n=9), focus=lambda img: img.focus, locate=lambda img: img.pixel,
        rig_name="sphere-test",
    )  # fmt: skip
    for name, cam in calibration.cameras.items():
        truth = plant.microscopes[name]
        assert cam.points == 9
        # The parabola through three samples of the focus curve: best focus within 1 um.
        assert abs(float(truth.view @ (cam.origin - truth.origin))) < 1e-3
        assert math.degrees(math.acos(min(1.0, cam.view @ truth.view))) < 0.1
        assert cam.rms_px < 1.0
    assert calibration.provenance["rig"] == "sphere-test" and rig.halts == 0


def test_a_sweep_that_misses_the_plane_halts_and_raises():
    plant = CylinderPlant()
    rig = SphereOnHexapod(plant)
    far = {n: {"tx": 0.0, "ty": 5.0, "tz": 5.0} for n in plant.microscopes}
    with pytest.raises(CalibrationError, match="end of the sweep"):
        calibrate_with_sphere(rig, far, focus=lambda img: img.focus, locate=lambda img: img.pixel)
    assert rig.halts == 1


def test_a_sweep_whose_homography_does_not_fit_halts_and_raises():
    plant = CylinderPlant()
    rig = SphereOnHexapod(plant)
    rng = np.random.default_rng(1)
    centres = {
        n: dict(zip(("tx", "ty", "tz"), cam.origin, strict=True)) for n, cam in plant.microscopes.items()
    }
    with pytest.raises(CalibrationError, match=r"m1: homography residual .* px rms > 1 px"):
        calibrate_with_sphere(
            rig, centres, focus=lambda img: img.focus, locate=lambda img: img.pixel + rng.normal(0, 5.0, 2)
        )
    assert rig.halts == 1
