"""fit_line_points and Line: total least squares, robust weights, canonical sign, statistics."""

import math

import cv2
import microvis_rs
import numpy as np
import pytest
from microvis_rs import FeatureNotFound, Line, fit_line_points


def points_on(rho, alpha, n, rng, noise=0.0, half_length=None):
    half_length = n / 2 if half_length is None else half_length
    t = np.linspace(-half_length, half_length, n)
    normal = np.array([math.cos(alpha), math.sin(alpha)])
    direction = np.array([-normal[1], normal[0]])
    d = rng.normal(0.0, noise, n) if noise else np.zeros(n)
    return rho * normal + t[:, None] * direction + d[:, None] * normal


def test_exact_points_give_the_line():
    rng = np.random.default_rng(0)
    pts = points_on(250.0, 1.3, 100, rng)
    line = fit_line_points(pts)
    assert line.rho == pytest.approx(250.0, abs=1e-9)
    assert line.alpha == pytest.approx(1.3, abs=1e-12)
    assert line.inliers == 100
    assert line.rms_px < 1e-9
    (x0, y0), (x1, y1) = line.span
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(100.0, abs=1e-9)
    assert line.distance(*pts[17]) == pytest.approx(0.0, abs=1e-9)
    # Positive on the side away from the origin.
    assert line.distance(0.0, 0.0) == pytest.approx(-250.0)


@pytest.mark.parametrize(
    "alpha", [-0.02, -1e-6, 0.0, 1e-6, 0.02, math.pi / 2 - 0.01, math.pi / 2 + 0.01, 3.0]
)
def test_canonical_sign_is_continuous_for_lines_crossing_the_image(alpha):
    """rho >= 0 and alpha in (-pi, pi]: an edge crossing the image keeps alpha near its value."""
    rng = np.random.default_rng(1)
    pts = points_on(300.0, alpha, 50, rng)
    for order in (pts, pts[::-1]):  # the point order must not flip the sign
        line = fit_line_points(order)
        assert line.rho > 0
        assert -math.pi < line.alpha <= math.pi
        assert line.alpha == pytest.approx(alpha, abs=1e-9)


def test_constructor_canonicalises():
    line = Line(-5.0, 0.3)
    assert (line.rho, line.alpha) == pytest.approx((5.0, 0.3 - math.pi))
    assert Line(5.0, 0.3 + 2 * math.pi).alpha == pytest.approx(0.3)
    assert Line(1.0, 0.0).span is None
    assert Line(10.0, 0.0).intersection(Line(20.0, math.pi / 2)) == pytest.approx((10.0, 20.0))
    assert Line(10.0, 0.0).intersection(Line(20.0, 0.0)) is None
    with pytest.raises(ValueError, match="NaN"):
        Line(float("nan"), 0.0)


def test_reported_std_matches_the_scatter_and_the_first_order_bound():
    """Monte Carlo RMS of rho and alpha agrees with .std and with sigma/sqrt(n), sqrt(12/n^3)."""
    rng = np.random.default_rng(2)
    n, sigma, rho, alpha = 400, 0.05, 500.0, 0.7
    fits = [fit_line_points(points_on(rho, alpha, n, rng, sigma)) for _ in range(300)]
    err_alpha = np.array([f.alpha - alpha for f in fits])
    err_rho = np.array([f.rho - rho for f in fits])
    std_alpha = np.mean([f.std[1] for f in fits])
    std_rho = np.mean([f.std[0] for f in fits])
    # Points are centred on the foot of the origin, so rho is measured at the centroid.
    bound_rho, bound_alpha = sigma / math.sqrt(n), sigma * math.sqrt(12 / n**3)
    print(f"rho RMS {np.sqrt(np.mean(err_rho**2)):.2e} (std {std_rho:.2e}, bound {bound_rho:.2e})")
    print(f"alpha RMS {np.sqrt(np.mean(err_alpha**2)):.2e} (std {std_alpha:.2e}, bound {bound_alpha:.2e})")
    assert np.sqrt(np.mean(err_rho**2)) == pytest.approx(std_rho, rel=0.15)
    assert np.sqrt(np.mean(err_alpha**2)) == pytest.approx(std_alpha, rel=0.15)
    assert std_rho == pytest.approx(bound_rho, rel=0.05)
    assert std_alpha == pytest.approx(bound_alpha, rel=0.05)
    assert abs(np.mean(err_rho)) < 3 * std_rho / math.sqrt(len(fits))


def test_rho_std_includes_the_lever_of_alpha():
    """Far from the origin's foot point rho's error is dominated by alpha's error x distance."""
    rng = np.random.default_rng(3)
    n, sigma = 200, 0.05
    t = np.linspace(900.0, 1100.0, n)  # points 1000 px along the line from the foot point
    pts = np.column_stack([100.0 + rng.normal(0, sigma, n), t])  # x = 100 (alpha = 0)
    line = fit_line_points(pts)
    assert line.std[0] == pytest.approx(math.hypot(line.std[1] * 1000.0, sigma / math.sqrt(n)), rel=0.2)
    cov = line.cov
    assert cov.shape == (2, 2)
    assert cov[0, 1] == pytest.approx(cov[1, 0])
    assert abs(cov[0, 1]) / math.sqrt(cov[0, 0] * cov[1, 1]) > 0.99


def test_robust_fit_rejects_outliers():
    rng = np.random.default_rng(4)
    pts = points_on(200.0, -2.5, 500, rng, noise=0.05)
    outliers = rng.choice(500, 100, replace=False)
    pts[outliers] += rng.uniform(2.0, 20.0, (100, 1)) * np.array([math.cos(-2.5), math.sin(-2.5)])
    plain = fit_line_points(pts)
    robust = fit_line_points(pts, robust=True)
    assert abs(plain.rho - 200.0) > 1.0
    assert robust.rho == pytest.approx(200.0, abs=0.02)
    assert robust.alpha == pytest.approx(-2.5, abs=1e-4)
    assert 395 <= robust.inliers <= 410
    assert robust.rms_px == pytest.approx(0.05, rel=0.2)


def test_matches_opencv_fitline_l2():
    """cv2.fitLine(DIST_L2) is the same estimator (TLS); converted to Hesse form it agrees."""
    rng = np.random.default_rng(5)
    pts = points_on(321.0, 2.2, 300, rng, noise=0.3)
    vx, vy, x0, y0 = cv2.fitLine(pts.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
    nx, ny = -vy, vx
    rho_cv = nx * x0 + ny * y0
    if rho_cv < 0:
        nx, ny, rho_cv = -nx, -ny, -rho_cv
    line = fit_line_points(pts)
    assert line.rho == pytest.approx(rho_cv, abs=1e-3)  # float32 inside OpenCV
    assert line.alpha == pytest.approx(math.atan2(ny, nx), abs=1e-5)


def test_bad_points_are_refused():
    with pytest.raises(ValueError, match="points"):
        fit_line_points(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="points"):
        fit_line_points(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        fit_line_points([[0.0, 0.0], [1.0, float("inf")]])
    with pytest.raises(ValueError, match="at least 2"):
        fit_line_points([[0.0, 0.0]])
    with pytest.raises(TypeError, match="points"):
        fit_line_points([["a", "b"], ["c", "d"]])
    with pytest.raises(FeatureNotFound, match="coincide"):
        fit_line_points([[1.0, 2.0]] * 5)
    assert issubclass(microvis_rs.FeatureNotFound, RuntimeError)
