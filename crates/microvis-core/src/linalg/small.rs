//! Allocation-free SVD of matrices up to 16 x 6 (the servo's Jacobians), on the stack.
//!
//! A wide matrix is decomposed through its transpose, so the factored form is always tall
//! (`p` rows >= `k` columns). It is padded with zero rows to 16: zero rows change neither the
//! singular values nor `V`, and the Householder reflections of the bidiagonalisation leave them
//! untouched, so the padded rows of `U` are exactly zero and `pinv` keeps its structure.

use nalgebra::{SMatrix, SVD};

use super::MatrixRef;
use crate::error::{CoreError, CoreResult};

/// Rows of the padded tall form.
pub const MAX_ROWS: usize = 16;
/// Columns of the padded tall form.
pub const MAX_COLS: usize = 6;

/// Iteration budget of the implicit-shift QR sweeps: 16 x 6 matrices converge in a few dozen;
/// the bound only keeps a pathological input from stalling the control loop.
const MAX_SWEEPS: usize = 600;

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
        let k = rows.min(cols);
        let entry = |i: usize, j: usize| if transposed { a[(j, i)] } else { a[(i, j)] };
        let mut out = Svd16 {
            rows,
            cols,
            transposed,
            s: [0.0; MAX_COLS],
            u: None,
            v: None,
        };
        let converged = match k {
            1 => decompose_tall_1(entry, vectors, &mut out),
            2 => decompose_tall_2(entry, vectors, &mut out),
            3 => decompose_tall_3(entry, vectors, &mut out),
            4 => decompose_tall_4(entry, vectors, &mut out),
            5 => decompose_tall_5(entry, vectors, &mut out),
            _ => decompose_tall_6(entry, vectors, &mut out),
        };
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

/// One `decompose_tall_K` per column count: nalgebra's SVD on the zero-padded 16 x K tall form,
/// with a bounded number of sweeps; each returns false if it did not converge. (A macro, because
/// nalgebra's dimension traits cannot be bounded generically over `const K` in stable Rust.)
macro_rules! decompose_tall {
    ($($name:ident => $k:literal),* $(,)?) => {$(
        fn $name(entry: impl Fn(usize, usize) -> f64, vectors: bool, out: &mut Svd16) -> bool {
            let p = out.rows.max(out.cols);
            let tall =
                SMatrix::<f64, MAX_ROWS, $k>::from_fn(|i, j| if i < p { entry(i, j) } else { 0.0 });
            let eps = 5.0 * f64::EPSILON; // nalgebra's own default convergence threshold
            let Some(svd) = SVD::try_new(tall, vectors, vectors, eps, MAX_SWEEPS) else {
                return false;
            };
            out.s[..$k].copy_from_slice(svd.singular_values.as_slice());
            if let (Some(u), Some(v_t)) = (svd.u, svd.v_t) {
                let mut u_pad = SMatrix::<f64, MAX_ROWS, MAX_COLS>::zeros();
                let mut v_pad = SMatrix::<f64, MAX_COLS, MAX_COLS>::zeros();
                u_pad.fixed_view_mut::<MAX_ROWS, $k>(0, 0).copy_from(&u);
                v_pad.fixed_view_mut::<$k, $k>(0, 0).copy_from(&v_t.transpose());
                out.u = Some(u_pad);
                out.v = Some(v_pad);
            }
            true
        }
    )*};
}

decompose_tall!(
    decompose_tall_1 => 1,
    decompose_tall_2 => 2,
    decompose_tall_3 => 3,
    decompose_tall_4 => 4,
    decompose_tall_5 => 5,
    decompose_tall_6 => 6,
);
