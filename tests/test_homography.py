"""Homography estimation (normalised DLT + Levenberg-Marquardt) and mapping, on the paper's H1..H3."""

import math

import cv2
import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs import paper

SENSOR_PX = paper.SENSOR_PX  # (width, height)
NOISE_PX = 0.05


def _paper_homographies():
    return {f"H{i}": np.array(paper.HOMOGRAPHIES[f"m{i}"]) for i in (1, 2, 3)}


def project(h, pts):
    q = np.c_[pts, np.ones(len(pts))] @ h.T
    return q[:, :2] / q[:, 2:]


def sensor_grid(nx, ny, margin=100.0):
    """Pixel points spread over the sensor (what a calibration target gives)."""
    xs = np.linspace(margin, SENSOR_PX[0] - margin, nx)
    ys = np.linspace(margin, SENSOR_PX[1] - margin, ny)
    return np.array([(x, y) for y in ys for x in xs])


@pytest.fixture(scope="module")
def paper_h():
    return _paper_homographies()


@pytest.mark.parametrize("name", ["H1", "H2", "H3"])
def test_paper_homographies_are_recovered_from_noisy_points(paper_h, name):
    h_true = paper_h[name]
    rng = np.random.default_rng(int(name[1]))
    px = sensor_grid(10, 10)
    src = project(np.linalg.inv(h_true), px)  # plane points in mm
    n = len(src)
    dst = px + rng.normal(0.0, NOISE_PX, px.shape)
    fit = mv.estimate_homography(src, dst)
    assert fit.matrix[2, 2] == 1.0
    # The ML fit has 8 parameters over 2n measurements: the fitted image positions scatter by
    # sigma * sqrt(8 / (2n)) per coordinate, i.e. an rms mapping error of sigma * sqrt(8 / n)
    # = 0.014 px at n = 100. Allow 2x (a chi-square with 8 degrees of freedom at 4x its mean).
    expected_rms_error = NOISE_PX * math.sqrt(8 / n)
    error = np.linalg.norm(project(fit.matrix, src) - px, axis=1)
    assert np.sqrt(np.mean(error**2)) < 2 * expected_rms_error
    # ... and between the calibration points as well (a denser grid of the same region)
    dense = sensor_grid(37, 31, margin=120.0)
    dense_src = project(np.linalg.inv(h_true), dense)
    dense_error = np.linalg.norm(project(fit.matrix, dense_src) - dense, axis=1)
    assert np.sqrt(np.mean(dense_error**2)) < 2 * expected_rms_error
    assert dense_error.max() < 5 * expected_rms_error
    # residuals: E|r|^2 = 2 sigma^2 (1 - 8 / 2n); their rms is known to ~5 % at n = 100
    expected_rms_residual = NOISE_PX * math.sqrt(2 * (1 - 8 / (2 * n)))
    assert fit.rms_px == pytest.approx(expected_rms_residual, rel=0.15)
    residuals = np.linalg.norm(project(fit.matrix, src) - dst, axis=1)
    assert fit.rms_px == pytest.approx(np.sqrt(np.mean(residuals**2)), rel=1e-9)
    assert fit.max_px == pytest.approx(residuals.max(), rel=1e-9)
    assert 1 <= fit.iterations <= 100


@pytest.mark.parametrize("name", ["H1", "H2", "H3"])
def test_the_fit_is_at_least_as_good_as_opencvs(paper_h, name):
    rng = np.random.default_rng(10 + int(name[1]))
    px = sensor_grid(6, 5)
    src = project(np.linalg.inv(paper_h[name]), px)
    dst = px + rng.normal(0.0, NOISE_PX, px.shape)
    fit = mv.estimate_homography(src, dst)
    h_cv, _ = cv2.findHomography(src, dst, 0)
    cv_rms = np.sqrt(np.mean(np.sum((project(h_cv, src) - dst) ** 2, axis=1)))
    assert fit.rms_px <= cv_rms * (1 + 1e-6)
    np.testing.assert_allclose(project(fit.matrix, src), project(h_cv, src), atol=1e-3)


@pytest.mark.parametrize("name", ["H1", "H2", "H3"])
def test_exact_points_give_the_exact_homography(paper_h, name):
    h_true = paper_h[name] / paper_h[name][2, 2]
    src = project(np.linalg.inv(h_true), sensor_grid(4, 3))
    fit = mv.estimate_homography(src, project(h_true, src))
    np.testing.assert_allclose(fit.matrix, h_true, rtol=1e-9, atol=1e-12)
    assert fit.rms_px < 1e-9 and fit.max_px < 1e-9
    # exactly four points determine H (8 x 9 DLT system)
    four = src[[0, 3, 8, 11]]
    fit4 = mv.estimate_homography(four, project(h_true, four))
    np.testing.assert_allclose(fit4.matrix, h_true, rtol=1e-8, atol=1e-12)


def test_apply_and_inverse_round_trip(paper_h):
    rng = np.random.default_rng(5)
    mm = rng.uniform(-1.5, 4.5, size=(200, 2))
    for h in paper_h.values():
        px = mv.apply_homography(h, mm)
        np.testing.assert_allclose(px, project(h, mm), rtol=1e-13)
        np.testing.assert_allclose(mv.apply_homography_inverse(h, px), mm, atol=1e-10)
    fit = mv.estimate_homography(mm[:20], project(paper_h["H2"], mm[:20]))
    np.testing.assert_allclose(mv.apply_homography(fit, mm), mv.apply_homography(fit.matrix, mm))
    np.testing.assert_allclose(mv.apply_homography_inverse(fit, mv.apply_homography(fit, mm)), mm, atol=1e-10)


def test_result_object_is_frozen_and_readonly():
    src = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.3]], dtype=float)
    fit = mv.estimate_homography(src, src * 2 + 1)
    np.testing.assert_allclose(fit.matrix, [[2, 0, 1], [0, 2, 1], [0, 0, 1]], atol=1e-12)
    assert not fit.matrix.flags.writeable
    with pytest.raises(AttributeError):
        fit.rms_px = 0.0  # type: ignore[misc]
    assert "rms_px" in repr(fit)


SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.3, 0.6]])


@pytest.mark.parametrize(
    ("src", "dst", "arg", "text"),
    [
        (SQUARE[:3], SQUARE[:3], "src", "at least 4"),
        (SQUARE, SQUARE[:4], "dst", "as many points"),
        (np.c_[np.arange(6.0), 2 * np.arange(6.0)], SQUARE[[0, 1, 2, 3, 4, 0]], "src", "collinear"),
        (SQUARE, np.c_[np.arange(5.0), np.arange(5.0)], "dst", "collinear"),
        (np.zeros((5, 2)), SQUARE, "src", "coincide"),
        (
            np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]]),
            np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]]),
            "src",
            "degenerate",
        ),
        (
            np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]]),
            np.array([[0.0, 0.0], [1.0, 0.1], [2.0, 0.5], [0.0, 1.0]]),
            "src",
            "degenerate",
        ),
        (np.where(SQUARE == 1.0, np.nan, SQUARE), SQUARE, "src", "NaN"),
        (SQUARE, np.full((5, 2), np.inf), "dst", "NaN"),
        (np.ones((5, 3)), SQUARE, "src", "n x 2"),
        (SQUARE.ravel(), SQUARE, "src", "2-D"),
    ],
    ids=[
        "3-points",
        "count",
        "collinear-src",
        "collinear-dst",
        "coincident",
        "three-collinear",
        "three-collinear-inconsistent",
        "nan",
        "inf",
        "columns",
        "1-D",
    ],
)
def test_estimate_refuses_bad_point_sets(src, dst, arg, text):
    with pytest.raises(ValueError, match=rf"^{arg}: .*{text}"):
        mv.estimate_homography(src, dst)


def test_estimate_refuses_non_numeric_points():
    with pytest.raises(TypeError, match=r"^dst: "):
        mv.estimate_homography(SQUARE, [["a", "b"]] * 5)


def test_apply_refuses_singular_h_points_at_infinity_and_bad_shapes():
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]])
    for fn in (mv.apply_homography, mv.apply_homography_inverse):
        with pytest.raises(ValueError, match=r"^h: .*singular"):
            fn(singular, SQUARE)
        with pytest.raises(ValueError, match=r"^h: .*3 x 3"):
            fn(np.eye(4), SQUARE)
        with pytest.raises(ValueError, match=r"^h: .*NaN"):
            fn(np.full((3, 3), np.nan), SQUARE)
        with pytest.raises(ValueError, match=r"^points: .*n x 2"):
            fn(np.eye(3), np.ones((4, 3)))
        with pytest.raises(TypeError, match=r"^h: "):
            fn("identity", SQUARE)
    perspective = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, -1.0]])  # w = x - 1
    with pytest.raises(ValueError, match=r"^points: point 1 .* infinity"):
        mv.apply_homography(perspective, SQUARE)
