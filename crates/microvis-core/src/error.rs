//! The one error type of the core. The bindings map each variant to a Python exception:
//! `Shape`/`Value`/`NonFinite` -> ValueError, `FeatureNotFound` -> microvis_rs.FeatureNotFound,
//! `NotConverged` -> RuntimeError.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum CoreError {
    /// An argument has the wrong shape: `what` names the argument, `expected` says what was wanted.
    Shape {
        what: String,
        expected: String,
        got: String,
    },
    /// An argument holds NaN or infinity.
    NonFinite { what: String },
    /// An argument's value is outside what the function accepts.
    Value { what: String, reason: String },
    /// An image measurement found nothing to measure; the text says what was missing.
    FeatureNotFound(String),
    /// An iterative method did not converge in its budget.
    NotConverged(String),
}

impl CoreError {
    pub fn shape(what: &str, expected: impl Into<String>, got: impl Into<String>) -> Self {
        CoreError::Shape {
            what: what.into(),
            expected: expected.into(),
            got: got.into(),
        }
    }
    pub fn value(what: &str, reason: impl Into<String>) -> Self {
        CoreError::Value {
            what: what.into(),
            reason: reason.into(),
        }
    }
    pub fn non_finite(what: &str) -> Self {
        CoreError::NonFinite { what: what.into() }
    }
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CoreError::Shape {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected {expected}, got {got}")
            }
            CoreError::NonFinite { what } => write!(f, "{what}: contains NaN or infinity"),
            CoreError::Value { what, reason } => write!(f, "{what}: {reason}"),
            CoreError::FeatureNotFound(msg) => write!(f, "{msg}"),
            CoreError::NotConverged(msg) => write!(f, "did not converge: {msg}"),
        }
    }
}

impl std::error::Error for CoreError {}

pub type CoreResult<T> = Result<T, CoreError>;

/// Refuses a slice that holds NaN or infinity, naming the argument.
pub fn ensure_finite(what: &str, values: &[f64]) -> CoreResult<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(CoreError::non_finite(what))
    }
}
