//! Exact pixel-area rendering of synthetic microscope images.
//!
//! Pipeline, per image: (1) exact coverage of each shape (`coverage`: analytic for ellipses,
//! scanline accumulation for polygons), painted in order over a background; (2) Gaussian blur
//! consistent with "blur, then integrate over the pixel" (`blur`), computed only where the image
//! is not constant; (3) illumination gradient, noise, rounding and clamping (`finish`).
//! Everything outside the shapes' blurred bounding box is the background constant and is written
//! with plain fill loops.

pub mod blur;
pub mod coverage;
pub mod disc;
pub mod noise;
pub mod realistic;

use crate::error::{CoreError, CoreResult, ensure_finite};
use blur::{BlurKernel, BlurScratch, reset};
use coverage::{CellMoments, Coverage, EllipseShape, Window, ellipse_coverage, polygon_coverage};
use noise::{GaussianStream, Rng};
use realistic::Effects;

/// Largest accepted image side, in pixels.
pub const MAX_SIDE: usize = 16384;
/// Largest accepted blur sigma, in pixels.
pub const MAX_BLUR_SIGMA: f64 = 50.0;

/// One shape painted with a grey level (before blur), over what lies beneath.
#[derive(Clone, Copy, Debug)]
pub struct Layer<'a> {
    pub coverage: &'a Coverage,
    pub value: f64,
}

/// Pixel type of the result.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// Unrounded, unclamped float64 values.
    Float,
    /// Rounded and clamped to `0..=2^bits - 1`; 8 -> u8, 12 and 16 -> u16.
    Bits(u32),
}

impl Output {
    pub fn from_bits(bits: u32) -> CoreResult<Self> {
        match bits {
            8 | 12 | 16 => Ok(Output::Bits(bits)),
            _ => Err(CoreError::value(
                "bits",
                format!("expected 8, 12 or 16, got {bits}"),
            )),
        }
    }
}

/// What happens after the blur.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Finish {
    /// Illumination gradient: values are multiplied by
    /// `1 + gx (x - W/2)/W + gy (y - H/2)/H` (x = column, y = row).
    pub gradient: [f64; 2],
    /// Signal-independent noise sigma, grey levels.
    pub read_noise: f64,
    /// Shot noise: variance `shot_gain * value` added to `read_noise^2` (Poisson approximated by
    /// a Gaussian; `shot_gain` is grey levels per photo-electron). 0 disables it.
    pub shot_gain: f64,
    pub output: Output,
    pub seed: u64,
}

/// Pixels of a rendered image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub enum Pixels {
    F64(Vec<f64>),
    U8(Vec<u8>),
    U16(Vec<u16>),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Rendered {
    pub width: usize,
    pub height: usize,
    pub pixels: Pixels,
}

/// The blurred, not yet finished image: a rectangle of computed values in a constant field.
struct Composite<'a> {
    background: f64,
    /// `(row0, col0, width, height)` of `values` in the image, or None if all background.
    region: Option<(usize, usize, usize, usize)>,
    values: &'a [f64],
}

/// The working buffers of a rendering, kept by each thread for its next one: a frame then
/// allocates only its result (a fresh page costs a fault, and the blurred region's buffers are
/// megabytes). Buffers grown past `RETAINED_LEN` are freed after the frame.
#[derive(Default)]
struct Scratch {
    input: Vec<f64>,
    cut_at: Vec<u32>,
    cut: Vec<(i64, i64, f64, CellMoments)>,
    /// The face's reflectance over `input` (realistic effects).
    reflectance: Vec<f64>,
    values: Vec<f64>,
    blur: BlurScratch,
}

/// Largest buffer (elements) a thread keeps between renderings: a full 2448 x 2048 frame.
const RETAINED_LEN: usize = 1 << 23;

impl Scratch {
    fn trim(&mut self) {
        fn trim<T>(v: &mut Vec<T>) {
            if v.capacity() > RETAINED_LEN {
                *v = Vec::new();
            }
        }
        trim(&mut self.input);
        trim(&mut self.cut_at);
        trim(&mut self.cut);
        trim(&mut self.reflectance);
        trim(&mut self.values);
        self.blur.trim(RETAINED_LEN);
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// Checks an image size.
pub fn check_size(width: usize, height: usize) -> CoreResult<()> {
    for (what, v) in [("width", width), ("height", height)] {
        if v == 0 || v > MAX_SIDE {
            return Err(CoreError::value(
                what,
                format!("expected 1..={MAX_SIDE} pixels, got {v}"),
            ));
        }
    }
    Ok(())
}

/// Checks a blur sigma.
pub fn check_blur(blur_sigma: f64) -> CoreResult<()> {
    ensure_finite("blur_sigma", &[blur_sigma])?;
    if !(0.0..=MAX_BLUR_SIGMA).contains(&blur_sigma) {
        return Err(CoreError::value(
            "blur_sigma",
            format!("expected 0..={MAX_BLUR_SIGMA} px, got {blur_sigma}"),
        ));
    }
    Ok(())
}

/// The cells whose coverage a rendering with this blur needs: the image plus the blur support.
pub fn coverage_window(width: usize, height: usize, blur_sigma: f64) -> Window {
    Window::around_image(width, height, BlurKernel::radius_for(blur_sigma))
}

/// The layers painted over the background, times the face's reflectance when there is one (the
/// optics image the object's radiance: reflectance times illumination, sharp), then blurred.
fn compose<'s>(
    width: usize,
    height: usize,
    background: f64,
    layers: &[Layer<'_>],
    blur_sigma: f64,
    face: Option<&realistic::FaceField>,
    scratch: &'s mut Scratch,
) -> Composite<'s> {
    let kernel = BlurKernel::new(blur_sigma);
    let r = kernel.as_ref().map_or(0, |k| k.radius) as i64;
    let bounds = layers
        .iter()
        .filter_map(|l| l.coverage.bounds())
        .reduce(|a, b| Window {
            r0: a.r0.min(b.r0),
            r1: a.r1.max(b.r1),
            c0: a.c0.min(b.c0),
            c1: a.c1.max(b.c1),
        });
    let empty = Composite {
        background,
        region: None,
        values: &[],
    };
    let Some(b) = bounds else { return empty };
    // Output rectangle: where the blurred image can differ from the background.
    let or0 = (b.r0 - r).max(0);
    let or1 = (b.r1 + r).min(height as i64);
    let oc0 = (b.c0 - r).max(0);
    let oc1 = (b.c1 + r).min(width as i64);
    if or0 >= or1 || oc0 >= oc1 {
        return empty;
    }
    // Input rectangle: the output grown by the blur support.
    let (ir0, ic0) = (or0 - r, oc0 - r);
    let in_w = (oc1 - oc0 + 2 * r) as usize;
    let in_h = (or1 - or0 + 2 * r) as usize;
    let Scratch {
        input,
        cut_at,
        cut,
        reflectance,
        values,
        blur,
    } = scratch;
    let input = reset(input, in_w * in_h, background);
    // Cut cells' higher moments, splatted after the blur. A later layer hides what it covers:
    // `cut_at` finds an earlier entry of a pixel so that it can be scaled by the uncovered part.
    cut.clear();
    let track = kernel.is_some() && layers.len() > 1;
    let cut_at = reset(cut_at, if track { in_w * in_h } else { 0 }, u32::MAX);
    for layer in layers {
        let v = layer.value;
        for s in &layer.coverage.spans {
            let y = s.row - ir0;
            if y < 0 || y >= in_h as i64 {
                continue;
            }
            let x0 = (s.c0 - ic0).clamp(0, in_w as i64) as usize;
            let x1 = (s.c1 - ic0).clamp(0, in_w as i64) as usize;
            let row = y as usize * in_w;
            input[row + x0..row + x1].fill(v);
            if track && !cut.is_empty() {
                for at in &cut_at[row + x0..row + x1] {
                    if *at != u32::MAX {
                        cut[*at as usize].2 = 0.0;
                    }
                }
            }
        }
        for c in &layer.coverage.cells {
            let (x, y) = (c.col - ic0, c.row - ir0);
            if x < 0 || y < 0 || x >= in_w as i64 || y >= in_h as i64 {
                continue;
            }
            let idx = y as usize * in_w + x as usize;
            let px = &mut input[idx];
            let contrast = v - *px;
            *px += contrast * c.moments[0];
            if kernel.is_some() {
                if track {
                    if cut_at[idx] != u32::MAX {
                        cut[cut_at[idx] as usize].2 *= 1.0 - c.moments[0];
                    }
                    cut_at[idx] = cut.len() as u32;
                }
                cut.push((x - r, y - r, contrast, c.moments));
            }
        }
    }
    if let Some(face) = face {
        let refl = reset(reflectance, in_w * in_h, 1.0);
        for (y, (row, row_refl)) in input
            .chunks_exact_mut(in_w)
            .zip(refl.chunks_exact_mut(in_w))
            .enumerate()
        {
            let near = face.reflectance_row(ir0 + y as i64, ic0, row_refl);
            for (v, k) in row[near.clone()].iter_mut().zip(&row_refl[near]) {
                *v = background + (*v - background) * k;
            }
        }
        // The reflectance scales a cell's sub-pixel moments as it scales the pixel.
        for (x, y, contrast, _) in cut.iter_mut() {
            *contrast *= refl[(*y + r) as usize * in_w + (*x + r) as usize];
        }
    }
    let (out_w, out_h) = ((oc1 - oc0) as usize, (or1 - or0) as usize);
    let values: &[f64] = match &kernel {
        None => input,
        Some(k) => {
            k.convolve_valid(input, in_w, in_h, values, blur);
            k.splat_cells(values, out_w, cut, blur);
            values
        }
    };
    Composite {
        background,
        region: Some((or0 as usize, oc0 as usize, out_w, out_h)),
        values,
    }
}

/// Gradient, noise and quantisation over the whole image.
fn finish(
    width: usize,
    height: usize,
    comp: &Composite,
    f: &Finish,
    effects: Option<&Effects>,
) -> Rendered {
    let [gx, gy] = f.gradient;
    let has_gradient = gx != 0.0 || gy != 0.0 || effects.is_some_and(Effects::shades_field);
    let (row_vignetting, col_vignetting) = match effects {
        Some(e) if e.vignetting != 0.0 => e.vignetting_terms(width, height),
        _ => (vec![0.0; height], vec![0.0; width]),
    };
    let col_gain: Vec<f64> = (0..width)
        .map(|x| gx * (x as f64 - width as f64 / 2.0) / width as f64 + col_vignetting[x])
        .collect();
    let read_var = f.read_noise * f.read_noise;
    let sigma_of = |v: f64| (read_var + f.shot_gain * v.max(0.0)).sqrt();
    let noisy = f.read_noise > 0.0 || f.shot_gain > 0.0;
    let mut gauss = GaussianStream::new(f.seed);
    let n = width * height;
    let mut pixels = match f.output {
        Output::Float => Pixels::F64(vec![0.0; n]),
        Output::Bits(8) => Pixels::U8(vec![0; n]),
        Output::Bits(_) => Pixels::U16(vec![0; n]),
    };
    let max = match f.output {
        Output::Float => f64::INFINITY,
        Output::Bits(b) => ((1u32 << b) - 1) as f64,
    };
    let bg = comp.background;
    let bg_q = (bg.clamp(0.0, max) + 0.5) as u32;
    // Background runs of a noisy quantised image without gradient: one lookup per pixel.
    let bg_lut = (noisy && !has_gradient && f.output != Output::Float).then(|| {
        let sd = sigma_of(bg);
        gauss.lookup_table(|z| (bg + sd * z).clamp(0.0, max) + 0.5)
    });
    // Realistic shading of a noisy quantised image: noise first (a background pixel is one float
    // lookup), then the gain, so that a shaded pixel's noise is the unshaded one's times the gain.
    let shade_lut =
        (noisy && has_gradient && effects.is_some() && f.output != Output::Float).then(|| {
            let sd = sigma_of(bg);
            gauss.lookup_table(|z| bg + sd * z)
        });
    let lut8: Vec<u8> = bg_lut.iter().flatten().map(|&v| v as u8).collect();
    let lut16: Vec<u16> = bg_lut.iter().flatten().map(|&v| v as u16).collect();
    let mut line = vec![0.0f64; width];
    let mut sd = vec![0.0f64; width];
    // One vignetting term per row (zeros without vignetting).
    for (y, &row_vignetting) in row_vignetting.iter().enumerate() {
        let (c0, src) = comp
            .region
            .filter(|&(r0, _, _, h)| (r0..r0 + h).contains(&y))
            .map_or((width, &[][..]), |(r0, c0, w, _)| {
                (c0, &comp.values[(y - r0) * w..(y - r0 + 1) * w])
            });
        let c1 = c0 + src.len();
        let row0 = y * width;
        if !has_gradient && (!noisy || bg_lut.is_some()) {
            // Background runs by fill or lookup; per-pixel work only in the computed rectangle.
            for run in [row0..row0 + c0, row0 + c1..row0 + width] {
                match &mut pixels {
                    Pixels::F64(p) => p[run].fill(bg),
                    Pixels::U8(p) if noisy => gauss.fill_from(&mut p[run], &lut8),
                    Pixels::U16(p) if noisy => gauss.fill_from(&mut p[run], &lut16),
                    Pixels::U8(p) => p[run].fill(bg_q as u8),
                    Pixels::U16(p) => p[run].fill(bg_q as u16),
                }
            }
            let mid = &mut line[..src.len()];
            mid.copy_from_slice(src);
            add_noise(&mut gauss, mid, &mut sd, f, &sigma_of);
            store(&mut pixels, row0 + c0, mid, None, max);
            continue;
        }
        if let Some(lut) = &shade_lut {
            gauss.fill_from(&mut line[..c0], lut);
            gauss.fill_from(&mut line[c1..], lut);
            let mid = &mut line[c0..c1];
            mid.copy_from_slice(src);
            add_noise(&mut gauss, mid, &mut sd, f, &sigma_of);
        } else {
            line.fill(bg);
            line[c0..c1].copy_from_slice(src);
        }
        let row_gain = 1.0 + gy * (y as f64 - height as f64 / 2.0) / height as f64 + row_vignetting;
        if shade_lut.is_some() && !effects.is_some_and(|e| e.dust_reaches_row(y)) {
            // Noise is in and no dust shadow here: gain and quantisation in one pass.
            store(&mut pixels, row0, &line, Some((row_gain, &col_gain)), max);
            continue;
        }
        if has_gradient {
            for (v, g) in line.iter_mut().zip(&col_gain) {
                *v *= row_gain + g;
            }
            if let Some(e) = effects {
                e.shade_dust_row(y, &mut line);
            }
        }
        if shade_lut.is_none() {
            add_noise(&mut gauss, &mut line, &mut sd, f, &sigma_of);
        }
        store(&mut pixels, row0, &line, None, max);
    }
    if let Some(e) = effects.filter(|e| e.hot_pixel_fraction > 0.0) {
        for at in e.hot_pixels(width, height) {
            store(&mut pixels, at, &[e.hot_level], None, max);
        }
    }
    Rendered {
        width,
        height,
        pixels,
    }
}

/// Read and shot noise on `values` (`sd` is scratch of at least the same length).
fn add_noise(
    gauss: &mut GaussianStream,
    values: &mut [f64],
    sd: &mut [f64],
    f: &Finish,
    sigma_of: &dyn Fn(f64) -> f64,
) {
    if f.shot_gain > 0.0 {
        let sd = &mut sd[..values.len()];
        for (s, v) in sd.iter_mut().zip(values.iter()) {
            *s = sigma_of(*v);
        }
        gauss.add_scaled(values, sd);
    } else if f.read_noise > 0.0 {
        gauss.add_scaled(values, &[f.read_noise]);
    }
}

/// Rounds half up and clamps to `[0, max]` (NaN gives 0), `max` < 2^16. A plain truncating cast
/// (no saturation checks), so that the loops over a row vectorise.
#[inline]
fn quantise(v: f64, max: f64) -> i32 {
    debug_assert!(max < 65536.0);
    let v = if v > 0.0 { v } else { 0.0 };
    let v = if v < max { v } else { max };
    // SAFETY: v + 0.5 is finite and in [0.5, 2^16), which i32 represents.
    unsafe { (v + 0.5).to_int_unchecked::<i32>() }
}

/// Writes `values` (times `row_gain + col_gain[i]` if a gain is given) at offset `at` of the
/// output, quantised unless the output is float.
fn store(pixels: &mut Pixels, at: usize, values: &[f64], gain: Option<(f64, &[f64])>, max: f64) {
    let range = at..at + values.len();
    match pixels {
        Pixels::F64(p) => write_row(&mut p[range], values, gain, |v| v),
        Pixels::U8(p) => {
            let dst = &mut p[range];
            let done = quantise_u8_by_eight(dst, values, gain, max);
            let gain = gain.map(|(row, col)| (row, &col[done..]));
            write_row(&mut dst[done..], &values[done..], gain, |v| {
                quantise(v, max) as u8
            });
        }
        Pixels::U16(p) => write_row(&mut p[range], values, gain, |v| quantise(v, max) as u16),
    }
}

/// [`write_row`] of 8-bit pixels, eight at a time in SSE2 (the same operations, so the same
/// bits; LLVM vectorises the plain loop only two at a time). Returns how many were written.
#[cfg(target_arch = "x86_64")]
fn quantise_u8_by_eight(
    dst: &mut [u8],
    values: &[f64],
    gain: Option<(f64, &[f64])>,
    max: f64,
) -> usize {
    use std::arch::x86_64::*;
    let n = dst.len() / 8 * 8;
    let (row_gain, col_gain) = gain.unwrap_or((1.0, &[]));
    assert!(values.len() >= n && (gain.is_none() || col_gain.len() >= n));
    // SAFETY: SSE2 is part of x86_64; every load reads i + j .. i + j + 2 <= n elements of
    // `values` and `col_gain` (checked above), every store 8 bytes at i + 8 <= n of `dst`.
    unsafe {
        let (zero, top, half) = (_mm_setzero_pd(), _mm_set1_pd(max), _mm_set1_pd(0.5));
        let row = _mm_set1_pd(row_gain);
        let two = |i: usize| {
            let mut v = _mm_loadu_pd(values.as_ptr().add(i));
            if gain.is_some() {
                v = _mm_mul_pd(v, _mm_add_pd(row, _mm_loadu_pd(col_gain.as_ptr().add(i))));
            }
            // max/min return their second operand on NaN, as `quantise`'s selects do.
            let v = _mm_min_pd(_mm_max_pd(v, zero), top);
            _mm_cvttpd_epi32(_mm_add_pd(v, half))
        };
        for i in (0..n).step_by(8) {
            let lo = _mm_unpacklo_epi64(two(i), two(i + 2));
            let hi = _mm_unpacklo_epi64(two(i + 4), two(i + 6));
            let bytes = _mm_packus_epi16(_mm_packs_epi32(lo, hi), _mm_setzero_si128());
            _mm_storel_epi64(dst.as_mut_ptr().add(i).cast(), bytes);
        }
    }
    n
}

#[cfg(not(target_arch = "x86_64"))]
fn quantise_u8_by_eight(_: &mut [u8], _: &[f64], _: Option<(f64, &[f64])>, _: f64) -> usize {
    0
}

/// `dst[i] = convert(values[i])`, or `convert(values[i] * (row_gain + col_gain[i]))`.
#[inline]
fn write_row<T>(
    dst: &mut [T],
    values: &[f64],
    gain: Option<(f64, &[f64])>,
    convert: impl Fn(f64) -> T,
) {
    match gain {
        None => dst
            .iter_mut()
            .zip(values)
            .for_each(|(d, v)| *d = convert(*v)),
        Some((row_gain, col_gain)) => dst
            .iter_mut()
            .zip(values)
            .zip(col_gain)
            .for_each(|((d, v), g)| *d = convert(v * (row_gain + g))),
    }
}

/// Renders layers over a background: coverage, blur, then `finish`.
/// The coverages must have been computed within `coverage_window(width, height, blur_sigma)`.
pub fn render_layers(
    width: usize,
    height: usize,
    background: f64,
    layers: &[Layer<'_>],
    blur_sigma: f64,
    finish_with: &Finish,
) -> CoreResult<Rendered> {
    render_layers_with(
        width,
        height,
        background,
        layers,
        blur_sigma,
        finish_with,
        None,
    )
}

fn render_layers_with(
    width: usize,
    height: usize,
    background: f64,
    layers: &[Layer<'_>],
    blur_sigma: f64,
    finish_with: &Finish,
    effects: Option<&Effects>,
) -> CoreResult<Rendered> {
    check_size(width, height)?;
    check_blur(blur_sigma)?;
    ensure_finite("background", &[background])?;
    for l in layers {
        ensure_finite("layer value", &[l.value])?;
    }
    check_finish(finish_with)?;
    Ok(SCRATCH.with_borrow_mut(|scratch| {
        let face = effects.and_then(Effects::face_field);
        let comp = compose(
            width,
            height,
            background,
            layers,
            blur_sigma,
            face.as_ref(),
            scratch,
        );
        let rendered = finish(width, height, &comp, finish_with, effects);
        scratch.trim();
        rendered
    }))
}

fn check_finish(f: &Finish) -> CoreResult<()> {
    ensure_finite("gradient", &f.gradient)?;
    for (what, v) in [("noise_sigma", f.read_noise), ("shot_gain", f.shot_gain)] {
        ensure_finite(what, &[v])?;
        if v < 0.0 {
            return Err(CoreError::value(what, format!("must be >= 0, got {v}")));
        }
    }
    if let Output::Bits(b) = f.output {
        Output::from_bits(b)?;
    }
    Ok(())
}

/// A shape of a scene, in pixel coordinates.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// `(xc, yc, a, b, theta)`, see [`EllipseShape::normalised`].
    Ellipse([f64; 5]),
    /// A simple polygon, `(x, y)` vertices.
    Polygon(Vec<[f64; 2]>),
}

/// Renders shapes painted in order (later ones on top) over a uniform background. Pixels where
/// two boundaries meet are composited by coverage ("over"), exact everywhere else.
pub fn render_shapes(
    width: usize,
    height: usize,
    background: f64,
    shapes: &[(f64, Shape)],
    blur_sigma: f64,
    finish_with: &Finish,
) -> CoreResult<Rendered> {
    render_shapes_with(
        width,
        height,
        background,
        shapes,
        blur_sigma,
        finish_with,
        None,
    )
}

fn render_shapes_with(
    width: usize,
    height: usize,
    background: f64,
    shapes: &[(f64, Shape)],
    blur_sigma: f64,
    finish_with: &Finish,
    effects: Option<&Effects>,
) -> CoreResult<Rendered> {
    check_size(width, height)?;
    check_blur(blur_sigma)?;
    let window = coverage_window(width, height, blur_sigma);
    let coverages = shapes
        .iter()
        .map(|(_, shape)| match shape {
            Shape::Ellipse([xc, yc, a, b, theta]) => {
                let e = EllipseShape::normalised(*xc, *yc, *a, *b, *theta)?;
                Ok(ellipse_coverage(&e, &window))
            }
            Shape::Polygon(v) => {
                if v.len() < 3 || !v.iter().flatten().all(|x| x.is_finite()) {
                    return Err(CoreError::value(
                        "shapes",
                        "a polygon needs at least 3 finite vertices",
                    ));
                }
                polygon_coverage(v, &window)
            }
        })
        .collect::<CoreResult<Vec<_>>>()?;
    let layers: Vec<Layer<'_>> = coverages
        .iter()
        .zip(shapes)
        .map(|(coverage, (value, _))| Layer {
            coverage,
            value: *value,
        })
        .collect();
    render_layers_with(
        width,
        height,
        background,
        &layers,
        blur_sigma,
        finish_with,
        effects,
    )
}

/// Options of the single-shape test images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TestImage {
    pub inside: f64,
    pub outside: f64,
    pub blur_sigma: f64,
    pub noise_sigma: f64,
    pub gradient: [f64; 2],
    pub seed: u64,
    pub output: Output,
}

impl TestImage {
    fn finish(&self) -> Finish {
        Finish {
            gradient: self.gradient,
            read_noise: self.noise_sigma,
            shot_gain: 0.0,
            output: self.output,
            seed: self.seed,
        }
    }

    fn check(&self, width: usize, height: usize) -> CoreResult<()> {
        check_size(width, height)?;
        check_blur(self.blur_sigma)?;
        ensure_finite("inside", &[self.inside])?;
        ensure_finite("outside", &[self.outside])?;
        check_finish(&self.finish())
    }
}

/// Vertices of an ellipse whose rim is displaced by a smooth seeded random function of the
/// parameter angle: `p(phi) = centre + R(theta) ((a + d(phi)) cos phi, (b + d(phi)) sin phi)`,
/// `d = Σ_{k=3..8} (α_k cos k phi + β_k sin k phi)` with `α_k, β_k ~ N(0, 1/k^2)`, scaled to an
/// RMS of `amplitude` px. Harmonics 0-2 are left out: they would move, scale or reshape the
/// ellipse itself, so the ideal ellipse stays the best-fitting one.
pub fn irregular_rim(e: &EllipseShape, amplitude: f64, seed: u64) -> Vec<[f64; 2]> {
    let mut rng = Rng::new(seed ^ 0x5249_4D5F_5345_4544); // independent of the noise stream
    let coeffs: Vec<(f64, f64, f64)> = (3..=8)
        .map(|k| {
            let k = k as f64;
            (k, rng.normal() / k, rng.normal() / k)
        })
        .collect();
    let rms = (coeffs.iter().map(|(_, a, b)| a * a + b * b).sum::<f64>() / 2.0).sqrt();
    let scale = amplitude / rms;
    let n = (16.0 * (e.a + e.b)).ceil().clamp(4096.0, 262_144.0) as usize;
    let (st, ct) = e.theta.sin_cos();
    (0..n)
        .map(|i| {
            let phi = std::f64::consts::TAU * i as f64 / n as f64;
            let d: f64 = coeffs
                .iter()
                .map(|(k, a, b)| a * (k * phi).cos() + b * (k * phi).sin())
                .sum::<f64>()
                * scale;
            let (u, v) = ((e.a + d) * phi.cos(), (e.b + d) * phi.sin());
            [e.xc + ct * u - st * v, e.yc + st * u + ct * v]
        })
        .collect()
}

/// A single filled ellipse (optionally with an irregular rim) on a uniform background.
pub fn render_ellipse_image(
    width: usize,
    height: usize,
    ellipse: [f64; 5],
    rim_irregularity: f64,
    opts: &TestImage,
) -> CoreResult<Rendered> {
    opts.check(width, height)?;
    let [xc, yc, a, b, theta] = ellipse;
    let e = EllipseShape::normalised(xc, yc, a, b, theta)?;
    ensure_finite("rim_irregularity", &[rim_irregularity])?;
    if !(0.0..=0.2 * e.b).contains(&rim_irregularity) {
        return Err(CoreError::value(
            "rim_irregularity",
            format!(
                "expected 0..=0.2*b = {} px, got {rim_irregularity}",
                0.2 * e.b
            ),
        ));
    }
    let window = coverage_window(width, height, opts.blur_sigma);
    let coverage = if rim_irregularity > 0.0 {
        polygon_coverage(&irregular_rim(&e, rim_irregularity, opts.seed), &window)?
    } else {
        ellipse_coverage(&e, &window)
    };
    single_layer(width, height, &coverage, opts)
}

/// A single filled simple polygon (n x 2 vertices, x then y) on a uniform background.
pub fn render_polygon_image(
    width: usize,
    height: usize,
    vertices: &[[f64; 2]],
    opts: &TestImage,
) -> CoreResult<Rendered> {
    opts.check(width, height)?;
    if vertices.len() < 3 {
        return Err(CoreError::shape(
            "vertices",
            "at least 3 vertices",
            format!("{}", vertices.len()),
        ));
    }
    if !vertices.iter().flatten().all(|v| v.is_finite()) {
        return Err(CoreError::non_finite("vertices"));
    }
    let window = coverage_window(width, height, opts.blur_sigma);
    let coverage = polygon_coverage(vertices, &window)?;
    single_layer(width, height, &coverage, opts)
}

fn single_layer(
    width: usize,
    height: usize,
    coverage: &Coverage,
    opts: &TestImage,
) -> CoreResult<Rendered> {
    let layer = Layer {
        coverage,
        value: opts.inside,
    };
    render_layers(
        width,
        height,
        opts.outside,
        &[layer],
        opts.blur_sigma,
        &opts.finish(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn float_opts(blur: f64) -> TestImage {
        TestImage {
            inside: 200.0,
            outside: 50.0,
            blur_sigma: blur,
            noise_sigma: 0.0,
            gradient: [0.0, 0.0],
            seed: 0,
            output: Output::Float,
        }
    }

    fn values(r: &Rendered) -> &[f64] {
        match &r.pixels {
            Pixels::F64(v) => v,
            _ => panic!("float output expected"),
        }
    }

    /// Value of a pixel next to a blurred straight vertical edge at x = e (inside on the left):
    /// `∫_{x-1/2}^{x+1/2} (1 - Φ((u - e)/σ)) du`.
    fn edge_profile(x: f64, e: f64, sigma: f64) -> f64 {
        let ip = |z: f64| {
            z * 0.5 * libm::erfc(-z / std::f64::consts::SQRT_2)
                + (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
        };
        1.0 - sigma * (ip((x + 0.5 - e) / sigma) - ip((x - 0.5 - e) / sigma))
    }

    #[test]
    fn blurred_straight_edge_matches_the_analytic_profile() {
        for (sigma, tol) in [(1.0, 5e-4), (1.5, 1e-4), (3.0, 2e-5)] {
            for e in [20.0, 20.13, 20.5, 20.77] {
                let poly = [[-100.0, -100.0], [e, -100.0], [e, 140.0], [-100.0, 140.0]];
                let img = render_polygon_image(40, 40, &poly, &float_opts(sigma)).unwrap();
                let v = values(&img);
                let row = &v[20 * 40..21 * 40];
                for (x, got) in row.iter().enumerate() {
                    let want = 50.0 + 150.0 * edge_profile(x as f64, e, sigma);
                    assert!(
                        (got - want).abs() < tol * 150.0,
                        "sigma {sigma} e {e} x {x}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_covered_shape_leaves_no_trace_after_the_blur() {
        let finish = Finish {
            gradient: [0.0, 0.0],
            read_noise: 0.0,
            shot_gain: 0.0,
            output: Output::Float,
            seed: 0,
        };
        let square = Shape::Polygon(vec![[5.3, 5.6], [30.2, 5.6], [30.2, 28.9], [5.3, 28.9]]);
        let hidden = Shape::Ellipse([17.3, 16.8, 6.2, 4.1, 0.4]);
        let both = [(80.0, hidden), (200.0, square.clone())];
        let a = render_shapes(36, 34, 20.0, &both, 1.5, &finish).unwrap();
        let b = render_shapes(36, 34, 20.0, &[(200.0, square)], 1.5, &finish).unwrap();
        let (Pixels::F64(a), Pixels::F64(b)) = (&a.pixels, &b.pixels) else {
            panic!()
        };
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "{worst}");
    }

    #[test]
    fn quantised_outputs_are_clamped() {
        let mut opts = float_opts(1.0);
        opts.inside = 5000.0;
        opts.outside = -3.0;
        opts.output = Output::Bits(12);
        let img = render_ellipse_image(32, 32, [16.0, 16.0, 8.0, 5.0, 0.2], 0.0, &opts).unwrap();
        let Pixels::U16(p) = &img.pixels else {
            panic!()
        };
        assert_eq!(*p.iter().max().unwrap(), 4095);
        assert_eq!(*p.iter().min().unwrap(), 0);
    }

    #[test]
    fn eight_bit_rows_quantise_as_one_pixel_at_a_time() {
        let mut values = vec![
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1.0,
            -0.0,
            0.0,
            0.49999,
            0.5,
            1.5,
            2.5,
            254.5,
            255.4,
            255.5,
            300.0,
        ];
        let mut rng = noise::Rng::new(4);
        values.extend((0..50).map(|_| 300.0 * rng.uniform() - 20.0));
        let col_gain: Vec<f64> = (0..values.len()).map(|i| 0.01 * i as f64 - 0.2).collect();
        for gain in [None, Some((0.9, &col_gain[..]))] {
            let mut pixels = Pixels::U8(vec![0; values.len() + 3]);
            store(&mut pixels, 3, &values, gain, 255.0);
            let mut want = vec![0u8; values.len()];
            write_row(&mut want, &values, gain, |v| quantise(v, 255.0) as u8);
            let Pixels::U8(got) = pixels else { panic!() };
            assert_eq!(got[3..], want[..]);
            if gain.is_none() {
                let edges = [0, 255, 0, 0, 0, 0, 0, 1, 2, 3, 255, 255, 255, 255];
                assert_eq!(want[..14], edges[..]);
            }
        }
    }

    #[test]
    fn bad_arguments_name_themselves() {
        let opts = float_opts(1.0);
        let err = render_ellipse_image(0, 10, [1.0, 1.0, 1.0, 1.0, 0.0], 0.0, &opts).unwrap_err();
        assert!(err.to_string().starts_with("width"));
        let err = Output::from_bits(10).unwrap_err();
        assert!(err.to_string().starts_with("bits"));
        let mut o = opts;
        o.blur_sigma = -1.0;
        let err = render_ellipse_image(8, 8, [1.0, 1.0, 1.0, 1.0, 0.0], 0.0, &o).unwrap_err();
        assert!(err.to_string().starts_with("blur_sigma"));
    }
}
