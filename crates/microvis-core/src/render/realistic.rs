//! What a real microscope adds to the ideal picture: end-face texture and specular highlights,
//! vignetting, out-of-focus dust on the sensor and hot pixels.
//!
//! Geometry that has an edge (chamfer ring, dust on the part, the holder hiding the rim) is
//! painted as ordinary shapes, exactly; this module holds the smooth fields applied per pixel
//! and the sensor defects applied after quantisation. Order: the face's reflectance multiplies
//! the sharp picture, before the blur (the optics image the object's radiance, reflectance times
//! illumination: a mottled face meeting the rim blurs into the edge as a sloped step); after the
//! blur, the illumination gain (gradient and vignetting: smooth over the blur's width, so
//! before or after is the same; the sensor dust's shadows: on the sensor), then noise, rounding
//! and clamping (which saturates highlights), then hot pixels.

use std::ops::Range;

use super::noise::Rng;
use super::{Finish, Rendered, Shape, render_shapes_with};
use crate::error::{CoreError, CoreResult, ensure_finite};

/// Reflectance of the end face: `1 + marks + mottle + highlight`, multiplying the contrast above
/// the background inside (and near) the face ellipse.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceTexture {
    /// The face in pixels, `(xc, yc, a, b, theta)`.
    pub ellipse: [f64; 5],
    /// Amplitude of the concentric turning marks (relative reflectance).
    pub marks_amplitude: f64,
    /// Period of the turning marks along the major axis, px.
    pub marks_period_px: f64,
    /// RMS of the low-frequency reflectance variation (a few seeded plane waves).
    pub mottle_amplitude: f64,
    /// Specular highlight `(u, v, sigma, peak)`: centre and width in face-normalised units
    /// (the rim is at radius 1), peak relative reflectance (> 1 + the face's headroom saturates).
    pub highlight: [f64; 4],
    pub seed: u64,
}

/// The smooth fields and sensor defects of one rendering.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Effects {
    pub face: Option<FaceTexture>,
    /// Relative illumination loss at the image corners: the gain falls by
    /// `vignetting * r^2 / r_corner^2` from the image centre.
    pub vignetting: f64,
    /// Out-of-focus dust shadows on the sensor `(x, y, sigma px, attenuation 0..1)`.
    pub sensor_dust: Vec<[f64; 4]>,
    /// Fraction of pixels stuck at `hot_level` (positions fixed by `sensor_seed`).
    pub hot_pixel_fraction: f64,
    pub hot_level: f64,
    pub sensor_seed: u64,
}

/// Face-normalised plane waves of the mottle: (ku, kv, phase, amplitude).
fn mottle_waves(tex: &FaceTexture) -> Vec<[f64; 4]> {
    let mut rng = Rng::new(tex.seed ^ 0x4D4F_5454_4C45);
    let n = MOTTLE_WAVES;
    // RMS of a sum of n unit-amplitude sines is sqrt(n/2).
    let amp = tex.mottle_amplitude / (n as f64 / 2.0).sqrt();
    (0..n)
        .map(|_| {
            let dir = 2.0 * std::f64::consts::PI * rng.uniform();
            let k = std::f64::consts::PI * (1.5 + 2.5 * rng.uniform()); // 1.5-4 cycles per diameter
            let phase = 2.0 * std::f64::consts::PI * rng.uniform();
            [k * dir.cos(), k * dir.sin(), phase, amp]
        })
        .collect()
}

/// Per-row application of the face reflectance, prepared once per image.
pub(super) struct FaceField {
    tex: FaceTexture,
    waves: Vec<[f64; 4]>,
    marks: Vec<f64>,
    rows: (i64, i64),
    cols: (i64, i64),
    sin_cos: (f64, f64),
    /// The reach in face coordinates (the rim at 1).
    margin: f64,
}

/// Entries of the tabulated period of the turning marks.
const MARKS_TABLE: usize = 256;
/// Plane waves of the mottle.
const MOTTLE_WAVES: usize = 4;

/// A dust shadow is drawn out to this many sigmas from its centre.
const DUST_REACH_SIGMAS: f64 = 3.0;

/// How far beyond the rim the reflectance reaches, px: over the rim's cut pixels (it multiplies
/// the sharp picture, where nothing of the face lies further out).
const FACE_MARGIN_PX: f64 = 2.0;

impl FaceField {
    fn new(tex: &FaceTexture) -> Self {
        let [xc, yc, a, b, th] = tex.ellipse;
        let (s, c) = th.sin_cos();
        // In face coordinates a pixel is at most 1/b (along the minor axis).
        let margin = 1.0 + FACE_MARGIN_PX / b.min(a);
        let hx = margin * (a * a * c * c + b * b * s * s).sqrt();
        let hy = margin * (a * a * s * s + b * b * c * c).sqrt();
        FaceField {
            tex: tex.clone(),
            waves: mottle_waves(tex),
            marks: (0..MARKS_TABLE)
                .map(|k| (2.0 * std::f64::consts::PI * (k as f64 + 0.5) / MARKS_TABLE as f64).sin())
                .collect(),
            rows: ((yc - hy).floor() as i64, (yc + hy).ceil() as i64 + 1),
            cols: ((xc - hx).floor() as i64, (xc + hx).ceil() as i64 + 1),
            sin_cos: (s, c),
            margin,
        }
    }

    /// `out[i] = reflectance(col0 + i, y)` near the face (`col0` and `y` may lie outside the
    /// image: the blur's margin); returns the range of `out` written (the rest is untouched).
    pub(super) fn reflectance_row(&self, y: i64, col0: i64, out: &mut [f64]) -> Range<usize> {
        if y < self.rows.0 || y >= self.rows.1 {
            return 0..0;
        }
        let x0 = (self.cols.0 - col0).clamp(0, out.len() as i64) as usize;
        let x1 = (self.cols.1 - col0).clamp(0, out.len() as i64) as usize;
        if x0 >= x1 {
            return 0..0;
        }
        let [xc, yc, a, b, _] = self.tex.ellipse;
        let (s, c) = self.sin_cos;
        let [hu, hv, hs, hpeak] = self.tex.highlight;
        // Marks: one period tabulated (rho -> phase -> table index), no sine per pixel.
        let marks_per_rho = a / self.tex.marks_period_px * MARKS_TABLE as f64;
        let (dx0, dy) = ((col0 + x0 as i64) as f64 - xc, y as f64 - yc);
        let (du, dw) = (c / a, -s / b); // face coordinates per pixel along the row
        let (mut u, mut w) = ((c * dx0 + s * dy) / a, (-s * dx0 + c * dy) / b);
        // The mottle's plane waves: (sin, cos) of each phase, rotated by its step per pixel.
        let mut waves: [(f64, f64, f64, f64, f64); MOTTLE_WAVES] =
            [(0.0, 1.0, 0.0, 1.0, 0.0); MOTTLE_WAVES];
        for (state, [ku, kv, ph, amp]) in waves.iter_mut().zip(&self.waves) {
            let (sn, cs) = (ku * u + kv * w + ph).sin_cos();
            let (ss, cc) = (ku * du + kv * dw).sin_cos();
            *state = (sn, cs, ss, cc, *amp);
        }
        let highlight_reach2 = 16.0 * hs * hs;
        for r in &mut out[x0..x1] {
            let rho2 = u * u + w * w;
            if rho2 <= self.margin * self.margin {
                let mut refl = 1.0;
                if self.tex.marks_amplitude != 0.0 {
                    let k = (rho2.sqrt() * marks_per_rho) as usize % MARKS_TABLE;
                    refl += self.tex.marks_amplitude * self.marks[k];
                }
                for (sn, .., amp) in &waves {
                    refl += amp * sn;
                }
                if hpeak != 0.0 {
                    let d2 = (u - hu) * (u - hu) + (w - hv) * (w - hv);
                    if d2 < highlight_reach2 {
                        refl += hpeak * (-0.5 * d2 / (hs * hs)).exp();
                    }
                }
                *r = refl;
            }
            u += du;
            w += dw;
            for (sn, cs, ss, cc, _) in &mut waves {
                (*sn, *cs) = (*sn * *cc + *cs * *ss, *cs * *cc - *sn * *ss);
            }
        }
        x0..x1
    }
}

impl Effects {
    fn check(&self) -> CoreResult<()> {
        ensure_finite("vignetting", &[self.vignetting])?;
        if !(0.0..1.0).contains(&self.vignetting) {
            return Err(CoreError::value(
                "vignetting",
                format!("expected 0 <= v < 1, got {}", self.vignetting),
            ));
        }
        for d in &self.sensor_dust {
            ensure_finite("sensor_dust", d)?;
            if d[2] <= 0.0 || !(0.0..=1.0).contains(&d[3]) {
                return Err(CoreError::value(
                    "sensor_dust",
                    "each entry is (x, y, sigma > 0, attenuation 0..1)",
                ));
            }
        }
        ensure_finite(
            "hot_pixel_fraction",
            &[self.hot_pixel_fraction, self.hot_level],
        )?;
        if !(0.0..=0.01).contains(&self.hot_pixel_fraction) {
            return Err(CoreError::value(
                "hot_pixel_fraction",
                format!("expected 0..=0.01, got {}", self.hot_pixel_fraction),
            ));
        }
        if let Some(t) = &self.face {
            ensure_finite("face", &t.ellipse)?;
            ensure_finite("face texture", &t.highlight)?;
            ensure_finite(
                "face texture",
                &[t.marks_amplitude, t.marks_period_px, t.mottle_amplitude],
            )?;
            if t.ellipse[2] <= 0.0 || t.ellipse[3] <= 0.0 {
                return Err(CoreError::value("face", "semi-axes must be > 0"));
            }
            if t.marks_period_px <= 0.0 || t.highlight[2] <= 0.0 {
                return Err(CoreError::value(
                    "face texture",
                    "the marks' period and the highlight's sigma must be > 0",
                ));
            }
        }
        Ok(())
    }

    /// Whether the illumination gain varies over the field (so no pixel is a plain background).
    pub(super) fn shades_field(&self) -> bool {
        self.vignetting != 0.0 || !self.sensor_dust.is_empty()
    }

    pub(super) fn face_field(&self) -> Option<FaceField> {
        self.face.as_ref().map(FaceField::new)
    }

    /// Row and column terms of the vignetting (`gain = 1 + row[y] + col[x]` with the gradient).
    pub(super) fn vignetting_terms(&self, width: usize, height: usize) -> (Vec<f64>, Vec<f64>) {
        let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
        let k = self.vignetting / (cx * cx + cy * cy);
        let col = (0..width).map(|x| -k * (x as f64 - cx).powi(2)).collect();
        let row = (0..height).map(|y| -k * (y as f64 - cy).powi(2)).collect();
        (row, col)
    }

    /// Whether a dust shadow reaches row `y` (see `shade_dust_row`).
    pub(super) fn dust_reaches_row(&self, y: usize) -> bool {
        let y = y as f64;
        self.sensor_dust
            .iter()
            .any(|&[_, dy, sigma, _]| (y - dy).abs() <= DUST_REACH_SIGMAS * sigma)
    }

    /// Multiplies row `y` by the dust shadows that reach it.
    pub(super) fn shade_dust_row(&self, y: usize, line: &mut [f64]) {
        let y = y as f64;
        for &[dx, dy, sigma, att] in &self.sensor_dust {
            let reach = DUST_REACH_SIGMAS * sigma;
            if (y - dy).abs() > reach {
                continue;
            }
            let x0 = (dx - reach).floor().max(0.0) as usize;
            let x1 = ((dx + reach).ceil() + 1.0).clamp(0.0, line.len() as f64) as usize;
            let ey = (y - dy) * (y - dy);
            for (x, v) in line.iter_mut().enumerate().take(x1).skip(x0) {
                let d2 = (x as f64 - dx).powi(2) + ey;
                *v *= 1.0 - att * (-0.5 * d2 / (sigma * sigma)).exp();
            }
        }
    }

    /// Distinct pixel indices of the hot pixels of a `width x height` sensor (fixed by `sensor_seed`).
    pub(super) fn hot_pixels(&self, width: usize, height: usize) -> Vec<usize> {
        let n = width * height;
        let count = (self.hot_pixel_fraction * n as f64).round() as usize;
        let mut rng = Rng::new(self.sensor_seed ^ 0x484F_5450_4958);
        let mut at: Vec<usize> = Vec::with_capacity(count);
        while at.len() < count {
            at.push(((rng.uniform() * n as f64) as usize).min(n - 1));
            if at.len() == count {
                at.sort_unstable();
                at.dedup();
            }
        }
        at
    }
}

/// [`super::render_shapes`] with the `effects` of a real microscope.
pub fn render_realistic(
    width: usize,
    height: usize,
    background: f64,
    shapes: &[(f64, Shape)],
    blur_sigma: f64,
    finish_with: &Finish,
    effects: &Effects,
) -> CoreResult<Rendered> {
    effects.check()?;
    render_shapes_with(
        width,
        height,
        background,
        shapes,
        blur_sigma,
        finish_with,
        Some(effects),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Output, Pixels};

    fn finish() -> Finish {
        Finish {
            gradient: [0.0, 0.0],
            read_noise: 0.0,
            shot_gain: 0.0,
            output: Output::Float,
            seed: 1,
        }
    }

    fn face() -> FaceTexture {
        FaceTexture {
            ellipse: [30.0, 30.0, 12.0, 10.0, 0.3],
            marks_amplitude: 0.0,
            marks_period_px: 3.0,
            mottle_amplitude: 0.0,
            highlight: [0.0, 0.0, 0.3, 0.0],
            seed: 3,
        }
    }

    fn render(effects: &Effects, output: Output) -> Vec<f64> {
        let shapes = [(200.0, Shape::Ellipse(face().ellipse))];
        let f = Finish { output, ..finish() };
        match render_realistic(60, 60, 40.0, &shapes, 1.0, &f, effects)
            .unwrap()
            .pixels
        {
            Pixels::F64(p) => p,
            Pixels::U8(p) => p.into_iter().map(f64::from).collect(),
            Pixels::U16(p) => p.into_iter().map(f64::from).collect(),
        }
    }

    #[test]
    fn no_effects_is_the_plain_rendering() {
        let plain = render(&Effects::default(), Output::Float);
        let shapes = [(200.0, Shape::Ellipse(face().ellipse))];
        let Pixels::F64(p) = super::super::render_shapes(60, 60, 40.0, &shapes, 1.0, &finish())
            .unwrap()
            .pixels
        else {
            unreachable!()
        };
        assert_eq!(plain, p);
    }

    #[test]
    fn a_highlight_brightens_the_face_and_saturates() {
        let mut tex = face();
        tex.highlight = [0.0, 0.0, 0.3, 1.0];
        let effects = Effects {
            face: Some(tex),
            ..Effects::default()
        };
        let lit = render(&effects, Output::Bits(8));
        assert_eq!(lit[30 * 60 + 30], 255.0); // 40 + 160 * 2 clips
        assert_eq!(lit[5 * 60 + 5], 40.0); // background untouched
    }

    #[test]
    fn vignetting_darkens_the_corners_only() {
        let effects = Effects {
            vignetting: 0.4,
            ..Effects::default()
        };
        let img = render(&effects, Output::Float);
        assert!((img[0] - 40.0 * (1.0 - 0.4)).abs() < 1e-9, "{}", img[0]);
        assert!((img[30 * 60 + 30] - 200.0).abs() < 1e-9);
    }

    #[test]
    fn dust_shadows_and_hot_pixels() {
        let effects = Effects {
            sensor_dust: vec![[10.0, 10.0, 2.0, 0.5]],
            hot_pixel_fraction: 0.005,
            hot_level: 255.0,
            sensor_seed: 9,
            ..Effects::default()
        };
        let img = render(&effects, Output::Bits(8));
        assert_eq!(img[10 * 60 + 10], 20.0);
        assert_eq!(img.iter().filter(|&&v| v == 255.0).count(), 18);
        assert_eq!(effects.hot_pixels(60, 60), effects.hot_pixels(60, 60));
        let bad = Effects {
            vignetting: 1.5,
            ..Effects::default()
        };
        assert!(render_realistic(8, 8, 0.0, &[], 0.0, &finish(), &bad).is_err());
    }
}
