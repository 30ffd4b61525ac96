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

pub(crate) fn norm_cdf(z: f64) -> f64 {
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
    /// `(in_w - 2R) x (in_h - 2R)` interior, written to `out`. The input is piecewise constant
    /// (shapes filled with one value, cut cells only along their boundaries): an output whose
    /// whole support holds one value `v` is `Σ_k c_0[k] v`, summed in the same order as the direct
    /// sum (so bit for bit equal to it) and computed once per run of such outputs. Only the
    /// outputs within the support of a change of value pay for the taps.
    pub fn convolve_valid(
        &self,
        input: &[f64],
        in_w: usize,
        in_h: usize,
        out: &mut Vec<f64>,
        scratch: &mut BlurScratch,
    ) {
        let r = self.radius;
        let taps = &self.taps[0];
        let n = taps.len();
        let out_w = in_w - 2 * r;
        let out_h = in_h - 2 * r;
        let mut uniform = UniformSum::new(taps);
        // The horizontal pass's last n rows (row y in slot y % n), and for each column the number
        // of rows, up to the current one, over which it has kept its value.
        let rows = reset(&mut scratch.rows, n * out_w, 0.0);
        let equal = reset(&mut scratch.equal, out_w, 0);
        let out = reset(out, out_w * out_h, 0.0);
        let slot = |y: usize| y % n * out_w..y % n * out_w + out_w;
        for last in 0..in_h {
            // Outputs [a, b - 2R) of a run [a, b) of the input row are uniform.
            let src = &input[last * in_w..(last + 1) * in_w];
            let row = &mut rows[slot(last)];
            let mut written = 0;
            let mut a = 0;
            while a < in_w {
                let v = src[a];
                let b = a + src[a..].iter().take_while(|&&s| s == v).count();
                if b - a >= n {
                    convolve_row(taps, src, row, written..a);
                    row[a..b - 2 * r].fill(uniform.of(v));
                    written = b - 2 * r;
                }
                a = b;
            }
            convolve_row(taps, src, row, written..out_w);
            let row = &rows[slot(last)];
            if last == 0 {
                equal.fill(1);
            } else {
                let above = &rows[slot(last - 1)];
                for ((e, v), u) in equal.iter_mut().zip(row).zip(above) {
                    *e = if v == u { *e + 1 } else { 1 };
                }
            }
            // Vertical pass of output row y (input rows y..=last), along contiguous memory.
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
                        let src = &rows[slot(y + k)][x0..x1];
                        for (d, s) in seg.iter_mut().zip(src) {
                            *d += t * s;
                        }
                    }
                }
                x0 = x1;
            }
        }
    }

    /// Adds the higher-moment part of the cut cells to the blurred buffer `out` of width
    /// `out_w`. A cell `(x, y, weight, moments)` sits at `(x, y)` of `out` (it may lie outside:
    /// only the overlap is written) and is weighted by its layer's contrast. Its part is
    /// separable, `Σ_j c_j(dy) row_j(dx)`, so the cells of one row are summed into three row
    /// profiles first, then spread over the rows they reach once per group of neighbouring
    /// cells (a cut edge along a row is one group, not one 2-D stamp per cell). `cells` is
    /// sorted in place.
    pub fn splat_cells(
        &self,
        out: &mut [f64],
        out_w: usize,
        cells: &mut [(i64, i64, f64, CellMoments)],
        scratch: &mut BlurScratch,
    ) {
        let r = self.radius as i64;
        let n = 2 * r + 1;
        let out_h = (out.len() / out_w) as i64;
        let [c0, c1, c2] = &self.taps;
        cells.sort_unstable_by_key(|&(x, y, ..)| (y, x));
        let mut start = 0;
        while start < cells.len() {
            // A group: one row, each cell within the support of the one before.
            let (x0, y) = (cells[start].0, cells[start].1);
            let mut end = start + 1;
            while end < cells.len() && cells[end].1 == y && cells[end].0 - cells[end - 1].0 <= n {
                end += 1;
            }
            let group = &cells[start..end];
            start = end;
            let x1 = group[group.len() - 1].0;
            let (lo, hi) = ((x0 - r).max(0), (x1 + r + 1).min(out_w as i64));
            if lo >= hi || y + r < 0 || y - r >= out_h {
                continue;
            }
            let len = (hi - lo) as usize;
            let [p0, p1, p2] = &mut scratch.profiles;
            let (p0, p1, p2) = (
                reset(p0, len, 0.0),
                reset(p1, len, 0.0),
                reset(p2, len, 0.0),
            );
            for &(x, _, weight, m) in group {
                if weight == 0.0 {
                    continue; // hidden by a later layer
                }
                let (l10, l01, l20, l11, l02) = (
                    weight * m[1],
                    weight * m[2],
                    weight * m[3],
                    weight * m[4],
                    weight * m[5],
                );
                // Taps k reach column x - r + k; keep those inside [lo, hi).
                let k0 = (lo - (x - r)).max(0) as usize;
                let k1 = (hi - (x - r)).min(n) as usize;
                if k0 >= k1 {
                    continue;
                }
                let at = (x - r + k0 as i64 - lo) as usize;
                let span = at..at + (k1 - k0);
                let taps = c0[k0..k1].iter().zip(&c1[k0..k1]).zip(&c2[k0..k1]);
                let profiles = p0[span.clone()]
                    .iter_mut()
                    .zip(&mut p1[span.clone()])
                    .zip(&mut p2[span]);
                for (((q0, q1), q2), ((t0, t1), t2)) in profiles.zip(taps) {
                    *q0 += t1 * l10 + t2 * l20;
                    *q1 += t0 * l01 + t1 * l11;
                    *q2 += t0 * l02;
                }
            }
            for ky in 0..n as usize {
                let oy = y + ky as i64 - r;
                if oy < 0 || oy >= out_h {
                    continue;
                }
                let (v0, v1, v2) = (c0[ky], c1[ky], c2[ky]);
                let base = oy as usize * out_w + lo as usize;
                let profiles = p0.iter().zip(p1.iter()).zip(p2.iter());
                for (o, ((q0, q1), q2)) in out[base..base + len].iter_mut().zip(profiles) {
                    *o += v0 * q0 + v1 * q1 + v2 * q2;
                }
            }
        }
    }
}

/// Buffers of [`BlurKernel::convolve_valid`] and [`BlurKernel::splat_cells`], reused between
/// calls.
#[derive(Debug, Default)]
pub struct BlurScratch {
    rows: Vec<f64>,
    equal: Vec<usize>,
    profiles: [Vec<f64>; 3],
}

impl BlurScratch {
    /// Frees the buffers grown past `max_len` elements.
    pub fn trim(&mut self, max_len: usize) {
        if self.rows.capacity() > max_len {
            self.rows = Vec::new();
        }
        if self.equal.capacity() > max_len {
            self.equal = Vec::new();
        }
        for p in &mut self.profiles {
            if p.capacity() > max_len {
                *p = Vec::new();
            }
        }
    }
}

/// `buffer` as `len` copies of `value`, its allocation reused.
pub fn reset<T: Clone>(buffer: &mut Vec<T>, len: usize, value: T) -> &mut [T] {
    buffer.clear();
    buffer.resize(len, value);
    buffer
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

    /// One cut cell's part stamped alone, over its whole 2-D support.
    fn stamp(k: &BlurKernel, out: &mut [f64], out_w: usize, cell: &(i64, i64, f64, CellMoments)) {
        let (x, y, w, m) = *cell;
        let (r, out_h) = (k.radius as i64, (out.len() / out_w) as i64);
        let [c0, c1, c2] = &k.taps;
        for (ky, (v0, (v1, v2))) in c0.iter().zip(c1.iter().zip(c2)).enumerate() {
            for (kx, (t0, (t1, t2))) in c0.iter().zip(c1.iter().zip(c2)).enumerate() {
                let (ox, oy) = (x + kx as i64 - r, y + ky as i64 - r);
                if (0..out_w as i64).contains(&ox) && (0..out_h).contains(&oy) {
                    let row = [t1 * m[1] + t2 * m[3], t0 * m[2] + t1 * m[4], t0 * m[5]];
                    out[oy as usize * out_w + ox as usize] +=
                        w * (v0 * row[0] + v1 * row[1] + v2 * row[2]);
                }
            }
        }
    }

    #[test]
    fn grouped_cells_add_what_each_cell_adds_alone() {
        let (out_w, out_h) = (60, 40);
        let mut rng = crate::render::noise::Rng::new(5);
        let mut moment = || rng.uniform() - 0.5;
        // A run of cells along a row, isolated ones, some off the buffer, one hidden.
        let mut cells: Vec<(i64, i64, f64, CellMoments)> = Vec::new();
        for (x, y) in
            (5..30)
                .map(|x| (x, 12))
                .chain([(50, 12), (3, 30), (-4, 2), (58, 43), (20, -6)])
        {
            let m = [0.5, moment(), moment(), moment(), moment(), moment()];
            cells.push((x, y, 150.0, m));
        }
        cells[7].2 = 0.0;
        for sigma in [1.0, 2.7] {
            let k = BlurKernel::new(sigma).unwrap();
            let mut want = vec![0.0; out_w * out_h];
            for c in &cells {
                stamp(&k, &mut want, out_w, c);
            }
            let mut got = vec![0.0; out_w * out_h];
            k.splat_cells(
                &mut got,
                out_w,
                &mut cells.clone(),
                &mut BlurScratch::default(),
            );
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-12, "sigma {sigma}: {worst}");
            assert!(want.iter().any(|v| v.abs() > 0.5));
        }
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
            let mut got = Vec::new();
            k.convolve_valid(&input, in_w, in_h, &mut got, &mut BlurScratch::default());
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
