//! The bindings' error type. The core's error is foreign here (orphan rule), so it is wrapped:
//! `?` turns a `CoreError` (or a `PyErr`) into an [`Error`], and PyO3 raises it as the Python
//! exception of its kind.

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

/// What a binding can fail with.
#[derive(Debug)]
pub enum Error {
    Core(CoreError),
    Python(PyErr),
    /// A tracker's lock was poisoned: an earlier update panicked and left it in an unknown state.
    Poisoned(&'static str),
}

/// The result of a binding.
pub type Result<T> = std::result::Result<T, Error>;

impl From<CoreError> for Error {
    fn from(err: CoreError) -> Self {
        Error::Core(err)
    }
}

impl From<PyErr> for Error {
    fn from(err: PyErr) -> Self {
        Error::Python(err)
    }
}

impl From<Error> for PyErr {
    fn from(err: Error) -> PyErr {
        match err {
            Error::Core(err @ CoreError::FeatureNotFound(_)) => {
                FeatureNotFound::new_err(err.to_string())
            }
            Error::Core(err @ CoreError::NotConverged(_)) => {
                PyRuntimeError::new_err(err.to_string())
            }
            Error::Core(
                err @ (CoreError::Shape { .. }
                | CoreError::NonFinite { .. }
                | CoreError::Value { .. }),
            ) => PyValueError::new_err(err.to_string()),
            Error::Python(err) => err,
            Error::Poisoned(what) => PyRuntimeError::new_err(format!(
                "{what}: unusable after a panic in an earlier update; create a new one"
            )),
        }
    }
}

/// Locks a tracker's state, naming the tracker if a panic poisoned it.
pub fn lock<'a, T>(
    what: &'static str,
    mutex: &'a std::sync::Mutex<T>,
) -> Result<std::sync::MutexGuard<'a, T>> {
    mutex.lock().map_err(|_| Error::Poisoned(what))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("FeatureNotFound", m.py().get_type::<FeatureNotFound>())
}
