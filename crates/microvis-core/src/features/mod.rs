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
