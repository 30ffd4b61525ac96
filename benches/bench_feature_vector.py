"""The 16-feature vector of eq. 11 from three 2448x2048 views in tracking mode (goal <= 2 ms),
against the OpenCV pipelines a user would write for the three views (threshold + findContours +
fitEllipse / fitLine on the ROIs around the last results), in the same run. The calls play frame
triples that move like a servo run's (``_motion``; each view on its own path), the same ones to both
sides; the baseline's ROIs come from our result on the triple played before.

    python -m pytest benches/bench_feature_vector.py --benchmark-enable --benchmark-only

Goal (asserted with --benchmark-enable on a release build): <= 2 ms per vector (median, parallel).
"""

import dataclasses
import sys
from pathlib import Path

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from _motion import forth_and_back, frame_count, servo_path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _side_render import Strip, end_face, opencv_lines, render_strip

WIDTH, HEIGHT = 2448, 2048
ELLIPSES = ((1203.4, 1011.7, 180.0, 150.0, 0.5), (1250.2, 990.3, 175.0, 160.0, -0.3))
STRIP = Strip(1224.3, 1023.6, 0.012, 1500.0, 320.0)
MARGIN = 20
GOAL_S = 2e-3


def shifted(ellipse, offset):
    return (ellipse[0] + offset[0], ellipse[1] + offset[1], *ellipse[2:])


@pytest.fixture(scope="module")
def moving(request):
    """Frame triples along three servo paths and the full-frame features of each."""
    n = frame_count(request.config)
    paths = [servo_path(n, seed) for seed in range(3)]
    triples = [
        (
            end_face((HEIGHT, WIDTH), *shifted(ELLIPSES[0], p1), blur_sigma=1.5, seed=1 + 10 * k),
            render_strip(
                (HEIGHT, WIDTH),
                dataclasses.replace(STRIP, cx=STRIP.cx + p2[0], cy=STRIP.cy + p2[1]),
                blur_sigma=1.5,
                noise_sigma=2.0,
                seed=7 + 10 * k,
            ),
            end_face((HEIGHT, WIDTH), *shifted(ELLIPSES[1], p3), blur_sigma=1.5, seed=2 + 10 * k),
        )
        for k, (p1, p2, p3) in enumerate(zip(*paths, strict=True))
    ]
    firsts = [mv.measure_features(*views) for views in triples]
    for f, p1, p3 in zip(firsts, paths[0], paths[2], strict=True):
        want = [*shifted(ELLIPSES[0], p1)[:2], *shifted(ELLIPSES[1], p3)[:2]]
        assert np.allclose(f.s[[0, 1, 5, 6]], want, atol=0.5)
    return triples, firsts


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
def test_feature_vector_tracking(benchmark, impl, moving):
    triples, firsts = moving
    order = forth_and_back(len(triples))
    last = [next(order), None]
    if impl == "opencv-pipelines-on-rois":

        def baseline():
            previous = last[0]
            last[0] = next(order)
            last[1] = opencv_three_views(triples[last[0]], firsts[previous])

        benchmark(baseline)
        assert len(last[1]) == 3
        return
    tracker = mv.FeatureTracker(parallel=impl == "microvis-parallel")
    tracker.update(*triples[last[0]])

    def step():
        last[0] = next(order)
        last[1] = tracker.update(*triples[last[0]])

    benchmark(step)
    assert last[1].reacquired == (False, False, False)
    np.testing.assert_allclose(last[1].s, firsts[last[0]].s, atol=0.05)
    if impl == "microvis-parallel" and not benchmark.disabled:
        if mv.BUILD_PROFILE != "release":
            pytest.skip("timing goals apply to release builds")
        median = benchmark.stats.stats.median
        assert median <= GOAL_S, f"16-feature vector {median * 1e3:.3f} ms > 2 ms"
