//! An adaptive gain in the style of ViSP's `vpAdaptiveGain`: high near the goal, lower far
//! from it, `lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf` of the error's size `x`.

use crate::error::{CoreError, CoreResult};

/// `lambda(x)` with `lambda(0) = at_zero`, `lambda(inf) = at_infinity` and `lambda'(0) = -slope`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveGain {
    at_zero: f64,
    at_infinity: f64,
    slope: f64,
}

impl AdaptiveGain {
    /// `at_zero >= at_infinity >= 0`, `slope >= 0` (per unit of `x`), all finite; equal gains
    /// make a constant.
    pub fn new(at_zero: f64, at_infinity: f64, slope: f64) -> CoreResult<Self> {
        if ![at_zero, at_infinity, slope].iter().all(|v| v.is_finite()) {
            return Err(CoreError::non_finite("adaptive gain"));
        }
        if !(at_infinity >= 0.0 && at_zero >= at_infinity && slope >= 0.0) {
            return Err(CoreError::value(
                "adaptive gain",
                format!(
                    "expected gain_at_zero >= gain_at_infinity >= 0 and slope_at_zero >= 0, got \
                     ({at_zero}, {at_infinity}, {slope})"
                ),
            ));
        }
        Ok(AdaptiveGain {
            at_zero,
            at_infinity,
            slope,
        })
    }

    /// The gain for an error of size `x >= 0`.
    pub fn value(&self, x: f64) -> f64 {
        let span = self.at_zero - self.at_infinity;
        if span == 0.0 {
            return self.at_zero;
        }
        span * (-self.slope * x / span).exp() + self.at_infinity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_runs_from_its_value_at_zero_to_its_value_far_away() {
        let g = AdaptiveGain::new(4.0, 0.4, 30.0).unwrap();
        assert_eq!(g.value(0.0), 4.0);
        assert!((g.value(1e3) - 0.4).abs() < 1e-12);
        let h = 1e-7;
        let slope = (g.value(h) - g.value(0.0)) / h;
        assert!((slope + 30.0).abs() < 1e-3, "{slope}");
        // (l0 - linf) / l0' is where the excess over linf has fallen to 1/e.
        assert!((g.value(3.6 / 30.0) - (0.4 + 3.6 / std::f64::consts::E)).abs() < 1e-12);
        assert_eq!(AdaptiveGain::new(1.0, 1.0, 5.0).unwrap().value(7.0), 1.0);
    }

    #[test]
    fn bad_schedules_are_refused() {
        assert!(
            AdaptiveGain::new(0.5, 1.0, 1.0).is_err(),
            "lower near the goal"
        );
        assert!(AdaptiveGain::new(1.0, -0.1, 1.0).is_err());
        assert!(AdaptiveGain::new(1.0, 0.1, -1.0).is_err());
        assert!(AdaptiveGain::new(f64::NAN, 0.1, 1.0).is_err());
    }
}
