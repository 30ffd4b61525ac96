//! Python bindings of microvis-core: argument conversion, GIL release and error mapping only.
//! Each concern registers its own functions and classes; no logic lives here.

use pyo3::prelude::*;

mod continuous;
mod control;
mod convert;
mod errors;
mod features;
mod linalg;
mod motion;
mod realistic;
mod render;
mod side_view;
mod vector;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("BUILD_PROFILE", env!("MICROVIS_PROFILE"))?;
    errors::register(m)?;
    features::register(m)?;
    side_view::register(m)?;
    vector::register(m)?;
    control::register(m)?;
    continuous::register(m)?;
    render::register(m)?;
    realistic::register(m)?;
    linalg::register(m)?;
    motion::register(m)?;
    Ok(())
}
