//! Planar homographies for PBVC: estimation from point pairs (Hartley-normalised DLT, then
//! Levenberg-Marquardt on the reprojection error in `dst`, the maximum-likelihood estimate for
//! Gaussian noise in `dst`), and mapping of points through `H` and its inverse.

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};

use super::general::GeneralSvd;
use super::{MatrixRef, Svd, check_matrix};
use crate::error::{CoreError, CoreResult};

/// A fitted homography `dst ~ H src`.
#[derive(Clone, Debug, PartialEq)]
pub struct Homography {
    /// `H`, scaled so that `h33 = 1`.
    pub matrix: Matrix3<f64>,
    /// Root-mean-square reprojection distance in `dst` units (px).
    pub rms_px: f64,
    /// Largest reprojection distance in `dst` units (px).
    pub max_px: f64,
    /// Levenberg-Marquardt iterations (accepted and rejected steps).
    pub iterations: usize,
}

/// `H` counts as singular below this ratio of its singular values.
const SINGULAR_RTOL: f64 = 1e-12;
/// A DLT whose second-smallest singular value is below this fraction of the largest has a
/// solution space of more than one dimension: the points do not determine `H`.
const DLT_DEGENERATE_RTOL: f64 = 1e-9;
/// A normalised DLT solution worse conditioned than this maps the plane onto a line or point.
const DLT_MAX_COND: f64 = 1e10;
const LM_MAX_ITERATIONS: usize = 100;

type Vector8 = SVector<f64, 8>;
type Matrix8 = SMatrix<f64, 8, 8>;

/// A 3 x 3 finite, non-singular matrix from `a`.
pub fn homography_matrix(what: &str, a: MatrixRef<'_>) -> CoreResult<Matrix3<f64>> {
    check_matrix(what, a)?;
    if a.shape() != (3, 3) {
        return Err(CoreError::shape(
            what,
            "a 3 x 3 matrix",
            format!("{} x {}", a.nrows(), a.ncols()),
        ));
    }
    let h = Matrix3::from_fn(|i, j| a[(i, j)]);
    let cond = Svd::new(what, a, false)?.cond();
    if cond.is_finite() && cond < 1.0 / SINGULAR_RTOL {
        Ok(h)
    } else {
        Err(CoreError::value(
            what,
            format!("the homography is singular (condition number {cond:e})"),
        ))
    }
}

/// The number of points in an `n x 2` point set, refusing an empty one or a non-finite point
/// (named with its index and value, so that a refused set can be traced to where it came from).
fn check_points(what: &str, points: MatrixRef<'_>) -> CoreResult<usize> {
    let (rows, cols) = points.shape();
    if rows == 0 || cols != 2 {
        return Err(CoreError::shape(
            what,
            "a non-empty n x 2 array of (x, y) points",
            format!("{rows} x {cols}"),
        ));
    }
    let not_finite = |i: usize| !(points[(i, 0)].is_finite() && points[(i, 1)].is_finite());
    if let Some(i) = (0..rows).find(|&i| not_finite(i)) {
        return Err(CoreError::value(
            what,
            format!(
                "contains NaN or infinity: point {i} of {rows} is ({}, {})",
                points[(i, 0)],
                points[(i, 1)]
            ),
        ));
    }
    Ok(rows)
}

/// Maps `(x, y)` through `h`; `None` when the point goes to infinity (w is zero up to rounding).
fn project(h: &Matrix3<f64>, x: f64, y: f64) -> Option<[f64; 2]> {
    let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
    let w_scale = (h[(2, 0)] * x).abs() + (h[(2, 1)] * y).abs() + h[(2, 2)].abs();
    if w.abs() <= 64.0 * f64::EPSILON * w_scale {
        return None;
    }
    let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
    let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
    (u.is_finite() && v.is_finite()).then_some([u, v])
}

/// Maps the `n x 2` `points` through `h` (checked by [`homography_matrix`]) into `out`
/// (`n x 2`, row-major). A point sent to infinity is refused.
pub fn apply_into(h: &Matrix3<f64>, points: MatrixRef<'_>, out: &mut [f64]) -> CoreResult<()> {
    let n = check_points("points", points)?;
    if out.len() != 2 * n {
        return Err(CoreError::shape(
            "out",
            format!("{} values", 2 * n),
            format!("{}", out.len()),
        ));
    }
    for i in 0..n {
        let (x, y) = (points[(i, 0)], points[(i, 1)]);
        let mapped = project(h, x, y).ok_or_else(|| {
            CoreError::value("points", format!("point {i} ({x}, {y}) maps to infinity"))
        })?;
        out[2 * i..2 * i + 2].copy_from_slice(&mapped);
    }
    Ok(())
}

/// `H^-1` of a matrix checked by [`homography_matrix`].
pub fn inverse(h: &Matrix3<f64>) -> CoreResult<Matrix3<f64>> {
    h.try_inverse()
        .ok_or_else(|| CoreError::value("h", "the homography is singular"))
}

/// Hartley's normalising transform: centroid to the origin, mean distance from it sqrt(2).
fn normalisation(what: &str, points: MatrixRef<'_>) -> CoreResult<Matrix3<f64>> {
    let n = points.nrows() as f64;
    let cx = points.column(0).sum() / n;
    let cy = points.column(1).sum() / n;
    let mean_distance = points
        .row_iter()
        .map(|p| (p[0] - cx).hypot(p[1] - cy))
        .sum::<f64>()
        / n;
    if mean_distance.is_normal() {
        let s = std::f64::consts::SQRT_2 / mean_distance;
        Ok(Matrix3::new(
            s,
            0.0,
            -s * cx,
            0.0,
            s,
            -s * cy,
            0.0,
            0.0,
            1.0,
        ))
    } else {
        Err(CoreError::value(
            what,
            "degenerate configuration: all points coincide",
        ))
    }
}

/// Refuses (nearly) collinear points: the scatter of normalised points must be two-dimensional.
fn check_not_collinear(what: &str, normalised: &[[f64; 2]]) -> CoreResult<()> {
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for [x, y] in normalised {
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    // Eigenvalues of the 2 x 2 scatter matrix: the smaller one measures the spread off the line.
    let half_trace = 0.5 * (sxx + syy);
    let root = (0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy).sqrt();
    let (large, small) = (half_trace + root, half_trace - root);
    if small > 1e-18 * large {
        Ok(())
    } else {
        Err(CoreError::value(
            what,
            "degenerate configuration: the points are collinear",
        ))
    }
}

fn normalise_all(t: &Matrix3<f64>, points: MatrixRef<'_>) -> Vec<[f64; 2]> {
    points
        .row_iter()
        .map(|p| {
            let q = t * Vector3::new(p[0], p[1], 1.0);
            [q[0], q[1]]
        })
        .collect()
}

/// Direct linear transform on normalised points: the null vector of the 2n x 9 system.
fn dlt(src: &[[f64; 2]], dst: &[[f64; 2]]) -> CoreResult<Matrix3<f64>> {
    // With exactly 4 points the system is 8 x 9 and a thin SVD would omit the null vector: pad
    // with zero rows to 9. (faer's SVD: nalgebra's returns wrong values for some inputs when
    // vectors are requested, nalgebra issue #1172.)
    let rows = (2 * src.len()).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for (i, (&[x, y], &[u, v])) in src.iter().zip(dst).enumerate() {
        let r = 2 * i;
        a.row_mut(r)
            .copy_from_slice(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        a.row_mut(r + 1)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u]);
    }
    let svd = GeneralSvd::new("the DLT system", (&a).into(), true)?;
    let s = svd.singular_values();
    if s[7] <= DLT_DEGENERATE_RTOL * s[0] {
        return Err(CoreError::value(
            "src",
            "degenerate configuration: the point pairs do not determine a homography \
             (three or more points collinear?)",
        ));
    }
    let null = svd
        .right_singular_vector(8)
        .expect("vectors were requested");
    Ok(Matrix3::from_row_slice(&null))
}

/// Sum of squared reprojection distances of `h` (with `h33 = 1`) on normalised points, or None
/// if a point goes to infinity.
fn cost(h: &Vector8, src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<f64> {
    let hm = matrix_of(h);
    let mut total = 0.0;
    for (&[x, y], &[u, v]) in src.iter().zip(dst) {
        let [pu, pv] = project(&hm, x, y)?;
        total += (u - pu).powi(2) + (v - pv).powi(2);
    }
    Some(total)
}

fn matrix_of(h: &Vector8) -> Matrix3<f64> {
    Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0)
}

/// Levenberg-Marquardt over the 8 free entries (`h33 = 1`) on normalised points. Returns the
/// refined parameters and the number of iterations.
fn refine(start: Vector8, src: &[[f64; 2]], dst: &[[f64; 2]]) -> (Vector8, usize) {
    let mut h = start;
    let Some(mut current) = cost(&h, src, dst) else {
        return (h, 0);
    };
    let mut lambda = 1e-3;
    let mut iterations = 0;
    while iterations < LM_MAX_ITERATIONS && current > 0.0 {
        iterations += 1;
        let mut jtj = Matrix8::zeros();
        let mut jtr = Vector8::zeros();
        for (&[x, y], &[u, v]) in src.iter().zip(dst) {
            let w = h[6] * x + h[7] * y + 1.0;
            let pu = (h[0] * x + h[1] * y + h[2]) / w;
            let pv = (h[3] * x + h[4] * y + h[5]) / w;
            let (xw, yw, iw) = (x / w, y / w, 1.0 / w);
            let du = Vector8::from([xw, yw, iw, 0.0, 0.0, 0.0, -pu * xw, -pu * yw]);
            let dv = Vector8::from([0.0, 0.0, 0.0, xw, yw, iw, -pv * xw, -pv * yw]);
            jtj += du * du.transpose() + dv * dv.transpose();
            jtr += du * (u - pu) + dv * (v - pv);
        }
        let mut damped = jtj;
        for i in 0..8 {
            damped[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let step = damped.cholesky().map(|c| c.solve(&jtr));
        let trial = step.map(|d| h + d);
        match trial.and_then(|t| cost(&t, src, dst).map(|c| (t, c))) {
            Some((t, c)) if c < current => {
                let converged =
                    (h - t).norm() <= 1e-14 * (1.0 + h.norm()) || current - c <= 1e-15 * current;
                h = t;
                current = c;
                lambda = (lambda * 0.1).max(1e-15);
                if converged {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e16 {
                    break; // no descent left: at the minimum to rounding
                }
            }
        }
    }
    (h, iterations)
}

/// Fits `dst ~ H src` to `n >= 4` point pairs (`n x 2` each).
pub fn estimate_homography(src: MatrixRef<'_>, dst: MatrixRef<'_>) -> CoreResult<Homography> {
    let n = check_points("src", src)?;
    if check_points("dst", dst)? != n {
        return Err(CoreError::shape(
            "dst",
            format!("{n} x 2 (as many points as src)"),
            format!("{} x 2", dst.nrows()),
        ));
    }
    if n < 4 {
        return Err(CoreError::value(
            "src",
            format!("a homography needs at least 4 point pairs, got {n}"),
        ));
    }
    let t_src = normalisation("src", src)?;
    let t_dst = normalisation("dst", dst)?;
    let src_n = normalise_all(&t_src, src);
    let dst_n = normalise_all(&t_dst, dst);
    check_not_collinear("src", &src_n)?;
    check_not_collinear("dst", &dst_n)?;

    let h_dlt = dlt(&src_n, &dst_n)?;
    let dlt_cond = Svd::new("H", (&h_dlt).into(), false)?.cond();
    if dlt_cond >= DLT_MAX_COND {
        return Err(CoreError::value(
            "src",
            "degenerate configuration: no non-singular homography maps src onto dst \
             (three points collinear in one set but not in the other?)",
        ));
    }
    // With the centroid at the origin, h33 is the mean of the points' w: all w must share its
    // sign, or the horizon line of H would cross the point set.
    let h33 = h_dlt[(2, 2)];
    let same_side = src_n
        .iter()
        .all(|&[x, y]| (h_dlt[(2, 0)] * x + h_dlt[(2, 1)] * y + h33) * h33 > 0.0);
    if !same_side {
        return Err(CoreError::value(
            "src",
            "degenerate configuration: the fitted homography sends part of the points to the \
             other side of infinity",
        ));
    }
    let scaled = h_dlt / h33;
    let start = Vector8::from_iterator(scaled.transpose().iter().copied().take(8));
    let (refined, iterations) = refine(start, &src_n, &dst_n);

    let t_dst_inv = inverse(&t_dst)?;
    let h = t_dst_inv * matrix_of(&refined) * t_src;
    let h33 = h[(2, 2)];
    if h33.abs() <= SINGULAR_RTOL * h.norm() {
        return Err(CoreError::value(
            "src",
            "the homography sends the src origin to infinity: h33 = 0 cannot be scaled to 1",
        ));
    }
    let matrix = h / h33;
    let (mut sum2, mut max) = (0.0_f64, 0.0_f64);
    for i in 0..n {
        let [u, v] = project(&matrix, src[(i, 0)], src[(i, 1)])
            .ok_or_else(|| CoreError::value("src", format!("point {i} maps to infinity")))?;
        let d = (dst[(i, 0)] - u).hypot(dst[(i, 1)] - v);
        sum2 += d * d;
        max = max.max(d);
    }
    Ok(Homography {
        matrix,
        rms_px: (sum2 / n as f64).sqrt(),
        max_px: max,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's H1 (paper.toml [optics.homography]).
    fn h1() -> Matrix3<f64> {
        Matrix3::new(
            322.014, 8.225, 597.515, 8.604, -322.408, 1617.161, 0.0006, 0.0008, 1.0,
        )
    }

    fn grid(n: usize) -> DMatrix<f64> {
        DMatrix::from_fn(n * n, 2, |r, c| {
            let (i, j) = (r / n, r % n);
            if c == 0 {
                0.5 * j as f64 - 1.0
            } else {
                0.4 * i as f64 - 0.5
            }
        })
    }

    fn mapped(h: &Matrix3<f64>, points: &DMatrix<f64>) -> DMatrix<f64> {
        let mut out = vec![0.0; points.len()];
        apply_into(h, points.into(), &mut out).unwrap();
        DMatrix::from_row_slice(points.nrows(), 2, &out)
    }

    #[test]
    fn exact_points_give_the_homography_back() {
        for n in [2, 3, 6] {
            let src = grid(n);
            let dst = mapped(&h1(), &src);
            let fit = estimate_homography((&src).into(), (&dst).into()).unwrap();
            assert!(
                (fit.matrix - h1()).norm() < 1e-9 * h1().norm(),
                "{n}: {}",
                fit.matrix
            );
            assert!(fit.max_px < 1e-9);
            assert_eq!(fit.matrix[(2, 2)], 1.0);
        }
    }

    #[test]
    fn lm_lowers_the_reprojection_error_of_the_dlt() {
        let src = grid(5);
        let mut dst = mapped(&h1(), &src);
        // a deterministic perturbation of a few tenths of a pixel
        for (i, v) in dst.iter_mut().enumerate() {
            *v += 0.3 * ((i * 7919 % 13) as f64 / 13.0 - 0.5);
        }
        let fit = estimate_homography((&src).into(), (&dst).into()).unwrap();
        assert!(fit.iterations >= 1);
        // the DLT estimate alone, mapped back to pixels
        let (t_src, t_dst) = (
            normalisation("src", (&src).into()).unwrap(),
            normalisation("dst", (&dst).into()).unwrap(),
        );
        let s = normalise_all(&t_src, (&src).into());
        let d = normalise_all(&t_dst, (&dst).into());
        let dlt_h = t_dst.try_inverse().unwrap() * dlt(&s, &d).unwrap() * t_src;
        let dlt_rms = ((mapped(&dlt_h, &src) - &dst).norm_squared() / 25.0).sqrt();
        assert!(fit.rms_px <= dlt_rms, "{} > {}", fit.rms_px, dlt_rms);
        assert!(fit.rms_px < 0.2);
    }

    #[test]
    fn inverse_round_trips() {
        let src = grid(4);
        let back = mapped(&inverse(&h1()).unwrap(), &mapped(&h1(), &src));
        assert!((back - src).amax() < 1e-12);
    }

    #[test]
    fn degenerate_input_is_refused() {
        let line = DMatrix::from_fn(6, 2, |r, c| if c == 0 { r as f64 } else { 2.0 * r as f64 });
        let other = grid(3).rows(0, 6).into_owned();
        let err = estimate_homography((&line).into(), (&other).into()).unwrap_err();
        assert!(err.to_string().contains("collinear"), "{err}");
        let three = DMatrix::from_row_slice(4, 2, &[0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0]);
        let err = estimate_homography((&three).into(), (&three).into()).unwrap_err();
        assert!(err.to_string().contains("degenerate"), "{err}");
        let few = grid(2).rows(0, 3).into_owned();
        assert!(estimate_homography((&few).into(), (&few).into()).is_err());
        let singular =
            DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0]);
        assert!(homography_matrix("h", (&singular).into()).is_err());
        let horizon = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0);
        let on_it = DMatrix::from_row_slice(1, 2, &[1.0, 5.0]);
        let mut out = [0.0; 2];
        let err = apply_into(&horizon, (&on_it).into(), &mut out).unwrap_err();
        assert!(err.to_string().contains("infinity"), "{err}");
    }
}
