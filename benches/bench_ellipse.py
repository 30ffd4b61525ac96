"""fit_ellipse and the tracking mode on 2448x2048 frames, against the OpenCV pipeline a user would
write (Otsu threshold + findContours + fitEllipse), in the same run.

    python -m pytest benches/bench_ellipse.py --benchmark-enable --benchmark-only
"""

import cv2
import microvis_rs as mv
import numpy as np
import pytest

WIDTH, HEIGHT = 2448, 2048
TRUTH = (1203.4, 1011.7, 180.0, 140.0, 0.5)


def frame(e=TRUTH, seed=0):
    """A full frame: the ellipse rendered in a patch, pasted into a noisy background."""
    half = int(e[2]) + 20
    x0, y0 = int(e[0]) - half, int(e[1]) - half
    local = (e[0] - x0, e[1] - y0, *e[2:])
    patch = mv.render_ellipse_image(2 * half, 2 * half, local, blur_sigma=1.5, noise_sigma=0.0)
    rng = np.random.default_rng(seed)
    img = np.full((HEIGHT, WIDTH), 50.0)
    img[y0 : y0 + 2 * half, x0 : x0 + 2 * half] = patch
    return np.clip(np.round(img + rng.normal(0, 2, img.shape)), 0, 255).astype(np.uint8)


def opencv_pipeline(img):
    _, binary = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return mv.Ellipse.from_opencv(cv2.fitEllipse(max(contours, key=len)))


FULL = {"microvis": mv.fit_ellipse, "opencv-threshold-contours-fitEllipse": opencv_pipeline}


@pytest.fixture(scope="module")
def image():
    return frame()


@pytest.mark.benchmark(group="ellipse-full-frame-2448x2048")
@pytest.mark.parametrize("impl", FULL)
def test_full_frame(benchmark, impl, image):
    fit = benchmark(FULL[impl], image)
    assert np.allclose(tuple(fit)[:4], TRUTH[:4], atol=1.0)


@pytest.mark.benchmark(group="ellipse-tracking-2448x2048")
@pytest.mark.parametrize("impl", ["microvis-tracker", "opencv-pipeline-on-roi"])
def test_tracking(benchmark, impl, image):
    """One view per call; the baseline runs the OpenCV pipeline on the ROI around the last fit."""
    if impl == "microvis-tracker":
        tracker = mv.EllipseTracker()
        tracker.update(image)
        fit = benchmark(tracker.update, image)
        assert not tracker.reacquired
    else:
        r = int(TRUTH[2]) + 10
        x0, y0 = int(TRUTH[0]) - r, int(TRUTH[1]) - r
        roi = image[y0 : y0 + 2 * r, x0 : x0 + 2 * r]
        local = benchmark(opencv_pipeline, roi)
        fit = mv.Ellipse(local.xc + x0, local.yc + y0, local.a, local.b, local.theta)
    assert np.allclose(tuple(fit)[:4], TRUTH[:4], atol=1.0)
