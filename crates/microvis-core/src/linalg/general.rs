//! SVD of matrices of any size through faer (sequential, never rayon), for what does not fit the
//! fixed-size path.

use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::{Mat, Par};

use super::{MatrixRef, Pow2, binary_exponent, ldexp};
use crate::error::{CoreError, CoreResult};

#[derive(Clone, Debug)]
pub(super) struct GeneralSvd {
    /// Singular values, descending (`min(rows, cols)` of them).
    s: Vec<f64>,
    /// The same, of the matrix scaled by `2^-exponent` (largest entry in [1, 2)).
    scaled: Vec<f64>,
    exponent: i32,
    /// Thin factors `U` (rows x k) and `V` (cols x k), when vectors were computed.
    factors: Option<(Mat<f64>, Mat<f64>)>,
}

impl GeneralSvd {
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        let k = rows.min(cols);
        // Scaled by a power of two (exact) to a largest entry in [1, 2): faer's Householder norms
        // would underflow on entries near 1e-200 (and overflow near 1e200) and return wrong
        // vectors.
        let exponent = binary_exponent(a.amax());
        let down = Pow2::new(-exponent);
        let matrix = Mat::<f64>::from_fn(rows, cols, |i, j| down.apply(a[(i, j)]));
        let mut s = Diag::<f64>::zeros(k);
        let mut factors = vectors.then(|| (Mat::<f64>::zeros(rows, k), Mat::<f64>::zeros(cols, k)));
        let job = if vectors {
            ComputeSvdVectors::Thin
        } else {
            ComputeSvdVectors::No
        };
        let par = Par::Seq;
        let mut scratch = MemBuffer::new(svd::svd_scratch::<f64>(
            rows,
            cols,
            job,
            job,
            par,
            Default::default(),
        ));
        let (u, v) = match factors.as_mut() {
            Some((u, v)) => (Some(u.as_mut()), Some(v.as_mut())),
            None => (None, None),
        };
        svd::svd(
            matrix.as_ref(),
            s.as_mut(),
            u,
            v,
            par,
            MemStack::new(&mut scratch),
            Default::default(),
        )
        .map_err(|_| CoreError::NotConverged(format!("SVD of {what} ({rows} x {cols})")))?;
        let scaled: Vec<f64> = s.column_vector().iter().copied().collect();
        Ok(GeneralSvd {
            s: scaled.iter().map(|&v| ldexp(v, exponent)).collect(),
            scaled,
            exponent,
            factors,
        })
    }

    pub fn singular_values(&self) -> &[f64] {
        &self.s
    }

    /// `s_max / s_min` from the scaled values (see `Svd16::cond`).
    pub fn cond(&self) -> f64 {
        let (max, min) = (self.scaled[0], self.scaled[self.scaled.len() - 1]);
        if min == 0.0 { f64::INFINITY } else { max / min }
    }

    pub fn has_vectors(&self) -> bool {
        self.factors.is_some()
    }

    /// Column `l` of `V` (the right singular vector of the `l`-th largest singular value).
    pub(super) fn right_singular_vector(&self, l: usize) -> Option<Vec<f64>> {
        let (_, v) = self.factors.as_ref()?;
        Some((0..v.nrows()).map(|r| v[(r, l)]).collect())
    }

    /// Writes the pseudo-inverse (`cols x rows`, row-major) into `out`, keeping the singular values
    /// strictly above `rtol * s_max`. Returns false if an entry exceeds the double range.
    pub(super) fn pinv_into(&self, rtol: f64, out: &mut [f64]) -> bool {
        let Some((u, v)) = &self.factors else {
            unreachable!("Svd::pinv_into checks has_vectors first")
        };
        let (rows, cols) = (u.nrows(), v.nrows());
        out.fill(0.0);
        let cutoff = rtol * self.scaled[0];
        for (l, &s) in self.scaled.iter().enumerate() {
            if s <= cutoff {
                continue;
            }
            // pinv(A) = 2^-exponent pinv(A 2^-exponent); 1 / s overflows only below 2^-1024 s_max
            let inv = 1.0 / s;
            for r in 0..cols {
                let vr = v[(r, l)] * inv;
                let row = &mut out[r * rows..(r + 1) * rows];
                for (c, o) in row.iter_mut().enumerate() {
                    *o += vr * u[(c, l)];
                }
            }
        }
        let unscale = Pow2::new(-self.exponent);
        let mut finite = true;
        for o in out.iter_mut() {
            *o = unscale.apply(*o);
            finite &= o.is_finite();
        }
        finite
    }
}
