"""measure_features / FeatureTracker: the 16 features of eq. 11 from three views, in the order of
docs/conventions.md, equal to the per-view measurements, tracked, with errors naming the view."""

import microvis_rs as mv
import numpy as np
import pytest
from _side_render import Strip, end_face, render_strip

SHAPE = (384, 512)
NAMES = ["x1", "y1", "a1", "b1", "theta1", "x2", "y2", "a2", "b2", "theta2"]
NAMES += ["rho1", "alpha1", "rho2", "alpha2", "x0", "y0"]


@pytest.fixture(scope="module")
def views():
    side = render_strip(SHAPE, Strip(256.2, 190.7, 0.02, 360.0, 110.0), noise_sigma=2.0)
    return (
        end_face(SHAPE, 250.0, 200.0, 110.0, 95.0, 0.3),
        side,
        end_face(SHAPE, 260.0, 185.0, 105.0, 98.0, -0.4, seed=1),
    )


def test_vector_is_the_per_view_measurements_in_conventions_order(views):
    img1, img2, img3 = views
    f = mv.measure_features(img1, img2, img3)
    assert mv.FEATURE_NAMES == NAMES == f.names
    assert f.s.shape == f.std.shape == (16,)
    assert len(f) == 16
    assert np.all(f.std > 0) and np.all(np.isfinite(f.std))
    e1, e3, side = mv.fit_ellipse(img1), mv.fit_ellipse(img3), mv.fit_side_view(img2)
    np.testing.assert_allclose(f.s[:5], tuple(e1), atol=1e-9)
    np.testing.assert_allclose(f.s[5:10], tuple(e3), atol=1e-9)
    np.testing.assert_allclose(f.s[10:], side.s, atol=1e-9)
    np.testing.assert_allclose(f.std[10:], side.std, atol=1e-12)
    assert tuple(f.ellipse1) == pytest.approx(tuple(e1))
    assert tuple(f.ellipse2) == pytest.approx(tuple(e3))
    np.testing.assert_allclose(f.side.edges, side.edges)
    assert f["rho2"] == f.s[12] and f["x0"] == f.side.x0
    assert f.reacquired == (True, True, True)
    with pytest.raises(KeyError, match="not a feature"):
        f["z0"]
    # Serial and parallel give the same numbers.
    np.testing.assert_array_equal(mv.measure_features(img1, img2, img3, parallel=False).s, f.s)


@pytest.mark.parametrize(
    "step",
    # platform moves of one frame of a continuous run: 3-4.5 px in the end-face views, 2-3 px in
    # the side view, and a focus change
    [[0.014, 0, 0, 0, 0, 0], [0, 0, 0.015, 0, 0, 0], [0.01, 0, 0.01, 0, 0, 0], [0, 0.012, 0, 0, 0, 0]],
)
def test_a_part_moving_most_of_the_band_is_tracked_as_the_full_frame_search_finds_it(step):
    """Bands re-centred on a tracked result that moved: before, an edge near its band's side was
    probed with part of its profile cut off and the end-face fits were 0.09-0.74 px off the
    full-frame fit (rendered scene), still counted as tracked; now within 0.01 px."""
    from microvis_rs.simulation.scene import Scene

    scene = Scene()
    tracker = mv.FeatureTracker()
    tracker.update(*(scene.render(i, np.zeros(6), seed=0) for i in (1, 2, 3)))
    moved = [scene.render(i, np.array(step, float), seed=1) for i in (1, 2, 3)]
    tracked, full = tracker.update(*moved), mv.measure_features(*moved)
    assert tracked.reacquired == (False, False, False)
    position = [0, 1, 2, 3, 5, 6, 7, 8, 10, 12, 14, 15]  # px: centres, axes, rhos, side centre
    np.testing.assert_allclose(tracked.s[position], full.s[position], atol=0.01)
    for fit, reference in ((tracked.ellipse1, full.ellipse1), (tracked.ellipse2, full.ellipse2)):
        assert abs(np.sin(fit.theta - reference.theta)) * (reference.a - reference.b) < 0.01


def test_tracker_tracks_all_three_views(views):
    img1, img2, img3 = views
    tracker = mv.FeatureTracker()
    assert tracker.last is None
    first = tracker.update(img1, img2, img3)
    assert first.reacquired == (True, True, True)
    second = tracker.update(img1, img2, img3)
    assert second.reacquired == (False, False, False)
    np.testing.assert_allclose(second.s, first.s, atol=2e-3)
    np.testing.assert_array_equal(tracker.last.s, second.s)
    tracked = mv.measure_features(img1, img2, img3, previous=first)
    assert tracked.reacquired == (False, False, False)
    tracker.reset()
    assert tracker.last is None
    assert tracker.update(img1, img2, img3).reacquired == (True, True, True)


def test_errors_name_the_view(views):
    img1, img2, img3 = views
    blank = np.full(SHAPE, 128, np.uint8)
    with pytest.raises(mv.FeatureNotFound, match="microscope 2"):
        mv.measure_features(img1, blank, img3)
    with pytest.raises(mv.FeatureNotFound, match="microscope 3"):
        mv.measure_features(img1, img2, blank)
    with pytest.raises(TypeError, match="img3"):
        mv.measure_features(img1, img2, img3.astype(np.float32))
    with pytest.raises(ValueError, match="img1"):
        mv.measure_features(img1[None], img2, img3)
    with pytest.raises(ValueError, match="polarity"):
        mv.FeatureTracker(polarity2="grey")
    with pytest.raises(ValueError, match="roi"):
        mv.measure_features(img1, img2, img3, roi2=(0, 0, 0, 5))
