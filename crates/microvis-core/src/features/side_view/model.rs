//! The model of the side view: options, results, and the geometry the passes work around.

use super::*;

/// +1 when the grey level rises going out of the part (a dark part), -1 for a bright one.
pub(super) fn outward_sign(polarity: Polarity) -> f64 {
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

impl SideView {
    /// This result moved on by `ratio` times its change since `before` (lines, end edges and
    /// their centre): where a steady motion puts the side view one or more frames later. The
    /// lines' angles change through [`wrap_angle`], so a canonical flip does not throw them off.
    pub fn extrapolated(&self, before: &SideView, ratio: f64) -> SideView {
        let on = |now: f64, then: f64| now + ratio * (now - then);
        let mut next = *self;
        for (line, old) in next.lines.iter_mut().zip(&before.lines) {
            line.rho = on(line.rho, old.rho);
            line.alpha = wrap_angle(line.alpha + ratio * wrap_angle(line.alpha - old.alpha));
        }
        for (edge, old) in next.edges.iter_mut().zip(&before.edges) {
            edge.x = on(edge.x, old.x);
            edge.y = on(edge.y, old.y);
        }
        next.x0 = on(self.x0, before.x0);
        next.y0 = on(self.y0, before.y0);
        next
    }
}

/// A view with the full-image coordinates of its first pixel.
pub(super) struct Frame<'a, T> {
    pub(super) view: ImageView<'a, T>,
    pub(super) x0: isize,
    pub(super) y0: isize,
}

impl<T: Pixel> Frame<'_, T> {
    /// Grey level at full-image `(x, y)`; the caller keeps inside [`Self::range`].
    #[inline]
    pub(super) fn at(&self, x: isize, y: isize) -> f32 {
        self.view
            .get((x - self.x0) as usize, (y - self.y0) as usize)
            .to_f32()
    }

    /// Full-image row `y` as a slice of the view's pixels (index `x - self.x0`).
    #[inline]
    pub(super) fn row(&self, y: isize) -> &[T] {
        self.view.row((y - self.y0) as usize)
    }

    /// Half-open full-image range of coordinate `axis` (0 = x, 1 = y).
    pub(super) fn range(&self, axis: usize) -> (isize, isize) {
        if axis == 0 {
            (self.x0, self.x0 + self.view.width() as isize)
        } else {
            (self.y0, self.y0 + self.view.height() as isize)
        }
    }
}

/// The predicted silhouette: mid-line frame, half-width, end positions and bulges.
#[derive(Clone, Copy, Debug)]
pub(super) struct Geometry {
    pub(super) lines: [Line; 2],
    /// A point on the mid-line near the part's centre.
    pub(super) centre: [f64; 2],
    /// End positions along the axis from `centre` (`ends[0] < ends[1]`).
    pub(super) ends: [f64; 2],
    /// The end faces' semi-axis along the axis (the same for both: parallel equal circles).
    pub(super) bulge: f64,
    pub(super) polarity: Polarity,
    pub(super) sigma_g: f64,
    pub(super) contrast: f64,
}

impl Geometry {
    pub(super) fn from_side_view(sv: &SideView) -> Self {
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
pub(super) fn axis_direction(line: &Line) -> [f64; 2] {
    [line.alpha.sin(), -line.alpha.cos()]
}
