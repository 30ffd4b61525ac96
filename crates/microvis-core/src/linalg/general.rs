//! SVD of matrices of any size through faer (sequential, never rayon), for what does not fit the
//! fixed-size path.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::svd::{self, ComputeSvdVectors};
use faer::diag::Diag;
use faer::{Mat, Par};

use super::MatrixRef;
use crate::error::{CoreError, CoreResult};

#[derive(Clone, Debug)]
pub struct GeneralSvd {
    /// Singular values, descending (`min(rows, cols)` of them).
    s: Vec<f64>,
    /// Thin factors `U` (rows x k) and `V` (cols x k), when vectors were computed.
    factors: Option<(Mat<f64>, Mat<f64>)>,
}

impl GeneralSvd {
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        let k = rows.min(cols);
        let matrix = Mat::<f64>::from_fn(rows, cols, |i, j| a[(i, j)]);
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
            s: s.column_vector().iter().copied().collect(),
            factors,
        })
    }

    pub fn singular_values(&self) -> &[f64] {
        &self.s
    }

    pub fn has_vectors(&self) -> bool {
        self.factors.is_some()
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
