"""focus_measure: peaks at the clear imaging plane of a through-focus sequence; bad input."""

import microvis_rs
import numpy as np
import pytest
from _side_render import Strip, render_strip
from microvis_rs import FOCUS_METHODS, focus_measure

SHAPE = (120, 160)
STRIP = Strip(80.3, 60.2, 0.05, 110.0, 40.0)
FOCUS_Z = 4


@pytest.fixture(scope="module")
def through_focus():
    """Defocus blur grows linearly with the distance from the focal plane (z = FOCUS_Z); low
    noise, as the Laplacian variance has a noise floor of 20 sigma_n^2."""
    return [
        render_strip(SHAPE, STRIP, blur_sigma=0.7 + 0.6 * abs(z - FOCUS_Z), noise_sigma=0.5, seed=z)
        for z in range(9)
    ]


@pytest.mark.parametrize("method", FOCUS_METHODS)
def test_peaks_at_the_focal_plane_and_falls_off_monotonically(through_focus, method):
    scores = np.array([focus_measure(img, method=method) for img in through_focus])
    assert int(np.argmax(scores)) == FOCUS_Z, scores
    assert np.all(np.diff(scores[: FOCUS_Z + 1]) > 0), scores
    assert np.all(np.diff(scores[FOCUS_Z:]) < 0), scores


def test_roi_dtype_and_constant_images(through_focus):
    img = through_focus[FOCUS_Z]
    roi = (20, 10, 100, 80)
    assert focus_measure(img, roi) == pytest.approx(focus_measure(np.ascontiguousarray(img[10:90, 20:120])))
    assert focus_measure(img.astype(np.uint16) * 256) == pytest.approx(focus_measure(img) * 256**2, rel=1e-6)
    assert focus_measure(np.full((50, 50), 77, np.uint8)) == 0.0
    assert set(FOCUS_METHODS) == {"tenengrad", "laplacian_variance", "brenner", "normalized_variance"}
    assert microvis_rs.focus_measure is focus_measure


def test_bad_arguments():
    img = np.zeros((20, 20), np.uint8)
    with pytest.raises(ValueError, match="unknown focus measure"):
        focus_measure(img, method="sharpness")
    with pytest.raises(TypeError, match="uint8 or uint16"):
        focus_measure(img.astype(np.float32))
    with pytest.raises(ValueError, match="3x3"):
        focus_measure(np.zeros((2, 20), np.uint8))
    with pytest.raises(ValueError, match="roi"):
        focus_measure(img, roi=(15, 15, 10, 10))


# -- gating: a view too defocused to trust ------------------------------------------------------


def test_the_rim_blur_tells_a_view_too_defocused_to_trust():
    """Moving the part along Y takes both end faces out of microscopes 1 and 3's focal planes: the
    blur measured on the rim follows the scene's defocus (the chamfer widens the edge a little) and
    `defocused` flips beyond the depth of field's edge (MAX_TRUSTED_BLUR_PX)."""
    from microvis_rs.simulation.scene import scene_preset

    scene = scene_preset("realistic")
    seen = set()
    for ty in (0.0, 0.1, 0.2, 0.3, 0.45):
        pose = [0.02, ty, -0.01, 0.0, 0.0, 0.0]
        for index in (1, 3):
            truth = scene.defocus_sigma(index, pose)
            fit = microvis_rs.fit_ellipse(scene.render(index, pose, seed=3), polarity="bright")
            assert fit.blur_px == pytest.approx(truth, abs=0.35), (ty, index)
            if abs(truth - microvis_rs.MAX_TRUSTED_BLUR_PX) > 0.3:
                assert fit.defocused == (truth > microvis_rs.MAX_TRUSTED_BLUR_PX), (ty, index, fit.blur_px)
                seen.add(fit.defocused)
    assert seen == {True, False}
    assert microvis_rs.MAX_TRUSTED_BLUR_PX == 2.5
    given = microvis_rs.Ellipse(10.0, 10.0, 5.0, 4.0, 0.0)
    assert np.isnan(given.blur_px) and not given.defocused
