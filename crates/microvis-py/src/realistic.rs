//! Bindings of the realistic renderer (`render::realistic`): argument conversion only.

use microvis_core::render::realistic::{Effects, FaceTexture, render_realistic as core_render};
use microvis_core::render::{Finish, Shape};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::convert::matrix_f64;
use crate::errors::Result;
use crate::render::{fixed_vector, gradient_and_output, shape_arg, side, to_numpy};

/// `render_shapes` plus face texture, vignetting, sensor dust and hot pixels (see the stub).
#[pyfunction]
#[pyo3(signature = (width, height, shapes, *, background, blur_sigma=0.0, noise_sigma=0.0,
    shot_gain=0.0, gradient=None, seed=0, bits=8, float_output=false, face=None,
    marks=(0.0, 3.0), mottle=0.0, highlight=(0.0, 0.0, 0.3, 0.0), texture_seed=0,
    vignetting=0.0, sensor_dust=None, hot_pixel_fraction=0.0, hot_level=255.0, sensor_seed=0))]
#[allow(clippy::too_many_arguments)]
fn render_realistic<'py>(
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
    face: Option<&Bound<'py, PyAny>>,
    marks: (f64, f64),
    mottle: f64,
    highlight: (f64, f64, f64, f64),
    texture_seed: u64,
    vignetting: f64,
    sensor_dust: Option<&Bound<'py, PyAny>>,
    hot_pixel_fraction: f64,
    hot_level: f64,
    sensor_seed: u64,
) -> Result<Bound<'py, PyAny>> {
    let (w, h) = (side("width", width)?, side("height", height)?);
    let shapes: Vec<(f64, Shape)> = shapes
        .try_iter()
        .map_err(|_| PyTypeError::new_err("shapes: expected a sequence of (value, geometry)"))?
        .map(|item| shape_arg(&item?))
        .collect::<Result<_>>()?;
    let (gradient, output) = gradient_and_output(gradient, bits, float_output)?;
    let finish = Finish {
        gradient,
        read_noise: noise_sigma,
        shot_gain,
        output,
        seed,
    };
    let face = face
        .map(|f| -> PyResult<FaceTexture> {
            Ok(FaceTexture {
                ellipse: fixed_vector::<5>("face", f)?,
                marks_amplitude: marks.0,
                marks_period_px: marks.1,
                mottle_amplitude: mottle,
                highlight: [highlight.0, highlight.1, highlight.2, highlight.3],
                seed: texture_seed,
            })
        })
        .transpose()?;
    let sensor_dust = match sensor_dust {
        None => Vec::new(),
        Some(d) => {
            let m = matrix_f64("sensor_dust", d)?;
            if m.nrows() > 0 && m.ncols() != 4 {
                return Err(PyValueError::new_err(format!(
                    "sensor_dust: expected n x 4 (x, y, sigma, attenuation), got {} x {}",
                    m.nrows(),
                    m.ncols()
                ))
                .into());
            }
            m.row_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect()
        }
    };
    let effects = Effects {
        face,
        vignetting,
        sensor_dust,
        hot_pixel_fraction,
        hot_level,
        sensor_seed,
    };
    let r = py.detach(|| core_render(w, h, background, &shapes, blur_sigma, &finish, &effects))?;
    to_numpy(py, r)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_realistic, m)?)
}
