//! Mapping of kernel errors to Python exceptions.

use elasticwarp_core::Error;
use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::PyErr;

/// ValueError for bad arguments, MemoryError for failed allocations, RuntimeError otherwise.
pub fn to_py(error: Error) -> PyErr {
    match error {
        Error::InvalidArgument { .. } => PyValueError::new_err(error.to_string()),
        Error::Allocation { .. } => PyMemoryError::new_err(error.to_string()),
        Error::ThreadPool(_) => PyRuntimeError::new_err(error.to_string()),
    }
}
