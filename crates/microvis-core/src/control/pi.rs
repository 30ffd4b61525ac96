//! The incremental PI law of the paper (eq. 15) with diagonal gains:
//! `du(k) = Kp (e(k) - e(k-1)) + Ki e(k)`, `e(-1) = 0`, each component clamped to `+/-limit[i]`
//! (or the whole step scaled down until every component is within its limit, keeping its direction).

use crate::error::{CoreError, CoreResult, ensure_finite};

/// Largest number of axes a controller handles (6 hexapod axes, with room for extended tasks).
pub const MAX_DOF: usize = 16;

/// How `du` is clamped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Limit<'a> {
    /// No clamp.
    None,
    /// The same limit on every axis.
    Uniform(f64),
    /// One limit per axis (same length as the gains).
    PerAxis(&'a [f64]),
    /// One limit per axis, met by scaling the whole step down: `du` keeps the direction of the
    /// unclamped step (a velocity bound that does not bend the path), each component within its
    /// limit as with [`Limit::PerAxis`].
    Direction(&'a [f64]),
}

/// Incremental (velocity-form) PI controller. Fixed capacity, no allocation after construction.
#[derive(Debug, Clone, PartialEq)]
pub struct IncrementalPi {
    dof: usize,
    kp: [f64; MAX_DOF],
    ki: [f64; MAX_DOF],
    /// `f64::INFINITY` on every axis when there is no clamp.
    limit: [f64; MAX_DOF],
    clamped: bool,
    keep_direction: bool,
    previous_error: [f64; MAX_DOF],
    steps: u64,
}

impl IncrementalPi {
    /// Gains `kp`, `ki` of equal length 1..=MAX_DOF, finite; limits finite and > 0.
    pub fn new(kp: &[f64], ki: &[f64], limit: Limit<'_>) -> CoreResult<Self> {
        let dof = kp.len();
        if dof == 0 || dof > MAX_DOF {
            return Err(CoreError::shape(
                "kp",
                format!("1 to {MAX_DOF} gains"),
                format!("{dof}"),
            ));
        }
        if ki.len() != dof {
            return Err(CoreError::shape(
                "ki",
                format!("{dof} gains (as many as kp)"),
                format!("{}", ki.len()),
            ));
        }
        ensure_finite("kp", kp)?;
        ensure_finite("ki", ki)?;
        let mut limits = [f64::INFINITY; MAX_DOF];
        let clamped = match limit {
            Limit::None => false,
            Limit::Uniform(value) => {
                limits[..dof].fill(value);
                true
            }
            Limit::PerAxis(values) | Limit::Direction(values) => {
                if values.len() != dof {
                    return Err(CoreError::shape(
                        "limit",
                        format!("a scalar or {dof} limits (as many as kp)"),
                        format!("{}", values.len()),
                    ));
                }
                limits[..dof].copy_from_slice(values);
                true
            }
        };
        if clamped {
            ensure_finite("limit", &limits[..dof])?;
            if limits[..dof].iter().any(|&l| l <= 0.0) {
                return Err(CoreError::value("limit", "every limit must be > 0"));
            }
        }
        let mut pi = IncrementalPi {
            dof,
            kp: [0.0; MAX_DOF],
            ki: [0.0; MAX_DOF],
            limit: limits,
            clamped,
            keep_direction: matches!(limit, Limit::Direction(_)),
            previous_error: [0.0; MAX_DOF],
            steps: 0,
        };
        pi.kp[..dof].copy_from_slice(kp);
        pi.ki[..dof].copy_from_slice(ki);
        Ok(pi)
    }

    /// One control step: writes `du(k)` into `du` and remembers `e` as `e(k-1)`.
    /// On error (wrong length, non-finite `e`) the state is left unchanged.
    pub fn step(&mut self, e: &[f64], du: &mut [f64]) -> CoreResult<()> {
        self.step_scaled(e, du, 1.0)
    }

    /// [`Self::step`] with both gains multiplied by `scale` for this step (an adaptive gain),
    /// before the clamp.
    pub fn step_scaled(&mut self, e: &[f64], du: &mut [f64], scale: f64) -> CoreResult<()> {
        self.step_within(e, du, scale, 1.0)
    }

    /// [`Self::step_scaled`] with the limits times `reach` (> 0) for this step (e.g. the periods
    /// since the last step, for a velocity bound over the time that passed).
    pub fn step_within(
        &mut self,
        e: &[f64],
        du: &mut [f64],
        scale: f64,
        reach: f64,
    ) -> CoreResult<()> {
        let n = self.dof;
        if e.len() != n {
            return Err(CoreError::shape(
                "e",
                format!("{n} errors"),
                format!("{}", e.len()),
            ));
        }
        if du.len() != n {
            return Err(CoreError::shape(
                "out",
                format!("{n} elements"),
                format!("{}", du.len()),
            ));
        }
        if !(reach.is_finite() && reach > 0.0) {
            return Err(CoreError::value(
                "reach",
                format!("expected a finite value > 0, got {reach}"),
            ));
        }
        ensure_finite("e", e)?;
        for i in 0..n {
            du[i] = scale * (self.kp[i] * (e[i] - self.previous_error[i]) + self.ki[i] * e[i]);
        }
        if self.clamped && self.keep_direction {
            let over = (0..n)
                .map(|i| du[i].abs() / (self.limit[i] * reach))
                .fold(0.0, f64::max);
            if over > 1.0 {
                du[..n].iter_mut().for_each(|v| *v /= over);
            }
        } else if self.clamped {
            for (v, limit) in du[..n].iter_mut().zip(&self.limit) {
                // min/max order matches the plain-Python reference `min(max(du, -l), l)` exactly.
                *v = v.max(-limit * reach).min(limit * reach);
            }
        }
        if let Some(bad) = du.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::value(
                "e",
                format!("du[{bad}] overflowed to infinity; the error or gains are too large"),
            ));
        }
        self.previous_error[..n].copy_from_slice(e);
        self.steps += 1;
        Ok(())
    }

    /// Back to `e(-1) = 0` and zero steps.
    pub fn reset(&mut self) {
        self.previous_error = [0.0; MAX_DOF];
        self.steps = 0;
    }

    pub fn dof(&self) -> usize {
        self.dof
    }
    pub fn kp(&self) -> &[f64] {
        &self.kp[..self.dof]
    }
    pub fn ki(&self) -> &[f64] {
        &self.ki[..self.dof]
    }
    /// The per-axis clamp, or `None` when `du` is not clamped.
    pub fn limit(&self) -> Option<&[f64]> {
        self.clamped.then(|| &self.limit[..self.dof])
    }
    /// `e(k-1)`: the error given to the last successful step (zeros after construction/reset).
    pub fn previous_error(&self) -> &[f64] {
        &self.previous_error[..self.dof]
    }
    /// Successful steps since construction or the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(pi: &mut IncrementalPi, e: &[f64]) -> Vec<f64> {
        let mut du = vec![0.0; e.len()];
        pi.step(e, &mut du).unwrap();
        du
    }

    #[test]
    fn law_matches_hand_computed_sequence() {
        // kp = 0.5, ki = 0.25 on axis 0; kp = 2, ki = 1 on axis 1.
        let mut pi = IncrementalPi::new(&[0.5, 2.0], &[0.25, 1.0], Limit::None).unwrap();
        // k = 0: e(-1) = 0 -> du = kp e + ki e
        assert_eq!(run(&mut pi, &[1.0, -2.0]), vec![0.75, -6.0]);
        // k = 1: e = [0.5, -1]: 0.5*(0.5-1) + 0.25*0.5 = -0.125; 2*(-1+2) + 1*(-1) = 1
        assert_eq!(run(&mut pi, &[0.5, -1.0]), vec![-0.125, 1.0]);
        // k = 2: e = [0.5, 0]: 0 + 0.125; 2*(0+1) + 0 = 2
        assert_eq!(run(&mut pi, &[0.5, 0.0]), vec![0.125, 2.0]);
        assert_eq!(pi.steps(), 3);
        assert_eq!(pi.previous_error(), &[0.5, 0.0]);
    }

    #[test]
    fn a_direction_limit_scales_the_whole_step_and_keeps_its_direction() {
        let limits = [0.1, 1.0, 5.0];
        let mut pi = IncrementalPi::new(&[0.0; 3], &[1.0; 3], Limit::Direction(&limits)).unwrap();
        // the first component is 5x over its limit: everything is divided by 5
        let du = run(&mut pi, &[0.5, -3.0, 2.0]);
        assert_eq!(du, vec![0.1, -0.6, 0.4]);
        // within every limit: unchanged
        let mut pi = IncrementalPi::new(&[0.0; 3], &[1.0; 3], Limit::Direction(&limits)).unwrap();
        assert_eq!(run(&mut pi, &[0.05, -0.5, 2.0]), vec![0.05, -0.5, 2.0]);
        assert_eq!(pi.limit(), Some(&limits[..]));
    }

    #[test]
    fn reach_multiplies_the_limits_for_one_step() {
        let mut pi = IncrementalPi::new(&[0.0; 2], &[1.0; 2], Limit::PerAxis(&[0.1, 1.0])).unwrap();
        let mut du = [0.0; 2];
        pi.step_within(&[0.5, -3.0], &mut du, 1.0, 2.0).unwrap();
        assert_eq!(du, [0.2, -2.0]);
        let mut pi =
            IncrementalPi::new(&[0.0; 2], &[1.0; 2], Limit::Direction(&[0.1, 1.0])).unwrap();
        pi.step_within(&[0.5, -3.0], &mut du, 1.0, 2.0).unwrap();
        assert!(
            (du[0] - 0.2).abs() < 1e-15 && (du[1] + 1.2).abs() < 1e-15,
            "{du:?}"
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let err = pi.step_within(&[0.5, -3.0], &mut du, 1.0, bad).unwrap_err();
            assert!(err.to_string().starts_with("reach:"), "{err}");
        }
        assert_eq!(pi.steps(), 1, "a refused step changes nothing");
    }

    #[test]
    fn clamps_each_component_to_its_limit() {
        let mut pi = IncrementalPi::new(
            &[1.0, 1.0, 1.0],
            &[0.0; 3],
            Limit::PerAxis(&[0.1, 1.0, 5.0]),
        )
        .unwrap();
        assert_eq!(run(&mut pi, &[0.5, -3.0, 2.0]), vec![0.1, -1.0, 2.0]);
        let mut uniform = IncrementalPi::new(&[1.0, 1.0], &[0.0; 2], Limit::Uniform(0.2)).unwrap();
        assert_eq!(run(&mut uniform, &[-1.0, 0.1]), vec![-0.2, 0.1]);
        assert_eq!(uniform.limit(), Some(&[0.2, 0.2][..]));
    }

    #[test]
    fn reset_restores_zero_previous_error() {
        let mut pi = IncrementalPi::new(&[1.0], &[0.5], Limit::None).unwrap();
        let first = run(&mut pi, &[2.0]);
        run(&mut pi, &[3.0]);
        pi.reset();
        assert_eq!(pi.steps(), 0);
        assert_eq!(run(&mut pi, &[2.0]), first);
    }

    #[test]
    fn refuses_bad_arguments_by_name() {
        let name = |r: CoreResult<IncrementalPi>| r.unwrap_err().to_string();
        assert!(name(IncrementalPi::new(&[], &[], Limit::None)).starts_with("kp:"));
        assert!(name(IncrementalPi::new(&[1.0; 17], &[1.0; 17], Limit::None)).starts_with("kp:"));
        assert!(name(IncrementalPi::new(&[1.0], &[1.0, 2.0], Limit::None)).starts_with("ki:"));
        assert!(name(IncrementalPi::new(&[f64::NAN], &[1.0], Limit::None)).starts_with("kp:"));
        assert!(name(IncrementalPi::new(&[1.0], &[f64::INFINITY], Limit::None)).starts_with("ki:"));
        assert!(
            name(IncrementalPi::new(&[1.0], &[1.0], Limit::Uniform(0.0))).starts_with("limit:")
        );
        assert!(
            name(IncrementalPi::new(
                &[1.0],
                &[1.0],
                Limit::PerAxis(&[1.0, 2.0])
            ))
            .starts_with("limit:")
        );
        assert!(
            name(IncrementalPi::new(&[1.0], &[1.0], Limit::Uniform(f64::NAN)))
                .starts_with("limit:")
        );
    }

    #[test]
    fn failed_step_leaves_state_unchanged() {
        let mut pi = IncrementalPi::new(&[1.0, 1.0], &[1.0, 1.0], Limit::None).unwrap();
        run(&mut pi, &[1.0, 2.0]);
        let before = pi.clone();
        let mut du = [0.0; 2];
        assert!(
            pi.step(&[1.0], &mut du[..1])
                .unwrap_err()
                .to_string()
                .starts_with("e:")
        );
        assert!(
            pi.step(&[f64::NAN, 0.0], &mut du)
                .unwrap_err()
                .to_string()
                .starts_with("e:")
        );
        assert!(pi.step(&[f64::MAX, 0.0], &mut du).is_err());
        assert_eq!(pi, before);
    }
}
