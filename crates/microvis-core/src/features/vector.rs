//! The 16-element feature vector of paper eq. 11 from the three microscope images:
//! `[x1, y1, a1, b1, theta1, x2, y2, a2, b2, theta2, rho1, alpha1, rho2, alpha2, x0, y0]`,
//! the end-face ellipses of microscopes 1 and 3, then microscope 2's silhouette lines and the
//! centre of its two end edges (see docs/conventions.md), with per-feature standard deviations.
//!
//! [`FeatureTracker`] keeps the three trackers warm (the control loop's path: narrow bands only,
//! nothing proportional to the frame); [`measure_features`] is the one-shot form, tracking from
//! a previous result when given one. The three views are measured concurrently on scoped
//! threads when `parallel` is set.

use crate::error::{CoreError, CoreResult};
use crate::features::ellipse_track::{EllipseMeasurement, EllipseParams, EllipseTracker};
use crate::features::side_view::{
    SideView, SideViewOptions, SideViewScratch, fit_side_view_reusing,
};
use crate::image::ImageView;

pub const FEATURE_NAMES: [&str; 16] = [
    "x1", "y1", "a1", "b1", "theta1", "x2", "y2", "a2", "b2", "theta2", "rho1", "alpha1", "rho2",
    "alpha2", "x0", "y0",
];

/// An 8- or 16-bit mono image.
#[derive(Clone, Copy, Debug)]
pub enum AnyImage<'a> {
    U8(ImageView<'a, u8>),
    U16(ImageView<'a, u16>),
}

/// The features of one set of three images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Features {
    /// End-face ellipses of microscopes 1 and 3.
    pub ellipses: [EllipseMeasurement; 2],
    /// Microscope 2's side view (lines and both end-edge centres).
    pub side: SideView,
    /// Per view (1, 2, 3): searched over the whole frame (start, reset or loss), not tracked.
    pub reacquired: [bool; 3],
}

impl Features {
    /// The feature vector in docs/conventions.md order.
    pub fn vector(&self) -> [f64; 16] {
        let mut s = [0.0; 16];
        for (k, m) in self.ellipses.iter().enumerate() {
            s[5 * k..5 * k + 5].copy_from_slice(&m.fit.ellipse.to_array());
        }
        let [l0, l1] = self.side.lines;
        s[10..].copy_from_slice(&[
            l0.rho,
            l0.alpha,
            l1.rho,
            l1.alpha,
            self.side.x0,
            self.side.y0,
        ]);
        s
    }

    /// Standard deviations of [`Self::vector`] from the image noise.
    pub fn std(&self) -> [f64; 16] {
        let mut s = [0.0; 16];
        for (k, m) in self.ellipses.iter().enumerate() {
            s[5 * k..5 * k + 5].copy_from_slice(&m.fit.std);
        }
        let [l0, l1] = self.side.lines;
        s[10..].copy_from_slice(&[
            l0.std_rho,
            l0.std_alpha,
            l1.std_rho,
            l1.std_alpha,
            self.side.std_x0,
            self.side.std_y0,
        ]);
        s
    }

    /// The bias bounds of [`Self::vector`]: the end-face ellipses' `bias_bound` (a rim with a
    /// gap), zeros for the side view.
    pub fn bias_bound(&self) -> [f64; 16] {
        let mut s = [0.0; 16];
        for (k, m) in self.ellipses.iter().enumerate() {
            s[5 * k..5 * k + 5].copy_from_slice(&m.fit.bias_bound);
        }
        s
    }
}

/// How the three views are measured.
#[derive(Clone, Copy, Debug)]
pub struct FeatureOptions {
    /// Microscopes 1 and 3 (end faces).
    pub ellipse: [EllipseParams; 2],
    /// Microscope 2 (side view); its `range_px` is the side view's tracking band.
    pub side: SideViewOptions,
    /// ROIs `[x, y, width, height]` of views 1, 2, 3.
    pub rois: [Option<[usize; 4]>; 3],
    /// Tracking band half-width of the ellipses, px.
    pub ellipse_range_px: f64,
    /// Measure the three views on concurrent threads.
    pub parallel: bool,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self {
            ellipse: [EllipseParams::default(); 2],
            side: SideViewOptions::default(),
            rois: [None; 3],
            ellipse_range_px: 4.0,
            parallel: true,
        }
    }
}

/// Names the view an error came from.
fn in_view(view: usize, err: CoreError) -> CoreError {
    let what = match view {
        1 => "microscope 1 (end face)",
        2 => "microscope 2 (side view)",
        _ => "microscope 3 (end face)",
    };
    match err {
        CoreError::FeatureNotFound(msg) => CoreError::FeatureNotFound(format!("{what}: {msg}")),
        CoreError::NotConverged(msg) => CoreError::NotConverged(format!("{what}: {msg}")),
        CoreError::Shape {
            what: w,
            expected,
            got,
        } => CoreError::Shape {
            what: format!("img{view} ({w})"),
            expected,
            got,
        },
        CoreError::NonFinite { what: w } => CoreError::NonFinite {
            what: format!("img{view} ({w})"),
        },
        CoreError::Value { what: w, reason } => CoreError::Value {
            what: format!("img{view} ({w})"),
            reason,
        },
    }
}

fn update_ellipse(
    tracker: &mut EllipseTracker,
    image: &AnyImage<'_>,
) -> CoreResult<(EllipseMeasurement, bool)> {
    match image {
        AnyImage::U8(v) => tracker.update(v),
        AnyImage::U16(v) => tracker.update(v),
    }
}

/// The most frame intervals [`FeatureTracker::update_at`] extrapolates the motion over: beyond,
/// the bands go where the last result was.
const MAX_EXTRAPOLATION: f64 = 2.0;

/// Keeps the three views tracked from one update to the next.
pub struct FeatureTracker {
    ellipses: [EllipseTracker; 2],
    side_options: SideViewOptions,
    side_roi: Option<[usize; 4]>,
    side: Option<SideView>,
    side_scratch: SideViewScratch,
    parallel: bool,
    /// The last two results of [`Self::update_at`] with their times (ns), newest last.
    timed: [Option<(i64, Features)>; 2],
}

impl FeatureTracker {
    pub fn new(options: &FeatureOptions) -> CoreResult<Self> {
        let tracker = |k: usize, view: usize| {
            EllipseTracker::new(
                options.ellipse[k],
                options.rois[view - 1],
                Some(options.ellipse_range_px),
            )
            .map_err(|e| in_view(view, e))
        };
        Ok(Self {
            ellipses: [tracker(0, 1)?, tracker(1, 3)?],
            side_options: options.side,
            side_roi: options.rois[1],
            side: None,
            side_scratch: SideViewScratch::default(),
            parallel: options.parallel,
            timed: [None, None],
        })
    }

    /// Forgets all three targets: the next update searches the whole frames.
    pub fn reset(&mut self) {
        for t in &mut self.ellipses {
            t.reset();
        }
        self.side = None;
        self.timed = [None, None];
    }

    /// [`Self::update`] of images exposed at `time_ns`, with the bands placed where the last two
    /// results of this call, extrapolated at constant velocity, put the targets then (at most
    /// `MAX_EXTRAPOLATION` frame intervals ahead). A part moving steadily by more than the band
    /// between frames (a continuous servo's platform at speed) stays tracked instead of being
    /// searched for over the whole frames every time.
    pub fn update_at(&mut self, images: [&AnyImage<'_>; 3], time_ns: i64) -> CoreResult<Features> {
        if let [Some((t0, before)), Some((t1, last))] = &self.timed
            && t1 > t0
            && time_ns > *t1
        {
            let ratio = ((time_ns - t1) as f64 / (t1 - t0) as f64).min(MAX_EXTRAPOLATION);
            for (tracker, (a, b)) in self
                .ellipses
                .iter_mut()
                .zip(before.ellipses.iter().zip(&last.ellipses))
            {
                let (e0, e1) = (&a.fit.ellipse, &b.fit.ellipse);
                tracker.shift_band(ratio * (e1.xc - e0.xc), ratio * (e1.yc - e0.yc));
            }
            if self.side.is_some() {
                self.side = Some(last.side.extrapolated(&before.side, ratio));
            }
        }
        let result = self.update(images);
        match &result {
            Ok(f) => self.timed = [self.timed[1], Some((time_ns, *f))],
            Err(_) => self.timed = [None, None],
        }
        result
    }

    /// Continues tracking from a known result.
    pub fn start_from(&mut self, features: &Features) -> CoreResult<()> {
        for (t, m) in self.ellipses.iter_mut().zip(&features.ellipses) {
            t.start_from(m)?;
        }
        self.side = Some(features.side);
        Ok(())
    }

    /// Measures the three views (`images[k]` from microscope `k + 1`).
    pub fn update(&mut self, images: [&AnyImage<'_>; 3]) -> CoreResult<Features> {
        let [t1, t3] = &mut self.ellipses;
        let previous = self.side.as_ref();
        let (options, roi, scratch) = (&self.side_options, self.side_roi, &mut self.side_scratch);
        let mut measure_side = || match images[1] {
            AnyImage::U8(v) => fit_side_view_reusing(v, roi, options, previous, scratch),
            AnyImage::U16(v) => fit_side_view_reusing(v, roi, options, previous, scratch),
        };
        let (e1, side, e3) = if self.parallel {
            std::thread::scope(|scope| {
                let h1 = scope.spawn(|| update_ellipse(t1, images[0]));
                let h3 = scope.spawn(|| update_ellipse(t3, images[2]));
                let side = measure_side();
                let join = |h: std::thread::ScopedJoinHandle<'_, _>| {
                    h.join().unwrap_or_else(|_| {
                        Err(CoreError::NotConverged(
                            "ellipse measurement panicked".into(),
                        ))
                    })
                };
                (join(h1), side, join(h3))
            })
        } else {
            (
                update_ellipse(t1, images[0]),
                measure_side(),
                update_ellipse(t3, images[2]),
            )
        };
        let (e1, full1) = e1.map_err(|e| in_view(1, e))?;
        let side = side.map_err(|e| in_view(2, e))?;
        let (e3, full3) = e3.map_err(|e| in_view(3, e))?;
        self.side = Some(side);
        Ok(Features {
            ellipses: [e1, e3],
            side,
            reacquired: [full1, !side.tracked, full3],
        })
    }
}

/// One-shot form of [`FeatureTracker::update`]: tracks from `previous` when given.
pub fn measure_features(
    images: [&AnyImage<'_>; 3],
    options: &FeatureOptions,
    previous: Option<&Features>,
) -> CoreResult<Features> {
    let mut tracker = FeatureTracker::new(options)?;
    if let Some(p) = previous {
        tracker.start_from(p)?;
    }
    tracker.update(images)
}
