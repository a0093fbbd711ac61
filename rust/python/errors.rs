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

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `f` attached to an embedded interpreter (the test binary is not loaded by Python).
    fn with_python<R>(f: impl for<'py> FnOnce(Python<'py>) -> R) -> R {
        Python::initialize();
        Python::attach(f)
    }

    #[test]
    fn kernel_errors_become_value_memory_and_runtime_errors() {
        with_python(|py| {
            let cases = [
                (
                    Error::invalid("sigma", "must be > 0, got -1"),
                    "sigma: must be > 0",
                ),
                (
                    Error::Allocation {
                        what: "output image",
                        bytes: 12,
                    },
                    "cannot allocate 12 bytes for output image",
                ),
                (Error::ThreadPool("no threads".into()), "no threads"),
            ];
            for (index, (error, message)) in cases.into_iter().enumerate() {
                let raised = to_py(error);
                let kinds = [
                    raised.is_instance_of::<PyValueError>(py),
                    raised.is_instance_of::<PyMemoryError>(py),
                    raised.is_instance_of::<PyRuntimeError>(py),
                ];
                let expected: Vec<bool> = (0..3).map(|k| k == index).collect();
                assert_eq!(kinds.to_vec(), expected, "{raised}");
                assert!(raised.to_string().contains(message), "{raised}");
            }
        });
    }

    #[test]
    fn detached_passes_results_and_errors_through() {
        with_python(|py| {
            assert_eq!(detached(py, || Ok(7)).unwrap(), 7);
            let refused = detached(py, || -> Result<()> { Err(Error::invalid("n", "bad")) });
            assert!(refused.unwrap_err().is_instance_of::<PyValueError>(py));
        });
    }

    #[test]
    fn a_panicking_kernel_becomes_a_runtime_error_naming_the_panic() {
        with_python(|py| {
            // A message with a runtime argument is a String payload, a literal one a &str.
            let index = std::hint::black_box(9);
            let owned = detached(py, || -> Result<()> {
                panic!("index {index} out of range")
            });
            let raised = owned.unwrap_err();
            assert!(raised.is_instance_of::<PyRuntimeError>(py));
            let text = raised.to_string();
            assert!(text.contains("internal error") && text.contains("index 9 out of range"));
            let literal = detached(py, || -> Result<()> { panic!("static message") });
            assert!(literal.unwrap_err().to_string().contains("static message"));
        });
    }
}
