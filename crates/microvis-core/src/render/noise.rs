//! Seeded, fast pixel noise: xoshiro256++ (Blackman & Vigna) driving a 4096-entry table of
//! standard-normal quantiles, five draws per 64-bit output.
//!
//! The table holds `Φ^-1((k + 1/2) / 4096)` rescaled to unit variance: an equal-probability
//! discretisation of N(0, 1) with tails cut at 3.35 sigma. After rounding to grey levels it is
//! a good stand-in for sensor noise, and it costs a few nanoseconds per pixel; the table fits
//! in L1 (a 65536-entry table with 4.3-sigma tails measured 2x slower, Box-Muller far slower),
//! which matters at 15 Mpx per camera triple.

use std::sync::OnceLock;

/// xoshiro256++ seeded through splitmix64, so that nearby seeds give unrelated streams.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        let mut st = seed;
        Rng {
            s: [
                splitmix64(&mut st),
                splitmix64(&mut st),
                splitmix64(&mut st),
                splitmix64(&mut st),
            ],
        }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// One standard-normal draw (Box-Muller; for the few draws outside the pixel loops).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

const TABLE_BITS: u32 = 12;
const TABLE_LEN: usize = 1 << TABLE_BITS;
/// Table indices drawn from one 64-bit output.
const PER_WORD: usize = (64 / TABLE_BITS) as usize;

/// Acklam's rational approximation of the normal quantile, refined by one Halley step.
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let x = if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    };
    let e = 0.5 * libm::erfc(-x / std::f64::consts::SQRT_2) - p;
    let u = e * (2.0 * std::f64::consts::PI).sqrt() * (0.5 * x * x).exp();
    x - u / (1.0 + 0.5 * x * u)
}

fn gaussian_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let raw: Vec<f64> = (0..TABLE_LEN)
            .map(|k| normal_quantile((k as f64 + 0.5) / TABLE_LEN as f64))
            .collect();
        let var = raw.iter().map(|x| x * x).sum::<f64>() / TABLE_LEN as f64;
        let scale = 1.0 / var.sqrt();
        raw.iter().map(|x| (x * scale) as f32).collect()
    })
}

/// A stream of standard-normal draws for the pixel loops.
pub struct GaussianStream {
    rng: Rng,
    table: &'static [f32],
}

impl GaussianStream {
    pub fn new(seed: u64) -> Self {
        GaussianStream {
            rng: Rng::new(seed),
            table: gaussian_table(),
        }
    }

    /// `f` of every table entry: with a constant signal and sigma, the finished pixel depends
    /// only on the drawn table index, so a pixel costs one lookup (see `fill_from`).
    pub fn lookup_table<T>(&self, f: impl Fn(f64) -> T) -> Vec<T> {
        self.table.iter().map(|&z| f(f64::from(z))).collect()
    }

    /// Fills `out` with `lut[k]` for successive draws `k` of the table index.
    pub fn fill_from<T: Copy>(&mut self, out: &mut [T], lut: &[T]) {
        let mask = TABLE_LEN as u64 - 1;
        let lut: &[T; TABLE_LEN] = lut.try_into().expect("a table from lookup_table");
        let mut chunks = out.chunks_exact_mut(PER_WORD);
        for chunk in &mut chunks {
            let mut bits = self.rng.next_u64();
            for o in chunk.iter_mut() {
                *o = lut[(bits & mask) as usize];
                bits >>= TABLE_BITS;
            }
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            let mut bits = self.rng.next_u64();
            for o in rest {
                *o = lut[(bits & mask) as usize];
                bits >>= TABLE_BITS;
            }
        }
    }

    /// Adds `scale[i] * N(0, 1)` (or `scale[0] *` for a one-element `scale`) to each value.
    pub fn add_scaled(&mut self, values: &mut [f64], scale: &[f64]) {
        let per_word = PER_WORD;
        let mask = TABLE_LEN as u64 - 1;
        let table: &[f32; TABLE_LEN] = self.table.try_into().expect("the quantile table");
        let uniform = scale.len() == 1;
        for (i, chunk) in values.chunks_mut(per_word).enumerate() {
            let mut bits = self.rng.next_u64();
            for (j, v) in chunk.iter_mut().enumerate() {
                let s = if uniform {
                    scale[0]
                } else {
                    scale[i * per_word + j]
                };
                *v += s * f64::from(table[(bits & mask) as usize]);
                bits >>= TABLE_BITS;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_inverts_the_cdf() {
        for p in [1e-6, 0.01, 0.2, 0.5, 0.77, 0.999] {
            let x = normal_quantile(p);
            let back = 0.5 * libm::erfc(-x / std::f64::consts::SQRT_2);
            assert!((back - p).abs() < 1e-12 * p.max(1e-3), "{p}: {back}");
        }
    }

    #[test]
    fn stream_is_standard_normal_and_repeatable() {
        let mut g = GaussianStream::new(7);
        let n = 400_000;
        let mut xs = vec![0.0; n];
        g.add_scaled(&mut xs, &[1.0]);
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        let mut again = vec![0.0; 100];
        GaussianStream::new(7).add_scaled(&mut again, &[1.0]);
        assert_eq!(again, xs[..100]);
        let mut other = vec![0.0; 100];
        GaussianStream::new(8).add_scaled(&mut other, &[1.0]);
        assert_ne!(other, xs[..100]);
    }
}
