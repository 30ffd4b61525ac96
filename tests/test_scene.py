"""The simulated rig: geometry, ground truth vs measurements on rendered images, cameras."""

import math
from dataclasses import replace

import numpy as np
import pytest
from microvis_rs.io.frames import Frame
from microvis_rs.simulation.cameras import SimCamera
from microvis_rs.simulation.scene import PAPER_H, Scene

START = np.array([0.7, 0.3, 0.1, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def scene():
    return Scene(rim_irregularity_mm=0.0)


def apply_h(h, pts):
    hom = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return hom[:, :2] / hom[:, 2:3]


def moments(img, background):
    w = np.abs(img - background)
    y, x = np.mgrid[: img.shape[0], : img.shape[1]]
    m = w.sum()
    cx, cy = (w * x).sum() / m, (w * y).sum() / m
    cov = (
        np.array(
            [
                [(w * (x - cx) ** 2).sum(), (w * (x - cx) * (y - cy)).sum()],
                [(w * (x - cx) * (y - cy)).sum(), (w * (y - cy) ** 2).sum()],
            ]
        )
        / m
    )
    return cx, cy, cov


def test_plane_points_land_where_the_paper_homographies_put_them(scene):
    pts = np.array([[0.0, 0.0], [1.5, -0.7], [3.0, 2.0]])
    for i in (1, 2, 3):
        np.testing.assert_allclose(scene.plane_to_image(i, pts), apply_h(PAPER_H[i - 1], pts), atol=1e-9)
    # A robot point projects through its plane coordinates: the sensor centre sees the
    # pose-0 target centre in every microscope.
    centre = np.array([[(scene.width - 1) / 2, (scene.height - 1) / 2]])
    for i in (1, 2, 3):
        np.testing.assert_allclose(scene.project(i, np.array([scene.target_centre])), centre, atol=1e-9)


def test_microscope_1_is_flipped(scene):
    unflipped = Scene(
        rim_irregularity_mm=0.0,
        microscopes=(replace(scene.microscopes[0], flip_horizontal=False), *scene.microscopes[1:]),
    )
    flipped = scene.render(1, START, noise=False, float_output=True)
    mirror = unflipped.render(1, START, noise=False, float_output=True)
    np.testing.assert_allclose(flipped, mirror[:, ::-1], atol=1e-6)
    # As in the paper, the flip makes microscope 1 image like microscope 3: +tx moves both
    # end-face ellipses the same way; without the flip they move in opposite directions.
    d = np.array([0.1, 0, 0, 0, 0, 0])
    for sc, same in [(scene, True), (unflipped, False)]:
        f0, f1 = sc.ground_truth(START)["features"], sc.ground_truth(START + d)["features"]
        assert (np.sign(f1[0] - f0[0]) == np.sign(f1[5] - f0[5])) == same


def test_poses_move_the_features_in_the_documented_directions(scene):
    f0 = scene.ground_truth(np.zeros(6))["features"]
    mm = 0.1
    for axis, checks in {
        0: [(0, 322.0), (5, 284.8)],  # tx: end faces move along image x (H11 px/mm)
        2: [(1, -322.4), (6, -287.3)],  # tz: end faces move up (y falls)
        1: [(14, 198.6)],  # ty: the side view's edge centre moves along x
    }.items():
        pose = np.zeros(6)
        pose[axis] = mm
        f1 = scene.ground_truth(pose)["features"]
        for k, px_per_mm in checks:
            # within 10 %: the projective terms of H change the local scale a little
            assert (f1[k] - f0[k]) / mm == pytest.approx(px_per_mm, rel=0.1), (axis, k)
    # rx about the distant pivot (30 mm below) moves the target along -Y: side view x falls.
    f1 = scene.ground_truth([0, 0, 0, 0.1, 0, 0])["features"]
    assert f1[14] - f0[14] == pytest.approx(-198.6 * 30 * math.radians(0.1), rel=0.05)
    # rz turns the cylinder's axis, which tilts the silhouette lines of microscope 2.
    f1 = scene.ground_truth([0, 0, 0, 0, 0, 0.5])["features"]
    assert abs(f1[11] - f0[11]) == pytest.approx(math.radians(0.5), rel=0.1)


def test_end_face_moments_match_the_true_ellipses(scene):
    gt = scene.ground_truth(START)
    for i, ell in [(1, gt["ellipse1"]), (3, gt["ellipse3"])]:
        img = scene.render(i, START, noise=False, float_output=True)
        cx, cy, cov = moments(img, scene.dark_level)
        assert cx == pytest.approx(ell[0], abs=1e-4) and cy == pytest.approx(ell[1], abs=1e-4)
        sigma = gt["blur_sigma"][i - 1]
        evals, evecs = np.linalg.eigh(cov - (sigma**2 + 1 / 12) * np.eye(2))
        # a filled ellipse has variances a^2/4, b^2/4 along its axes
        assert 2 * math.sqrt(evals[1]) == pytest.approx(ell[2], abs=0.01)
        assert 2 * math.sqrt(evals[0]) == pytest.approx(ell[3], abs=0.01)
        if ell[2] / ell[3] > 1.02:
            theta = math.atan2(evecs[1, 1], evecs[0, 1])
            assert math.remainder(theta - ell[4], math.pi) == pytest.approx(0.0, abs=0.01)


def test_irregular_rim_stays_within_its_amplitude_of_the_ellipse():
    sc = Scene()  # default rim: 2 um RMS, i.e. ~0.65 px
    gt = sc.ground_truth(START)
    img = sc.render(1, START, noise=False, float_output=True)
    cx, cy, _ = moments(img, sc.dark_level)
    assert math.hypot(cx - gt["ellipse1"][0], cy - gt["ellipse1"][1]) < 0.02


def test_side_view_edges_along_a_column_match_the_true_lines(scene):
    gt = scene.ground_truth(START)
    img = scene.render(2, START, noise=False, float_output=True)
    bright, dark = scene.bright_level, scene.dark_level
    x = round(gt["edge_centres"][:, 0].mean())
    col = img[:, x]
    for rho, alpha in gt["lines"]:
        y_true = (rho - x * math.cos(alpha)) / math.sin(alpha)
        y0, y1 = round(y_true) - 30, round(y_true) + 30
        fraction_dark = (bright - col[y0 : y1 + 1]) / (bright - dark)
        # the column sum of a blurred straight edge locates it exactly (blur keeps mass)
        if fraction_dark[-1] > 0.5:  # upper edge: the part is below
            y_meas = y1 + 0.5 - fraction_dark.sum()
        else:
            y_meas = y0 - 0.5 + fraction_dark.sum()
        assert y_meas == pytest.approx(y_true, abs=2e-3)


def test_blur_grows_outside_the_depth_of_field(scene):
    sig = [scene.defocus_sigma(1, [0, ty, 0, 0, 0, 0]) for ty in (0.0, 0.1, 0.215, 0.4)]
    assert sig[0] == pytest.approx(1.0) and sig[2] == pytest.approx(2.5, rel=1e-3)
    assert sig[0] < sig[1] < sig[2] < sig[3]
    assert scene.defocus_sigma(2, [0, 0, 0.865, 0, 0, 0]) == pytest.approx(2.5, rel=1e-3)
    assert scene.defocus_sigma(2, [0, 0.4, 0, 0, 0, 0]) == pytest.approx(1.0)  # Y is not its depth
    # measured on the images: the extra variance of the blurred disc is sigma^2
    ell = {ty: scene.ground_truth([0, ty, 0, 0, 0, 0])["ellipse1"] for ty in (0.0, 0.4)}
    for ty, want in [(0.0, sig[0]), (0.4, sig[3])]:
        img = scene.render(1, [0, ty, 0, 0, 0, 0], noise=False, float_output=True)
        _, _, cov = moments(img, scene.dark_level)
        extra = np.trace(cov) / 2 - (ell[ty][2] ** 2 + ell[ty][3] ** 2) / 8 - 1 / 12
        assert math.sqrt(extra) == pytest.approx(want, rel=0.02)


def test_back_lit_views_and_12_bit_output():
    sc = Scene(bits=12, microscopes=tuple(replace(m, lighting="back") for m in Scene().microscopes))
    img = sc.render(3, START, seed=1)
    assert img.dtype == np.uint16 and img.max() <= 4095
    gt = sc.ground_truth(START)["ellipse3"]
    xc, yc = round(gt[0]), round(gt[1])
    assert img[yc, xc] < 35 * 16 + 100 and img[20, 20] > 205 * 16 - 150  # dark part, bright field
    # the rod hangs below the part in an end view; above it the field is clear
    assert img[yc + 400, xc] < 35 * 16 + 100 and img[yc - 400, xc] > 205 * 16 - 150


def test_noise_has_shot_and_read_components():
    sc = Scene()
    a, b = sc.render(1, START, seed=5), sc.render(1, START, seed=5)
    np.testing.assert_array_equal(a, b)
    bg = sc.render(1, START, seed=6)[:200, :200].astype(float)
    want = math.sqrt(sc.read_noise**2 + sc.shot_gain * sc.dark_level + 1 / 12)
    assert bg.std() == pytest.approx(want, rel=0.05)


def test_sphere_target_images_as_circles_of_its_diameter():
    sc = Scene(target="sphere")
    gt = sc.ground_truth(np.zeros(6))["sphere_ellipses"]
    assert gt[1][2] == pytest.approx(0.25 * 322, rel=0.02)
    assert gt[2][2] == pytest.approx(0.25 * 199, rel=0.02)
    img = sc.render(2, np.zeros(6), noise=False)
    assert img[int(gt[2][1]), int(gt[2][0])] < 50


def test_target_offset_pushes_the_target():
    sc = Scene(rim_irregularity_mm=0.0)
    pushed = sc.with_offset([0.2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(
        pushed.ground_truth(np.zeros(6))["features"], sc.ground_truth([0.2, 0, 0, 0, 0, 0])["features"]
    )


def test_sim_camera_grabs_frames_at_the_source_pose():
    pose = {"p": START.copy()}
    cam = SimCamera(Scene(), 2, lambda: pose["p"], seed=3)
    f0 = cam.grab(1.0)
    pose["p"] = START + np.array([0.05, 0, 0, 0, 0, 0])
    f1 = cam.grab(1.0)
    assert isinstance(f0, Frame) and f0.image.shape == (2048, 2448) and f0.camera == "sim://2"
    assert (f0.index, f1.index) == (0, 1) and f1.timestamp > f0.timestamp
    np.testing.assert_allclose(f1.meta["pose"], pose["p"])
    assert not np.array_equal(f0.image, f1.image)


def test_sim_camera_faults_and_validation():
    cam = SimCamera(Scene(), 1, lambda: np.zeros(6), drop_rate=1.0)
    with pytest.raises(TimeoutError, match="sim://1"):
        cam.grab(0.01)
    shaky = SimCamera(Scene(), 3, lambda: np.zeros(6), vibration=(0.001, 0.0))
    assert np.abs(shaky.grab(1.0).meta["pose"][:3]).max() > 0
    with pytest.raises(ValueError, match="index"):
        SimCamera(Scene(), 4, lambda: np.zeros(6))
    with pytest.raises(ValueError, match="drop_rate"):
        SimCamera(Scene(), 1, lambda: np.zeros(6), drop_rate=2.0)
    with pytest.raises(ValueError, match="pose"):
        Scene().render(1, [np.nan] * 6)
