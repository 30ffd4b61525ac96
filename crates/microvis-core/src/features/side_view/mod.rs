//! Microscope 2's view of the cylinder's side: the two silhouette lines and the two end edges.
//!
//! **Model.** Under the (near-)affine microscope the side of the cylinder images as a strip
//! between two parallel silhouette lines; each end face, a circle perpendicular to the axis,
//! images as a thin ellipse centred on the mid-line, with one semi-axis `w` (half the strip
//! width) across the axis and the other, the *bulge* `b >= 0`, along it. The silhouette shows the
//! outer half of that ellipse: at offset `v` from the mid-line the end edge lies at
//! `e(v) = c + b sqrt(1 - (v / w)^2)` along the axis. The **end-edge centre** is the ellipse
//! centre `c` on the mid-line, i.e. the projection of the end-face centre; for a flat end
//! (`b = 0`) it is the middle of the end edge.
//!
//! **Edge points.** Every edge point comes from a 1-D profile along a pixel row or column
//! (whichever crosses the edge more steeply), so no interpolation is needed. Its position is the
//! centroid of the profile's first differences weighted by a triweight window that is iterated
//! to sit centred on the edge: a fixed point at the centre of any symmetric blurred step,
//! whatever the blur (Gaussian or defocus disc) and the pixel integration, with near-optimal
//! noise averaging and no bias from a linear illumination ramp (its constant slope has zero
//! first moment in a centred window).
//!
//! **Canonical order.** `lines[0]` is the line nearer the image origin (smaller `rho`, see
//! [`super::line`]). The axis direction is `u = (sin a0, -cos a0)` with `a0 = lines[0].alpha`
//! (pointing right for a horizontal cylinder, up for a vertical one) and `edges[0]` is the end
//! met first going along `u`. Both follow the part continuously as it moves and turns.
//!
//! **Tracking.** Given the previous result only narrow bands around its lines and ends are read
//! (memory and time proportional to the contour, not the frame); on loss (too few edge points,
//! poor fit) the full-frame detection runs instead and `tracked` is false.

use crate::error::{CoreError, CoreResult};
use crate::features::line::{Line, LineScratch, fit_line_reusing, wrap_angle};
use crate::features::locate::Polarity;
use crate::features::{MAX_RECENTRES, RECENTRE_FRACTION};
use crate::image::roi_view;
use crate::image::{ImageView, Pixel};
use nalgebra::{Matrix3, Vector3};

mod coarse;
mod end_curves;
mod model;
mod profile;

use coarse::*;
use end_curves::*;
use model::*;
pub use model::{EndEdge, SideView, SideViewOptions};
use profile::*;

/// Measures the side view in `image` (optionally within `roi`); with `previous`, tracks it.
/// `roi = [x, y, width, height]`; coordinates are always those of the full image.
pub fn fit_side_view<T: Pixel>(
    image: &ImageView<'_, T>,
    roi: Option<[usize; 4]>,
    options: &SideViewOptions,
    previous: Option<&SideView>,
) -> CoreResult<SideView> {
    fit_side_view_reusing(
        image,
        roi,
        options,
        previous,
        &mut SideViewScratch::default(),
    )
}

/// Reusable buffers of the side-view measurement ([`fit_side_view_reusing`]).
#[derive(Debug, Default)]
pub struct SideViewScratch {
    profile: Profile,
    /// One silhouette line's edge points and robust weights.
    points: Vec<[f64; 2]>,
    weights: Vec<f64>,
    line: LineScratch,
    /// The end edges' `(end, shape(v), offset)` samples and their fit's buffers.
    samples: Vec<(usize, f64, f64)>,
    end_fit: EndFitScratch,
}

/// [`fit_side_view`] with caller-owned buffers: tracking then allocates nothing once they have
/// grown (a full-frame search still allocates its coarse pass).
pub fn fit_side_view_reusing<T: Pixel>(
    image: &ImageView<'_, T>,
    roi: Option<[usize; 4]>,
    options: &SideViewOptions,
    previous: Option<&SideView>,
    scratch: &mut SideViewScratch,
) -> CoreResult<SideView> {
    if let Some(blur) = options.blur_sigma
        && !(blur.is_finite() && (0.0..=20.0).contains(&blur))
    {
        return Err(CoreError::value(
            "blur_sigma",
            format!("expected None or a blur in [0, 20] px, got {blur}"),
        ));
    }
    if !(options.range_px.is_finite() && options.range_px >= 1.0 && options.range_px <= 100.0) {
        return Err(CoreError::value(
            "range_px",
            format!("expected a band of 1..100 px, got {}", options.range_px),
        ));
    }
    let (view, x0, y0) = roi_view(image, roi)?;
    let frame = Frame {
        view,
        x0: x0 as isize,
        y0: y0 as isize,
    };
    if let Some(prev) = previous {
        let mut reference = *prev;
        for _ in 0..=MAX_RECENTRES {
            let mut predicted = Geometry::from_side_view(&reference);
            if options.polarity != Polarity::Any {
                predicted.polarity = options.polarity;
            }
            if let Some(b) = options.blur_sigma {
                predicted.sigma_g = profile_sigma(b);
            }
            let Ok(mut found) = measure(&frame, &predicted, options.range_px, false, scratch)
            else {
                break;
            };
            if displacement(&found, &reference) > RECENTRE_FRACTION * options.range_px {
                reference = found;
                continue;
            }
            found.tracked = true;
            return Ok(found);
        }
    }
    detect(&frame, options, scratch)
}

/// How far the side view's edges moved from `from` to `to`, px: the largest shift of a silhouette
/// line at either end edge, or of an end edge.
fn displacement(to: &SideView, from: &SideView) -> f64 {
    let across =
        |line: &Line, e: &EndEdge| e.x * line.alpha.cos() + e.y * line.alpha.sin() - line.rho;
    let lines = to.lines.iter().zip(&from.lines).flat_map(|(new, old)| {
        from.edges
            .iter()
            .map(move |e| (across(new, e) - across(old, e)).abs())
    });
    let edges = to
        .edges
        .iter()
        .zip(&from.edges)
        .map(|(new, old)| (new.x - old.x).hypot(new.y - old.y));
    lines.chain(edges).fold(0.0, f64::max)
}

/// Full-frame detection: coarse silhouette from grey-level moments, then two refinement passes.
fn detect<T: Pixel>(
    frame: &Frame<'_, T>,
    options: &SideViewOptions,
    scratch: &mut SideViewScratch,
) -> CoreResult<SideView> {
    let coarse = coarse_silhouette(frame, options.polarity)?;
    let mut geometry = coarse.geometry;
    geometry.sigma_g = options.blur_sigma.map_or(DEFAULT_SIGMA_G, profile_sigma);
    let first = measure(
        frame,
        &geometry,
        coarse.search_px,
        options.blur_sigma.is_none(),
        scratch,
    )?;
    let mut geometry = Geometry::from_side_view(&first);
    if options.blur_sigma.is_none() {
        geometry.sigma_g = profile_sigma(first.blur);
    }
    measure(frame, &geometry, REFINE_SEARCH_PX, false, scratch)
}

/// Profile sigma guessed before the blur is known: wide enough for defocus up to ~4 px.
const DEFAULT_SIGMA_G: f64 = 3.0;
/// The first pass is accurate to a fraction of a pixel; the second only re-centres the windows.
const REFINE_SEARCH_PX: f64 = 2.0;
/// Least share of a silhouette line's sites that must yield an edge point.
const MIN_SITE_SHARE: f64 = 0.5;
const MIN_LINE_POINTS: usize = 10;
/// Sites per silhouette line and per end edge at most: bounds the tracking time on large parts,
/// whose errors then stay a few thousandths of a pixel (lines) and a few hundredths (ends).
const MAX_LINE_SITES: usize = 512;
const MAX_END_SITES: usize = 256;
const MIN_END_POINTS: usize = 5;
/// Silhouette lines of a cylinder are parallel under an affine camera.
const MAX_LINE_ANGLE_RAD: f64 = 0.05;

/// Measures both lines, then both ends, around `geometry`.
fn measure<T: Pixel>(
    frame: &Frame<'_, T>,
    geometry: &Geometry,
    search: f64,
    estimate_blur: bool,
    scratch: &mut SideViewScratch,
) -> CoreResult<SideView> {
    let window = Window::for_sigma(geometry.sigma_g);
    let min_step = 0.4 * geometry.contrast;
    let u = axis_direction(&geometry.lines[0]);
    // Column/row profiles of a line within ~3 sigma of an end edge see the end's blur too.
    let margin = geometry.bulge + 3.0 * geometry.sigma_g + 1.5;
    let t_range = (geometry.ends[0] + margin, geometry.ends[1] - margin);
    let mut blur_moments = (0.0, 0.0);
    let mut steps = (0.0, 0usize);
    let measured = geometry.lines.map(|line| {
        measure_line(
            frame,
            &line,
            geometry,
            u,
            t_range,
            search,
            &window,
            min_step,
            scratch,
            &mut blur_moments,
            &mut steps,
        )
    });
    let mut lines = match measured {
        [Ok(a), Ok(b)] => [a, b],
        _ => {
            let found = measured.iter().filter(|m| m.is_ok()).count();
            let failures: Vec<&str> = measured
                .iter()
                .filter_map(|m| m.as_ref().err().map(String::as_str))
                .collect();
            return Err(CoreError::FeatureNotFound(format!(
                "side view: found {found} silhouette line{}, need 2 ({})",
                if found == 1 { "" } else { "s" },
                failures.join("; ")
            )));
        }
    };
    if lines[1].rho < lines[0].rho {
        lines.swap(0, 1);
    }
    let [n0x, n0y] = lines[0].normal();
    let [n1x, n1y] = lines[1].normal();
    let angle = wrap_angle(lines[0].alpha - lines[1].alpha)
        .abs()
        .min(wrap_angle(lines[0].alpha - lines[1].alpha + std::f64::consts::PI).abs());
    if angle > MAX_LINE_ANGLE_RAD {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: silhouette lines differ in angle by {angle:.3} rad, not a cylinder side"
        )));
    }
    let blur = if estimate_blur {
        window
            .sigma_from_moment(blur_moments.0 / blur_moments.1.max(f64::MIN_POSITIVE))
            .map_or(geometry.sigma_g, |s| s)
    } else {
        geometry.sigma_g
    };
    let blur = (blur * blur - 1.0 / 6.0).max(0.0).sqrt();
    let contrast = if steps.1 > 0 {
        steps.0 / steps.1 as f64
    } else {
        geometry.contrast
    };

    // Mid-line frame from the measured lines.
    let same = if n0x * n1x + n0y * n1y >= 0.0 {
        1.0
    } else {
        -1.0
    };
    let (nx, ny) = (n0x + same * n1x, n0y + same * n1y);
    let norm = nx.hypot(ny);
    let n = [nx / norm, ny / norm];
    let u = axis_direction(&lines[0]);
    let c = geometry.centre;
    let d0 = lines[0].distance(c[0], c[1]) * (n0x * n[0] + n0y * n[1]);
    let d1 = lines[1].distance(c[0], c[1]) * (n1x * n[0] + n1y * n[1]);
    // Offsets of the centre from each line along n; the mid-line lies halfway.
    let mid_shift = -(d0 + d1) / 2.0;
    let centre = [c[0] + mid_shift * n[0], c[1] + mid_shift * n[1]];
    let half_width = (d0 - d1).abs() / 2.0;
    if half_width < 2.0 {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: silhouette lines only {:.2} px apart",
            2.0 * half_width
        )));
    }
    let frame_geom = MidFrame {
        centre,
        u,
        n,
        half_width,
    };
    let ends = measure_ends(
        frame,
        &frame_geom,
        &lines,
        geometry,
        search,
        &window,
        min_step,
        scratch,
    )?;
    let edges = ends.edges;
    Ok(SideView {
        lines,
        edges,
        x0: 0.5 * (edges[0].x + edges[1].x),
        y0: 0.5 * (edges[0].y + edges[1].y),
        std_x0: 0.5 * edges[0].std_x.hypot(edges[1].std_x),
        std_y0: 0.5 * edges[0].std_y.hypot(edges[1].std_y),
        bulge: ends.bulge,
        polarity: geometry.polarity,
        blur,
        contrast,
        tracked: false,
    })
}

/// The first row/column from `first` on that is a multiple of `step`: thinned sites sit on a grid
/// fixed in the image, so a tracked fit samples the rows/columns a full-frame one does whatever
/// its prediction (sites thinned from the predicted end sampled the other half of a line's
/// columns after a 1 px move: 0.03 px apart on a side view whose lines scatter by 0.01 px).
fn on_grid(first: isize, step: usize) -> isize {
    let step = step as isize;
    first + (step - first.rem_euclid(step)) % step
}

#[expect(clippy::too_many_arguments)]
fn measure_line<T: Pixel>(
    frame: &Frame<'_, T>,
    line: &Line,
    geometry: &Geometry,
    u: [f64; 2],
    t_range: (f64, f64),
    search: f64,
    window: &Window,
    min_step: f64,
    scratch: &mut SideViewScratch,
    blur_moments: &mut (f64, f64),
    steps: &mut (f64, usize),
) -> Result<Line, String> {
    let SideViewScratch {
        profile,
        points,
        weights,
        line: line_scratch,
        ..
    } = scratch;
    let [nx, ny] = line.normal();
    // Profiles run along the pixel axis closest to the line's normal.
    let axis = if ny.abs() >= nx.abs() { 1 } else { 0 };
    let (n_along, n_fixed) = if axis == 1 { (ny, nx) } else { (nx, ny) };
    let c = geometry.centre;
    let inside = line.distance(c[0], c[1]);
    // Going along +axis moves outward when the normal's component points away from the centre.
    let outward = -inside.signum() * n_along.signum();
    let sign = outward * outward_sign(geometry.polarity);
    // Sites are the rows/columns q whose crossing with the line lies in t_range; t is linear in
    // q, so that range of q is computed, not searched (time and memory follow the contour).
    let t_at = |q: f64| {
        let along = (line.rho - q * n_fixed) / n_along;
        let p = if axis == 1 { [q, along] } else { [along, q] };
        (p[0] - c[0]) * u[0] + (p[1] - c[1]) * u[1]
    };
    let slope = t_at(1.0) - t_at(0.0);
    let (lo, hi) = frame.range(1 - axis);
    let (qa, qb) = (
        (t_range.0 - t_at(0.0)) / slope,
        (t_range.1 - t_at(0.0)) / slope,
    );
    let q_first = (floor(qa.min(qb)) + 1).max(lo);
    let q_last = floor(qa.max(qb)).min(hi - 1);
    // Evenly thinned to at most MAX_LINE_SITES sites (long lines are far inside the goal).
    let span = (q_last - q_first + 1).max(0) as usize;
    let step = span.div_ceil(MAX_LINE_SITES).max(1);
    points.clear();
    let mut sites = 0usize;
    for q in (on_grid(q_first, step)..=q_last).step_by(step) {
        let along = (line.rho - q as f64 * n_fixed) / n_along;
        let p = if axis == 1 {
            [q as f64, along]
        } else {
            [along, q as f64]
        };
        let t = (p[0] - c[0]) * u[0] + (p[1] - c[1]) * u[1];
        if t < t_range.0 || t > t_range.1 {
            continue;
        }
        sites += 1;
        if let Some(e) = profile.locate(frame, axis, q, along, search, sign, window, min_step) {
            blur_moments.0 += e.m2_num;
            blur_moments.1 += e.weight;
            steps.0 += e.step;
            steps.1 += 1;
            points.push(if axis == 1 {
                [q as f64, e.pos]
            } else {
                [e.pos, q as f64]
            });
        }
    }
    if points.len() < MIN_LINE_POINTS || (points.len() as f64) < MIN_SITE_SHARE * sites as f64 {
        return Err(format!(
            "{} edge points on {} sites near rho={:.1}",
            points.len(),
            sites,
            line.rho
        ));
    }
    weights.clear();
    weights.resize(points.len(), 1.0);
    let fit = fit_line_reusing(points, weights, true, line_scratch).map_err(|e| e.to_string())?;
    if (fit.inliers as f64) < MIN_SITE_SHARE * points.len() as f64 {
        return Err(format!(
            "only {} of {} edge points on a line near rho={:.1}",
            fit.inliers,
            points.len(),
            line.rho
        ));
    }
    Ok(fit)
}

/// The measured mid-line frame: centre on the mid-line, axis `u`, normal `n`, half-width.
struct MidFrame {
    centre: [f64; 2],
    u: [f64; 2],
    n: [f64; 2],
    half_width: f64,
}

struct Ends {
    edges: [EndEdge; 2],
    bulge: f64,
}

/// Edge points on both end edges, then one robust fit of `e = c_k + b sqrt(1 - (v/w)^2)` with
/// the bulge `b` shared by both ends (equal parallel circles image as equal ellipses).
#[expect(clippy::too_many_arguments)]
fn measure_ends<T: Pixel>(
    frame: &Frame<'_, T>,
    mid: &MidFrame,
    lines: &[Line; 2],
    geometry: &Geometry,
    search: f64,
    window: &Window,
    min_step: f64,
    scratch: &mut SideViewScratch,
) -> CoreResult<Ends> {
    let SideViewScratch {
        profile,
        samples,
        end_fit,
        ..
    } = scratch;
    let (u, n, c, w) = (mid.u, mid.n, mid.centre, mid.half_width);
    // Profiles run along the pixel axis closest to the cylinder axis.
    let axis = if u[0].abs() >= u[1].abs() { 0 } else { 1 };
    let fixed_axis = 1 - axis;
    // Rows/columns within ~3 sigma of a silhouette line see that line's blur too.
    let v_max = w - 3.0 * geometry.sigma_g - 1.0;
    if v_max < 2.0 {
        return Err(CoreError::FeatureNotFound(format!(
            "side view: strip of {:.1} px too narrow for the end edges",
            2.0 * w
        )));
    }
    let shape = |v: f64| (1.0 - (v / w).powi(2)).max(0.0).sqrt();
    let (lo, hi) = frame.range(fixed_axis);
    // (end, shape(v), outward offset from the predicted end) per edge point.
    samples.clear();
    let mut counts = [0usize; 2];
    let step = (2.0 * v_max / MAX_END_SITES as f64).ceil().max(1.0) as usize;
    for (k, count) in counts.iter_mut().enumerate() {
        let out = if k == 0 { -1.0 } else { 1.0 };
        let t_end = geometry.ends[k];
        let sign = (out * u[axis]).signum() * outward_sign(geometry.polarity);
        // Rows/columns within reach of the end: |v| <= w plus the bulge's shift of t.
        let reach = (w + geometry.bulge.abs() + 1.0) * (1.0 + u[fixed_axis].abs());
        let q_mid = c[fixed_axis] + t_end * u[fixed_axis];
        let q_first = floor(q_mid - reach).max(lo);
        let q_last = (floor(q_mid + reach) + 1).min(hi - 1);
        for q in (on_grid(q_first, step)..=q_last).step_by(step) {
            // Solve centre + t u + v n = q on the fixed axis, t following the predicted curve.
            let mut t = t_end;
            let mut v = (q as f64 - c[fixed_axis] - t * u[fixed_axis]) / n[fixed_axis];
            if v.abs() > w {
                continue;
            }
            for _ in 0..2 {
                t = t_end + out * geometry.bulge * shape(v);
                v = (q as f64 - c[fixed_axis] - t * u[fixed_axis]) / n[fixed_axis];
            }
            if v.abs() > v_max {
                continue;
            }
            let along = c[axis] + t * u[axis] + v * n[axis];
            if let Some(e) = profile.locate(frame, axis, q, along, search, sign, window, min_step) {
                let mut p = [0.0; 2];
                p[axis] = e.pos;
                p[fixed_axis] = q as f64;
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let v = dx * n[0] + dy * n[1];
                samples.push((k, shape(v), out * (dx * u[0] + dy * u[1] - t_end)));
                *count += 1;
            }
        }
    }
    for (k, &count) in counts.iter().enumerate() {
        if count < MIN_END_POINTS {
            return Err(CoreError::FeatureNotFound(format!(
                "side view: {} end edge not found ({count} edge points)",
                if k == 0 { "first" } else { "second" }
            )));
        }
    }
    let fit = fit_end_curves(samples, end_fit);
    // Across the axis a centre inherits the mid-line's uncertainty at that point.
    let var_line = |l: &Line, p: [f64; 2]| {
        let lever = -p[0] * l.alpha.sin() + p[1] * l.alpha.cos();
        l.std_rho.powi(2) - 2.0 * lever * l.cov_rho_alpha + lever * lever * l.std_alpha.powi(2)
    };
    let edge = |k: usize| {
        let out = if k == 0 { -1.0 } else { 1.0 };
        let t = geometry.ends[k] + out * fit.centres[k];
        let p = [c[0] + t * u[0], c[1] + t * u[1]];
        let var_n = 0.25 * (var_line(&lines[0], p) + var_line(&lines[1], p)).max(0.0);
        let var_u = fit.var_centres[k];
        EndEdge {
            x: p[0],
            y: p[1],
            std_x: (u[0] * u[0] * var_u + n[0] * n[0] * var_n).sqrt(),
            std_y: (u[1] * u[1] * var_u + n[1] * n[1] * var_n).sqrt(),
            points: fit.inliers[k],
            rms_px: fit.rms,
        }
    };
    Ok(Ends {
        edges: [edge(0), edge(1)],
        bulge: fit.bulge,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rectangle of the given corners' geometry, rendered by exact-ish supersampling (16x16)
    /// then box-blurred: enough to check the pipeline end to end (the Python tests use the
    /// exact renderer).
    fn strip_image(
        w: usize,
        h: usize,
        centre: [f64; 2],
        angle: f64,
        len: f64,
        width: f64,
    ) -> Vec<u8> {
        let (ux, uy) = (angle.cos(), angle.sin());
        let ss = 16;
        let mut img = vec![0u8; w * h];
        for r in 0..h {
            for c in 0..w {
                let mut inside = 0;
                for i in 0..ss {
                    for j in 0..ss {
                        let x = c as f64 - 0.5 + (j as f64 + 0.5) / ss as f64 - centre[0];
                        let y = r as f64 - 0.5 + (i as f64 + 0.5) / ss as f64 - centre[1];
                        let t = x * ux + y * uy;
                        let v = -x * uy + y * ux;
                        if t.abs() <= len / 2.0 && v.abs() <= width / 2.0 {
                            inside += 1;
                        }
                    }
                }
                let f = inside as f64 / (ss * ss) as f64;
                img[r * w + c] = (200.0 - 150.0 * f).round() as u8;
            }
        }
        img
    }

    #[test]
    fn finds_a_rotated_strip_and_tracks_it() {
        let (w, h) = (200, 120);
        let (centre, angle) = ([100.3, 60.7], 0.02);
        let data = strip_image(w, h, centre, angle, 140.0, 50.0);
        let img = ImageView::contiguous(&data, w, h).unwrap();
        let sv = fit_side_view(&img, None, &SideViewOptions::default(), None).unwrap();
        assert_eq!(sv.polarity, Polarity::Dark);
        assert!(!sv.tracked);
        // Expected lines: centre +- 25 along the normal (-sin, cos).
        let n = [-angle.sin(), angle.cos()];
        for (line, s) in sv.lines.iter().zip([-1.0, 1.0]) {
            let p = [centre[0] + s * 25.0 * n[0], centre[1] + s * 25.0 * n[1]];
            assert!(line.distance(p[0], p[1]).abs() < 0.05, "{line:?}");
            assert!((wrap_angle(line.alpha - (angle + std::f64::consts::FRAC_PI_2))).abs() < 1e-3);
        }
        assert!(
            (sv.x0 - centre[0]).abs() < 0.1 && (sv.y0 - centre[1]).abs() < 0.1,
            "{sv:?}"
        );
        // Edge 0 is first along u = (sin a0, -cos a0) = +x for this horizontal strip.
        assert!(sv.edges[0].x < sv.edges[1].x);
        assert!((sv.edges[1].x - sv.edges[0].x - 140.0).abs() < 0.2);
        let tracked = fit_side_view(&img, None, &SideViewOptions::default(), Some(&sv)).unwrap();
        assert!(tracked.tracked);
        assert!((tracked.x0 - sv.x0).abs() < 1e-3);
    }

    #[test]
    fn constant_and_cut_images_are_not_found() {
        let data = vec![90u8; 100 * 80];
        let img = ImageView::contiguous(&data, 100, 80).unwrap();
        let err = fit_side_view(&img, None, &SideViewOptions::default(), None).unwrap_err();
        assert!(err.to_string().contains("constant"), "{err}");
        let data = strip_image(200, 120, [20.0, 60.0], 0.0, 140.0, 50.0);
        let img = ImageView::contiguous(&data, 200, 120).unwrap();
        let err = fit_side_view(&img, None, &SideViewOptions::default(), None).unwrap_err();
        assert!(err.to_string().contains("border"), "{err}");
    }
}
