//! Edge location on 1-D profiles: the iterated triweight centroid of the first differences.

use super::*;

/// The centroid iteration stops once a step is below this (far below the noise of one point).
pub(super) const CENTROID_TOLERANCE_PX: f64 = 1e-5;
/// A Newton step below this leaves an error of about its square (quadratic convergence).
pub(super) const NEWTON_FINAL_STEP_PX: f64 = 1e-3;
pub(super) const MAX_CENTROID_ITERATIONS: usize = 6;

/// `x.floor()` as an integer, without the libm call (x is a pixel coordinate, far from overflow).
#[inline]
pub(super) fn floor(x: f64) -> isize {
    let i = x as isize;
    if (i as f64) > x { i - 1 } else { i }
}

/// Sigma of the first-difference profile of an edge with optical blur `blur`: the pixel box and
/// the differencing each add a variance of 1/12.
pub(super) fn profile_sigma(blur: f64) -> f64 {
    (blur * blur + 1.0 / 6.0).sqrt()
}

/// The triweight window `(1 - (x/R)^2)^3` of the edge centroid and its convergence factor.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    pub(super) radius: f64,
    pub(super) inv_radius: f64,
    /// Share of the offset that one centroid step leaves (for a Gaussian profile): `1 - kappa`
    /// is the expected slope of the centroid offset against the window position.
    pub(super) kappa: f64,
}

impl Window {
    pub(super) fn for_sigma(sigma_g: f64) -> Self {
        let sigma_w = (1.5 * sigma_g).max(1.2);
        Self {
            radius: 3.0 * sigma_w,
            inv_radius: 1.0 / (3.0 * sigma_w),
            kappa: sigma_g * sigma_g / (sigma_g * sigma_g + sigma_w * sigma_w),
        }
    }

    /// The weight at `x` and its derivative.
    #[inline]
    pub(super) fn weight_slope(&self, x: f64) -> (f64, f64) {
        let q = x * self.inv_radius;
        let s = 1.0 - q * q;
        if s > 0.0 {
            let s2 = s * s;
            (s2 * s, -6.0 * q * s2 * self.inv_radius)
        } else {
            (0.0, 0.0)
        }
    }

    /// The sigma of the profile from its windowed second moment (Gaussian approximation).
    pub(super) fn sigma_from_moment(&self, m2: f64) -> Option<f64> {
        let sw2 = (self.radius / 3.0).powi(2);
        (m2 > 0.0 && m2 < 0.9 * sw2).then(|| (m2 * sw2 / (sw2 - m2)).sqrt())
    }
}

/// One edge located on a profile.
pub(super) struct ProfileEdge {
    /// Sub-pixel position along the profile axis (full-image coordinate).
    pub(super) pos: f64,
    /// Grey-level step across the window (expected sign made positive).
    pub(super) step: f64,
    /// Windowed second moment and weight sum, for estimating the blur.
    pub(super) m2_num: f64,
    pub(super) weight: f64,
}

/// A reusable profile buffer: sign-corrected first differences at positions `start + i + 0.5`.
#[derive(Debug, Default)]
pub(super) struct Profile {
    pub(super) diffs: Vec<f64>,
}

impl Profile {
    /// Finds the edge on the profile along `axis` (0: along x, i.e. a row; 1: along y) at the
    /// fixed other coordinate `fixed`, within `predicted +- search`, rising by `sign`.
    #[expect(clippy::too_many_arguments)]
    pub(super) fn locate<T: Pixel>(
        &mut self,
        frame: &Frame<'_, T>,
        axis: usize,
        fixed: isize,
        predicted: f64,
        search: f64,
        sign: f64,
        window: &Window,
        min_step: f64,
    ) -> Option<ProfileEdge> {
        let reach = search + window.radius + 1.0;
        let start = floor(predicted - reach);
        let end = floor(predicted + reach) + 1;
        let (lo, hi) = frame.range(axis);
        let (flo, fhi) = frame.range(1 - axis);
        if start < lo || end >= hi || fixed < flo || fixed >= fhi {
            return None;
        }
        self.diffs.clear();
        if axis == 0 {
            let row = frame.row(fixed);
            let base = start - frame.x0;
            let mut prev = row[base as usize].to_f32();
            for &p in &row[base as usize + 1..=(end - frame.x0) as usize] {
                let cur = p.to_f32();
                self.diffs.push(sign * f64::from(cur - prev));
                prev = cur;
            }
        } else {
            let mut prev = frame.at(fixed, start);
            for i in start + 1..=end {
                let cur = frame.at(fixed, i);
                self.diffs.push(sign * f64::from(cur - prev));
                prev = cur;
            }
        }
        let n = self.diffs.len();
        // Coarse peak: largest 3-sample sum of differences inside the search band.
        let first = (floor(predicted - search - 0.5) + 1 - start).max(1) as usize;
        let last = ((floor(predicted + search - 0.5) - start) as usize).min(n - 2);
        let mut best = (f64::NEG_INFINITY, first);
        for i in first..=last {
            let s = self.diffs[i - 1] + self.diffs[i] + self.diffs[i + 1];
            if s > best.0 {
                best = (s, i);
            }
        }
        let origin = start as f64 + 0.5;
        // Start from the parabola through the peak: the centroid iteration then needs 1-3 steps.
        let (dm, d0, dp) = (
            self.diffs[best.1 - 1],
            self.diffs[best.1],
            self.diffs[best.1 + 1],
        );
        let curvature = dm - 2.0 * d0 + dp;
        let offset = if curvature < 0.0 {
            (0.5 * (dm - dp) / curvature).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let mut pos = origin + best.1 as f64 + offset;
        // Indices of the differences within the window around `pos`.
        let span = |pos: f64| {
            let a = (floor(pos - origin - window.radius) + 1).max(0) as usize;
            let b = (floor(pos - origin + window.radius) as usize).min(n - 1);
            (a, b)
        };
        let step_of = |pos: f64| -> f64 {
            let (a, b) = span(pos);
            self.diffs[a..=b].iter().sum()
        };
        if step_of(pos) < min_step {
            return None;
        }
        // Newton's method on the windowed centroid's offset from the window centre (the same
        // fixed point as plain centroid iteration, reached in ~3 steps instead of 6+).
        let (mut m1, mut m2, mut wsum) = (0.0, 0.0, 0.0);
        for _ in 0..MAX_CENTROID_ITERATIONS {
            let (a, b) = span(pos);
            (m1, m2, wsum) = (0.0, 0.0, 0.0);
            // Derivatives of m1 and wsum with respect to pos (x = sample - pos).
            let (mut dm1, mut dwsum) = (0.0, 0.0);
            let mut x = origin + a as f64 - pos;
            for d in &self.diffs[a..=b] {
                let (w, slope) = window.weight_slope(x);
                let (wd, sd) = (w * d, slope * d);
                wsum += wd;
                m1 += wd * x;
                m2 += wd * x * x;
                dwsum -= sd;
                dm1 -= sd * x + wd;
                x += 1.0;
            }
            if wsum <= 0.0 {
                return None;
            }
            let offset = m1 / wsum;
            let slope = (dm1 - offset * dwsum) / wsum;
            // Where the slope is implausible (far from the Gaussian profile's), a plain step.
            let expected = 1.0 - window.kappa;
            let newton = (-slope / expected - 1.0).abs() < 0.5;
            let shift = if newton {
                -offset / slope
            } else {
                offset / expected
            };
            pos += shift;
            if (pos - predicted).abs() > search + 1.0 {
                return None;
            }
            if shift.abs() < CENTROID_TOLERANCE_PX || (newton && shift.abs() < NEWTON_FINAL_STEP_PX)
            {
                break;
            }
        }
        Some(ProfileEdge {
            pos,
            step: step_of(pos),
            m2_num: m2 - m1 * m1 / wsum,
            weight: wsum,
        })
    }
}
