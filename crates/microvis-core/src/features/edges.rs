//! Sub-pixel edge points from the image gradient.
//!
//! Two entry points share one peak interpolator:
//! - [`detect`]: the whole image (or ROI view). Gaussian smoothing matched to the blur, central
//!   differences, non-maximum suppression along the gradient with horizontal/vertical-only
//!   interpolation (Devernay's correction as refined by Grompone von Gioi and Randall, 2017: a
//!   pixel is a maximum along the row when `|gx| >= |gy|`, along the column otherwise, which avoids
//!   the oscillation of diagonal interpolation), a Gaussian (log-parabola) peak, then hysteresis:
//!   8-connected chains kept when one of their pixels reaches the high threshold.
//! - [`probe`]: one 1-D profile along a given normal (tracking bands, ViSP's "moving edges" idea
//!   with sub-pixel peaks). Bilinear interpolation along the exact normal, a derivative-of-Gaussian
//!   along the profile only (so the smoothing adds no curvature bias), the strongest peak of the
//!   expected polarity, a log-parabola refinement. It allocates nothing: the scratch buffer is
//!   the caller's. Bilinear rather than cubic interpolation halves the probe's time (tracking
//!   mode's budget) at the same accuracy once the optical blur is >= 0.7 px (measured on the
//!   accuracy tests' images); it smooths by a phase-dependent variance of 1/6 px^2 on average,
//!   which the measured peak width and the curvature bias then include alike
//!   ([`INTERPOLATION_VARIANCE`]). With a plateau lever ([`ProbeKernel::with_plateau_lever`])
//!   the peak is corrected for the slopes of the two plateaus beside the edge (below).
//!
//! **Plateau slopes.** A face whose reflectance varies (mottle, a highlight's flank) meets the rim
//! with a slope: the sharp profile is a step times `1 + s t`, and after the blur the derivative is
//! a Gaussian peak of area `C` plus a blurred step of height `C s`, which moves the peak by
//! `s sigma^2` (`sigma^2` the peak's width; a slope shared by both sides, e.g. the illumination's,
//! only adds a constant, which moves nothing). The probe reads the derivative a lever of ~3 sigma
//! either side of the peak, where the peak itself has faded, and takes that blurred step (its
//! rise from one side to the other, centred on the peak, of the peak's width) off the three
//! samples of the sub-pixel fit: a 1 %/px slope moved the plain peak by 0.035 px and the
//! corrected one by 0.002 px; on the degraded generator's textured faces the centre RMS went from
//! 0.0135 to 0.0083 px, and on untextured ones the reading's noise costs ~0.001 px.
//!
//! Coordinates: pixel `(row r, column c)` has its centre at `x = c, y = r` of the view.

use crate::error::{CoreError, CoreResult};
use crate::image::{ImageView, Pixel};
use crate::render::blur::norm_cdf;

/// Parameters of [`detect`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeParams {
    /// Gaussian smoothing sigma in px (>= 0.5); about max(1, blur sigma) is best.
    pub sigma: f64,
    /// Hysteresis thresholds on the gradient magnitude of the smoothed image, grey levels per px.
    pub low: f32,
    pub high: f32,
    /// Chains with fewer points are dropped.
    pub min_chain: usize,
}

impl Default for EdgeParams {
    fn default() -> Self {
        Self {
            sigma: 1.5,
            low: 5.0,
            high: 15.0,
            min_chain: 10,
        }
    }
}

/// One sub-pixel edge point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgePoint {
    pub x: f64,
    pub y: f64,
    /// Unit gradient direction of the smoothed image (pointing from dark to bright).
    pub nx: f32,
    pub ny: f32,
    /// Gradient magnitude of the smoothed image at the pixel, grey levels per px.
    pub magnitude: f32,
    /// Index of the 8-connected chain the point belongs to (points of a chain are contiguous).
    pub chain: u32,
}

/// Normalised sampled Gaussian of standard deviation `sigma`, radius `ceil(3 sigma)`.
pub fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-radius..=radius)
        .map(|j| (-(j * j) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|v| (v / sum) as f32).collect()
}

/// Largest view the detector accepts, in pixels (32 Mpx: 800 MB of working memory).
pub const MAX_PIXELS: usize = 1 << 25;
/// Working memory per pixel: the smoothing passes, two gradients, the magnitude, the sub-pixel
/// offsets and the chain marks.
const BYTES_PER_PIXEL: usize = 25;

fn check_sigma(sigma: f64) -> CoreResult<()> {
    if !sigma.is_finite() || !(0.5..=20.0).contains(&sigma) {
        return Err(CoreError::value(
            "sigma",
            format!("smoothing sigma must be in [0.5, 20] px, got {sigma}"),
        ));
    }
    Ok(())
}

/// Sub-pixel edge points of the whole view (see the module documentation).
pub fn detect<T: Pixel>(img: &ImageView<'_, T>, params: &EdgeParams) -> CoreResult<Vec<EdgePoint>> {
    check_sigma(params.sigma)?;
    if !(params.low.is_finite() && params.high.is_finite() && params.low >= 0.0)
        || params.high < params.low
    {
        return Err(CoreError::value(
            "thresholds",
            format!(
                "expected 0 <= low <= high, got low={}, high={}",
                params.low, params.high
            ),
        ));
    }
    let (w, h) = (img.width(), img.height());
    if w * h > MAX_PIXELS {
        // (20000 x 20000 asked for 8 GB of gradients and aborted the process)
        return Err(CoreError::value(
            "image",
            format!(
                "{w} x {h} pixels exceed the edge detector's {MAX_PIXELS} (its buffers take \
                 {BYTES_PER_PIXEL} bytes per pixel); pass a roi"
            ),
        ));
    }
    let kernel = gaussian_kernel(params.sigma);
    let radius = kernel.len() / 2;
    // Points need the smoothing footprint plus the NMS neighbours inside the view.
    let margin = radius + 2;
    if w <= 2 * margin || h <= 2 * margin {
        return Ok(Vec::new());
    }
    let smooth = smooth_separable(img, &kernel);
    let mut gx = vec![0f32; w * h];
    let mut gy = vec![0f32; w * h];
    let mut mag = vec![0f32; w * h];
    for r in 1..h - 1 {
        for c in 1..w - 1 {
            let i = r * w + c;
            let dx = 0.5 * (smooth[i + 1] - smooth[i - 1]);
            let dy = 0.5 * (smooth[i + w] - smooth[i - w]);
            gx[i] = dx;
            gy[i] = dy;
            mag[i] = dx.hypot(dy);
        }
    }
    // Non-maximum suppression with the sub-pixel offset along the row or the column.
    let mut offset = vec![f32::NAN; w * h];
    for r in margin..h - margin {
        for c in margin..w - margin {
            let i = r * w + c;
            let m = mag[i];
            if m < params.low || m == 0.0 {
                continue;
            }
            let step = if gx[i].abs() >= gy[i].abs() { 1 } else { w };
            let (before, after) = (mag[i - step], mag[i + step]);
            if before < m && m >= after {
                offset[i] = peak_offset(before, m, after).0 as f32;
            }
        }
    }
    Ok(link_chains(
        w,
        h,
        &offset,
        &gx,
        &gy,
        &mag,
        params.high,
        params.min_chain,
    ))
}

/// The view as f32, smoothed by the separable `kernel` (edges replicated).
fn smooth_separable<T: Pixel>(img: &ImageView<'_, T>, kernel: &[f32]) -> Vec<f32> {
    let (w, h) = (img.width(), img.height());
    let radius = kernel.len() / 2;
    let mut rows = vec![0f32; w * h];
    let mut line = vec![0f32; w + 2 * radius];
    for r in 0..h {
        let src = img.row(r);
        for (k, v) in line.iter_mut().enumerate() {
            let c = k.saturating_sub(radius).min(w - 1);
            *v = src[c].to_f32();
        }
        let out = &mut rows[r * w..(r + 1) * w];
        for (c, o) in out.iter_mut().enumerate() {
            *o = kernel
                .iter()
                .zip(&line[c..c + kernel.len()])
                .map(|(k, v)| k * v)
                .sum();
        }
    }
    let mut out = vec![0f32; w * h];
    for r in 0..h {
        let dst = &mut out[r * w..(r + 1) * w];
        for (j, k) in kernel.iter().enumerate() {
            let rr = (r + j).saturating_sub(radius).min(h - 1);
            let src = &rows[rr * w..(rr + 1) * w];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += k * s;
            }
        }
    }
    out
}

/// Hysteresis: 8-connected chains of maxima, kept when one point reaches `high`.
#[expect(clippy::too_many_arguments)]
fn link_chains(
    w: usize,
    h: usize,
    offset: &[f32],
    gx: &[f32],
    gy: &[f32],
    mag: &[f32],
    high: f32,
    min_chain: usize,
) -> Vec<EdgePoint> {
    let mut visited = vec![false; w * h];
    let mut points = Vec::new();
    let mut stack = Vec::new();
    let mut chain = 0u32;
    for start in 0..w * h {
        if visited[start] || offset[start].is_nan() {
            continue;
        }
        visited[start] = true;
        stack.push(start);
        let first = points.len();
        let mut strong = false;
        while let Some(i) = stack.pop() {
            let (r, c) = (i / w, i % w);
            let m = mag[i];
            strong |= m >= high;
            let (nx, ny) = (gx[i] / m, gy[i] / m);
            let off = f64::from(offset[i]);
            let (x, y) = if gx[i].abs() >= gy[i].abs() {
                (c as f64 + off, r as f64)
            } else {
                (c as f64, r as f64 + off)
            };
            points.push(EdgePoint {
                x,
                y,
                nx,
                ny,
                magnitude: m,
                chain,
            });
            for dr in [-1isize, 0, 1] {
                for dc in [-1isize, 0, 1] {
                    let (rr, cc) = (r as isize + dr, c as isize + dc);
                    if rr < 0 || cc < 0 || rr >= h as isize || cc >= w as isize {
                        continue;
                    }
                    let j = rr as usize * w + cc as usize;
                    if !visited[j] && !offset[j].is_nan() {
                        visited[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        if strong && points.len() - first >= min_chain {
            chain += 1;
        } else {
            points.truncate(first);
        }
    }
    points
}

/// Sub-pixel offset in [-0.5, 0.5] of the peak of three positive samples `a < b >= c`, and the
/// curvature term `ln a - 2 ln b + ln c` (for a Gaussian peak `-1 / sigma^2`). A Gaussian peak
/// is exact in the log domain; a plain parabola is used if a sample is not positive.
fn peak_offset(a: f32, b: f32, c: f32) -> (f64, f64) {
    let (a, b, c) = (f64::from(a), f64::from(b), f64::from(c));
    let (num, den) = if a > 0.0 && c > 0.0 {
        // ln a - ln c and ln a - 2 ln b + ln c, with two logarithms instead of three
        ((a / c).ln(), (a * c / (b * b)).ln())
    } else {
        (a - c, (a - 2.0 * b + c) / b.max(f64::MIN_POSITIVE))
    };
    if den >= 0.0 {
        return (0.0, den);
    }
    ((0.5 * num / den).clamp(-0.5, 0.5), den)
}

/// The derivative of the profile `samples` at index `i` (`half_taps`: the positive half of the
/// kernel's odd taps, so only half of them are multiplied).
#[inline(always)]
fn derivative(samples: &[f32], half_taps: &[f32], i: usize) -> f32 {
    let radius = half_taps.len();
    half_taps
        .iter()
        .zip(&samples[i + 1..=i + radius])
        .zip(samples[i - radius..i].iter().rev())
        .map(|((k, after), before)| k * (after - before))
        .sum()
}

/// Mean variance, px^2, by which [`probe`]'s bilinear interpolation smooths the image: `f (1 - f)`
/// per axis at sub-pixel phase `f`, 1/6 averaged over the phases (a blur that, like the optical
/// one, both widens the derivative peaks and shifts curved edges inward).
pub const INTERPOLATION_VARIANCE: f64 = 1.0 / 6.0;

/// Pre-computed filter of [`probe`]: derivative-of-Gaussian taps along the profile.
#[derive(Clone, Debug)]
pub struct ProbeKernel {
    sigma: f64,
    /// `taps[j]` weights sample `t + j - radius`; normalised so a unit ramp gives 1.
    taps: Vec<f32>,
    half_range: usize,
    /// Distance from the peak at which the plateaus' slopes are read, px (0: not corrected).
    plateau_lever: f64,
    /// Samples beyond the profile on either side that the plateau lever may read.
    lever_extension: usize,
}

impl ProbeKernel {
    /// Derivative of Gaussian of `sigma` px; peaks searched within `+-half_range` px of the site.
    pub fn new(sigma: f64, half_range: f64) -> CoreResult<Self> {
        check_sigma(sigma)?;
        if !half_range.is_finite() || !(1.0..=200.0).contains(&half_range) {
            return Err(CoreError::value(
                "half_range",
                format!("search half-range must be in [1, 200] px, got {half_range}"),
            ));
        }
        let radius = (3.0 * sigma).ceil() as i64;
        let raw: Vec<f64> = (-radius..=radius)
            .map(|j| j as f64 * (-(j * j) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let norm: f64 = (-radius..=radius)
            .zip(&raw)
            .map(|(j, v)| j as f64 * v)
            .sum();
        Ok(Self {
            sigma,
            taps: raw.iter().map(|v| (v / norm) as f32).collect(),
            half_range: half_range.ceil() as usize,
            plateau_lever: 0.0,
            lever_extension: 0,
        })
    }
    /// The kernel with [`probe`]'s plateau-slope correction (module documentation): the slopes
    /// are read `lever` px either side of each peak, about 3x the peak's expected width (closer,
    /// the peak's own tail leaks in; further, the slope read is less the edge's own). Where the
    /// image ends before the lever does, the peak stays uncorrected.
    pub fn with_plateau_lever(self, lever: f64) -> CoreResult<Self> {
        if !lever.is_finite() || !(1.0..=100.0).contains(&lever) {
            return Err(CoreError::value(
                "lever",
                format!("plateau lever must be in [1, 100] px, got {lever}"),
            ));
        }
        Ok(Self {
            plateau_lever: lever,
            lever_extension: lever.ceil() as usize + 1,
            ..self
        })
    }
    pub fn sigma(&self) -> f64 {
        self.sigma
    }
    pub fn half_range(&self) -> usize {
        self.half_range
    }
    fn radius(&self) -> usize {
        self.taps.len() / 2
    }
    /// Whether the profile through `(x, y)` along `(nx, ny)` lies inside the image, with a
    /// pixel to spare around the interpolation's footprint.
    pub fn fits<T: Pixel>(&self, img: &ImageView<'_, T>, x: f64, y: f64, nx: f64, ny: f64) -> bool {
        let reach = (self.profile_len() / 2) as f64;
        interpolable(img, x - reach * nx, y - reach * ny)
            && interpolable(img, x + reach * nx, y + reach * ny)
    }
    /// Profile samples every probe reads (those [`Self::fits`] checks).
    pub fn profile_len(&self) -> usize {
        2 * (self.half_range + 1 + self.radius()) + 1
    }
    /// The scratch length [`probe`] needs.
    pub fn scratch_len(&self) -> usize {
        // the samples, then the derivatives at the 2 half_range + 1 searched positions and
        // their two neighbours
        self.profile_len() + 2 * self.lever_extension + 2 * self.half_range + 3
    }
}

/// Largest rise of the derivative across an edge that [`probe`] takes for the plateaus' slopes,
/// as a fraction of the peak: 3x the most the textured, vignetted and highlighted faces of the
/// degraded generator show (0.08; the noise alone reaches 0.07). Beyond it another edge lies
/// within the lever (a dust grain, a chamfer), and the peak stays as it is.
const MAX_PLATEAU_RISE: f32 = 0.25;

/// Whether [`ProfileLine::sample`] may read position `(px, py)`, with a pixel to spare.
fn interpolable<T: Pixel>(img: &ImageView<'_, T>, px: f64, py: f64) -> bool {
    px >= 1.0 && py >= 1.0 && px < img.width() as f64 - 2.0 && py < img.height() as f64 - 2.0
}

/// The line a probe samples, in 32.32 fixed point: sample `k` of the scratch lies at
/// `origin + k step`. Each sample then costs integer multiplications and shifts instead of
/// float-to-integer conversions; positions are exact to ~1e-8 px.
struct ProfileLine {
    origin: [i64; 2],
    step: [i64; 2],
}

/// 2^32, the fixed point's unit.
const FIXED_ONE: f64 = 4_294_967_296.0;

impl ProfileLine {
    /// Sample `k` at `(x, y) + (k - centre) (nx, ny)`.
    fn new(x: f64, y: f64, nx: f64, ny: f64, centre: usize) -> Self {
        // truncated: 2^-32 px is below anything measured
        let to_fixed = |v: f64| (v * FIXED_ONE) as i64;
        let back = centre as f64;
        Self {
            origin: [to_fixed(x - back * nx), to_fixed(y - back * ny)],
            step: [to_fixed(nx), to_fixed(ny)],
        }
    }

    /// The bilinear interpolation of the view at sample `k`, whose position must be
    /// [`interpolable`] (so it is positive: the shift is the floor).
    #[inline(always)]
    fn sample<T: Pixel>(&self, img: &ImageView<'_, T>, k: usize) -> f32 {
        let k = k as i64;
        let (px, py) = (
            self.origin[0] + k * self.step[0],
            self.origin[1] + k * self.step[1],
        );
        let fraction = |v: i64| (v as u32) as f32 * (1.0 / FIXED_ONE as f32);
        img.interpolate(
            (px >> 32) as usize,
            (py >> 32) as usize,
            fraction(px),
            fraction(py),
        )
    }
}

/// The edge found by [`probe`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeEdge {
    pub x: f64,
    pub y: f64,
    /// Signed distance from the site along the normal, px.
    pub offset: f64,
    /// Derivative along the normal at the peak, grey levels per px (signed).
    pub strength: f32,
    /// Squared width of the derivative peak, px^2: blur^2 + pixel box (1/12) + kernel sigma^2
    /// + the interpolation's smoothing ([`INTERPOLATION_VARIANCE`] on average).
    pub width2: f64,
}

/// The edge on the line through `(x, y)` along the unit normal `(nx, ny)`: the strongest
/// derivative peak within the kernel's half-range whose sign matches `polarity` (+1: intensity
/// increases along the normal, -1: decreases, 0: either) and whose magnitude reaches
/// `min_strength`, corrected for the plateaus' slopes if the kernel has a lever. `None` when
/// there is none or the profile leaves the image. `scratch` is resized to
/// [`ProbeKernel::scratch_len`] (no allocation once it has that capacity).
#[expect(clippy::too_many_arguments)]
pub fn probe<T: Pixel>(
    img: &ImageView<'_, T>,
    kernel: &ProbeKernel,
    x: f64,
    y: f64,
    nx: f64,
    ny: f64,
    polarity: f32,
    min_strength: f32,
    scratch: &mut Vec<f32>,
) -> Option<ProbeEdge> {
    if !kernel.fits(img, x, y, nx, ny) {
        return None;
    }
    // The profile fills `scratch[extension..extension + n]`; the lever's samples beyond it are
    // read only where a peak needs them.
    let n = kernel.profile_len();
    let extension = kernel.lever_extension;
    let centre = extension + n / 2;
    // Indices are small: through u32, their conversion to f64 is a single instruction.
    let t_of = |k: usize| f64::from(k as u32) - f64::from(centre as u32);
    let hr = kernel.half_range;
    // The samples, then the derivatives of the peak search at `from..from + searched`. Every
    // sample read is written first: no zeroing, only the length (a tracker's probes all share
    // one kernel).
    let (from, searched) = (centre - hr - 1, 2 * hr + 3);
    scratch.resize(kernel.scratch_len(), 0.0);
    let (samples, derivatives) = scratch.split_at_mut(n + 2 * extension);
    let line = ProfileLine::new(x, y, nx, ny, centre);
    let sample = |k: usize| line.sample(img, k);
    for (k, s) in samples.iter_mut().enumerate().skip(extension).take(n) {
        *s = sample(k);
    }
    let radius = kernel.radius();
    let half_taps = &kernel.taps[radius + 1..];
    // Tap by tap over all the searched positions: the inner loop is contiguous and vectorises
    // (the same sums, in the same order, as [`derivative`]).
    derivatives.fill(0.0);
    for (j, &k) in half_taps.iter().enumerate() {
        let after = &samples[from + 1 + j..from + 1 + j + searched];
        let before = &samples[from - 1 - j..from - 1 - j + searched];
        for ((d, a), b) in derivatives.iter_mut().zip(after).zip(before) {
            *d += k * (a - b);
        }
    }
    let sign = if polarity > 0.0 {
        1.0
    } else if polarity < 0.0 {
        -1.0
    } else {
        0.0
    };
    let mut best: Option<(usize, f32, f32, f32, f32)> = None;
    for (k, w) in derivatives.windows(3).enumerate() {
        let s = if sign == 0.0 { w[1].signum() } else { sign };
        let (a, b, c) = (s * w[0], s * w[1], s * w[2]);
        if b >= min_strength && a < b && b >= c && best.is_none_or(|(_, _, bb, ..)| b > bb) {
            best = Some((from + 1 + k, a, b, c, s));
        }
    }
    let (i, a, b, c, peak_sign) = best?;
    let (off, curvature) = peak_offset(a, b, c);
    let width2 = if curvature < 0.0 {
        -1.0 / curvature
    } else {
        f64::INFINITY
    };
    let strength = if sign == 0.0 { b } else { sign * b };
    let edge = |t: f64| ProbeEdge {
        x: x + t * nx,
        y: y + t * ny,
        offset: t,
        strength,
        width2,
    };
    let ti = t_of(i);
    let lever = kernel.plateau_lever;
    if lever > 0.0 && width2.is_finite() {
        // The derivative's levels `lever` px either side of the peak, interpolated between the
        // samples' (which `extension` keeps inside the scratch, so the indices are positive and
        // truncation is the floor).
        let (inner, outer) = (
            (f64::from(i as u32) + off - lever) as usize,
            (f64::from(i as u32) + off + lever) as usize,
        );
        let (first, last) = (inner - radius, outer + 1 + radius);
        if !(interpolable(img, x + t_of(first) * nx, y + t_of(first) * ny)
            && interpolable(img, x + t_of(last) * nx, y + t_of(last) * ny))
        {
            return Some(edge(ti + off));
        }
        for k in (first..extension).chain(extension + n..=last) {
            samples[k] = sample(k);
        }
        let level = |m: usize, u: f64| {
            let (d0, d1) = (
                derivative(samples, half_taps, m),
                derivative(samples, half_taps, m + 1),
            );
            let f = (u - t_of(m)) as f32;
            peak_sign * (d0 + f * (d1 - d0))
        };
        let t = ti + off;
        let (before, after) = (level(inner, t - lever), level(outer, t + lever));
        if (after - before).abs() > MAX_PLATEAU_RISE * b {
            return Some(edge(t));
        }
        // The blurred step between them, centred on the peak and of its width, comes off the
        // peak's samples (module documentation).
        let sigma = width2.sqrt();
        let step = |u: f64| {
            (f64::from(before) + f64::from(after - before) * norm_cdf((u - t) / sigma)) as f32
        };
        let (a2, b2, c2) = (a - step(ti - 1.0), b - step(ti), c - step(ti + 1.0));
        if b2 > 0.0 && a2 < b2 && b2 >= c2 {
            return Some(edge(ti + peak_offset(a2, b2, c2).0));
        }
    }
    Some(edge(ti + off))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_samples_are_the_bilinear_interpolation_at_their_positions() {
        let (w, h) = (64, 48);
        let data: Vec<u8> = (0..w * h)
            .map(|i| ((i * 37 + i / w * 11) % 251) as u8)
            .collect();
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let pixel = |c: usize, r: usize| f64::from(data[r * w + c]);
        for (x, y, angle) in [(20.3, 17.8, 0.3), (31.01, 24.99, 2.2), (40.5, 30.25, -1.9)] {
            let (nx, ny) = (f64::cos(angle), f64::sin(angle));
            let centre = 12;
            let line = ProfileLine::new(x, y, nx, ny, centre);
            for k in 0..2 * centre + 1 {
                let t = k as f64 - centre as f64;
                let (px, py) = (x + t * nx, y + t * ny);
                let (c, r) = (px.floor() as usize, py.floor() as usize);
                let (fx, fy) = (px - px.floor(), py - py.floor());
                let top = pixel(c, r) + fx * (pixel(c + 1, r) - pixel(c, r));
                let bottom = pixel(c, r + 1) + fx * (pixel(c + 1, r + 1) - pixel(c, r + 1));
                let expected = top + fy * (bottom - top);
                let got = f64::from(line.sample(&img, k));
                assert!(
                    (got - expected).abs() < 1e-3,
                    "{x} {y} {angle} k={k}: {got} vs {expected}"
                );
            }
        }
    }

    /// A vertical blurred step at x = `edge` (error-function profile), 8-bit.
    fn step_image(w: usize, h: usize, edge: f64, blur: f64) -> Vec<u8> {
        let mut data = vec![0u8; w * h];
        for r in 0..h {
            for c in 0..w {
                let u = (c as f64 - edge) / (blur * std::f64::consts::SQRT_2);
                let v = 50.0 + 150.0 * 0.5 * (1.0 + erf(u));
                data[r * w + c] = v.round() as u8;
            }
        }
        data
    }

    fn erf(x: f64) -> f64 {
        // Abramowitz-Stegun 7.1.26 is too coarse here; integrate the Gaussian numerically.
        let n = 2000;
        let h = x / n as f64;
        let f = |t: f64| (-t * t).exp();
        let mut s = f(0.0) + f(x);
        for k in 1..n {
            s += f(k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0 * 2.0 / std::f64::consts::PI.sqrt()
    }

    /// A vertical edge at x = `edge`, 16-bit: the face on the right with a reflectance rising by
    /// `slope` (relative, per px) into it, blurred by `blur` after the reflectance, plus a slope
    /// of `shared` grey levels per px over the whole image (the illumination's).
    fn sloped_face_image(
        w: usize,
        h: usize,
        edge: f64,
        blur: f64,
        slope: f64,
        shared: f64,
    ) -> Vec<u16> {
        let (background, contrast) = (5000.0, 40000.0);
        let row: Vec<u16> = (0..w)
            .map(|c| {
                let u = c as f64 - edge;
                let cdf = 0.5 * (1.0 + erf(u / (blur * std::f64::consts::SQRT_2)));
                let pdf = (-0.5 * (u / blur).powi(2)).exp()
                    / (blur * (2.0 * std::f64::consts::PI).sqrt());
                // The blur of step(u) * (1 + slope u).
                let face = (1.0 + slope * u) * cdf + slope * blur * blur * pdf;
                (background + shared * c as f64 + contrast * face).round() as u16
            })
            .collect();
        row.repeat(h)
    }

    #[test]
    fn the_plateau_lever_removes_the_shift_of_a_sloped_face() {
        let (w, h, edge, blur) = (60, 12, 30.3, 1.2);
        let plain = ProbeKernel::new(blur, 4.0).unwrap();
        // Three widths of the derivative peak (blur, kernel and the interpolation's smoothing).
        let lever = 3.0 * (2.0 * blur * blur + INTERPOLATION_VARIANCE).sqrt();
        let levered = plain.clone().with_plateau_lever(lever).unwrap();
        let mut scratch = Vec::new();
        // The edge's position relative to the flat face's (the same sampling, so the same
        // sub-pixel interpolation error, -0.008 px here).
        let mut shift = |slope: f64, shared: f64, kernel: &ProbeKernel| {
            let mut at = |data: &[u16]| {
                let img = ImageView::contiguous(data, w, h).unwrap();
                probe(&img, kernel, 29.6, 6.0, 1.0, 0.0, 1.0, 5.0, &mut scratch)
                    .unwrap()
                    .x
            };
            at(&sloped_face_image(w, h, edge, blur, slope, shared))
                - at(&sloped_face_image(w, h, edge, blur, 0.0, 0.0))
        };
        // 1 % per px into the face: the plain peak moves by slope * width^2 = 0.035 px, the
        // levered one by 0.002 px.
        let moved = shift(0.01, 0.0, &plain);
        assert!(moved > 0.03, "{moved}");
        let moved = shift(0.01, 0.0, &levered);
        assert!(moved.abs() < 0.003, "{moved}");
        // A slope both sides share (100 grey levels per px on a 40000 contrast) moves neither.
        for kernel in [&plain, &levered] {
            let moved = shift(0.0, 100.0, kernel);
            assert!(moved.abs() < 0.003, "{moved}");
        }
        // Where the image ends before the lever, the peak stays uncorrected.
        let data = sloped_face_image(w, h, edge, blur, 0.01, 0.0);
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let short = ProbeKernel::new(blur, 4.0)
            .unwrap()
            .with_plateau_lever(40.0)
            .unwrap();
        let (a, b) = (
            probe(&img, &plain, 29.6, 6.0, 1.0, 0.0, 1.0, 5.0, &mut scratch).unwrap(),
            probe(&img, &short, 29.6, 6.0, 1.0, 0.0, 1.0, 5.0, &mut scratch).unwrap(),
        );
        assert_eq!(a, b);
        assert!(plain.with_plateau_lever(0.5).is_err());
    }

    #[test]
    fn detect_finds_a_straight_edge_to_a_few_hundredths() {
        let (w, h) = (40, 30);
        let data = step_image(w, h, 20.3, 1.2);
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let pts = detect(&img, &EdgeParams::default()).unwrap();
        assert!(pts.len() > 15, "{} points", pts.len());
        for p in &pts {
            assert!((p.x - 20.3).abs() < 0.03, "x = {}", p.x);
            assert!(p.nx > 0.99);
            assert_eq!(p.chain, 0);
        }
    }

    #[test]
    fn probe_finds_the_edge_along_an_oblique_normal() {
        let (w, h) = (40, 30);
        let data = step_image(w, h, 20.3, 1.2);
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let kernel = ProbeKernel::new(1.2, 5.0).unwrap();
        let mut scratch = Vec::new();
        let (nx, ny) = (0.8f64, 0.6f64);
        let e = probe(&img, &kernel, 18.0, 15.0, nx, ny, 1.0, 5.0, &mut scratch).unwrap();
        assert!((e.x - 20.3).abs() < 0.03, "x = {}", e.x);
        assert!(e.strength > 0.0);
        // Width along the oblique normal: blur^2 / cos^2 of the angle + kernel^2.
        assert!(
            (e.width2 - (1.44 / 0.64 + 1.44)).abs() < 0.5,
            "{}",
            e.width2
        );
        // Wrong polarity: nothing.
        assert!(probe(&img, &kernel, 18.0, 15.0, nx, ny, -1.0, 5.0, &mut scratch).is_none());
        // Leaving the image: nothing.
        assert!(probe(&img, &kernel, 2.0, 15.0, 1.0, 0.0, 1.0, 5.0, &mut scratch).is_none());
    }
}
