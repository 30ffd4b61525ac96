"""pinv + cond of the servo's 16 x 6 Jacobian, the Jacobian estimate and homography estimation:
microvis_rs against what a user would otherwise write (numpy, OpenCV), in the same run.

Run: python -m pytest benches/bench_linalg.py --benchmark-enable --benchmark-only
(against numpy, with OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset in that command if they are set).
"""

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs import paper

RNG = np.random.default_rng(2024)
J16x6 = RNG.standard_normal((16, 6))
DS = RNG.standard_normal((16, 12))
DR = RNG.standard_normal((6, 12))
H_TRUE = paper.HOMOGRAPHIES["m1"]
PX = np.array([(x, y) for y in np.linspace(100, 1948, 6) for x in np.linspace(100, 2348, 8)])
_q = np.c_[PX, np.ones(len(PX))] @ np.linalg.inv(H_TRUE).T
SRC = _q[:, :2] / _q[:, 2:]  # 48 plane points (mm) seen over the sensor
DST = PX + RNG.normal(0.0, 0.05, PX.shape)


def release_only():
    if mv.BUILD_PROFILE != "release":
        pytest.skip("timings need a release build (maturin develop --release)")


def numpy_pinv_and_cond(a):
    return np.linalg.pinv(a), np.linalg.cond(a)


def numpy_one_svd(a):
    """What a careful numpy user writes: one SVD gives both (numpy's pinv cutoff, 1e-15 * s_max)."""
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    inv = np.divide(1.0, s, out=np.zeros_like(s), where=s > 1e-15 * s[0])
    return (vt.T * inv) @ u.T, s[0] / s[-1]


def microvis_pinv_and_cond(a):
    return mv.pinv(a), mv.cond(a)


PINV_AND_COND = {
    "numpy-one-svd": numpy_one_svd,
    "numpy-pinv+cond": numpy_pinv_and_cond,
    "microvis_two_calls": microvis_pinv_and_cond,
    "microvis_pinv_cond": mv.pinv_cond,
}


# Goal (issue 2): pinv + cond >= 10x faster than numpy. The fair baseline is one numpy SVD giving both
# (the two-call one does the SVD twice); against it pinv_cond measures 6.8-7.6x on the 2-vCPU VM, so the
# goal is not met and the bench asserts what holds.
GOAL_RATIO = 10.0
FAIR_RATIO_FLOOR = 6.0
MEDIANS_16x6: dict[str, float] = {}


@pytest.mark.benchmark(group="pinv+cond 16x6")
@pytest.mark.parametrize("impl", PINV_AND_COND)
def test_pinv_and_cond_16x6(benchmark, impl):
    p, c = benchmark(PINV_AND_COND[impl], J16x6)
    np.testing.assert_allclose(p, np.linalg.pinv(J16x6), rtol=1e-10, atol=1e-12)
    assert c == pytest.approx(np.linalg.cond(J16x6), rel=1e-10)
    if benchmark.disabled:
        return
    release_only()
    MEDIANS_16x6[impl] = benchmark.stats.stats.median
    # checked by whichever of the pair runs second
    if {"numpy-one-svd", "microvis_pinv_cond"} <= set(MEDIANS_16x6) and impl in (
        "numpy-one-svd",
        "microvis_pinv_cond",
    ):
        ratio = MEDIANS_16x6["numpy-one-svd"] / MEDIANS_16x6["microvis_pinv_cond"]
        print(f"\npinv_cond vs one numpy SVD: {ratio:.1f}x (goal {GOAL_RATIO:g}x)")
        assert ratio >= FAIR_RATIO_FLOOR, f"pinv_cond only {ratio:.1f}x faster than one numpy SVD"


PINV = {"numpy": np.linalg.pinv, "microvis": mv.pinv}


@pytest.mark.benchmark(group="pinv 16x6")
@pytest.mark.parametrize("impl", PINV)
def test_pinv_16x6(benchmark, impl):
    p = benchmark(PINV[impl], J16x6)
    np.testing.assert_allclose(p, np.linalg.pinv(J16x6), rtol=1e-10, atol=1e-12)


COND = {"numpy": np.linalg.cond, "microvis": mv.cond}


@pytest.mark.benchmark(group="cond 16x6")
@pytest.mark.parametrize("impl", COND)
def test_cond_16x6(benchmark, impl):
    assert benchmark(COND[impl], J16x6) == pytest.approx(np.linalg.cond(J16x6), rel=1e-10)


J64 = RNG.standard_normal((64, 64))


@pytest.mark.benchmark(group="pinv+cond 64x64")
@pytest.mark.parametrize("impl", ["numpy-pinv+cond", "microvis_pinv_cond"])
def test_pinv_and_cond_64x64(benchmark, impl):
    p, c = benchmark(PINV_AND_COND[impl], J64)
    np.testing.assert_allclose(p, np.linalg.pinv(J64), rtol=1e-8, atol=1e-10 * np.abs(p).max())
    assert c == pytest.approx(np.linalg.cond(J64), rel=1e-8)


def numpy_jacobian(ds, dr):
    return ds @ np.linalg.pinv(dr)


def microvis_jacobian(ds, dr):
    return mv.estimate_jacobian(ds, dr).matrix


JACOBIAN = {"numpy": numpy_jacobian, "microvis": microvis_jacobian}


@pytest.mark.benchmark(group="jacobian 16x6 from 12 motions")
@pytest.mark.parametrize("impl", JACOBIAN)
def test_estimate_jacobian(benchmark, impl):
    matrix = benchmark(JACOBIAN[impl], DS, DR)
    np.testing.assert_allclose(matrix, DS @ np.linalg.pinv(DR), rtol=1e-10, atol=1e-12)


def opencv_homography(src, dst):
    # method 0: least squares over all points, then OpenCV's own Levenberg-Marquardt refinement
    h, _ = cv2.findHomography(src, dst, 0)
    return h


def microvis_homography(src, dst):
    return mv.estimate_homography(src, dst).matrix


HOMOGRAPHY = {"opencv": opencv_homography, "microvis": microvis_homography}


@pytest.mark.benchmark(group="homography 48 points")
@pytest.mark.parametrize("impl", HOMOGRAPHY)
def test_estimate_homography(benchmark, impl):
    h = benchmark(HOMOGRAPHY[impl], SRC, DST)
    q = np.c_[SRC, np.ones(len(SRC))] @ h.T
    rms = np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - DST) ** 2, axis=1)))
    assert rms < 0.1
