"""fit_ellipse and the tracking mode on 2448x2048 frames, against the OpenCV pipeline a user would
write (Otsu threshold + findContours + fitEllipse), in the same run. Tracking plays frames that
move like a servo run's (``_motion``), the same ones to both sides.

    python -m pytest benches/bench_ellipse.py --benchmark-enable --benchmark-only

Goals (asserted with --benchmark-enable on a release build): full-frame ``fit_ellipse`` no slower
than the OpenCV pipeline, tracking <= 0.5 ms per view (medians).
"""

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from _motion import forth_and_back, frame_count, servo_path

WIDTH, HEIGHT = 2448, 2048
TRUTH = (1203.4, 1011.7, 180.0, 140.0, 0.5)
TRACKING_GOAL_S = 0.5e-3
FULL_FRAME_MEDIANS: dict[str, float] = {}


def timing_goals_apply(benchmark):
    if benchmark.disabled:
        return False
    if mv.BUILD_PROFILE != "release":
        pytest.skip("timing goals apply to release builds")
    return True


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


@pytest.fixture(scope="module")
def moving(request):
    """Frames along a servo path and the true ellipse of each."""
    truths = [
        (TRUTH[0] + dx, TRUTH[1] + dy, *TRUTH[2:]) for dx, dy in servo_path(frame_count(request.config))
    ]
    return [frame(t, seed=k) for k, t in enumerate(truths)], truths


@pytest.mark.benchmark(group="ellipse-full-frame-2448x2048")
@pytest.mark.parametrize("impl", FULL)
def test_full_frame(benchmark, impl, image):
    fit = benchmark(FULL[impl], image)
    assert np.allclose(tuple(fit)[:4], TRUTH[:4], atol=1.0)
    if not timing_goals_apply(benchmark):
        return
    FULL_FRAME_MEDIANS[impl] = benchmark.stats.stats.median
    if len(FULL_FRAME_MEDIANS) == len(FULL):  # the goal compares the two: checked by the second
        ours, opencv = (
            FULL_FRAME_MEDIANS["microvis"],
            FULL_FRAME_MEDIANS["opencv-threshold-contours-fitEllipse"],
        )
        assert ours <= opencv, f"fit_ellipse {ours * 1e3:.2f} ms > OpenCV's {opencv * 1e3:.2f} ms"


class OpenCVOnRoi:
    """The baseline's tracking mode: its pipeline on the ROI around its own last fit."""

    def __init__(self, start):
        self.last = start

    def __call__(self, img):
        r = int(self.last.a) + 10
        x0, y0 = int(self.last.xc) - r, int(self.last.yc) - r
        local = opencv_pipeline(img[y0 : y0 + 2 * r, x0 : x0 + 2 * r])
        self.last = mv.Ellipse(local.xc + x0, local.yc + y0, local.a, local.b, local.theta)
        return self.last


@pytest.mark.benchmark(group="ellipse-tracking-2448x2048")
@pytest.mark.parametrize("impl", ["microvis-tracker", "opencv-pipeline-on-roi"])
def test_tracking(benchmark, impl, moving):
    """One view per call, each call on the next frame of the servo path."""
    frames, truths = moving
    order = forth_and_back(len(frames))
    first = next(order)
    if impl == "microvis-tracker":
        tracker = mv.EllipseTracker()
        tracker.update(frames[first])
        track = tracker.update
    else:
        track = OpenCVOnRoi(opencv_pipeline(frames[first]))
    last = [first, None]

    def step():
        last[0] = next(order)
        last[1] = track(frames[last[0]])

    benchmark(step)
    assert np.allclose(tuple(last[1])[:4], truths[last[0]][:4], atol=1.0)
    if impl == "microvis-tracker":
        assert not tracker.reacquired
        if timing_goals_apply(benchmark):
            median = benchmark.stats.stats.median
            assert median <= TRACKING_GOAL_S, f"ellipse tracking {median * 1e3:.3f} ms > 0.5 ms"
