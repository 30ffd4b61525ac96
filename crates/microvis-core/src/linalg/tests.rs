use nalgebra::{DMatrix, Dyn};

use super::*;
use crate::error::CoreError;

/// Deterministic uniform numbers in [-1, 1) (xorshift64*), so the tests need no rand crate.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let bits = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
        bits as f64 / (1u64 << 52) as f64 - 1.0
    }

    fn matrix(&mut self, rows: usize, cols: usize) -> DMatrix<f64> {
        DMatrix::from_fn(rows, cols, |_, _| self.next())
    }

    /// An orthonormal `rows x cols` matrix (rows >= cols).
    fn orthonormal(&mut self, rows: usize, cols: usize) -> DMatrix<f64> {
        self.matrix(rows, cols)
            .qr()
            .q()
            .columns(0, cols)
            .into_owned()
    }

    /// `U diag(s) V^T` with the given singular values.
    fn with_singular_values(&mut self, rows: usize, cols: usize, s: &[f64]) -> DMatrix<f64> {
        let k = rows.min(cols);
        let u = self.orthonormal(rows, k);
        let v = self.orthonormal(cols, k);
        u * DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(s)) * v.transpose()
    }
}

fn rel_err(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

/// The four Penrose conditions hold for `p = pinv(a)`.
fn assert_penrose(a: &DMatrix<f64>, p: &DMatrix<f64>, tol: f64) {
    assert_eq!(p.shape(), (a.ncols(), a.nrows()));
    assert!(rel_err(&(a * p * a), a) < tol, "A A+ A != A");
    assert!(rel_err(&(p * a * p), p) < tol, "A+ A A+ != A+");
    let ap = a * p;
    let pa = p * a;
    assert!(
        (&ap - ap.transpose()).norm() < tol * ap.norm(),
        "A A+ not symmetric"
    );
    assert!(
        (&pa - pa.transpose()).norm() < tol * pa.norm(),
        "A+ A not symmetric"
    );
}

const SHAPES: [(usize, usize); 12] = [
    (1, 1),
    (1, 6),
    (3, 3),
    (16, 1),
    (16, 3),
    (16, 6),
    (6, 16),
    (5, 12),
    (17, 6),
    (6, 20),
    (40, 33),
    (64, 64),
];

#[test]
fn singular_values_and_cond_match_the_constructed_ones() {
    let mut rng = Rng(7);
    for (rows, cols) in SHAPES {
        let k = rows.min(cols);
        // from 10 down to 0.01: cond 1e3
        let s: Vec<f64> = (0..k)
            .map(|i| 10.0 * 1e-3_f64.powf(i as f64 / (k.max(2) - 1) as f64))
            .collect();
        let a = rng.with_singular_values(rows, cols, &s);
        let svd = Svd::new("a", (&a).into(), false).unwrap();
        for (got, want) in svd.singular_values().iter().zip(&s) {
            assert!(
                (got - want).abs() < 1e-13 * s[0],
                "{rows}x{cols}: {got} vs {want}"
            );
        }
        let want_cond = s[0] / s[k - 1];
        assert!((svd.cond() - want_cond).abs() < 1e-11 * want_cond);
        assert_eq!(svd.rank(None), k);
    }
}

#[test]
fn pinv_satisfies_the_penrose_conditions_on_every_path() {
    let mut rng = Rng(11);
    for (rows, cols) in SHAPES {
        let a = rng.matrix(rows, cols);
        let p = pinv("a", (&a).into(), None).unwrap();
        assert_penrose(&a, &p, 1e-11);
    }
}

#[test]
fn fixed_and_general_paths_agree() {
    let mut rng = Rng(3);
    for (rows, cols) in [(16, 6), (6, 16), (10, 4), (2, 2), (16, 1)] {
        assert!(Svd16::fits(rows, cols));
        let a = rng.matrix(rows, cols);
        let small = Svd::new("a", (&a).into(), true).unwrap();
        let general = general::GeneralSvd::new("a", (&a).into(), true).unwrap();
        for (x, y) in small
            .singular_values()
            .iter()
            .zip(general.singular_values())
        {
            assert!((x - y).abs() < 1e-13 * general.singular_values()[0]);
        }
        let mut out = vec![0.0; rows * cols];
        general.pinv_into(PINV_DEFAULT_RTOL * general.singular_values()[0], &mut out);
        let want = DMatrix::from_row_slice(cols, rows, &out);
        assert!(rel_err(&small.pinv(None).unwrap(), &want) < 1e-12);
    }
}

#[test]
fn zero_padded_rows_change_neither_singular_values_nor_pinv() {
    // Svd16 pads to 16 rows; a 16 x 4 matrix with zero rows must give [pinv(core) 0].
    let mut rng = Rng(5);
    let core = rng.matrix(7, 4);
    let mut padded = DMatrix::zeros(16, 4);
    padded.rows_mut(0, 7).copy_from(&core);
    let p_core = pinv("a", (&core).into(), None).unwrap();
    let p_pad = pinv("a", (&padded).into(), None).unwrap();
    assert!(rel_err(&p_pad.columns(0, 7).into_owned(), &p_core) < 1e-13);
    assert_eq!(p_pad.columns(7, 9).amax(), 0.0);
}

#[test]
fn extreme_magnitudes_keep_their_accuracy() {
    // a rank-1 matrix of equal entries: pinv = ones^T / (c rows cols), s = c sqrt(rows cols)
    for c in [8.9e-217, 3.0e-150, 2.0e150] {
        for (rows, cols) in [(7, 8), (16, 6), (40, 3)] {
            let a = DMatrix::from_element(rows, cols, c);
            let svd = Svd::new("a", (&a).into(), true).unwrap();
            let s0 = c * ((rows * cols) as f64).sqrt();
            assert!(
                (svd.singular_values()[0] / s0 - 1.0).abs() < 1e-13,
                "{c} {rows}x{cols}"
            );
            let want = DMatrix::from_element(cols, rows, 1.0 / (rows * cols) as f64);
            let scaled = svd.pinv(None).unwrap() * c; // norms of the raw pinv would overflow
            assert!(rel_err(&scaled, &want) < 1e-12, "{c} {rows}x{cols}");
        }
    }
}

#[test]
fn rank_deficient_input_is_treated_as_numpy_does() {
    let mut rng = Rng(9);
    for (rows, cols) in [(16, 6), (30, 20)] {
        // rank 3: the small singular values must be cut and cond must be huge or infinite
        let a = rng.matrix(rows, 3) * rng.matrix(3, cols);
        let svd = Svd::new("a", (&a).into(), true).unwrap();
        assert_eq!(svd.rank(None), 3);
        assert!(svd.cond() >= 1e15, "cond {}", svd.cond());
        let p = svd.pinv(None).unwrap();
        assert_penrose(&a, &p, 1e-10);
        assert!(p.norm() < 1e3, "small singular values were inverted");
    }
    let zero = DMatrix::<f64>::zeros(16, 6);
    assert_eq!(cond("a", (&zero).into()).unwrap(), f64::INFINITY);
    assert_eq!(pinv("a", (&zero).into(), None).unwrap().amax(), 0.0);
}

#[test]
fn rank_one_and_single_column_matrices() {
    let mut rng = Rng(31);
    for (rows, cols) in [(16, 6), (6, 16), (16, 1), (1, 16), (1, 1), (3, 2)] {
        let (u, v) = (rng.matrix(rows, 1), rng.matrix(cols, 1));
        let a = &u * v.transpose();
        let svd = Svd::new("a", (&a).into(), true).unwrap();
        let s0 = u.norm() * v.norm();
        assert!((svd.singular_values()[0] / s0 - 1.0).abs() < 1e-14);
        assert_eq!(svd.rank(None), 1);
        if rows.min(cols) > 1 {
            assert!(svd.cond() >= 1e15, "{rows}x{cols}: cond {}", svd.cond());
        } else {
            assert_eq!(svd.cond(), 1.0);
        }
        // pinv(u v^T) = v u^T / (|u|^2 |v|^2)
        let want = &v * u.transpose() / (s0 * s0);
        let got = svd.pinv(None).unwrap();
        assert!(rel_err(&got, &want) < 1e-14, "{rows}x{cols}");
    }
}

#[test]
fn columns_of_very_different_scale_keep_their_relative_accuracy() {
    // A = Q D with orthonormal Q: the singular values are d (to the rounding of Q) and
    // pinv(A) = D^-1 Q^T, whose rows differ in scale as d does. Pivoted QR + Jacobi on the rows of
    // R resolve even the smallest to high relative accuracy; equal d (cond 1) is the case where
    // every pair of columns has the same norm.
    let mut rng = Rng(37);
    for d in [[1e6, 1.0, 1e-6, 1e3, 1e-3, 1e-7], [1.0; 6]] {
        let q = rng.orthonormal(16, 6);
        let a = &q * DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&d));
        let want_pinv = DMatrix::from_fn(6, 16, |r, c| q[(c, r)] / d[r]);
        let mut sorted = d;
        sorted.sort_by(|x, y| y.total_cmp(x));
        for wide in [false, true] {
            let m = if wide { a.transpose() } else { a.clone() };
            let svd = Svd::new("a", (&m).into(), true).unwrap();
            for (got, want) in svd.singular_values().iter().zip(sorted) {
                assert!((got / want - 1.0).abs() < 1e-13, "{got} vs {want}");
            }
            let p = svd.pinv(None).unwrap();
            let p = if wide { p.transpose() } else { p };
            for r in 0..6 {
                let err = (p.row(r) - want_pinv.row(r)).norm() / want_pinv.row(r).norm();
                assert!(err < 1e-12, "d = {d:?}, wide {wide}: row {r} error {err:e}");
            }
        }
    }
}

#[test]
fn entries_far_below_rounding_of_the_matrix_are_noise_not_nan() {
    // found by hypothesis: squares of 1e-152 next to 512 underflow, and a Householder reflector
    // built from them overflowed (NaN pinv, or a Jacobi that never converged)
    let tiny = 1.37155424e-152;
    for n in [2, 3, 6] {
        let mut a = DMatrix::from_element(n, n, tiny);
        a[(0, 0)] = 512.0;
        let svd = Svd::new("a", (&a).into(), true).unwrap();
        assert_eq!(svd.singular_values()[0], 512.0);
        assert!(svd.cond() >= 1e15, "cond {}", svd.cond());
        let p = svd.pinv(None).unwrap();
        assert!(p.iter().all(|v| v.is_finite()));
        assert!((p[(0, 0)] - 1.0 / 512.0).abs() < 1e-18 && p.amax() == p[(0, 0)].abs());
        assert_penrose(&a, &p, 1e-12);
    }
}

#[test]
fn rtol_cuts_relative_to_the_largest_singular_value() {
    let mut rng = Rng(13);
    let a = rng.with_singular_values(16, 6, &[1.0, 0.5, 0.1, 1e-3, 1e-5, 1e-7]);
    let svd = Svd::new("a", (&a).into(), true).unwrap();
    for (rtol, kept) in [(0.0, 6), (1e-6, 5), (2e-3, 3), (0.99, 1)] {
        let p = svd.pinv(Some(rtol)).unwrap();
        let ap = &a * &p; // projector of rank `kept`
        assert!(
            (ap.trace() - kept as f64).abs() < 1e-6,
            "rtol {rtol}: trace {}",
            ap.trace()
        );
    }
    assert!(matches!(svd.pinv(Some(-1.0)), Err(CoreError::Value { .. })));
    assert!(matches!(
        svd.pinv(Some(f64::NAN)),
        Err(CoreError::Value { .. })
    ));
}

#[test]
fn bad_matrices_are_refused_naming_the_argument() {
    let empty = DMatrix::<f64>::zeros(0, 3);
    let err = cond("a", (&empty).into()).unwrap_err();
    assert!(
        matches!(&err, CoreError::Shape { what, .. } if what == "a"),
        "{err}"
    );
    let mut nan = DMatrix::<f64>::zeros(4, 4);
    nan[(1, 2)] = f64::NAN;
    assert_eq!(
        pinv("m", (&nan).into(), None).unwrap_err(),
        CoreError::non_finite("m")
    );
    let svd = Svd::new("a", (&DMatrix::<f64>::identity(3, 3)).into(), false).unwrap();
    assert!(svd.pinv(None).is_err(), "pinv needs the vectors");
}

#[test]
#[expect(clippy::approx_constant)] // published figures (-0.3180 is not 1/pi)
fn published_jacobians_are_ill_conditioned() {
    // paper.toml [jacobian] eq27_5dof; its comment quotes s ~ [463, 0.99, 0.26, 0.21, 0.0094]
    #[rustfmt::skip]
    let eq27 = DMatrix::from_row_slice(16, 5, &[
        -25.89, -10.79, 4.316, 6.47, -12.94, -226.9, -94.54, 37.82, 56.72, -113.45,
        0.2200, -0.092, 0.0367, 0.055, -0.11, -15.35, -6.399, 2.559, 3.84, -7.679,
        -11.44, -4.768, 1.907, 2.86, -5.722, -40.27, -16.78, 6.712, 10.06, -20.13,
        -181.5, -75.63, 30.25, 45.37, -90.76, 3.68, 1.534, -0.614, -0.092, 1.84,
        1.78, 0.744, -0.297, -0.044, 0.893, -0.7192, -0.299, -0.119, -0.179, -0.359,
        -123.44, -51.43, 20.57, 30.86, -61.72, -0.4359, -0.181, 0.072, -0.108, -0.217,
        -127.1, -52.96, 21.19, 31.78, -63.56, -0.3180, -0.132, 0.053, 0.079, -0.159,
        -73.99, -30.83, 12.33, 18.49, -36.99, -132.37, -55.15, 22.06, 33.09, -66.18,
    ]);
    let svd = Svd::new("eq27", (&eq27).into(), false).unwrap();
    assert!(svd.cond() > 1e4, "cond {}", svd.cond());
    let quoted = [463.0, 0.99, 0.26, 0.21, 0.0094];
    for (got, want) in svd.singular_values().iter().zip(quoted) {
        assert!((got / want - 1.0).abs() < 0.06, "{got} vs {want}");
    }
}

#[test]
fn jacobian_from_exact_motions_is_recovered() {
    let mut rng = Rng(17);
    let l_true = rng.matrix(16, 6);
    let dr = rng.matrix(6, 12);
    let ds = &l_true * &dr;
    let est = estimate_jacobian((&ds).into(), (&dr).into()).unwrap();
    assert!(rel_err(&est.matrix, &l_true) < 1e-12);
    assert_eq!(est.rank, 6);
    let svd = Svd::new("l", (&l_true).into(), false).unwrap();
    assert!((est.cond / svd.cond() - 1.0).abs() < 1e-10);
    assert_eq!(est.singular_values.len(), 6);
}

#[test]
fn jacobian_refuses_bad_motions() {
    let mut rng = Rng(19);
    let (ds, dr) = (rng.matrix(16, 4), rng.matrix(6, 4));
    let err = estimate_jacobian((&ds).into(), (&dr).into()).unwrap_err();
    assert!(
        matches!(&err, CoreError::Value { what, .. } if what == "dr"),
        "{err}"
    );
    let err =
        estimate_jacobian((&rng.matrix(16, 7)).into(), (&rng.matrix(3, 8)).into()).unwrap_err();
    assert!(
        matches!(&err, CoreError::Shape { what, .. } if what == "dr"),
        "{err}"
    );
    let mut bad = rng.matrix(16, 8);
    bad[(0, 0)] = f64::INFINITY;
    let err = estimate_jacobian((&bad).into(), (&rng.matrix(3, 8)).into()).unwrap_err();
    assert_eq!(err, CoreError::non_finite("ds"));
}

#[test]
fn broyden_update_meets_the_secant_condition() {
    let mut rng = Rng(23);
    let l = rng.matrix(16, 5);
    let dr: Vec<f64> = (0..5).map(|_| rng.next()).collect();
    let ds: Vec<f64> = (0..16).map(|_| rng.next()).collect();
    let dr_v = nalgebra::DVector::from_row_slice(&dr);
    let ds_v = nalgebra::DVector::from_row_slice(&ds);
    for alpha in [1.0, 0.5] {
        let updated = broyden_update((&l).into(), &ds, &dr, alpha).unwrap();
        let before = &ds_v - &l * &dr_v;
        let after = &ds_v - &updated * &dr_v;
        assert!((&after - &before * (1.0 - alpha)).norm() < 1e-13);
        // a direction orthogonal to dr is unaffected
        let mut ortho = nalgebra::DVector::from_fn(5, |_, _| rng.next());
        ortho -= &dr_v * (ortho.dot(&dr_v) / dr_v.dot(&dr_v));
        assert!((&updated * &ortho - &l * &ortho).norm() < 1e-13);
    }
    let zero = [0.0; 5];
    assert!(
        matches!(broyden_update((&l).into(), &ds, &zero, 1.0), Err(CoreError::Value { what, .. }) if what == "dr")
    );
    assert!(
        matches!(broyden_update((&l).into(), &ds[..15], &dr, 1.0), Err(CoreError::Shape { what, .. }) if what == "ds")
    );
    assert!(
        matches!(broyden_update((&l).into(), &ds, &dr[..4], 1.0), Err(CoreError::Shape { what, .. }) if what == "dr")
    );
    assert!(
        matches!(broyden_update((&l).into(), &ds, &dr, 2.0), Err(CoreError::Value { what, .. }) if what == "alpha")
    );
}
#[test]
fn matrices_that_defeat_nalgebras_svd_are_decomposed_correctly() {
    // nalgebra issue #1172: ones(5, 3) and this full-rank 3 x 3 give wrong singular values there
    let ones = DMatrix::from_element(5, 3, 1.0);
    let s = singular_values("a", (&ones).into()).unwrap();
    assert!((s[0] - 15f64.sqrt()).abs() < 1e-14 && s[1] < 1e-15, "{s:?}");
    let full = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 2.0, 2.0, -1.0, -1.0, 2.0, 1.0, -1.0]);
    let svd = Svd::new("a", (&full).into(), true).unwrap();
    let sum2: f64 = svd.singular_values().iter().map(|v| v * v).sum();
    assert!((sum2 - 21.0).abs() < 1e-12, "{sum2}");
    assert_penrose(&full, &svd.pinv(None).unwrap(), 1e-13);
    assert!(rel_err(&svd.pinv(None).unwrap(), &full.try_inverse().unwrap()) < 1e-14);
}
#[test]
fn row_major_views_work_everywhere() {
    // numpy's C order reaches the core as views with a row stride; results must equal those of
    // the same matrices held column-major
    let mut rng = Rng(29);
    fn view_of(data: &[f64], rows: usize, cols: usize) -> MatrixRef<'_> {
        MatrixRef::from_slice_with_strides_generic(data, Dyn(rows), Dyn(cols), Dyn(cols), Dyn(1))
    }
    let (ds, dr) = (rng.matrix(16, 10), rng.matrix(5, 10));
    let (ds_rm, dr_rm): (Vec<f64>, Vec<f64>) = (
        ds.transpose().iter().copied().collect(),
        dr.transpose().iter().copied().collect(),
    );
    let est = estimate_jacobian(view_of(&ds_rm, 16, 10), view_of(&dr_rm, 5, 10)).unwrap();
    let want = estimate_jacobian((&ds).into(), (&dr).into()).unwrap();
    assert!(rel_err(&est.matrix, &want.matrix) < 1e-14);
    let big = rng.matrix(30, 20);
    let big_rm: Vec<f64> = big.transpose().iter().copied().collect();
    let p = pinv("a", view_of(&big_rm, 30, 20), None).unwrap();
    assert!(rel_err(&p, &pinv("a", (&big).into(), None).unwrap()) < 1e-14);
    let l_rm: Vec<f64> = ds.transpose().iter().copied().collect();
    let dsv: Vec<f64> = (0..16).map(|_| rng.next()).collect();
    let drv: Vec<f64> = (0..10).map(|_| rng.next()).collect();
    let updated = broyden_update(view_of(&l_rm, 16, 10), &dsv, &drv, 1.0).unwrap();
    assert!(
        rel_err(
            &updated,
            &broyden_update((&ds).into(), &dsv, &drv, 1.0).unwrap()
        ) < 1e-14
    );
}

/// `a 2^n`, entry by entry.
fn scaled_by_power_of_two(a: &DMatrix<f64>, n: i32) -> DMatrix<f64> {
    a.map(|v| ldexp(v, n))
}

#[test]
fn the_whole_range_of_finite_doubles_scales_exactly() {
    // pinv(2^n A) = 2^-n pinv(A) and s(2^n A) = 2^n s(A), bit for bit (the decomposition works on
    // A scaled to a largest entry in [1, 2)), for the smallest to the largest exponent whose
    // result is representable. 2.225e-308 once gave an infinite pinv (its reflector overflowed).
    let mut rng = Rng(41);
    for (rows, cols) in [(1, 1), (3, 3), (16, 6), (6, 16), (20, 17)] {
        let a = rng.matrix(rows, cols).map(|v| v + v.signum()); // entries in [1, 2) in magnitude
        let p = pinv("a", (&a).into(), None).unwrap();
        let s = singular_values("a", (&a).into()).unwrap();
        for n in [-1021, -1000, -600, -1, 0, 1, 300, 1000, 1022] {
            let an = scaled_by_power_of_two(&a, n);
            let pn = pinv("a", (&an).into(), None).unwrap();
            assert_eq!(pn, scaled_by_power_of_two(&p, -n), "{rows}x{cols} at 2^{n}");
            let sn = singular_values("a", (&an).into()).unwrap();
            let want: Vec<f64> = s.iter().map(|&v| ldexp(v, n)).collect();
            assert_eq!(sn, want, "{rows}x{cols} at 2^{n}");
            assert_eq!(
                cond("a", (&an).into()).unwrap(),
                cond("a", (&a).into()).unwrap()
            );
        }
    }
}

#[test]
fn tiny_values_invert_as_numpy_does() {
    // numpy: pinv([[2.225e-308]]) = 4.49e307, pinv(1e-308 I) = 1e308 I
    let p = pinv("a", (&DMatrix::from_element(1, 1, 2.225e-308)).into(), None).unwrap();
    assert!(
        (p[(0, 0)] * 2.225e-308 - 1.0).abs() < 1e-15,
        "{}",
        p[(0, 0)]
    );
    for n in [3, 20] {
        let a = DMatrix::<f64>::identity(n, n) * 1e-308;
        let p = pinv("a", (&a).into(), None).unwrap();
        // (compared entry by entry: the norm of 1e308 I overflows)
        let want = DMatrix::<f64>::identity(n, n);
        assert!(rel_err(&(p * 1e-308), &want) < 1e-15, "{n}");
    }
    // a subnormal decomposes exactly too
    let s = singular_values("a", (&DMatrix::from_element(2, 2, 5e-324)).into()).unwrap();
    assert_eq!(s, vec![1e-323, 0.0]);
}

#[test]
fn a_pseudo_inverse_beyond_the_double_range_is_refused() {
    // 1 / 1e-310 > f64::MAX: an error naming the cause, never an infinite "success"
    for n in [1, 3, 20] {
        let a = DMatrix::<f64>::identity(n, n) * 1e-310;
        match pinv("a", (&a).into(), None) {
            Err(CoreError::Value { what, reason }) => {
                assert_eq!(what, "pinv");
                assert!(reason.contains("double range"), "{reason}");
            }
            other => panic!("{n}: {other:?}"),
        }
    }
}

#[test]
fn graded_diagonals_keep_every_representable_singular_value() {
    // s(diag(1e300, 1e-300, 1)) was [1e300, 0, 0]: the square of 1 scaled by 2^-997 underflowed.
    // 1e-300 is 1e-600 of the largest value, below any double: it is 0, as in numpy.
    let a = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&[1e300, 1e-300, 1.0]));
    assert_eq!(
        singular_values("a", (&a).into()).unwrap(),
        vec![1e300, 1.0, 0.0]
    );
    let a = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&[1e300, 1e-5, 1.0]));
    let s = singular_values("a", (&a).into()).unwrap();
    assert_eq!(s, vec![1e300, 1.0, 1e-5]);
    assert_eq!(cond("a", (&a).into()).unwrap(), 1e300 / 1e-5);
    // kept with rtol = 0, their inverses are exact even 1e305 apart
    let p = pinv("a", (&a).into(), Some(0.0)).unwrap();
    for (got, want) in p.diagonal().iter().zip([1e-300, 1e5, 1.0]) {
        assert!((got / want - 1.0).abs() < 1e-15, "{got} != {want}");
    }
    assert_eq!(p.iter().filter(|v| **v != 0.0).count(), 3);
}
