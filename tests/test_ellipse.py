"""Ellipse API, fit_ellipse_points, tracking, the sphere and bad input."""

import math

import cv2
import microvis_rs as mv
import numpy as np
import pytest

TRUTH = (300.4, 241.7, 120.0, 85.0, 0.6)


def render(e=TRUTH, w=600, h=480, **kw):
    kw.setdefault("noise_sigma", 2.0)
    return mv.render_ellipse_image(w, h, e, **kw)


def ellipse_points(e, n, t0=0.0, t1=2 * math.pi):
    xc, yc, a, b, th = e
    t = np.linspace(t0, t1, n, endpoint=False)
    u, v = a * np.cos(t), b * np.sin(t)
    return np.column_stack(
        [xc + u * math.cos(th) - v * math.sin(th), yc + u * math.sin(th) + v * math.cos(th)]
    )


# --- the Ellipse class -------------------------------------------------------------------


def test_ellipse_normalises_axes_and_angle():
    e = mv.Ellipse(1.0, 2.0, 3.0, 5.0, 0.25)
    assert (e.a, e.b) == (5.0, 3.0)
    assert e.theta == pytest.approx(0.25 + math.pi / 2 - math.pi)
    assert mv.Ellipse(0, 0, 5, 3, math.pi).theta == pytest.approx(0.0)
    assert mv.Ellipse(0, 0, 5, 3, math.pi / 2).theta == pytest.approx(math.pi / 2)
    assert mv.Ellipse(0, 0, 5, 3, -math.pi / 2).theta == pytest.approx(math.pi / 2)
    assert tuple(e) == e.to_tuple() == (1.0, 2.0, 5.0, 3.0, e.theta)
    assert len(e) == 5
    assert e == mv.Ellipse(*e.to_tuple()) and hash(e) == hash(mv.Ellipse(*e))
    assert e.std == (0.0,) * 5 and e.inliers == 0
    assert "Ellipse(xc=1.0000" in repr(e)
    with pytest.raises(AttributeError):
        e.a = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="semi-axes"):
        mv.Ellipse(0, 0, -1, 2, 0)
    with pytest.raises(ValueError, match="NaN"):
        mv.Ellipse(0, 0, math.nan, 2, 0)


def test_opencv_conversion_both_ways():
    pts = ellipse_points(TRUTH, 400).astype(np.float32)
    e = mv.Ellipse.from_opencv(cv2.fitEllipse(pts))
    assert np.allclose(tuple(e), TRUTH, atol=2e-3)
    (cx, cy), (w, h), angle = e.to_opencv()
    assert (cx, cy) == (e.xc, e.yc)
    assert (w, h) == pytest.approx((2 * e.b, 2 * e.a))
    assert math.radians(angle) == pytest.approx((e.theta + math.pi / 2) % math.pi)


# --- fit_ellipse_points ------------------------------------------------------------------


def test_points_fit_exact_noisy_and_arcs():
    assert np.allclose(tuple(mv.fit_ellipse_points(ellipse_points(TRUTH, 50))), TRUTH, atol=1e-9)
    five = mv.fit_ellipse_points(ellipse_points(TRUTH, 5))
    assert np.allclose(tuple(five), TRUTH, atol=1e-6) and math.isnan(five.std[0])
    rng = np.random.default_rng(1)
    errs, stds = [], []
    for _ in range(40):
        pts = ellipse_points(TRUTH, 300, 0.0, math.pi) + rng.normal(0, 0.1, (300, 2))
        f = mv.fit_ellipse_points(pts)
        errs.append(np.array(tuple(f)) - TRUTH)
        stds.append(f.std)
    errs_a = np.array(errs)
    # A half arc: unbiased (Taubin + geometric), and the reported std matches the scatter.
    assert np.all(np.abs(errs_a.mean(axis=0)[:4]) < 3 * errs_a.std(axis=0)[:4] / math.sqrt(40) + 1e-3)
    assert 0.6 < np.mean(stds, axis=0)[0] / errs_a[:, 0].std() < 1.6


def test_points_fit_rejects_outliers_unless_told_not_to():
    pts = ellipse_points(TRUTH, 200)
    pts[::10] = TRUTH[:2] + 1.08 * (pts[::10] - TRUTH[:2])  # 7-10 px outside the rim
    robust = mv.fit_ellipse_points(pts)
    assert np.allclose(tuple(robust), TRUTH, atol=1e-6) and robust.inliers == 180
    plain = mv.fit_ellipse_points(pts, robust=False)
    assert abs(plain.a - TRUTH[2]) > 0.5 and plain.inliers == 200


@pytest.mark.parametrize(
    ("points", "error", "match"),
    [
        (np.zeros((4, 2)), ValueError, "at least 5"),
        (np.ones((10, 2)), ValueError, "coincide"),
        (np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]), ValueError, "ellipse"),
        (np.full((10, 2), np.nan), ValueError, "NaN"),
        (np.zeros((10, 3)), ValueError, "n x 2"),
        ([["a", "b"]] * 6, TypeError, "points"),
    ],
)
def test_points_fit_bad_input(points, error, match):
    with pytest.raises(error, match=match):
        mv.fit_ellipse_points(points)


# --- fit_ellipse on images ---------------------------------------------------------------


def test_fit_ellipse_reports_std_and_inliers():
    fit = mv.fit_ellipse(render())
    assert np.allclose(tuple(fit), TRUTH, atol=0.02)
    assert fit.inliers > 500 and 0.01 < fit.rms_px < 0.2
    assert all(0 < s < 0.01 for s in fit.std)
    assert fit.cov.shape == (5, 5) and fit.cov[0, 0] == pytest.approx(fit.std[0] ** 2)


def test_strided_roi_uint16_and_polarity():
    img = render()
    roi_view = img[100:420, 150:470]
    assert not roi_view.flags.c_contiguous
    a = mv.fit_ellipse(roi_view)
    assert a.xc == pytest.approx(TRUTH[0] - 150, abs=0.02) and a.yc == pytest.approx(TRUTH[1] - 100, abs=0.02)
    b = mv.fit_ellipse(img, roi=(150, 100, 320, 320))
    assert b.xc == pytest.approx(a.xc + 150, abs=1e-9) and b.yc == pytest.approx(a.yc + 100, abs=1e-9)
    wide = render(bits=16, inside=52000.0, outside=9000.0, noise_sigma=300.0)
    assert wide.dtype == np.uint16
    assert np.allclose(tuple(mv.fit_ellipse(wide)), TRUTH, atol=0.02)
    assert np.allclose(tuple(mv.fit_ellipse(img, polarity="bright")), TRUTH, atol=0.02)
    with pytest.raises(mv.FeatureNotFound, match="polarity"):
        mv.fit_ellipse(img, polarity="dark")
    dark = render(inside=30.0, outside=180.0)
    assert np.allclose(tuple(mv.fit_ellipse(dark, polarity="dark")), TRUTH, atol=0.02)


def test_given_blur_matches_the_measured_one():
    img = render(blur_sigma=2.0)
    measured, given = mv.fit_ellipse(img), mv.fit_ellipse(img, blur_sigma=2.0)
    assert np.allclose(tuple(measured), tuple(given), atol=0.01)
    assert np.allclose(tuple(given), TRUTH, atol=0.02)


def test_sphere_centre_and_radius():
    disc = (210.6, 190.2, 95.0, 95.0, 0.0)
    s = mv.fit_sphere(render(disc, w=420, h=400))
    assert (s.xc, s.yc, s.radius) == pytest.approx((210.6, 190.2, 95.0), abs=0.01)
    assert s.to_tuple() == (s.xc, s.yc, s.radius)
    assert all(0 < v < 0.01 for v in s.std) and s.inliers > 400
    assert "Sphere(" in repr(s)


# --- tracking ----------------------------------------------------------------------------


def test_tracker_follows_motion_and_recovers_from_loss():
    tracker = mv.EllipseTracker()
    assert tracker.ellipse is None
    x, y, a, b, th = TRUTH
    path = [(x + 1.7 * k, y - 0.9 * k, a, b, th + 0.01 * k) for k in range(5)]
    for k, e in enumerate(path):
        fit = tracker.update(render(e, seed=k))
        assert tracker.reacquired == (k == 0)
        assert np.allclose(tuple(fit), e, atol=0.02)
    assert tracker.ellipse == pytest.approx(tuple(fit))
    # A jump far beyond the band: lost, then found again by the full-frame search.
    jumped = (150.0, 300.0, 90.0, 70.0, -0.3)
    fit = tracker.update(render(jumped, seed=9))
    assert tracker.reacquired
    assert np.allclose(tuple(fit), jumped, atol=0.02)
    tracker.reset()
    assert tracker.ellipse is None
    with pytest.raises(mv.FeatureNotFound):
        tracker.update(np.full((480, 600), 90, np.uint8))


def test_tracker_with_roi_reports_image_coordinates():
    tracker = mv.EllipseTracker(roi=(100, 50, 450, 400), range_px=3.0)
    img = render()
    first, second = tracker.update(img), tracker.update(img)
    assert not tracker.reacquired
    assert np.allclose(tuple(first), TRUTH, atol=0.02) and np.allclose(tuple(second), tuple(first), atol=1e-3)
    with pytest.raises(ValueError, match="range"):
        mv.EllipseTracker(range_px=0.0)


# --- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((480, 600), np.uint8), "constant"),
        (np.full((480, 600), 255, np.uint8), "constant"),
        (np.random.default_rng(0).normal(100, 5, (480, 600)).clip(0, 255).astype(np.uint8), "no"),
    ],
    ids=["blank", "saturated-constant", "noise-only"],
)
def test_no_target(image, match):
    with pytest.raises(mv.FeatureNotFound, match=match):
        mv.fit_ellipse(image)


def test_target_cut_by_border_and_saturation():
    with pytest.raises(mv.FeatureNotFound, match="border"):
        mv.fit_ellipse(render((40.0, 240.0, 120.0, 85.0, 0.6)))
    with pytest.raises(mv.FeatureNotFound, match="border"):
        mv.fit_ellipse(render(), roi=(0, 0, 330, 480))
    with pytest.raises(mv.FeatureNotFound, match="saturated"):
        mv.fit_ellipse(render(inside=400.0, noise_sigma=0.0))


@pytest.mark.parametrize(
    ("image", "error", "match"),
    [
        (np.zeros((100, 100), np.float32), TypeError, "dtype"),
        (np.zeros((100, 100), np.int32), TypeError, "dtype"),
        ([[1, 2], [3, 4]], TypeError, "numpy array"),
        (np.zeros((100, 100, 3), np.uint8), ValueError, "2-D"),
        (np.zeros((0, 100), np.uint8), ValueError, "empty"),
        (np.zeros((10, 10), np.uint8), ValueError, "16x16"),
    ],
)
def test_bad_image_arguments(image, error, match):
    with pytest.raises(error, match=match):
        mv.fit_ellipse(image)
    with pytest.raises(error, match=match):
        mv.EllipseTracker().update(image)


def test_bad_roi_and_options():
    img = render()
    with pytest.raises(ValueError, match="roi"):
        mv.fit_ellipse(img, roi=(500, 0, 200, 100))
    with pytest.raises(ValueError, match="roi"):
        mv.fit_ellipse(img, roi=(-1, 0, 200, 100))
    with pytest.raises(ValueError, match="polarity"):
        mv.fit_ellipse(img, polarity="grey")
    with pytest.raises(ValueError, match="blur_sigma"):
        mv.fit_ellipse(img, blur_sigma=-1.0)
    with pytest.raises(ValueError, match="site_spacing"):
        mv.EllipseTracker(site_spacing=0.0)


def test_tracker_on_a_large_ellipse_uses_a_bounded_number_of_sites():
    e = (500.3, 450.6, 400.0, 330.0, -0.2)
    img = mv.render_ellipse_image(1000, 900, e, noise_sigma=2.0)
    tracker = mv.EllipseTracker()
    full, tracked = tracker.update(img), tracker.update(img)
    assert not tracker.reacquired
    # 1.5 px spacing for the full-frame search, at most 700 sites when tracking.
    assert full.inliers > 1400 and 500 < tracked.inliers <= 700
    assert np.allclose(tuple(tracked), e, atol=0.02)
