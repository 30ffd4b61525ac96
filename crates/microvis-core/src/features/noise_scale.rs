//! The reported uncertainty of a rim fit, calibrated to the frame-to-frame scatter.
//!
//! The least-squares covariance scales with the residual variance, but a machined rim is not an
//! exact ellipse: its smooth shape error (harmonics 3 and up, 0.6-0.8 px RMS for the scene's
//! 2 um) dominates the residuals although, over the whole rim, it is orthogonal to the five
//! ellipse parameters and moves none of them. Counting it as noise made the reported std 5-10x
//! the scatter over repeated frames. The noise is measured instead from second differences of
//! the residuals of sites `LAG` apart along the rim, which cancel a smooth shape but not the
//! noise (for independent residuals `E[d^2] = 6 sigma^2`; the median makes dust and highlight
//! outliers harmless).
//!
//! With a gap in the rim (occlusion by the holder, the image border, a large dust grain) the
//! shape error no longer averages out and biases the fit: the shape part of the residual variance
//! then counts as correlated over `SHAPE_CORRELATION` of the sites (the lowest rim harmonic, 3,
//! keeps its sign over a sixth of the rim), which gives `bias_bound`, the bias a partly hidden
//! irregular rim may carry. It is reported beside the noise `std`, not in it: it does not change
//! from frame to frame (45-83x the scatter on the realistic preset's 15 % occlusion), so folding
//! it in made a feature weighting by `std` distrust the occluded ellipses' small noise.

use crate::features::ellipse::{AngleWalk, EllipseFit};
use std::f64::consts::PI;

/// Sites between the residuals of a second difference: beyond the probe's correlation length
/// (about one site), far below the shortest rim harmonic's wavelength (>= 100 sites).
const LAG: usize = 3;
/// Largest gap between measured sites (eccentric anomaly, rad) for which the rim counts as whole.
pub const MAX_WHOLE_RIM_GAP: f64 = 2.0 * PI * 0.02;
/// Median of chi-square with one degree of freedom.
const MEDIAN_CHI2_1: f64 = 0.454_936_423_119_572_7;
/// Fraction of the sites over which the rim's shape error is correlated (module documentation).
const SHAPE_CORRELATION: f64 = 1.0 / 12.0;
/// Fewest points for a noise estimate.
const MIN_POINTS: usize = 64;

/// Largest gap between successive `anomalies` (increasing, in [0, 2 pi)), wrapping around.
pub fn largest_gap(anomalies: impl IntoIterator<Item = f64>) -> f64 {
    let mut it = anomalies.into_iter();
    let Some(first) = it.next() else {
        return 2.0 * PI;
    };
    let (mut last, mut gap) = (first, 0.0f64);
    for t in it {
        gap = gap.max(t - last);
        last = t;
    }
    gap.max(2.0 * PI - last + first)
}

/// `fit` with its covariance scaled to the noise measured on the rim, and the bias bound of the
/// rim's correlated shape error when the rim has a gap (module documentation); unchanged with too
/// few points.
/// `residuals` are the points' residuals to the fit, in site order along the rim, at eccentric
/// anomalies `anomalies` (overwritten: the second differences are formed in place, so the
/// tracking step allocates nothing once warm); `supports(i)` tells the points the fit kept: only
/// they cover the rim (an occluder's edge found near the rim but rejected by the fit is a gap,
/// not rim).
pub fn calibrated(
    fit: EllipseFit,
    residuals: &mut Vec<f64>,
    anomalies: &[f64],
    supports: impl Fn(usize) -> bool,
) -> EllipseFit {
    let points = residuals.len();
    if points < MIN_POINTS.max(2 * LAG + 1) {
        return fit;
    }
    // Second differences in place: entry i only needs entries i, i + LAG and i + 2 LAG.
    let d2 = residuals;
    for i in 0..d2.len() - 2 * LAG {
        d2[i] = (d2[i] - 2.0 * d2[i + LAG] + d2[i + 2 * LAG]).powi(2);
    }
    d2.truncate(d2.len() - 2 * LAG);
    let mid = d2.len() / 2;
    let median = *d2.select_nth_unstable_by(mid, f64::total_cmp).1;
    let noise_var = median / (6.0 * MEDIAN_CHI2_1);
    let inliers = fit.inliers as f64;
    let residual_var = fit.rms_px.powi(2) * inliers / (inliers - 5.0);
    if !(noise_var.is_finite() && residual_var > 0.0) {
        return fit;
    }
    let noise_var = noise_var.min(residual_var);
    let covered = anomalies
        .iter()
        .enumerate()
        .filter(|&(i, _)| supports(i))
        .map(|(_, &t)| t);
    let noise_k = noise_var / residual_var;
    // The shape part, correlated along the rim, only biases a fit whose rim has a gap.
    let bias_k = if largest_gap(covered) > MAX_WHOLE_RIM_GAP {
        (residual_var - noise_var) * SHAPE_CORRELATION * points as f64 / residual_var
    } else {
        0.0
    };
    let mut out = fit;
    for ((row, std), bias) in out
        .cov
        .iter_mut()
        .zip(&mut out.std)
        .zip(&mut out.bias_bound)
    {
        row.iter_mut().for_each(|c| *c *= noise_k);
        *bias = *std * bias_k.sqrt();
        *std *= noise_k.sqrt();
    }
    out
}

/// Points between the two edge strengths of a tangential reflectance slope: beyond the probe's
/// correlation length, well below the face mottle's scale.
const SLOPE_LAG: usize = 4;

/// Bound on the centre shift (px) that uneven face reflectance causes through defocus.
///
/// A blurred step whose height changes along the normal by `a` per px (a face brighter towards
/// the rim) has its derivative peak `2 (a / A) w^2` from the true edge, `A` the step and `w^2`
/// the peak's squared width (blur and probe kernel): the shifts grow as the blur squared. The
/// normal slope is not seen, but the tangential one is, in the edge strengths (proportional to
/// the local step) along the rim, and a smooth isotropic reflectance field has the same slope
/// statistics both ways. The bound is the first rim harmonic (what moves the centre) of the
/// shifts those tangential slopes would cause, or their RMS times `sqrt(2 SHAPE_CORRELATION)`
/// (the correlated-shape bound; the estimates' own noise, seen in the differences of shifts
/// `SLOPE_LAG` apart, removed), whichever is larger. `points`, `anomalies` and `strength` are in
/// site order; 0 with too few points. `scratch` is reused for the log strengths.
pub fn reflectance_bias(
    points: &[[f64; 2]],
    anomalies: &[f64],
    strength: &[f32],
    width2: f64,
    max_step_px: f64,
    scratch: &mut Vec<f64>,
) -> f64 {
    if points.len() < MIN_POINTS.max(2 * SLOPE_LAG) {
        return 0.0;
    }
    scratch.clear();
    // ln 0 = -inf marks a degenerate point
    scratch.extend(strength.iter().map(|s| f64::from(s.abs()).ln()));
    let log_strength = &scratch[..];
    // The shift the tangential slope between points i and i + SLOPE_LAG implies, and where.
    let shift = |i: usize| -> Option<(f64, f64)> {
        let j = i + SLOPE_LAG;
        let (dx, dy) = (points[j][0] - points[i][0], points[j][1] - points[i][1]);
        let d = (dx * dx + dy * dy).sqrt();
        let ratio = log_strength[j] - log_strength[i];
        // not across a gap, nor from a degenerate pair
        (d > 0.0 && d <= max_step_px * SLOPE_LAG as f64 && ratio.is_finite()).then(|| {
            (
                2.0 * width2 * ratio / d,
                0.5 * (anomalies[i] + anomalies[j]),
            )
        })
    };
    let (mut c, mut s, mut sq, mut n) = (0.0, 0.0, 0.0, 0usize);
    let (mut diff2, mut pairs) = (0.0, 0usize);
    // Each shift is computed once: `ahead[i % SLOPE_LAG]` holds shift(i) from step i - SLOPE_LAG.
    let mut ahead: [Option<(f64, f64)>; SLOPE_LAG] = std::array::from_fn(shift);
    let mut walk = AngleWalk::new(anomalies[0]);
    for i in 0..points.len() - SLOPE_LAG {
        let next = if i + 2 * SLOPE_LAG < points.len() {
            shift(i + SLOPE_LAG)
        } else {
            None
        };
        let current = std::mem::replace(&mut ahead[i % SLOPE_LAG], next);
        let Some((v, t)) = current else { continue };
        let (sin, cos) = walk.to(t);
        c += v * cos;
        s += v * sin;
        sq += v * v;
        n += 1;
        // Shifts SLOPE_LAG apart share no samples: their difference is the estimates' noise.
        if let Some((w, _)) = next {
            diff2 += (v - w).powi(2);
            pairs += 1;
        }
    }
    if n < MIN_POINTS || pairs == 0 {
        return 0.0;
    }
    let n = n as f64;
    let harmonic = 2.0 * c.hypot(s) / n;
    let rms = (sq / n - 0.5 * diff2 / pairs as f64).max(0.0).sqrt();
    harmonic.max(rms * (2.0 * SHAPE_CORRELATION).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::ellipse::{
        Ellipse, EllipseFit, FitOptions, fit_geometric, orthogonal_distance,
    };
    use crate::render::noise::Rng;

    fn residuals(fit: &EllipseFit, pts: &[[f64; 2]]) -> Vec<f64> {
        pts.iter()
            .map(|&q| orthogonal_distance(&fit.ellipse, q))
            .collect()
    }

    /// Points of a rim with a smooth shape error `shape` px and independent noise `noise` px.
    fn rim(shape: f64, noise: f64, seed: u64, gap: f64) -> (Vec<[f64; 2]>, Vec<f64>, Ellipse) {
        let e = Ellipse::new(200.0, 150.0, 120.0, 90.0, 0.4).unwrap();
        let mut rng = Rng::new(seed);
        let n = 660;
        let (mut pts, mut ts) = (Vec::new(), Vec::new());
        for i in 0..n {
            let t = 2.0 * PI * i as f64 / n as f64;
            if t < gap {
                continue;
            }
            let d = shape * ((5.0 * t).sin() + 0.5 * (3.0 * t + 1.0).cos()) + noise * rng.normal();
            let (p, nrm) = e.point_normal(t);
            pts.push([p[0] + d * nrm[0], p[1] + d * nrm[1]]);
            ts.push(t);
        }
        (pts, ts, e)
    }

    #[test]
    fn the_std_follows_the_noise_not_the_rim_shape() {
        let opts = FitOptions {
            robust: false,
            ..FitOptions::default()
        };
        let (mut xs, mut stds) = (Vec::new(), Vec::new());
        for seed in 0..60 {
            let (pts, ts, e) = rim(0.7, 0.05, seed, 0.0);
            let fit = fit_geometric(&pts, Some(&ts), &e, &opts).unwrap();
            let cal = calibrated(fit, &mut residuals(&fit, &pts), &ts, |_| true);
            assert!(cal.std[0] < 0.2 * fit.std[0]);
            assert_eq!(cal.bias_bound, [0.0; 5]);
            xs.push(cal.ellipse.xc);
            stds.push(cal.std[0]);
        }
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let scatter = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 59.0).sqrt();
        let reported = stds.iter().sum::<f64>() / stds.len() as f64;
        let ratio = reported / scatter;
        assert!((0.7..1.4).contains(&ratio), "reported/scatter = {ratio}");
    }

    #[test]
    fn a_rim_with_a_gap_reports_the_bias_its_shape_may_carry() {
        let (pts, ts, e) = rim(0.7, 0.05, 1, 0.6);
        let fit = fit_geometric(&pts, Some(&ts), &e, &FitOptions::default()).unwrap();
        let cal = calibrated(fit, &mut residuals(&fit, &pts), &ts, |_| true);
        let err = (cal.ellipse.xc - e.xc).hypot(cal.ellipse.yc - e.yc);
        let total = |i: usize| cal.std[i].hypot(cal.bias_bound[i]);
        assert!(
            err < 5.0 * total(0).hypot(total(1)),
            "{err} vs {:?} + {:?}",
            cal.std,
            cal.bias_bound
        );
        assert!(cal.bias_bound[0] > 3.0 * fit.std[0]);
        // the noise part stays the noise's: below the whole rim's plain least-squares std
        assert!(cal.std[0] < fit.std[0]);
        assert!((largest_gap(ts.iter().copied()) - 0.6).abs() < 0.02);
        assert_eq!(largest_gap([]), 2.0 * PI);
    }

    #[test]
    fn a_reflectance_gradient_bounds_the_centre_shift_it_causes_through_blur() {
        // Face reflectance 1 + g x: the normal slope g cos t shifts the edges by 2 g w^2 cos t,
        // the centre by 2 g w^2; the tangential slope (-g sin t) has the same first harmonic.
        let (r, g, width2) = (100.0, 0.003, 15.0);
        let n = 628;
        let (mut pts, mut ts, mut strength) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let t = 2.0 * PI * i as f64 / n as f64;
            pts.push([200.0 + r * t.cos(), 150.0 + r * t.sin()]);
            ts.push(t);
            strength.push((20.0 * (1.0 + g * r * t.cos())) as f32);
        }
        let bound = reflectance_bias(&pts, &ts, &strength, width2, 2.0, &mut Vec::new());
        let shift = 2.0 * g * width2;
        assert!((bound / shift - 1.0).abs() < 0.05, "{bound} vs {shift}");
        // a uniform face: no bound
        let flat = vec![20.0f32; n];
        assert!(reflectance_bias(&pts, &ts, &flat, width2, 2.0, &mut Vec::new()) < 1e-12);
    }
}
