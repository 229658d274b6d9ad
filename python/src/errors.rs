//! Rust errors as Python exceptions: every bad input is a `ValueError` whose message names
//! the env, what was expected and what was given (the Rust error types already do).

use pyo3::exceptions::PyValueError;
use pyo3::PyErr;

/// A `ValueError` with `msg`.
pub fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// An env error (unknown env, invalid action or state) as a `ValueError`.
pub fn env_error(e: skild_envs::EnvError) -> PyErr {
    value_error(e.to_string())
}
