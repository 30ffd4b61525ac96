//! Image features: sub-pixel edges, end-face ellipses, side-view lines and edges, focus, and the
//! 16-element feature vector (paper eq. 11).

pub mod edges;
pub mod ellipse;
pub mod ellipse_track;
pub mod face_finish;
pub mod focus;
pub mod line;
pub mod locate;
pub mod noise_scale;
pub mod occluder;
pub mod side_view;
pub mod vector;

/// Tracking: a result that lies further than this fraction of the band half-width from the band's
/// prediction is measured again in a band around itself. An edge near or past the band's side is
/// probed with part of its profile cut off, which pulls the fit without losing it: a part moving
/// 4-5 px between frames (4 px bands) moved an end-face centre by 1.06 px, turned a near-circle's
/// axes by 2.6 rad and a silhouette line by 0.07 px, while the bands still found every edge.
/// Within 3 px nothing is cut: tracked without re-centring, a 180 x 140 px ellipse moved 0.5-4 px
/// is as close to the truth as re-centred or full-frame fits (centre and axes RMS 0.0023-0.0043
/// px each way over 30 noisy frames a move, and within 0.0015 px of the full-frame fit on
/// noise-free ones), and so are a side view's lines and end edges moved 2.5 and 3.5 px (paired
/// over 60-100 frames: no difference beyond 1.3 standard errors). Re-centring from 1 px on, it
/// re-measured three quarters of a servo's frames for nothing (the tracking benches' 0.5-3 px
/// steps), at twice the time.
pub(crate) const RECENTRE_FRACTION: f64 = 0.75;
/// Most re-centred band passes per tracked update; a result still moving after them is lost.
pub(crate) const MAX_RECENTRES: usize = 2;

/// The median of `values` (the upper one of an even count), which it reorders.
pub(crate) fn median(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}
