"""Rendering speed: a full-resolution camera triple, and one ellipse test image against the
numpy supersampling baseline a user would write (8x8 supersampled mask + cv2.GaussianBlur).

Goal (asserted with --benchmark-enable on a release build): a full-resolution triple with noise in
<= 60 ms (median), the plain scene and the ``realistic`` preset alike. The triple is timed in CPU
time of the process (``time.process_time``, every thread's): each view renders on one thread, so on
an idle machine that is the wall time, and on a loaded one it leaves out the waits for a CPU.
"""

import time

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs.simulation.scene import scene_preset

POSE = [0.7, 0.3, 0.1, 0.0, 0.0, 0.0]
ELLIPSE = (320.37, 240.81, 151.2, 97.6, 0.47)
WIDTH, HEIGHT = 640, 480
TRIPLE_GOAL_S = 0.060


def skip_unless_release(benchmark):
    if not benchmark.disabled and mv.BUILD_PROFILE != "release":
        pytest.skip("timing needs a release build (maturin develop --release)")


@pytest.mark.benchmark(group="render-triple-2448x2048", timer=time.process_time)
@pytest.mark.parametrize("preset", ["default", "realistic"])
@pytest.mark.parametrize("noise", [True, False], ids=["noise", "no-noise"])
def test_triple(benchmark, noise, preset):
    skip_unless_release(benchmark)
    scene = scene_preset(preset)

    def triple():
        return [scene.render(i, POSE, seed=7, noise=noise) for i in (1, 2, 3)]

    images = benchmark(triple)
    assert [im.shape for im in images] == [(2048, 2448)] * 3
    if noise and not benchmark.disabled:
        median = benchmark.stats.stats.median
        assert median <= TRIPLE_GOAL_S, f"rendering a triple took {median * 1e3:.1f} ms CPU > 60 ms"


def numpy_supersampled(ss=8):
    """Baseline: ss x ss supersampled inside test per pixel, then OpenCV Gaussian blur."""
    xc, yc, a, b, theta = ELLIPSE
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    y = (np.arange(HEIGHT)[:, None] + offs[None, :]).reshape(-1)
    x = (np.arange(WIDTH)[:, None] + offs[None, :]).reshape(-1)
    dx, dy = x[None, :] - xc, y[:, None] - yc
    c, s = np.cos(theta), np.sin(theta)
    inside = ((dx * c + dy * s) / a) ** 2 + ((-dx * s + dy * c) / b) ** 2 <= 1.0
    cov = inside.reshape(HEIGHT, ss, WIDTH, ss).mean(axis=(1, 3))
    img = 50.0 + 150.0 * cov
    img = cv2.GaussianBlur(img, (0, 0), 1.5)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


IMPLS = {
    "microvis-exact": lambda: mv.render_ellipse_image(WIDTH, HEIGHT, ELLIPSE),
    "numpy-ss8+cv2": numpy_supersampled,
}


@pytest.mark.benchmark(group="ellipse-image-640x480")
@pytest.mark.parametrize("impl", IMPLS)
def test_ellipse_image(benchmark, impl):
    skip_unless_release(benchmark)
    img = benchmark(IMPLS[impl])
    exact = mv.render_ellipse_image(WIDTH, HEIGHT, ELLIPSE)
    # same picture up to the baseline's 1/64 coverage quantisation and its blur
    assert np.abs(img.astype(int) - exact.astype(int)).max() <= 3
