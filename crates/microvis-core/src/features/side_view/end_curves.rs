//! The end edges: the joint fit of both ends' curves `e(v) = c + b sqrt(1 - (v / w)^2)`.

use super::*;

#[derive(Debug, Default)]
pub(super) struct EndFitScratch {
    pub(super) weights: Vec<f64>,
    pub(super) residuals: Vec<f64>,
    pub(super) abs: Vec<f64>,
}

pub(super) struct EndCurveFit {
    pub(super) centres: [f64; 2],
    pub(super) bulge: f64,
    pub(super) var_centres: [f64; 2],
    pub(super) inliers: [usize; 2],
    pub(super) rms: f64,
}

/// Robust (Tukey IRLS, MAD scale) linear least squares for `(c0, c1, b)` in
/// `e = c_k + b shape(v)`, from `(k, shape(v), e)` samples.
pub(super) fn fit_end_curves(
    samples: &[(usize, f64, f64)],
    scratch: &mut EndFitScratch,
) -> EndCurveFit {
    let EndFitScratch {
        weights,
        residuals,
        abs,
    } = scratch;
    for buffer in [&mut *weights, &mut *residuals, &mut *abs] {
        buffer.clear();
        buffer.resize(samples.len(), 1.0);
    }
    let mut result = EndCurveFit {
        centres: [0.0; 2],
        bulge: 0.0,
        var_centres: [f64::INFINITY; 2],
        inliers: [0; 2],
        rms: 0.0,
    };
    for iteration in 0..10 {
        let mut normal = Matrix3::<f64>::zeros();
        let mut rhs = Vector3::<f64>::zeros();
        for (&(k, shape, e), &w) in samples.iter().zip(weights.iter()) {
            let mut a = Vector3::zeros();
            a[k] = 1.0;
            a[2] = shape;
            normal += w * a * a.transpose();
            rhs += w * e * a;
        }
        // A degenerate bulge (all points at one offset) is pinned to 0 by a tiny ridge.
        normal[(2, 2)] += 1e-9 * (normal[(0, 0)] + normal[(1, 1)]);
        let Some(inv) = normal.try_inverse() else {
            break;
        };
        let x = inv * rhs;
        let (mut ss, mut sw, mut counts) = (0.0, 0.0, [0usize; 2]);
        for ((&(k, shape, e), &w), r) in
            samples.iter().zip(weights.iter()).zip(residuals.iter_mut())
        {
            *r = e - x[k] - x[2] * shape;
            if w > 0.0 {
                ss += w * *r * *r;
                sw += w;
                counts[k] += 1;
            }
        }
        let n = (counts[0] + counts[1]) as f64;
        // Residual variance per unit weight (IRLS estimate), scaled for 3 fitted parameters.
        let sigma2 = ss / sw * n / (n - 3.0).max(1.0);
        let converged = iteration > 0 && (x[0] - result.centres[0]).abs() < 1e-7;
        result = EndCurveFit {
            centres: [x[0], x[1]],
            bulge: x[2],
            var_centres: [sigma2 * inv[(0, 0)] * sw / n, sigma2 * inv[(1, 1)] * sw / n],
            inliers: counts,
            rms: (ss / sw).sqrt(),
        };
        if converged {
            break;
        }
        for (a, r) in abs.iter_mut().zip(residuals.iter()) {
            *a = r.abs();
        }
        let mid = abs.len() / 2;
        let scale = 1.4826 * *abs.select_nth_unstable_by(mid, f64::total_cmp).1;
        let cutoff = 4.685 * scale.max(1e-3);
        for (w, r) in weights.iter_mut().zip(residuals.iter()) {
            let q = r / cutoff;
            *w = if q.abs() < 1.0 {
                (1.0 - q * q).powi(2)
            } else {
                0.0
            };
        }
    }
    result
}
