"""Sub-pixel edge points (detect_edges): position along the rim, direction, chains, dtypes."""

import microvis_rs as mv
import numpy as np
import pytest

DISC = (160.3, 150.8, 90.0, 90.0, 0.0)
BLUR = 1.5


def radial(points):
    return np.hypot(points[:, 0] - DISC[0], points[:, 1] - DISC[1])


def test_points_lie_on_the_blurred_rim():
    img = mv.render_ellipse_image(320, 300, DISC, blur_sigma=BLUR, noise_sigma=1.0)
    pts = mv.detect_edges(img, sigma=1.5)
    assert pts.shape[1] == 6 and len(pts) > 500
    # The gradient peak of a blurred disc sits at R - s^2 / (2 R) with s^2 = blur^2 + smoothing^2
    # + 1/12 (pixel box): the curvature bias fit_ellipse corrects.
    expected = DISC[2] - (BLUR**2 + 1.5**2 + 1 / 12) / (2 * DISC[2])
    r = radial(pts)
    assert abs(np.median(r) - expected) < 0.01
    assert np.sqrt(np.mean((r - expected) ** 2)) < 0.05
    # Gradient direction: dark -> bright, i.e. inward for a bright disc.
    inward = -(pts[:, :2] - DISC[:2]) / r[:, None]
    assert np.all(np.sum(inward * pts[:, 2:4], axis=1) > 0.99)
    assert np.all(pts[:, 4] > 15.0)
    assert set(np.unique(pts[:, 5])) == {0.0}


def test_uint16_strided_and_roi_agree():
    img16 = mv.render_ellipse_image(
        320, 300, DISC, blur_sigma=BLUR, bits=16, inside=200.0 * 256, outside=50.0 * 256
    )
    pts16 = mv.detect_edges(img16, sigma=1.5, low=5.0 * 256, high=15.0 * 256)
    assert abs(np.median(radial(pts16)) - DISC[2]) < 0.05
    img = mv.render_ellipse_image(320, 300, DISC, blur_sigma=BLUR)
    view = img[20:290, 40:300]
    from_view = mv.detect_edges(view)
    from_roi = mv.detect_edges(img, roi=(40, 20, 260, 270))
    assert np.allclose(from_view[:, :2] + [40, 20], from_roi[:, :2])


def test_thresholds_and_chains():
    img = mv.render_ellipse_image(320, 300, DISC, blur_sigma=BLUR)
    assert len(mv.detect_edges(img, low=200.0, high=300.0)) == 0
    assert len(mv.detect_edges(np.full((50, 50), 7, np.uint8))) == 0
    # Two discs: two chains.
    two = img.copy()
    two[10:40, 10:40] = 220
    pts = mv.detect_edges(two)
    assert len(np.unique(pts[:, 5])) == 2


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"sigma": 0.1}, "sigma"), ({"sigma": float("nan")}, "sigma"), ({"low": 10.0, "high": 5.0}, "low")],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mv.detect_edges(np.zeros((50, 50), np.uint8), **kwargs)
    with pytest.raises(TypeError, match="dtype"):
        mv.detect_edges(np.zeros((50, 50), np.float64))
