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
use crate::features::ellipse_track::roi_view;
use crate::features::line::{Line, LineScratch, fit_line_reusing, wrap_angle};
use crate::features::locate::Polarity;
use crate::image::{ImageView, Pixel};
use nalgebra::{Matrix3, Vector3};

/// +1 when the grey level rises going out of the part (a dark part), -1 for a bright one.
fn outward_sign(polarity: Polarity) -> f64 {
    if polarity == Polarity::Bright {
        -1.0
    } else {
        1.0
    }
}

#[derive(Clone, Copy, Debug)]
pub struct SideViewOptions {
    /// `Any`: decided from the image (the background is what surrounds the part).
    pub polarity: Polarity,
    /// Optical blur sigma of the edges in px; None: estimated from the image.
    pub blur_sigma: Option<f64>,
    /// Half-width in px of the bands searched around the previous result when tracking.
    pub range_px: f64,
}

impl Default for SideViewOptions {
    fn default() -> Self {
        Self {
            polarity: Polarity::Any,
            blur_sigma: None,
            range_px: 4.0,
        }
    }
}

/// One end edge: the centre of the end face's image on the mid-line, with its statistics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndEdge {
    pub x: f64,
    pub y: f64,
    pub std_x: f64,
    pub std_y: f64,
    /// Number of edge points used.
    pub points: usize,
    pub rms_px: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SideView {
    pub lines: [Line; 2],
    pub edges: [EndEdge; 2],
    pub x0: f64,
    pub y0: f64,
    pub std_x0: f64,
    pub std_y0: f64,
    /// Semi-axis of the end faces' thin ellipses along the cylinder axis, px (0: flat ends).
    pub bulge: f64,
    pub polarity: Polarity,
    /// Optical blur sigma of the edges used for the edge windows, px.
    pub blur: f64,
    /// Grey-level step between part and background.
    pub contrast: f64,
    /// True when this result came from tracking the previous one (no full-frame search).
    pub tracked: bool,
}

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
        let mut predicted = Geometry::from_side_view(prev);
        if options.polarity != Polarity::Any {
            predicted.polarity = options.polarity;
        }
        if let Some(b) = options.blur_sigma {
            predicted.sigma_g = profile_sigma(b);
        }
        if let Ok(mut found) = measure(&frame, &predicted, options.range_px, false, scratch) {
            found.tracked = true;
            return Ok(found);
        }
    }
    detect(&frame, options, scratch)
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

/// The centroid iteration stops once a step is below this (far below the noise of one point).
const CENTROID_TOLERANCE_PX: f64 = 1e-5;
/// A Newton step below this leaves an error of about its square (quadratic convergence).
const NEWTON_FINAL_STEP_PX: f64 = 1e-3;
const MAX_CENTROID_ITERATIONS: usize = 6;

/// `x.floor()` as an integer, without the libm call (x is a pixel coordinate, far from overflow).
#[inline]
fn floor(x: f64) -> isize {
    let i = x as isize;
    if (i as f64) > x { i - 1 } else { i }
}

/// Sigma of the first-difference profile of an edge with optical blur `blur`: the pixel box and
/// the differencing each add a variance of 1/12.
fn profile_sigma(blur: f64) -> f64 {
    (blur * blur + 1.0 / 6.0).sqrt()
}

/// A view with the full-image coordinates of its first pixel.
struct Frame<'a, T> {
    view: ImageView<'a, T>,
    x0: isize,
    y0: isize,
}

impl<T: Pixel> Frame<'_, T> {
    /// Grey level at full-image `(x, y)`; the caller keeps inside [`Self::range`].
    #[inline]
    fn at(&self, x: isize, y: isize) -> f32 {
        self.view
            .get((x - self.x0) as usize, (y - self.y0) as usize)
            .to_f32()
    }

    /// Full-image row `y` as a slice of the view's pixels (index `x - self.x0`).
    #[inline]
    fn row(&self, y: isize) -> &[T] {
        self.view.row((y - self.y0) as usize)
    }

    /// Half-open full-image range of coordinate `axis` (0 = x, 1 = y).
    fn range(&self, axis: usize) -> (isize, isize) {
        if axis == 0 {
            (self.x0, self.x0 + self.view.width() as isize)
        } else {
            (self.y0, self.y0 + self.view.height() as isize)
        }
    }
}

/// The predicted silhouette: mid-line frame, half-width, end positions and bulges.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    lines: [Line; 2],
    /// A point on the mid-line near the part's centre.
    centre: [f64; 2],
    /// End positions along the axis from `centre` (`ends[0] < ends[1]`).
    ends: [f64; 2],
    /// The end faces' semi-axis along the axis (the same for both: parallel equal circles).
    bulge: f64,
    polarity: Polarity,
    sigma_g: f64,
    contrast: f64,
}

impl Geometry {
    fn from_side_view(sv: &SideView) -> Self {
        let centre = [sv.x0, sv.y0];
        let u = axis_direction(&sv.lines[0]);
        let t = |e: &EndEdge| (e.x - centre[0]) * u[0] + (e.y - centre[1]) * u[1];
        Self {
            lines: sv.lines,
            centre,
            ends: [t(&sv.edges[0]), t(&sv.edges[1])],
            bulge: sv.bulge,
            polarity: sv.polarity,
            sigma_g: profile_sigma(sv.blur),
            contrast: sv.contrast,
        }
    }
}

/// The canonical axis direction `(sin a0, -cos a0)` of the pair whose first line is `line`.
fn axis_direction(line: &Line) -> [f64; 2] {
    [line.alpha.sin(), -line.alpha.cos()]
}

/// The triweight window `(1 - (x/R)^2)^3` of the edge centroid and its convergence factor.
#[derive(Clone, Copy, Debug)]
struct Window {
    radius: f64,
    inv_radius: f64,
    /// Share of the offset that one centroid step leaves (for a Gaussian profile): `1 - kappa`
    /// is the expected slope of the centroid offset against the window position.
    kappa: f64,
}

impl Window {
    fn for_sigma(sigma_g: f64) -> Self {
        let sigma_w = (1.5 * sigma_g).max(1.2);
        Self {
            radius: 3.0 * sigma_w,
            inv_radius: 1.0 / (3.0 * sigma_w),
            kappa: sigma_g * sigma_g / (sigma_g * sigma_g + sigma_w * sigma_w),
        }
    }

    /// The weight at `x` and its derivative.
    #[inline]
    fn weight_slope(&self, x: f64) -> (f64, f64) {
        let q = x * self.inv_radius;
        let s = 1.0 - q * q;
        if s > 0.0 {
            let s2 = s * s;
            (s2 * s, -6.0 * q * s2 * self.inv_radius)
        } else {
            (0.0, 0.0)
        }
    }

    /// The sigma of the profile from its windowed second moment (Gaussian approximation).
    fn sigma_from_moment(&self, m2: f64) -> Option<f64> {
        let sw2 = (self.radius / 3.0).powi(2);
        (m2 > 0.0 && m2 < 0.9 * sw2).then(|| (m2 * sw2 / (sw2 - m2)).sqrt())
    }
}

/// One edge located on a profile.
struct ProfileEdge {
    /// Sub-pixel position along the profile axis (full-image coordinate).
    pos: f64,
    /// Grey-level step across the window (expected sign made positive).
    step: f64,
    /// Windowed second moment and weight sum, for estimating the blur.
    m2_num: f64,
    weight: f64,
}

/// A reusable profile buffer: sign-corrected first differences at positions `start + i + 0.5`.
#[derive(Debug, Default)]
struct Profile {
    diffs: Vec<f64>,
}

impl Profile {
    /// Finds the edge on the profile along `axis` (0: along x, i.e. a row; 1: along y) at the
    /// fixed other coordinate `fixed`, within `predicted +- search`, rising by `sign`.
    #[allow(clippy::too_many_arguments)]
    fn locate<T: Pixel>(
        &mut self,
        frame: &Frame<'_, T>,
        axis: usize,
        fixed: isize,
        predicted: f64,
        search: f64,
        sign: f64,
        window: &Window,
        min_step: f64,
    ) -> Option<ProfileEdge> {
        let reach = search + window.radius + 1.0;
        let start = floor(predicted - reach);
        let end = floor(predicted + reach) + 1;
        let (lo, hi) = frame.range(axis);
        let (flo, fhi) = frame.range(1 - axis);
        if start < lo || end >= hi || fixed < flo || fixed >= fhi {
            return None;
        }
        self.diffs.clear();
        if axis == 0 {
            let row = frame.row(fixed);
            let base = start - frame.x0;
            let mut prev = row[base as usize].to_f32();
            for &p in &row[base as usize + 1..=(end - frame.x0) as usize] {
                let cur = p.to_f32();
                self.diffs.push(sign * f64::from(cur - prev));
                prev = cur;
            }
        } else {
            let mut prev = frame.at(fixed, start);
            for i in start + 1..=end {
                let cur = frame.at(fixed, i);
                self.diffs.push(sign * f64::from(cur - prev));
                prev = cur;
            }
        }
        let n = self.diffs.len();
        // Coarse peak: largest 3-sample sum of differences inside the search band.
        let first = (floor(predicted - search - 0.5) + 1 - start).max(1) as usize;
        let last = ((floor(predicted + search - 0.5) - start) as usize).min(n - 2);
        let mut best = (f64::NEG_INFINITY, first);
        for i in first..=last {
            let s = self.diffs[i - 1] + self.diffs[i] + self.diffs[i + 1];
            if s > best.0 {
                best = (s, i);
            }
        }
        let origin = start as f64 + 0.5;
        // Start from the parabola through the peak: the centroid iteration then needs 1-3 steps.
        let (dm, d0, dp) = (
            self.diffs[best.1 - 1],
            self.diffs[best.1],
            self.diffs[best.1 + 1],
        );
        let curvature = dm - 2.0 * d0 + dp;
        let offset = if curvature < 0.0 {
            (0.5 * (dm - dp) / curvature).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let mut pos = origin + best.1 as f64 + offset;
        // Indices of the differences within the window around `pos`.
        let span = |pos: f64| {
            let a = (floor(pos - origin - window.radius) + 1).max(0) as usize;
            let b = (floor(pos - origin + window.radius) as usize).min(n - 1);
            (a, b)
        };
        let step_of = |pos: f64| -> f64 {
            let (a, b) = span(pos);
            self.diffs[a..=b].iter().sum()
        };
        if step_of(pos) < min_step {
            return None;
        }
        // Newton's method on the windowed centroid's offset from the window centre (the same
        // fixed point as plain centroid iteration, reached in ~3 steps instead of 6+).
        let (mut m1, mut m2, mut wsum) = (0.0, 0.0, 0.0);
        for _ in 0..MAX_CENTROID_ITERATIONS {
            let (a, b) = span(pos);
            (m1, m2, wsum) = (0.0, 0.0, 0.0);
            // Derivatives of m1 and wsum with respect to pos (x = sample - pos).
            let (mut dm1, mut dwsum) = (0.0, 0.0);
            let mut x = origin + a as f64 - pos;
            for d in &self.diffs[a..=b] {
                let (w, slope) = window.weight_slope(x);
                let (wd, sd) = (w * d, slope * d);
                wsum += wd;
                m1 += wd * x;
                m2 += wd * x * x;
                dwsum -= sd;
                dm1 -= sd * x + wd;
                x += 1.0;
            }
            if wsum <= 0.0 {
                return None;
            }
            let offset = m1 / wsum;
            let slope = (dm1 - offset * dwsum) / wsum;
            // Where the slope is implausible (far from the Gaussian profile's), a plain step.
            let expected = 1.0 - window.kappa;
            let newton = (-slope / expected - 1.0).abs() < 0.5;
            let shift = if newton {
                -offset / slope
            } else {
                offset / expected
            };
            pos += shift;
            if (pos - predicted).abs() > search + 1.0 {
                return None;
            }
            if shift.abs() < CENTROID_TOLERANCE_PX || (newton && shift.abs() < NEWTON_FINAL_STEP_PX)
            {
                break;
            }
        }
        Some(ProfileEdge {
            pos,
            step: step_of(pos),
            m2_num: m2 - m1 * m1 / wsum,
            weight: wsum,
        })
    }
}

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

#[allow(clippy::too_many_arguments)]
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
    for q in (q_first..=q_last).step_by(step) {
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
#[allow(clippy::too_many_arguments)]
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
        for q in (q_first..=q_last).step_by(step) {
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

/// Per-sample buffers of [`fit_end_curves`].
#[derive(Debug, Default)]
struct EndFitScratch {
    weights: Vec<f64>,
    residuals: Vec<f64>,
    abs: Vec<f64>,
}

struct EndCurveFit {
    centres: [f64; 2],
    bulge: f64,
    var_centres: [f64; 2],
    inliers: [usize; 2],
    rms: f64,
}

/// Robust (Tukey IRLS, MAD scale) linear least squares for `(c0, c1, b)` in
/// `e = c_k + b shape(v)`, from `(k, shape(v), e)` samples.
fn fit_end_curves(samples: &[(usize, f64, f64)], scratch: &mut EndFitScratch) -> EndCurveFit {
    let EndFitScratch {
        weights,
        residuals,
        abs,
    } = scratch;
    for buffer in [&mut *weights, &mut *residuals, &mut *abs] {
        buffer.clear();
        buffer.resize(samples.len(), 1.0);
    }
    let mut result = EndCurveFit {
        centres: [0.0; 2],
        bulge: 0.0,
        var_centres: [f64::INFINITY; 2],
        inliers: [0; 2],
        rms: 0.0,
    };
    for iteration in 0..10 {
        let mut normal = Matrix3::<f64>::zeros();
        let mut rhs = Vector3::<f64>::zeros();
        for (&(k, shape, e), &w) in samples.iter().zip(weights.iter()) {
            let mut a = Vector3::zeros();
            a[k] = 1.0;
            a[2] = shape;
            normal += w * a * a.transpose();
            rhs += w * e * a;
        }
        // A degenerate bulge (all points at one offset) is pinned to 0 by a tiny ridge.
        normal[(2, 2)] += 1e-9 * (normal[(0, 0)] + normal[(1, 1)]);
        let Some(inv) = normal.try_inverse() else {
            break;
        };
        let x = inv * rhs;
        let (mut ss, mut sw, mut counts) = (0.0, 0.0, [0usize; 2]);
        for ((&(k, shape, e), &w), r) in
            samples.iter().zip(weights.iter()).zip(residuals.iter_mut())
        {
            *r = e - x[k] - x[2] * shape;
            if w > 0.0 {
                ss += w * *r * *r;
                sw += w;
                counts[k] += 1;
            }
        }
        let n = (counts[0] + counts[1]) as f64;
        // Residual variance per unit weight (IRLS estimate), scaled for 3 fitted parameters.
        let sigma2 = ss / sw * n / (n - 3.0).max(1.0);
        let converged = iteration > 0 && (x[0] - result.centres[0]).abs() < 1e-7;
        result = EndCurveFit {
            centres: [x[0], x[1]],
            bulge: x[2],
            var_centres: [sigma2 * inv[(0, 0)] * sw / n, sigma2 * inv[(1, 1)] * sw / n],
            inliers: counts,
            rms: (ss / sw).sqrt(),
        };
        if converged {
            break;
        }
        for (a, r) in abs.iter_mut().zip(residuals.iter()) {
            *a = r.abs();
        }
        let mid = abs.len() / 2;
        let scale = 1.4826 * *abs.select_nth_unstable_by(mid, f64::total_cmp).1;
        let cutoff = 4.685 * scale.max(1e-3);
        for (w, r) in weights.iter_mut().zip(residuals.iter()) {
            let q = r / cutoff;
            *w = if q.abs() < 1.0 {
                (1.0 - q * q).powi(2)
            } else {
                0.0
            };
        }
    }
    result
}

struct Coarse {
    geometry: Geometry,
    search_px: f64,
}

/// Finds the silhouette from a subsampled image: Otsu threshold, polarity from the border,
/// then the foreground's moments give centre, axis, length and width of the strip.
fn coarse_silhouette<T: Pixel>(frame: &Frame<'_, T>, polarity: Polarity) -> CoreResult<Coarse> {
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
    const BINS: usize = 256;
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
