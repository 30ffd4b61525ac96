"""pinv / cond / singular values, the Jacobian estimate and the Broyden update, against numpy."""

import math

import microvis_rs as mv
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from microvis_rs import paper

SHAPES = [
    (1, 1),
    (1, 5),
    (5, 1),
    (2, 2),
    (3, 3),
    (16, 3),
    (16, 5),
    (16, 6),
    (6, 16),
    (12, 6),
    (4, 16),
    (17, 6),
    (16, 7),
    (7, 7),
    (30, 12),
    (12, 30),
    (64, 20),
    (20, 64),
    (64, 64),
]


def with_singular_values(rng, rows, cols, s):
    """`U diag(s) V^T` with orthonormal random factors."""
    k = min(rows, cols)
    u, _ = np.linalg.qr(rng.standard_normal((rows, k)))
    v, _ = np.linalg.qr(rng.standard_normal((cols, k)))
    return (u * s) @ v.T


def assert_close_normwise(got, want, rtol):
    assert got.shape == want.shape
    assert np.linalg.norm(got - want) <= rtol * np.linalg.norm(want)


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_random_matrices_match_numpy(shape):
    rng = np.random.default_rng(sum(shape))
    a = rng.standard_normal(shape)
    want_pinv, want_cond = np.linalg.pinv(a), np.linalg.cond(a)
    np.testing.assert_allclose(mv.pinv(a), want_pinv, rtol=1e-10, atol=1e-10 * np.abs(want_pinv).max())
    assert mv.cond(a) == pytest.approx(want_cond, rel=1e-10)
    np.testing.assert_allclose(mv.singular_values(a), np.linalg.svd(a, compute_uv=False), rtol=1e-10)
    p, c = mv.pinv_cond(a)
    np.testing.assert_array_equal(p, mv.pinv(a))
    assert c == pytest.approx(mv.cond(a), rel=1e-12)


@pytest.mark.parametrize("shape", [(16, 6), (6, 16), (16, 3), (40, 30)], ids=str)
def test_ill_conditioned_matrices_match_numpy(shape):
    rng = np.random.default_rng(8)
    k = min(shape)
    a = with_singular_values(rng, *shape, np.logspace(0, -8, k))
    # s_min is only known to about eps * s_max, so cond (1e8) agrees to ~1e-8 relative
    assert mv.cond(a) == pytest.approx(np.linalg.cond(a), rel=1e-6)
    assert mv.cond(a) == pytest.approx(1e8, rel=1e-6)
    assert_close_normwise(mv.pinv(a), np.linalg.pinv(a), rtol=1e-6)


@pytest.mark.parametrize("shape", [(16, 6), (6, 16), (5, 5), (64, 64), (30, 10)], ids=str)
def test_rank_deficient_matrices_are_treated_as_numpy_does(shape):
    rng = np.random.default_rng(9)
    rank = min(shape) // 2 or 1
    a = rng.standard_normal((shape[0], rank)) @ rng.standard_normal((rank, shape[1]))
    assert mv.cond(a) >= 1e15
    assert np.linalg.cond(a) >= 1e15
    assert_close_normwise(mv.pinv(a), np.linalg.pinv(a), rtol=1e-9)
    zero = np.zeros(shape)
    assert mv.cond(zero) == math.inf == np.linalg.cond(zero)
    np.testing.assert_array_equal(mv.pinv(zero), np.zeros(shape[::-1]))


def test_default_cutoff_is_numpys_default_call():
    # numpy 2.x: pinv(a) cuts at 1e-15 * s_max; only an explicit rtol=None means max(M, N) * eps.
    # A diagonal matrix has exact singular values, so a value at 2e-15 sits between the two.
    a = np.zeros((16, 6))
    a[np.arange(6), np.arange(6)] = [1.0, 0.5, 0.2, 0.1, 0.05, 2e-15]
    assert mv.pinv(a)[5, 5] == pytest.approx(5e14) == np.linalg.pinv(a)[5, 5]
    assert mv.pinv(a, rtol=16 * np.finfo(float).eps)[5, 5] == 0.0 == np.linalg.pinv(a, rtol=None)[5, 5]


@pytest.mark.parametrize("rtol", [0.0, 1e-6, 1e-3, 0.3])
def test_rtol_is_relative_like_numpys(rtol):
    a = with_singular_values(np.random.default_rng(4), 16, 6, np.array([5, 2, 1, 1e-2, 1e-4, 1e-7]))
    assert_close_normwise(mv.pinv(a, rtol=rtol), np.linalg.pinv(a, rtol=rtol), rtol=1e-8)


def test_array_likes_and_strided_views_are_accepted():
    rng = np.random.default_rng(2)
    big = rng.standard_normal((40, 24))
    for a in (
        big[::2, ::4],  # strided view, 20 x 6
        big[:16, :6].T,  # transposed view
        big[::-1, ::-3][:16],  # negative strides
        np.asfortranarray(big[:16, :6]),
        big[:16, :6].astype(np.float32),
        rng.integers(-5, 5, size=(16, 6)),
        big[:3, :3].tolist(),
    ):
        want = np.linalg.pinv(np.asarray(a, dtype=float))
        np.testing.assert_allclose(mv.pinv(a), want, rtol=1e-10, atol=1e-12)
        assert mv.cond(a) == pytest.approx(np.linalg.cond(np.asarray(a, dtype=float)), rel=1e-10)


def test_result_is_a_fresh_writable_array():
    a = np.random.default_rng(1).standard_normal((16, 6))
    p = mv.pinv(a)
    assert p.dtype == np.float64 and p.flags.c_contiguous and p.flags.writeable
    p[0, 0] = 1e9
    assert mv.pinv(a)[0, 0] != 1e9


@pytest.mark.parametrize("fn", [mv.pinv, mv.cond, mv.pinv_cond, mv.singular_values])
@pytest.mark.parametrize(
    ("bad", "exc", "text"),
    [
        (np.zeros((0, 3)), ValueError, "non-empty"),
        (np.zeros(4), ValueError, "2-D"),
        (np.zeros((2, 2, 2)), ValueError, "2-D"),
        (np.array([[1.0, np.nan], [0.0, 1.0]]), ValueError, "NaN"),
        (np.full((16, 6), np.inf), ValueError, "NaN or infinity"),
        (np.ones((3, 3), dtype=complex), TypeError, "complex"),
        ([["a", "b"], ["c", "d"]], TypeError, "numeric"),
        (np.array([[object()]]), TypeError, "numeric"),
    ],
    ids=["empty", "1-D", "3-D", "nan", "inf", "complex", "strings", "object"],
)
def test_bad_input_is_refused_naming_the_argument(fn, bad, exc, text):
    with pytest.raises(exc, match=r"^a: ") as info:
        fn(bad)
    assert text in str(info.value)


def test_bad_rtol_is_refused():
    a = np.eye(3)
    with pytest.raises(ValueError, match="rtol"):
        mv.pinv(a, rtol=-1e-3)
    with pytest.raises(ValueError, match="rtol"):
        mv.pinv_cond(a, rtol=math.nan)
    with pytest.raises(TypeError):
        mv.pinv(a, rtol="small")


matrices = st.tuples(st.integers(1, 20), st.integers(1, 20)).flatmap(
    lambda shape: hnp.arrays(
        np.float64, shape, elements=st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)
    )
)


@settings(max_examples=150, deadline=None)
@given(matrices)
# found by hypothesis: below about 1e-305 the 1 x 1 pinv overflowed to inf (numpy: 4.49e307)
@example(np.array([[2.225e-308]]))
@example(np.array([[-1.5e-306]]))
@example(np.array([[1e-300, 0.0], [0.0, 3.0]]))
def test_pinv_satisfies_the_penrose_conditions(a):
    p = mv.pinv(a)
    scale = max(np.abs(a).max(), 1e-300)
    tol = 1e-9 * max(1.0, np.abs(p).max() * scale) ** 2
    assert np.abs(a @ p @ a - a).max() <= tol * scale
    assert np.abs((a @ p) - (a @ p).T).max() <= tol
    assert np.abs((p @ a) - (p @ a).T).max() <= tol
    s = mv.singular_values(a)
    np.testing.assert_allclose(s, np.linalg.svd(a, compute_uv=False), rtol=0, atol=1e-12 * scale * 20)
    c = mv.cond(a)
    want = np.linalg.cond(a)
    if want < 1e6:
        assert c == pytest.approx(want, rel=1e-8)
    else:
        assert c >= 1e5


unit_entries = hnp.arrays(
    np.float64,
    st.tuples(st.integers(1, 20), st.integers(1, 20)),
    elements=st.floats(1.0, 2.0, exclude_max=True) | st.floats(-2.0, -1.0, exclude_min=True) | st.just(0.0),
)


# (up to 2^1017: the singular values of a 20 x 20 matrix of such entries stay below 2^6)
@settings(max_examples=60, deadline=None)
@given(unit_entries, st.integers(-1074, 1017))
@example(np.ones((1, 1)), -1022)
@example(np.full((1, 1), 1.5), 1017)
@example(np.eye(3), -1023)
def test_the_whole_double_range_scales_exactly(a, n):
    # pinv(2^n A) = 2^-n pinv(A) and s(2^n A) = 2^n s(A) (the decomposition works on A scaled to a
    # largest entry in [1, 2)) while 2^-n pinv(A) is a finite double; beyond that a clear error,
    # never inf or NaN. Below n = -1021 entries turn subnormal and lose digits: finite or refused.
    scaled = np.ldexp(a, n)
    if not a.any():
        return
    with np.errstate(over="ignore"):
        want = np.ldexp(mv.pinv(a), -n)
    tiny = np.finfo(np.float64).smallest_subnormal
    if n < -1021:
        try:
            assert np.isfinite(mv.pinv(scaled)).all()
        except ValueError as err:
            assert "pinv: the pseudo-inverse exceeds the double range" in str(err)
    elif np.isfinite(want).all():
        np.testing.assert_allclose(mv.pinv(scaled), want, rtol=4e-16, atol=tiny)
        s = np.ldexp(mv.singular_values(a), n)
        np.testing.assert_allclose(mv.singular_values(scaled), s, rtol=4e-16, atol=tiny)
        assert mv.cond(scaled) == mv.cond(a)
    else:
        with pytest.raises(ValueError, match="pinv: the pseudo-inverse exceeds the double range"):
            mv.pinv(scaled)


def test_tiny_and_huge_values_match_numpy():
    tiny = np.array([[2.225e-308]])
    assert mv.pinv(tiny)[0, 0] == pytest.approx(np.linalg.pinv(tiny)[0, 0], rel=1e-15)
    np.testing.assert_allclose(mv.pinv(1e-308 * np.eye(3)), 1e308 * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(mv.pinv(1e300 * np.eye(20)), 1e-300 * np.eye(20), rtol=1e-14)
    # s = 1 survives next to 1e300 (its square underflowed: [1e300, 0, 0]); 1e-300 is 1e-600 of
    # the largest, below any double, and is 0 as in numpy
    graded = np.diag([1e300, 1e-300, 1.0])
    np.testing.assert_array_equal(mv.singular_values(graded), [1e300, 1.0, 0.0])
    np.testing.assert_array_equal(mv.singular_values(graded), np.linalg.svd(graded, compute_uv=False))
    assert mv.cond(np.diag([1e300, 1e-5, 1.0])) == 1e305


def test_a_pseudo_inverse_beyond_the_double_range_is_refused():
    for n in (1, 3, 20):
        with pytest.raises(ValueError, match="double range"):
            mv.pinv(1e-310 * np.eye(n))
        with pytest.raises(ValueError, match="double range"):
            mv.pinv_cond(1e-310 * np.eye(n))


# ---- Jacobian estimate (paper eq. 13) ----


def test_jacobian_matches_the_numpy_one_liner():
    rng = np.random.default_rng(13)
    ds, dr = rng.standard_normal((16, 12)), rng.standard_normal((6, 12))
    est = mv.estimate_jacobian(ds, dr)
    want = ds @ np.linalg.pinv(dr)
    np.testing.assert_allclose(est.matrix, want, rtol=1e-10, atol=1e-12)
    assert est.cond == pytest.approx(np.linalg.cond(want), rel=1e-10)
    assert est.rank == np.linalg.matrix_rank(want) == 6
    np.testing.assert_allclose(est.singular_values, np.linalg.svd(want, compute_uv=False), rtol=1e-10)


def test_jacobian_is_recovered_from_exact_motions_and_unpacks():
    rng = np.random.default_rng(14)
    l_true, dr = rng.standard_normal((16, 5)), rng.standard_normal((5, 10))
    est = mv.estimate_jacobian(l_true @ dr, dr)
    matrix, cond, rank = est
    np.testing.assert_allclose(matrix, l_true, rtol=1e-11, atol=1e-12)
    assert (cond, rank) == (est.cond, est.rank) == (pytest.approx(np.linalg.cond(l_true)), 5)
    assert len(est) == 3
    assert est[0] is est.matrix and est[-1] == est.rank and est[1] == est.cond
    with pytest.raises(IndexError):
        est[3]
    assert not est.matrix.flags.writeable
    with pytest.raises(AttributeError):
        est.cond = 1.0  # type: ignore[misc]
    assert "rank=5" in repr(est)


def test_rank_deficient_motions_give_a_rank_deficient_jacobian():
    rng = np.random.default_rng(15)
    dr = rng.standard_normal((3, 1)) @ rng.standard_normal((1, 8))  # all motions along one direction
    est = mv.estimate_jacobian(rng.standard_normal((16, 3)) @ dr, dr)
    assert est.rank == 1
    assert est.cond >= 1e15


@pytest.mark.parametrize(
    ("ds", "dr", "arg", "text"),
    [
        (np.ones((16, 4)), np.ones((6, 4)), "dr", "at least as many motions"),
        (np.ones((16, 7)), np.ones((3, 8)), "dr", "one column per motion"),
        (np.full((16, 8), np.nan), np.ones((3, 8)), "ds", "NaN"),
        (np.ones((16, 8)), np.full((3, 8), np.inf), "dr", "NaN"),
        (np.ones((0, 8)), np.ones((3, 8)), "ds", "non-empty"),
        (np.ones(8), np.ones((3, 8)), "ds", "2-D"),
    ],
    ids=["n<k", "columns", "nan-ds", "inf-dr", "empty", "1-D"],
)
def test_jacobian_refuses_bad_motions(ds, dr, arg, text):
    with pytest.raises(ValueError, match=rf"^{arg}: .*{text}"):
        mv.estimate_jacobian(ds, dr)


def test_jacobian_refuses_non_numeric_input():
    with pytest.raises(TypeError, match=r"^dr: "):
        mv.estimate_jacobian(np.ones((4, 3)), [["x"] * 3] * 2)


def test_published_jacobians_are_ill_conditioned():
    eq25, eq27 = paper.JACOBIANS["eq25_3dof"], paper.JACOBIANS["eq27_5dof"]
    assert eq25.shape == (16, 3) and eq27.shape == (16, 5)
    # the toml comment quotes s ~ [532, 21, 1.9] and ~ [463, 0.99, 0.26, 0.21, 0.0094]
    np.testing.assert_allclose(mv.singular_values(eq25), [532, 21, 1.9], rtol=0.05)
    np.testing.assert_allclose(mv.singular_values(eq27), [463, 0.99, 0.26, 0.21, 0.0094], rtol=0.05)
    assert mv.cond(eq27) > 1e4  # ~4.9e4: a condition-number gate must reject it
    assert mv.cond(eq25) == pytest.approx(np.linalg.cond(eq25), rel=1e-10)
    assert 200 < mv.cond(eq25) < 400  # ~280: poor, but two orders better than eq. 27


# ---- Broyden update ----


def test_broyden_update_matches_the_formula_and_the_secant_condition():
    rng = np.random.default_rng(21)
    jac, ds, dr = rng.standard_normal((16, 6)), rng.standard_normal(16), rng.standard_normal(6)
    for alpha in (1.0, 0.3, 1.7):
        updated = mv.broyden_update(jac, ds, dr, alpha=alpha)
        want = jac + alpha * np.outer(ds - jac @ dr, dr) / (dr @ dr)
        np.testing.assert_allclose(updated, want, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(ds - updated @ dr, (1 - alpha) * (ds - jac @ dr), atol=1e-12)
    np.testing.assert_array_equal(mv.broyden_update(jac, ds, dr), mv.broyden_update(jac, ds, dr, 1.0))


def test_broyden_updates_converge_to_a_fixed_jacobian():
    rng = np.random.default_rng(22)
    l_true = rng.standard_normal((16, 3))
    jac = l_true + 0.3 * rng.standard_normal((16, 3))
    for _ in range(60):
        dr = rng.standard_normal(3)
        jac = mv.broyden_update(jac, l_true @ dr, dr)
    assert np.abs(jac - l_true).max() < 1e-6


@pytest.mark.parametrize(
    ("args", "arg"),
    [
        ((np.ones((4, 2)), np.ones(4), np.zeros(2)), "dr"),
        ((np.ones((4, 2)), np.ones(3), np.ones(2)), "ds"),
        ((np.ones((4, 2)), np.ones(4), np.ones(3)), "dr"),
        ((np.ones((4, 2)), np.ones(4), np.array([np.nan, 1.0])), "dr"),
        ((np.ones((4, 2)), np.ones((4, 1)), np.ones(2)), "ds"),
        ((np.ones((4, 2)), np.ones(4), np.ones(2), 0.0), "alpha"),
        ((np.ones((4, 2)), np.ones(4), np.ones(2), 2.5), "alpha"),
        ((np.ones((0, 2)), np.ones(0), np.ones(2)), "l"),
    ],
    ids=["zero-dr", "ds-length", "dr-length", "nan-dr", "2-D-ds", "alpha-0", "alpha-2.5", "empty-l"],
)
def test_broyden_update_refuses_bad_input(args, arg):
    with pytest.raises(ValueError, match=rf"^{arg}: "):
        mv.broyden_update(*args)
