//! Conversion of Python arguments into core types, with errors that name the argument.

use nalgebra::DMatrix;
use numpy::{PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods, ToPyArray};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

/// A float64 matrix from any 2-D array-like of real numbers; NaN and infinity are refused.
pub fn matrix_f64(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<DMatrix<f64>> {
    // Fast path: a float64 ndarray is read in place (any strides).
    if let Ok(view) = obj.extract::<PyReadonlyArray2<'_, f64>>() {
        let a = view.as_array();
        let m = DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]]);
        return finite_matrix(what, m);
    }
    let np = obj.py().import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyTypeError::new_err(format!("{what}: expected a 2-D array of numbers ({e})"))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u" | "b") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a real numeric array, got dtype {dtype}"
        )));
    }
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    if ndim != 2 {
        let shape = arr.getattr("shape")?.str()?.to_string();
        return Err(PyValueError::new_err(format!(
            "{what}: expected a 2-D array, got shape {shape}"
        )));
    }
    let arr = np.call_method1("ascontiguousarray", (arr, "float64"))?;
    let view: PyReadonlyArray2<'_, f64> = arr.extract()?;
    let (rows, cols) = (view.shape()[0], view.shape()[1]);
    let data = view
        .as_slice()
        .map_err(|e| PyValueError::new_err(format!("{what}: {e}")))?;
    finite_matrix(what, DMatrix::from_row_slice(rows, cols, data))
}

fn finite_matrix(what: &str, m: DMatrix<f64>) -> PyResult<DMatrix<f64>> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(m)
    } else {
        Err(PyValueError::new_err(format!(
            "{what}: contains NaN or infinity"
        )))
    }
}

/// A float64 vector from any 1-D array-like of real numbers; NaN and infinity are refused.
pub fn vector_f64(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    if let Ok(view) = obj.extract::<PyReadonlyArray1<'_, f64>>() {
        let values: Vec<f64> = view.as_array().iter().copied().collect();
        return finite_vector(what, values);
    }
    let np = obj.py().import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyTypeError::new_err(format!("{what}: expected a 1-D array of numbers ({e})"))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u" | "b") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a real numeric array, got dtype {dtype}"
        )));
    }
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    if ndim != 1 {
        let shape = arr.getattr("shape")?.str()?.to_string();
        return Err(PyValueError::new_err(format!(
            "{what}: expected a 1-D array, got shape {shape}"
        )));
    }
    let values: Vec<f64> = np
        .call_method1("ascontiguousarray", (arr, "float64"))?
        .call_method0("tolist")?
        .extract()?;
    finite_vector(what, values)
}

fn finite_vector(what: &str, values: Vec<f64>) -> PyResult<Vec<f64>> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(values)
    } else {
        Err(PyValueError::new_err(format!(
            "{what}: contains NaN or infinity"
        )))
    }
}

/// A numpy array (row-major) holding a copy of `m`.
pub fn matrix_to_numpy<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    m.to_pyarray(py)
}
