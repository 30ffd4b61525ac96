//! Bindings of the exact-area renderer: argument conversion, GIL release, error mapping.

use microvis_core::render::{self, Finish, Output, Pixels, Rendered, Shape, TestImage};
use numpy::IntoPyArray;
use numpy::ndarray::Array2;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::convert::{matrix_f64, vector_f64};
use crate::errors::Result;

pub(crate) fn side(what: &str, v: i64) -> PyResult<usize> {
    usize::try_from(v)
        .ok()
        .filter(|&s| s > 0 && s <= render::MAX_SIDE)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "{what}: expected 1..={} pixels, got {v}",
                render::MAX_SIDE
            ))
        })
}

pub(crate) fn fixed_vector<const N: usize>(
    what: &str,
    obj: &Bound<'_, PyAny>,
) -> PyResult<[f64; N]> {
    let v = vector_f64(what, obj)?;
    <[f64; N]>::try_from(v.as_slice()).map_err(|_| {
        PyValueError::new_err(format!("{what}: expected {N} numbers, got {}", v.len()))
    })
}

/// `(xc, yc, a, b, theta)` from a 5-sequence or from an object with those attributes.
fn ellipse_arg(obj: &Bound<'_, PyAny>) -> Result<[f64; 5]> {
    let names = ["xc", "yc", "a", "b", "theta"];
    if names.iter().all(|n| obj.hasattr(*n).unwrap_or(false)) {
        let mut out = [0.0; 5];
        for (o, n) in out.iter_mut().zip(names) {
            *o = obj.getattr(n)?.extract()?;
        }
        return Ok(out);
    }
    Ok(fixed_vector::<5>("ellipse", obj)?)
}

/// The gradient and the output type, the two options that need converting.
pub(crate) fn gradient_and_output(
    gradient: Option<&Bound<'_, PyAny>>,
    bits: u32,
    float_output: bool,
) -> Result<([f64; 2], Output)> {
    let gradient = match gradient {
        Some(g) => fixed_vector::<2>("gradient", g)?,
        None => [0.0, 0.0],
    };
    let output = if float_output {
        Output::Float
    } else {
        Output::from_bits(bits)?
    };
    Ok((gradient, output))
}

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
#[pyo3(signature = (width, height, ellipse, *, inside=200.0, outside=50.0, blur_sigma=1.5,
    noise_sigma=0.0, gradient=None, seed=0, bits=8, rim_irregularity=0.0, float_output=false))]
#[expect(clippy::too_many_arguments)]
fn render_ellipse_image<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    ellipse: &Bound<'py, PyAny>,
    inside: f64,
    outside: f64,
    blur_sigma: f64,
    noise_sigma: f64,
    gradient: Option<&Bound<'py, PyAny>>,
    seed: u64,
    bits: u32,
    rim_irregularity: f64,
    float_output: bool,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let e = ellipse_arg(ellipse)?;
    let (gradient, output) = gradient_and_output(gradient, bits, float_output)?;
    let opts = TestImage {
        inside,
        outside,
        blur_sigma,
        noise_sigma,
        gradient,
        seed,
        output,
    };
    let r = py.detach(|| render::render_ellipse_image(w, h, e, rim_irregularity, &opts))?;
    to_numpy(py, r)
}

/// A filled simple polygon on a uniform background, with exact pixel-area coverage.
#[pyfunction]
#[pyo3(signature = (width, height, vertices, *, inside=200.0, outside=50.0, blur_sigma=1.5,
    noise_sigma=0.0, gradient=None, seed=0, bits=8, float_output=false))]
#[expect(clippy::too_many_arguments)]
fn render_polygon_image<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    vertices: &Bound<'py, PyAny>,
    inside: f64,
    outside: f64,
    blur_sigma: f64,
    noise_sigma: f64,
    gradient: Option<&Bound<'py, PyAny>>,
    seed: u64,
    bits: u32,
    float_output: bool,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let m = matrix_f64("vertices", vertices)?;
    if m.ncols() != 2 {
        return Err(PyValueError::new_err(format!(
            "vertices: expected an n x 2 array of (x, y), got {} x {}",
            m.nrows(),
            m.ncols()
        ))
        .into());
    }
    let verts: Vec<[f64; 2]> = m.row_iter().map(|r| [r[0], r[1]]).collect();
    let (gradient, output) = gradient_and_output(gradient, bits, float_output)?;
    let opts = TestImage {
        inside,
        outside,
        blur_sigma,
        noise_sigma,
        gradient,
        seed,
        output,
    };
    let r = py.detach(|| render::render_polygon_image(w, h, &verts, &opts))?;
    to_numpy(py, r)
}

/// One `(value, geometry)` entry of `shapes`: a 5-sequence is an ellipse, an n x 2 array a polygon.
pub(crate) fn shape_arg(item: &Bound<'_, PyAny>) -> Result<(f64, Shape)> {
    let (value, geometry): (f64, Bound<'_, PyAny>) = item.extract().map_err(|_| {
        PyTypeError::new_err("shapes: expected a sequence of (value, ellipse or vertices) pairs")
    })?;
    let ndim: usize = item
        .py()
        .import("numpy")?
        .call_method1("ndim", (&geometry,))?
        .extract()?;
    if ndim == 2 {
        let m = matrix_f64("shapes", &geometry)?;
        if m.ncols() != 2 {
            return Err(PyValueError::new_err(format!(
                "shapes: polygon vertices must be n x 2, got {} x {}",
                m.nrows(),
                m.ncols()
            ))
            .into());
        }
        Ok((
            value,
            Shape::Polygon(m.row_iter().map(|r| [r[0], r[1]]).collect()),
        ))
    } else {
        Ok((value, Shape::Ellipse(ellipse_arg(&geometry)?)))
    }
}

/// Several shapes painted in order over a background, blurred, with read and shot noise.
#[pyfunction]
#[pyo3(signature = (width, height, shapes, *, background, blur_sigma=0.0, noise_sigma=0.0,
    shot_gain=0.0, gradient=None, seed=0, bits=8, float_output=false))]
#[expect(clippy::too_many_arguments)]
fn render_shapes<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    shapes: &Bound<'py, PyAny>,
    background: f64,
    blur_sigma: f64,
    noise_sigma: f64,
    shot_gain: f64,
    gradient: Option<&Bound<'py, PyAny>>,
    seed: u64,
    bits: u32,
    float_output: bool,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let shapes = shapes
        .try_iter()
        .map_err(|_| PyTypeError::new_err("shapes: expected a sequence of (value, geometry)"))?
        .map(|item| shape_arg(&item?))
        .collect::<Result<Vec<_>>>()?;
    let (gradient, output) = gradient_and_output(gradient, bits, float_output)?;
    let finish = Finish {
        gradient,
        read_noise: noise_sigma,
        shot_gain,
        output,
        seed,
    };
    let r = py.detach(|| render::render_shapes(w, h, background, &shapes, blur_sigma, &finish))?;
    to_numpy(py, r)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_shapes, m)?)?;
    m.add_function(wrap_pyfunction!(render_ellipse_image, m)?)?;
    m.add_function(wrap_pyfunction!(render_polygon_image, m)?)?;
    Ok(())
}
