//! Image features: sub-pixel edges, end-face ellipses, side-view lines and edges, focus, and the
//! 16-element feature vector (paper eq. 11).

pub mod edges;
pub mod ellipse;
pub mod ellipse_track;
pub mod focus;
pub mod line;
pub mod locate;
pub mod noise_scale;
pub mod occluder;
pub mod side_view;
pub mod vector;

/// Tracking: a result that lies further than this fraction of the band half-width from the band's
/// prediction is measured again in a band around itself. An edge near the band's side is probed
/// with part of its profile cut off, which pulls the fit without losing it: a part moving 4-5 px
/// between frames (4 px bands) moved an end-face centre by 1.06 px, turned a near-circle's axes by
/// 2.6 rad and a silhouette line by 0.07 px, while the bands still found every edge.
pub(crate) const RECENTRE_FRACTION: f64 = 0.25;
/// Most re-centred band passes per tracked update; a result still moving after them is lost.
pub(crate) const MAX_RECENTRES: usize = 2;
