//! Ellipses and circles from edge points: Taubin's algebraic fit, refined by robust orthogonal
//! distance (geometric) fitting with the curvature bias of blurred edges in the model.
//!
//! **Convention** (docs/conventions.md): `Ellipse { xc, yc, a, b, theta }`, centre in px, semi-axes
//! `a >= b`, `theta` = angle of the major axis from +x towards +y, radians, in `(-pi/2, pi/2]`.
//!
//! **Curvature bias.** A blurred curved edge (gradient peak or 50 % level) sits inward of the
//! true contour by `sigma_e^2 kappa / 2` along the normal (`sigma_e^2` = optical blur^2 + the
//! pixel box's 1/12, `kappa` the local curvature). The geometric fit models that shift per point
//! (`bias_variance` = `sigma_e^2`), so the semi-axes come out unbiased on full contours and arcs.
//!
//! **Robust weights.** Tukey's biweight on the orthogonal residuals, scaled by the MAD with a
//! floor (sub-pixel edge points scatter by ~0.02-0.1 px; a smaller floor would let a perfect fit
//! reject good points), then, once that has converged, plain least squares over the points
//! inside Tukey's cut-off: a machined rim deviates smoothly from the ellipse (0.6 px RMS for a
//! 2 um irregularity at 322 px/mm), and graded weights that follow those deviations pull the
//! centre by a large fraction of them (0.35 px measured); 0/1 weights keep it unbiased while
//! still rejecting outliers (beyond a wider cut-off, see `TRIM_C`).
//!
//! **Parameters of the refinement.** Gauss-Newton runs on `(xc, yc, m, c, s)`: the mean
//! semi-axis `m = (a + b) / 2` and the second harmonic `(c, s) = (a - b) / 2 (cos 2 theta,
//! sin 2 theta)`. Unlike `(a, b, theta)` these stay regular at a circle: near one the axis angle
//! is almost unobservable, and steps in `(a - b, theta)` flipped the sign of `a - b` from one
//! iteration to the next without converging (an irregular rim with `a - b = 1 px` came out with
//! `a - b = 0.16 px`, the angle 46 degrees off and a higher residual than the truth's).
//!
//! **Divergence guards.** Each Gauss-Newton step is bounded per parameter, and a geometric fit
//! whose result is not consistent with its start (centre or axes moved by more than the size,
//! residual a sizeable fraction of the minor axis) is retried from Taubin's solution of the same
//! points, then refused with an error that says what diverged.

use crate::error::{CoreError, CoreResult};
use nalgebra::{Matrix5, SMatrix, SVector, Vector5};
use std::cell::Cell;
use std::f64::consts::{FRAC_PI_2, PI};

const TUKEY_C: f64 = 4.685;
/// Cut-off of the 0/1 phase, robust sigmas: wider than Tukey's so that the deepest dents of a
/// smooth rim irregularity (2.9 sigma for the scene's rim) stay in, gross outliers still out.
const TRIM_C: f64 = 7.0;
const MIN_ROBUST_SCALE_PX: f64 = 0.02;
const MAX_ITERATIONS: usize = 30;
/// Converged when no parameter moves more than this (px or rad): far below any accuracy.
const STEP_TOLERANCE: f64 = 1e-5;
/// Largest last step accepted from a fit stopped by the iteration cap, px or rad: a fifth of the
/// centre's accuracy goal; a fit still moving more than this is oscillating, not converging.
const MAX_UNSETTLED_STEP: f64 = 1e-3;
/// Step below which the Tukey phase hands over to the 0/1 phase, px or rad.
const TUKEY_PHASE_TOLERANCE: f64 = 1e-2;
/// Iterations of the 0/1 phase after which its inlier set is kept as it is: a point at the
/// cut-off can flip in and out at every step, and the fit with it (3e-3 px to and fro for 30
/// iterations on a dusty, textured face); either set is as good, the fit of a fixed one converges.
const FROZEN_TRIM_AFTER: usize = 10;
/// Largest inlier RMS residual of a geometric fit, as a fraction of the minor semi-axis: beyond
/// it the points are not an ellipse (or the fit ran away), whatever the caller accepts.
const MAX_RMS_FRACTION_OF_B: f64 = 0.1;
/// Smallest `(a - b) / 2` the refinement's chain rule divides by, px: below it the direction of
/// the (then negligible) second harmonic is taken along `c`.
const MIN_HALF_DIFFERENCE_PX: f64 = 1e-9;

/// Largest angle step [`AngleWalk`] and the foot-point Newton take by series rather than
/// `sin_cos`: the series' error, dt^7 / 5040, is 2e-13 there.
const SERIES_STEP_RAD: f64 = 0.05;

/// `(sin, cos)` of the angle of `(s, c)` plus `dt` (`|dt| <= SERIES_STEP_RAD`), by the
/// angle-addition rule with 6th-order series: a dozen operations where `sin_cos` costs ~130
/// instructions (it was a tenth of a tracking update).
#[inline]
fn rotate_small((s, c): (f64, f64), dt: f64) -> (f64, f64) {
    let d2 = dt * dt;
    // multiplications by the constants' reciprocals: no divisions in the hot path
    let s1 = dt * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)));
    let c1 = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
    (s * c1 + c * s1, c * c1 - s * s1)
}

/// `sin_cos` along a sequence of angles that mostly move by small steps (the sites along a
/// contour): a small step rotates the last value ([`rotate_small`]), a large one computes it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AngleWalk {
    t: f64,
    sin_cos: (f64, f64),
}

impl AngleWalk {
    pub(crate) fn new(t: f64) -> Self {
        Self {
            t,
            sin_cos: t.sin_cos(),
        }
    }

    /// `t.sin_cos()`, to ~1e-13 per step taken (the steps' errors add: ~1e-11 after a contour).
    #[inline]
    pub(crate) fn to(&mut self, t: f64) -> (f64, f64) {
        let dt = t - self.t;
        self.sin_cos = if dt.abs() <= SERIES_STEP_RAD {
            rotate_small(self.sin_cos, dt)
        } else {
            t.sin_cos()
        };
        self.t = t;
        self.sin_cos
    }
}

/// An ellipse in the project convention (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipse {
    pub xc: f64,
    pub yc: f64,
    pub a: f64,
    pub b: f64,
    pub theta: f64,
}

/// Wraps an axis angle into `(-pi/2, pi/2]`.
fn wrap_axis_angle(theta: f64) -> f64 {
    let t = theta.rem_euclid(PI); // [0, pi)
    if t > FRAC_PI_2 { t - PI } else { t }
}

impl Ellipse {
    /// Normalises the semi-axes (`a >= b`, swapping and turning by 90 degrees) and the angle.
    pub fn new(xc: f64, yc: f64, a: f64, b: f64, theta: f64) -> CoreResult<Self> {
        crate::error::ensure_finite("ellipse", &[xc, yc, a, b, theta])?;
        if a <= 0.0 || b <= 0.0 {
            return Err(CoreError::value(
                "ellipse",
                format!("semi-axes must be positive, got a={a}, b={b}"),
            ));
        }
        let (a, b, theta) = if a >= b {
            (a, b, theta)
        } else {
            (b, a, theta + FRAC_PI_2)
        };
        Ok(Self {
            xc,
            yc,
            a,
            b,
            theta: wrap_axis_angle(theta),
        })
    }

    pub fn to_array(&self) -> [f64; 5] {
        [self.xc, self.yc, self.a, self.b, self.theta]
    }

    /// The point at eccentric anomaly `t` and the outward unit normal there.
    pub fn point_normal(&self, t: f64) -> ([f64; 2], [f64; 2]) {
        let (p, n, _) = self.point_normal_speed(t.sin_cos(), self.theta.sin_cos());
        (p, n)
    }

    /// As [`Self::point_normal`] from the anomaly's `(sin, cos)` and the axis angle's
    /// `theta.sin_cos()` (loops over the contour compute the latter once), with the arc length
    /// per unit anomaly, `|d point / dt|`.
    #[inline]
    pub fn point_normal_speed(
        &self,
        (st, ct): (f64, f64),
        (s, c): (f64, f64),
    ) -> ([f64; 2], [f64; 2], f64) {
        let (u, v) = (self.a * ct, self.b * st);
        // The unnormalised normal is the tangent turned by 90 degrees: its length is the speed.
        let (nu, nv) = (self.b * ct, self.a * st);
        let speed = (nu * nu + nv * nv).sqrt();
        (
            [self.xc + c * u - s * v, self.yc + s * u + c * v],
            [(c * nu - s * nv) / speed, (s * nu + c * nv) / speed],
            speed,
        )
    }

    /// Ramanujan's second approximation of the perimeter.
    pub fn perimeter(&self) -> f64 {
        let h = ((self.a - self.b) / (self.a + self.b)).powi(2);
        PI * (self.a + self.b) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt()))
    }
}

/// A fit with its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipseFit {
    pub ellipse: Ellipse,
    /// Standard deviations of `(xc, yc, a, b, theta)` from the image noise: the scatter over
    /// repeated frames of a static part.
    pub std: [f64; 5],
    /// Covariance of `(xc, yc, a, b, theta)` from the image noise.
    pub cov: [[f64; 5]; 5],
    /// One-sigma bound on the systematic error of `(xc, yc, a, b, theta)` that a gap in the rim
    /// (occlusion, image border) lets the rim's shape error cause, and for the centre the edge
    /// shift uneven face reflectance causes through defocus; zeros for a whole, sharp, evenly lit
    /// rim (see [`crate::features::noise_scale`]). A frame-to-frame constant, not noise: the total
    /// uncertainty of a parameter is `hypot(std, bias_bound)`.
    pub bias_bound: [f64; 5],
    /// Points with a non-zero robust weight.
    pub inliers: usize,
    /// RMS orthogonal residual of the inliers, px.
    pub rms_px: f64,
    /// Optical blur sigma of the rim measured from its edge profiles, px (NaN for a fit of
    /// given points); see [`crate::features::focus::MAX_TRUSTED_BLUR_PX`].
    pub blur_px: f64,
}

/// How [`fit_points`] models and weighs the points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    /// `sigma_e^2` (px^2) of the curvature-bias model; 0 for points that lie on the contour.
    pub bias_variance: f64,
    /// Tukey weights (true) or plain least squares.
    pub robust: bool,
    /// Factor on the covariance for correlated points (1 for independent points).
    pub variance_inflation: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            bias_variance: 0.0,
            robust: true,
            variance_inflation: 1.0,
        }
    }
}

fn check_points(points: &[[f64; 2]], min: usize) -> CoreResult<()> {
    if points.len() < min {
        return Err(CoreError::value(
            "points",
            format!("need at least {min} points, got {}", points.len()),
        ));
    }
    if points
        .iter()
        .any(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(CoreError::non_finite("points"));
    }
    Ok(())
}

/// Centroid and RMS radius (for conditioning); an error when the points coincide.
fn normalisation(points: &[[f64; 2]]) -> CoreResult<(f64, f64, f64)> {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let s = (points
        .iter()
        .map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    if s.is_nan() || s <= 1e-9 * (mx.abs() + my.abs()).max(1.0) {
        return Err(CoreError::value("points", "all points coincide"));
    }
    Ok((mx, my, s))
}

fn degenerate() -> CoreError {
    CoreError::value(
        "points",
        "do not determine an ellipse (collinear, or the best conic is not an ellipse)",
    )
}

/// Taubin's algebraic fit (the gradient-weighted normalisation; nearly unbiased), in centred
/// and scaled f64 coordinates, deterministic.
pub fn fit_algebraic(points: &[[f64; 2]]) -> CoreResult<Ellipse> {
    check_points(points, 5)?;
    let (mx, my, s) = normalisation(points)?;
    let n = points.len() as f64;
    let lift = |p: &[f64; 2]| {
        let (u, v) = ((p[0] - mx) / s, (p[1] - my) / s);
        (u, v, Vector5::new(u * u, u * v, v * v, u, v))
    };
    let mean: Vector5<f64> = points.iter().map(|p| lift(p).2).sum::<Vector5<f64>>() / n;
    let mut m = Matrix5::zeros();
    let mut nn = Matrix5::zeros();
    for p in points {
        let (u, v, z) = lift(p);
        let d = z - mean;
        m += d * d.transpose();
        let zu = Vector5::new(2.0 * u, v, 0.0, 1.0, 0.0);
        let zv = Vector5::new(0.0, u, 2.0 * v, 0.0, 1.0);
        nn += zu * zu.transpose() + zv * zv.transpose();
    }
    m /= n;
    nn /= n;
    // M theta = lambda N theta, N positive definite: whiten with N's Cholesky factor.
    let chol = nn.cholesky().ok_or_else(degenerate)?;
    let l_inv = chol.l().try_inverse().ok_or_else(degenerate)?;
    let k = l_inv * m * l_inv.transpose();
    let eig = (0.5 * (k + k.transpose())).symmetric_eigen();
    let imin = eig.eigenvalues.imin();
    let theta = l_inv.transpose() * eig.eigenvectors.column(imin);
    let f = -mean.dot(&theta);
    let e = conic_to_ellipse([theta[0], theta[1], theta[2], theta[3], theta[4], f])
        .ok_or_else(degenerate)?;
    Ellipse::new(mx + s * e.xc, my + s * e.yc, s * e.a, s * e.b, e.theta)
}

/// The ellipse of the conic `A x^2 + B xy + C y^2 + D x + E y + F = 0`, if it is one.
fn conic_to_ellipse(q: [f64; 6]) -> Option<Ellipse> {
    let [a, b, c, d, e, f] = q;
    let det = 4.0 * a * c - b * b;
    if det <= 1e-12 * (a * a + b * b + c * c) {
        return None;
    }
    let xc = (b * e - 2.0 * c * d) / det;
    let yc = (b * d - 2.0 * a * e) / det;
    let f0 = f + 0.5 * (d * xc + e * yc);
    let phi = 0.5 * b.atan2(a - c);
    let (sp, cp) = phi.sin_cos();
    let q1 = a * cp * cp + b * cp * sp + c * sp * sp;
    let q2 = a * sp * sp - b * cp * sp + c * cp * cp;
    let (r1, r2) = (-f0 / q1, -f0 / q2);
    if !(r1 > 0.0 && r2 > 0.0) {
        return None;
    }
    Ellipse::new(xc, yc, r1.sqrt(), r2.sqrt(), phi).ok()
}

/// Reusable buffers of [`robust_gauss_newton`] (one entry per point).
#[derive(Debug, Default)]
struct GaussNewtonScratch<const P: usize> {
    weights: Vec<f64>,
    abs_res: Vec<f64>,
    rows: Vec<(f64, SVector<f64, P>)>,
}

/// Weighted Gauss-Newton with Tukey IRLS over `P` parameters. `prepare(params)` runs once per
/// iteration (what all points share); `residual(prepared, i)` returns the residual of point `i`
/// and its gradient. Returns the parameters, the covariance, the inlier
/// count and the inlier RMS.
/// `max_step(params)` bounds each parameter's step (the step is clamped component-wise);
/// `damping[k]` (per unit weight) is added to the normal equations' diagonal while iterating
/// (Levenberg's damping of a nearly unobservable parameter; it does not move the solution).
#[expect(clippy::too_many_arguments)]
fn robust_gauss_newton<const P: usize, C>(
    mut params: SVector<f64, P>,
    n: usize,
    robust: bool,
    variance_inflation: f64,
    damping: SVector<f64, P>,
    prepare: impl Fn(&SVector<f64, P>) -> C,
    residual: impl Fn(&C, usize) -> (f64, SVector<f64, P>),
    max_step: impl Fn(&SVector<f64, P>) -> SVector<f64, P>,
    scratch: &mut GaussNewtonScratch<P>,
) -> CoreResult<(SVector<f64, P>, SMatrix<f64, P, P>, usize, f64)> {
    let GaussNewtonScratch {
        weights,
        abs_res,
        rows,
    } = scratch;
    weights.clear();
    weights.resize(n, 1.0);
    abs_res.clear();
    abs_res.resize(n, 0.0);
    rows.clear();
    rows.resize(n, (0.0, SVector::<f64, P>::zeros()));
    let tukey = |r: f64, c: f64| {
        if r.abs() < c {
            (1.0 - (r / c).powi(2)).powi(2)
        } else {
            0.0
        }
    };
    // Normal equations and residual sums of the last iteration: the covariance uses them (the
    // final step is below STEP_TOLERANCE, so re-evaluating would change nothing).
    let mut h = SMatrix::<f64, P, P>::zeros();
    let (mut sw, mut swr2, mut inliers, mut sr2) = (0.0, 0.0, 0usize, 0.0);
    // Tukey's graded weights first, then 0/1 weights inside the cut-off (module documentation).
    let mut trimmed = false;
    let mut phase_start = 0;
    // The final phase's last step: a fit stopped by the iteration cap while still moving is refused.
    let mut unsettled = 0.0f64;
    for iteration in 0..2 * MAX_ITERATIONS {
        let prepared = prepare(&params);
        for (i, row) in rows.iter_mut().enumerate() {
            *row = residual(&prepared, i);
        }
        // Robust scale from the current residuals (MAD, floored); a 0/1 set kept past
        // FROZEN_TRIM_AFTER.
        let frozen = trimmed && iteration - phase_start >= FROZEN_TRIM_AFTER;
        if robust && !frozen {
            for (a, row) in abs_res.iter_mut().zip(rows.iter()) {
                *a = row.0.abs();
            }
            let mad = *abs_res.select_nth_unstable_by(n / 2, f64::total_cmp).1;
            let sigma = (1.4826 * mad).max(MIN_ROBUST_SCALE_PX);
            for (w, row) in weights.iter_mut().zip(rows.iter()) {
                *w = if trimmed {
                    f64::from(u8::from(row.0.abs() < TRIM_C * sigma))
                } else {
                    tukey(row.0, TUKEY_C * sigma)
                };
            }
        }
        h = SMatrix::<f64, P, P>::zeros();
        let mut g = SVector::<f64, P>::zeros();
        (sw, swr2, inliers, sr2) = (0.0, 0.0, 0, 0.0);
        for (&w, (r, j)) in weights.iter().zip(rows.iter()) {
            if w > 0.0 {
                // Lower triangle only (symmetric): half the multiplications of j j^T.
                h.syger(w, j, j, 1.0);
                g += (w * r) * j;
                sw += w;
                swr2 += w * r * r;
                inliers += 1;
                sr2 += r * r;
            }
        }
        h.fill_upper_triangle_with_lower_triangle();
        // A tiny ridge keeps a circle's undetermined angle from making H singular.
        let ridge = 1e-12 * h.trace().max(1e-300);
        for k in 0..P {
            h[(k, k)] += ridge;
        }
        if inliers <= P {
            break;
        }
        let mut damped = h;
        for k in 0..P {
            damped[(k, k)] += damping[k] * sw;
        }
        let mut step = damped
            .cholesky()
            .ok_or_else(|| {
                CoreError::NotConverged("ellipse fit: singular normal equations".into())
            })?
            .solve(&(-g));
        let bound = max_step(&params);
        for (s, &m) in step.iter_mut().zip(bound.iter()) {
            *s = s.clamp(-m, m);
        }
        params += step;
        if !params.iter().all(|v| v.is_finite()) {
            return Err(CoreError::NotConverged("ellipse fit diverged".into()));
        }
        let largest = step.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        let phase_done = if trimmed || !robust {
            largest < STEP_TOLERANCE
        } else {
            // Tukey's phase only has to bring the points near their final residuals (a start
            // that close already, e.g. a tracked prediction, needs a single step).
            largest < TUKEY_PHASE_TOLERANCE
        };
        if phase_done || iteration + 1 - phase_start >= MAX_ITERATIONS {
            if !robust || trimmed {
                unsettled = if phase_done { 0.0 } else { largest };
                break;
            }
            (trimmed, phase_start) = (true, iteration + 1);
        }
    }
    if inliers <= P {
        return Err(CoreError::value(
            "points",
            format!("only {inliers} points support the fit, need more than {P}"),
        ));
    }
    if unsettled > MAX_UNSETTLED_STEP {
        return Err(CoreError::NotConverged(format!(
            "ellipse fit still moving by {unsettled:.2e} (px or rad) after {MAX_ITERATIONS} iterations"
        )));
    }
    let s2 = swr2 / (sw * (inliers - P) as f64 / inliers as f64);
    let cov = h
        .try_inverse()
        .ok_or_else(|| CoreError::NotConverged("ellipse fit: singular covariance".into()))?
        * (s2 * variance_inflation);
    Ok((params, cov, inliers, (sr2 / inliers as f64).sqrt()))
}

/// A foot point's eccentric anomaly with its sine and cosine (NaN: not known yet), and the axis
/// angle of the ellipse frame it is measured in.
#[derive(Clone, Copy, Debug)]
struct Foot {
    t: f64,
    st: f64,
    ct: f64,
    theta: f64,
}

/// Axis-angle change below which a foot point is reused as it is (Newton absorbs the error).
const FOOT_REUSE_RAD: f64 = 1e-3;

impl Foot {
    const UNKNOWN: Foot = Foot {
        t: f64::NAN,
        st: f64::NAN,
        ct: f64::NAN,
        theta: f64::NAN,
    };

    /// The foot at anomaly `t`, whose `(sin, cos)` are `(st, ct)`, in the frame of axis angle
    /// `theta`.
    fn new(t: f64, (st, ct): (f64, f64), theta: f64) -> Self {
        Self { t, st, ct, theta }
    }

    fn at(t: f64, theta: f64) -> Self {
        Self::new(t, t.sin_cos(), theta)
    }

    /// The guess for a frame of axis angle `theta`: the same direction in the image (a
    /// near-circle's axis angle may turn by up to 90 degrees between iterations).
    fn in_frame(self, theta: f64) -> Self {
        let turn = theta - self.theta;
        if turn.abs() < FOOT_REUSE_RAD {
            self
        } else if turn.abs() <= SERIES_STEP_RAD {
            Self::new(
                self.t - turn,
                rotate_small((self.st, self.ct), -turn),
                theta,
            )
        } else {
            Self::at(self.t - turn, theta)
        }
    }
}

/// Reusable buffers of a geometric ellipse fit ([`fit_geometric_reusing`]): a tracker keeps one
/// so that its steps allocate nothing once the buffers have grown to the number of points.
#[derive(Debug, Default)]
pub struct FitScratch {
    /// Each point's foot point, carried from one iteration to the next.
    feet: Vec<Cell<Foot>>,
    solver: GaussNewtonScratch<5>,
}

impl FitScratch {
    /// Whether each point of the last fit supports it (its final robust weight is not zero).
    pub fn supports(&self, i: usize) -> bool {
        self.solver.weights.get(i).is_some_and(|&w| w > 0.0)
    }
    /// The residual of each point in the last fit's final iteration, px: its orthogonal
    /// distance with the curvature-bias shift (smooth along the rim), at parameters within the
    /// step tolerance of the result.
    pub fn residuals(&self) -> impl ExactSizeIterator<Item = f64> + '_ {
        self.solver.rows.iter().map(|row| row.0)
    }
}

/// Foot point of `(u, v)` (ellipse frame) on the ellipse of semi-axes `a, b`: the eccentric
/// anomaly, by Newton's method on the orthogonality condition from `guess` (the previous
/// iteration's foot point, whose sine and cosine are reused) or, when that is unknown, from the
/// radial guess.
fn foot_anomaly(a: f64, b: f64, u: f64, v: f64, guess: Foot) -> Foot {
    let Foot {
        mut t,
        mut st,
        mut ct,
        theta,
    } = if guess.t.is_finite() {
        guess
    } else {
        Foot::at((a * v).atan2(b * u), guess.theta)
    };
    let d = a * a - b * b;
    for _ in 0..8 {
        let f = d * st * ct - u * a * st + v * b * ct;
        let df = d * (ct * ct - st * st) - u * a * ct - v * b * st;
        if df.abs() < 1e-300 {
            break;
        }
        let dt = f / df;
        t -= dt;
        // A step from a nearby guess rotates (sin, cos): no sin_cos per point in the hot path of
        // every fit.
        if dt.abs() <= SERIES_STEP_RAD {
            (st, ct) = rotate_small((st, ct), -dt);
            if dt.abs() < 1e-9 {
                break;
            }
        } else {
            (st, ct) = t.sin_cos();
        }
    }
    Foot::new(t, (st, ct), theta)
}

/// Signed orthogonal residual (outward positive, with the curvature-bias shift) of a point and
/// its gradient with respect to `(xc, yc, a, b, theta)`; `(s, c)` = `theta.sin_cos()`.
fn ellipse_residual(
    p: &Vector5<f64>,
    (s, c): (f64, f64),
    q: [f64; 2],
    bias_variance: f64,
    foot: &Cell<Foot>,
) -> (f64, Vector5<f64>) {
    let (xc, yc, a, b, th) = (p[0], p[1], p[2].abs(), p[3].abs(), p[4]);
    let (dx, dy) = (q[0] - xc, q[1] - yc);
    let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
    let found = foot_anomaly(a, b, u, v, foot.get().in_frame(th));
    foot.set(found);
    let (st, ct) = (found.st, found.ct);
    let (eu, ev) = (a * ct, b * st);
    let (mut nu, mut nv) = (b * ct, a * st);
    // one division for the unit normal and the curvature (this chain of square root and
    // divisions bounds the fit's speed)
    let inverse_norm = 1.0 / (nu * nu + nv * nv).sqrt();
    nu *= inverse_norm;
    nv *= inverse_norm;
    let dist = nu * (u - eu) + nv * (v - ev);
    let kappa = a * b * inverse_norm.powi(3);
    let r = dist + 0.5 * bias_variance * kappa;
    let (nx, ny) = (c * nu - s * nv, s * nu + c * nv);
    let grad = Vector5::new(-nx, -ny, -nu * ct, -nv * st, nu * ev - nv * eu);
    (r, grad)
}

/// Signed orthogonal distance of `q` from `e` (outward positive), px.
pub fn orthogonal_distance(e: &Ellipse, q: [f64; 2]) -> f64 {
    let (s, c) = e.theta.sin_cos();
    let (dx, dy) = (q[0] - e.xc, q[1] - e.yc);
    let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
    let unknown = Foot {
        theta: e.theta,
        ..Foot::UNKNOWN
    };
    let Foot { st, ct, .. } = foot_anomaly(e.a, e.b, u, v, unknown);
    let (nu, nv) = (e.b * ct, e.a * st);
    let norm = nu.hypot(nv);
    (nu * (u - e.a * ct) + nv * (v - e.b * st)) / norm
}

fn finish(
    p: Vector5<f64>,
    cov: Matrix5<f64>,
    inliers: usize,
    rms_px: f64,
) -> CoreResult<EllipseFit> {
    let ellipse = Ellipse::new(p[0], p[1], p[2].abs(), p[3].abs(), p[4])?;
    // Axes swapped by the normalisation: permute the covariance to match.
    let swapped = (ellipse.a - p[2].abs()).abs() > 0.0;
    let order = if swapped {
        [0, 1, 3, 2, 4]
    } else {
        [0, 1, 2, 3, 4]
    };
    let mut out = [[0.0; 5]; 5];
    for (i, &oi) in order.iter().enumerate() {
        for (j, &oj) in order.iter().enumerate() {
            out[i][j] = cov[(oi, oj)];
        }
    }
    Ok(EllipseFit {
        ellipse,
        std: std::array::from_fn(|i| out[i][i].max(0.0).sqrt()),
        cov: out,
        inliers,
        rms_px,
        blur_px: f64::NAN,
        bias_bound: [0.0; 5],
    })
}

/// Geometric (orthogonal-distance) fit from `initial`, robust and bias-corrected per `options`.
/// `anomalies`, when given, are the points' eccentric anomalies on `initial` (the foot-point
/// search starts there, e.g. from the sites the points were measured at).
pub fn fit_geometric(
    points: &[[f64; 2]],
    anomalies: Option<&[f64]>,
    initial: &Ellipse,
    options: &FitOptions,
) -> CoreResult<EllipseFit> {
    fit_geometric_reusing(
        points,
        anomalies,
        initial,
        options,
        &mut FitScratch::default(),
    )
}

/// [`fit_geometric`] with caller-owned buffers (no allocation once they have grown).
pub fn fit_geometric_reusing(
    points: &[[f64; 2]],
    anomalies: Option<&[f64]>,
    initial: &Ellipse,
    options: &FitOptions,
    scratch: &mut FitScratch,
) -> CoreResult<EllipseFit> {
    check_points(points, 6)?;
    let first = refine(points, anomalies, initial, options, scratch);
    match first {
        Ok(fit) => Ok(fit),
        Err(why) => {
            // Retry once from Taubin's solution of the same points (unless that is the start).
            let Ok(algebraic) = fit_algebraic(points) else {
                return Err(why);
            };
            if algebraic == *initial {
                return Err(why);
            }
            let reason = |e: CoreError| match e {
                CoreError::NotConverged(msg) => msg,
                other => other.to_string(),
            };
            refine(points, None, &algebraic, options, scratch).map_err(|again| {
                CoreError::NotConverged(format!(
                    "{}; from the algebraic solution: {}",
                    reason(why),
                    reason(again)
                ))
            })
        }
    }
}

/// One geometric refinement from `initial`, checked for divergence (module documentation).
fn refine(
    points: &[[f64; 2]],
    anomalies: Option<&[f64]>,
    initial: &Ellipse,
    options: &FitOptions,
    scratch: &mut FitScratch,
) -> CoreResult<EllipseFit> {
    let FitScratch { feet, solver } = scratch;
    feet.clear();
    match anomalies {
        Some(t) if t.len() == points.len() => {
            let mut walk = AngleWalk::new(t.first().copied().unwrap_or(0.0));
            feet.extend(
                t.iter()
                    .map(|&v| Cell::new(Foot::new(v, walk.to(v), initial.theta))),
            )
        }
        _ => feet.resize(points.len(), Cell::new(Foot::UNKNOWN)),
    }
    let (h, cov_h, inliers, rms) = robust_gauss_newton(
        to_harmonic(initial),
        points.len(),
        options.robust,
        options.variance_inflation,
        Vector5::zeros(),
        HarmonicMap::new,
        |map, i| {
            let (r, grad) = ellipse_residual(
                &map.p,
                map.rotation,
                points[i],
                options.bias_variance,
                &feet[i],
            );
            (r, map.pull_back(&grad))
        },
        |h| {
            // A quarter of the current minor semi-axis per step.
            let minor = h[2] - h[3].hypot(h[4]);
            Vector5::repeat(0.25 * minor.abs().max(1.0))
        },
        solver,
    )?;
    let map = HarmonicMap::new(&h);
    let jacobian = map.jacobian();
    let fit = finish(map.p, jacobian * cov_h * jacobian.transpose(), inliers, rms)?;
    check_consistent(&fit, initial)?;
    Ok(fit)
}

/// `(xc, yc, m, c, s)` of an ellipse (module documentation).
fn to_harmonic(e: &Ellipse) -> Vector5<f64> {
    let half_difference = 0.5 * (e.a - e.b);
    let (s2, c2) = (2.0 * e.theta).sin_cos();
    Vector5::new(
        e.xc,
        e.yc,
        0.5 * (e.a + e.b),
        half_difference * c2,
        half_difference * s2,
    )
}

/// `p = (xc, yc, a, b, theta)` of `(xc, yc, m, c, s)` and the non-trivial derivatives:
/// `d(a, -b)/d(c, s) = (dc, ds)`, `d theta/d(c, s) = (tc, ts)`.
#[derive(Clone, Copy, Debug)]
struct HarmonicMap {
    p: Vector5<f64>,
    /// `theta.sin_cos()`, shared by all points.
    rotation: (f64, f64),
    dc: f64,
    ds: f64,
    tc: f64,
    ts: f64,
}

impl HarmonicMap {
    fn new(h: &Vector5<f64>) -> Self {
        let (m, mut c, s) = (h[2], h[3], h[4]);
        if c.hypot(s) < MIN_HALF_DIFFERENCE_PX {
            c = MIN_HALF_DIFFERENCE_PX;
        }
        let d = c.hypot(s);
        let theta = 0.5 * s.atan2(c);
        Self {
            p: Vector5::new(h[0], h[1], m + d, m - d, theta),
            rotation: theta.sin_cos(),
            dc: c / d,
            ds: s / d,
            tc: -0.5 * s / (d * d),
            ts: 0.5 * c / (d * d),
        }
    }

    /// `d p / d h`.
    fn jacobian(&self) -> Matrix5<f64> {
        let (dc, ds, tc, ts) = (self.dc, self.ds, self.tc, self.ts);
        #[rustfmt::skip]
        let jacobian = Matrix5::new(
            1.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 1.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 1.0, dc, ds,
            0.0, 0.0, 1.0, -dc, -ds,
            0.0, 0.0, 0.0, tc, ts,
        );
        jacobian
    }

    /// A gradient with respect to `p` as one with respect to `h` (the Jacobian's transpose).
    #[inline]
    fn pull_back(&self, g: &Vector5<f64>) -> Vector5<f64> {
        let spread = g[2] - g[3];
        Vector5::new(
            g[0],
            g[1],
            g[2] + g[3],
            spread * self.dc + g[4] * self.tc,
            spread * self.ds + g[4] * self.ts,
        )
    }
}

/// Refuses a refinement that ran away from its start (see the module documentation).
fn check_consistent(fit: &EllipseFit, initial: &Ellipse) -> CoreResult<()> {
    let (e, size) = (&fit.ellipse, initial.a.max(1.0));
    let moved = (e.xc - initial.xc).hypot(e.yc - initial.yc);
    let diverged = if moved > size {
        Some(format!("the centre moved {moved:.3} px from its start"))
    } else if !(0.5..=2.0).contains(&(e.a / initial.a)) || !(0.5..=2.0).contains(&(e.b / initial.b))
    {
        Some(format!(
            "the semi-axes went from ({:.3}, {:.3}) to ({:.3}, {:.3}) px",
            initial.a, initial.b, e.a, e.b
        ))
    } else if fit.rms_px.is_nan() || fit.rms_px > MAX_RMS_FRACTION_OF_B * e.b {
        Some(format!(
            "RMS residual {:.3} px for a minor semi-axis of {:.3} px",
            fit.rms_px, e.b
        ))
    } else {
        None
    };
    match diverged {
        Some(what) => Err(CoreError::NotConverged(format!(
            "geometric ellipse fit diverged: {what}"
        ))),
        None => Ok(()),
    }
}

/// Taubin's fit refined geometrically: the fit of given points.
/// Five points determine the conic exactly: no residual, the uncertainties are unknown (NaN).
pub fn fit_points(points: &[[f64; 2]], options: &FitOptions) -> CoreResult<EllipseFit> {
    let initial = fit_algebraic(points)?;
    if points.len() == 5 {
        return Ok(EllipseFit {
            ellipse: initial,
            std: [f64::NAN; 5],
            cov: [[f64::NAN; 5]; 5],
            inliers: 5,
            rms_px: 0.0,
            blur_px: f64::NAN,
            bias_bound: [f64::NAN; 5],
        });
    }
    fit_geometric(points, None, &initial, options)
}

/// A circle fit with its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CircleFit {
    pub xc: f64,
    pub yc: f64,
    pub radius: f64,
    /// Standard deviations of `(xc, yc, radius)`.
    pub std: [f64; 3],
    pub inliers: usize,
    pub rms_px: f64,
}

/// Robust geometric circle fit from `initial` (centre, radius), with the curvature-bias model.
pub fn fit_circle(
    points: &[[f64; 2]],
    initial: [f64; 3],
    options: &FitOptions,
) -> CoreResult<CircleFit> {
    check_points(points, 4)?;
    let (p, cov, inliers, rms_px) = robust_gauss_newton(
        SVector::<f64, 3>::from(initial),
        points.len(),
        options.robust,
        options.variance_inflation,
        SVector::<f64, 3>::zeros(),
        |p| *p,
        |p, i| {
            let (dx, dy) = (points[i][0] - p[0], points[i][1] - p[1]);
            let d = (dx * dx + dy * dy).sqrt().max(1e-300);
            let r = d - p[2] + 0.5 * options.bias_variance / p[2];
            (r, SVector::<f64, 3>::new(-dx / d, -dy / d, -1.0))
        },
        |p| SVector::<f64, 3>::repeat(0.25 * p[2].abs().max(1.0)),
        &mut GaussNewtonScratch::default(),
    )?;
    // The parameters are finite (checked in the iterations).
    if p[2] <= 0.0 {
        return Err(degenerate());
    }
    let moved = (p[0] - initial[0]).hypot(p[1] - initial[1]);
    let start = initial[2].abs().max(1.0);
    if moved > start
        || !(0.5..=2.0).contains(&(p[2] / start))
        || rms_px.is_nan()
        || rms_px > MAX_RMS_FRACTION_OF_B * p[2]
    {
        return Err(CoreError::NotConverged(format!(
            "geometric circle fit diverged: from centre ({:.3}, {:.3}) radius {:.3} px to \
             ({:.3}, {:.3}) radius {:.3} px, RMS residual {rms_px:.3} px",
            initial[0], initial[1], initial[2], p[0], p[1], p[2]
        )));
    }
    Ok(CircleFit {
        xc: p[0],
        yc: p[1],
        radius: p[2],
        std: std::array::from_fn(|i| cov[(i, i)].max(0.0).sqrt()),
        inliers,
        rms_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_angle_walk_follows_sin_cos_along_a_contour_and_across_jumps() {
        let mut walk = AngleWalk::new(-0.3);
        let mut t = -0.3f64;
        // small steps up to the series' limit, over more than a turn
        for k in 0..400 {
            t += SERIES_STEP_RAD * (k % 5 + 1) as f64 / 5.0;
            let (s, c) = walk.to(t);
            assert!(
                (s - t.sin()).abs() < 1e-11 && (c - t.cos()).abs() < 1e-11,
                "t = {t}"
            );
        }
        // a jump (a gap in the rim, the wrap to its start) is computed afresh
        assert_eq!(walk.to(0.5), 0.5f64.sin_cos());
        assert_eq!(walk.to(0.5 + 0.06), (0.5f64 + 0.06).sin_cos());
    }

    fn sample(e: &Ellipse, n: usize, from: f64, to: f64) -> Vec<[f64; 2]> {
        (0..n)
            .map(|k| e.point_normal(from + (to - from) * k as f64 / n as f64).0)
            .collect()
    }

    #[test]
    fn new_normalises_axes_and_angle() {
        let e = Ellipse::new(1.0, 2.0, 3.0, 5.0, 0.2).unwrap();
        assert_eq!((e.a, e.b), (5.0, 3.0));
        assert!((e.theta - (0.2 - FRAC_PI_2)).abs() < 1e-12);
        let e = Ellipse::new(0.0, 0.0, 5.0, 3.0, PI).unwrap();
        assert!(e.theta.abs() < 1e-12);
        assert!(Ellipse::new(0.0, 0.0, -1.0, 3.0, 0.0).is_err());
        assert!(Ellipse::new(f64::NAN, 0.0, 1.0, 3.0, 0.0).is_err());
    }

    #[test]
    fn exact_points_give_the_ellipse() {
        let truth = Ellipse::new(100.3, 50.7, 40.0, 25.0, -0.7).unwrap();
        let pts = sample(&truth, 200, 0.0, 2.0 * PI);
        let alg = fit_algebraic(&pts).unwrap();
        let fit = fit_points(&pts, &FitOptions::default()).unwrap();
        for (x, y) in alg.to_array().iter().zip(truth.to_array()) {
            assert!((x - y).abs() < 1e-8, "{x} vs {y}");
        }
        for (x, y) in fit.ellipse.to_array().iter().zip(truth.to_array()) {
            assert!((x - y).abs() < 1e-8, "{x} vs {y}");
        }
        assert_eq!(fit.inliers, 200);
    }

    #[test]
    fn bias_model_recovers_the_true_axes_from_shifted_points() {
        let truth = Ellipse::new(10.0, -4.0, 60.0, 30.0, 0.3).unwrap();
        let var = 4.0;
        // Move each point inward by var * kappa / 2, as a blurred edge does.
        let pts: Vec<[f64; 2]> = (0..400)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / 400.0;
                let (p, n) = truth.point_normal(t);
                let norm = (truth.a * t.sin()).hypot(truth.b * t.cos());
                let kappa = truth.a * truth.b / norm.powi(3);
                [
                    p[0] - 0.5 * var * kappa * n[0],
                    p[1] - 0.5 * var * kappa * n[1],
                ]
            })
            .collect();
        let options = FitOptions {
            bias_variance: var,
            ..FitOptions::default()
        };
        let fit = fit_points(&pts, &options).unwrap();
        assert!((fit.ellipse.a - 60.0).abs() < 1e-6);
        assert!((fit.ellipse.b - 30.0).abs() < 1e-6);
        let plain = fit_points(&pts, &FitOptions::default()).unwrap();
        assert!(plain.ellipse.a < 59.9);
    }

    #[test]
    fn outliers_are_rejected() {
        let truth = Ellipse::new(0.0, 0.0, 50.0, 45.0, 1.0).unwrap();
        let mut pts = sample(&truth, 300, 0.0, 2.0 * PI);
        for k in 0..30 {
            pts[k * 10][0] += 5.0;
        }
        let fit = fit_points(&pts, &FitOptions::default()).unwrap();
        assert!((fit.ellipse.xc).abs() < 1e-6 && (fit.ellipse.a - 50.0).abs() < 1e-6);
        assert_eq!(fit.inliers, 270);
    }

    #[test]
    fn degenerate_points_are_refused() {
        let line: Vec<[f64; 2]> = (0..10).map(|k| [k as f64, 2.0 * k as f64]).collect();
        assert!(fit_points(&line, &FitOptions::default()).is_err());
        assert!(fit_points(&[[1.0, 1.0]; 8], &FitOptions::default()).is_err());
        assert!(fit_points(&line[..4], &FitOptions::default()).is_err());
        let truth = Ellipse::new(1.0, 2.0, 9.0, 4.0, 0.5).unwrap();
        let five = fit_points(&sample(&truth, 5, 0.0, 6.0), &FitOptions::default()).unwrap();
        assert!((five.ellipse.a - 9.0).abs() < 1e-9 && five.std[0].is_nan());
    }

    #[test]
    fn smooth_rim_irregularity_does_not_move_the_centre() {
        // A near-circle (a - b = 0.1 px) whose rim deviates by harmonics 3 and 5 (1.3 px RMS):
        // graded robust weights would follow the deviations and pull the centre.
        let pts: Vec<[f64; 2]> = (0..1000)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / 1000.0;
                let r = 160.0 + 0.05 * (2.0 * t).cos() + 1.5 * (3.0 * t).cos() + (5.0 * t).sin();
                [500.0 + r * t.cos(), 400.0 + r * t.sin()]
            })
            .collect();
        let fit = fit_points(&pts, &FitOptions::default()).unwrap();
        let e = fit.ellipse;
        assert!(
            (e.xc - 500.0).abs() < 1e-3 && (e.yc - 400.0).abs() < 1e-3,
            "{e:?}"
        );
        assert!(((e.a * e.b).sqrt() - 160.0).abs() < 1e-2, "{e:?}");
        assert_eq!(fit.inliers, 1000);
    }

    #[test]
    fn a_runaway_refinement_falls_back_to_the_algebraic_solution() {
        let truth = Ellipse::new(50.0, 60.0, 30.0, 20.0, 0.3).unwrap();
        let pts = sample(&truth, 200, 0.0, 2.0 * PI);
        let far = Ellipse::new(900.0, -700.0, 3.0, 2.0, 0.0).unwrap();
        let fit = fit_geometric(&pts, None, &far, &FitOptions::default()).unwrap();
        assert!((fit.ellipse.xc - 50.0).abs() < 1e-6 && (fit.ellipse.a - 30.0).abs() < 1e-6);
        // Points that are no ellipse: refused, saying so, never an absurd residual.
        let zigzag: Vec<[f64; 2]> = (0..60)
            .map(|k| [k as f64, if k % 2 == 0 { 0.0 } else { 40.0 }])
            .collect();
        match fit_geometric(&zigzag, None, &far, &FitOptions::default()) {
            Ok(f) => assert!(f.rms_px <= MAX_RMS_FRACTION_OF_B * f.ellipse.b, "{f:?}"),
            Err(e) => assert!(
                matches!(e, CoreError::NotConverged(_) | CoreError::Value { .. }),
                "{e}"
            ),
        }
    }

    #[test]
    fn circle_fit() {
        let truth = Ellipse::new(3.0, 4.0, 20.0, 20.0, 0.0).unwrap();
        let pts = sample(&truth, 100, 0.0, 2.0 * PI);
        let fit = fit_circle(&pts, [0.0, 0.0, 15.0], &FitOptions::default()).unwrap();
        assert!((fit.xc - 3.0).abs() < 1e-8 && (fit.radius - 20.0).abs() < 1e-8);
    }
}
