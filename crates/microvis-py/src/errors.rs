//! Maps core errors onto Python exceptions. The core's error type is foreign here (orphan rule),
//! so conversion goes through `to_pyerr`.

use microvis_core::CoreError;
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    microvis_rs,
    FeatureNotFound,
    PyRuntimeError,
    "An image measurement found nothing to measure; the message says what was missing."
);

pub fn to_pyerr(err: CoreError) -> PyErr {
    match err {
        CoreError::FeatureNotFound(_) => FeatureNotFound::new_err(err.to_string()),
        CoreError::NotConverged(_) => PyRuntimeError::new_err(err.to_string()),
        CoreError::Shape { .. } | CoreError::NonFinite { .. } | CoreError::Value { .. } => {
            PyValueError::new_err(err.to_string())
        }
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("FeatureNotFound", m.py().get_type::<FeatureNotFound>())
}
