//! Coarse localisation of the dominant elliptical blob, cheap enough to run on a full frame:
//! block-mean decimation, the smooth background's variation removed, Otsu's threshold,
//! 4-connected components of both classes, and the largest component that does not touch the
//! border and is shaped like an ellipse (its area matches the ellipse of its second moments).
//! The result seeds the sub-pixel band measurement.
//!
//! **Uneven illumination.** An illumination gradient or vignetting spreads a back-lit
//! background over more grey levels than separate it from a small target (30 % of 200 DN
//! against a sphere 1 % of the frame): Otsu then splits the background, and the dark corner
//! swallows the target or the bright middle passes for it. A quadratic surface (a gradient
//! and a radial fall-off are quadratic) is fitted to the decimated image, the target and other
//! outliers excluded by a MAD test, and its variation subtracted before thresholding.

use crate::error::{CoreError, CoreResult};
use crate::features::ellipse::Ellipse;
use crate::image::{ImageView, Pixel};

/// Target brightness relative to its surroundings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Polarity {
    Dark,
    Bright,
    Any,
}

impl Polarity {
    pub fn parse(name: Option<&str>) -> CoreResult<Self> {
        match name {
            None | Some("any") => Ok(Self::Any),
            Some("dark") => Ok(Self::Dark),
            Some("bright") => Ok(Self::Bright),
            Some(other) => Err(CoreError::value(
                "polarity",
                format!("expected None, 'dark' or 'bright', got {other:?}"),
            )),
        }
    }
}

/// The coarse target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blob {
    pub ellipse: Ellipse,
    /// +1 when the intensity rises outward across the rim (dark target), -1 otherwise.
    pub outward_sign: f32,
    /// Difference of the two Otsu class means, grey levels.
    pub contrast: f32,
    /// Decimation factor used (the coarse ellipse is good to about this many px).
    pub step: usize,
}

/// Decimated pixels aimed at: enough to see a target of radius ~10 px at full resolution.
const TARGET_PIXELS: usize = 1 << 15;
/// Shape test: area of the blob / area of its moment ellipse.
const AREA_RATIO: std::ops::RangeInclusive<f64> = 0.8..=1.2;
const MIN_BLOB_PIXELS: usize = 30;
/// Contrast needed, in units of the decimated image's noise.
const MIN_CONTRAST_SNR: f32 = 8.0;
/// Fraction of fully saturated blocks above which the image is refused.
const MAX_SATURATED_FRACTION: f64 = 0.01;

struct Component {
    high: bool,
    area: usize,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
    touches_border: bool,
}

/// The dominant elliptical blob of `img` (see the module documentation).
pub fn locate<T: Pixel>(img: &ImageView<'_, T>, polarity: Polarity) -> CoreResult<Blob> {
    let (w, h) = (img.width(), img.height());
    if w < 16 || h < 16 {
        return Err(CoreError::shape(
            "image",
            "at least 16x16 pixels",
            format!("{h}x{w}"),
        ));
    }
    let step = ((w * h / TARGET_PIXELS) as f64).sqrt().floor().max(1.0) as usize;
    let (dw, dh) = (w / step, h / step);
    let dec = decimate(img, step, dw, dh);
    let (lo, hi) = dec
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, u), &v| (l.min(v), u.max(v)));
    if hi - lo < 1e-3 * T::MAX {
        return Err(CoreError::FeatureNotFound(
            "no target: the image is blank or constant (no contrast)".into(),
        ));
    }
    let saturated = dec.iter().filter(|&&v| v >= T::MAX).count();
    if saturated as f64 > MAX_SATURATED_FRACTION * dec.len() as f64 {
        return Err(CoreError::FeatureNotFound(format!(
            "image saturated: {:.0} % of the image at the maximum value {}; reduce the exposure",
            100.0 * saturated as f64 / dec.len() as f64,
            T::MAX
        )));
    }
    let dec = flatten_background(dec, dw, dh);
    let (lo, hi) = dec
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, u), &v| (l.min(v), u.max(v)));
    let (threshold, contrast) = otsu(&dec, lo, hi);
    let noise = decimated_noise(&dec, dw, dh);
    if contrast < MIN_CONTRAST_SNR * noise {
        return Err(CoreError::FeatureNotFound(format!(
            "no target: contrast {contrast:.1} is below {MIN_CONTRAST_SNR} x the noise ({noise:.2})"
        )));
    }
    let comps = components(&dec, dw, dh, threshold);
    let wanted = |c: &Component| match polarity {
        Polarity::Bright => c.high,
        Polarity::Dark => !c.high,
        Polarity::Any => true,
    };
    // The background: the largest component touching the border (the target may be larger).
    let background = comps
        .iter()
        .enumerate()
        .filter(|(_, c)| c.touches_border)
        .max_by_key(|(_, c)| c.area)
        .map(|(i, _)| i);
    let mut best: Option<(&Component, Ellipse)> = None;
    let mut cut_by_border = 0usize;
    for (i, c) in comps.iter().enumerate() {
        if !wanted(c) || c.area < MIN_BLOB_PIXELS || Some(i) == background {
            continue;
        }
        if c.touches_border {
            cut_by_border = cut_by_border.max(c.area);
            continue;
        }
        let Some(e) = moment_ellipse(c) else { continue };
        let ratio = c.area as f64 / (std::f64::consts::PI * e.a * e.b);
        if AREA_RATIO.contains(&ratio) && best.is_none_or(|(b, _)| c.area > b.area) {
            best = Some((c, e));
        }
    }
    let Some((c, e)) = best.filter(|(b, _)| b.area >= cut_by_border) else {
        return Err(CoreError::FeatureNotFound(if cut_by_border > 0 {
            "target cut by the image border: its blob touches the edge of the image or ROI".into()
        } else {
            "no elliptical target: no blob of the wanted polarity is shaped like an ellipse".into()
        }));
    };
    // Block (i, j) covers pixels [j step, (j + 1) step): its centre is at j step + (step - 1) / 2.
    let s = step as f64;
    let off = 0.5 * (s - 1.0);
    Ok(Blob {
        ellipse: Ellipse::new(s * e.xc + off, s * e.yc + off, s * e.a, s * e.b, e.theta)?,
        outward_sign: if c.high { -1.0 } else { 1.0 },
        contrast,
        step,
    })
}

/// Block means of `step x step` pixels, from every other row of a block when it has four or more
/// (half the memory traffic of the full-frame search; the noise still averages down).
fn decimate<T: Pixel>(img: &ImageView<'_, T>, step: usize, dw: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0f32; dw * dh];
    let mut acc = vec![0f32; dw * step];
    let row_step = if step >= 4 { 2 } else { 1 };
    let scale = 1.0 / (step * step.div_ceil(row_step)) as f32;
    for (br, dst) in out.chunks_exact_mut(dw).enumerate() {
        acc.fill(0.0);
        for r in (br * step..(br + 1) * step).step_by(row_step) {
            for (a, p) in acc.iter_mut().zip(&img.row(r)[..dw * step]) {
                *a += p.to_f32();
            }
        }
        for (d, block) in dst.iter_mut().zip(acc.chunks_exact(step)) {
            *d = block.iter().sum::<f32>() * scale;
        }
    }
    out
}

/// Least-squares passes of the background surface (each after excluding the previous outliers).
const BACKGROUND_PASSES: usize = 3;
/// The surface is fitted to every this many pixels of the decimated image (six parameters need
/// far fewer than its 32k pixels; the full set cost ~1.5 ms of the full-frame search).
const BACKGROUND_SUBSAMPLE: usize = 5;
/// Residuals beyond this many robust sigmas are not background.
const BACKGROUND_OUTLIER_SIGMAS: f32 = 3.0;

/// The monomials `1, x, y, x^2, xy, y^2` of a decimated pixel, `x, y` scaled to [-1, 1].
fn quadratic_terms(col: usize, row: usize, dw: usize, dh: usize) -> [f64; 6] {
    let x = 2.0 * col as f64 / (dw - 1) as f64 - 1.0;
    let y = 2.0 * row as f64 / (dh - 1) as f64 - 1.0;
    [1.0, x, y, x * x, x * y, y * y]
}

/// `dec` minus the variation of its smooth background (module documentation): the quadratic
/// surface fitted first to a band along the frame border (background unless the target is cut),
/// then to the pixels within [`BACKGROUND_OUTLIER_SIGMAS`] of the last fit, less its value at
/// the frame centre. Unchanged when the fit is degenerate.
fn flatten_background(mut dec: Vec<f32>, dw: usize, dh: usize) -> Vec<f32> {
    let border = (dw.min(dh) / 16).max(2);
    let in_border = |i: usize| {
        let (col, row) = (i % dw, i / dw);
        col < border || row < border || col + border >= dw || row + border >= dh
    };
    let mut coef = nalgebra::Vector6::<f64>::zeros();
    let mut residuals = Vec::with_capacity(dec.len() / BACKGROUND_SUBSAMPLE + 1);
    let mut limit: Option<f32> = None;
    for _ in 0..BACKGROUND_PASSES {
        let (mut ata, mut atb) = (
            nalgebra::Matrix6::<f64>::zeros(),
            nalgebra::Vector6::zeros(),
        );
        for (i, &v) in dec.iter().enumerate().step_by(BACKGROUND_SUBSAMPLE) {
            let t = nalgebra::Vector6::from(quadratic_terms(i % dw, i / dw, dw, dh));
            let background = match limit {
                None => in_border(i),
                Some(l) => (v - t.dot(&coef) as f32).abs() <= l,
            };
            if background {
                ata.ger(1.0, &t, &t, 1.0);
                atb += t * f64::from(v);
            }
        }
        let Some(solved) = ata.cholesky().map(|c| c.solve(&atb)) else {
            return dec;
        };
        coef = solved;
        residuals.clear();
        residuals.extend(
            dec.iter()
                .enumerate()
                .step_by(BACKGROUND_SUBSAMPLE)
                .map(|(i, &v)| {
                    let t = nalgebra::Vector6::from(quadratic_terms(i % dw, i / dw, dw, dh));
                    (v - t.dot(&coef) as f32).abs()
                }),
        );
        let mid = residuals.len() / 2;
        let mad = *residuals.select_nth_unstable_by(mid, f32::total_cmp).1;
        limit = Some(BACKGROUND_OUTLIER_SIGMAS * 1.4826 * mad.max(1e-3));
    }
    // The level at the frame centre (the constant term) stays: contrasts keep their scale.
    for (i, v) in dec.iter_mut().enumerate() {
        let t = nalgebra::Vector6::from(quadratic_terms(i % dw, i / dw, dw, dh));
        *v -= (t.dot(&coef) - coef[0]) as f32;
    }
    dec
}

/// Otsu's threshold over 256 bins spanning `[lo, hi]`, and the difference of the class means.
fn otsu(values: &[f32], lo: f32, hi: f32) -> (f32, f32) {
    let bins = 256usize;
    let scale = (bins - 1) as f32 / (hi - lo);
    let mut hist = vec![0u32; bins];
    for &v in values {
        hist[((v - lo) * scale) as usize] += 1;
    }
    let total = values.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &n)| i as f64 * n as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut best_var, mut best_diff) = (0.0, 0.0, 0, -1.0, 0.0);
    for (i, &n) in hist.iter().enumerate().take(bins - 1) {
        w0 += n as f64;
        sum0 += i as f64 * n as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let var = w0 * w1 * (m0 - m1).powi(2);
        if var > best_var {
            (best, best_var, best_diff) = (i, var, m1 - m0);
        }
    }
    (
        lo + (best as f32 + 1.0) / scale,
        (best_diff / f64::from(scale)) as f32,
    )
}

/// Noise sigma of the decimated image from the median absolute horizontal difference.
fn decimated_noise(dec: &[f32], dw: usize, dh: usize) -> f32 {
    let mut diffs: Vec<f32> = (0..dh)
        .flat_map(|r| (1..dw).map(move |c| (r, c)))
        .step_by(3)
        .map(|(r, c)| (dec[r * dw + c] - dec[r * dw + c - 1]).abs())
        .collect();
    if diffs.is_empty() {
        return 0.0;
    }
    let mid = diffs.len() / 2;
    let med = *diffs.select_nth_unstable_by(mid, f32::total_cmp).1;
    med / (0.6745 * std::f32::consts::SQRT_2)
}

/// 4-connected components of `dec >= threshold` and of its complement, with their moments.
fn components(dec: &[f32], dw: usize, dh: usize, threshold: f32) -> Vec<Component> {
    let mut label = vec![u32::MAX; dw * dh];
    let mut comps = Vec::new();
    let mut stack = Vec::new();
    for start in 0..dw * dh {
        if label[start] != u32::MAX {
            continue;
        }
        let high = dec[start] >= threshold;
        let id = comps.len() as u32;
        let mut c = Component {
            high,
            area: 0,
            sx: 0.0,
            sy: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            syy: 0.0,
            touches_border: false,
        };
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (r, col) = (i / dw, i % dw);
            let (x, y) = (col as f64, r as f64);
            c.area += 1;
            c.sx += x;
            c.sy += y;
            c.sxx += x * x;
            c.sxy += x * y;
            c.syy += y * y;
            c.touches_border |= r == 0 || col == 0 || r == dh - 1 || col == dw - 1;
            let mut visit = |j: usize| {
                if label[j] == u32::MAX && (dec[j] >= threshold) == high {
                    label[j] = id;
                    stack.push(j);
                }
            };
            if col > 0 {
                visit(i - 1);
            }
            if col + 1 < dw {
                visit(i + 1);
            }
            if r > 0 {
                visit(i - dw);
            }
            if r + 1 < dh {
                visit(i + dw);
            }
        }
        comps.push(c);
    }
    comps
}

/// The ellipse with the component's centroid and second moments (a uniform ellipse of
/// semi-axes a, b has central moments a^2/4, b^2/4 along its axes).
fn moment_ellipse(c: &Component) -> Option<Ellipse> {
    let n = c.area as f64;
    let (mx, my) = (c.sx / n, c.sy / n);
    let (cxx, cxy, cyy) = (
        c.sxx / n - mx * mx + 1.0 / 12.0,
        c.sxy / n - mx * my,
        c.syy / n - my * my + 1.0 / 12.0,
    );
    let tr = 0.5 * (cxx + cyy);
    let d = (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
    let (l1, l2) = (tr + d, tr - d);
    if l2 <= 0.0 {
        return None;
    }
    let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    Ellipse::new(mx, my, 2.0 * l1.sqrt(), 2.0 * l2.sqrt(), theta).ok()
}
