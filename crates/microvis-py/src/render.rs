//! Bindings of the exact-area renderer: argument conversion (`convert.rs`), GIL release, error
//! mapping. The keywords are `**options` taken by the shared extractors; the stub declares them.

use microvis_core::render::{self, Pixels, Rendered};
use numpy::IntoPyArray;
use numpy::ndarray::Array2;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{Keywords, ShapesArgs, ellipse_arg, points_xy, side, take_test_image};
use crate::errors::Result;

pub fn to_numpy<'py>(py: Python<'py>, r: Rendered) -> Result<Bound<'py, PyAny>> {
    let shape = (r.height, r.width);
    let err = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
    Ok(match r.pixels {
        Pixels::U8(v) => Array2::from_shape_vec(shape, v)
            .map_err(err)?
            .into_pyarray(py)
            .into_any(),
        Pixels::U16(v) => Array2::from_shape_vec(shape, v)
            .map_err(err)?
            .into_pyarray(py)
            .into_any(),
        Pixels::F64(v) => Array2::from_shape_vec(shape, v)
            .map_err(err)?
            .into_pyarray(py)
            .into_any(),
    })
}

/// A filled ellipse on a uniform background, with exact pixel-area coverage (see the stub).
#[pyfunction]
#[pyo3(signature = (width, height, ellipse, **options))]
fn render_ellipse_image<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    ellipse: &Bound<'py, PyAny>,
    options: Option<&Bound<'py, PyDict>>,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let e = ellipse_arg(ellipse)?;
    let mut kw = Keywords::new("render_ellipse_image", options)?;
    let rim_irregularity = kw.take("rim_irregularity", 0.0)?;
    let opts = take_test_image(&mut kw)?;
    kw.finish()?;
    let r = py.detach(|| render::render_ellipse_image(w, h, e, rim_irregularity, &opts))?;
    to_numpy(py, r)
}

/// A filled simple polygon on a uniform background, with exact pixel-area coverage.
#[pyfunction]
#[pyo3(signature = (width, height, vertices, **options))]
fn render_polygon_image<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    vertices: &Bound<'py, PyAny>,
    options: Option<&Bound<'py, PyDict>>,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let vertices = points_xy("vertices", vertices)?;
    let mut kw = Keywords::new("render_polygon_image", options)?;
    let opts = take_test_image(&mut kw)?;
    kw.finish()?;
    let r = py.detach(|| render::render_polygon_image(w, h, &vertices, &opts))?;
    to_numpy(py, r)
}

/// Several shapes painted in order over a background, blurred, with read and shot noise.
#[pyfunction]
#[pyo3(signature = (width, height, shapes, *, background, **options))]
fn render_shapes<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    shapes: &Bound<'py, PyAny>,
    background: f64,
    options: Option<&Bound<'py, PyDict>>,
) -> Result<Bound<'py, PyAny>> {
    let mut kw = Keywords::new("render_shapes", options)?;
    let scene = ShapesArgs::take(width, height, shapes, background, &mut kw)?;
    kw.finish()?;
    let r = py.detach(|| scene.render(None))?;
    to_numpy(py, r)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_shapes, m)?)?;
    m.add_function(wrap_pyfunction!(render_ellipse_image, m)?)?;
    m.add_function(wrap_pyfunction!(render_polygon_image, m)?)?;
    Ok(())
}
