//! Mapping of kernel errors to Python exceptions.

use std::panic::{catch_unwind, AssertUnwindSafe};

use elasticwarp_core::{Error, Result};
use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyValueError};
use pyo3::{PyErr, PyResult, Python};

/// ValueError for bad arguments, MemoryError for failed allocations, RuntimeError otherwise.
pub fn to_py(error: Error) -> PyErr {
    match error {
        Error::InvalidArgument { .. } => PyValueError::new_err(error.to_string()),
        Error::Allocation { .. } => PyMemoryError::new_err(error.to_string()),
        Error::ThreadPool(_) => PyRuntimeError::new_err(error.to_string()),
    }
}

/// Runs a kernel with the GIL released. A panic (a bug in the kernels, never an input error)
/// becomes a RuntimeError naming it instead of a PanicException.
pub fn detached<T: Send>(py: Python<'_>, kernel: impl FnOnce() -> Result<T> + Send) -> PyResult<T> {
    match py.detach(|| catch_unwind(AssertUnwindSafe(kernel))) {
        Ok(result) => result.map_err(to_py),
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            Err(PyRuntimeError::new_err(format!(
                "elasticwarp internal error (please report it): {message}"
            )))
        }
    }
}
