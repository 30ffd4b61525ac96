//! Straight lines in Hesse normal form and their total-least-squares fit.
//!
//! A [`Line`] is `x cos(alpha) + y sin(alpha) = rho` in image pixels (x = column, y = row, pixel
//! centres at integer coordinates, the origin at the centre of pixel (0, 0)).
//!
//! **Canonical sign**: `rho >= 0` and `alpha` in `(-pi, pi]`: the normal points from the image
//! origin towards the line. Every line that crosses the image away from its top-left corner keeps
//! `alpha` far from the `+-pi` cut (near-vertical lines have `alpha` near 0, near-horizontal ones
//! near `pi/2`), so a physical edge that moves and turns a little keeps a continuous `(rho, alpha)`.
//! (The usual `alpha` in `[0, 2 pi)` would jump by `2 pi` on a near-vertical edge.) Only a line
//! through the origin itself is ambiguous; there `alpha` is taken in `(-pi/2, pi/2]`.

use crate::error::{CoreError, CoreResult, ensure_finite};
use crate::features::median;
use std::f64::consts::PI;

/// Tukey's biweight constant (95 % efficiency under Gaussian noise), in units of the MAD scale.
const TUKEY_C: f64 = 4.685;
/// Floor of the robust scale in px: sub-pixel edge points scatter by ~0.01-0.1 px; a smaller
/// floor would let a perfect fit reject good points.
const MIN_ROBUST_SCALE_PX: f64 = 1e-3;
const IRLS_MAX_ITERATIONS: usize = 30;
/// Largest accepted coordinate, in pixels: far beyond any image, and small enough that the
/// scatter sums of any number of points stay finite (points of 1e300 gave Line(nan, nan)).
pub const MAX_COORDINATE_PX: f64 = 1e100;
/// Converged when `rho` moved less than this (px, with `alpha` counted as 1000 px x rad): the
/// iteration contracts by 4-5x per step, so what remains is < 1e-6 px, far below any accuracy.
const IRLS_TOLERANCE: f64 = 2e-6;

/// A fitted or given straight line, canonicalised (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Line {
    pub rho: f64,
    pub alpha: f64,
    /// Standard deviations of `rho` (about the image origin) and `alpha`; 0 for a given line.
    pub std_rho: f64,
    pub std_alpha: f64,
    /// Covariance of `(rho, alpha)`.
    pub cov_rho_alpha: f64,
    /// Number of points that support the line (weight > 0).
    pub inliers: usize,
    /// RMS orthogonal distance of the supporting points, px.
    pub rms_px: f64,
    /// The extent of the supporting points along the line: their two extreme projections.
    pub span: [[f64; 2]; 2],
}

/// Wraps an angle difference into `[-pi, pi]` (paper eq. 7).
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI && a > 0.0 { PI } else { w }
}

/// The canonical `(rho, alpha)` of the line `x cos(alpha) + y sin(alpha) = rho`.
pub fn canonical(rho: f64, alpha: f64) -> (f64, f64) {
    let (mut rho, mut alpha) = (rho, wrap_angle(alpha));
    if rho < 0.0 {
        rho = -rho;
        alpha = wrap_angle(alpha + PI);
    }
    if rho == 0.0 && !(alpha > -PI / 2.0 && alpha <= PI / 2.0) {
        alpha = wrap_angle(alpha + PI);
    }
    (rho, alpha)
}

impl Line {
    /// A line with no fit statistics, canonicalised.
    pub fn new(rho: f64, alpha: f64) -> CoreResult<Self> {
        ensure_finite("line", &[rho, alpha])?;
        let (rho, alpha) = canonical(rho, alpha);
        Ok(Self {
            rho,
            alpha,
            std_rho: 0.0,
            std_alpha: 0.0,
            cov_rho_alpha: 0.0,
            inliers: 0,
            rms_px: 0.0,
            span: [[f64::NAN; 2]; 2],
        })
    }

    /// Unit normal `(cos alpha, sin alpha)`.
    #[inline]
    pub fn normal(&self) -> [f64; 2] {
        [self.alpha.cos(), self.alpha.sin()]
    }

    /// Unit direction, the normal turned by +90 degrees: `(-sin alpha, cos alpha)`.
    #[inline]
    pub fn direction(&self) -> [f64; 2] {
        [-self.alpha.sin(), self.alpha.cos()]
    }

    /// Signed orthogonal distance of `(x, y)`: positive on the side away from the origin.
    #[inline]
    pub fn distance(&self, x: f64, y: f64) -> f64 {
        let [c, s] = self.normal();
        x * c + y * s - self.rho
    }

    /// The foot of the perpendicular from `(x, y)`.
    pub fn project(&self, x: f64, y: f64) -> [f64; 2] {
        let d = self.distance(x, y);
        let [c, s] = self.normal();
        [x - d * c, y - d * s]
    }

    /// Intersection with another line, or None when (nearly) parallel.
    pub fn intersection(&self, other: &Line) -> Option<[f64; 2]> {
        let [c1, s1] = self.normal();
        let [c2, s2] = other.normal();
        let det = c1 * s2 - s1 * c2;
        if det.abs() < 1e-12 {
            return None;
        }
        Some([
            (self.rho * s2 - other.rho * s1) / det,
            (c1 * other.rho - c2 * self.rho) / det,
        ])
    }
}

/// Total-least-squares (orthogonal regression) line through `points` (x, y), optionally robust:
/// iteratively reweighted with Tukey's biweight, the scale being 1.4826 x the median absolute
/// residual. Standard deviations come from the residual scatter (first-order covariance).
pub fn fit_line_points(points: &[[f64; 2]], robust: bool) -> CoreResult<Line> {
    let mut weights = vec![1.0; points.len()];
    fit_line_weighted(points, &mut weights, robust)
}

/// As [`fit_line_points`], with `weights` as initial weights (>= 0); on return they hold the
/// final robust weights.
pub fn fit_line_weighted(
    points: &[[f64; 2]],
    weights: &mut [f64],
    robust: bool,
) -> CoreResult<Line> {
    fit_line_reusing(points, weights, robust, &mut LineScratch::default())
}

/// Reusable buffers of the robust line fit ([`fit_line_reusing`]).
#[derive(Debug, Default)]
pub struct LineScratch {
    residuals: Vec<f64>,
    for_median: Vec<f64>,
}

/// [`fit_line_weighted`] with caller-owned buffers: with them (and `weights`) reused, it
/// allocates nothing once they have grown to the number of points.
pub fn fit_line_reusing(
    points: &[[f64; 2]],
    weights: &mut [f64],
    robust: bool,
    scratch: &mut LineScratch,
) -> CoreResult<Line> {
    if weights.len() != points.len() {
        return Err(CoreError::shape(
            "weights",
            format!("{} weights", points.len()),
            format!("{}", weights.len()),
        ));
    }
    for p in points {
        ensure_finite("points", p)?;
        if p[0].abs().max(p[1].abs()) > MAX_COORDINATE_PX {
            return Err(CoreError::value(
                "points",
                format!(
                    "expected pixel coordinates within +-{MAX_COORDINATE_PX:e}, got ({}, {})",
                    p[0], p[1]
                ),
            ));
        }
    }
    if points.len() < 2 {
        return Err(CoreError::shape(
            "points",
            "at least 2 points",
            format!("{}", points.len()),
        ));
    }
    let mut fit = weighted_tls(points, weights)?;
    if robust {
        let LineScratch {
            residuals,
            for_median,
        } = scratch;
        residuals.clear();
        residuals.resize(points.len(), 0.0);
        for_median.clear();
        for_median.resize(points.len(), 0.0);
        for _ in 0..IRLS_MAX_ITERATIONS {
            for (r, p) in residuals.iter_mut().zip(points) {
                *r = fit.distance(p[0], p[1]).abs();
            }
            for_median.copy_from_slice(residuals);
            let scale = (1.4826 * median(for_median)).max(MIN_ROBUST_SCALE_PX);
            let cutoff = TUKEY_C * scale;
            for (w, r) in weights.iter_mut().zip(residuals.iter()) {
                let u = r / cutoff;
                *w = if u < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
            }
            let next = weighted_tls(points, weights)?;
            let moved =
                (next.rho - fit.rho).abs() + (wrap_angle(next.alpha - fit.alpha)).abs() * 1e3;
            fit = next;
            if moved < IRLS_TOLERANCE {
                break;
            }
        }
    }
    Ok(fit)
}

/// One weighted TLS solve with its statistics.
fn weighted_tls(points: &[[f64; 2]], weights: &[f64]) -> CoreResult<Line> {
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    let mut n_support = 0usize;
    for (p, &w) in points.iter().zip(weights) {
        if w > 0.0 {
            sw += w;
            sx += w * p[0];
            sy += w * p[1];
            n_support += 1;
        }
    }
    if n_support < 2 || sw <= 0.0 {
        return Err(CoreError::FeatureNotFound(format!(
            "line fit: {n_support} supporting points, need at least 2"
        )));
    }
    let (mx, my) = (sx / sw, sy / sw);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (p, &w) in points.iter().zip(weights) {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        sxx += w * dx * dx;
        sxy += w * dx * dy;
        syy += w * dy * dy;
    }
    // The direction is the principal axis of the scatter; the normal is perpendicular to it.
    let phi = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    if sxx + syy <= 0.0 {
        return Err(CoreError::FeatureNotFound(
            "line fit: all points coincide".into(),
        ));
    }
    let (dir_x, dir_y) = (phi.cos(), phi.sin());
    let alpha_raw = phi + PI / 2.0;
    let rho_raw = mx * alpha_raw.cos() + my * alpha_raw.sin();
    let (rho, alpha) = canonical(rho_raw, alpha_raw);

    let (nx, ny) = (alpha.cos(), alpha.sin());
    let (mut ss_res, mut stt) = (0.0, 0.0);
    let (mut t_min, mut t_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for (p, &w) in points.iter().zip(weights) {
        if w > 0.0 {
            let (dx, dy) = (p[0] - mx, p[1] - my);
            let r = dx * nx + dy * ny;
            let t = dx * dir_x + dy * dir_y;
            ss_res += w * r * r;
            stt += w * t * t;
            t_min = t_min.min(t);
            t_max = t_max.max(t);
        }
    }
    let dof = (n_support as f64 - 2.0).max(1.0);
    // Residual variance per unit weight; with Tukey weights this is the usual IRLS estimate.
    let sigma2 = ss_res / sw * (n_support as f64 / dof);
    let var_rho_c = sigma2 / sw;
    let var_alpha = if stt > 0.0 {
        sigma2 / stt
    } else {
        f64::INFINITY
    };
    // rho is measured from the origin while the fit pivots about the centroid m:
    // d(rho)/d(alpha) = m . direction, so alpha's error leaks into rho with that lever.
    let lever = -mx * ny + my * nx;
    let var_rho = var_rho_c + lever * lever * var_alpha;
    Ok(Line {
        rho,
        alpha,
        std_rho: var_rho.sqrt(),
        std_alpha: var_alpha.sqrt(),
        cov_rho_alpha: lever * var_alpha,
        inliers: n_support,
        rms_px: (ss_res / sw).sqrt(),
        span: [
            [mx + t_min * dir_x, my + t_min * dir_y],
            [mx + t_max * dir_x, my + t_max * dir_y],
        ],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points_on(rho: f64, alpha: f64, n: usize, noise: impl Fn(usize) -> f64) -> Vec<[f64; 2]> {
        let (c, s) = (alpha.cos(), alpha.sin());
        (0..n)
            .map(|i| {
                let t = i as f64 - n as f64 / 2.0;
                let d = noise(i);
                [rho * c - t * s + d * c, rho * s + t * c + d * s]
            })
            .collect()
    }

    #[test]
    fn canonical_sign_keeps_near_vertical_lines_continuous() {
        let (r1, a1) = canonical(100.0, -0.01);
        let (r2, a2) = canonical(100.0, 0.01);
        assert!((a1 + 0.01).abs() < 1e-15 && (a2 - 0.01).abs() < 1e-15);
        assert_eq!(r1, r2);
        let (r, a) = canonical(-5.0, 0.3);
        assert!((r - 5.0).abs() < 1e-15 && (a - (0.3 - PI)).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn exact_points_give_the_line_and_its_span() {
        let pts = points_on(120.0, 1.2, 50, |_| 0.0);
        let line = fit_line_points(&pts, false).unwrap();
        assert!((line.rho - 120.0).abs() < 1e-9, "{line:?}");
        assert!((line.alpha - 1.2).abs() < 1e-12);
        assert!(line.rms_px < 1e-9);
        let len = ((line.span[1][0] - line.span[0][0]).powi(2)
            + (line.span[1][1] - line.span[0][1]).powi(2))
        .sqrt();
        assert!((len - 49.0).abs() < 1e-9);
    }

    #[test]
    fn robust_fit_ignores_outliers_and_reports_std() {
        // Deterministic pseudo-noise of ~0.05 px plus 10 % gross outliers.
        let noise =
            |i: usize| ((i as f64 * 12.9898).sin() * 43758.545).rem_euclid(1.0) * 0.1 - 0.05;
        let mut pts = points_on(300.0, -2.0, 400, noise);
        for p in pts.iter_mut().step_by(10) {
            p[0] += 7.0;
        }
        let plain = fit_line_points(&pts, false).unwrap();
        let robust = fit_line_points(&pts, true).unwrap();
        assert!((robust.rho - 300.0).abs() < 0.01, "{robust:?}");
        assert!((plain.rho - 300.0).abs() > 0.1);
        assert!(robust.inliers >= 355 && robust.inliers <= 365);
        assert!(robust.std_rho > 0.0 && robust.std_rho < 0.01);
        assert!(robust.std_alpha > 0.0 && robust.std_alpha < 1e-4);
    }

    #[test]
    fn bad_points_are_refused() {
        assert!(fit_line_points(&[[0.0, 0.0]], false).is_err());
        // beyond any image: refused, not Line(nan, nan)
        let huge = [[1e300, -1e300], [-1e300, 1e300], [1e300, 1e300]];
        assert!(matches!(
            fit_line_points(&huge, true),
            Err(CoreError::Value { ref what, .. }) if what == "points"
        ));
        let far = [[1e99, -1e99], [-1e99, 1e99], [2e99, -2e99]];
        let line = fit_line_points(&far, false).unwrap();
        assert!(line.rho.abs() < 1e85 && line.rms_px.is_finite(), "{line:?}");
        assert!(fit_line_points(&[[0.0, 0.0], [f64::NAN, 1.0]], false).is_err());
        assert!(matches!(
            fit_line_points(&[[1.0, 1.0], [1.0, 1.0]], false),
            Err(CoreError::FeatureNotFound(_))
        ));
    }

    #[test]
    fn intersection_and_distance() {
        let a = Line::new(10.0, 0.0).unwrap();
        let b = Line::new(20.0, PI / 2.0).unwrap();
        let p = a.intersection(&b).unwrap();
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] - 20.0).abs() < 1e-12);
        assert!((a.distance(13.0, 5.0) - 3.0).abs() < 1e-12);
    }
}
