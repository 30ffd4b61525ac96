//! microvis-core: the pure-Rust core of microvis_rs (no Python in here).
//!
//! - [`linalg`]: pseudo-inverse, condition number, Jacobian estimation, homographies.
//! - [`control`]: the incremental PI law and the fixed-rate loop clock.
//! - [`features`]: sub-pixel edges, ellipses, lines, the 16-element feature vector.
//! - [`motion`]: the hexapod's motion law (jerk-limited profiles, the servo's response).
//! - [`render`]: exact pixel-area rendering of the simulated microscopes.

pub mod control;
pub mod error;
pub mod features;
pub mod image;
pub mod linalg;
pub mod motion;
pub mod render;

pub use error::{CoreError, CoreResult};
