//! Allocation-free SVD of matrices up to 16 x 6 (the servo's Jacobians), on the stack.
//!
//! A wide matrix is decomposed through its transpose, so the factored form `T` is always tall
//! (`p` rows >= `k` columns). The decomposition is the preconditioned one-sided Jacobi SVD of
//! Drmač and Veselić: Householder QR with column pivoting, `T P = Q R`, then one-sided Jacobi
//! (Hestenes; convergence test of Demmel and Veselić) orthogonalises the columns of `R^T`, i.e.
//! the rows of `R`, by plane rotations until every pair is orthogonal to rounding. The pivoted `R`
//! is graded, so its rows are much closer to orthogonal than the columns of `T`: graded and
//! ill-conditioned inputs converge in about half the sweeps. The result is accurate to high
//! relative precision and robust on rank-deficient input. (nalgebra 0.35's `SVD` is not used:
//! with singular vectors requested it returns wrong singular values for some inputs, e.g. any
//! 5 x 3 matrix of ones; nalgebra issue #1172.)
//!
//! Every array has its fixed maximal size with zeros beyond the used part, so the inner loops have
//! constant trip counts (unrolled, vectorised) and the zeros leave every product unchanged.

use super::{MatrixRef, Pow2, binary_exponent, ldexp};
use crate::error::{CoreError, CoreResult};

/// Rows of the padded tall form.
pub const MAX_ROWS: usize = 16;
/// Columns of the padded tall form.
pub const MAX_COLS: usize = 6;

/// Sweep budget: with the pivoted QR first, 16 x 6 matrices take 3 to 6 sweeps; the bound only
/// keeps a pathological input from stalling the control loop.
const MAX_SWEEPS: usize = 60;

/// A column of the tall form (zero below row `p`).
type Tall = [f64; MAX_ROWS];
/// A column of the `k x k` factor (zero below row `k`).
type Short = [f64; MAX_COLS];

/// The pairs of one Jacobi sweep: the row-cyclic order (0,1), (0,2), ..., (4,5) rearranged by
/// anti-diagonals (i + j). Every column meets its partners in the same order, only rotations of
/// disjoint pairs trade places, and those commute exactly: the arithmetic is the row-cyclic one,
/// bit for bit, but neighbouring pairs such as (0,5), (1,4), (2,3) are independent and the CPU
/// overlaps their rotations (15 % faster on 16 x 6). A round-robin order, all of whose rounds are
/// independent, needs up to 60 % more sweeps on the graded R of the pivoted QR.
const PAIRS: [(usize, usize); 15] = [
    (0, 1),
    (0, 2),
    (0, 3),
    (1, 2),
    (0, 4),
    (1, 3),
    (0, 5),
    (1, 4),
    (2, 3),
    (1, 5),
    (2, 4),
    (2, 5),
    (3, 4),
    (3, 5),
    (4, 5),
];

/// SVD of a matrix with `max(rows, cols) <= 16` and `min(rows, cols) <= 6`, held on the stack.
#[derive(Clone, Copy, Debug)]
pub struct Svd16 {
    rows: usize,
    cols: usize,
    /// The factors are of the transpose (the matrix was wide).
    transposed: bool,
    /// Singular values, descending; the first `min(rows, cols)` are used.
    s: Short,
    /// The same, of the matrix scaled by `2^-exponent` (largest entry in [1, 2)): they stay
    /// representable where the true ones under- or overflow.
    scaled: Short,
    exponent: i32,
    /// Whether `factors` holds the singular vectors (`pinv` needs them).
    vectors: bool,
    factors: Factors,
}

/// `T P = Q R` and `R = Y S Z^T`, so `T = (Q Y) S (P Z)^T` and `pinv(T) = P Z S^+ Y^T Q^T`. The
/// triplets of R stay in the Jacobi's column order (pinv sums over all of them).
#[derive(Clone, Copy, Debug)]
struct Factors {
    /// Householder vectors `u_j` (zero above row `j`) with `H_j = I - beta_j u_j u_j^T` and
    /// `Q = H_0 H_1 ... H_{k-1}` (a zero `u_j` is the identity).
    reflectors: [Tall; MAX_COLS],
    beta: Short,
    /// Column `j` of `T P` is column `perm[j]` of `T`.
    perm: [usize; MAX_COLS],
    /// Singular value of each triplet, and the columns of `Y` and `Z`.
    sigma: Short,
    y: [Short; MAX_COLS],
    z: [Short; MAX_COLS],
}

impl Factors {
    const START: Factors = Factors {
        reflectors: [[0.0; MAX_ROWS]; MAX_COLS],
        beta: [0.0; MAX_COLS],
        perm: [0, 1, 2, 3, 4, 5],
        sigma: [0.0; MAX_COLS],
        y: identity(),
        z: [[0.0; MAX_COLS]; MAX_COLS],
    };
}

const fn identity() -> [Short; MAX_COLS] {
    let mut m = [[0.0; MAX_COLS]; MAX_COLS];
    let mut i = 0;
    while i < MAX_COLS {
        m[i][i] = 1.0;
        i += 1;
    }
    m
}

impl Svd16 {
    /// Whether a `rows x cols` matrix takes this fixed-size path.
    pub fn fits(rows: usize, cols: usize) -> bool {
        rows.max(cols) <= MAX_ROWS && rows.min(cols) <= MAX_COLS && rows.min(cols) > 0
    }

    /// Decomposes `a` (shape checked by [`Svd16::fits`]; NaN and infinity are refused, naming
    /// `what`); `vectors` also computes the factors needed by `Svd16::pinv_into`.
    pub fn new(what: &str, a: MatrixRef<'_>, vectors: bool) -> CoreResult<Self> {
        let (rows, cols) = a.shape();
        if !Self::fits(rows, cols) {
            return Err(CoreError::shape(
                what,
                format!("a non-empty matrix of at most {MAX_ROWS} x {MAX_COLS} (or its transpose)"),
                format!("{rows} x {cols}"),
            ));
        }
        let transposed = cols > rows;
        let k = rows.min(cols);
        // Column j of T is column j of A, or row j of a wide A.
        let mut t = [[0.0_f64; MAX_ROWS]; MAX_COLS];
        if transposed {
            for (col, row) in t.iter_mut().zip(a.row_iter()) {
                col.iter_mut().zip(row.iter()).for_each(|(x, v)| *x = *v);
            }
        } else {
            for (col, column) in t.iter_mut().zip(a.column_iter()) {
                col.iter_mut().zip(column.iter()).for_each(|(x, v)| *x = *v);
            }
        }
        // Checked on the copy: the padding is zero, so the loops have constant length.
        if !t.iter().flatten().all(|x| x.is_finite()) {
            return Err(CoreError::non_finite(what));
        }
        let amax = t.iter().flatten().fold(0.0_f64, |m, x| m.max(x.abs()));
        // Scaled by a power of two (exact) to a largest entry in [1, 2): no square overflows, and
        // what underflows lies far below `negligible`. Everything after works in these units.
        let exponent = binary_exponent(amax);
        let down = Pow2::new(-exponent);
        t.iter_mut().flatten().for_each(|x| *x = down.apply(*x));
        let frobenius2: f64 = t.iter().map(|col| dot(col, col)).sum();
        // Rounding level of the whole matrix (squared): a column or row below it is noise, and
        // setting it to zero perturbs A by no more than the rounding of its entries does.
        let negligible = f64::EPSILON * f64::EPSILON * frobenius2;

        // Built in place: the factors are too large to move around cheaply.
        let mut svd = Svd16 {
            rows,
            cols,
            transposed,
            s: [0.0; MAX_COLS],
            scaled: [0.0; MAX_COLS],
            exponent,
            vectors,
            factors: Factors::START,
        };
        let f = &mut svd.factors;
        pivoted_qr(&mut t, k, negligible, f);
        // Rows of R as columns: x_i[c] = R[i][c] (R is zero below its diagonal and beyond k).
        let mut x = [[0.0_f64; MAX_COLS]; MAX_COLS];
        for (i, col) in x.iter_mut().enumerate() {
            for (c, v) in col.iter_mut().enumerate() {
                *v = t[c][i];
            }
        }
        let Some(norm2) = jacobi(&mut x, vectors.then_some(&mut f.y), k, negligible) else {
            return Err(CoreError::NotConverged(format!(
                "SVD of {what} ({rows} x {cols}) within {MAX_SWEEPS} sweeps"
            )));
        };
        // Singular values are the column norms; Z is the normalised columns.
        for l in 0..k {
            // A square below this lost digits to underflow (or was flushed to zero).
            let sigma = if norm2[l] >= TINY_SQUARE {
                norm2[l].sqrt()
            } else {
                safe_norm(&x[l])
            };
            f.sigma[l] = sigma;
            if vectors && sigma > 0.0 {
                let inv: f64 = 1.0 / sigma;
                for (z, v) in f.z[l].iter_mut().zip(&x[l]) {
                    // (a subnormal sigma has no finite inverse; |v| <= sigma, so v / sigma <= 1)
                    *z = if inv.is_finite() { v * inv } else { v / sigma };
                }
            }
        }
        svd.scaled = svd.factors.sigma;
        svd.scaled[..k].sort_by(|a, b| b.total_cmp(a));
        for (s, &scaled) in svd.s.iter_mut().zip(&svd.scaled).take(k) {
            *s = ldexp(scaled, exponent);
        }
        Ok(svd)
    }

    /// The `min(rows, cols)` singular values, descending.
    pub fn singular_values(&self) -> &[f64] {
        &self.s[..self.rows.min(self.cols)]
    }

    pub fn has_vectors(&self) -> bool {
        self.vectors
    }

    /// `s_max / s_min`, from the scaled values (the true `s_min` may underflow where the ratio
    /// does not); infinite when `s_min` is 0.
    pub fn cond(&self) -> f64 {
        let s = &self.scaled[..self.rows.min(self.cols)];
        let (max, min) = (s[0], s[s.len() - 1]);
        if min == 0.0 { f64::INFINITY } else { max / min }
    }

    /// Writes the pseudo-inverse (`cols x rows`, row-major) into `out`, keeping the singular values
    /// strictly above `rtol * s_max`. Needs the vectors; `out.len()` must be `rows * cols`.
    /// Returns false if an entry exceeds the double range (then `out` holds infinities).
    pub(super) fn pinv_into(&self, rtol: f64, out: &mut [f64]) -> bool {
        debug_assert!(self.vectors, "Svd::pinv_into checks has_vectors first");
        let f = &self.factors;
        let (p, k) = (self.rows.max(self.cols), self.rows.min(self.cols));
        let cutoff = rtol * self.scaled[0];
        let kept = |s: f64| s > cutoff;
        // pinv(T) = P (Z S^+ Y^T) [I 0] Q^T: row r of M = Z S^+ Y^T, padded with zeros and sent
        // through Q, is row perm[r] of pinv(T) (k x p). A wide matrix's pinv is pinv(T)^T.
        // Each row carries a power of two, `2^row_exponent[r]` times its entries being the true
        // ones, so that a tiny kept singular value overflows neither M nor the reflections.
        let mut rows = [[0.0_f64; MAX_ROWS]; MAX_COLS];
        let mut row_exponent = [-self.exponent; MAX_COLS];
        let smallest = f.sigma[..k]
            .iter()
            .copied()
            .filter(|&s| kept(s))
            .fold(f64::INFINITY, f64::min);
        if smallest >= SAFE_INVERSE {
            // The common case, at full speed: 1 / sigma <= 2^900 needs no per-row exponent.
            let mut inv_s = [0.0; MAX_COLS];
            for (inv, &s) in inv_s.iter_mut().zip(&f.sigma[..k]) {
                *inv = if kept(s) { 1.0 / s } else { 0.0 };
            }
            for (r, row) in rows.iter_mut().enumerate().take(k) {
                for (l, &inv) in inv_s.iter().enumerate().take(k) {
                    let coefficient = f.z[l][r] * inv;
                    for (m, yc) in row.iter_mut().zip(&f.y[l]) {
                        *m += coefficient * yc;
                    }
                }
            }
        } else {
            for (r, row) in rows.iter_mut().enumerate().take(k) {
                // The row is scaled by its largest 1 / sigma; smaller terms that underflow then
                // lie below 2^-1000 of that one.
                let contributing = (0..k).filter(|&l| kept(f.sigma[l]) && f.z[l][r] != 0.0);
                let Some(shift) = contributing.map(|l| -binary_exponent(f.sigma[l])).max() else {
                    continue;
                };
                row_exponent[r] += shift;
                for l in (0..k).filter(|&l| kept(f.sigma[l])) {
                    let coefficient = f.z[l][r] / ldexp(f.sigma[l], shift);
                    for (m, yc) in row.iter_mut().zip(&f.y[l]) {
                        *m += coefficient * yc;
                    }
                }
            }
        }
        // One reflector at a time over all rows: the rows are independent, so the CPU overlaps
        // them (row by row, each reflection would wait for the previous one).
        for j in (0..k).rev() {
            for row in rows.iter_mut().take(k) {
                reflect(&f.reflectors[j], f.beta[j], row);
            }
        }
        let mut finite = true;
        for ((row, &target), &exponent) in rows.iter().zip(&f.perm).zip(&row_exponent).take(k) {
            let unscale = Pow2::new(exponent);
            for (c, &value) in row.iter().enumerate().take(p) {
                let value = unscale.apply(value);
                finite &= value.is_finite();
                let index = if self.transposed {
                    c * k + target
                } else {
                    target * p + c
                };
                out[index] = value;
            }
        }
        finite
    }
}

/// Squared norms below this are recomputed without squaring (`2^-960`).
const TINY_SQUARE: f64 = 1.0265298051656474e-289;
/// Singular values (scaled) whose inverse and its reflections stay far from overflow (`2^-900`).
const SAFE_INVERSE: f64 = 1.1803416815020765e-271;

/// Euclidean norm without squaring the entries themselves (they may be as small as 2^-1074).
fn safe_norm(x: &Short) -> f64 {
    let max = x.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if max == 0.0 {
        return 0.0;
    }
    let exponent = binary_exponent(max);
    let down = Pow2::new(-exponent);
    let sum: f64 = x.iter().map(|v| down.apply(*v).powi(2)).sum();
    ldexp(sum.sqrt(), exponent)
}

/// In-place Householder QR with column pivoting of the `k` columns `t`: leaves R in the top
/// `k x k` (zero below), the reflectors and the column permutation in `f`. Each step takes the
/// remaining column of largest norm, so R is graded and rank-revealing. A column whose part on and
/// below the diagonal has a squared norm <= `negligible` is left as it is on the diagonal and
/// zeroed below (`H_j = I`): its reflector would need `1 / norm^2`, which can overflow.
fn pivoted_qr(t: &mut [Tall; MAX_COLS], k: usize, negligible: f64, f: &mut Factors) {
    // Squared norms of the columns below the rows done so far, downdated after each step; they
    // only choose the pivot (a stale one costs preconditioning, never accuracy), so a value
    // that lost most of its digits to cancellation is simply recomputed.
    let mut remaining = [0.0_f64; MAX_COLS];
    for (n2, col) in remaining.iter_mut().zip(t.iter()).take(k) {
        *n2 = dot(col, col);
    }
    let mut full = remaining;
    for j in 0..k {
        let mut best = j;
        for c in j + 1..k {
            if remaining[c] > remaining[best] {
                best = c;
            }
        }
        t.swap(j, best);
        f.perm.swap(j, best);
        remaining.swap(j, best);
        full.swap(j, best);
        let (done, rest) = t.split_at_mut(j + 1);
        let column = &mut done[j];
        // u = x - alpha e_j with x = the column below row j (masks, not slices: constant-length
        // loops). u.col = x.col - alpha col[j], so the dot products need not wait for the norm.
        let u = &mut f.reflectors[j];
        for (i, (ui, xi)) in u.iter_mut().zip(column.iter()).enumerate() {
            *ui = if i >= j { *xi } else { 0.0 };
        }
        let norm2 = dot(u, u);
        if norm2 <= negligible {
            u.fill(0.0);
            for (i, xi) in column.iter_mut().enumerate() {
                *xi = if i > j { 0.0 } else { *xi };
            }
            continue;
        }
        let mut products = [0.0_f64; MAX_COLS];
        for (d, col) in products.iter_mut().zip(rest.iter()) {
            *d = dot(u, col);
        }
        let x0 = column[j];
        let norm = norm2.sqrt();
        let alpha = if x0 > 0.0 { -norm } else { norm };
        u[j] -= alpha;
        // |u|^2 = 2 norm (norm + |x0|), so H = I - 2 u u^T / |u|^2
        let beta = 1.0 / (norm * (norm + x0.abs()));
        f.beta[j] = beta;
        for (i, xi) in column.iter_mut().enumerate() {
            *xi = if i > j { 0.0 } else { *xi };
        }
        column[j] = alpha;
        for (c, (col, d)) in rest.iter_mut().zip(products).enumerate().take(k - j - 1) {
            let factor = beta * (d - alpha * col[j]);
            col.iter_mut()
                .zip(u.iter())
                .for_each(|(x, ui)| *x -= factor * ui);
            let c = c + j + 1;
            remaining[c] -= col[j] * col[j];
            if remaining[c] <= f64::EPSILON.sqrt() * full[c] {
                remaining[c] = col.iter().skip(j + 1).map(|x| x * x).sum();
                full[c] = remaining[c];
            }
        }
    }
}

/// `x <- (I - beta u u^T) x`.
#[inline(always)]
fn reflect(u: &Tall, beta: f64, x: &mut Tall) {
    let d = beta * dot(u, x);
    x.iter_mut().zip(u).for_each(|(xi, ui)| *xi -= d * ui);
}

/// Dot product with four partial sums (the compiler may not reassociate a single one).
#[inline(always)]
fn dot<const N: usize>(x: &[f64; N], y: &[f64; N]) -> f64 {
    let mut acc = [0.0_f64; 4];
    for (i, (a, b)) in x.iter().zip(y).enumerate() {
        acc[i % 4] += a * b;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// One-sided Jacobi on the `k` columns `x`, accumulating the rotations in `y` when given. Returns
/// the squared column norms, or None if it did not converge in the budget.
fn jacobi(
    x: &mut [Short; MAX_COLS],
    mut y: Option<&mut [Short; MAX_COLS]>,
    k: usize,
    negligible: f64,
) -> Option<Short> {
    // Orthogonal to rounding when |cos| <= k eps; the tolerance grows with the column length, as
    // in LAPACK's dgesvj: the rounding of a dot product does.
    let tolerance2 = (k as f64 * f64::EPSILON).powi(2);
    // A column whose squared norm is `negligible` is noise: rotating it against a large column
    // only re-creates the same noise and never converges (LAPACK's dgesvj treats such columns as
    // zero too). Its singular value is then known to eps * |A|_F, as numpy's is, and it lies
    // below pinv's default cutoff (1e-15 s_max >= eps |A|_F for k <= 6).
    let mut norm2 = [0.0_f64; MAX_COLS];
    for _ in 0..MAX_SWEEPS {
        // Exact norms at the start of each sweep; within it they are carried through the
        // rotations (Demmel-Veselić update), which saves two of the three dot products per pair.
        for (n2, col) in norm2.iter_mut().zip(x.iter()).take(k) {
            *n2 = dot(col, col);
        }
        let mut rotated = false;
        for &(i, j) in &PAIRS {
            if j >= k {
                continue;
            }
            let (alpha, beta) = (norm2[i], norm2[j]);
            let gamma = dot(&x[i], &x[j]);
            // (alpha * beta cannot underflow: both exceed eps^2 |A|_F^2 with |A| scaled to >= 1)
            if alpha.min(beta) <= negligible || gamma * gamma <= tolerance2 * alpha * beta {
                continue;
            }
            rotated = true;
            // tan of the rotation angle, the smaller root of t^2 + 2 zeta t - 1 = 0 with
            // zeta = half / gamma, written without that quotient (no overflow for tiny gamma).
            // sqrt rather than hypot, several times slower: with entries below 2 and gamma above
            // eps^3, no square over- or underflows.
            let half = 0.5 * (beta - alpha);
            let signed_gamma = if half < 0.0 { -gamma } else { gamma };
            let h = (half * half + gamma * gamma).sqrt();
            let denominator = half.abs() + h; // t = signed_gamma / denominator
            // 1 + t^2 = 2 h denominator / denominator^2: c and s without computing t first, one
            // division fewer on the path from one rotation to the next
            let r = 1.0 / (2.0 * h * denominator).sqrt();
            let (c, s) = (denominator * r, signed_gamma * r);
            rotate(x, i, j, c, s);
            if let Some(y) = y.as_deref_mut() {
                rotate(y, i, j, c, s);
            }
            let shift = signed_gamma * gamma / denominator; // t gamma
            norm2[i] = alpha - shift;
            norm2[j] = beta + shift;
            // The shrinking norm loses relative accuracy to cancellation: recompute it when it
            // fell by more than a factor 8 (the other one grew).
            let (shrunk, before) = if shift > 0.0 { (i, alpha) } else { (j, beta) };
            if norm2[shrunk] < 0.125 * before {
                norm2[shrunk] = dot(&x[shrunk], &x[shrunk]);
            }
        }
        if !rotated {
            return Some(norm2);
        }
    }
    None
}

/// Applies the plane rotation `(c, s)` to columns `i < j`: `x_i <- c x_i - s x_j`,
/// `x_j <- s x_i + c x_j`.
#[inline(always)]
fn rotate(cols: &mut [Short; MAX_COLS], i: usize, j: usize, c: f64, s: f64) {
    let (left, right) = cols.split_at_mut(j);
    for (a, b) in left[i].iter_mut().zip(&mut right[0]) {
        (*a, *b) = (c * *a - s * *b, s * *a + c * *b);
    }
}
