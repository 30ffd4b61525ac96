"""The realistic scene preset and robust, honestly-uncertain ellipse fits on it."""

import math
from dataclasses import replace

import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs.simulation import realistic
from microvis_rs.simulation.scene import SCENE_KEYS, Scene, parse_scene_table, scene_preset

POSE = [0.02, 0.01, -0.01, 0.0, 0.0, 0.0]


def centre_error(fit, truth):
    return math.hypot(fit.xc - truth[0], fit.yc - truth[1])


def total(fit, k):
    """Parameter ``k``'s whole uncertainty: the noise std and the bias bound of a rim's gap."""
    return math.hypot(fit.std[k], fit.bias_bound[k])


def centre_uncertainty(fit):
    return math.hypot(total(fit, 0), total(fit, 1))


def fit_or_none(image):
    try:
        return mv.fit_ellipse(image, polarity="bright")
    except mv.FeatureNotFound:
        return None


# -- the preset --------------------------------------------------------------------------------


def test_every_realistic_key_is_a_scene_key_and_off_in_the_default_scene():
    default = Scene()
    for key in realistic.REALISTIC:
        assert key in SCENE_KEYS
    assert realistic.is_plain(default)
    assert default.chamfer_mm == 0.0 and default.occlusion_fraction == 0.0 and default.part_dust == 0
    scene = scene_preset("realistic", vignetting=0.0)
    assert scene.vignetting == 0.0 and scene.machining_marks == 0.06
    assert [m.focus_offset_mm for m in scene.microscopes] == [0.05, 0.0, -0.05]
    with pytest.raises(ValueError, match=r"\[scene\]\.preset"):
        parse_scene_table({"preset": "dirty"})
    with pytest.raises(ValueError, match=r"\[scene\]\.vignetting"):
        parse_scene_table({"vignetting": 1.5})


@pytest.fixture(scope="module")
def realistic_views():
    scene = scene_preset("realistic")
    return scene, [scene.render(i, POSE, seed=3) for i in (1, 2, 3)]


def test_the_realistic_views_show_what_a_microscope_adds(realistic_views):
    scene, (v1, v2, v3) = realistic_views
    plain = Scene().render(2, POSE, seed=3)
    for view in (v1, v3):
        assert view.dtype == np.uint8 and view.shape == (2048, 2448)
        assert (view == 255).sum() > 200  # the highlight saturates

    # vignetting and gradient: the backlit background follows the illumination gain
    def gain(x, y):
        gx, gy = scene.illumination_gradient
        r2 = ((x - 1224) ** 2 + (y - 1024) ** 2) / (1224**2 + 1024**2)
        return 1 + gx * (x - 1224) / 2448 + gy * (y - 1024) / 2048 - scene.vignetting * r2

    ratio = v2[:50, :50].mean() / v2[1000:1050, 200:250].mean()
    assert ratio == pytest.approx(gain(24.5, 24.5) / gain(224.5, 1024.5), abs=0.02)
    assert plain[:50, :50].mean() == pytest.approx(plain[1000:1050, 200:250].mean(), rel=0.02)
    # hot pixels at full scale where the backlit background is dim (fraction 2e-4)
    corner = v2[:300, :300]
    assert 5 <= (corner == 255).sum() <= 40
    # defocus follows the focal-plane offsets: 0.05 mm off a 0.43 mm depth of field
    assert scene.defocus_sigma(1, np.zeros(6)) == pytest.approx(1.0 + 1.5 * 0.05 / 0.215)


def test_twelve_bit_output_and_the_dust_moving_with_the_part():
    scene = scene_preset("realistic", bits=12)
    img = scene.render(3, POSE, seed=1)
    assert img.dtype == np.uint16 and img.max() == 4095
    _, here = scene.shapes(3, POSE)
    _, moved = scene.shapes(3, [POSE[0] + 0.01, *POSE[1:]])
    shift = np.array(moved[0][1]).mean(axis=0) - np.array(here[0][1]).mean(axis=0)
    dust_here, dust_moved = here[2][1], moved[2][1]  # rim, chamfer ring's face, then the dust
    # (the homography is projective: the rim's mean and a grain move alike to 0.01 px, not exactly)
    assert np.allclose(np.subtract(dust_moved[:2], dust_here[:2]), shift, atol=0.01)
    assert np.linalg.norm(shift) > 2.0


def test_the_face_the_microscopes_see_is_the_flat_inside_the_chamfer(realistic_views):
    scene, (v1, _, v3) = realistic_views
    truth = scene.ground_truth(POSE)
    for view, key in ((v1, "ellipse1"), (v3, "ellipse3")):
        fit = mv.fit_ellipse(view, polarity="bright")
        true = truth[key]
        assert centre_error(fit, true) < max(5 * centre_uncertainty(fit), 0.1)
        for k in (2, 3):  # semi-axes: right within the reported uncertainty (the rim is 15 % hidden)
            assert abs(fit.to_tuple()[k] - true[k]) < max(5 * total(fit, k), 0.1)
        assert fit.bias_bound[0] > 0  # the hidden rim flags itself


# -- robust fits on the degraded generator -----------------------------------------------------


@pytest.mark.parametrize("seed", [16, 1, 2, 3])
def test_no_silent_wrong_answer_over_1000_degraded_images(seed):
    """Defocus with face mottle shifts whole rims' edges by 0.1-0.2 px: bias_bound reports it."""
    rng = np.random.default_rng(seed)
    wrong, found = [], 0
    for k in range(1000):
        degradation = realistic.DEGRADATIONS[k % len(realistic.DEGRADATIONS)]
        image, truth = realistic.degraded_ellipse(
            rng, degradation, width=320, height=280, occlusion=rng.uniform(0.0, 0.3)
        )
        fit = fit_or_none(image)
        if fit is None:
            continue
        found += 1
        err = centre_error(fit, truth)
        if err > 5 * centre_uncertainty(fit) and err > 0.1:
            wrong.append((k, degradation, err, fit.std[:2], fit.bias_bound[:2]))
    assert not wrong, wrong[:5]
    assert found >= 950


def test_fifteen_percent_of_the_rim_hidden_still_fits():
    rng = np.random.default_rng(15)
    results = [fit_or_none(realistic.degraded_ellipse(rng, "occlusion")[0]) for _ in range(100)]
    assert sum(r is not None for r in results) >= 95


@pytest.mark.parametrize("degradation", ["texture", "vignetting", "dust"])
def test_accuracy_with_texture_vignetting_and_dust(degradation):
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(20):
        image, truth = realistic.degraded_ellipse(rng, degradation)
        fit = mv.fit_ellipse(image, polarity="bright")
        errs.append([fit.xc - truth[0], fit.yc - truth[1], fit.a - truth[2], fit.b - truth[3]])
    e = np.array(errs)
    centre_rms = math.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))
    axes_rms = np.sqrt(np.mean(e[:, 2:] ** 2, axis=0))
    assert centre_rms <= 0.01, centre_rms
    assert np.all(axes_rms <= 0.05), axes_rms


@pytest.mark.parametrize(("degradation", "occlusion"), [("clean", 0.0), ("all", 0.0), ("all", 0.15)])
def test_reported_std_is_within_2x_of_the_scatter(degradation, occlusion):
    """Same geometry and degradations, new pixel noise each frame (a static part filmed repeatedly).
    With 15 % of the rim hidden the std stays the noise's; the hidden rim's bias goes to bias_bound."""
    fits = []
    for noise_seed in range(80):
        image, _ = realistic.degraded_ellipse(
            np.random.default_rng(8), degradation, occlusion=occlusion, noise_seed=noise_seed
        )
        fit = fit_or_none(image)
        if fit is not None:
            fits.append(fit)
    assert len(fits) >= 76
    xy = np.array([[f.xc, f.yc] for f in fits])
    scatter = xy.std(axis=0, ddof=1)
    reported = np.array([f.std[:2] for f in fits]).mean(axis=0)
    ratio = reported / scatter
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)), ratio
    if occlusion:  # the hidden rim flags itself
        bias_bound = np.array([f.bias_bound[:2] for f in fits]).mean(axis=0)
        assert np.all(bias_bound > 10 * reported), bias_bound


# -- the calibration sphere under uneven illumination ------------------------------------------


@pytest.mark.parametrize(
    "keys",
    [{"illumination_gradient": [0.3, 0.2]}, {"vignetting": 0.3}, {"preset": "realistic"}],
    ids=["gradient", "vignetting", "realistic"],
)
def test_the_sphere_is_found_under_an_illumination_gradient_and_vignetting(keys):
    """The back-lit microscope 2 is where they spread the background over more grey levels than
    separate it from the small sphere; the fit matches the one on the evenly lit image."""
    lit = replace(parse_scene_table(keys)[0], target="sphere")
    even = replace(Scene(), target="sphere")
    for index in (1, 2, 3):
        for pose in ([0.0] * 6, [0.3, 0.0, 0.3, 0.0, 0.0, 0.0], [-0.3, 0.1, -0.3, 0.0, 0.0, 0.0]):
            fit = mv.fit_sphere(lit.render(index, pose, seed=1))
            reference = mv.fit_sphere(even.render(index, pose, seed=1))
            assert np.allclose(fit.to_tuple(), reference.to_tuple(), atol=0.02), (index, pose)


# -- the tracked fit on the full preset depends on the image alone -------------------------------


@pytest.fixture(scope="module")
def jaw_scene():
    """Microscope 3 at the 5-DOF servo's goal on the full preset: the jaw hides 15 % of the rim."""
    from microvis_rs.experiments.paper_experiments import PAPER_EXPERIMENTS

    scene = scene_preset("realistic")
    return scene, np.array(PAPER_EXPERIMENTS["ibvc-5dof"].goal)


def agree(a, b, k):
    """Parameter ``k`` of two fits of one image agrees within 3x the noise std they report."""
    return abs(a.to_tuple()[k] - b.to_tuple()[k]) <= 3.0 * math.hypot(a.std[k], b.std[k])


@pytest.mark.parametrize("offset_um", [(0.4, 0.0, 0.0), (0.0, 0.0, -0.4), (0.0, 0.0, 0.4), (-0.3, 0.0, 0.6)])
def test_the_tracked_fit_next_to_a_jaw_does_not_depend_on_the_previous_fit(jaw_scene, offset_um):
    """The jaw's straight edge at the ends of the rim's gap was kept or not depending on the band
    (tracked y 0.31 px from the full-frame fit's, b traded against it): the same frame tracked
    from fits ~0.1 px apart, and searched over the whole frame, agrees within 3x the std."""
    scene, goal = jaw_scene
    frame = scene.render(3, goal, seed=1)
    full = mv.fit_ellipse(frame, polarity="bright")
    before = goal + np.concatenate([np.asarray(offset_um) * 1e-3, np.zeros(3)])
    tracker = mv.EllipseTracker(polarity="bright")
    previous = tracker.update(scene.render(3, before, seed=2))
    assert math.hypot(previous.xc - full.xc, previous.yc - full.yc) > 0.05
    tracked = tracker.update(frame)
    assert not tracker.reacquired
    for k in range(4):  # xc, yc, a, b
        assert agree(tracked, full, k), (k, tracked.to_tuple(), full.to_tuple(), tracked.std, full.std)


def test_the_tracked_fit_next_to_a_jaw_scatters_as_its_std_says(jaw_scene):
    """Consecutive frames of a part at rest: the centre's scatter is within 2x the reported std
    (it drifted over the first frames by 0.05 px while the band collected the jaw's edge)."""
    scene, goal = jaw_scene
    tracker = mv.EllipseTracker(polarity="bright")
    fits = [tracker.update(scene.render(3, goal, seed=10 + s)) for s in range(12)]
    for k in (0, 1):
        scatter = np.std([f.to_tuple()[k] for f in fits], ddof=1)
        reported = np.mean([f.std[k] for f in fits])
        assert reported / 2 <= scatter <= 2 * reported, (k, scatter, reported)
