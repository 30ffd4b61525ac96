//! Bindings of the realistic renderer (`render::realistic`): argument conversion only. The
//! keywords are `render_shapes`' (taken by the shared [`ShapesArgs`]) plus the effects below.

use microvis_core::render::realistic::{Effects, FaceTexture};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{Keywords, ShapesArgs, fixed_vector, matrix_f64};
use crate::errors::Result;
use crate::render::to_numpy;

/// `render_shapes` plus face texture, vignetting, sensor dust and hot pixels (see the stub).
#[pyfunction]
#[pyo3(signature = (width, height, shapes, *, background, **options))]
fn render_realistic<'py>(
    py: Python<'py>,
    width: i64,
    height: i64,
    shapes: &Bound<'py, PyAny>,
    background: f64,
    options: Option<&Bound<'py, PyDict>>,
) -> Result<Bound<'py, PyAny>> {
    let mut kw = Keywords::new("render_realistic", options)?;
    let scene = ShapesArgs::take(width, height, shapes, background, &mut kw)?;
    let effects = take_effects(&mut kw)?;
    kw.finish()?;
    let r = py.detach(|| scene.render(Some(&effects)))?;
    to_numpy(py, r)
}

/// The effects' keywords (defaults in the stub).
fn take_effects(kw: &mut Keywords<'_>) -> Result<Effects> {
    let face: Option<Bound<'_, PyAny>> = kw.take("face", None)?;
    let marks: (f64, f64) = kw.take("marks", (0.0, 3.0))?;
    let mottle = kw.take("mottle", 0.0)?;
    let highlight: (f64, f64, f64, f64) = kw.take("highlight", (0.0, 0.0, 0.3, 0.0))?;
    let texture_seed = kw.take("texture_seed", 0)?;
    let face = face
        .map(|f| -> PyResult<FaceTexture> {
            Ok(FaceTexture {
                ellipse: fixed_vector::<5>("face", &f)?,
                marks_amplitude: marks.0,
                marks_period_px: marks.1,
                mottle_amplitude: mottle,
                highlight: [highlight.0, highlight.1, highlight.2, highlight.3],
                seed: texture_seed,
            })
        })
        .transpose()?;
    let sensor_dust = match kw.take::<Option<Bound<'_, PyAny>>>("sensor_dust", None)? {
        None => Vec::new(),
        Some(d) => {
            let m = matrix_f64("sensor_dust", &d)?;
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
    Ok(Effects {
        face,
        vignetting: kw.take("vignetting", 0.0)?,
        sensor_dust,
        hot_pixel_fraction: kw.take("hot_pixel_fraction", 0.0)?,
        hot_level: kw.take("hot_level", 255.0)?,
        sensor_seed: kw.take("sensor_seed", 0)?,
    })
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_realistic, m)?)
}
