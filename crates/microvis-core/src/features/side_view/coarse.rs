//! Coarse detection: the silhouette's first guess from grey-level moments.

use super::*;

pub(super) struct Coarse {
    pub(super) geometry: Geometry,
    pub(super) search_px: f64,
}

/// Finds the silhouette from a subsampled image: Otsu threshold, polarity from the border,
/// then the foreground's moments give centre, axis, length and width of the strip.
pub(super) fn coarse_silhouette<T: Pixel>(
    frame: &Frame<'_, T>,
    polarity: Polarity,
) -> CoreResult<Coarse> {
    let (w, h) = (frame.view.width(), frame.view.height());
    if w < 16 || h < 16 {
        return Err(CoreError::shape(
            "image",
            "at least 16x16 pixels for a side view",
            format!("{h}x{w}"),
        ));
    }
    let step = ((w * h) as f64 / 250_000.0).sqrt().round().max(1.0) as usize;
    let sample = |c: usize, r: usize| frame.view.get(c, r).to_f32();
    let (mut vmin, mut vmax) = (f32::INFINITY, f32::NEG_INFINITY);
    let (mut n_total, mut n_max, mut n_zero) = (0usize, 0usize, 0usize);
    for r in (0..h).step_by(step) {
        for c in (0..w).step_by(step) {
            let v = sample(c, r);
            vmin = vmin.min(v);
            vmax = vmax.max(v);
            n_total += 1;
            n_max += usize::from(v >= T::MAX);
            n_zero += usize::from(v <= 0.0);
        }
    }
    if n_max as f64 > 0.95 * n_total as f64 {
        return Err(CoreError::FeatureNotFound(
            "side view: image is saturated".into(),
        ));
    }
    if n_zero as f64 > 0.95 * n_total as f64 {
        return Err(CoreError::FeatureNotFound(
            "side view: image is blank (black)".into(),
        ));
    }
    if vmax - vmin < 1.0 {
        return Err(CoreError::FeatureNotFound(
            "side view: image is constant, no silhouette".into(),
        ));
    }
    // Otsu on a 256-bin histogram of the value range.
    pub(super) const BINS: usize = 256;
    let scale = (BINS - 1) as f32 / (vmax - vmin);
    let mut hist = [0f64; BINS];
    for r in (0..h).step_by(step) {
        for c in (0..w).step_by(step) {
            hist[((sample(c, r) - vmin) * scale) as usize] += 1.0;
        }
    }
    let total: f64 = hist.iter().sum();
    let sum_all: f64 = hist.iter().enumerate().map(|(i, n)| i as f64 * n).sum();
    let (mut w0, mut s0, mut best) = (0.0, 0.0, (f64::NEG_INFINITY, 0usize, 0.0, 0.0));
    for (i, &n) in hist.iter().enumerate().take(BINS - 1) {
        w0 += n;
        s0 += i as f64 * n;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (sum_all - s0) / w1);
        let between = w0 * w1 * (m0 - m1).powi(2);
        if between > best.0 {
            best = (between, i, m0, m1);
        }
    }
    let to_grey = |bin: f64| vmin as f64 + bin / scale as f64;
    let threshold = to_grey(best.1 as f64 + 1.0) as f32;
    let contrast = to_grey(best.3) - to_grey(best.2);
    // Noise from horizontal neighbour differences (robust to the edges by the median).
    let mut diffs: Vec<f32> = Vec::with_capacity(n_total);
    for r in (0..h).step_by(step) {
        for c in (0..w - 1).step_by(step) {
            diffs.push((sample(c + 1, r) - sample(c, r)).abs());
        }
    }
    let mid = diffs.len() / 2;
    let noise = 1.4826 * f64::from(*diffs.select_nth_unstable_by(mid, f32::total_cmp).1)
        / std::f64::consts::SQRT_2;
    if contrast < (8.0 * noise).max(4.0) {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: no silhouette (grey-level contrast {contrast:.1} against noise {noise:.1})"
        )));
    }
    // The background is what covers the image border.
    let mut border_bright = 0usize;
    let mut border_total = 0usize;
    let border = |c: usize, r: usize| r == 0 || c == 0 || r + step >= h || c + step >= w;
    for r in (0..h).step_by(step) {
        for c in (0..w).step_by(step) {
            if border(c, r) {
                border_total += 1;
                border_bright += usize::from(sample(c, r) > threshold);
            }
        }
    }
    let polarity = match polarity {
        Polarity::Any if 2 * border_bright >= border_total => Polarity::Dark,
        Polarity::Any => Polarity::Bright,
        given => given,
    };
    let is_part = |v: f32| (polarity == Polarity::Bright) == (v > threshold);
    let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    let mut on_border = 0usize;
    for r in (0..h).step_by(step) {
        for c in (0..w).step_by(step) {
            if is_part(sample(c, r)) {
                let (x, y) = (c as f64, r as f64);
                n += 1.0;
                sx += x;
                sy += y;
                sxx += x * x;
                sxy += x * y;
                syy += y * y;
                on_border += usize::from(border(c, r));
            }
        }
    }
    let area = n * (step * step) as f64;
    if area < 64.0 || n < 16.0 {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: no target ({area:.0} px of {polarity:?} part)"
        )));
    }
    if on_border > 2.max(border_total / 500) {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: target cut by the image border ({on_border} border samples on the part)"
        )));
    }
    let (mx, my) = (sx / n, sy / n);
    let (cxx, cxy, cyy) = (sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my);
    let phi = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let half_diff = (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
    let (l1, l2) = (0.5 * (cxx + cyy) + half_diff, 0.5 * (cxx + cyy) - half_diff);
    // A uniform strip of length L and width W has variances L^2/12 and W^2/12.
    let (length, width) = ((12.0 * l1).sqrt(), (12.0 * l2.max(0.0)).sqrt());
    if length < 1.2 * width {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: silhouette not elongated (length {length:.1} px, width {width:.1} px)"
        )));
    }
    let fill = area / (length * width);
    if !(0.75..=1.25).contains(&fill) {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: foreground is not a single strip-shaped silhouette (fill {fill:.2})"
        )));
    }
    let centre = [mx + frame.x0 as f64, my + frame.y0 as f64];
    let dir = [phi.cos(), phi.sin()];
    let normal = [-dir[1], dir[0]];
    let side = |s: f64| {
        let p = [
            centre[0] + s * 0.5 * width * normal[0],
            centre[1] + s * 0.5 * width * normal[1],
        ];
        Line::new(
            p[0] * normal[0] + p[1] * normal[1],
            normal[1].atan2(normal[0]),
        )
    };
    let mut lines = [side(-1.0)?, side(1.0)?];
    if lines[1].rho < lines[0].rho {
        lines.swap(0, 1);
    }
    Ok(Coarse {
        geometry: Geometry {
            lines,
            centre,
            ends: [-0.5 * length, 0.5 * length],
            bulge: 0.0,
            polarity,
            sigma_g: DEFAULT_SIGMA_G,
            contrast,
        },
        search_px: 4.0 + 2.0 * step as f64,
    })
}
