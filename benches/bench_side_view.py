"""fit_side_view on a 2448x2048 side view, full frame and tracking, against the OpenCV pipeline
a user would write (Otsu threshold + findContours + fitLine on the two long sides), in the same
run. Tracking plays frames that move like a servo run's (``_motion``), the same ones to both sides;
each call starts from the result on the frame played before (ours: ``previous=``; the baseline: the
ROI around it, as it has no end edges of its own). Timing figures: run with

    python -m pytest benches/bench_side_view.py --benchmark-enable --benchmark-only

Goal (asserted with --benchmark-enable on a release build): tracking <= 0.5 ms per view (median).
"""

import dataclasses
import sys
from pathlib import Path

import microvis_rs as mv
import pytest
from _motion import forth_and_back, frame_count, servo_path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _side_render import Strip, opencv_lines, render_strip

WIDTH, HEIGHT = 2448, 2048
STRIP = Strip(1224.3, 1023.6, 0.012, 1500.0, 320.0)
ROI_MARGIN = 20
TRACKING_GOAL_S = 0.5e-3


def frame(strip=STRIP, seed=0):
    return render_strip((HEIGHT, WIDTH), strip, blur_sigma=1.5, noise_sigma=2.0, seed=seed)


@pytest.fixture(scope="module")
def image():
    return frame()


def opencv_roi(img, sv):
    """The baseline's tracking mode: its pipeline on the bounding box of the last result."""
    (x_a, y_a), (x_b, y_b) = sv.edges
    half = abs(sv.lines[1].rho - sv.lines[0].rho) / 2 + ROI_MARGIN
    x0, x1 = int(min(x_a, x_b) - ROI_MARGIN), int(max(x_a, x_b) + ROI_MARGIN)
    y0, y1 = int(min(y_a, y_b) - half), int(max(y_a, y_b) + half)
    return opencv_lines(img[y0:y1, x0:x1])


@pytest.fixture(scope="module")
def moving(request):
    """Frames along a servo path, the true strip of each, and each frame's tracked fit."""
    strips = [
        dataclasses.replace(STRIP, cx=STRIP.cx + dx, cy=STRIP.cy + dy)
        for dx, dy in servo_path(frame_count(request.config))
    ]
    frames = [frame(s, seed=k) for k, s in enumerate(strips)]
    fits = [mv.fit_side_view(f) for f in frames]
    return frames, strips, [mv.fit_side_view(f, previous=p) for f, p in zip(frames, fits, strict=True)]


def check(lines, strip=STRIP):
    a, b = strip.side_segment(-1)
    line = mv.Line(*lines[0]) if isinstance(lines[0], tuple) else lines[0]
    assert abs(line.distance(*a)) < 1.0 and abs(line.distance(*b)) < 1.0


@pytest.mark.benchmark(group="side-view-full-frame-2448x2048")
@pytest.mark.parametrize("impl", ["microvis", "opencv-threshold-contours-fitLine"])
def test_full_frame(benchmark, impl, image):
    if impl == "microvis":
        sv = benchmark(mv.fit_side_view, image)
        check(sv.lines)
        assert not sv.tracked
    else:
        check(benchmark(opencv_lines, image))


@pytest.mark.benchmark(group="side-view-tracking-2448x2048")
@pytest.mark.parametrize("impl", ["microvis-tracking", "opencv-pipeline-on-roi"])
def test_tracking(benchmark, impl, moving):
    """One view per call, each call on the next frame of the servo path."""
    frames, strips, fits = moving
    order = forth_and_back(len(frames))
    last = [next(order), None]
    if impl == "microvis-tracking":
        last[1] = fits[last[0]]

        def step():
            last[0] = next(order)
            last[1] = mv.fit_side_view(frames[last[0]], previous=last[1])

        benchmark(step)
        assert last[1].tracked
        check(last[1].lines, strips[last[0]])
        if not benchmark.disabled:
            if mv.BUILD_PROFILE != "release":
                pytest.skip("timing goals apply to release builds")
            median = benchmark.stats.stats.median
            assert median <= TRACKING_GOAL_S, f"side-view tracking {median * 1e3:.3f} ms > 0.5 ms"
    else:

        def step():
            previous = last[0]
            last[0] = next(order)
            last[1] = opencv_roi(frames[last[0]], fits[previous])

        benchmark(step)
        assert len(last[1]) == 2
