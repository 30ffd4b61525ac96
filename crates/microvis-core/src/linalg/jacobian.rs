//! The image Jacobian from exploratory motions (paper eq. 13) and its Broyden rank-one update.

use nalgebra::DMatrix;

use super::{MatrixRef, Svd, check_matrix};
use crate::error::{CoreError, CoreResult, ensure_finite};

/// `L = dS dR^+` with what the servo needs to judge it.
#[derive(Clone, Debug, PartialEq)]
pub struct JacobianEstimate {
    /// `m x k`: feature change per unit of each DOF.
    pub matrix: DMatrix<f64>,
    /// `cond(L) = s_max / s_min` (docs/conventions.md: the paper's cond(L L^T) is `cond**2`).
    pub cond: f64,
    /// Numerical rank of `L` (numpy `matrix_rank`'s default tolerance).
    pub rank: usize,
    /// Singular values of `L`, descending.
    pub singular_values: Vec<f64>,
}

/// `L = dS dR^+` from `n` exploratory motions: `ds` is `m x n` (feature changes, one column per
/// motion), `dr` is `k x n` (the robot motions). Needs `n >= k`.
pub fn estimate_jacobian(ds: MatrixRef<'_>, dr: MatrixRef<'_>) -> CoreResult<JacobianEstimate> {
    check_matrix("ds", ds)?;
    check_matrix("dr", dr)?;
    let (k, n) = dr.shape();
    if ds.ncols() != n {
        return Err(CoreError::shape(
            "dr",
            format!(
                "k x {} (one column per motion, as ds has {} columns)",
                ds.ncols(),
                ds.ncols()
            ),
            format!("{k} x {n}"),
        ));
    }
    if n < k {
        return Err(CoreError::value(
            "dr",
            format!(
                "{n} motions cannot determine {k} DOF: need at least as many motions (columns) as DOF (rows)"
            ),
        ));
    }
    let dr_pinv = Svd::new("dr", dr, true)?.pinv(None)?;
    // Owned first: nalgebra 0.35's gemm indexes out of bounds on views with a row stride
    // (numpy's C order), so `ds * dr_pinv` on the view is not safe.
    let matrix = ds.clone_owned() * dr_pinv;
    let svd = Svd::new("L", (&matrix).into(), false)?;
    Ok(JacobianEstimate {
        cond: svd.cond(),
        rank: svd.rank(None),
        singular_values: svd.singular_values().to_vec(),
        matrix,
    })
}

/// Broyden's rank-one update `L + alpha (ds - L dr) dr^T / (dr^T dr)`: after it, `L dr` has moved
/// the fraction `alpha` of the way to the observed `ds`. `alpha` must lie in (0, 2), where the
/// secant error `|ds - L dr|` shrinks (by the factor `|1 - alpha|`).
pub fn broyden_update(
    l: MatrixRef<'_>,
    ds: &[f64],
    dr: &[f64],
    alpha: f64,
) -> CoreResult<DMatrix<f64>> {
    check_matrix("l", l)?;
    let (m, k) = l.shape();
    if ds.len() != m {
        return Err(CoreError::shape(
            "ds",
            format!("{m} values (the rows of l)"),
            format!("{}", ds.len()),
        ));
    }
    if dr.len() != k {
        return Err(CoreError::shape(
            "dr",
            format!("{k} values (the columns of l)"),
            format!("{}", dr.len()),
        ));
    }
    ensure_finite("ds", ds)?;
    ensure_finite("dr", dr)?;
    if !(alpha > 0.0 && alpha < 2.0) {
        return Err(CoreError::value(
            "alpha",
            format!("expected 0 < alpha < 2, got {alpha}"),
        ));
    }
    let length2: f64 = dr.iter().map(|v| v * v).sum();
    if !length2.is_normal() {
        return Err(CoreError::value(
            "dr",
            format!(
                "a motion of squared length {length2:e} cannot update the Jacobian: it must be non-zero"
            ),
        ));
    }
    let mut updated = l.into_owned();
    for i in 0..m {
        let predicted: f64 = (0..k).map(|j| l[(i, j)] * dr[j]).sum();
        let gain = alpha * (ds[i] - predicted) / length2;
        for (j, &drj) in dr.iter().enumerate() {
            updated[(i, j)] += gain * drj;
        }
    }
    Ok(updated)
}
