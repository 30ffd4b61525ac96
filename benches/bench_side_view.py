"""fit_side_view on a 2448x2048 side view, full frame and tracking, against the OpenCV pipeline
a user would write (Otsu threshold + findContours + fitLine on the two long sides), in the same
run. Timing figures: run with

    python -m pytest benches/bench_side_view.py --benchmark-enable --benchmark-only
"""

import sys
from pathlib import Path

import microvis_rs as mv
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _side_render import Strip, opencv_lines, render_strip

WIDTH, HEIGHT = 2448, 2048
STRIP = Strip(1224.3, 1023.6, 0.012, 1500.0, 320.0)
ROI_MARGIN = 20


def frame():
    return render_strip((HEIGHT, WIDTH), STRIP, blur_sigma=1.5, noise_sigma=2.0)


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


def check(lines):
    a, b = STRIP.side_segment(-1)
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
def test_tracking(benchmark, impl, image):
    previous = mv.fit_side_view(image)
    if impl == "microvis-tracking":
        sv = benchmark(lambda: mv.fit_side_view(image, previous=previous))
        assert sv.tracked
        check(sv.lines)
    else:
        lines = benchmark(opencv_roi, image, previous)
        assert len(lines) == 2
