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
    let mut v = [[0.0_f64; MAX_COLS]; MAX_COLS];
    for (j, col) in v.iter_mut().enumerate().take(k) {
        col[j] = 1.0;
    }
    let tolerance = p as f64 * f64::EPSILON;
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
                for r in 0..p {
                    alpha += w[i][r] * w[i][r];
                    beta += w[j][r] * w[j][r];
                    gamma += w[i][r] * w[j][r];
                }
                // Orthogonal to rounding (also when a column is zero). The tolerance grows with
                // the column length, as in LAPACK's dgesvj: the rounding of a dot product does.
                if alpha.min(beta) <= negligible
                    || gamma.abs() <= tolerance * alpha.sqrt() * beta.sqrt()
                {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + zeta.hypot(1.0));
                let c = 1.0 / t.hypot(1.0);
                let s = c * t;
                rotate(&mut w, i, j, c, s, p);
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
        *norm = col[..p].iter().map(|x| x * x).sum::<f64>().sqrt();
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
            for r in 0..p {
                u_out[(r, l)] = w[src][r] * inv;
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

/// Applies the plane rotation `(c, s)` to columns `i` and `j` (first `len` entries).
fn rotate<const N: usize>(
    cols: &mut [[f64; N]; MAX_COLS],
    i: usize,
    j: usize,
    c: f64,
    s: f64,
    len: usize,
) {
    for r in 0..len {
        let (x, y) = (cols[i][r], cols[j][r]);
        cols[i][r] = c * x - s * y;
        cols[j][r] = s * x + c * y;
    }
}
