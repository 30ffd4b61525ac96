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

use crate::features::ellipse::{AngleWalk, Ellipse, orthogonal_distance};

/// Consecutive points of one test (at 1 px spacing: 32 px of arc, sagitta ~1 px at a 120 px radius).
pub const WINDOW: usize = 32;
/// A window is straight when its points' RMS distance to their line is below this fraction of
/// that of the ellipse's arc through the same sites.
const STRAIGHTER: f64 = 0.5;

/// Running sums of points' coordinates and their products about an origin: a window's line fit
/// is the difference of two running sums (each window's own pass over its points was most of
/// the straight-run test's work).
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
}

impl Moments {
    fn add(self, [dx, dy]: [f64; 2]) -> Self {
        Self {
            n: self.n + 1.0,
            sx: self.sx + dx,
            sy: self.sy + dy,
            sxx: self.sxx + dx * dx,
            syy: self.syy + dy * dy,
            sxy: self.sxy + dx * dy,
        }
    }

    fn since(self, earlier: Self) -> Self {
        Self {
            n: self.n - earlier.n,
            sx: self.sx - earlier.sx,
            sy: self.sy - earlier.sy,
            sxx: self.sxx - earlier.sxx,
            syy: self.syy - earlier.syy,
            sxy: self.sxy - earlier.sxy,
        }
    }

    /// RMS distance of the points to their total-least-squares line (coordinates of a few
    /// hundred px: the sums lose ~1e-9 px^2 of the 0.002-0.1 px^2 the test compares).
    fn line_rms(self) -> f64 {
        let n = self.n;
        let (mx, my) = (self.sx / n, self.sy / n);
        let (cxx, cyy, cxy) = (
            self.sxx / n - mx * mx,
            self.syy / n - my * my,
            self.sxy / n - mx * my,
        );
        // Smallest eigenvalue of the 2x2 scatter matrix.
        let half_trace = 0.5 * (cxx + cyy);
        let smallest = half_trace - (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
        smallest.max(0.0).sqrt()
    }
}

/// `sums[k]` = the moments of points `0..k` of the `n` points `point(i)` about the first, the
/// sequence continued over the rim's start for `WINDOW` more (windows wrap around).
fn running_moments(sums: &mut Vec<Moments>, n: usize, mut point: impl FnMut(usize) -> [f64; 2]) {
    let origin = point(0);
    sums.clear();
    sums.push(Moments::default());
    let mut acc = Moments::default().add([0.0, 0.0]);
    sums.push(acc);
    for k in 1..n + WINDOW {
        let p = point(wrap(k, n));
        acc = acc.add([p[0] - origin[0], p[1] - origin[1]]);
        sums.push(acc);
    }
}

/// Index `k < 2 n` of a sequence of `n` continued over its start.
fn wrap(k: usize, n: usize) -> usize {
    if k >= n { k - n } else { k }
}

/// Reusable buffers of [`reject_straight_runs`] (the tracking step allocates nothing once warm).
#[derive(Debug, Default)]
pub struct Scratch {
    kept: Vec<usize>,
    /// Running moments of the kept points, and of the ellipse's points at their sites.
    point_sums: Vec<Moments>,
    arc_sums: Vec<Moments>,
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
    let Scratch {
        kept,
        point_sums,
        arc_sums,
        straight,
    } = scratch;
    kept.clear();
    kept.extend((0..points.len()).filter(|&i| keep[i]));
    let n = kept.len();
    if n < 4 * WINDOW {
        return 0;
    }
    running_moments(point_sums, n, |k| points[kept[k]]);
    let rotation = ellipse.theta.sin_cos();
    let mut walk = AngleWalk::new(anomalies[kept[0]]);
    running_moments(arc_sums, n, |k| {
        ellipse
            .point_normal_speed(walk.to(anomalies[kept[k]]), rotation)
            .0
    });
    straight.clear();
    straight.resize(n, false);
    for start in (0..n).step_by(WINDOW / 4) {
        let window = |sums: &[Moments]| sums[start + WINDOW].since(sums[start]).line_rms();
        if window(point_sums) < STRAIGHTER * window(arc_sums) {
            (start..start + WINDOW).for_each(|k| straight[wrap(k, n)] = true);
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

/// Points either side of the one [`trim_gap_ends`] tests whose distances it averages.
const WALK_HALF_WIDTH: usize = 2;

/// Arc length between two sites (px) beyond which the rim has a gap there.
const GAP_SITES: f64 = 3.0;

/// Clears `keep[i]` (the fit's inliers) for the points at the ends of a gap in the rim that
/// lie inside `ellipse` (the fit) by more than `tolerance` px, walking from each gap end until a
/// point is within it. Returns how many it cleared.
///
/// A jaw hiding a larger arc than the straight-run test sees cuts the rim with its edge at an
/// angle: next to each end of the gap the probes find that edge, up to the band's half-width
/// inside the rim, and the points nearest the rim are within the fit's robust cut-off. Which of
/// them the fit keeps then depends on the predicted contour (the band's reach into the jaw), so
/// the fit moved with its own past. The jaw's edge leaves the arc monotonically towards the
/// gap, a rim's irregularity does not, so trimming from the gap until the arc is met again
/// depends on the image alone. `points` are in site order, at eccentric anomalies `anomalies`
/// `spacing` px apart.
pub fn trim_gap_ends(
    points: &[[f64; 2]],
    anomalies: &[f64],
    ellipse: &Ellipse,
    spacing: f64,
    tolerance: f64,
    keep: &mut [bool],
    scratch: &mut Scratch,
) -> usize {
    let kept = &mut scratch.kept;
    kept.clear();
    kept.extend((0..points.len()).filter(|&i| keep[i]));
    let n = kept.len();
    if n < 4 * WINDOW {
        return 0;
    }
    let radius = (ellipse.a * ellipse.b).sqrt();
    let min_gap = GAP_SITES * spacing / radius;
    let two_pi = 2.0 * std::f64::consts::PI;
    // The jaw hides the rim: its edge lies inside. One point's distance is noisy (the rim's
    // shape and the edge noise, ~0.5 px RMS against a tolerance of ~0.8 px), so the walk reads the
    // mean over the points within WALK_HALF_WIDTH of it on the walk (clipped at the gap): one
    // point inside the tolerance by chance no longer stops it short of the jaw's edge.
    let leaves = |at: &dyn Fn(usize) -> usize, step: usize| {
        let first = step.saturating_sub(WALK_HALF_WIDTH);
        let last = step + WALK_HALF_WIDTH;
        let mean = (first..=last)
            .map(|s| orthogonal_distance(ellipse, points[at(s)]))
            .sum::<f64>()
            / (last - first + 1) as f64;
        mean < -tolerance
    };
    let mut cleared = 0;
    for k in 0..n {
        let (before, after) = (kept[k], kept[(k + 1) % n]);
        let gap = (anomalies[after] - anomalies[before]).rem_euclid(two_pi);
        if gap <= min_gap {
            continue;
        }
        let forward = |s: usize| kept[(k + 1 + s) % n];
        let backward = |s: usize| kept[(k + n - s % n) % n];
        // At most a window from each end: a jaw's edge leaves the band within it.
        for walk in [&forward as &dyn Fn(usize) -> usize, &backward] {
            for step in 0..WINDOW {
                let i = walk(step);
                if !keep[i] || !leaves(walk, step) {
                    break;
                }
                keep[i] = false;
                cleared += 1;
            }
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

    /// The rim of a 15 % gap as the 4 px band sees it: the chord's points only next to the gap's
    /// ends. Points, their anomalies in [0, 2 pi), the ellipse, and each point's distance inside.
    fn chord_in_band() -> (Vec<[f64; 2]>, Vec<f64>, Ellipse, Vec<f64>) {
        let (pts, ts, e, _) = rim_with_chord(0.15 * PI);
        let inside: Vec<f64> = pts.iter().map(|&q| -orthogonal_distance(&e, q)).collect();
        let in_band: Vec<usize> = (0..pts.len())
            .filter(|&i| ts[i].abs() >= 0.15 * PI || inside[i] < 4.0)
            .collect();
        (
            in_band.iter().map(|&i| pts[i]).collect(),
            in_band
                .iter()
                .map(|&i| ts[i].rem_euclid(2.0 * PI))
                .collect(),
            e,
            in_band.iter().map(|&i| inside[i]).collect(),
        )
    }

    #[test]
    fn one_jaw_point_near_the_arc_does_not_stop_the_trimming() {
        // One of the chord's points (3 px inside) moved onto the arc, as the edge noise may put
        // it: the points beyond it, still 1.5-2.5 px inside, go too.
        let (mut pts, ts, e, inside) = chord_in_band();
        let after_gap = |k: usize| ts[k] < 0.15 * PI;
        let moved = (0..pts.len())
            .filter(|&k| after_gap(k) && inside[k] < 3.0)
            .min_by(|&i, &j| ts[i].total_cmp(&ts[j]))
            .unwrap();
        pts[moved] = e.point_normal(ts[moved]).0;
        let mut keep = vec![true; pts.len()];
        let tolerance = 1.0;
        trim_gap_ends(
            &pts,
            &ts,
            &e,
            1.0,
            tolerance,
            &mut keep,
            &mut Scratch::default(),
        );
        let beyond: Vec<usize> = (0..pts.len())
            .filter(|&k| after_gap(k) && ts[k] > ts[moved] && inside[k] > 1.5 * tolerance)
            .collect();
        assert!(beyond.len() >= 3, "{beyond:?}");
        for k in beyond {
            assert!(!keep[k], "chord point {k} at {:.2} px kept", inside[k]);
        }
    }

    #[test]
    fn a_jaw_edge_at_the_ends_of_a_gap_is_trimmed_and_the_rim_is_not() {
        let (pts, ts, e, inside) = chord_in_band();
        let on_chord = |k: usize| (ts[k] - 2.0 * PI * (ts[k] > PI) as u8 as f64).abs() < 0.15 * PI;
        let mut keep = vec![true; pts.len()];
        let tolerance = 1.0;
        let cleared = trim_gap_ends(
            &pts,
            &ts,
            &e,
            1.0,
            tolerance,
            &mut keep,
            &mut Scratch::default(),
        );
        for k in 0..pts.len() {
            if on_chord(k) && inside[k] > tolerance {
                assert!(!keep[k], "chord point {k} at {:.2} px kept", inside[k]);
            }
            assert!(keep[k] || on_chord(k), "rim point {k} trimmed");
        }
        assert!(cleared >= 10, "{cleared}");
        // Without a gap nothing goes.
        let (pts, ts, e, _) = rim_with_chord(0.0);
        let mut keep = vec![true; pts.len()];
        assert_eq!(
            trim_gap_ends(
                &pts,
                &ts,
                &e,
                1.0,
                tolerance,
                &mut keep,
                &mut Scratch::default()
            ),
            0
        );
    }
}
