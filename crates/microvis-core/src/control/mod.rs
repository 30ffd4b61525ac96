//! Control: the incremental PI law (paper eq. 15) and the fixed-rate loop clock.
//!
//! - [`pi`]: [`IncrementalPi`], allocation-free, up to [`MAX_DOF`] axes.
//! - [`adaptive`]: [`AdaptiveGain`], ViSP's `vpAdaptiveGain` law of the error's size.
//! - [`ticker`]: the absolute-deadline schedule, its overrun policies, the monotonic clock and
//!   the lateness statistics shared by both loop kinds.
//! - [`continuous`]: the continuous visual servo's tick (frames, features, error, PI) on a
//!   [`PeriodicThread`], without Python.
//! - [`periodic`]: a pure-Rust loop on its own OS thread that reports each tick through a
//!   bounded channel (drop-and-count when full), for loops that must not touch Python.

pub mod adaptive;
pub mod continuous;
pub mod periodic;
pub mod pi;
pub mod ticker;

pub use adaptive::AdaptiveGain;
pub use periodic::{PeriodicConfig, PeriodicThread, Received};
pub use pi::{IncrementalPi, Limit, MAX_DOF};
pub use ticker::{
    Clock, LoopClock, MonotonicClock, Overrun, Plan, Schedule, StatsSnapshot, Tick, TickStats,
};
