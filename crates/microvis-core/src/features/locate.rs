//! Coarse localisation of the dominant elliptical blob, cheap enough to run on a full frame:
//! block-mean decimation, the smooth background's variation removed, Otsu's threshold,
//! 4-connected components of both classes, and the largest component that does not touch the
//! border and is shaped like an ellipse (its area matches the ellipse of its second moments).
//! The result seeds the sub-pixel band measurement.
//!
//! **Half resolution first.** The decimated frame has ~32k blocks whatever the frame's size, and
//! its analysis (background, threshold, components) costs a fixed ~2.3 M instructions: on a
//! 400x340 crop, whose sub-pixel fit is small, that was 23 % of a whole `fit_ellipse` (the
//! search 40 %). The search runs first on 2x2 means of the decimated frame, for a quarter of
//! that; a target with a semi-axis of at least 8 of those blocks is taken from there, any other
//! result (a smaller target, a larger blob not shaped like an ellipse beside it, or none) from
//! the full decimation, as before.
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
/// Smallest semi-axis, in blocks, of a target taken from the half-resolution search: at 8 blocks
/// its moment ellipse is good to a fraction of a block, and the wide pass's reach of 1.5 blocks
/// holds its rim (smaller targets are searched for at the full decimation).
const MIN_COARSE_SEMI_AXIS: f64 = 8.0;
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
    let (lo, hi) = value_range(&dec);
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
    // A large target is found as well at half the resolution, for a quarter of the work
    // (the decimated frame's analysis, not its reading, is most of a small frame's search).
    // A larger blob not shaped like an ellipse there may be one at the full resolution (the
    // target merged with a neighbour): then the full decimation decides.
    let (cw, ch) = (dw / 2, dh / 2);
    if cw >= 16 && ch >= 16 {
        let coarse = halve(&dec, dw, cw, ch);
        if let Ok(found) = find_blob(coarse, cw, ch, 2 * step, polarity)
            && found.unrivalled
            && found.blob.ellipse.b >= MIN_COARSE_SEMI_AXIS * found.blob.step as f64
        {
            return Ok(found.blob);
        }
    }
    find_blob(dec, dw, dh, step, polarity).map(|found| found.blob)
}

/// The blob [`find_blob`] chose.
struct Found {
    blob: Blob,
    /// No blob of the wanted polarity larger than it was refused for its shape.
    unrivalled: bool,
}

/// The dominant elliptical blob of the decimated image `dec` (`dw x dh` blocks of `step x step`
/// pixels), in full-resolution coordinates.
fn find_blob(
    dec: Vec<f32>,
    dw: usize,
    dh: usize,
    step: usize,
    polarity: Polarity,
) -> CoreResult<Found> {
    let dec = flatten_background(dec, dw, dh);
    let (lo, hi) = value_range(&dec);
    let (threshold, contrast) = otsu(&dec, lo, hi);
    let noise = decimated_noise(&dec, dw);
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
    let (mut cut_by_border, mut misshapen) = (0usize, 0usize);
    for (i, c) in comps.iter().enumerate() {
        if !wanted(c) || c.area < MIN_BLOB_PIXELS || Some(i) == background {
            continue;
        }
        if c.touches_border {
            cut_by_border = cut_by_border.max(c.area);
            continue;
        }
        let shape = moment_ellipse(c)
            .filter(|e| AREA_RATIO.contains(&(c.area as f64 / (std::f64::consts::PI * e.a * e.b))));
        match shape {
            Some(e) if best.is_none_or(|(b, _)| c.area > b.area) => best = Some((c, e)),
            Some(_) => {}
            None => misshapen = misshapen.max(c.area),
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
    Ok(Found {
        blob: Blob {
            ellipse: Ellipse::new(s * e.xc + off, s * e.yc + off, s * e.a, s * e.b, e.theta)?,
            outward_sign: if c.high { -1.0 } else { 1.0 },
            contrast,
            step,
        },
        unrivalled: misshapen < c.area,
    })
}

/// Means of 2x2 blocks of `dec` (`dw` wide): the `cw x ch` image of twice the decimation step.
fn halve(dec: &[f32], dw: usize, cw: usize, ch: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(cw * ch);
    for rows in dec.chunks_exact(2 * dw).take(ch) {
        let (top, bottom) = rows.split_at(dw);
        out.extend(
            top.chunks_exact(2)
                .zip(bottom.chunks_exact(2))
                .take(cw)
                .map(|(t, b)| 0.25 * (t[0] + t[1] + b[0] + b[1])),
        );
    }
    out
}

/// The smallest and largest of `values` (finite: block means). Plain comparisons: with
/// `f32::min`'s NaN handling the fold took half as many instructions again.
fn value_range(values: &[f32]) -> (f32, f32) {
    values.iter().fold((f32::MAX, f32::MIN), |(lo, hi), &v| {
        (if v < lo { v } else { lo }, if v > hi { v } else { hi })
    })
}

/// Block means of `step x step` pixels, from every other row of a block when it has four or more
/// (half the memory traffic of the full-frame search; the noise still averages down). The rows
/// add up in integers (vectorised; a u32 holds a block's sum of u16 pixels for any step under
/// 362), then the columns of each block.
fn decimate<T: Pixel>(img: &ImageView<'_, T>, step: usize, dw: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0f32; dw * dh];
    let mut rows = vec![0u32; dw * step];
    let row_step = if step >= 4 { 2 } else { 1 };
    let scale = 1.0 / (step * step.div_ceil(row_step)) as f32;
    for (br, dst) in out.chunks_exact_mut(dw).enumerate() {
        let mut block_rows = (br * step..(br + 1) * step).step_by(row_step);
        let first = block_rows.next().expect("a step of at least 1 row");
        for (a, &p) in rows.iter_mut().zip(&img.row(first)[..dw * step]) {
            *a = p.into();
        }
        for r in block_rows {
            for (a, &p) in rows.iter_mut().zip(&img.row(r)[..dw * step]) {
                *a += p.into();
            }
        }
        match step {
            1 => block_means::<1>(&rows, dst, scale),
            2 => block_means::<2>(&rows, dst, scale),
            3 => block_means::<3>(&rows, dst, scale),
            4 => block_means::<4>(&rows, dst, scale),
            _ => {
                for (d, block) in dst.iter_mut().zip(rows.chunks_exact(step)) {
                    *d = block.iter().sum::<u32>() as f32 * scale;
                }
            }
        }
    }
    out
}

/// `dst[j]`: the sum of `rows[j S..(j + 1) S]` times `scale`. The small frames' steps are
/// compile-time constants here: a block's sum over a run-time length cost ~20 instructions a
/// block more at step 2 (0.7 M of a 400x340 frame's 1.4 M of decimation); unrolled it costs a
/// few.
fn block_means<const S: usize>(rows: &[u32], dst: &mut [f32], scale: f32) {
    let (blocks, _) = rows.as_chunks::<S>();
    for (d, block) in dst.iter_mut().zip(blocks) {
        *d = block.iter().sum::<u32>() as f32 * scale;
    }
}

/// Least-squares passes of the background surface (each after excluding the previous outliers).
const BACKGROUND_PASSES: usize = 3;
/// The surface is fitted to a grid of every this many rows and columns of the decimated image
/// (six parameters need far fewer than its 32k pixels; the full set cost ~1.5 ms of the
/// full-frame search, every 5th pixel 0.4 ms).
const BACKGROUND_GRID: usize = 4;
/// Residuals beyond this many robust sigmas are not background.
const BACKGROUND_OUTLIER_SIGMAS: f32 = 3.0;

/// Decimated coordinates scaled to [-1, 1] (the surface's variables), one per column or row.
fn unit_coordinates(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 2.0 * i as f64 / (n - 1) as f64 - 1.0)
        .collect()
}

/// The monomials `1, x, y, x^2, xy, y^2`.
fn quadratic_terms(x: f64, y: f64) -> nalgebra::Vector6<f64> {
    nalgebra::Vector6::new(1.0, x, y, x * x, x * y, y * y)
}

/// `dec` minus the variation of its smooth background (module documentation): the quadratic
/// surface fitted first to a band along the frame border (background unless the target is cut),
/// then to the pixels within [`BACKGROUND_OUTLIER_SIGMAS`] of the last fit, less its value at
/// the frame centre. Unchanged when the fit is degenerate.
fn flatten_background(mut dec: Vec<f32>, dw: usize, dh: usize) -> Vec<f32> {
    let border = (dw.min(dh) / 16).max(2);
    let (xs, ys) = (unit_coordinates(dw), unit_coordinates(dh));
    // The grid's samples: (index, terms), the border band's flagged.
    let samples: Vec<(usize, nalgebra::Vector6<f64>, bool)> = (0..dh)
        .step_by(BACKGROUND_GRID)
        .flat_map(|row| (0..dw).step_by(BACKGROUND_GRID).map(move |col| (row, col)))
        .map(|(row, col)| {
            let in_border =
                col < border || row < border || col + border >= dw || row + border >= dh;
            (row * dw + col, quadratic_terms(xs[col], ys[row]), in_border)
        })
        .collect();
    let mut coef = nalgebra::Vector6::<f64>::zeros();
    let mut residuals = Vec::with_capacity(samples.len());
    let mut limit: Option<f32> = None;
    for _ in 0..BACKGROUND_PASSES {
        let (mut ata, mut atb) = (
            nalgebra::Matrix6::<f64>::zeros(),
            nalgebra::Vector6::zeros(),
        );
        for (i, t, in_border) in &samples {
            let v = dec[*i];
            let background = match limit {
                None => *in_border,
                Some(l) => (v - t.dot(&coef) as f32).abs() <= l,
            };
            if background {
                // the lower triangle only (symmetric), filled in before the solve
                ata.syger(1.0, t, t, 1.0);
                atb += t * f64::from(v);
            }
        }
        ata.fill_upper_triangle_with_lower_triangle();
        let Some(solved) = ata.cholesky().map(|c| c.solve(&atb)) else {
            return dec;
        };
        coef = solved;
        residuals.clear();
        residuals.extend(
            samples
                .iter()
                .map(|(i, t, _)| (dec[*i] - t.dot(&coef) as f32).abs()),
        );
        let mid = residuals.len() / 2;
        let mad = *residuals.select_nth_unstable_by(mid, f32::total_cmp).1;
        limit = Some(BACKGROUND_OUTLIER_SIGMAS * 1.4826 * mad.max(1e-3));
    }
    // The level at the frame centre (the constant term) stays: contrasts keep their scale.
    // Per row the surface is a quadratic in x: c0 + c1 x + c3 x^2 with c0, c1 depending on y.
    let [_, cx, cy, cxx, cxy, cyy] = coef.into();
    let xs: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
    for (row, values) in dec.chunks_exact_mut(dw).enumerate() {
        let y = ys[row];
        let (c0, c1, c2) = (
            (cy * y + cyy * y * y) as f32,
            (cx + cxy * y) as f32,
            cxx as f32,
        );
        for (v, &x) in values.iter_mut().zip(&xs) {
            *v -= c0 + x * (c1 + c2 * x);
        }
    }
    dec
}

/// Otsu's threshold over 256 bins spanning `[lo, hi]`, and the difference of the class means.
fn otsu(values: &[f32], lo: f32, hi: f32) -> (f32, f32) {
    let bins = 256usize;
    let scale = (bins - 1) as f32 / (hi - lo);
    let mut hist = vec![0u32; bins];
    for &v in values {
        // in [0, 255] for v in [lo, hi]: through i32 the conversion is one instruction
        hist[((v - lo) * scale) as i32 as usize] += 1;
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

/// Horizontal differences behind the noise estimate: one every this many pixels (a median of
/// ~2k differences is good to a few %, all 32k took 0.1 ms).
const NOISE_SUBSAMPLE: usize = 16;

/// Noise sigma of the decimated image from the median absolute horizontal difference.
fn decimated_noise(dec: &[f32], dw: usize) -> f32 {
    let mut diffs: Vec<f32> = (1..dec.len())
        .step_by(NOISE_SUBSAMPLE)
        .filter(|i| i % dw != 0)
        .map(|i| (dec[i] - dec[i - 1]).abs())
        .collect();
    if diffs.is_empty() {
        return 0.0;
    }
    let mid = diffs.len() / 2;
    let med = *diffs.select_nth_unstable_by(mid, f32::total_cmp).1;
    med / (0.6745 * std::f32::consts::SQRT_2)
}

/// A run of equal class in a row of the decimated image: columns `[start, end)`.
#[derive(Clone, Copy)]
struct Run {
    row: usize,
    start: usize,
    end: usize,
    high: bool,
}

/// The representative of run `i` (union-find with path halving).
fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// 4-connected components of `dec >= threshold` and of its complement, with their moments,
/// in the raster order of their first pixel. Labelled by runs: each row splits into runs of
/// one class, a run joins the runs of its class it overlaps in the row above (union-find), and
/// the moments of a run have a closed form; the per-pixel work is one comparison.
fn components(dec: &[f32], dw: usize, dh: usize, threshold: f32) -> Vec<Component> {
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    let mut above = 0..0; // the previous row's runs
    for (row, values) in dec.chunks_exact(dw).enumerate() {
        let first = runs.len();
        let mut start = 0;
        while start < dw {
            let high = values[start] >= threshold;
            let end = start
                + values[start..]
                    .iter()
                    .position(|&v| (v >= threshold) != high)
                    .unwrap_or(dw - start);
            runs.push(Run {
                row,
                start,
                end,
                high,
            });
            parent.push(runs.len() - 1);
            start = end;
        }
        // Runs of one row alternate in class and tile it, so each overlaps a contiguous span
        // of the runs above: merge the two rows like sorted lists.
        let mut j = above.start;
        for i in first..runs.len() {
            let run = runs[i];
            while j < above.end && runs[j].end <= run.start {
                j += 1;
            }
            let mut k = j;
            while k < above.end && runs[k].start < run.end {
                if runs[k].high == run.high {
                    let (a, b) = (find(&mut parent, i), find(&mut parent, k));
                    // The earlier run represents: components stay in raster order.
                    parent[a.max(b)] = a.min(b);
                }
                k += 1;
            }
        }
        above = first..runs.len();
    }
    let mut index = vec![usize::MAX; runs.len()];
    let mut comps: Vec<Component> = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        let root = find(&mut parent, i);
        if index[root] == usize::MAX {
            index[root] = comps.len();
            comps.push(Component {
                high: run.high,
                area: 0,
                sx: 0.0,
                sy: 0.0,
                sxx: 0.0,
                sxy: 0.0,
                syy: 0.0,
                touches_border: false,
            });
        }
        let c = &mut comps[index[root]];
        // Sums over the columns s..e-1: n, sum x and sum x^2 in closed form.
        let (n, s, e) = (
            (run.end - run.start) as f64,
            run.start as f64,
            run.end as f64,
        );
        let y = run.row as f64;
        let sum_x = 0.5 * n * (s + e - 1.0);
        let squares = |m: f64| (m - 1.0) * m * (2.0 * m - 1.0) / 6.0; // sum of k^2, k < m
        c.area += run.end - run.start;
        c.sx += sum_x;
        c.sy += n * y;
        c.sxx += squares(e) - squares(s);
        c.sxy += y * sum_x;
        c.syy += n * y * y;
        c.touches_border |= run.row == 0 || run.row == dh - 1 || run.start == 0 || run.end == dw;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ellipse_frame, look};

    /// The block means against a plain pixel-by-pixel reference, for the unrolled steps (1-4),
    /// the general sum (5, 6, 12) and the every-other-row blocks (from 4), on u8 and u16.
    #[test]
    fn decimation_gives_the_block_means() {
        let (w, h) = (61, 53);
        let wide: Vec<u16> = (0..w * h)
            .map(|i| ((i * 7919 + i / w * 104_729) % 65_536) as u16)
            .collect();
        let narrow: Vec<u8> = wide.iter().map(|&v| (v >> 8) as u8).collect();
        fn check<T: Pixel>(data: &[T], w: usize, h: usize) {
            let img = ImageView::contiguous(data, w, h).unwrap();
            for step in [1, 2, 3, 4, 5, 6, 12] {
                let (dw, dh) = (w / step, h / step);
                let dec = decimate(&img, step, dw, dh);
                let row_step = if step >= 4 { 2 } else { 1 };
                for (j, &got) in dec.iter().enumerate() {
                    let (bx, by) = (j % dw * step, j / dw * step);
                    let (mut sum, mut n) = (0.0f64, 0.0);
                    for r in (by..by + step).step_by(row_step) {
                        for c in bx..bx + step {
                            sum += f64::from(img.row(r)[c].to_f32());
                            n += 1.0;
                        }
                    }
                    let want = sum / n;
                    assert!(
                        (f64::from(got) - want).abs() <= 1e-6 * want.max(1.0),
                        "step {step}, block {j}: {got} != {want}"
                    );
                }
            }
        }
        check(&narrow, w, h);
        check(&wide, w, h);
    }

    /// A target with a semi-axis of 8 blocks of the half resolution or more is taken from it
    /// (twice the step), a smaller one from the full decimation; both within a block.
    #[test]
    fn a_large_target_is_found_at_half_the_resolution() {
        let (w, h) = (400, 340); // a decimation step of 2, 4 at half the resolution
        for (b, step) in [(40.0, 4), (30.0, 2)] {
            let truth = [201.3, 168.6, b + 12.0, b, 0.4];
            let frame = ellipse_frame(w, h, truth, &look(200.0, 40.0, 7));
            let blob =
                locate(&ImageView::contiguous(&frame, w, h).unwrap(), Polarity::Any).unwrap();
            assert_eq!(blob.step, step, "semi-axis {b}");
            let e = blob.ellipse;
            let off = (e.xc - truth[0]).hypot(e.yc - truth[1]);
            assert!(
                off < 0.5 * step as f64,
                "semi-axis {b}: centre off by {off}"
            );
            assert!((e.b - b).abs() < step as f64, "semi-axis {b}: b = {}", e.b);
            assert_eq!(blob.outward_sign, -1.0);
        }
    }

    /// Beside a larger bright ring (refused for its shape at either resolution; at half the
    /// resolution the target itself could be merged into such a blob), a target large enough
    /// for the half-resolution search is taken from the full one.
    #[test]
    fn a_larger_misshapen_blob_leaves_the_choice_to_the_full_resolution() {
        let (w, h) = (400, 340);
        let truth = [130.4, 170.2, 52.0, 40.0, 0.2];
        let mut frame = ellipse_frame(w, h, truth, &look(200.0, 40.0, 5));
        for (i, v) in frame.iter_mut().enumerate() {
            let r = ((i % w) as f64 - 300.0).hypot((i / w) as f64 - 170.0);
            if (50.0..70.0).contains(&r) {
                *v = 200; // 7540 px^2 against the target's 6535
            }
        }
        let img = ImageView::contiguous(&frame, w, h).unwrap();
        let blob = locate(&img, Polarity::Bright).unwrap();
        assert_eq!(blob.step, 2);
        let e = blob.ellipse;
        assert!((e.xc - truth[0]).hypot(e.yc - truth[1]) < 1.0, "{e:?}");
        // Without the bar the half resolution serves.
        let alone = ellipse_frame(w, h, truth, &look(200.0, 40.0, 5));
        let img = ImageView::contiguous(&alone, w, h).unwrap();
        assert_eq!(locate(&img, Polarity::Bright).unwrap().step, 4);
    }

    /// A bright ring (with a dark hole, holding a bright dot) on a dark background that a
    /// bright bar touching the right border crosses: the components, their order and moments.
    #[test]
    fn components_are_labelled_with_their_moments() {
        let (dw, dh) = (24, 20);
        let (cx, cy) = (9.0, 10.0);
        let mut dec = vec![0f32; dw * dh];
        for row in 0..dh {
            for col in 0..dw {
                let r = ((col as f64 - cx).powi(2) + (row as f64 - cy).powi(2)).sqrt();
                let ring = (4.0..7.5).contains(&r);
                let dot = r < 1.0;
                let bar = col >= 20 && (8..12).contains(&row);
                dec[row * dw + col] = if ring || dot || bar { 1.0 } else { 0.0 };
            }
        }
        let comps = components(&dec, dw, dh, 0.5);
        // Reference: the moments summed pixel by pixel, per class and connectivity by hand.
        let moments = |pred: &dyn Fn(usize, usize) -> bool| {
            let (mut n, mut sx, mut sxx, mut sxy) = (0usize, 0.0, 0.0, 0.0);
            for row in 0..dh {
                for col in 0..dw {
                    if pred(row, col) {
                        n += 1;
                        sx += col as f64;
                        sxx += (col * col) as f64;
                        sxy += (col * row) as f64;
                    }
                }
            }
            (n, sx, sxx, sxy)
        };
        let radius =
            |row: usize, col: usize| ((col as f64 - cx).powi(2) + (row as f64 - cy).powi(2)).sqrt();
        let ring = moments(&|row, col| (4.0..7.5).contains(&radius(row, col)));
        let hole = moments(&|row, col| (1.0..4.0).contains(&radius(row, col)));
        let dot = moments(&|row, col| radius(row, col) < 1.0);
        // Background (row 0), ring (row 3), hole (row 7), bar (row 8, touching the border), dot
        // (row 10): the raster order of their first pixels.
        assert_eq!(comps.len(), 5);
        let by_area = |n: usize| comps.iter().find(|c| c.area == n).unwrap();
        for (m, high, border) in [
            (ring, true, false),
            (hole, false, false),
            (dot, true, false),
        ] {
            let c = by_area(m.0);
            assert_eq!((c.high, c.touches_border), (high, border));
            assert!((c.sx - m.1).abs() < 1e-9 && (c.sxx - m.2).abs() < 1e-9);
            assert!((c.sxy - m.3).abs() < 1e-9);
        }
        assert!(!comps[0].high && comps[0].touches_border);
        assert_eq!(comps[0].area + ring.0 + hole.0 + dot.0 + 4 * 4, dw * dh);
        assert!(
            comps
                .iter()
                .any(|c| c.high && c.touches_border && c.area == 16)
        );
        let classes: Vec<bool> = comps.iter().map(|c| c.high).collect();
        assert_eq!(classes, [false, true, false, true, true]);
    }
}
