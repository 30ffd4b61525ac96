//! SVD of matrices of any size through faer (sequential, never rayon), for what does not fit the
//! fixed-size path.

use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::{Mat, Par};

use super::MatrixRef;
use crate::error::{CoreError, CoreResult};

#[derive(Clone, Debug)]
pub(super) struct GeneralSvd {
    /// Singular values, descending (`min(rows, cols)` of them).
    s: Vec<f64>,
    /// Thin factors `U` (rows x k) and `V` (cols x k), when vectors were computed.
    factors: Option<(Mat<f64>, Mat<f64>)>,
}

impl GeneralSvd {
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        let k = rows.min(cols);
        // Scaled to a largest entry of 1, as nalgebra does: faer's Householder norms would
        // underflow on entries near 1e-200 (and overflow near 1e200) and return wrong vectors.
        let amax = a.amax();
        let scale = if amax > 0.0 { 1.0 / amax } else { 1.0 };
        let matrix = Mat::<f64>::from_fn(rows, cols, |i, j| a[(i, j)] * scale);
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
        Ok(GeneralSvd {
            s: s.column_vector().iter().map(|v| v / scale).collect(),
            factors,
        })
    }

    pub fn singular_values(&self) -> &[f64] {
        &self.s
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
    /// strictly above `cutoff` (absolute).
    pub(super) fn pinv_into(&self, cutoff: f64, out: &mut [f64]) {
        let Some((u, v)) = &self.factors else {
            unreachable!("Svd::pinv_into checks has_vectors first")
        };
        let (rows, cols) = (u.nrows(), v.nrows());
        out.fill(0.0);
        for (l, &s) in self.s.iter().enumerate() {
            if s <= cutoff {
                continue;
            }
            let inv = 1.0 / s;
            for r in 0..cols {
                let vr = v[(r, l)] * inv;
                let row = &mut out[r * rows..(r + 1) * rows];
                for (c, o) in row.iter_mut().enumerate() {
                    *o += vr * u[(c, l)];
                }
            }
        }
    }
}
