//! Straight occluder edges mistaken for the rim.
//!
//! A holder or gripper hiding a small arc of the rim leaves a straight edge (its jaw) as a chord
//! across that arc. While the chord's sagitta is below the search band (a few px: up to ~8 % of
//! the rim hidden) the probes find the jaw's edge instead of the missing rim, the fit keeps those
//! points (their residuals, up to the sagitta, are within the robust cut-off of a textured rim),
//! they pull the centre by ~0.1-0.2 px, and the rim looks whole, so the reported std does not
//! cover the bias. A rim, even an irregular one, is curved like its ellipse (a machined rim's
//! harmonics change the curvature by a few %): over [`WINDOW`] consecutive points a straight line
//! misses the ellipse's own arc by ~0.3 px RMS. A run of points that a line fits much better than
//! it fits the ellipse's arc through the same sites is the occluder's edge, not rim.

use crate::features::ellipse::Ellipse;

/// Consecutive points of one test (at 1 px spacing: 32 px of arc, sagitta ~1 px at a 120 px radius).
pub const WINDOW: usize = 32;
/// A window is straight when its points' RMS distance to their line is below this fraction of
/// that of the ellipse's arc through the same sites.
const STRAIGHTER: f64 = 0.5;

/// RMS distance of `pts` to their total-least-squares line.
fn line_rms(pts: impl Iterator<Item = [f64; 2]> + Clone) -> f64 {
    let n = pts.clone().count() as f64;
    let (mx, my) = pts
        .clone()
        .fold((0.0, 0.0), |(x, y), p| (x + p[0] / n, y + p[1] / n));
    let (sxx, syy, sxy) = pts.fold((0.0, 0.0, 0.0), |(a, b, c), p| {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        (a + dx * dx / n, b + dy * dy / n, c + dx * dy / n)
    });
    // Smallest eigenvalue of the 2x2 scatter matrix.
    let half_trace = 0.5 * (sxx + syy);
    let smallest = half_trace - (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    smallest.max(0.0).sqrt()
}

/// Reusable buffers of [`reject_straight_runs`] (the tracking step allocates nothing once warm).
#[derive(Debug, Default)]
pub struct Scratch {
    kept: Vec<usize>,
    straight: Vec<bool>,
}

/// Clears `keep[i]` for the points (in site order along the rim, measured at eccentric anomalies
/// `anomalies` of `ellipse`; `keep` = the fit's inliers) that lie on a straight run; returns how
/// many it cleared.
pub fn reject_straight_runs(
    points: &[[f64; 2]],
    anomalies: &[f64],
    ellipse: &Ellipse,
    keep: &mut [bool],
    scratch: &mut Scratch,
) -> usize {
    let Scratch { kept, straight } = scratch;
    kept.clear();
    kept.extend((0..points.len()).filter(|&i| keep[i]));
    let n = kept.len();
    if n < 4 * WINDOW {
        return 0;
    }
    straight.clear();
    straight.resize(n, false);
    // Windows wrap around the rim's start.
    for start in (0..n).step_by(WINDOW / 4) {
        let idx = (start..start + WINDOW).map(|k| kept[k % n]);
        let arc = line_rms(idx.clone().map(|i| ellipse.point_normal(anomalies[i]).0));
        if line_rms(idx.map(|i| points[i])) < STRAIGHTER * arc {
            (start..start + WINDOW).for_each(|k| straight[k % n] = true);
        }
    }
    let mut cleared = 0;
    for (k, &i) in kept.iter().enumerate() {
        if straight[k] {
            keep[i] = false;
            cleared += 1;
        }
    }
    cleared
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A rim with its arc |t| < half_angle replaced by the chord, sampled every ~1 px.
    fn rim_with_chord(half_angle: f64) -> (Vec<[f64; 2]>, Vec<f64>, Ellipse, usize) {
        let e = Ellipse::new(200.0, 150.0, 120.0, 90.0, 0.3).unwrap();
        let (mut pts, mut ts, mut on_chord) = (Vec::new(), Vec::new(), 0);
        let n = 660;
        let (p0, _) = e.point_normal(-half_angle);
        let (p1, _) = e.point_normal(half_angle);
        for i in 0..n {
            let t = 2.0 * PI * i as f64 / n as f64;
            let t = if t > PI { t - 2.0 * PI } else { t };
            let (p, nrm) = e.point_normal(t);
            let wobble =
                0.5 * (3.0 * t).sin() + 0.2 * (8.0 * t + 1.0).cos() + 0.03 * (37.0 * t).sin();
            let mut q = [p[0] + wobble * nrm[0], p[1] + wobble * nrm[1]];
            if t.abs() < half_angle {
                let f = (t + half_angle) / (2.0 * half_angle);
                q = [p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])];
                on_chord += 1;
            }
            pts.push(q);
            ts.push(t);
        }
        (pts, ts, e, on_chord)
    }

    #[test]
    fn a_chord_is_rejected_and_an_irregular_rim_is_not() {
        let (pts, ts, e, on_chord) = rim_with_chord(0.05 * PI);
        let mut keep = vec![true; pts.len()];
        let cleared = reject_straight_runs(&pts, &ts, &e, &mut keep, &mut Scratch::default());
        assert!(cleared >= on_chord / 2, "{cleared} of {on_chord}");
        assert!(cleared <= on_chord + WINDOW, "{cleared} of {on_chord}");
        let (pts, ts, e, _) = rim_with_chord(0.0);
        let mut keep = vec![true; pts.len()];
        assert_eq!(
            reject_straight_runs(&pts, &ts, &e, &mut keep, &mut Scratch::default()),
            0
        );
    }
}
