//! Allocation-free SVD of matrices up to 16 x 6 (the servo's Jacobians), on the stack.
//!
//! A wide matrix is decomposed through its transpose, so the factored form is always tall
//! (`p` rows >= `k` columns). The decomposition is one-sided Jacobi (Hestenes; convergence test of
//! Demmel and Veselic): orthogonalise the columns by plane rotations until every pair is
//! orthogonal to rounding. It is accurate to high relative precision and robust on rank-deficient
//! input. (nalgebra 0.35's `SVD` is not used: with singular vectors requested it returns wrong
//! singular values for some inputs, e.g. any 5 x 3 matrix of ones; nalgebra issue #1172.)

use nalgebra::SMatrix;

use super::MatrixRef;
use crate::error::{CoreError, CoreResult};

/// Rows of the padded tall form.
pub const MAX_ROWS: usize = 16;
/// Columns of the padded tall form.
pub const MAX_COLS: usize = 6;

/// Sweep budget: Jacobi converges quadratically, 16 x 6 matrices take 5 to 10 sweeps; the bound
/// only keeps a pathological input from stalling the control loop.
const MAX_SWEEPS: usize = 60;

/// SVD of a matrix with `max(rows, cols) <= 16` and `min(rows, cols) <= 6`, held on the stack.
#[derive(Clone, Copy, Debug)]
pub struct Svd16 {
    rows: usize,
    cols: usize,
    /// The factors are of the transpose (the matrix was wide).
    transposed: bool,
    /// Singular values, descending; the first `min(rows, cols)` are used.
    s: [f64; MAX_COLS],
    /// Left factor of the tall form (`p x k`, zero-padded), when vectors were computed.
    u: Option<SMatrix<f64, MAX_ROWS, MAX_COLS>>,
    /// Right factor of the tall form (`k x k`), when vectors were computed.
    v: Option<SMatrix<f64, MAX_COLS, MAX_COLS>>,
}

impl Svd16 {
    /// Whether a `rows x cols` matrix takes this fixed-size path.
    pub fn fits(rows: usize, cols: usize) -> bool {
        rows.max(cols) <= MAX_ROWS && rows.min(cols) <= MAX_COLS && rows.min(cols) > 0
    }

    /// Decomposes `a` (finite, shape checked by [`Svd16::fits`]); `vectors` also computes the
    /// singular vectors needed by [`Svd16::pinv_into`].
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        if !Self::fits(rows, cols) {
            return Err(CoreError::shape(
                what,
                format!("a non-empty matrix of at most {MAX_ROWS} x {MAX_COLS} (or its transpose)"),
                format!("{rows} x {cols}"),
            ));
        }
        let transposed = cols > rows;
        let entry = |i: usize, j: usize| if transposed { a[(j, i)] } else { a[(i, j)] };
        let mut out = Svd16 {
            rows,
            cols,
            transposed,
            s: [0.0; MAX_COLS],
            u: None,
            v: None,
        };
        let converged = jacobi(&entry, vectors, &mut out);
        if converged {
            Ok(out)
        } else {
            Err(CoreError::NotConverged(format!(
                "SVD of {what} ({rows} x {cols}) within {MAX_SWEEPS} sweeps"
            )))
        }
    }

    /// The `min(rows, cols)` singular values, descending.
    pub fn singular_values(&self) -> &[f64] {
        &self.s[..self.rows.min(self.cols)]
    }

    pub fn has_vectors(&self) -> bool {
        self.u.is_some()
    }

    /// Writes the pseudo-inverse (`cols x rows`, row-major) into `out`, keeping the singular values
    /// strictly above `cutoff` (absolute). Needs the vectors; `out.len()` must be `rows * cols`.
    pub(super) fn pinv_into(&self, cutoff: f64, out: &mut [f64]) {
        let (u, v) = match (&self.u, &self.v) {
            (Some(u), Some(v)) => (u, v),
            _ => unreachable!("Svd::pinv_into checks has_vectors first"),
        };
        let (p, k) = (self.rows.max(self.cols), self.rows.min(self.cols));
        // pinv(T) = V S^+ U^T is k x p; for a wide matrix pinv(A) = pinv(T)^T is p x k.
        let mut inv_s = [0.0; MAX_COLS];
        for (inv, &s) in inv_s.iter_mut().zip(&self.s[..k]) {
            *inv = if s > cutoff { 1.0 / s } else { 0.0 };
        }
        for r in 0..k {
            for c in 0..p {
                let mut sum = 0.0;
                for l in 0..k {
                    sum += v[(r, l)] * inv_s[l] * u[(c, l)];
                }
                if self.transposed {
                    out[c * k + r] = sum;
                } else {
                    out[r * p + c] = sum;
                }
            }
        }
    }
}

/// One-sided Jacobi on the tall form (`p x k`); false if it did not converge in the budget.
fn jacobi(entry: &impl Fn(usize, usize) -> f64, vectors: bool, out: &mut Svd16) -> bool {
    let (p, k) = (out.rows.max(out.cols), out.rows.min(out.cols));
    // Columns of the working matrix, scaled to a largest entry of 1 so no square over- or
    // underflows for any representable input.
    let mut w = [[0.0_f64; MAX_ROWS]; MAX_COLS];
    let mut amax = 0.0_f64;
    for (j, col) in w.iter_mut().enumerate().take(k) {
        for (i, x) in col.iter_mut().enumerate().take(p) {
            *x = entry(i, j);
            amax = amax.max(x.abs());
        }
    }
    if amax > 0.0 {
        w.iter_mut().flatten().for_each(|x| *x /= amax);
    }
    // Householder QR first (A = Q R): Jacobi then works on the k x k factor R, whose columns are
    // k long instead of p, and U = Q U_R.
    let mut reflectors = [[0.0_f64; MAX_ROWS]; MAX_COLS];
    if p > k {
        householder_qr(&mut w, &mut reflectors, p, k);
    }
    let rows = k.min(p); // length of the columns Jacobi works on
    let mut v = [[0.0_f64; MAX_COLS]; MAX_COLS];
    for (j, col) in v.iter_mut().enumerate().take(k) {
        col[j] = 1.0;
    }
    let tolerance = rows as f64 * f64::EPSILON;
    // A column whose norm is below rounding of the whole matrix is noise: rotating it against a
    // large column only re-creates the same noise and never converges (LAPACK's dgesvj treats
    // such columns as zero too). Its singular value is then known to eps * |A|_F, as numpy's is,
    // and it lies below pinv's default cutoff (1e-15 s_max >= eps |A|_F for k <= 6).
    let frobenius2: f64 = w.iter().flatten().map(|x| x * x).sum();
    let negligible = f64::EPSILON * f64::EPSILON * frobenius2;
    let mut converged = false;
    for _ in 0..MAX_SWEEPS {
        let mut rotated = false;
        for i in 0..k {
            for j in i + 1..k {
                let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
                for (x, y) in w[i][..rows].iter().zip(&w[j][..rows]) {
                    alpha += x * x;
                    beta += y * y;
                    gamma += x * y;
                }
                // Orthogonal to rounding (also when a column is zero). The tolerance grows with
                // the column length, as in LAPACK's dgesvj: the rounding of a dot product does.
                // (alpha * beta cannot underflow: both exceed eps^2 |A|_F^2 with |A| scaled to 1)
                if alpha.min(beta) <= negligible || gamma.abs() <= tolerance * (alpha * beta).sqrt()
                {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                // tan of the rotation angle, the smaller root; sqrt rather than hypot, which is
                // several times slower and would dominate the 16 x 6 decomposition
                let t = if zeta.abs() < 1e100 {
                    zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt())
                } else {
                    0.5 / zeta
                };
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                rotate(&mut w, i, j, c, s, rows);
                if vectors {
                    rotate(&mut v, i, j, c, s, k);
                }
            }
        }
        if !rotated {
            converged = true;
            break;
        }
    }
    if !converged {
        return false;
    }
    // Singular values are the column norms; sort descending, carrying the vectors along.
    let mut norms = [0.0_f64; MAX_COLS];
    for (norm, col) in norms.iter_mut().zip(&w).take(k) {
        *norm = col[..rows].iter().map(|x| x * x).sum::<f64>().sqrt();
    }
    let mut order = [0, 1, 2, 3, 4, 5];
    order[..k].sort_by(|&a, &b| norms[b].total_cmp(&norms[a]));
    let mut u_out = SMatrix::<f64, MAX_ROWS, MAX_COLS>::zeros();
    let mut v_out = SMatrix::<f64, MAX_COLS, MAX_COLS>::zeros();
    for (l, &src) in order[..k].iter().enumerate() {
        out.s[l] = norms[src] * amax;
        if vectors {
            let inv = if norms[src] > 0.0 {
                1.0 / norms[src]
            } else {
                0.0
            };
            let mut u_col = [0.0_f64; MAX_ROWS];
            for (u, x) in u_col.iter_mut().zip(&w[src][..rows]) {
                *u = x * inv;
            }
            if p > k {
                apply_q(&reflectors, &mut u_col, p, k);
            }
            for (r, u) in u_col.iter().enumerate().take(p) {
                u_out[(r, l)] = *u;
            }
            for r in 0..k {
                v_out[(r, l)] = v[src][r];
            }
        }
    }
    if vectors {
        out.u = Some(u_out);
        out.v = Some(v_out);
    }
    true
}

/// In-place Householder QR of the `p x k` columns `w`: leaves R in the top `k x k` and stores
/// the unit reflector of step `j` in `reflectors[j][j..p]` (zero when the column was zero).
fn householder_qr(
    w: &mut [[f64; MAX_ROWS]; MAX_COLS],
    reflectors: &mut [[f64; MAX_ROWS]; MAX_COLS],
    p: usize,
    k: usize,
) {
    for j in 0..k {
        let norm = w[j][j..p].iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 {
            continue;
        }
        let alpha = if w[j][j] > 0.0 { -norm } else { norm };
        let v = &mut reflectors[j];
        v[j..p].copy_from_slice(&w[j][j..p]);
        v[j] -= alpha;
        let v_norm = v[j..p].iter().map(|x| x * x).sum::<f64>().sqrt();
        v[j..p].iter_mut().for_each(|x| *x /= v_norm);
        let v = &reflectors[j];
        w[j][j] = alpha;
        w[j][j + 1..p].fill(0.0);
        for col in w.iter_mut().take(k).skip(j + 1) {
            let d: f64 = v[j..p].iter().zip(&col[j..p]).map(|(a, b)| a * b).sum();
            col[j..p]
                .iter_mut()
                .zip(&v[j..p])
                .for_each(|(x, vi)| *x -= 2.0 * d * vi);
        }
    }
}

/// `x <- Q x` for the Q of [`householder_qr`] (reflectors applied last to first).
fn apply_q(reflectors: &[[f64; MAX_ROWS]; MAX_COLS], x: &mut [f64; MAX_ROWS], p: usize, k: usize) {
    for j in (0..k).rev() {
        let v = &reflectors[j];
        let d: f64 = v[j..p].iter().zip(&x[j..p]).map(|(a, b)| a * b).sum();
        x[j..p]
            .iter_mut()
            .zip(&v[j..p])
            .for_each(|(xi, vi)| *xi -= 2.0 * d * vi);
    }
}

/// Applies the plane rotation `(c, s)` to columns `i` and `j` (first `len` entries).
fn rotate<const N: usize>(
    cols: &mut [[f64; N]; MAX_COLS],
    i: usize,
    j: usize,
    c: f64,
    s: f64,
    len: usize,
) {
    let (left, right) = cols.split_at_mut(j); // i < j
    for (x, y) in left[i][..len].iter_mut().zip(&mut right[0][..len]) {
        (*x, *y) = (c * *x - s * *y, s * *x + c * *y);
    }
}
