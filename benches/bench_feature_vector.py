"""The 16-feature vector of eq. 11 from three 2448x2048 views in tracking mode (goal <= 2 ms),
against the OpenCV pipelines a user would write for the three views (threshold + findContours +
fitEllipse / fitLine on the ROIs around the last results), in the same run:

    python -m pytest benches/bench_feature_vector.py --benchmark-enable --benchmark-only
"""

import sys
from pathlib import Path

import cv2
import microvis_rs as mv
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _side_render import Strip, end_face, opencv_lines, render_strip

WIDTH, HEIGHT = 2448, 2048
ELLIPSES = ((1203.4, 1011.7, 180.0, 150.0, 0.5), (1250.2, 990.3, 175.0, 160.0, -0.3))
STRIP = Strip(1224.3, 1023.6, 0.012, 1500.0, 320.0)
MARGIN = 20


@pytest.fixture(scope="module")
def views():
    return (
        end_face((HEIGHT, WIDTH), *ELLIPSES[0], blur_sigma=1.5, seed=1),
        render_strip((HEIGHT, WIDTH), STRIP, blur_sigma=1.5, noise_sigma=2.0, seed=7),
        end_face((HEIGHT, WIDTH), *ELLIPSES[1], blur_sigma=1.5, seed=2),
    )


def opencv_ellipse(img, e):
    r = int(e.a) + MARGIN
    x0, y0 = int(e.xc) - r, int(e.yc) - r
    _, binary = cv2.threshold(
        img[y0 : y0 + 2 * r, x0 : x0 + 2 * r], 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU
    )
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return cv2.fitEllipse(max(contours, key=len))


def opencv_three_views(views, last):
    img1, img2, img3 = views
    (xa, ya), (xb, yb) = last.side.edges
    half = abs(last.s[12] - last.s[10]) / 2 + MARGIN
    x0, x1 = int(min(xa, xb) - MARGIN), int(max(xa, xb) + MARGIN)
    y0, y1 = int(min(ya, yb) - half), int(max(ya, yb) + half)
    return (
        opencv_ellipse(img1, last.ellipse1),
        opencv_lines(img2[y0:y1, x0:x1]),
        opencv_ellipse(img3, last.ellipse2),
    )


@pytest.mark.benchmark(group="feature-vector-tracking-3x2448x2048")
@pytest.mark.parametrize("impl", ["microvis-parallel", "microvis-serial", "opencv-pipelines-on-rois"])
def test_feature_vector_tracking(benchmark, impl, views):
    first = mv.measure_features(*views)
    assert np.allclose(first.s[[0, 1, 5, 6]], [*ELLIPSES[0][:2], *ELLIPSES[1][:2]], atol=0.5)
    if impl == "opencv-pipelines-on-rois":
        result = benchmark(opencv_three_views, views, first)
        assert len(result) == 3
        return
    tracker = mv.FeatureTracker(parallel=impl == "microvis-parallel")
    tracker.update(*views)
    features = benchmark(tracker.update, *views)
    assert features.reacquired == (False, False, False)
    np.testing.assert_allclose(features.s, first.s, atol=0.05)
