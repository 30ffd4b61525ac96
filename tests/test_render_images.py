"""Exact pixel-area test images: coverage, blur, gradient, noise, quantisation, validation."""

import ast
import math
from pathlib import Path

import microvis_rs as mv
import numpy as np
import pytest

ELLIPSE = (60.37, 50.81, 31.2, 17.6, 0.47)


def coverage(width, height, shape, **kw):
    """Area fractions: inside=1, outside=0, no blur, float output."""
    opts = dict(inside=1.0, outside=0.0, blur_sigma=0.0, float_output=True, **kw)
    if isinstance(shape, np.ndarray):
        return mv.render_polygon_image(width, height, shape, **opts)
    return mv.render_ellipse_image(width, height, shape, **opts)


def grey_centroid(img, outside):
    w = img.astype(np.float64) - outside
    y, x = np.mgrid[: img.shape[0], : img.shape[1]]
    return (w * x).sum() / w.sum(), (w * y).sum() / w.sum()


def shoelace(v):
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_ellipse_coverage_sums_to_the_exact_area_and_stays_in_0_1():
    for ellipse in [ELLIPSE, (40.5, 40.5, 20.0, 20.0, 0.0), (33.1, 47.9, 0.8, 0.3, 1.2)]:
        cov = coverage(128, 100, ellipse)
        area = math.pi * ellipse[2] * ellipse[3]
        assert cov.sum() == pytest.approx(area, rel=1e-11)
        assert cov.min() >= 0.0 and cov.max() <= 1.0 + 1e-12


def test_polygon_coverage_sums_to_the_shoelace_area_convex_and_concave():
    convex = np.array([[10.3, 12.1], [70.2, 8.9], [90.7, 60.4], [20.5, 75.25]])
    star = np.array(
        [
            [50 + r * math.cos(t), 45 + r * math.sin(t)]
            for k in range(10)
            for t, r in [(k * math.pi / 5 + 0.1, 35.3 if k % 2 == 0 else 14.9)]
        ]
    )
    for poly in [convex, convex[::-1].copy(), star]:
        cov = coverage(110, 95, poly)
        assert cov.sum() == pytest.approx(shoelace(poly), rel=1e-11)
        assert cov.min() >= -1e-12 and cov.max() <= 1.0 + 1e-12


def test_grey_centroid_of_a_blurred_shape_equals_its_true_centre():
    # Exact for the ideal "blur then integrate over the pixel" image up to aliasing terms
    # ~exp(-2 pi^2 sigma^2); without blur the pixel-centre centroid is off by ~1e-4 px.
    for blur in [1.0, 1.5, 3.0]:
        img = mv.render_ellipse_image(128, 110, ELLIPSE, blur_sigma=blur, float_output=True)
        cx, cy = grey_centroid(img, 50.0)
        assert abs(cx - ELLIPSE[0]) < 1e-6 and abs(cy - ELLIPSE[1]) < 1e-6, (blur, cx, cy)
    tri = np.array([[20.2, 30.7], [90.4, 22.3], [55.9, 88.1]])
    img = mv.render_polygon_image(128, 110, tri, blur_sigma=2.0, float_output=True)
    cx, cy = grey_centroid(img, 50.0)
    assert abs(cx - tri[:, 0].mean()) < 1e-6 and abs(cy - tri[:, 1].mean()) < 1e-6


def test_ellipse_second_moments_give_its_axes_and_angle():
    img = coverage(128, 110, ELLIPSE)
    y, x = np.mgrid[:110, :128]
    m = img.sum()
    cx, cy = (img * x).sum() / m, (img * y).sum() / m
    cov = (
        np.array(
            [
                [(img * (x - cx) ** 2).sum(), (img * (x - cx) * (y - cy)).sum()],
                [(img * (x - cx) * (y - cy)).sum(), (img * (y - cy) ** 2).sum()],
            ]
        )
        / m
        - np.eye(2) / 12.0
    )  # each pixel's own box adds 1/12 per axis
    evals, evecs = np.linalg.eigh(cov)
    # A filled ellipse has second moments a^2/4 and b^2/4 along its axes.
    assert 2 * math.sqrt(evals[1]) == pytest.approx(ELLIPSE[2], abs=2e-3)
    assert 2 * math.sqrt(evals[0]) == pytest.approx(ELLIPSE[3], abs=2e-3)
    theta = math.atan2(evecs[1, 1], evecs[0, 1])
    assert math.remainder(theta - ELLIPSE[4], math.pi) == pytest.approx(0.0, abs=1e-4)


def test_symmetric_shapes_give_symmetric_images():
    circle = mv.render_ellipse_image(64, 64, (31.5, 31.5, 20.3, 20.3, 0.0), float_output=True)
    np.testing.assert_allclose(circle, circle[::-1, :], atol=1e-10)
    np.testing.assert_allclose(circle, circle[:, ::-1], atol=1e-10)
    np.testing.assert_allclose(circle, circle.T, atol=1e-10)
    tilted = mv.render_ellipse_image(64, 64, (31.5, 31.5, 25.0, 11.0, 0.61), float_output=True)
    np.testing.assert_allclose(tilted, tilted[::-1, ::-1], atol=1e-10)  # point symmetry
    square = np.array([[9.25, 9.25], [50.75, 9.25], [50.75, 50.75], [9.25, 50.75]])
    sq = mv.render_polygon_image(61, 61, square, float_output=True)
    np.testing.assert_allclose(sq, sq[::-1, ::-1], atol=1e-10)


def edge_profile(x, edge, sigma):
    """Pixel values across a blurred straight edge at x = edge, 1 on the left, 0 on the right:
    the Gaussian-blurred step integrated over each pixel."""
    from math import erfc, exp, pi, sqrt

    def integrated_cdf(z):
        return z * 0.5 * erfc(-z / sqrt(2.0)) + exp(-0.5 * z * z) / sqrt(2 * pi)

    return np.array(
        [
            1.0
            - sigma * (integrated_cdf((c + 0.5 - edge) / sigma) - integrated_cdf((c - 0.5 - edge) / sigma))
            for c in x
        ]
    )


@pytest.mark.parametrize("edge", [30.0, 30.21, 30.5, 30.83])
def test_blurred_straight_edge_matches_the_analytic_erf_profile(edge):
    sigma = 1.5
    poly = np.array([[-100.0, -100.0], [edge, -100.0], [edge, 200.0], [-100.0, 200.0]])
    img = mv.render_polygon_image(60, 20, poly, blur_sigma=sigma, float_output=True)
    want = 50.0 + 150.0 * edge_profile(np.arange(60), edge, sigma)
    # 1.5e-2 grey levels = 1e-4 of the contrast (the order-2 moment blur; see blur.rs)
    np.testing.assert_allclose(img[10], want, atol=1.5e-2)
    np.testing.assert_allclose(img, np.broadcast_to(img[10], img.shape), atol=1e-9)


def test_polarity_and_defaults_give_uint8():
    bright = mv.render_ellipse_image(64, 64, (32.0, 32.0, 15.0, 10.0, 0.3))
    dark = mv.render_ellipse_image(64, 64, (32.0, 32.0, 15.0, 10.0, 0.3), inside=50.0, outside=200.0)
    assert bright.dtype == np.uint8 and bright.shape == (64, 64)
    assert bright[32, 32] == 200 and bright[0, 0] == 50
    assert dark[32, 32] == 50 and dark[0, 0] == 200
    # Complementary images: bright + dark = 250 up to the rounding of each.
    assert np.abs(bright.astype(int) + dark.astype(int) - 250).max() <= 1


def test_12_and_16_bit_outputs():
    img12 = mv.render_ellipse_image(
        64, 64, (32.0, 32.0, 15.0, 10.0, 0.3), inside=5000.0, outside=100.0, bits=12
    )
    assert img12.dtype == np.uint16 and img12.max() == 4095 and img12.min() == 100
    img16 = mv.render_ellipse_image(
        64, 64, (32.0, 32.0, 15.0, 10.0, 0.3), inside=60000.0, outside=100.0, bits=16
    )
    assert img16.dtype == np.uint16 and img16.max() == 60000


def test_gradient_is_multiplicative_about_the_image_centre():
    img = mv.render_ellipse_image(
        100, 80, (50.0, 40.0, 5.0, 5.0, 0.0), gradient=(0.2, -0.1), float_output=True, blur_sigma=0.0
    )
    # background pixel (x=0, y=0): 50 * (1 + 0.2 * (0 - 50)/100 - 0.1 * (0 - 40)/80)
    assert img[0, 0] == pytest.approx(50.0 * (1 - 0.1 + 0.05))
    assert img[40, 50] == pytest.approx(200.0)


def test_seeded_noise_is_repeatable_and_has_the_requested_sigma():
    kw = dict(noise_sigma=3.0, seed=42, blur_sigma=0.0)
    a = mv.render_ellipse_image(400, 300, (20.0, 20.0, 5.0, 5.0, 0.0), **kw)
    b = mv.render_ellipse_image(400, 300, (20.0, 20.0, 5.0, 5.0, 0.0), **kw)
    c = mv.render_ellipse_image(400, 300, (20.0, 20.0, 5.0, 5.0, 0.0), **{**kw, "seed": 43})
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.5
    bg = a[100:, 100:].astype(np.float64)
    assert bg.mean() == pytest.approx(50.0, abs=0.05)
    # rounding adds 1/12 grey level^2 of variance
    assert bg.std() == pytest.approx(math.sqrt(9.0 + 1.0 / 12.0), rel=0.02)


def test_irregular_rim_is_seeded_close_to_the_ellipse_and_keeps_the_area():
    e = (64.0, 60.0, 40.0, 30.0, 0.2)
    smooth = coverage(128, 120, e)
    rough = coverage(128, 120, e, rim_irregularity=0.5, seed=3)
    again = coverage(128, 120, e, rim_irregularity=0.5, seed=3)
    other = coverage(128, 120, e, rim_irregularity=0.5, seed=4)
    np.testing.assert_array_equal(rough, again)
    assert np.abs(rough - other).max() > 0.05
    diff = np.abs(rough - smooth)
    assert 0.05 < diff.max() <= 1.0  # cells on the rim change by up to the ~1 px displacement
    # harmonics >= 3 do not change the area to first order (second order: ~ amplitude^2)
    assert rough.sum() == pytest.approx(smooth.sum(), rel=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "exc", "name"),
    [
        (dict(width=0), ValueError, "width"),
        (dict(height=20000), ValueError, "height"),
        (dict(ellipse=(1.0, 2.0, 3.0)), ValueError, "ellipse"),
        (dict(ellipse=(1.0, 2.0, float("nan"), 3.0, 0.0)), ValueError, "ellipse"),
        (dict(ellipse=(1.0, 2.0, -3.0, 3.0, 0.0)), ValueError, "ellipse"),
        (dict(blur_sigma=-1.0), ValueError, "blur_sigma"),
        (dict(noise_sigma=float("inf")), ValueError, "noise_sigma"),
        (dict(bits=10), ValueError, "bits"),
        (dict(gradient=(0.1,)), ValueError, "gradient"),
        (dict(inside=float("nan")), ValueError, "inside"),
        (dict(rim_irregularity=100.0), ValueError, "rim_irregularity"),
        (dict(width="wide"), TypeError, "width"),
    ],
)
def test_bad_ellipse_arguments_are_named(kwargs, exc, name):
    args = dict(width=32, height=32, ellipse=(16.0, 16.0, 5.0, 4.0, 0.0))
    args.update(kwargs)
    with pytest.raises(exc, match=name):
        mv.render_ellipse_image(args.pop("width"), args.pop("height"), args.pop("ellipse"), **args)


def test_bad_polygons_are_refused_with_the_argument_named():
    with pytest.raises(ValueError, match="vertices"):
        mv.render_polygon_image(32, 32, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="vertices"):
        mv.render_polygon_image(32, 32, np.array([[0.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="vertices"):
        mv.render_polygon_image(32, 32, np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]))
    with pytest.raises(ValueError, match="vertices"):
        mv.render_polygon_image(32, 32, np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 0.0]]))
    with pytest.raises(TypeError, match="vertices"):
        mv.render_polygon_image(32, 32, np.array([["a", "b"]] * 3))


def test_a_axis_swap_is_normalised():
    a = coverage(64, 64, (32.0, 30.0, 10.0, 20.0, 0.1))
    b = coverage(64, 64, (32.0, 30.0, 20.0, 10.0, 0.1 + math.pi / 2))
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_render_shapes_paints_in_order_over_the_background():
    disc = (20.0, 20.0, 8.0, 8.0, 0.0)
    square = np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]) - 0.5
    img = mv.render_shapes(40, 40, [(100.0, square), (200.0, disc)], background=10.0, float_output=True)
    assert img[20, 20] == pytest.approx(200.0) and img[11, 11] == pytest.approx(100.0)
    assert img[0, 0] == pytest.approx(10.0)
    # total: background + square contrast over 400 px^2 + disc contrast (over the square)
    assert img.sum() == pytest.approx(10.0 * 1600 + 90.0 * 400 + 100.0 * math.pi * 64, rel=1e-12)


def test_render_shapes_refuses_bad_entries():
    with pytest.raises(TypeError, match="shapes"):
        mv.render_shapes(10, 10, 5, background=0.0)
    with pytest.raises(TypeError, match="shapes"):
        mv.render_shapes(10, 10, [(1.0,)], background=0.0)
    with pytest.raises(ValueError, match="shapes"):
        mv.render_shapes(10, 10, [(1.0, np.zeros((4, 3)))], background=0.0)
    with pytest.raises(ValueError, match="ellipse"):
        mv.render_shapes(10, 10, [(1.0, (1.0, 2.0, 3.0))], background=0.0)
    with pytest.raises(ValueError, match="shot_gain"):
        mv.render_shapes(10, 10, [], background=0.0, shot_gain=-1.0)


def _stub_keywords() -> dict[str, set[str]]:
    """The keywords the stub declares for each renderer's ``**options`` (its TypedDicts)."""
    tree = ast.parse((Path(mv.__file__).parent / "_native.pyi").read_text())
    classes = {node.name: node for node in tree.body if isinstance(node, ast.ClassDef)}

    def keys(name: str) -> set[str]:
        node = classes[name]
        own = {item.target.id for item in node.body if isinstance(item, ast.AnnAssign)}
        bases = {base.id for base in node.bases if isinstance(base, ast.Name) and base.id in classes}
        return own.union(*map(keys, bases))

    return {
        node.name: keys(node.args.kwarg.annotation.slice.id)
        for node in tree.body
        if isinstance(node, ast.FunctionDef) and node.name.startswith("render_") and node.args.kwarg
    }


RENDER_CALLS = {
    "render_ellipse_image": lambda **kw: mv.render_ellipse_image(16, 16, (8.0, 8.0, 4.0, 3.0, 0.0), **kw),
    "render_polygon_image": lambda **kw: mv.render_polygon_image(
        16, 16, [[2.0, 2.0], [9.0, 2.0], [2.0, 9.0]], **kw
    ),
    "render_shapes": lambda **kw: mv.render_shapes(16, 16, [], background=10.0, **kw),
    "render_realistic": lambda **kw: mv.render_realistic(16, 16, [], background=10.0, **kw),
}


def test_the_stub_declares_the_keywords_each_renderer_takes():
    declared = _stub_keywords()
    assert set(declared) == set(RENDER_CALLS)
    assert declared["render_realistic"] > declared["render_shapes"] >= {"blur_sigma", "seed", "bits"}
    for name, call in RENDER_CALLS.items():
        for key in declared[name]:
            # A declared keyword is taken and its value checked: the error names it, as declared.
            with pytest.raises(TypeError, match=key) as refused:
                call(**{key: object()})
            assert "unexpected" not in str(refused.value)
        with pytest.raises(TypeError, match=rf"{name}\(\) got an unexpected keyword argument 'colour'"):
            call(colour=1)
