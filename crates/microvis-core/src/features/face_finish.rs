//! Whether an end face's reflectance is uniform near its rim, which sets how far the narrow
//! probes may reach into it ([`crate::features::ellipse_track::narrow_kernel`]).
//!
//! A probe's derivative filter trades noise against what it reads beside the edge. On a uniform
//! face the best width is about `sqrt(5) sigma_e`: in white noise the variance of a derivative
//! peak's location goes as `(sigma_e^2 + sigma_s^2)^3 / sigma_s^5` for a kernel `sigma_s`, 3x
//! the Cramer-Rao bound at the matched `sigma_s = sigma_e` and 1.45x at the best width. A wider
//! peak needs its plateau slopes read further out. On a mottled face (reflectance varying over
//! tens of px, as a machined face's does) the slope read that far out is no longer the slope at
//! the rim, and the peak takes the difference as a shift. On the degraded generator's 24-image
//! rows the wide reach brings clean 0.0044 -> 0.0033 px, vignetting 0.0052 -> 0.0044 and
//! highlight 0.0054 -> 0.0042, but texture 0.0070 -> 0.0120 (its turning marks alone gain: the
//! mottle costs).
//!
//! The finish is read from the face's contrast just inside the rim over the background's level
//! just outside, site by site around it: an illumination gain (a gradient, vignetting)
//! multiplies both and cancels; a reflectance variation of the face does not. Smoothed along the
//! rim, the contrast's robust spread is 0.5-1.8 % of its level on the generator's untextured
//! faces (clean, vignetting, highlight, dust, occlusion, defocus) and 4.6-20 % on its textured
//! ones (`texture`, `all`; 60 images each); [`MAX_UNIFORM_SPREAD`] lies between.

use crate::features::ellipse::{AngleWalk, Ellipse};
use crate::features::median;
use crate::image::{ImageView, Pixel};

/// An end face's reflectance near its rim (module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaceFinish {
    /// Uniform up to the illumination: the probes reach further, for less noise.
    Uniform,
    /// Varying (or not measurable): the probes read only close to the edge.
    Mottled,
}

/// Largest robust spread of the face's relative contrast around the rim of a uniform face.
pub const MAX_UNIFORM_SPREAD: f64 = 0.03;
/// Distances from the rim, px, at which the face and the background are read: beyond the
/// blurred edge (sigma_e <= ~3 px) and a chamfer.
const READ_DEPTHS: [f64; 3] = [8.0, 10.0, 12.0];
/// Sites averaged along the rim (1 px apart) before the spread: the noise of 6 samples a site
/// would otherwise dominate it; a mottle's wavelengths are tens of px.
const SMOOTHING_SITES: usize = 21;
/// Smallest semi-axis of a face whose finish is read: the deepest reading stays in its outer
/// half.
const MIN_SEMI_AXIS: f64 = 2.0 * READ_DEPTHS[2];
/// Fraction of the rim's sites that must be readable for a measured finish.
const MIN_READABLE_FRACTION: f64 = 0.5;

/// The finish of the face inside `rim` (see the module documentation). `Mottled` when the face is
/// too small for the readings, less than half of the ring around the rim lies in the image, or
/// the background is too dark to compare with.
pub fn face_finish<T: Pixel>(img: &ImageView<'_, T>, rim: &Ellipse) -> FaceFinish {
    if rim.a.min(rim.b) < MIN_SEMI_AXIS {
        return FaceFinish::Mottled;
    }
    let sites = rim.perimeter().ceil() as usize;
    let axes = rim.theta.sin_cos();
    let mut walk = AngleWalk::new(0.0);
    let mut contrast = Vec::with_capacity(sites);
    let mut background = Vec::with_capacity(sites);
    for k in 0..sites {
        let t = std::f64::consts::TAU * k as f64 / sites as f64;
        let (p, n, _) = rim.point_normal_speed(walk.to(t), axes);
        let read = |depth: f64| bilinear(img, p[0] + depth * n[0], p[1] + depth * n[1]);
        let (mut inside, mut outside) = (0.0, 0.0);
        let mut readable = true;
        for d in READ_DEPTHS {
            match (read(-d), read(d)) {
                (Some(i), Some(o)) => {
                    inside += i;
                    outside += o;
                }
                _ => readable = false,
            }
        }
        // a site whose background reads black (a dust shadow) has no relative contrast
        if readable && outside > 0.0 {
            contrast.push(inside - outside);
            background.push(outside);
        }
    }
    if (contrast.len() as f64) < MIN_READABLE_FRACTION * sites as f64
        || contrast.len() < SMOOTHING_SITES
    {
        return FaceFinish::Mottled;
    }
    // The face's contrast relative to the background's level, smoothed along the rim (before
    // the medians below reorder the sites).
    let relative: Vec<f64> = contrast
        .iter()
        .zip(&background)
        .map(|(c, b)| c / b)
        .collect();
    if median(&mut background) <= 0.05 * median(&mut contrast).abs() {
        return FaceFinish::Mottled;
    }
    let mut smoothed: Vec<f64> = relative
        .windows(SMOOTHING_SITES)
        .map(|w| w.iter().sum::<f64>() / SMOOTHING_SITES as f64)
        .collect();
    let centre = median(&mut smoothed);
    smoothed.iter_mut().for_each(|v| *v = (*v - centre).abs());
    let spread = 1.4826 * median(&mut smoothed) / centre.abs();
    if spread <= MAX_UNIFORM_SPREAD {
        FaceFinish::Uniform
    } else {
        FaceFinish::Mottled
    }
}

/// The bilinear interpolation of `img` at `(x, y)`, None outside it.
fn bilinear<T: Pixel>(img: &ImageView<'_, T>, x: f64, y: f64) -> Option<f64> {
    if !(x >= 0.0 && y >= 0.0 && x < (img.width() - 1) as f64 && y < (img.height() - 1) as f64) {
        return None;
    }
    let (c, r) = (x as usize, y as usize);
    let (fx, fy) = ((x - c as f64) as f32, (y - r as f64) as f32);
    Some(f64::from(img.interpolate(c, r, fx, fy)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A face `(xc, yc, a, b, theta)` of contrast 150 over a background of 40, times the
    /// illumination `gain(x, y)`, its reflectance `1 + mottle(x, y)` (4x4 supersampled, no blur).
    fn render(
        w: usize,
        h: usize,
        e: &Ellipse,
        gain: impl Fn(f64, f64) -> f64,
        mottle: impl Fn(f64, f64) -> f64,
    ) -> Vec<u16> {
        let (s, c) = e.theta.sin_cos();
        let mut img = vec![0u16; w * h];
        for r in 0..h {
            for col in 0..w {
                let mut inside = 0.0;
                for i in 0..4 {
                    for j in 0..4 {
                        let x = col as f64 - 0.375 + 0.25 * j as f64 - e.xc;
                        let y = r as f64 - 0.375 + 0.25 * i as f64 - e.yc;
                        let (u, v) = (c * x + s * y, -s * x + c * y);
                        if (u / e.a).powi(2) + (v / e.b).powi(2) <= 1.0 {
                            inside += 1.0 / 16.0;
                        }
                    }
                }
                let (x, y) = (col as f64, r as f64);
                let face = 150.0 * (1.0 + mottle(x, y)) * inside;
                img[r * w + col] = (gain(x, y) * (40.0 + face)).round() as u16;
            }
        }
        img
    }

    #[test]
    fn an_illumination_gain_leaves_a_face_uniform_and_a_mottle_does_not() {
        let rim = Ellipse::new(150.3, 120.8, 110.0, 85.0, 0.5).unwrap();
        let (w, h) = (300, 245);
        let flat = |_: f64, _: f64| 1.0;
        let vignetted = |x: f64, y: f64| 1.0 - 0.3 * ((x - 60.0).powi(2) + y * y) / 300f64.powi(2);
        let none = |_: f64, _: f64| 0.0;
        // 6 % of reflectance in a wave of 74 px, as the generator's mottle (8 % RMS, 50-130 px)
        let mottled = |x: f64, y: f64| 0.06 * (0.08 * x + 0.03 * y).sin();
        for (gain, mottle, expected) in [
            (
                &flat as &dyn Fn(f64, f64) -> f64,
                &none as &dyn Fn(f64, f64) -> f64,
                FaceFinish::Uniform,
            ),
            (&vignetted, &none, FaceFinish::Uniform),
            (&flat, &mottled, FaceFinish::Mottled),
            (&vignetted, &mottled, FaceFinish::Mottled),
        ] {
            let data = render(w, h, &rim, gain, mottle);
            let img = ImageView::contiguous(&data, w, h).unwrap();
            assert_eq!(face_finish(&img, &rim), expected);
        }
    }

    #[test]
    fn a_small_face_counts_as_mottled() {
        let (w, h) = (120, 100);
        for (semi_axis, expected) in [(24.5, FaceFinish::Uniform), (23.5, FaceFinish::Mottled)] {
            let rim = Ellipse::new(60.3, 50.8, 30.0, semi_axis, 0.5).unwrap();
            let data = render(w, h, &rim, |_, _| 1.0, |_, _| 0.0);
            let img = ImageView::contiguous(&data, w, h).unwrap();
            assert_eq!(face_finish(&img, &rim), expected);
        }
    }

    #[test]
    fn a_face_on_a_black_background_or_half_outside_the_image_counts_as_mottled() {
        let rim = Ellipse::new(150.3, 120.8, 110.0, 85.0, 0.5).unwrap();
        let (w, h) = (300, 245);
        let mut black = render(w, h, &rim, |_, _| 1.0, |_, _| 0.0);
        black.iter_mut().for_each(|v| *v = v.saturating_sub(40));
        let img = ImageView::contiguous(&black, w, h).unwrap();
        assert_eq!(face_finish(&img, &rim), FaceFinish::Mottled);
        // a uniform face cut by the image's left edge: 33 % of the ring outside, then 64 %
        for (xc, expected) in [(60.0, FaceFinish::Uniform), (-40.0, FaceFinish::Mottled)] {
            let cut = Ellipse::new(xc, 120.8, 110.0, 85.0, 0.5).unwrap();
            let data = render(w, h, &cut, |_, _| 1.0, |_, _| 0.0);
            let img = ImageView::contiguous(&data, w, h).unwrap();
            assert_eq!(face_finish(&img, &cut), expected, "centre at x = {xc}");
        }
    }
}
