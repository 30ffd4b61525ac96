//! Linear algebra of the servo: pseudo-inverse and condition number (numpy-compatible), the
//! exploratory Jacobian estimate `L = dS dR^+` (paper eq. 13), its Broyden update, and planar
//! homographies for PBVC.
//!
//! Every matrix up to 16 x 6 (or its transpose) takes an allocation-free path on the stack
//! ([`Svd16`]: pivoted Householder QR, then one-sided Jacobi on the rows of R); larger ones go
//! through faer, sequentially.
//! nalgebra's SVD is not used: in 0.35 it returns wrong singular values for some inputs when
//! vectors are requested (nalgebra issue #1172), and its gemm on row-strided views indexes out of
//! bounds, so views from numpy are copied before any nalgebra product.

mod general;
pub mod homography;
mod jacobian;
mod small;

use nalgebra::{DMatrix, DMatrixView, Dyn};

use crate::error::{CoreError, CoreResult};
use general::GeneralSvd;
pub use jacobian::{JacobianEstimate, broyden_update, estimate_jacobian};
pub use small::Svd16;

/// A read-only matrix view with arbitrary strides (numpy arrays map onto it without copying).
pub type MatrixRef<'a> = DMatrixView<'a, f64, Dyn, Dyn>;

/// `numpy.linalg.pinv(a)`'s cutoff when neither `rcond` nor `rtol` is given (numpy 2.x): singular
/// values `<= 1e-15 * s_max` are dropped. (numpy's explicit `rtol=None` means `max(m, n) * eps`.)
pub const PINV_DEFAULT_RTOL: f64 = 1e-15;

/// Refuses an empty or non-finite matrix, naming the argument.
pub fn check_matrix(what: &str, a: MatrixRef<'_>) -> CoreResult<()> {
    let (rows, cols) = a.shape();
    if rows == 0 || cols == 0 {
        return Err(CoreError::shape(
            what,
            "a non-empty 2-D matrix",
            format!("{rows} x {cols}"),
        ));
    }
    if a.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(CoreError::non_finite(what))
    }
}

/// `e` with `2^e <= |x| < 2^(e+1)` (exact for subnormals; 0 for 0).
pub(crate) fn binary_exponent(x: f64) -> i32 {
    let bits = x.abs().to_bits();
    let biased = (bits >> 52) as i32;
    if biased > 0 {
        biased - 1023
    } else if bits == 0 {
        0
    } else {
        // subnormal: x = m 2^-1074 with m < 2^52
        63 - bits.leading_zeros() as i32 - 1074
    }
}

/// `2^n` exactly, for `n` in -1022..=1023 (the normal powers).
fn power_of_two(n: i32) -> f64 {
    debug_assert!((-1022..=1023).contains(&n));
    f64::from_bits(((1023 + n) as u64) << 52)
}

/// Multiplication by `2^n` for any `|n| <= 3066`, as three exact products by normal powers: the
/// matrices are scaled by powers of two so that no square over- or underflows, and scaled back.
#[derive(Clone, Copy)]
pub(crate) struct Pow2([f64; 3]);

impl Pow2 {
    pub(crate) fn new(n: i32) -> Self {
        debug_assert!(n.abs() <= 3066);
        let third = n / 3;
        Pow2([
            power_of_two(third),
            power_of_two(third),
            power_of_two(n - 2 * third),
        ])
    }

    #[inline(always)]
    pub(crate) fn apply(self, x: f64) -> f64 {
        x * self.0[0] * self.0[1] * self.0[2]
    }
}

/// `x 2^n`, rounded once at most (only the last product can leave the normal range).
pub(crate) fn ldexp(x: f64, n: i32) -> f64 {
    Pow2::new(n).apply(x)
}

fn check_rtol(rtol: f64) -> CoreResult<()> {
    if rtol.is_finite() && rtol >= 0.0 {
        Ok(())
    } else {
        Err(CoreError::value(
            "rtol",
            format!("expected a finite number >= 0, got {rtol}"),
        ))
    }
}

/// Singular value decomposition, on the stack for matrices up to 16 x 6 (either orientation).
#[derive(Clone, Debug)]
pub struct Svd {
    rows: usize,
    cols: usize,
    inner: Backend,
}

// The small variant is large on purpose: it keeps the 16 x 6 path on the stack, allocation-free.
#[expect(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Backend {
    Small(Svd16),
    General(GeneralSvd),
}

impl Svd {
    /// Decomposes `a` (validated: non-empty, finite); `vectors` also computes what `pinv` needs.
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        // The small path checks finiteness on its own copy, without a second pass over the view.
        let inner = if Svd16::fits(rows, cols) {
            Backend::Small(Svd16::new(what, a, vectors)?)
        } else {
            check_matrix(what, a)?;
            Backend::General(GeneralSvd::new(what, a, vectors)?)
        };
        Ok(Svd { rows, cols, inner })
    }

    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The `min(rows, cols)` singular values, descending.
    pub fn singular_values(&self) -> &[f64] {
        match &self.inner {
            Backend::Small(svd) => svd.singular_values(),
            Backend::General(svd) => svd.singular_values(),
        }
    }

    /// 2-norm condition number `s_max / s_min`, as `numpy.linalg.cond`: infinite when `s_min` is 0
    /// (numpy turns the 0/0 of a zero matrix into inf as well).
    pub fn cond(&self) -> f64 {
        match &self.inner {
            Backend::Small(svd) => svd.cond(),
            Backend::General(svd) => svd.cond(),
        }
    }

    /// Numerical rank: singular values above `tol`, or above numpy `matrix_rank`'s default
    /// `s_max * max(rows, cols) * eps` when `tol` is None.
    pub fn rank(&self, tol: Option<f64>) -> usize {
        let s = self.singular_values();
        let tol = tol.unwrap_or(s[0] * self.rows.max(self.cols) as f64 * f64::EPSILON);
        s.iter().filter(|&&v| v > tol).count()
    }

    /// Writes the pseudo-inverse (`cols x rows`, row-major) into `out`, as `numpy.linalg.pinv`:
    /// singular values `<= rtol * s_max` are dropped (`rtol` None: [`PINV_DEFAULT_RTOL`]).
    pub fn pinv_into(&self, rtol: Option<f64>, out: &mut [f64]) -> CoreResult<()> {
        let rtol = rtol.unwrap_or(PINV_DEFAULT_RTOL);
        check_rtol(rtol)?;
        if out.len() != self.rows * self.cols {
            return Err(CoreError::shape(
                "out",
                format!("{} values", self.rows * self.cols),
                format!("{}", out.len()),
            ));
        }
        let representable = match &self.inner {
            Backend::Small(svd) if svd.has_vectors() => svd.pinv_into(rtol, out),
            Backend::General(svd) if svd.has_vectors() => svd.pinv_into(rtol, out),
            _ => {
                return Err(CoreError::value(
                    "svd",
                    "computed without singular vectors: decompose with vectors = true for pinv",
                ));
            }
        };
        if representable {
            Ok(())
        } else {
            let s = self.singular_values();
            let cutoff = rtol * s[0];
            let smallest = s
                .iter()
                .copied()
                .filter(|&v| v > cutoff)
                .fold(f64::INFINITY, f64::min);
            Err(CoreError::value(
                "pinv",
                format!(
                    "the pseudo-inverse exceeds the double range (its largest singular value is \
                     1 / {smallest:e}); a larger rtol drops the smallest singular values"
                ),
            ))
        }
    }

    /// The pseudo-inverse as a `cols x rows` matrix (see [`Svd::pinv_into`]).
    pub fn pinv(&self, rtol: Option<f64>) -> CoreResult<DMatrix<f64>> {
        let mut row_major = vec![0.0; self.rows * self.cols];
        self.pinv_into(rtol, &mut row_major)?;
        Ok(DMatrix::from_row_slice(self.cols, self.rows, &row_major))
    }
}

/// `numpy.linalg.pinv(a)` (with `rtol` as numpy's relative cutoff).
pub fn pinv(what: &str, a: MatrixRef<'_>, rtol: Option<f64>) -> CoreResult<DMatrix<f64>> {
    Svd::new(what, a, true)?.pinv(rtol)
}

/// `numpy.linalg.cond(a)` (2-norm).
pub fn cond(what: &str, a: MatrixRef<'_>) -> CoreResult<f64> {
    Ok(Svd::new(what, a, false)?.cond())
}

/// Both from one decomposition: what the servo needs every step.
pub fn pinv_cond(
    what: &str,
    a: MatrixRef<'_>,
    rtol: Option<f64>,
) -> CoreResult<(DMatrix<f64>, f64)> {
    let svd = Svd::new(what, a, true)?;
    Ok((svd.pinv(rtol)?, svd.cond()))
}

/// The singular values of `a`, descending (`numpy.linalg.svd(a, compute_uv=False)`).
pub fn singular_values(what: &str, a: MatrixRef<'_>) -> CoreResult<Vec<f64>> {
    Ok(Svd::new(what, a, false)?.singular_values().to_vec())
}

#[cfg(test)]
mod tests;
