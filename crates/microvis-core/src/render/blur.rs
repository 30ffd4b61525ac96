//! Gaussian optical blur of an area-integrated image, consistent with "blur, then integrate
//! over each pixel".
//!
//! The ideal pixel value is `∫∫ shape(x) K(p - x) dx` with `K = (gaussian * box)` per axis
//! (the box is the pixel's own area). Splitting the integral over source cells and expanding
//! `K(d - δ)` over the cell in Legendre polynomials, `K(d - δ) = Σ_i c_i(d) P_i(2 δ)`, gives
//! `value(p) = Σ_cells Σ_ij c_i(dx) c_j(dy) L_ij(cell)`. Full cells only have `L00 = 1`, so the
//! bulk is an ordinary separable convolution with the taps `c_0` (the Gaussian integrated
//! against the pixel-overlap "hat"); the cut cells add their higher moments through `c_1`,
//! `c_2`. Order 2 leaves a residual of ~5e-5 of the contrast at sigma = 1.5 px (order 0, i.e.
//! plain erf-difference taps on the coverage image, leaves ~1e-2, with a phase-dependent
//! edge-profile error a sub-pixel edge detector would see).

use super::coverage::CellMoments;

/// `c_i(d)` for `d = -radius..=radius`, `i = 0, 1, 2`.
#[derive(Clone, Debug)]
pub struct BlurKernel {
    pub radius: usize,
    pub taps: [Vec<f64>; 3],
}

fn norm_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z / std::f64::consts::SQRT_2)
}

fn norm_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// Antiderivatives of `z^m Φ(z)`, m = 0, 1, 2.
fn phi_moment_primitives(z: f64) -> [f64; 3] {
    let (cdf, pdf) = (norm_cdf(z), norm_pdf(z));
    [
        z * cdf + pdf,
        0.5 * ((z * z - 1.0) * cdf + z * pdf),
        (z * z * z * cdf + (z * z + 2.0) * pdf) / 3.0,
    ]
}

/// `∫_{-1/2}^{1/2} Φ((s - δ)/σ) δ^k dδ` for k = 0, 1, 2 (substitution z = (s - δ)/σ).
fn shifted_cdf_moments(s: f64, sigma: f64) -> [f64; 3] {
    let hi = phi_moment_primitives((s + 0.5) / sigma);
    let lo = phi_moment_primitives((s - 0.5) / sigma);
    let j = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    [
        sigma * j[0],
        sigma * (s * j[0] - sigma * j[1]),
        sigma * (s * s * j[0] - 2.0 * s * sigma * j[1] + sigma * sigma * j[2]),
    ]
}

impl BlurKernel {
    /// Support radius in pixels for a given sigma (the kernel tail beyond it is < 1e-6).
    pub fn radius_for(sigma: f64) -> usize {
        if sigma > 0.0 {
            (5.0 * sigma + 1.0).ceil() as usize
        } else {
            0
        }
    }

    /// None for sigma == 0 (no blur).
    pub fn new(sigma: f64) -> Option<Self> {
        if sigma.is_nan() || sigma <= 0.0 {
            return None;
        }
        let radius = Self::radius_for(sigma);
        let n = 2 * radius + 1;
        let mut taps = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        for k in 0..=radius {
            // K(t) = Φ((t + 1/2)/σ) - Φ((t - 1/2)/σ); d <= 0 avoids cancellation in the tail.
            let d = -(k as f64);
            let plus = shifted_cdf_moments(d + 0.5, sigma);
            let minus = shifted_cdf_moments(d - 0.5, sigma);
            let mono = [plus[0] - minus[0], plus[1] - minus[1], plus[2] - minus[2]];
            // Legendre on the cell: P0 = 1, P1(2δ) = 2δ, P2(2δ) = 6δ² - 1/2; weights 2i + 1.
            let c = [
                mono[0],
                3.0 * 2.0 * mono[1],
                5.0 * (6.0 * mono[2] - 0.5 * mono[0]),
            ];
            let (left, right) = (radius - k, radius + k);
            for i in 0..3 {
                taps[i][left] = c[i];
                // c_i(-d) = (-1)^i c_i(d): K is even, P_i has parity i.
                taps[i][right] = if i == 1 { -c[i] } else { c[i] };
            }
        }
        // Remove the truncated tail exactly: constants stay constant, centroids stay put.
        let sum0: f64 = taps[0].iter().sum();
        taps[0].iter_mut().for_each(|t| *t /= sum0);
        let first1: f64 = taps[1]
            .iter()
            .enumerate()
            .map(|(i, t)| (i as f64 - radius as f64) * t)
            .sum();
        taps[1].iter_mut().for_each(|t| *t *= 0.5 / first1);
        let sum2: f64 = taps[2].iter().sum();
        let [t0, _, t2] = &mut taps;
        t2.iter_mut()
            .zip(t0.iter())
            .for_each(|(t, c)| *t -= sum2 * c);
        Some(BlurKernel { radius, taps })
    }

    /// Separable convolution with `c_0` of the `in_w x in_h` buffer (row-major) into the
    /// `(in_w - 2R) x (in_h - 2R)` interior. The input is piecewise constant (shapes filled with
    /// one value, cut cells only along their boundaries): an output whose whole support holds one
    /// value `v` is `Σ_k c_0[k] v`, summed in the same order as the direct sum (so bit for bit
    /// equal to it) and computed once per run of such outputs. Only the outputs within the
    /// support of a change of value pay for the taps.
    pub fn convolve_valid(&self, input: &[f64], in_w: usize, in_h: usize) -> Vec<f64> {
        let r = self.radius;
        let taps = &self.taps[0];
        let n = taps.len();
        let out_w = in_w - 2 * r;
        let out_h = in_h - 2 * r;
        let mut uniform = UniformSum::new(taps);
        // Horizontal pass over every input row: outputs [a, b - 2R) of a run [a, b) are uniform.
        let mut tmp = vec![0.0; out_w * in_h];
        for y in 0..in_h {
            let src = &input[y * in_w..(y + 1) * in_w];
            let dst = &mut tmp[y * out_w..(y + 1) * out_w];
            let mut done = 0;
            let mut a = 0;
            while a < in_w {
                let v = src[a];
                let b = a + src[a..].iter().take_while(|&&s| s == v).count();
                if b - a >= n {
                    convolve_row(taps, src, dst, done..a);
                    dst[a..b - 2 * r].fill(uniform.of(v));
                    done = b - 2 * r;
                }
                a = b;
            }
            convolve_row(taps, src, dst, done..out_w);
        }
        // Vertical pass, row by row so that the inner loops run along contiguous memory; `equal`
        // counts the rows, up to the current one, over which each column has kept its value.
        let mut out = vec![0.0; out_w * out_h];
        let mut equal = vec![0usize; out_w];
        for last in 0..in_h {
            let row = &tmp[last * out_w..(last + 1) * out_w];
            if last == 0 {
                equal.fill(1);
            } else {
                let above = &tmp[(last - 1) * out_w..last * out_w];
                for ((e, v), u) in equal.iter_mut().zip(row).zip(above) {
                    *e = if v == u { *e + 1 } else { 1 };
                }
            }
            let Some(y) = (last + 1).checked_sub(n) else {
                continue;
            };
            let dst = &mut out[y * out_w..(y + 1) * out_w];
            let mut x0 = 0;
            while x0 < out_w {
                let flat = equal[x0] >= n;
                let x1 = x0
                    + equal[x0..]
                        .iter()
                        .take_while(|&&e| (e >= n) == flat)
                        .count();
                if flat {
                    for (d, &v) in dst[x0..x1].iter_mut().zip(&row[x0..x1]) {
                        *d = uniform.of(v);
                    }
                } else {
                    let seg = &mut dst[x0..x1];
                    seg.fill(0.0);
                    for (k, &t) in taps.iter().enumerate() {
                        let src = &tmp[(y + k) * out_w + x0..(y + k) * out_w + x1];
                        for (d, s) in seg.iter_mut().zip(src) {
                            *d += t * s;
                        }
                    }
                }
                x0 = x1;
            }
        }
        out
    }

    /// Adds the higher-moment part of one cut cell (weighted by the layer contrast) to the
    /// blurred buffer `out` of width `out_w`; `(x, y)` is the cell's position in `out`
    /// (may lie outside, only the overlap is written). `scratch` is reused between calls.
    pub fn splat_moments(
        &self,
        out: &mut [f64],
        out_w: usize,
        (x, y): (i64, i64),
        m: &CellMoments,
        weight: f64,
        scratch: &mut Vec<[f64; 3]>,
    ) {
        let r = self.radius as i64;
        let out_h = (out.len() / out_w) as i64;
        let [c0, c1, c2] = &self.taps;
        let n = c0.len();
        let (l10, l01, l20, l11, l02) = (
            weight * m[1],
            weight * m[2],
            weight * m[3],
            weight * m[4],
            weight * m[5],
        );
        // Row profiles for the three vertical orders j = 0, 1, 2.
        scratch.clear();
        scratch.resize(n, [0.0; 3]);
        let rows = &mut scratch[..];
        for (k, row) in rows.iter_mut().enumerate() {
            row[0] = c1[k] * l10 + c2[k] * l20;
            row[1] = c0[k] * l01 + c1[k] * l11;
            row[2] = c0[k] * l02;
        }
        let x_lo = (x - r).max(0);
        let x_hi = (x + r + 1).min(out_w as i64);
        if x_lo >= x_hi {
            return;
        }
        for ky in 0..n {
            let oy = y + ky as i64 - r;
            if oy < 0 || oy >= out_h {
                continue;
            }
            let (v0, v1, v2) = (c0[ky], c1[ky], c2[ky]);
            let base = oy as usize * out_w;
            for ox in x_lo..x_hi {
                let row = rows[(ox - x + r) as usize];
                out[base + ox as usize] += v0 * row[0] + v1 * row[1] + v2 * row[2];
            }
        }
    }
}

/// `dst[x] = Σ_k taps[k] src[x + k]` for the outputs `xs`, summed in tap order.
fn convolve_row(taps: &[f64], src: &[f64], dst: &mut [f64], xs: std::ops::Range<usize>) {
    let seg = &mut dst[xs.clone()];
    seg.fill(0.0);
    for (k, &t) in taps.iter().enumerate() {
        for (d, s) in seg.iter_mut().zip(&src[xs.start + k..xs.end + k]) {
            *d += t * s;
        }
    }
}

/// `Σ_k taps[k] v` in tap order (the direct sum over a constant support), for the last `v` asked.
struct UniformSum<'a> {
    taps: &'a [f64],
    value: f64,
    sum: f64,
}

impl<'a> UniformSum<'a> {
    fn new(taps: &'a [f64]) -> Self {
        UniformSum {
            taps,
            value: f64::NAN,
            sum: f64::NAN,
        }
    }

    /// (`-0.0` and `0.0` compare equal and have the same sum, `+0.0`.)
    #[inline]
    fn of(&mut self, v: f64) -> f64 {
        if v != self.value {
            self.value = v;
            self.sum = self.taps.iter().fold(0.0, |acc, t| acc + t * v);
        }
        self.sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_have_the_exact_low_moments() {
        for sigma in [1.0, 1.5, 4.0] {
            let k = BlurKernel::new(sigma).unwrap();
            let r = k.radius as f64;
            let sum0: f64 = k.taps[0].iter().sum();
            assert!((sum0 - 1.0).abs() < 1e-14);
            // Variance of c_0: sigma^2 + 1/12 (pixel box) + 1/12 (cell overlap); sampling at
            // integers aliases only ~exp(-2 pi^2 sigma^2), negligible from sigma = 1.
            let var0: f64 = k.taps[0]
                .iter()
                .enumerate()
                .map(|(i, t)| (i as f64 - r).powi(2) * t)
                .sum();
            let want = sigma * sigma + 1.0 / 6.0;
            assert!((var0 - want).abs() < 1e-5 * want, "{sigma}: {var0}");
            let sum2: f64 = k.taps[2].iter().sum();
            assert!(sum2.abs() < 1e-15, "{sigma}: {sum2}");
        }
        assert!(BlurKernel::new(0.0).is_none());
    }

    /// The direct separable sum, every output over every tap.
    fn direct(k: &BlurKernel, input: &[f64], in_w: usize, in_h: usize) -> Vec<f64> {
        let (r, taps) = (k.radius, &k.taps[0]);
        let (out_w, out_h) = (in_w - 2 * r, in_h - 2 * r);
        let mut tmp = vec![0.0; out_w * in_h];
        for y in 0..in_h {
            for x in 0..out_w {
                tmp[y * out_w + x] =
                    (0..taps.len()).fold(0.0, |acc, i| acc + taps[i] * input[y * in_w + x + i]);
            }
        }
        let mut out = vec![0.0; out_w * out_h];
        for y in 0..out_h {
            for x in 0..out_w {
                out[y * out_w + x] =
                    (0..taps.len()).fold(0.0, |acc, i| acc + taps[i] * tmp[(y + i) * out_w + x]);
            }
        }
        out
    }

    #[test]
    fn constant_runs_give_the_direct_sum_bit_for_bit() {
        // Shapes of constant values with cut cells along their edges, on a background.
        let (in_w, in_h) = (90, 70);
        let mut input = vec![35.0; in_w * in_h];
        let mut rng = crate::render::noise::Rng::new(3);
        for y in 0..in_h {
            for x in 0..in_w {
                let (dx, dy) = (x as f64 - 40.3, y as f64 - 33.8);
                let rho = (dx * dx + 1.7 * dy * dy).sqrt();
                let v = &mut input[y * in_w + x];
                if rho < 20.0 {
                    *v = 205.0;
                } else if rho < 21.5 {
                    *v = 35.0 + 170.0 * rng.uniform();
                }
                if (10..14).contains(&y) && x > 50 {
                    *v = if y == 10 { 0.0 } else { -0.0 };
                }
            }
        }
        for sigma in [0.8, 1.5, 3.4] {
            let k = BlurKernel::new(sigma).unwrap();
            let got = k.convolve_valid(&input, in_w, in_h);
            let want = direct(&k, &input, in_w, in_h);
            assert!(
                got.iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "sigma {sigma}"
            );
        }
    }
}
