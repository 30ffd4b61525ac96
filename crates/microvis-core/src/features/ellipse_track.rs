//! Ellipses in images: the full-frame measurement and the tracking mode the control loop uses.
//!
//! Both measure edges only in a band around a predicted contour: sites every pixel of arc
//! along the predicted ellipse, one [`probe`] along the normal at each site (sub-pixel
//! derivative peak of the expected polarity), then the robust geometric fit with the
//! curvature-bias model. Cost is proportional to the contour length, not the frame.
//!
//! - [`fit_ellipse`]: coarse blob ([`locate`]) -> a wide band (a few decimation steps) -> a
//!   narrow band with the smoothing matched to the measured blur (wider on a face of uniform
//!   reflectance, [`face_finish`]), the bias correction and the probes' plateau-slope correction
//!   (a textured face meeting the rim; edges module).
//! - [`EllipseTracker`]: only the narrow band around the previous result; falls back to
//!   [`fit_ellipse`] when the target is lost (too few inliers or a large residual). Once warm it
//!   allocates nothing proportional to the frame, only to the number of sites.
//!
//! Blur: the width of the derivative peaks along the normals is `sigma_e^2 + sigma_s^2`
//! (`sigma_e^2` = optical blur^2 + 1/12 of the pixel box + the probe's interpolation smoothing,
//! [`INTERPOLATION_VARIANCE`]; `sigma_s` the probe kernel), so `sigma_e^2`, the curvature-bias
//! variance, is measured on the image itself unless the caller gives the blur.

use crate::error::{CoreError, CoreResult};
use crate::features::edges::{INTERPOLATION_VARIANCE, ProbeKernel, probe};
use crate::features::ellipse::{
    AngleWalk, CircleFit, Ellipse, EllipseFit, FitOptions, FitScratch, fit_circle,
    fit_geometric_reusing,
};
use crate::features::face_finish::{FaceFinish, face_finish};
use crate::features::locate::{Polarity, locate};
use crate::features::{MAX_RECENTRES, RECENTRE_FRACTION, median, noise_scale, occluder};
use crate::image::{ImageView, Pixel, roi_view};

/// Options of the image measurements.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipseParams {
    pub polarity: Polarity,
    /// Optical blur sigma in px; None: measured from the edge profiles.
    pub blur_sigma: Option<f64>,
    /// Arc length between sites, px.
    pub site_spacing: f64,
    /// Fraction of the sites that must support the fit.
    pub min_inlier_fraction: f64,
    /// Largest inlier RMS residual accepted, px.
    pub max_rms_px: f64,
}

impl Default for EllipseParams {
    fn default() -> Self {
        Self {
            polarity: Polarity::Any,
            blur_sigma: None,
            site_spacing: 1.0,
            min_inlier_fraction: 0.5,
            // A machined rim is only approximately an ellipse: the scene's 2 um irregularity
            // alone leaves 0.64-0.75 px RMS at 322 px/mm; a lost band scatters by several px.
            max_rms_px: 1.5,
        }
    }
}

impl EllipseParams {
    pub fn validate(&self) -> CoreResult<()> {
        if let Some(s) = self.blur_sigma
            && !(s.is_finite() && (0.0..=20.0).contains(&s))
        {
            return Err(CoreError::value(
                "blur_sigma",
                format!("expected None or a blur in [0, 20] px, got {s}"),
            ));
        }
        if !(self.site_spacing.is_finite() && (0.25..=20.0).contains(&self.site_spacing)) {
            return Err(CoreError::value(
                "site_spacing",
                format!("expected 0.25..20 px, got {}", self.site_spacing),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_inlier_fraction) {
            return Err(CoreError::value(
                "min_inlier_fraction",
                format!("expected 0..1, got {}", self.min_inlier_fraction),
            ));
        }
        if !(self.max_rms_px.is_finite() && self.max_rms_px > 0.0) {
            return Err(CoreError::value(
                "max_rms_px",
                format!(
                    "expected a positive residual in px, got {}",
                    self.max_rms_px
                ),
            ));
        }
        Ok(())
    }
}

/// An ellipse measured in an image, with what tracking needs to continue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipseMeasurement {
    pub fit: EllipseFit,
    /// +1 when the intensity rises outward across the rim (dark target), -1 otherwise.
    pub outward_sign: f32,
    /// `sigma_e^2` used for the curvature bias, px^2.
    pub bias_variance: f64,
    /// Median edge strength (derivative along the normal), grey levels per px.
    pub strength: f32,
    /// Sites probed in the last band.
    pub sites: usize,
    /// The face's finish near the rim, which set the narrow probes' reach ([`narrow_kernel`]).
    pub face: FaceFinish,
}

/// Reusable buffers of the band measurement.
#[derive(Default, Debug)]
struct Band {
    points: Vec<[f64; 2]>,
    /// Eccentric anomaly of each point's site on the predicted ellipse.
    anomalies: Vec<f64>,
    width2: Vec<f64>,
    strength: Vec<f32>,
    scratch: Vec<f32>,
    /// The residuals behind the calibrated std and the log edge strengths behind the
    /// reflectance bias bound (noise_scale).
    residuals: Vec<f64>,
    /// `sigma_e^2` the edge profiles of the last pass showed, px^2.
    measured_variance: f64,
    /// Points kept by the occluder test, and those the first fit supported.
    keep: Vec<bool>,
    supported: Vec<bool>,
    occluder: occluder::Scratch,
    fit: FitScratch,
}

impl Band {
    /// Keeps the points `i` with `mask[i]` (in order, with their site data; `width2`, only
    /// used for its median, was reordered by it).
    fn retain(&mut self, mask: &[bool]) {
        fn keep<T>(v: &mut Vec<T>, mask: &[bool]) {
            let mut i = 0;
            v.retain(|_| {
                i += 1;
                mask[i - 1]
            });
        }
        keep(&mut self.points, mask);
        keep(&mut self.anomalies, mask);
        keep(&mut self.strength, mask);
    }

    /// `keep` = the points the last fit supports.
    fn keep_supported(&mut self) {
        self.keep.clear();
        self.keep
            .extend((0..self.points.len()).map(|i| self.fit.supports(i)));
    }

    /// Keeps the points `keep` marks and fits them again, from `from`.
    fn refit_kept(&mut self, from: &Ellipse, options: &FitOptions) -> CoreResult<EllipseFit> {
        let mask = std::mem::take(&mut self.keep);
        self.retain(&mask);
        self.keep = mask;
        fit_geometric_reusing(
            &self.points,
            Some(&self.anomalies),
            from,
            options,
            &mut self.fit,
        )
    }
}

/// Counts of one band pass.
struct BandCounts {
    sites: usize,
    outside: usize,
}

/// Edge strength a peak must reach, as a fraction of the expected one.
const MIN_STRENGTH_FRACTION: f32 = 0.3;
/// A point next to a gap in the rim further from the fit than this many times its RMS
/// residual is an occluder's edge (occluder::trim_gap_ends).
const GAP_END_TOLERANCE: f64 = 1.5;
/// Most trim-and-refit rounds at the gaps' ends (each round moves the fit out towards the rim;
/// on the full realistic preset fewer than three leave the fit short of it, by ~3x the std, and
/// the servo sees that history: ~0.15 ms a round and a view).
const MAX_GAP_TRIMS: usize = 3;
/// Tracking band half-width, px (the largest motion between two frames).
const DEFAULT_TRACK_RANGE: f64 = 4.0;
/// Fraction of the sites whose profile may leave the image before the target counts as cut.
const MAX_OUTSIDE_FRACTION: f64 = 0.05;
/// The probe points are correlated over about one site spacing by the interpolation and the
/// derivative kernel: the plain least-squares covariance is ~0.9x the observed centre scatter on
/// rendered images (0.93x with the bilinear probe, 0.83x with the former cubic one), so this
/// keeps the reported std slightly conservative (tests/test_ellipse_accuracy.py checks the ratio).
const PROBE_VARIANCE_INFLATION: f64 = 1.45;
/// Arc length between the sites of the wide (seeding) pass, px.
const WIDE_SITE_SPACING: f64 = 3.0;
/// `sigma_e^2` of an edge without optical blur, px^2: the pixel box and the interpolation.
const UNBLURRED_VARIANCE: f64 = 1.0 / 12.0 + INTERPOLATION_VARIANCE;

fn measure_band<T: Pixel>(
    img: &ImageView<'_, T>,
    predicted: &Ellipse,
    sign: f32,
    kernel: &ProbeKernel,
    min_strength: f32,
    spacing: f64,
    band: &mut Band,
) -> BandCounts {
    band.points.clear();
    band.anomalies.clear();
    band.width2.clear();
    band.strength.clear();
    let (mut sites, mut outside) = (0, 0);
    let mut t = 0.0;
    let two_pi = 2.0 * std::f64::consts::PI;
    let rotation = predicted.theta.sin_cos();
    let mut walk = AngleWalk::new(t);
    while t < two_pi {
        let (p, n, speed) = predicted.point_normal_speed(walk.to(t), rotation);
        sites += 1;
        if !kernel.fits(img, p[0], p[1], n[0], n[1]) {
            outside += 1;
        } else if let Some(e) = probe(
            img,
            kernel,
            p[0],
            p[1],
            n[0],
            n[1],
            sign,
            min_strength,
            &mut band.scratch,
        ) {
            band.points.push([e.x, e.y]);
            band.anomalies.push(t);
            band.width2.push(e.width2);
            band.strength.push(e.strength);
        }
        t += spacing / speed.max(1e-9);
    }
    BandCounts { sites, outside }
}

/// The median of the magnitudes of `values`, which keep their order (`scratch` is reused).
fn median_abs_f32(values: &[f32], scratch: &mut Vec<f32>) -> f32 {
    scratch.clear();
    scratch.extend(values.iter().map(|v| v.abs()));
    let mid = scratch.len() / 2;
    *scratch.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The smoothing sigma matched to a blur variance (>= 1 px: finer kernels lock to pixels).
fn kernel_sigma(bias_variance: f64) -> f64 {
    (bias_variance - UNBLURRED_VARIANCE)
        .max(0.0)
        .sqrt()
        .clamp(1.0, 4.0)
}

/// How far the narrow probes reach into the face and the background (face_finish module).
struct Reach {
    /// Smoothing, in sigmas matched to the blur.
    sigmas: f64,
    /// Plateau lever, in widths of the derivative peak (edges module; at 3 widths the peak's
    /// tail has faded to 1 %).
    lever_widths: f64,
    /// Most sites per view in tracking mode: bounds the time per view for large ellipses
    /// (~0.5 us a site, probe and fit, at the matched reach; 1.3x at the wide one, whose sites
    /// are 0.77x as noisy, so fewer of them still give a more precise centre).
    max_track_sites: f64,
}

/// The reach by the face's finish. On the degraded generator's uniform faces every wide setting
/// tried (1.4, 1.6 and 1.8 sigmas with levers at 4 widths, 1.4 with 5) brings the centre RMS
/// 21-27 % below the matched reach's (clean, 96 images); 1.4 and 4 cost the fewest taps.
fn reach(face: FaceFinish) -> Reach {
    match face {
        FaceFinish::Uniform => Reach {
            sigmas: 1.4,
            lever_widths: 4.0,
            max_track_sites: 540.0,
        },
        FaceFinish::Mottled => Reach {
            sigmas: 1.0,
            lever_widths: 3.0,
            max_track_sites: 700.0,
        },
    }
}

/// The probe kernel of the narrow band and of tracking: smoothing matched to the blur variance
/// `sigma_e^2` (wider on a uniform face), peaks corrected for the plateaus' slopes.
pub fn narrow_kernel(
    bias_variance: f64,
    half_range: f64,
    face: FaceFinish,
) -> CoreResult<ProbeKernel> {
    let Reach {
        sigmas,
        lever_widths,
        ..
    } = reach(face);
    let sigma = sigmas * kernel_sigma(bias_variance);
    let peak_width = (bias_variance + sigma * sigma).sqrt();
    ProbeKernel::new(sigma, half_range)?.with_plateau_lever(lever_widths * peak_width)
}

/// One band pass and its fit, its std the plain least-squares one ([`with_uncertainty`] gives
/// the pass a result is kept from its calibrated one); errors say why the target was not found.
#[expect(clippy::too_many_arguments)]
fn band_fit<T: Pixel>(
    img: &ImageView<'_, T>,
    predicted: &Ellipse,
    sign: f32,
    kernel: &ProbeKernel,
    min_strength: f32,
    bias_variance: Option<f64>,
    face: FaceFinish,
    params: &EllipseParams,
    band: &mut Band,
) -> CoreResult<EllipseMeasurement> {
    let counts = measure_band(
        img,
        predicted,
        sign,
        kernel,
        min_strength,
        params.site_spacing,
        band,
    );
    if counts.outside as f64 > MAX_OUTSIDE_FRACTION * counts.sites as f64 {
        return Err(CoreError::FeatureNotFound(format!(
            "target cut by the image border: {} of {} rim sites fall outside the image or ROI",
            counts.outside, counts.sites
        )));
    }
    let needed = ((params.min_inlier_fraction * counts.sites as f64).ceil() as usize).max(12);
    if band.points.len() < needed {
        return Err(CoreError::FeatureNotFound(format!(
            "no elliptical rim: edges found at {} of {} sites around the expected contour",
            band.points.len(),
            counts.sites
        )));
    }
    // The blur the edge profiles show (also reported when the caller gives it: focus gating).
    let measured_variance =
        (median(&mut band.width2) - kernel.sigma().powi(2)).max(UNBLURRED_VARIANCE);
    let bias_variance = match bias_variance {
        Some(v) => v,
        None => measured_variance,
    };
    let options = FitOptions {
        bias_variance,
        robust: true,
        variance_inflation: PROBE_VARIANCE_INFLATION,
    };
    let not_found = |e: CoreError| {
        CoreError::FeatureNotFound(format!(
            "no elliptical rim: the edge points do not fit ({e})"
        ))
    };
    let mut fit = fit_geometric_reusing(
        &band.points,
        Some(&band.anomalies),
        predicted,
        &options,
        &mut band.fit,
    )
    .map_err(not_found)?;
    // An occluder's straight edge found in place of the hidden rim: drop it and refit, so the
    // rim has the gap it really has (occluder module).
    band.keep_supported();
    band.supported.clone_from(&band.keep);
    let straight = occluder::reject_straight_runs(
        &band.points,
        &band.anomalies,
        predicted,
        &mut band.keep,
        &mut band.occluder,
    );
    if straight > 0 {
        // The fit's own outliers stay (it weighs them again); the straight run goes.
        band.keep
            .iter_mut()
            .zip(&band.supported)
            .for_each(|(k, &s)| *k = *k || !s);
        fit = band.refit_kept(&fit.ellipse, &options).map_err(not_found)?;
    }
    // A jaw's edge at the ends of a gap: trimmed and refitted until both ends meet the arc (the
    // fit's outliers go too: the refit must not weigh the jaw's edge in again).
    for _ in 0..MAX_GAP_TRIMS {
        band.keep_supported();
        let trimmed = occluder::trim_gap_ends(
            &band.points,
            &band.anomalies,
            &fit.ellipse,
            params.site_spacing,
            GAP_END_TOLERANCE * fit.rms_px,
            &mut band.keep,
            &mut band.occluder,
        );
        if trimmed == 0 {
            break;
        }
        fit = band.refit_kept(&fit.ellipse, &options).map_err(not_found)?;
    }
    fit.blur_px = (measured_variance - UNBLURRED_VARIANCE).sqrt();
    if fit.inliers < needed || fit.rms_px > params.max_rms_px {
        return Err(CoreError::FeatureNotFound(format!(
            "no elliptical rim: {} of {} sites fit, RMS residual {:.3} px",
            fit.inliers, counts.sites, fit.rms_px
        )));
    }
    band.measured_variance = measured_variance;
    Ok(EllipseMeasurement {
        fit,
        outward_sign: sign,
        bias_variance,
        strength: median_abs_f32(&band.strength, &mut band.scratch),
        sites: counts.sites,
        face,
    })
}

/// `m`, the result of the last [`band_fit`] into `band` with `kernel`, with its uncertainty:
/// the std calibrated to the rim's noise and the bias bounds of the rim's shape and the face's
/// reflectance (noise_scale), from that pass's points.
fn with_uncertainty(
    mut m: EllipseMeasurement,
    kernel: &ProbeKernel,
    site_spacing: f64,
    band: &mut Band,
) -> EllipseMeasurement {
    band.residuals.clear();
    band.residuals.extend(band.fit.residuals());
    m.fit = noise_scale::calibrated(m.fit, &mut band.residuals, &band.anomalies, |i| {
        band.fit.supports(i)
    });
    let reflectance = noise_scale::reflectance_bias(
        &band.points,
        &band.anomalies,
        &band.strength,
        band.measured_variance + kernel.sigma().powi(2),
        2.0 * site_spacing,
        &mut band.residuals,
    );
    for b in &mut m.fit.bias_bound[..2] {
        *b = b.hypot(reflectance);
    }
    m
}

/// A bound of how far apart the contours of two ellipses lie, px: the centres' distance, plus the
/// largest change of a semi-axis, plus the rotation's sweep of the elongation.
fn contour_distance(p: &Ellipse, q: &Ellipse) -> f64 {
    let turn = (p.theta - q.theta).sin().abs(); // the axes' directions are defined modulo pi
    (p.xc - q.xc).hypot(p.yc - q.yc)
        + (p.a - q.a).abs().max((p.b - q.b).abs())
        + (p.a - p.b).abs().max((q.a - q.b).abs()) * turn
}

fn shifted(e: &Ellipse, dx: f64, dy: f64) -> Ellipse {
    Ellipse {
        xc: e.xc + dx,
        yc: e.yc + dy,
        ..*e
    }
}

fn measure_full<T: Pixel>(
    view: &ImageView<'_, T>,
    params: &EllipseParams,
    band: &mut Band,
) -> CoreResult<EllipseMeasurement> {
    params.validate()?;
    let blob = locate(view, params.polarity)?;
    let given_variance = params.blur_sigma.map(|s| s * s + UNBLURRED_VARIANCE);
    // Wide pass: the coarse ellipse is good to about a decimation step.
    let sigma1 = given_variance.map_or(1.5, kernel_sigma);
    let wide = ProbeKernel::new(sigma1, 1.5 * blob.step as f64 + 3.0)?;
    let expected = blob.contrast / (2.5066 * (sigma1 * sigma1 + 16.0).sqrt() as f32);
    // The wide pass only seeds the narrow one: sparse sites suffice, and its probes read close
    // to the edge whatever the face.
    let seed_params = EllipseParams {
        site_spacing: params.site_spacing.max(WIDE_SITE_SPACING),
        ..*params
    };
    let first = band_fit(
        view,
        &blob.ellipse,
        blob.outward_sign,
        &wide,
        MIN_STRENGTH_FRACTION * expected,
        Some(0.0),
        FaceFinish::Mottled,
        &seed_params,
        band,
    )?;
    // Narrow pass around the refined contour, smoothing matched to the blur.
    let variance = given_variance
        .unwrap_or_else(|| (median(&mut band.width2) - sigma1 * sigma1).max(UNBLURRED_VARIANCE));
    let face = face_finish(view, &first.fit.ellipse);
    let narrow = narrow_kernel(variance, DEFAULT_TRACK_RANGE, face)?;
    let mut result = first;
    for _ in 0..2 {
        let previous = result.fit.ellipse;
        result = band_fit(
            view,
            &previous,
            blob.outward_sign,
            &narrow,
            MIN_STRENGTH_FRACTION * first.strength,
            given_variance,
            face,
            params,
            band,
        )?;
        let moved = (result.fit.ellipse.xc - previous.xc)
            .hypot(result.fit.ellipse.yc - previous.yc)
            + (result.fit.ellipse.a - previous.a).abs();
        if moved < 0.5 {
            break;
        }
    }
    Ok(with_uncertainty(result, &narrow, params.site_spacing, band))
}

/// The dominant ellipse of `img` (or its ROI `[x0, y0, width, height]`), in image coordinates.
pub fn fit_ellipse<T: Pixel>(
    img: &ImageView<'_, T>,
    roi: Option<[usize; 4]>,
    params: &EllipseParams,
) -> CoreResult<EllipseMeasurement> {
    let (view, dx, dy) = roi_view(img, roi)?;
    let mut m = measure_full(&view, params, &mut Band::default())?;
    m.fit.ellipse = shifted(&m.fit.ellipse, dx, dy);
    Ok(m)
}

/// The centre and radius of a disc (the calibration sphere): the image measurement of
/// [`fit_ellipse`], then a circle fit of the same edge points.
pub fn fit_sphere<T: Pixel>(
    img: &ImageView<'_, T>,
    roi: Option<[usize; 4]>,
    params: &EllipseParams,
) -> CoreResult<CircleFit> {
    let (view, dx, dy) = roi_view(img, roi)?;
    let mut band = Band::default();
    let m = measure_full(&view, params, &mut band)?;
    let e = m.fit.ellipse;
    let options = FitOptions {
        bias_variance: m.bias_variance,
        robust: true,
        variance_inflation: PROBE_VARIANCE_INFLATION,
    };
    let mut c = fit_circle(&band.points, [e.xc, e.yc, (e.a * e.b).sqrt()], &options)?;
    c.xc += dx;
    c.yc += dy;
    Ok(c)
}

struct TrackState {
    ellipse: Ellipse,
    outward_sign: f32,
    bias_variance: f64,
    strength: f32,
    face: FaceFinish,
    kernel: ProbeKernel,
}

/// Tracking mode (see the module documentation). Ellipses are in image coordinates.
pub struct EllipseTracker {
    params: EllipseParams,
    roi: Option<[usize; 4]>,
    range: f64,
    state: Option<TrackState>,
    band: Band,
}

impl EllipseTracker {
    /// `range`: the band half-width in px, i.e. the largest expected motion between frames.
    pub fn new(
        params: EllipseParams,
        roi: Option<[usize; 4]>,
        range: Option<f64>,
    ) -> CoreResult<Self> {
        params.validate()?;
        let range = range.unwrap_or(DEFAULT_TRACK_RANGE);
        ProbeKernel::new(1.0, range)?;
        Ok(Self {
            params,
            roi,
            range,
            state: None,
            band: Band::default(),
        })
    }

    /// Forgets the target: the next update searches the whole frame (or ROI).
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Moves the band of the next update by `(dx, dy)` px from the last result (a prediction of
    /// the target's motion); nothing without a last result.
    pub fn shift_band(&mut self, dx: f64, dy: f64) {
        if let Some(s) = &mut self.state {
            s.ellipse = shifted(&s.ellipse, dx, dy);
        }
    }

    /// The last tracked ellipse, if any.
    pub fn ellipse(&self) -> Option<Ellipse> {
        self.state.as_ref().map(|s| s.ellipse)
    }

    fn adopt(&mut self, m: &EllipseMeasurement, dx: f64, dy: f64) -> CoreResult<()> {
        let kernel = narrow_kernel(m.bias_variance, self.range, m.face)?;
        self.state = Some(TrackState {
            ellipse: shifted(&m.fit.ellipse, dx, dy),
            outward_sign: m.outward_sign,
            bias_variance: m.bias_variance,
            strength: m.strength,
            face: m.face,
            kernel,
        });
        Ok(())
    }

    /// Measures the ellipse in `img`: in the band around the last result when there is one,
    /// else (or when it is lost there) over the whole frame. Returns the measurement and whether
    /// it came from a full-frame search.
    pub fn update<T: Pixel>(
        &mut self,
        img: &ImageView<'_, T>,
    ) -> CoreResult<(EllipseMeasurement, bool)> {
        let (view, dx, dy) = roi_view(img, self.roi)?;
        if let Some(s) = &self.state {
            let mut predicted = shifted(&s.ellipse, -dx, -dy);
            // A bounded number of sites keeps the time per view bounded for large ellipses.
            let params = EllipseParams {
                site_spacing: self
                    .params
                    .site_spacing
                    .max(predicted.perimeter() / reach(s.face).max_track_sites),
                ..self.params
            };
            for _ in 0..=MAX_RECENTRES {
                let Ok(mut m) = band_fit(
                    &view,
                    &predicted,
                    s.outward_sign,
                    &s.kernel,
                    MIN_STRENGTH_FRACTION * s.strength,
                    Some(s.bias_variance),
                    s.face,
                    &params,
                    &mut self.band,
                ) else {
                    break;
                };
                if contour_distance(&m.fit.ellipse, &predicted) > RECENTRE_FRACTION * self.range {
                    predicted = m.fit.ellipse;
                    continue;
                }
                m = with_uncertainty(m, &s.kernel, params.site_spacing, &mut self.band);
                self.state.as_mut().expect("state checked above").ellipse =
                    shifted(&m.fit.ellipse, dx, dy);
                m.fit.ellipse = shifted(&m.fit.ellipse, dx, dy);
                return Ok((m, false));
            }
        }
        self.state = None;
        let mut m = measure_full(&view, &self.params, &mut self.band)?;
        self.adopt(&m, dx, dy)?;
        m.fit.ellipse = shifted(&m.fit.ellipse, dx, dy);
        Ok((m, true))
    }

    /// Starts tracking from a measurement in image coordinates, e.g. a result of [`fit_ellipse`]
    /// (it carries the polarity and blur the band needs).
    pub fn start_from(&mut self, m: &EllipseMeasurement) -> CoreResult<()> {
        self.adopt(m, 0.0, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright ellipse on a dark background, 4x4 supersampled then box-blurred (enough for a
    /// smoke test; the accuracy tests use the exact renderer).
    fn render(w: usize, h: usize, e: &Ellipse) -> Vec<u8> {
        let (s, c) = e.theta.sin_cos();
        let mut img = vec![0f64; w * h];
        let ss = 4;
        for r in 0..h {
            for col in 0..w {
                let mut inside = 0;
                for i in 0..ss {
                    for j in 0..ss {
                        let x = col as f64 - 0.5 + (j as f64 + 0.5) / ss as f64 - e.xc;
                        let y = r as f64 - 0.5 + (i as f64 + 0.5) / ss as f64 - e.yc;
                        let (u, v) = (c * x + s * y, -s * x + c * y);
                        if (u / e.a).powi(2) + (v / e.b).powi(2) <= 1.0 {
                            inside += 1;
                        }
                    }
                }
                img[r * w + col] = 50.0 + 150.0 * inside as f64 / (ss * ss) as f64;
            }
        }
        // 3x3 binomial blur twice (sigma ~ 1 px).
        for _ in 0..2 {
            let src = img.clone();
            for r in 1..h - 1 {
                for col in 1..w - 1 {
                    let mut acc = 0.0;
                    for (dr, wr) in [(-1isize, 1.0), (0, 2.0), (1, 1.0)] {
                        for (dc, wc) in [(-1isize, 1.0), (0, 2.0), (1, 1.0)] {
                            let rr = (r as isize + dr) as usize;
                            let cc = (col as isize + dc) as usize;
                            acc += wr * wc * src[rr * w + cc];
                        }
                    }
                    img[r * w + col] = acc / 16.0;
                }
            }
        }
        img.iter().map(|v| v.round() as u8).collect()
    }

    #[test]
    fn full_frame_and_tracking_find_the_ellipse() {
        let truth = Ellipse::new(101.3, 93.6, 60.0, 42.0, 0.4).unwrap();
        let (w, h) = (200, 190);
        let data = render(w, h, &truth);
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let m = fit_ellipse(&img, None, &EllipseParams::default()).unwrap();
        let e = m.fit.ellipse;
        assert!(
            (e.xc - truth.xc).abs() < 0.02 && (e.yc - truth.yc).abs() < 0.02,
            "{e:?}"
        );
        assert!(
            (e.a - truth.a).abs() < 0.1 && (e.b - truth.b).abs() < 0.1,
            "{e:?}"
        );
        assert!((e.theta - truth.theta).abs() < 2e-3);
        assert_eq!(m.outward_sign, -1.0);
        let mut tracker = EllipseTracker::new(EllipseParams::default(), None, None).unwrap();
        let (_, full) = tracker.update(&img).unwrap();
        assert!(full);
        let (t, full) = tracker.update(&img).unwrap();
        assert!(!full);
        assert!((t.fit.ellipse.xc - e.xc).abs() < 1e-3);
        // With an ROI the result is still in image coordinates.
        let r = fit_ellipse(&img, Some([20, 30, 170, 140]), &EllipseParams::default()).unwrap();
        assert!((r.fit.ellipse.xc - e.xc).abs() < 0.01);
    }

    #[test]
    fn bad_images_say_what_is_missing() {
        let flat = vec![77u8; 100 * 100];
        let img = ImageView::contiguous(&flat, 100, 100).unwrap();
        let err = fit_ellipse(&img, None, &EllipseParams::default()).unwrap_err();
        assert!(matches!(err, CoreError::FeatureNotFound(ref m) if m.contains("constant")));
        let truth = Ellipse::new(10.0, 50.0, 30.0, 25.0, 0.0).unwrap();
        let data = render(100, 100, &truth);
        let img = ImageView::contiguous(&data, 100, 100).unwrap();
        let err = fit_ellipse(&img, None, &EllipseParams::default()).unwrap_err();
        assert!(
            matches!(err, CoreError::FeatureNotFound(ref m) if m.contains("border")),
            "{err}"
        );
    }
}
