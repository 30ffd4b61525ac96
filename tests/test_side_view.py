"""fit_side_view on rendered side views with ground truth: lines, end-edge centres, tracking,
bad input; the OpenCV pipeline a user would write on the same images."""

import math

import cv2
import microvis_rs
import numpy as np
import pytest
from _side_render import Strip, line_crb_end_distance, opencv_lines, render_strip
from microvis_rs import FeatureNotFound, fit_side_view

SHAPE = (384, 512)
CONTRAST = 150.0


def random_strip(rng):
    return Strip(
        cx=256 + rng.uniform(-8, 8),
        cy=192 + rng.uniform(-8, 8),
        angle=rng.uniform(-0.05, 0.05),
        length=rng.uniform(330, 380),
        width=rng.uniform(90, 140),
    )


def line_errors(sv, strip):
    """Worst distance of each fitted line from the true edge over the edge's span, px."""
    worst = []
    for line, side in zip(sv.lines, (-1, 1), strict=True):
        a, b = strip.side_segment(side)
        worst.append(max(abs(line.distance(*a)), abs(line.distance(*b))))
    return worst


def end_errors(sv, strip):
    truth = np.array([strip.end_centre(-1), strip.end_centre(1)])
    return np.hypot(*(sv.edges - truth).T)


class Fitted:
    def __init__(self, lines):
        self.lines = lines


def test_line_and_end_goals_at_blur_1_5_noise_2_against_crb_and_opencv():
    """RMS over 30 trials (6 geometries x 5 noise draws), both polarities."""
    rng = np.random.default_rng(11)
    ours, cv, ends = [], [], []
    for g in range(6):
        strip = random_strip(rng)
        dark = g % 2 == 0
        levels = {"inside": 50.0, "outside": 200.0} if dark else {"inside": 200.0, "outside": 50.0}
        for k in range(5):
            img = render_strip(SHAPE, strip, **levels, noise_sigma=2.0, seed=100 * g + k)
            sv = fit_side_view(img)
            assert sv.polarity == ("dark" if dark else "bright")
            ours += line_errors(sv, strip)
            ends += list(end_errors(sv, strip))
            if dark:
                cv += line_errors(Fitted([microvis_rs.Line(*rl) for rl in opencv_lines(img)]), strip)
    rms = float(np.sqrt(np.mean(np.square(ours))))
    rms_cv = float(np.sqrt(np.mean(np.square(cv))))
    rms_end = float(np.sqrt(np.mean(np.square(ends))))
    crb = line_crb_end_distance(330.0, CONTRAST, 2.0, 1.5)
    print(
        f"\nline worst distance RMS {rms:.4f} px (CRB at the ends ~{crb:.4f}, OpenCV {rms_cv:.3f});"
        f" end-edge centres RMS {rms_end:.4f} px"
    )
    assert rms <= 0.01
    assert rms_end <= 0.1
    assert rms_cv >= 3 * rms  # OpenCV's contour sits on pixel centres: biased ~0.5 px
    assert rms >= 0.8 * crb  # a figure below the bound would mean a broken test


@pytest.mark.parametrize(
    ("blur", "noise", "gradient", "line_goal", "end_goal"),
    [
        (0.7, 0.0, (0.0, 0.0), 0.005, 0.02),
        (0.7, 6.0, (0.0, 0.0), 0.03, 0.15),
        (4.0, 2.0, (0.0, 0.0), 0.02, 0.15),
        (1.5, 2.0, (0.15, -0.1), 0.015, 0.1),
    ],
)
def test_accuracy_over_blur_noise_and_illumination(blur, noise, gradient, line_goal, end_goal):
    rng = np.random.default_rng(int(blur * 10 + noise))
    strip = random_strip(rng)
    worst, ends = [], []
    for k in range(4):
        img = render_strip(SHAPE, strip, blur_sigma=blur, noise_sigma=noise, gradient=gradient, seed=k)
        sv = fit_side_view(img)
        worst += line_errors(sv, strip)
        ends += list(end_errors(sv, strip))
        assert sv.blur == pytest.approx(blur, abs=0.25 + 0.1 * blur)
    rms = np.sqrt(np.mean(np.square(worst)))
    print(f"\nblur {blur} noise {noise}: line worst-distance RMS {rms:.4f}, end max {np.max(ends):.4f}")
    assert rms <= line_goal
    assert np.max(ends) <= end_goal


def test_end_edge_centre_is_the_end_face_centre_for_elliptic_caps():
    """A part tilted out of the image plane shows its end faces as thin ellipses: the end-edge
    centre is the ellipse's centre on the mid-line, not the tip of the silhouette."""
    strip = Strip(250.4, 190.2, 0.02, 340.0, 110.0, bulge=2.0)
    for k in range(3):
        sv = fit_side_view(render_strip(SHAPE, strip, noise_sigma=2.0, seed=k))
        assert np.max(end_errors(sv, strip)) < 0.06
        assert sv.bulge == pytest.approx(2.0, abs=0.1)
        assert max(line_errors(sv, strip)) < 0.02


def test_dust_on_an_edge_and_in_the_background_is_rejected():
    strip = Strip(250.4, 190.2, 0.02, 340.0, 110.0)
    img = render_strip(SHAPE, strip, noise_sigma=2.0)
    clean = fit_side_view(img)
    a, _ = strip.side_segment(-1)
    cv2.circle(img, (200, round(a[1] + (200 - a[0]) * math.tan(strip.angle)) - 4), 5, 60, -1)
    cv2.circle(img, (330, 300), 6, 60, -1)
    dirty = fit_side_view(img)
    assert dirty.lines[0].inliers < clean.lines[0].inliers - 5  # the dusty sites were dropped
    # One noise realisation: the clean fit itself sits near the 0.01 px RMS goal, so the dust is
    # judged by what it adds to the clean fit's error.
    assert max(line_errors(dirty, strip)) < max(line_errors(clean, strip)) + 0.002
    assert max(line_errors(dirty, strip)) < 0.015
    assert np.max(end_errors(dirty, strip)) < 0.05


def test_reported_std_is_realistic():
    strip = Strip(250.4, 190.2, 0.013, 360.0, 110.0)
    fits = [fit_side_view(render_strip(SHAPE, strip, noise_sigma=2.0, seed=k)) for k in range(12)]
    rho = np.array([f.lines[0].rho for f in fits])
    std = np.mean([f.lines[0].std[0] for f in fits])
    s = np.array([f.s for f in fits])
    assert s.shape == (12, 6)
    assert np.all(np.array([f.std for f in fits]) > 0)
    # 12 draws: the sample std is within a factor ~1.6 of the truth with high probability.
    assert 0.5 * std < rho.std(ddof=1) < 2.0 * std


def test_canonical_order_and_sign():
    strip = Strip(250.0, 190.0, -0.03, 360.0, 110.0)
    sv = fit_side_view(render_strip(SHAPE, strip))
    first, second = sv.lines
    assert 0 <= first.rho < second.rho
    assert abs(first.alpha - (strip.angle + math.pi / 2)) < 1e-3
    assert sv.edges[0, 0] < sv.edges[1, 0]  # first end first along u = (sin a0, -cos a0) = +x
    assert (sv.x0, sv.y0) == pytest.approx(tuple(sv.edges.mean(axis=0)))
    # A vertical cylinder: alpha near 0, the first end is the lower one (u points up).
    vertical = Strip(190.0, 250.0, math.pi / 2 + 0.02, 360.0, 110.0)
    sv = fit_side_view(render_strip((512, 384), vertical))
    assert abs(sv.lines[0].alpha) < 0.05
    assert sv.edges[0, 1] > sv.edges[1, 1]


def test_tracking_follows_and_falls_back():
    strip = Strip(250.0, 190.0, 0.01, 360.0, 110.0)
    img = render_strip(SHAPE, strip, noise_sigma=2.0)
    full = fit_side_view(img)
    assert not full.tracked
    moved = Strip(252.5, 188.8, 0.013, 360.0, 110.0)
    img2 = render_strip(SHAPE, moved, noise_sigma=2.0, seed=1)
    tracked = fit_side_view(img2, previous=full)
    assert tracked.tracked
    assert max(line_errors(tracked, moved)) < 0.02
    assert np.max(end_errors(tracked, moved)) < 0.1
    # Far jump: the bands miss the part; full-frame detection takes over.
    far = Strip(230.0, 210.0, 0.01, 360.0, 110.0)
    again = fit_side_view(render_strip(SHAPE, far, noise_sigma=2.0), previous=full)
    assert not again.tracked
    assert max(line_errors(again, far)) < 0.02


@pytest.mark.parametrize("shift", [0.8, 1.7])
def test_a_tracked_long_side_view_samples_the_columns_a_full_frame_fit_does(shift):
    """A line longer than its 512 sites is thinned to every few columns: on a grid fixed in the
    image, so a tracked fit whose prediction is off along the axis still reads the columns the
    full-frame fit reads (thinned from the predicted end, it read the others: its lines were up
    to 0.03 px from the full-frame fit's, their scatter 0.01 px)."""
    shape = (480, 1400)
    strip = Strip(700.0, 240.0, 0.004, 1100.0, 160.0)
    base = fit_side_view(render_strip(shape, strip, noise_sigma=2.0))
    moved = Strip(700.0 + shift, 240.0, 0.004, 1100.0, 160.0)
    for seed in range(1, 4):
        img = render_strip(shape, moved, noise_sigma=2.0, seed=seed)
        tracked, full = fit_side_view(img, previous=base), fit_side_view(img)
        assert tracked.tracked
        for t, f, side in zip(tracked.lines, full.lines, (-1, 1), strict=True):
            for point in moved.side_segment(side):
                assert abs(t.distance(*point) - f.distance(*point)) < 0.002
        np.testing.assert_allclose(tracked.edges, full.edges, atol=0.002)


def test_roi_and_strided_views_use_full_image_coordinates():
    strip = Strip(250.0, 190.0, 0.01, 300.0, 100.0)
    img = render_strip(SHAPE, strip, noise_sigma=1.0)
    full = fit_side_view(img)
    in_roi = fit_side_view(img, roi=(60, 100, 400, 180))
    np.testing.assert_allclose(in_roi.s, full.s, atol=1e-9)
    big = np.zeros((SHAPE[0] + 20, SHAPE[1] + 40), np.uint8)
    big[10:-10, 30:-10] = img
    view = big[10:-10, 30:-10]  # strided: rows of the larger buffer, read in place
    np.testing.assert_allclose(fit_side_view(view).s, full.s, atol=1e-9)
    wide = (img.astype(np.uint16) * 257)[:, ::1]
    assert fit_side_view(wide).lines[0].rho == pytest.approx(full.lines[0].rho, abs=0.01)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.full(SHAPE, 120, np.uint8), "constant"),
        (np.zeros(SHAPE, np.uint8), "blank"),
        (np.full(SHAPE, 255, np.uint8), "saturated"),
        (np.random.default_rng(0).normal(120, 5, SHAPE).clip(0, 255).astype(np.uint8), "no silhouette"),
    ],
)
def test_images_without_a_side_view_raise_feature_not_found(image, message):
    with pytest.raises(FeatureNotFound, match=message):
        fit_side_view(image)


def test_cut_or_missing_parts_raise_feature_not_found():
    cut = render_strip(SHAPE, Strip(100.0, 190.0, 0.0, 360.0, 110.0))
    with pytest.raises(FeatureNotFound, match="border"):
        fit_side_view(cut)
    disc = np.full(SHAPE, 200, np.uint8)
    cv2.circle(disc, (256, 192), 80, 50, -1)
    with pytest.raises(FeatureNotFound, match="elongated"):
        fit_side_view(disc)


def test_bad_arguments():
    img = render_strip(SHAPE, Strip(250.0, 190.0, 0.0, 300.0, 100.0))
    with pytest.raises(TypeError, match="uint8 or uint16"):
        fit_side_view(img.astype(np.float64))
    with pytest.raises(TypeError, match="numpy array"):
        fit_side_view([[1, 2], [3, 4]])
    with pytest.raises(ValueError, match="2-D"):
        fit_side_view(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="image"):
        fit_side_view(np.zeros((0, 10), np.uint8))
    with pytest.raises(ValueError, match="roi"):
        fit_side_view(img, roi=(500, 0, 100, 100))
    with pytest.raises(ValueError, match="roi"):
        fit_side_view(img, roi=(-1, 0, 100, 100))
    with pytest.raises(ValueError, match="polarity"):
        fit_side_view(img, polarity="grey")
    with pytest.raises(ValueError, match="blur_sigma"):
        fit_side_view(img, blur_sigma=-1.0)
    with pytest.raises(ValueError, match="range_px"):
        fit_side_view(img, range_px=0.0)
