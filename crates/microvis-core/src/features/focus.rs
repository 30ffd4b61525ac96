//! Focus measures for finding the clear imaging plane (PBVC calibration): scalar sharpness scores
//! that peak when the image is in focus. All are means over the image (or ROI), so scores of
//! ROIs of different sizes compare.

use crate::error::{CoreError, CoreResult};

/// Largest blur sigma (px, measured on a feature's edge profiles) of a view the servo trusts:
/// the blur at the edge of the microscopes' depth of field (the scene's defocus model, 1 px in
/// focus). Beyond it the edge shifts that uneven reflectance and dust cause grow as the blur
/// squared (0.1-0.2 px centre errors at 2-3 px on textured faces), beyond the reported std.
pub const MAX_TRUSTED_BLUR_PX: f64 = 2.5;

/// Whether a feature whose edges are blurred by `blur_px` is too defocused to trust (false when
/// the blur is unknown, NaN).
pub fn too_defocused(blur_px: f64) -> bool {
    blur_px > MAX_TRUSTED_BLUR_PX
}
use crate::image::{ImageView, Pixel};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FocusMethod {
    /// Mean squared 3x3 Sobel gradient magnitude.
    Tenengrad,
    /// Variance of the 4-neighbour Laplacian.
    LaplacianVariance,
    /// Mean squared difference of pixels two apart, horizontally and vertically (Brenner).
    Brenner,
    /// Grey-level variance divided by the mean (insensitive to the illumination level).
    NormalizedVariance,
}

impl FocusMethod {
    pub const NAMES: [&'static str; 4] = [
        "tenengrad",
        "laplacian_variance",
        "brenner",
        "normalized_variance",
    ];

    pub fn parse(name: &str) -> CoreResult<Self> {
        match name {
            "tenengrad" => Ok(Self::Tenengrad),
            "laplacian_variance" => Ok(Self::LaplacianVariance),
            "brenner" => Ok(Self::Brenner),
            "normalized_variance" => Ok(Self::NormalizedVariance),
            _ => Err(CoreError::value(
                "method",
                format!(
                    "unknown focus measure {name:?}, expected one of {:?}",
                    Self::NAMES
                ),
            )),
        }
    }
}

/// The focus score of `image` (>= 0; 0 for a constant image).
pub fn focus_measure<T: Pixel>(image: &ImageView<'_, T>, method: FocusMethod) -> CoreResult<f64> {
    let (w, h) = (image.width(), image.height());
    if w < 3 || h < 3 {
        return Err(CoreError::shape(
            "image",
            "at least 3x3 pixels",
            format!("{h}x{w}"),
        ));
    }
    Ok(match method {
        FocusMethod::Tenengrad => tenengrad(image),
        FocusMethod::LaplacianVariance => laplacian_variance(image),
        FocusMethod::Brenner => brenner(image),
        FocusMethod::NormalizedVariance => normalized_variance(image),
    })
}

fn row_f32<T: Pixel>(image: &ImageView<'_, T>, r: usize, out: &mut [f32]) {
    for (o, &p) in out.iter_mut().zip(image.row(r)) {
        *o = p.to_f32();
    }
}

/// Runs `f(above, here, below)` on every interior row triple, rows converted to f32 once each.
fn for_row_triples<T: Pixel>(image: &ImageView<'_, T>, mut f: impl FnMut(&[f32], &[f32], &[f32])) {
    let w = image.width();
    let mut rows = [vec![0f32; w], vec![0f32; w], vec![0f32; w]];
    row_f32(image, 0, &mut rows[0]);
    row_f32(image, 1, &mut rows[1]);
    for r in 1..image.height() - 1 {
        row_f32(image, r + 1, &mut rows[(r + 1) % 3]);
        f(&rows[(r - 1) % 3], &rows[r % 3], &rows[(r + 1) % 3]);
    }
}

fn interior_count<T: Pixel>(image: &ImageView<'_, T>) -> f64 {
    ((image.width() - 2) * (image.height() - 2)) as f64
}

fn tenengrad<T: Pixel>(image: &ImageView<'_, T>) -> f64 {
    let mut total = 0f64;
    for_row_triples(image, |a, b, c| {
        let mut row = 0f32;
        for x in 1..b.len() - 1 {
            let gx = (a[x + 1] - a[x - 1]) + 2.0 * (b[x + 1] - b[x - 1]) + (c[x + 1] - c[x - 1]);
            let gy = (c[x - 1] - a[x - 1]) + 2.0 * (c[x] - a[x]) + (c[x + 1] - a[x + 1]);
            row += gx * gx + gy * gy;
        }
        total += f64::from(row);
    });
    total / interior_count(image)
}

fn laplacian_variance<T: Pixel>(image: &ImageView<'_, T>) -> f64 {
    let (mut sum, mut sum2) = (0f64, 0f64);
    for_row_triples(image, |a, b, c| {
        let (mut s, mut s2) = (0f32, 0f32);
        for x in 1..b.len() - 1 {
            let lap = a[x] + c[x] + b[x - 1] + b[x + 1] - 4.0 * b[x];
            s += lap;
            s2 += lap * lap;
        }
        sum += f64::from(s);
        sum2 += f64::from(s2);
    });
    let n = interior_count(image);
    (sum2 / n - (sum / n).powi(2)).max(0.0)
}

fn brenner<T: Pixel>(image: &ImageView<'_, T>) -> f64 {
    let (w, h) = (image.width(), image.height());
    let mut total = 0f64;
    let mut count = 0usize;
    for r in 0..h {
        let row = image.row(r);
        let mut acc = 0f32;
        for x in 0..w - 2 {
            let d = row[x + 2].to_f32() - row[x].to_f32();
            acc += d * d;
        }
        if r + 2 < h {
            let below = image.row(r + 2);
            for (p, q) in row.iter().zip(below) {
                let d = q.to_f32() - p.to_f32();
                acc += d * d;
            }
            count += w;
        }
        count += w - 2;
        total += f64::from(acc);
    }
    total / count as f64
}

fn normalized_variance<T: Pixel>(image: &ImageView<'_, T>) -> f64 {
    let (mut sum, mut sum2) = (0f64, 0f64);
    for r in 0..image.height() {
        let (mut s, mut s2) = (0f32, 0f32);
        for p in image.row(r) {
            let v = p.to_f32();
            s += v;
            s2 += v * v;
        }
        sum += f64::from(s);
        sum2 += f64::from(s2);
    }
    let n = (image.width() * image.height()) as f64;
    let mean = sum / n;
    if mean <= 0.0 {
        return 0.0;
    }
    (sum2 / n - mean * mean).max(0.0) / mean
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vertical step edge blurred by a box of `width` pixels.
    fn step_image(width: usize) -> Vec<u8> {
        let (w, h) = (40usize, 20usize);
        let mut img = vec![0u8; w * h];
        for r in 0..h {
            for c in 0..w {
                let t = ((c as f64 - 20.0) / width as f64 + 0.5).clamp(0.0, 1.0);
                img[r * w + c] = (50.0 + 150.0 * t).round() as u8;
            }
        }
        img
    }

    #[test]
    fn every_measure_prefers_the_sharper_edge() {
        for name in FocusMethod::NAMES {
            let method = FocusMethod::parse(name).unwrap();
            let scores: Vec<f64> = [1, 3, 8]
                .iter()
                .map(|&b| {
                    let data = step_image(b);
                    focus_measure(&ImageView::contiguous(&data, 40, 20).unwrap(), method).unwrap()
                })
                .collect();
            if method != FocusMethod::NormalizedVariance {
                assert!(
                    scores[0] > scores[1] && scores[1] > scores[2],
                    "{name}: {scores:?}"
                );
            } else {
                assert!(scores[0] >= scores[2], "{name}: {scores:?}");
            }
        }
    }

    #[test]
    fn constant_image_scores_zero_and_bad_input_is_refused() {
        let data = [7u8; 25];
        let img = ImageView::contiguous(&data, 5, 5).unwrap();
        assert_eq!(focus_measure(&img, FocusMethod::Tenengrad).unwrap(), 0.0);
        assert!(FocusMethod::parse("sharpness").is_err());
        let tiny = ImageView::contiguous(&data[..4], 2, 2).unwrap();
        assert!(focus_measure(&tiny, FocusMethod::Brenner).is_err());
    }
}
